//! Full mode's tracking monitor through the closed loop (SAFETY.md, *Arm goals*): the
//! simulated arm's `servo_cp` path changes mid-trial (the simulator's `[arm.servo_change]`), and a cut
//! must never then lead or trail the tissue unflagged. A delay that changes is caught by the
//! tracking residual, the cut is held and the delay re-learned; an arm that stops following
//! its set-points stops the task with the reason. Each is run with the monitor off too, to
//! show the injection harms without it.

use intersync::config::FirmwareConfig;
use intersync::dvrk::{LatencyConfig, ServoChange};
use intersync::session::{Stopped, Task, TrialResult, TrialSpec, run_trial};
use intersync::sim::settings::SimSettings;
use intersync::sync::Mode;

/// When the arm's servo path changes, s after the start (the fourth or fifth cut).
const CHANGE_S: f64 = 18.0;

fn full((cfg, sim): &(FirmwareConfig, SimSettings), seed: u64) -> TrialResult {
    let spec = TrialSpec {
        task: Task::Cutting,
        mode: Mode::Full,
        seed,
        time_limit_s: 300.0,
    };
    run_trial(cfg, sim, &spec).unwrap()
}

/// The embedded default with a 0.1 s servo latency that becomes `changed` (or stops being
/// followed) at [`CHANGE_S`]; `monitor` false turns the tracking monitor off.
fn config(changed: Option<f64>, follows: bool, monitor: bool) -> (FirmwareConfig, SimSettings) {
    let mut cfg = FirmwareConfig::embedded_default().unwrap();
    let mut sim = SimSettings::embedded(&cfg).unwrap();
    sim.arm.servo_latency = LatencyConfig::Fixed { latency_s: 0.1 };
    sim.arm.servo_change = Some(ServoChange {
        after_s: CHANGE_S,
        latency: changed.map(|latency_s| LatencyConfig::Fixed { latency_s }),
        follows,
    });
    if !monitor {
        cfg.sync.servo_delay.track_tolerance_m = 0.0;
    }
    (cfg, sim)
}

fn worst_after(r: &TrialResult, t_s: f64) -> f64 {
    r.cuts
        .iter()
        .filter(|c| c.t_s > t_s)
        .map(|c| c.error_mm)
        .fold(0.0, f64::max)
}

#[test]
fn a_servo_delay_that_grows_mid_trial_holds_the_cut_until_it_is_learned_again() {
    // 0.1 s becomes 0.6 s: learned as one constant over 5 s, full mode would lead the tissue
    // by half a second until the old samples are forgotten.
    for seed in 1..=2 {
        let r = full(&config(Some(0.6), true, true), seed);
        let off = full(&config(Some(0.6), true, false), seed);
        assert!(r.finished && r.stopped.is_none(), "seed {seed}: {r:?}");
        let d = r.servo_delay;
        assert!(d.tracking_holds >= 1, "seed {seed}: {d:?}");
        assert!(
            d.learned && (d.delay_s - 0.62).abs() < 0.04,
            "seed {seed}: {d:?}"
        );
        assert!(d.max_residual_mm <= 2.0, "seed {seed}: {d:?}");
        let worst = worst_after(&r, CHANGE_S);
        let worst_off = worst_after(&off, CHANGE_S);
        assert!(
            worst < 3.0,
            "seed {seed}: {worst} mm after the change: {r:?}"
        );
        assert_eq!(off.servo_delay.tracking_holds, 0, "{off:?}");
        assert!(
            !off.finished || worst_off > worst + 1.0,
            "seed {seed}: without the monitor {worst_off} mm, with it {worst} mm"
        );
    }
}

#[test]
fn an_arm_that_stops_following_its_set_points_stops_the_task_with_the_reason() {
    for seed in 1..=2 {
        let r = full(&config(None, false, true), seed);
        let off = full(&config(None, false, false), seed);
        match &r.stopped {
            Some(Stopped::NotTracking(line)) => {
                assert!(
                    line.contains("does not follow its servo_cp set-points"),
                    "{line}"
                )
            }
            other => panic!("seed {seed}: stopped {other:?}: {r:?}"),
        }
        assert!(!r.finished);
        assert!(r.servo_delay.tracking_holds >= 1, "{r:?}");
        // The first cut is planned with the jaw's prior; every later one is on the line.
        let worst = r.cuts[1..].iter().map(|c| c.error_mm).fold(0.0, f64::max);
        assert!(worst < 3.0, "seed {seed}: a cut of {worst} mm: {r:?}");
        // Without the monitor the arm cuts where it stopped, off the moving line.
        let worst_off = off.cuts.iter().map(|c| c.error_mm).fold(0.0, f64::max);
        assert!(worst_off > 5.0, "seed {seed}: without the monitor {off:?}");
    }
}
