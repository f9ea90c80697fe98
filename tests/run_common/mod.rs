//! The short `intersync run` trial shared by the tests through the binary (tests/run_e2e.rs,
//! tests/vision_run.rs, tests/vision_registration_run.rs, tests/safety_faults.rs): the
//! embedded default with a faster, shorter trial — 20 mm along x at 0.25 Hz, a 12 s
//! estimator window, two 5 mm cuts, a 0.5 s stop ramp — and the dVRK on an ephemeral port
//! so tests can run side by side.

#![allow(dead_code)] // each test crate uses a different subset

use std::path::{Path, PathBuf};

/// The short trial with the vision ingest on `vision_listen` and `extra` appended, written
/// to `dir/name`.
pub fn short_config(dir: &Path, name: &str, vision_listen: &str, extra: &str) -> PathBuf {
    let base = include_str!("../../firmware_cfg/default.toml")
        .replace("profile = \"x\"", "profile = \"quick\"")
        .replace("stop_ramp_s = 2.0", "stop_ramp_s = 0.5")
        .replace("length_m = 0.05 ", "length_m = 0.01 ")
        .replace(
            "[estimator]\n",
            "[estimator]\nwindow_s = 12.0\nband_hz = [0.2, 2.0]\n",
        );
    let trial = format!(
        r#"
[motion.profiles.quick.sine]
x = {{ amplitude_m = 0.02, frequency_hz = 0.25 }}

[vision]
listen = "{vision_listen}"

[dvrk]
listen = "127.0.0.1:0"
"#
    );
    let path = dir.join(name);
    std::fs::write(&path, format!("{base}{trial}{extra}")).unwrap();
    path
}
