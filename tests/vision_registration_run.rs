//! `intersync run` end to end with a camera that is not parallel to the arm: a
//! `[registration]` with a non-identity `camera_from_base` (the simulated camera observes in
//! its own frame, ingest maps every observation back into the arm's base frame). With the
//! camera where the registration says, the trial finishes with the cuts on the line; with
//! the camera turned 1 rad away from it (the simulator's `camera.mount_error`, a wrong registration), the
//! error shows in the cuts: the registration is the design's one source of the frame, so a
//! wrong one is not detected but measured (SAFETY.md, "Camera-to-arm registration").

mod run_common;

use std::process::Command;

/// The short trial of tests/run_common (20 mm along x at 0.25 Hz, two 5 mm cuts) seen by a
/// camera above the platform looking down (x and y swapped, z flipped, 0.38 m away); the
/// simulated camera `mount_error` away from there (the simulator's settings, the second path).
fn config(dir: &std::path::Path, mount_error: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let sim = dir.join("camera.toml");
    std::fs::write(&sim, format!("[camera]\nmount_error = {mount_error}\n")).unwrap();
    let extra = r#"
[registration]
camera_from_base = [[0.0, -1.0, 0.0, 0.012], [-1.0, 0.0, 0.0, -0.004], [0.0, 0.0, -1.0, 0.38], [0.0, 0.0, 0.0, 1.0]]
marker_home_in_camera = [0.01, -0.02, 0.35, 0.0, 0.0, 0.0]
"#;
    (
        run_common::short_config(dir, "registered.toml", "127.0.0.1:0", extra),
        sim,
    )
}

/// Runs the trial; returns the JSON summary and the exit status.
fn run(tag: &str, mount_error: &str) -> (serde_json::Value, std::process::Output) {
    let dir = std::env::temp_dir().join(format!("intersync-reg-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (cfg, sim) = config(&dir, mount_error);
    let json = dir.join("summary.json");
    let out = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(["run", "--config", cfg.to_str().unwrap()])
        .args(["--sim-config", sim.to_str().unwrap()])
        .args(["--json", json.to_str().unwrap(), "--time-limit", "60"])
        .output()
        .unwrap();
    let text = std::fs::read_to_string(&json).unwrap_or_else(|e| {
        panic!(
            "no summary ({e}):\n{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (serde_json::from_str(&text).unwrap(), out)
}

#[test]
fn a_registered_camera_gives_cuts_on_the_line_and_a_wrong_registration_shows_as_error() {
    let (good, out) = run("good", "[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]");
    assert!(out.status.success(), "{good}");
    assert_eq!(good["finished"], true, "{good}");
    assert_eq!(good["increments"], 2, "{good}");
    let good_max = good["max_error_mm"].as_f64().unwrap();
    // the same bar as the parallel-frames trial: a few mm at worst, never the amplitude
    assert!(good_max < 6.0, "{good}");
    assert_eq!(good["vision"]["unregistrable"], 0, "{good}");

    // the camera really sits turned by 1 rad about z from where the registration says:
    // the 20 mm motion is read turned by 1 rad, 2·sin(0.5)·20 ≈ 19 mm off at the extrema
    let (wrong, _) = run("wrong", "[0.0, 0.0, 0.0, 0.0, 0.0, 1.0]");
    let wrong_max = wrong["max_error_mm"].as_f64().unwrap_or(f64::INFINITY);
    eprintln!(
        "registered: max error {good_max:.2} mm; turned 1 rad: max error {wrong_max:.2} mm, finished {}",
        wrong["finished"]
    );
    assert!(
        wrong_max > good_max + 5.0,
        "a wrong registration must show: {wrong_max} mm against {good_max} mm ({wrong})"
    );
}
