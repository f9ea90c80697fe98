//! Helpers shared by the `intersync sim` tests through the binary (tests/sim_experiments.rs,
//! tests/sim_recordings.rs, tests/sim_shard.rs): a fresh directory per test, the
//! simulator's settings for a test (`--sim-config`), and running `intersync sim`.

#![allow(dead_code)] // each test crate uses a different subset

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Two conditions for each experiment with a list of them, so that every experiment runs a
/// handful of trials (the `[experiments]` table itself is the caller's).
pub const SHORT_LISTS: &str = "
[experiments.frequency_sweep]
frequencies_hz = [0.0, 0.2]

[experiments.multi_axis]
motions = [\"x\", \"6d\"]

[experiments.latency]
spreads_s = [0.0, 0.576]
";

/// A fresh directory for test `name` of the crate `prefix`.
pub fn scratch(prefix: &str, name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("intersync-{prefix}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The simulator's settings `text` (the embedded ones for every key it leaves out), written
/// into `dir`, for `--sim-config`.
pub fn sim_config(dir: &Path, text: &str) -> PathBuf {
    let path = dir.join("sim.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// `intersync sim ARGS`, from the crate's root.
pub fn sim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_intersync"))
        .arg("sim")
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

/// Output bytes as text.
pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}
