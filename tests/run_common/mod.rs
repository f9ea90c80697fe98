//! The short `intersync run` trial shared by the tests through the binary (tests/run_e2e.rs,
//! tests/vision_run.rs, tests/vision_registration_run.rs, tests/safety_faults.rs,
//! tests/dvrk_standin.rs): the embedded default with a faster, shorter trial — 20 mm along x
//! at 0.25 Hz, a 12 s estimator window, two 5 mm cuts, a 0.5 s stop ramp — on ports of the
//! test's choosing, so tests can run side by side.

#![allow(dead_code)] // each test crate uses a different subset

use std::path::{Path, PathBuf};

/// The short trial's config text, the vision ingest on `vision_listen` and the arm link on
/// `dvrk_listen`.
pub fn short_trial(vision_listen: &str, dvrk_listen: &str) -> String {
    let base = include_str!("../../firmware_cfg/default.toml")
        .replace("profile = \"x\"", "profile = \"quick\"")
        .replace("stop_ramp_s = 2.0", "stop_ramp_s = 0.5")
        .replace("length_m = 0.05 ", "length_m = 0.01 ")
        .replace(
            "[estimator]\n",
            "[estimator]\nwindow_s = 12.0\nband_hz = [0.2, 2.0]\n",
        );
    format!(
        r#"{base}
[motion.profiles.quick.sine]
x = {{ amplitude_m = 0.02, frequency_hz = 0.25 }}

[vision]
listen = "{vision_listen}"

[dvrk]
listen = "{dvrk_listen}"
"#
    )
}

/// The short trial (the arm link on an ephemeral port) with the vision ingest on
/// `vision_listen` and `extra` appended, written to `dir/name`.
pub fn short_config(dir: &Path, name: &str, vision_listen: &str, extra: &str) -> PathBuf {
    let path = dir.join(name);
    let text = short_trial(vision_listen, "127.0.0.1:0");
    std::fs::write(&path, format!("{text}{extra}")).unwrap();
    path
}

/// What one `intersync run` did: its exit status, its output, and the `--json` summary
/// (`Null` when it wrote none).
pub struct RunOutcome {
    pub status: std::process::ExitStatus,
    pub stdout: String,
    pub stderr: String,
    pub summary: serde_json::Value,
}

/// `intersync run --config cfg --json json --time-limit time_limit_s` with `extra` arguments.
pub fn run_trial(cfg: &Path, json: &Path, time_limit_s: u32, extra: &[&str]) -> RunOutcome {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_intersync"))
        .arg("run")
        .arg("--config")
        .arg(cfg)
        .arg("--json")
        .arg(json)
        .args(["--time-limit", &time_limit_s.to_string()])
        .args(extra)
        .output()
        .unwrap();
    let summary = std::fs::read_to_string(json)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null);
    RunOutcome {
        status: out.status,
        stdout: String::from_utf8_lossy(&out.stdout).into(),
        stderr: String::from_utf8_lossy(&out.stderr).into(),
        summary,
    }
}
