//! `intersync run` end to end on a short config: the platform on the sim CAN bus, the
//! simulated camera sending real datagrams, the estimator, the release scheduler and the
//! simulated arm over loopback UDP, for a two-cut trial.

mod run_common;

use std::process::Command;

use run_common::{RunOutcome, run_trial};

/// The short trial of tests/run_common.
fn short_config(dir: &std::path::Path) -> std::path::PathBuf {
    run_common::short_config(dir, "short.toml", "127.0.0.1:0", "")
}

fn temp_dir(tag: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("intersync-run-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn a_short_intermittent_trial_finishes_with_small_errors() {
    let dir = temp_dir("intermittent");
    let cfg = short_config(&dir);
    let json = dir.join("summary.json");
    let RunOutcome {
        status,
        stdout,
        stderr,
        summary: v,
    } = run_trial(&cfg, &json, 60, &[]);
    assert!(status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("increment  1: error "), "{stdout}");
    assert!(
        stdout.contains("run: mode Intermittent, finished in "),
        "{stdout}"
    );
    assert_eq!(v["mode"], "intermittent");
    assert_eq!(v["finished"], true, "{v}");
    assert_eq!(v["increments"], 2);
    let max = v["max_error_mm"].as_f64().unwrap();
    let mean = v["mean_error_mm"].as_f64().unwrap();
    // Cutting at the extrema of a 20 mm motion: a few mm at worst, never the amplitude.
    assert!(max < 6.0 && mean <= max, "max {max} mm, mean {mean} mm");
    assert!(v["releases"].as_u64().unwrap() >= 3, "{v}");
    assert!(v["deferred"].as_u64().is_some());
    assert!(v["duration_s"].as_f64().unwrap() > 1.0);
    // Scored against FK of the drives' feedback; the default drives (3 ms) follow closely.
    assert_eq!(v["errors_against"], "drive-feedback", "{v}");
    for c in v["cuts"].as_array().unwrap() {
        assert_eq!(c["pose"]["basis"], "drive-feedback", "{c}");
        let offset = c["platform_offset_mm"].as_f64().unwrap();
        assert!(
            offset < 0.5,
            "the platform was {offset} mm off its command: {c}"
        );
    }
    let lateness = &v["release_lateness_ms"];
    for key in ["p50", "p99", "max"] {
        assert!(lateness[key].as_f64().unwrap() >= 0.0, "{key}");
    }
    // It said at start that every part is simulated.
    assert!(
        stderr.starts_with("parts: CAN drives SIMULATED (six simulated CiA 402 drives), camera SIMULATED (simulated camera), "),
        "{stderr}"
    );
    assert!(
        stderr.contains("dVRK arm SIMULATED (simulated arm)\n"),
        "{stderr}"
    );
    // The platform ran on the simulated drives and ramped home when the trial ended.
    assert!(
        stderr.contains("platform: stopped on request, ramped home"),
        "{stderr}"
    );
    assert!(stderr.contains("CAN sim0: tx "), "{stderr}");
    no_interleaved_lines(&stderr);
}

/// Not a terminal: one plain line per event. No carriage return (no status drawn in place),
/// and no line carries a second line's start (the trial's status and the platform monitor's
/// lines, which come from different threads, on one line).
fn no_interleaved_lines(stderr: &str) {
    assert!(!stderr.contains('\r'), "{stderr}");
    let mut status = 0;
    let mut monitor = 0;
    for line in stderr.lines() {
        for start in ["run: ", "platform: ", "parts: ", "CAN sim0: "] {
            assert!(
                line.match_indices(start).all(|(i, _)| i == 0),
                "two lines in one: {line:?}\n{stderr}"
            );
        }
        status += usize::from(line.starts_with("run: ") && line.contains(", estimator "));
        monitor += usize::from(line.starts_with("platform: ") && line.contains(" cycles, "));
    }
    // The status said when the estimator locked, and the monitor spoke once a second.
    assert!(status >= 2, "{status} status lines\n{stderr}");
    assert!(monitor >= 5, "{monitor} monitor lines\n{stderr}");
}

#[test]
fn a_short_debridement_finishes_with_grasp_counts() {
    let dir = temp_dir("debridement");
    let cfg = run_common::short_config(
        &dir,
        "debridement.toml",
        "127.0.0.1:0",
        "\n[tasks.debridement]\ninclusions_m = [[0.0, -0.005, -0.1], [0.0, 0.005, -0.1]]\nmax_attempts = 4\n",
    );
    let json = dir.join("summary.json");
    let RunOutcome {
        status,
        stdout,
        stderr,
        summary: v,
    } = run_trial(&cfg, &json, 80, &["--task", "debridement"]);
    assert!(status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("grasp  1: inclusion 0, error "), "{stdout}");
    assert_eq!(v["task"], "debridement");
    // The fields both tasks have.
    for key in [
        "finished",
        "stopped",
        "max_error_mm",
        "mean_error_mm",
        "duration_s",
        "releases",
    ] {
        assert!(v.get(key).is_some(), "{key} missing: {v}");
    }
    assert!(v["stopped"].is_null(), "{v}");
    assert!(v.get("increments").is_none(), "no cutting fields: {v}");
    let grasps = v["grasps"].as_array().unwrap();
    let attempts = v["grasp_attempts"].as_u64().unwrap();
    let successes = v["grasp_successes"].as_u64().unwrap();
    assert_eq!(attempts as usize, grasps.len(), "{v}");
    assert_eq!(
        successes as usize,
        grasps.iter().filter(|g| g["success"] == true).count(),
        "{v}"
    );
    assert_eq!(v["inclusions"], 2);
    assert_eq!(
        v["removed"], successes,
        "each hold removes one inclusion: {v}"
    );
    // It ended because every inclusion was out or the attempt budget was spent.
    let finished = v["finished"].as_bool().unwrap();
    assert!(
        (finished && successes == 2) || (!finished && attempts == 4),
        "{v}"
    );
    assert!((2..=4).contains(&attempts), "{v}");
    // Each grasp is a synchronised release, scored against the platform's measured pose.
    assert!(v["releases"].as_u64().unwrap() >= attempts, "{v}");
    assert_eq!(v["errors_against"], "drive-feedback", "{v}");
    for g in grasps {
        assert_eq!(g["pose"]["basis"], "drive-feedback", "{g}");
        assert!(g["inclusion"].as_u64().unwrap() < 2, "{g}");
        assert!(g["error_mm"].as_f64().unwrap() >= 0.0, "{g}");
    }
    let max = v["max_error_mm"].as_f64().unwrap();
    assert!(max < 10.0, "grasps within a few mm of the inclusion: {v}");
    no_interleaved_lines(&stderr);
}

#[test]
fn a_goal_beyond_the_maximum_correction_stops_the_run_before_it_is_sent() {
    let dir = temp_dir("bounded");
    let cfg = short_config(&dir);
    let bounded = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("[sync]\n", "[sync]\nmax_correction_m = 0.002\n");
    std::fs::write(&cfg, bounded).unwrap();
    let json = dir.join("summary.json");
    let RunOutcome {
        stdout, summary: v, ..
    } = run_trial(&cfg, &json, 60, &[]);
    assert!(
        stdout.contains("refused before sending") && stdout.contains("max_correction_m"),
        "{stdout}"
    );
    assert_eq!(v["finished"], false, "{v}");
    assert_eq!(v["releases"], 0, "nothing synchronised was sent: {v}");
    assert_eq!(v["goals_refused"], 1, "{v}");
}

#[test]
fn a_bad_mode_is_refused() {
    let out = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(["run", "--mode", "sideways"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr)
            .contains("`sideways` is not a mode: none, full or intermittent")
    );
}

#[test]
fn a_recorded_run_replays_identically() {
    let dir = temp_dir("record");
    let cfg = short_config(&dir);
    let json = dir.join("summary.json");
    let mcap = dir.join("run.mcap");
    let RunOutcome {
        status,
        stderr,
        summary,
        ..
    } = run_trial(&cfg, &json, 60, &["--record", mcap.to_str().unwrap()]);
    assert_eq!(status.code(), Some(0), "{stderr}");
    assert!(
        stderr.contains("dropped: estimator 0, release 0, session 0"),
        "{stderr}"
    );
    assert_eq!(summary["recorded"]["dropped_release"], 0, "{summary}");
    let replay = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(["replay", mcap.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&replay.stdout);
    assert_eq!(
        replay.status.code(),
        Some(0),
        "{stdout}{}",
        String::from_utf8_lossy(&replay.stderr)
    );
    assert!(
        stdout.contains("(run)") && stdout.contains("replay: identical"),
        "{stdout}"
    );
}
