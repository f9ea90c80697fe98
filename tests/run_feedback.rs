//! `intersync run` scores against where the platform really was: FK of the drives' feedback,
//! not the commanded profile. With slow simulated drives (a 0.3 s first-order response) the
//! platform lags its command by millimetres. In mode `none` the cuts fall wherever the motion
//! is (here, early, while the platform catches up with the ramp-in), and each cut's platform
//! position must be where the test's own first-order model of the drives puts it, not the
//! command; every cut must say it was scored against drive feedback.

mod run_common;

use intersync::config::FirmwareConfig;
use intersync::motion::Profile;

const TAU_S: f64 = 0.3;

/// x of a first-order response (time constant `TAU_S`, one 1 ms loop cycle of latency) to
/// the commanded x of `profile`, from rest at home at t = 0, at each of `times` (sorted), m.
fn lagged_x(profile: &dyn Profile, times: &[f64]) -> Vec<f64> {
    let dt = 1e-4;
    let (mut x, mut t) = (0.0, 0.0);
    times
        .iter()
        .map(|&until| {
            while t < until {
                let command = profile.pose_at((t - 1e-3).max(0.0)).x;
                x += (command - x) * dt / TAU_S;
                t += dt;
            }
            x
        })
        .collect()
}

#[test]
fn with_slow_drives_cuts_are_scored_against_the_lagging_platform() {
    let dir = std::env::temp_dir().join(format!("intersync-run-feedback-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = run_common::short_config(&dir, "slow.toml", "127.0.0.1:0", "");
    let sim = dir.join("slow-drives.toml");
    std::fs::write(
        &sim,
        format!(
            "[drives.actuator]\ntime_constant_s = {TAU_S}\nfollowing_error_window_counts = 2000000.0\n"
        ),
    )
    .unwrap();
    // The drives' own following-error window (written at boot) must allow the lag, and an
    // unsynchronised cut may be far from the line without ending the trial.
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace(
            "[can.canopen_csp]\n",
            "[can.canopen_csp]\nfollowing_error_window_counts = 2000000\n",
        )
        .replace("disengage_m = 0.01 ", "disengage_m = 0.1 ");
    std::fs::write(&cfg, text).unwrap();
    let json = dir.join("summary.json");
    let run_common::RunOutcome {
        status,
        stdout,
        stderr,
        summary: v,
    } = run_common::run_trial(
        &cfg,
        &json,
        60,
        &["--mode", "none", "--sim-config", sim.to_str().unwrap()],
    );
    assert!(status.success(), "{stdout}\n{stderr}");
    assert!(
        stdout.contains(
            "errors against the platform's measured pose (FK of drive feedback) for 2/2 cuts"
        ),
        "{stdout}"
    );
    assert_eq!(v["finished"], true, "{v}");
    assert_eq!(v["errors_against"], "drive-feedback", "{v}");
    let cuts = v["cuts"].as_array().unwrap();
    assert_eq!(cuts.len(), 2, "{v}");

    let profile = FirmwareConfig::load(&cfg)
        .unwrap()
        .motion
        .build(None, None)
        .unwrap();
    let times: Vec<f64> = cuts.iter().map(|c| c["t_s"].as_f64().unwrap()).collect();
    for (c, model) in cuts.iter().zip(lagged_x(&profile, &times)) {
        assert_eq!(c["pose"]["basis"], "drive-feedback", "{c}");
        // The default drives report every 20 ms: the samples around the cut are that close.
        assert!(c["pose"]["age_ms"].as_f64().unwrap() <= 20.0, "{c}");
        let t = c["t_s"].as_f64().unwrap();
        let commanded = profile.pose_at(t).x;
        let measured = c["platform_m"][0].as_f64().unwrap();
        // The cut is one where the command and the lagging platform are far apart, ...
        assert!(
            (commanded - model).abs() > 0.002,
            "cut at {t:.2} s: command {commanded:.4} m, model {model:.4} m"
        );
        // ... and the score is against the platform the model predicts.
        assert!(
            (measured - model).abs() < 0.0005,
            "cut at {t:.2} s: scored against x = {measured:.4} m, a {TAU_S} s lag gives {model:.4} m (command {commanded:.4} m)"
        );
        let offset = c["platform_offset_mm"].as_f64().unwrap();
        assert!(
            (offset - (commanded - measured).abs() * 1e3).abs() < 0.5,
            "{c}"
        );
        // The tip is the same: the error against the command differs by at most the offset.
        let (e, ec) = (
            c["error_mm"].as_f64().unwrap(),
            c["commanded_error_mm"].as_f64().unwrap(),
        );
        assert!((e - ec).abs() <= offset + 0.05, "{c}");
    }
}
