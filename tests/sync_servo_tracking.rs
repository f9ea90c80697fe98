//! Full mode's tracking monitor through the closed loop (SAFETY.md, *Arm goals*): the
//! simulated arm's `servo_cp` path changes mid-trial (the simulator's `[arm.servo_change]`), and a cut
//! must never then lead or trail the tissue unflagged. A delay that changes is caught by the
//! tracking residual, the cut is held and the delay re-learned; an arm that stops following
//! its set-points stops the task with the reason. Each is run with the monitor off too, to
//! show the injection harms without it. And on the scheduler alone (simulated clock): a
//! stretch where the set-point stream stands still is judged, not a false stop.

use intersync::config::FirmwareConfig;
use intersync::dvrk::{LatencyConfig, ServoChange};
use intersync::session::{Stopped, Task, TrialResult, TrialSpec, run_trial};
use intersync::sim::settings::SimSettings;
use intersync::sync::{
    ArmCommand, Decision, LatencyConfig as SyncLatency, MeasuredPose, Mode, Scheduler,
    SineForecast, Step, SyncConfig, SyncEvent,
};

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

const MS: u64 = 1_000_000;
const TARGET: [f64; 3] = [0.0, 0.01, -0.1];

/// A deterministic value in [−1, 1).
fn unit_noise(i: u64) -> f64 {
    let x = i
        .wrapping_mul(6_364_136_223_846_793_005)
        .wrapping_add(1_442_695_040_888_963_407);
    ((x >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

/// What the scheduler did with the cut after the still stretch.
#[derive(Debug, PartialEq)]
enum Outcome {
    /// The jaw was sent, this long after the hold.
    Acted { after_hold_ms: u64 },
    /// The scheduler halted: the arm "does not follow".
    Lost,
}

/// Full mode on the simulated clock, polled every 10 ms, the arm reporting every 10 ms where
/// the set-points of 0.358 s ago put it. The tissue moves 10 mm at 0.25 Hz; while it moves the
/// arm's reports carry ±6 mm of noise (an arm that follows badly: the tracking residual is
/// beyond 2 mm). Moves without an action run back to back; at a zero crossing of the track the
/// tissue stops (the stream stands still) and from 0.9 s later the arm reports exactly its
/// set-point plus `standing_off_m` on x. 1.2 s after the stop a cut is loaded: it is held on
/// the residual the motion left.
fn cut_after_a_still_stretch(standing_off_m: f64) -> Outcome {
    let cfg = SyncConfig {
        mode: Mode::Full,
        latency: SyncLatency {
            initial_jaw_s: 0.2,
            ..SyncLatency::default()
        },
        ..SyncConfig::default()
    };
    let mut s = Scheduler::new(&cfg, TARGET, TARGET).unwrap();
    let moving = |now| SineForecast::new(now, 0, 0.01, 0.25, 0.0, 0, 0.001, 6);
    let still = |now| SineForecast::new(now, 0, 1e-6, 0.25, 0.0, 0, 0.001, 6);
    let arm_delay = 358 * MS;
    let mut sent: Vec<(u64, [f64; 3])> = Vec::new();
    let mut stop_ns: Option<u64> = None;
    let mut cut_loaded = false;
    let mut held_ns = None;
    let mut events = Vec::new();
    s.load(
        Step::Tissue {
            target: TARGET,
            jaw_rad: None,
        },
        0,
    )
    .unwrap();
    let mut now = 0;
    while now < 40_000 * MS {
        // The tissue stops where the track (carried one servo delay ahead) crosses zero.
        if stop_ns.is_none() && now > 6_000 * MS {
            let lead = s.servo_delay().delay_ns();
            if (now + lead) % (2_000 * MS) < 10 * MS {
                stop_ns = Some(now);
            }
        }
        let f = match stop_ns {
            Some(_) => still(now),
            None => moving(now),
        };
        // The arm's report.
        let commanded = sent
            .iter()
            .rev()
            .find(|(t, _)| *t + arm_delay <= now)
            .map_or(TARGET, |&(_, p)| p);
        let exact = stop_ns.is_some_and(|t| now >= t + 900 * MS);
        let dx = if exact {
            standing_off_m
        } else {
            0.006 * unit_noise(now / MS)
        };
        s.on_measured(MeasuredPose {
            t_ns: now,
            position: [commanded[0] + dx, commanded[1], commanded[2]],
        });
        if !cut_loaded && stop_ns.is_some_and(|t| now >= t + 1_200 * MS) && s.is_idle() {
            s.load(
                Step::Tissue {
                    target: TARGET,
                    jaw_rad: Some(0.0),
                },
                now,
            )
            .unwrap();
            cut_loaded = true;
        }
        loop {
            let d = s.poll(now, Some(&f), true, &mut |e| events.push(e));
            let Decision::Send { cmd, .. } = d else {
                break;
            };
            s.sent(now, &mut |e| events.push(e));
            match cmd {
                ArmCommand::ServoCp { goal, .. } => sent.push((now, goal)),
                ArmCommand::Jaw { .. } => {
                    // Held at this poll or before (the events of this poll not yet drained).
                    let held = held_ns
                        .or_else(|| {
                            events.iter().find_map(|e| match *e {
                                SyncEvent::TrackingHeld {
                                    t_ns,
                                    residual_m: Some(r),
                                    ..
                                } if r > 0.002 => Some(t_ns),
                                _ => None,
                            })
                        })
                        .expect("the cut was held first");
                    return Outcome::Acted {
                        after_hold_ms: (now - held) / MS,
                    };
                }
                other => panic!("{other:?}"),
            }
        }
        for e in events.drain(..) {
            match e {
                SyncEvent::StepDone { .. } if !cut_loaded && stop_ns.is_none() => s
                    .load(
                        Step::Tissue {
                            target: TARGET,
                            jaw_rad: None,
                        },
                        now,
                    )
                    .unwrap(),
                SyncEvent::TrackingHeld {
                    t_ns, residual_m, ..
                } => {
                    assert!(cut_loaded, "held before the cut at {t_ns}");
                    assert!(residual_m.is_some_and(|r| r > 0.002), "{residual_m:?}");
                    held_ns.get_or_insert(t_ns);
                }
                SyncEvent::TrackingLost { .. } => return Outcome::Lost,
                _ => {}
            }
        }
        now += 10 * MS;
    }
    panic!("neither acted nor stopped: stop {stop_ns:?}, cut loaded {cut_loaded}");
}

#[test]
fn a_stream_that_stands_still_judges_the_arm_on_its_set_point_not_a_false_stop() {
    // The arm stands on its still set-point: a delay error cannot move it, the cut goes
    // within a poll or two of the hold instead of the task stopping 10 s later.
    match cut_after_a_still_stretch(0.0) {
        Outcome::Acted { after_hold_ms } => assert!(after_hold_ms <= 20, "{after_hold_ms} ms"),
        Outcome::Lost => panic!("a still stream stopped the task as not following"),
    }
    // An arm standing 5 mm off its still set-point does not follow: held, then stopped.
    assert_eq!(cut_after_a_still_stretch(0.005), Outcome::Lost);
}
