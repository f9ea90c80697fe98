//! The closed loop on simulated time, on the embedded default: intermittent synchronisation
//! finishes the ten cuts close to the line, no synchronisation leaves the gauze, and a seed
//! gives the same trial every time. (How much faster than real time it runs is a speed
//! figure, for a bench or `intersync sim` to report, not for a test.)

use intersync::config::FirmwareConfig;
use intersync::dvrk::LatencyConfig;
use intersync::motion::{PlaybackFormat, PlaybackSpec, ProfileSpec};
use intersync::session::{Stopped, Task, TrialResult, TrialSpec, run_trial};
use intersync::sim::settings::SimSettings;
use intersync::sync::Mode;

fn trial(mode: Mode, seed: u64) -> TrialResult {
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let spec = TrialSpec {
        task: Task::Cutting,
        mode,
        seed,
        time_limit_s: 300.0,
    };
    run_trial(&cfg, &SimSettings::embedded(&cfg).unwrap(), &spec).unwrap()
}

#[test]
fn intermittent_finishes_all_ten_cuts_within_5_mm() {
    for seed in [0, 1, 2] {
        let r = trial(Mode::Intermittent, seed);
        assert!(r.finished, "seed {seed}: {r:?}");
        assert_eq!(r.stopped, None, "seed {seed}");
        assert_eq!(r.cuts.len(), 10, "seed {seed}: {r:?}");
        let max = r.max_error_mm.unwrap();
        assert!(max < 5.0, "seed {seed}: max error {max} mm: {r:?}");
        assert!(r.cuts.windows(2).all(|w| w[1].t_s > w[0].t_s), "{r:?}");
        assert!(r.time_s >= r.cuts[9].t_s, "{r:?}");
    }
}

#[test]
fn without_synchronisation_the_scissors_leave_the_gauze() {
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let limit_mm = cfg.tasks.cutting.disengage_m * 1e3;
    let r = trial(Mode::None, 0);
    assert!(!r.finished, "{r:?}");
    let Some(Stopped::Disengaged {
        increment,
        error_mm,
    }) = r.stopped
    else {
        panic!("not disengaged: {r:?}")
    };
    assert_eq!(increment, r.cuts.len());
    assert!(error_mm > limit_mm, "{r:?}");
    assert_eq!(r.cuts.last().unwrap().error_mm, error_mm);
    assert_eq!(
        r.max_error_mm,
        Some(error_mm),
        "earlier cuts were within the limit"
    );
}

#[test]
fn the_same_seed_gives_the_same_trial() {
    for mode in [Mode::Intermittent, Mode::Full] {
        let a = trial(mode, 5);
        let b = trial(mode, 5);
        assert_eq!(a, b, "{mode:?}");
        assert!(!a.cuts.is_empty(), "{a:?}");
    }
    let a = trial(Mode::Intermittent, 5);
    let c = trial(Mode::Intermittent, 6);
    assert_ne!(a.cuts, c.cuts, "the seed changes the trial");
}

fn run(cfg: &FirmwareConfig, task: Task, mode: Mode, seed: u64) -> TrialResult {
    run_simulated(cfg, &SimSettings::embedded(cfg).unwrap(), task, mode, seed)
}

fn run_simulated(
    cfg: &FirmwareConfig,
    sim: &SimSettings,
    task: Task,
    mode: Mode,
    seed: u64,
) -> TrialResult {
    let spec = TrialSpec {
        task,
        mode,
        seed,
        time_limit_s: 600.0,
    };
    run_trial(cfg, sim, &spec).unwrap()
}

fn debridement_config() -> FirmwareConfig {
    let mut cfg = FirmwareConfig::embedded_default().unwrap();
    cfg.motion.profile = "debridement".into();
    cfg
}

#[test]
fn debridement_grasps_are_judged_by_the_gripper_geometry() {
    let cfg = debridement_config();
    let d = &cfg.tasks.debridement;
    let grasp = SimSettings::embedded(&cfg).unwrap().grasp;
    let (mut attempts, mut held) = ([0usize; 2], [0usize; 2]);
    for seed in 0..4 {
        for (k, mode) in [Mode::None, Mode::Intermittent].into_iter().enumerate() {
            let r = run(&cfg, Task::Debridement, mode, seed);
            assert!(r.grasps.len() <= d.max_attempts as usize, "{r:?}");
            assert_eq!(r.inclusions, d.inclusions_m.len());
            assert_eq!(r.removed, r.grasps.iter().filter(|g| g.success).count());
            assert_eq!(r.finished, r.removed == r.inclusions, "{r:?}");
            assert!(r.cuts.is_empty() && r.max_error_mm.is_none());
            // An inclusion is tried again until it is out, in layout order.
            let mut expected = 0;
            for g in &r.grasps {
                assert_eq!(g.inclusion, expected, "{r:?}");
                if g.success {
                    expected += 1;
                }
                // Nothing further than the throw and the jaw can ever hold.
                if g.error_mm > 0.5 * (grasp.jaw_length_m.hypot(grasp.gripper_throw_m)) * 1e3 {
                    assert!(!g.success, "{g:?}");
                }
            }
            if !r.finished {
                assert_eq!(r.grasps.len(), d.max_attempts as usize, "{r:?}");
            }
            attempts[k] += r.grasps.len();
            held[k] += r.removed;
        }
    }
    let rate = |k: usize| held[k] as f64 / attempts[k] as f64;
    assert!(
        rate(1) > rate(0) + 0.2,
        "intermittent {:.2} vs none {:.2} per grasp",
        rate(1),
        rate(0)
    );
}

#[test]
fn a_debridement_trial_is_reproducible_and_the_seed_moves_the_phantom() {
    let cfg = debridement_config();
    let a = run(&cfg, Task::Debridement, Mode::Intermittent, 3);
    assert_eq!(a, run(&cfg, Task::Debridement, Mode::Intermittent, 3));
    let b = run(&cfg, Task::Debridement, Mode::Intermittent, 4);
    assert_ne!(a.grasps, b.grasps);
}

#[test]
fn without_registration_error_or_motion_every_grasp_holds() {
    let mut cfg = debridement_config();
    cfg.motion.profile = "still".into();
    let mut sim = SimSettings::embedded(&cfg).unwrap();
    sim.grasp.registration_error_m = 0.0;
    let r = run_simulated(&cfg, &sim, Task::Debridement, Mode::None, 1);
    assert!(r.finished, "{r:?}");
    assert_eq!(r.grasps.len(), r.inclusions, "{r:?}");
    assert!(r.grasps.iter().all(|g| g.error_mm < 0.1), "{r:?}");
}

#[test]
fn full_synchronisation_tracks_with_servo_cp_and_finishes_every_cut() {
    // On an arm where servo_cp cancels trajectories and the jaw takes 0.44 s: before full
    // mode tracked with servo_cp alone, its first cut was 17.6 mm off (the move cancelled,
    // the jaw closing behind the stream).
    let cfg = FirmwareConfig::embedded_default().unwrap();
    for seed in 1..=3 {
        let r = run(&cfg, Task::Cutting, Mode::Full, seed);
        assert!(r.finished && r.stopped.is_none(), "seed {seed}: {r:?}");
        assert_eq!(r.cuts.len(), 10, "seed {seed}");
        let max = r.max_error_mm.unwrap();
        assert!(max < 6.0, "seed {seed}: max error {max} mm");
    }
}

#[test]
fn full_mode_learns_its_servo_delay_when_the_prior_is_far_off() {
    // The arm applies every servo_cp 0.1 s after it is sent and tracks it with a 20 ms lag;
    // the prior says 0.9 s. Learned from the measured pose (within half a second of the first
    // stream), full mode finishes on the line; held at the prior, it cuts worse (it left the
    // gauze at the first cut, 17–19 mm, when this was written).
    let mut cfg = FirmwareConfig::embedded_default().unwrap();
    let mut sim = SimSettings::embedded(&cfg).unwrap();
    sim.arm.servo_latency = LatencyConfig::Fixed { latency_s: 0.1 };
    cfg.sync.servo_lookahead_s = 0.9;
    let truth_s = 0.1 + sim.arm.servo_time_constant_s;
    let mut fixed = cfg.clone();
    fixed.sync.servo_delay.learn = false;
    for seed in 1..=2 {
        let r = run_simulated(&cfg, &sim, Task::Cutting, Mode::Full, seed);
        assert!(r.finished && r.stopped.is_none(), "seed {seed}: {r:?}");
        let d = r.servo_delay;
        assert!(
            d.learned && (d.delay_s - truth_s).abs() < 0.03,
            "seed {seed}: {d:?}"
        );
        // Once the jaw's time is learned too (from the cuts' own jaw moves, net of the servo
        // delay: the first `min_samples` cuts are planned with its prior), the cuts are
        // within 1.5 mm.
        let first = cfg.sync.latency.min_samples as usize;
        let later = r.cuts[first..]
            .iter()
            .map(|c| c.error_mm)
            .fold(0.0, f64::max);
        assert!(later < 1.5, "seed {seed}: {r:?}");
        let max = r.max_error_mm.unwrap();
        let prior = run_simulated(&fixed, &sim, Task::Cutting, Mode::Full, seed);
        assert!(!prior.servo_delay.learned, "{prior:?}");
        assert!(
            !prior.finished || prior.max_error_mm.unwrap() > max,
            "seed {seed}: learned {max} mm, at the prior {prior:?}"
        );
    }
}

#[test]
fn on_a_still_platform_intermittent_cuts_without_waiting_for_extrema() {
    let mut cfg = FirmwareConfig::embedded_default().unwrap();
    cfg.motion.profile = "still".into();
    let r = run(&cfg, Task::Cutting, Mode::Intermittent, 1);
    assert!(r.finished, "{r:?}");
    assert!(r.max_error_mm.unwrap() < 0.5, "{r:?}");
    let moving = run(
        &FirmwareConfig::embedded_default().unwrap(),
        Task::Cutting,
        Mode::Intermittent,
        1,
    );
    assert!(
        r.time_s < 0.8 * moving.time_s,
        "{} s vs {} s",
        r.time_s,
        moving.time_s
    );
}

#[test]
fn the_6d_correction_cuts_within_2_mm_under_translation_and_rotation() {
    // 25 mm and 15° amplitude norms at 0.2 Hz on every axis (the multi-axis 6-D case), held
    // to issue 11's goal (≤ 2.0 mm): `intersync sim multi-axis` gives 0.94–1.35 mm over its
    // five trials (session 9); the translation-only correction made this 5.30 ± 0.41 mm.
    let mut cfg = FirmwareConfig::embedded_default().unwrap();
    cfg.motion.profile = "6d".into();
    for seed in [0, 1] {
        let r = run(&cfg, Task::Cutting, Mode::Intermittent, seed);
        assert!(r.finished, "seed {seed}: {r:?}");
        let max = r.max_error_mm.unwrap();
        assert!(max <= 2.0, "seed {seed}: max error {max} mm");
    }
}

#[test]
fn intermittent_makes_progress_on_a_lung_trace_with_large_rotations() {
    // Before the no-stall scheduling this trace ended 4 of 10 cuts in 200 s (seed 11).
    let mut cfg = FirmwareConfig::embedded_default().unwrap();
    cfg.motion.profiles.insert(
        "trace".into(),
        ProfileSpec::Playback(PlaybackSpec::of(
            "tests/data/patient-motion/sabr-high-motion.txt",
            PlaybackFormat::Interact,
        )),
    );
    cfg.motion.profile = "trace".into();
    let spec = TrialSpec {
        task: Task::Cutting,
        mode: Mode::Intermittent,
        seed: 11,
        time_limit_s: 200.0,
    };
    let r = run_trial(&cfg, &SimSettings::embedded(&cfg).unwrap(), &spec).unwrap();
    assert!(r.finished, "{r:?}");
    assert_eq!(r.cuts.len(), 10, "{r:?}");
    assert!(r.time_s < 200.0, "{r:?}");
}

#[test]
fn a_goal_beyond_the_maximum_correction_stops_the_trial_before_it_is_sent() {
    let mut cfg = FirmwareConfig::embedded_default().unwrap();
    // The 25 mm motion needs more than a 2 mm correction.
    cfg.sync.max_correction_m = 0.002;
    for mode in [Mode::Intermittent, Mode::Full] {
        let r = run(&cfg, Task::Cutting, mode, 1);
        assert!(!r.finished && r.cuts.is_empty(), "{mode:?}: {r:?}");
        match &r.stopped {
            Some(Stopped::GoalRefused(line)) => {
                assert!(line.contains("max_correction_m"), "{line}")
            }
            other => panic!("{mode:?}: {other:?}"),
        }
    }
}

#[test]
fn an_unreachable_cut_line_stops_the_trial_with_the_arms_error() {
    let mut cfg = FirmwareConfig::embedded_default().unwrap();
    // Inside the workspace box, but 60° of pitch from the remote centre: beyond the PSM's 53°.
    cfg.tasks.cutting.start_m = [0.0, 0.07, -0.045];
    cfg.tasks.cutting.length_m = 0.01;
    let r = run(&cfg, Task::Cutting, Mode::None, 1);
    assert!(!r.finished, "{r:?}");
    match &r.stopped {
        Some(Stopped::ArmFailure(why)) => {
            assert!(why.contains("unable to solve inverse kinematics"), "{why}")
        }
        other => panic!("{other:?}"),
    }
    // Stopped at the arm's first answer, not at a command timeout.
    assert!(r.time_s < 5.0, "{r:?}");
}
