//! The simulated platform of `sim` powers its drives on where `[drives.actuator]
//! initial_position_counts` (the simulator's settings) says, as the sim bus does, and runs the real boot path's start
//! ramp: on both shipped configs, drives powered on away from home are ramped in from where
//! boot found them (every setpoint step within the velocity and acceleration limits, no EMCY
//! or following error, the drives in Operation enabled), then the profile starts; a whole
//! simulated cutting trial on each config completes without a platform fault.

mod record_common;

use std::path::PathBuf;

use intersync::config::FirmwareConfig;
use intersync::record::Recorder;
use intersync::record::channels::{self, FeedbackMsg, SafetyMsg, SetpointMsg};
use intersync::session::{Stopped, Task, TrialSpec, run_trial};
use intersync::sim::platform::SimPlatform;
use intersync::sim::settings::SimSettings;
use intersync::sync::Mode;
use record_common::{Recorded, check_setpoints, messages, parse};

const START_NS: u64 = 1_000_000_000;

/// A box and its simulated parts.
type Setup = (FirmwareConfig, SimSettings);

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("intersync-simstart-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// The shipped linear-actuator config: its drives power on at 0 counts, fully retracted,
/// 35 mm below home.
fn linear() -> Setup {
    let cfg = FirmwareConfig::parse(
        "linear_actuator.toml",
        include_str!("../firmware_cfg/linear_actuator.toml"),
    )
    .unwrap();
    let mut sim = SimSettings::embedded(&cfg).unwrap();
    sim.drives.actuator.initial_position_counts = Some([0; 6]);
    (cfg, sim)
}

/// The embedded default with horns up to 1.2 rad from home (1e6 counts per rad), on servos
/// that can follow what `[limits]` allows (6 rad/s).
fn rotary() -> Setup {
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let mut sim = SimSettings::embedded(&cfg).unwrap();
    sim.drives.actuator.initial_position_counts =
        Some([1_200_000, -800_000, 300_000, -1_200_000, 0, 600_000]);
    sim.drives.actuator.max_velocity_counts_per_s = 8.0e6;
    (cfg, sim)
}

/// Runs `cfg`'s simulated platform for `run_s` recorded, and returns the recording's
/// messages by topic, and the profile's start.
fn recorded_start((cfg, sim): &Setup, name: &str, run_s: f64) -> (Recorded, u64) {
    let path = temp(name);
    let (mut recorder, mut taps) = Recorder::create(&path).unwrap();
    let mut p = SimPlatform::new(cfg, &sim.drives, START_NS).unwrap();
    p.record_into(&mut taps);
    assert_eq!(p.profile_start_ns(), None, "{name}: ramping in");
    let period = p.period_ns();
    let end = START_NS + (run_s * 1e9) as u64;
    let mut t = START_NS;
    while t < end {
        t += 100 * period;
        p.advance(t);
        recorder.drain().unwrap();
    }
    let r = p.report();
    assert!(r.faults.is_empty(), "{name}: {:?}", r.faults);
    assert_eq!(r.fault, None, "{name}");
    let profile_start = p.profile_start_ns().expect("the profile started");
    let summary = recorder.finish().unwrap();
    assert_eq!(summary.platform, Default::default(), "{summary}");
    (messages(&path), profile_start)
}

fn ramps_in_then_runs_the_profile(setup: &Setup, name: &str) {
    let (all, profile_start) = recorded_start(setup, name, 3.0);
    let (cfg, sim) = setup;
    let setpoints: Vec<SetpointMsg> = parse(&all, channels::SETPOINT);
    let initial = sim.drives.actuator.initial_position_counts.unwrap();
    let home = cfg
        .platform
        .inverse(&intersync::kinematics::Pose::ZERO)
        .unwrap();
    // From where the drives powered on: the first targets are their positions.
    assert_eq!(setpoints[0].t_ns, START_NS);
    assert_eq!(setpoints[0].target_counts, Some(initial), "{name}");
    let far = (0..6)
        .map(|i| (setpoints[0].position[i] - home[i]).abs())
        .fold(0.0, f64::max);
    assert!(far > 0.03, "{name}: powered on {far} from home");
    // Every step within the limits, from the power-on position on.
    let dt = cfg.rt.period_ns() as f64 * 1e-9;
    let (v_max, a_max) = (
        cfg.limits.max_velocity_per_s,
        cfg.limits.max_acceleration_per_s2,
    );
    for i in 0..6 {
        let q: Vec<f64> = setpoints.iter().map(|s| s.position[i]).collect();
        let v: Vec<f64> = std::iter::once(0.0)
            .chain(q.windows(2).map(|w| (w[1] - w[0]) / dt))
            .collect();
        let v_peak = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let a_peak = v
            .windows(2)
            .map(|w| ((w[1] - w[0]) / dt).abs())
            .fold(0.0, f64::max);
        assert!(
            v_peak <= v_max * (1.0 + 1e-9),
            "{name} leg {i}: {v_peak} > {v_max}"
        );
        assert!(
            a_peak <= a_max * (1.0 + 1e-6),
            "{name} leg {i}: {a_peak} > {a_max}"
        );
    }
    // At home when the profile starts, which then runs: IK of the profile from its t = 0.
    let period = cfg.rt.period_ns();
    assert!(
        profile_start > START_NS + 10 * period,
        "{name}: a ramp, not a step"
    );
    assert_eq!((profile_start - START_NS) % period, 0);
    let profile = cfg.motion.build(None, None).unwrap();
    let checked = check_setpoints(cfg, &profile, &setpoints, profile_start);
    assert!(checked > 1000, "{name}: {checked} profile setpoints");
    // The drives follow in Operation enabled, and the safety state stays ok.
    let feedback: Vec<FeedbackMsg> = parse(&all, channels::FEEDBACK);
    assert!(feedback.len() > 100, "{name}: {} reports", feedback.len());
    for f in &feedback {
        for i in (0..6).filter(|&i| f.at_ns[i] > 0) {
            assert_eq!(f.statusword[i] & 0x6F, 0x27, "{name}: {f:?}");
        }
    }
    let safety: Vec<SafetyMsg> = parse(&all, channels::SAFETY);
    assert_eq!(safety.len(), 1, "{name}: {safety:?}");
    assert_eq!(safety[0].state, "ok");
    assert!(!all.contains_key(channels::PLATFORM_FAULT), "{name}");
}

#[test]
fn linear_actuators_powered_on_retracted_are_ramped_in_then_run_the_profile() {
    ramps_in_then_runs_the_profile(&linear(), "linear.mcap");
}

#[test]
fn rotary_drives_powered_on_away_from_home_are_ramped_in_then_run_the_profile() {
    ramps_in_then_runs_the_profile(&rotary(), "rotary.mcap");
}

#[test]
fn a_sim_cutting_trial_with_drives_away_from_home_completes_on_both_configs() {
    for (name, (cfg, sim)) in [("linear", linear()), ("rotary", rotary())] {
        let spec = TrialSpec {
            task: Task::Cutting,
            mode: Mode::Intermittent,
            seed: 3,
            time_limit_s: 300.0,
        };
        let r = run_trial(&cfg, &sim, &spec).unwrap();
        assert!(
            !matches!(r.stopped, Some(Stopped::PlatformFault(_))),
            "{name}: {:?}",
            r.stopped
        );
        assert!(r.finished, "{name}: {r:?}");
        assert!(!r.cuts.is_empty(), "{name}");
    }
}

#[test]
fn drives_powered_on_outside_the_actuator_range_are_refused() {
    let (cfg, mut sim) = rotary();
    // 2 rad: beyond the horns' ±π/2.
    sim.drives.actuator.initial_position_counts = Some([2_000_000, 0, 0, 0, 0, 0]);
    let e = SimPlatform::new(&cfg, &sim.drives, START_NS)
        .err()
        .expect("refused");
    let text = e.to_string();
    assert!(
        text.starts_with("platform start refused: leg 0: actual position 2 is outside"),
        "{text}"
    );
    assert!(
        text.ends_with("(drives.actuator.initial_position_counts)"),
        "{text}"
    );
}
