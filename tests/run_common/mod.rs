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
