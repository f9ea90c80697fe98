//! The release scheduler on simulated time: release instants, deferrals, the learned execution
//! time, the lock and arm-ready gates, and the three modes.

use intersync::estimator::{ExtremumKind, LatestObservation};
use intersync::sync::{
    ArmCommand, Completion, Decision, DeferReason, GoalRefusal, LatencyConfig, Mode,
    MotionForecast, Scheduler, SineForecast, Step, SyncConfig, SyncEvent,
};

const S: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;
const TARGET: [f64; 3] = [0.0, 0.01, -0.1];
/// A tissue step to `TARGET`: the move alone, or the move and then a jaw close (a cut).
const MOVE: Step = Step::Tissue {
    target: TARGET,
    jaw_rad: None,
};
const CUT: Step = Step::Tissue {
    target: TARGET,
    jaw_rad: Some(0.0),
};

/// 10 mm at 0.25 Hz on x, phase 0 at t = 0: maxima at 1 s, 5 s, …, minima at 3 s, 7 s, ….
fn sine(now: u64) -> SineForecast {
    SineForecast::new(now, 0, 0.01, 0.25, 0.0, 0, 0.001, 6)
}

/// The defaults, with a 0.2 s jaw prior.
fn cfg(mode: Mode) -> SyncConfig {
    SyncConfig {
        mode,
        latency: LatencyConfig {
            initial_jaw_s: 0.2,
            ..LatencyConfig::default()
        },
        ..SyncConfig::default()
    }
}

/// The error model's slack for `sine` (10 mm at 0.25 Hz) at the default 2 mm tolerance: the
/// point stays within 2 mm of its extremum for acos(1 − 0.2)/(π/2) s after it.
fn sine_slack_ns() -> u64 {
    let tol = SyncConfig::default().action_tolerance_m;
    ((1.0 - tol / 0.01f64).acos() / (std::f64::consts::PI / 2.0) * 1e9) as u64
}

/// The scheduler finds the slack by bisection to 5 ms.
const SLACK_RESOLUTION: u64 = 5 * MS;

fn sched(mode: Mode) -> Scheduler {
    Scheduler::new(&cfg(mode), TARGET, TARGET).unwrap()
}

fn poll(s: &mut Scheduler, now: u64, f: &SineForecast, ready: bool) -> (Decision, Vec<SyncEvent>) {
    let mut ev = Vec::new();
    let d = s.poll(now, Some(f), ready, &mut |e| ev.push(e));
    (d, ev)
}

fn send_now(s: &mut Scheduler, now: u64, f: &SineForecast) -> (ArmCommand, u64) {
    match poll(s, now, f, true).0 {
        Decision::Send { cmd, due_ns, .. } => {
            s.sent(now, &mut |_| {});
            (cmd, due_ns)
        }
        d => panic!("expected a send at {now}, got {d:?}"),
    }
}

fn complete(s: &mut Scheduler, id: u64, sent: u64, done: u64) -> Vec<SyncEvent> {
    let mut ev = Vec::new();
    s.on_completion(
        &Completion {
            id,
            sent_ns: sent,
            done_ns: done,
        },
        done,
        &mut |e| ev.push(e),
    );
    ev
}

fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

#[test]
fn intermittent_release_is_exactly_the_extremum_minus_the_predicted_execution_time() {
    let mut s = sched(Mode::Intermittent);
    let t = 100 * MS;
    let f = sine(t);
    s.load(MOVE, t).unwrap();
    let e = f.extrema()[0];
    assert_eq!((e.t_ns, e.kind), (S, ExtremumKind::Max));
    // Prior L̂ = 0.5 s: release at 1 s − 0.5 s.
    let l_hat = s.latency().predict_ns(0);
    assert_eq!(l_hat, 500 * MS);
    assert_eq!(poll(&mut s, t, &f, true).0, Decision::WaitUntil(S - l_hat));
    // Just before: still waiting; at the instant: the move, to u = g − C[s] = g + d(s).
    assert_eq!(
        poll(&mut s, S - l_hat - 1, &f, true).0,
        Decision::WaitUntil(S - l_hat)
    );
    let goal = add(TARGET, f.displacement(S).unwrap());
    match poll(&mut s, S - l_hat, &f, true).0 {
        Decision::Send {
            cmd: ArmCommand::MoveCp { goal: g, .. },
            due_ns,
            timed,
        } => {
            assert_eq!(due_ns, S - l_hat);
            assert!(timed);
            assert_eq!(g, goal);
            assert!((g[0] - 0.01).abs() < 1e-12);
        }
        d => panic!("{d:?}"),
    }
    let mut ev = Vec::new();
    s.sent(S - l_hat, &mut |e| ev.push(e));
    assert!(matches!(
        ev[0],
        SyncEvent::Sent {
            extremum_ns: Some(S),
            ..
        }
    ));
    assert_eq!(s.counters().releases, 1);
}

#[test]
fn a_release_later_than_the_slack_is_deferred_to_the_next_extremum() {
    let mut s = sched(Mode::Intermittent);
    let f = sine(0);
    s.load(MOVE, 0).unwrap();
    let e = f.extrema()[0];
    let release = e.t_ns - 500 * MS;
    assert_eq!(poll(&mut s, 0, &f, true).0, Decision::WaitUntil(release));
    // The slack is the error model's (the point within 2 mm of its extremum), not the
    // estimator's window (1 mm here): longer.
    let slack = sine_slack_ns();
    assert!(slack > e.window_ns[1] - e.t_ns + 100 * MS);
    // Late by (nearly) the slack: still sent.
    let mut late_ok = s.clone();
    assert!(matches!(
        poll(&mut late_ok, release + slack - SLACK_RESOLUTION - 1, &f, true).0,
        Decision::Send { due_ns, .. } if due_ns == release
    ));
    // One nanosecond more: deferred, and the next extremum (the minimum at 3 s) is planned.
    let (d, ev) = poll(&mut s, release + slack + 1, &f, true);
    assert_eq!(d, Decision::WaitUntil(3 * S - 500 * MS));
    assert_eq!(
        ev,
        vec![SyncEvent::Deferred {
            step: 0,
            reason: DeferReason::Late,
            extremum_ns: Some(S),
            t_ns: release + slack + 1,
        }]
    );
    assert_eq!(s.counters().deferrals(DeferReason::Late), 1);
    // A later estimate that still lists the first extremum never brings it back.
    assert_eq!(
        poll(&mut s, release + slack + 2, &f, true).0,
        Decision::WaitUntil(3 * S - 500 * MS)
    );
    // An extremum out of reach when the step is loaded is skipped, not counted as late.
    let mut s2 = sched(Mode::Intermittent);
    s2.load(MOVE, 950 * MS).unwrap();
    assert_eq!(
        poll(&mut s2, 950 * MS, &sine(950 * MS), true).0,
        Decision::WaitUntil(3 * S - 500 * MS)
    );
    assert_eq!(s2.counters().skipped_unreachable, 1);
    assert_eq!(s2.counters().total_deferrals(), 0);
}

#[test]
fn execution_time_is_learned_per_length_bin_at_the_configured_quantile() {
    let c = SyncConfig {
        mode: Mode::None,
        latency: LatencyConfig {
            quantile: 0.9,
            memory: 100_000,
            ..LatencyConfig::default()
        },
        ..SyncConfig::default()
    };
    let mut s = Scheduler::new(&c, [0.0, 0.0, -0.1], [0.0, 0.0, -0.1]).unwrap();
    let f = sine(0);
    let mut now = 0;
    // Short hops (2 mm, bin 0) take 200..=399 ms; long ones (22 mm, bin 4) 600..=999 ms.
    for i in 0..2000u64 {
        // Back and forth, so the tool stays in the workspace box.
        let sign = if (i / 2) % 2 == 0 { 1.0 } else { -1.0 };
        let (delta, dur) = if i % 2 == 0 {
            ([0.002 * sign, 0.0, 0.0], 200 * MS + (i * 7919 % 200) * MS)
        } else {
            (
                [0.0, 0.022 * sign, 0.0],
                600 * MS + (i * 104_729 % 400) * MS,
            )
        };
        s.load(Step::Offset { delta }, now).unwrap();
        let (cmd, _) = send_now(&mut s, now, &f);
        complete(&mut s, cmd.id().unwrap(), now, now + dur);
        now += dur;
    }
    let lat = s.latency();
    assert_eq!(lat.move_bin(0.002), 0);
    assert_eq!(lat.move_bin(0.022), 4);
    assert_eq!(lat.samples(0), 1000);
    assert_eq!(lat.samples(4), 1000);
    // True 0.9 quantiles: 200 + 0.9·200 = 380 ms and 600 + 0.9·400 = 960 ms (within a bucket).
    let q0 = lat.predict_ns(0) as f64 / MS as f64;
    let q4 = lat.predict_ns(4) as f64 / MS as f64;
    assert!((q0 - 380.0).abs() <= 3.0, "{q0}");
    assert!((q4 - 960.0).abs() <= 3.0, "{q4}");
    // Untouched bins keep the prior.
    assert_eq!(lat.predict_ns(2), 500 * MS);
}

#[test]
fn nothing_is_released_unless_locked_fresh_and_the_arm_is_ready() {
    let mut s = sched(Mode::Intermittent);
    s.load(MOVE, 0).unwrap();
    let mut unlocked = sine(0);
    unlocked.locked = false;
    assert_eq!(poll(&mut s, 0, &unlocked, true).0, Decision::Wait);
    let mut ev = Vec::new();
    assert_eq!(
        s.poll::<SineForecast>(0, None, true, &mut |e| ev.push(e)),
        Decision::Wait
    );
    // Planned under lock, then the lock is lost when the release is due: deferred, not sent.
    assert_eq!(
        poll(&mut s, 0, &sine(0), true).0,
        Decision::WaitUntil(500 * MS)
    );
    let (d, ev) = poll(&mut s, 500 * MS, &unlocked, true);
    assert_eq!(d, Decision::Wait);
    assert!(matches!(
        ev[..],
        [SyncEvent::Deferred {
            reason: DeferReason::NotLocked,
            extremum_ns: Some(S),
            ..
        }]
    ));
    // A stale estimate (older than 2 s) counts as not locked.
    assert_eq!(
        poll(&mut s, 1_900 * MS, &sine(0), true).0,
        Decision::WaitUntil(2_500 * MS)
    );
    let (d, ev) = poll(&mut s, 2_500 * MS, &sine(0), true);
    assert_eq!(d, Decision::Wait);
    assert!(matches!(
        ev[..],
        [SyncEvent::Deferred {
            reason: DeferReason::StaleEstimate,
            ..
        }]
    ));
    // Arm not ready at the release: deferred to the next extremum.
    let f = sine(4 * S);
    let (d, ev) = poll(&mut s, 4_500 * MS, &f, false);
    assert_eq!(d, Decision::WaitUntil(6_500 * MS));
    assert!(matches!(
        ev[..],
        [SyncEvent::Deferred {
            reason: DeferReason::ArmNotReady,
            extremum_ns: Some(t),
            ..
        }] if t == 5 * S
    ));
    assert_eq!(s.counters().releases, 0);
    // Unsynchronised steps need only the arm.
    let mut n = sched(Mode::Intermittent);
    n.load(Step::Jaw { angle_rad: 0.5 }, 0).unwrap();
    assert_eq!(poll(&mut n, 0, &unlocked, false).0, Decision::Wait);
    assert!(matches!(
        poll(&mut n, 1, &unlocked, true).0,
        Decision::Send {
            cmd: ArmCommand::Jaw { angle_rad: 0.5, .. },
            ..
        }
    ));
    assert_eq!(n.counters().deferrals(DeferReason::ArmNotReady), 1);
}

#[test]
fn the_jaw_closes_at_the_extremum_or_late_within_the_error_model_or_the_move_is_redone() {
    let jaw_config = |initial_jaw_s| SyncConfig {
        latency: LatencyConfig {
            initial_jaw_s,
            ..LatencyConfig::default()
        },
        ..SyncConfig::default()
    };
    let f = sine(0);
    let e = f.extrema()[0];
    // Half-window = acos(0.9)/(π/2) ≈ 287 ms, so the whole window is ≈ 574 ms.
    assert!(e.window_ns[1] - e.t_ns < 300 * MS);
    // The jaw (0.3 s) is timed to close at the extremum: the move arrives 0.3 s before it
    // (the prior move time is 0.5 s).
    let mut s = Scheduler::new(&jaw_config(0.3), TARGET, TARGET).unwrap();
    s.load(CUT, 0).unwrap();
    let (d, _) = poll(&mut s, 0, &f, true);
    assert_eq!(d, Decision::WaitUntil(e.t_ns - 300 * MS - 500 * MS));
    // A 0.7 s jaw is longer than the whole window: the window is still used, the jaw
    // closing at the extremum (the release, 0.2 s before now, is within the slack).
    let mut s = Scheduler::new(&jaw_config(0.7), TARGET, TARGET).unwrap();
    s.load(CUT, 0).unwrap();
    let (d, ev) = poll(&mut s, 0, &f, true);
    assert!(
        matches!(
            d,
            Decision::Send {
                cmd: ArmCommand::MoveCp { .. },
                due_ns: 0,
                ..
            }
        ),
        "{d:?}"
    );
    assert!(ev.is_empty(), "{ev:?}");
    // A wider window (δ = 2 mm): half-window ≈ 410 ms, opening at ≈ 590 ms.
    let f = SineForecast::new(0, 0, 0.01, 0.25, 0.0, 0, 0.002, 6);
    let mut s = Scheduler::new(&jaw_config(0.2), TARGET, TARGET).unwrap();
    s.load(CUT, 0).unwrap();
    let e = f.extrema()[0];
    let (cmd, _) = send_now(&mut s, 500 * MS, &f);
    // Arrives early: the jaw waits to close at the extremum (0.2 s jaw prior).
    let start = e.t_ns - 200 * MS;
    complete(&mut s, cmd.id().unwrap(), 500 * MS, 550 * MS);
    assert_eq!(
        poll(&mut s, 550 * MS, &f, true).0,
        Decision::WaitUntil(start)
    );
    match poll(&mut s, start, &f, true).0 {
        Decision::Send {
            cmd: ArmCommand::Jaw { angle_rad, .. },
            due_ns,
            timed,
        } => {
            assert_eq!((angle_rad, due_ns, timed), (0.0, start, true));
        }
        d => panic!("{d:?}"),
    }
    // A move that lands late: the jaw still goes when the error model predicts the point
    // within the tolerance when the jaw has closed, past the window's end...
    let mut spill = Scheduler::new(&jaw_config(0.2), TARGET, TARGET).unwrap();
    spill.load(CUT, 0).unwrap();
    let (cmd, _) = send_now(&mut spill, 500 * MS, &f);
    let landed = e.t_ns + sine_slack_ns() - 200 * MS - SLACK_RESOLUTION - MS;
    complete(&mut spill, cmd.id().unwrap(), 500 * MS, landed);
    let (d, ev) = poll(&mut spill, landed, &f, true);
    assert!(
        matches!(
            d,
            Decision::Send {
                cmd: ArmCommand::Jaw { .. },
                ..
            }
        ),
        "{d:?} {ev:?}"
    );
    let narrow = SineForecast::new(0, 0, 0.01, 0.25, 0.0, 0, 0.001, 6);
    assert!(
        landed + 200 * MS > narrow.extrema()[0].window_ns[1],
        "the jaw closes after the 1 mm window"
    );
    // ...and goes back to planning at the next extremum when it would close too late.
    let mut s = Scheduler::new(&jaw_config(0.2), TARGET, TARGET).unwrap();
    s.load(CUT, 0).unwrap();
    let (cmd, _) = send_now(&mut s, 500 * MS, &f);
    let late = e.t_ns + sine_slack_ns() - 200 * MS + MS;
    complete(&mut s, cmd.id().unwrap(), 500 * MS, late);
    let (d, ev) = poll(&mut s, late, &f, true);
    assert_eq!(d, Decision::Wait);
    assert!(matches!(
        ev[..],
        [SyncEvent::Deferred {
            reason: DeferReason::ActionMissedWindow,
            ..
        }]
    ));
    // One duration is below min_samples: the prior still holds, the redo goes at
    // 3 s − 0.2 s − 0.5 s.
    assert_eq!(
        poll(&mut s, late + 1, &f, true).0,
        Decision::WaitUntil(2_300 * MS)
    );
    assert_eq!(s.latency().samples(s.latency().move_bin(0.01)), 1);
}

#[test]
fn full_mode_tracks_with_a_servo_ramp_and_never_a_move_cp() {
    let mut s = sched(Mode::Full);
    let f = sine(0);
    let t = 200 * MS;
    s.load(MOVE, t).unwrap();
    // The ramp starts at the last goal (TARGET) and ends on the target carried by the motion
    // one servo delay ahead; set-points every 10 ms, none of them a move_cp.
    let ahead = (cfg(Mode::Full).servo_lookahead_s * 1e9).round() as u64;
    let mut now = t;
    let mut sent = Vec::new();
    let done_at = loop {
        let (d, ev) = poll(&mut s, now, &f, true);
        if let Some(SyncEvent::StepDone { t_ns, .. }) = ev.last() {
            break *t_ns;
        }
        match d {
            Decision::Send {
                cmd: ArmCommand::ServoCp { goal, .. },
                due_ns,
                timed,
            } => {
                assert!(timed && due_ns == now, "{d:?}");
                s.sent(now, &mut |_| {});
                sent.push((now, goal));
                now += 10 * MS;
            }
            Decision::WaitUntil(next) => now = next,
            d => panic!("{d:?} at {now}"),
        }
        assert!(now < t + 10 * S, "never settled");
    };
    // The first set-point is the start (zero ramp speed), the last ones on the track.
    assert!((sent[0].1[0] - TARGET[0]).abs() < 1e-9, "{:?}", sent[0]);
    let (t_last, last) = *sent.last().unwrap();
    let track = add(TARGET, f.displacement(t_last + ahead).unwrap());
    assert!((last[0] - track[0]).abs() < 1e-9, "{last:?} vs {track:?}");
    // Each step of the ramp stays under the servo speed limit plus the target's own speed
    // (10 mm·π/2 s⁻¹).
    let v = cfg(Mode::Full).servo_speed_m_per_s + 0.01 * std::f64::consts::FRAC_PI_2;
    for w in sent.windows(2) {
        let dx = (w[1].1[0] - w[0].1[0]).abs() / 0.01;
        assert!(dx <= v * 1.01, "{dx} m/s");
    }
    // A servo_cp has no completion: the step ends one servo delay after the ramp.
    assert!(
        done_at >= t_last && done_at <= t_last + 10 * MS + ahead,
        "{done_at}"
    );
    assert_eq!(s.counters().servo_sent, sent.len() as u64);
    assert_eq!(s.counters().completions, 0);

    // A cut: the same ramp, aimed at where the point will be when the jaw has closed (the
    // arm stops tracking when the jaw takes over), then the jaw; no set-point while it acts.
    s.load(CUT, now).unwrap();
    // Nothing learned yet: the lead is the jaw's prior plus the servo delay.
    let lead = s.latency().predict_ns(s.latency().jaw_bin()) + ahead;
    let mut cut_points = Vec::new();
    let jaw = loop {
        match poll(&mut s, now, &f, true).0 {
            Decision::Send {
                cmd: ArmCommand::ServoCp { goal, .. },
                ..
            } => {
                s.sent(now, &mut |_| {});
                cut_points.push((now, goal));
            }
            Decision::Send { cmd, .. } => {
                s.sent(now, &mut |_| {});
                break cmd;
            }
            Decision::WaitUntil(next) => now = next,
            d => panic!("{d:?}"),
        }
    };
    assert!(
        matches!(jaw, ArmCommand::Jaw { angle_rad: 0.0, .. }),
        "{jaw:?}"
    );
    let (t_last, last) = *cut_points.last().unwrap();
    let at_close = add(TARGET, f.displacement(t_last + lead).unwrap());
    assert!(
        (last[0] - at_close[0]).abs() < 1e-9,
        "{last:?} vs {at_close:?}"
    );
    assert!(
        now >= cut_points[0].0 + ahead,
        "the jaw goes once the arm is on the track"
    );
    assert_eq!(poll(&mut s, now + 10 * MS, &f, true).0, Decision::Wait);
    let ev = complete(&mut s, jaw.id().unwrap(), now, now + 800 * MS);
    assert!(
        matches!(ev[1], SyncEvent::StepDone { step: 1, .. }),
        "{ev:?}"
    );
    // Lock lost while tracking: ticks are skipped, nothing is sent.
    s.load(MOVE, now + S).unwrap();
    let mut unlocked = f;
    unlocked.locked = false;
    let (d, _) = poll(&mut s, now + S, &unlocked, true);
    assert_eq!(d, Decision::Wait);
}

#[test]
fn none_mode_sends_targets_as_they_are_back_to_back() {
    let mut s = sched(Mode::None);
    let mut unlocked = sine(0);
    unlocked.locked = false;
    let targets = [[0.0, 0.0, -0.1], [0.0, 0.0025, -0.1], [0.0, 0.005, -0.1]];
    let mut now = 0;
    for (i, &target) in targets.iter().enumerate() {
        s.load(
            Step::Tissue {
                target,
                jaw_rad: None,
            },
            now,
        )
        .unwrap();
        // Motion and lock are ignored: sent at once, unchanged.
        let cmd = match poll(&mut s, now, &unlocked, true).0 {
            Decision::Send { cmd, due_ns, timed } => {
                assert_eq!((due_ns, timed), (now, false));
                cmd
            }
            d => panic!("{d:?}"),
        };
        s.sent(now, &mut |_| {});
        assert!(matches!(cmd, ArmCommand::MoveCp { goal, .. } if goal == target));
        let ev = complete(&mut s, cmd.id().unwrap(), now, now + 300 * MS);
        assert!(matches!(ev[1], SyncEvent::StepDone { step, .. } if step == i as u64));
        now += 300 * MS;
        assert!(s.is_idle());
    }
    assert_eq!(s.counters().releases, 3);
    assert_eq!(s.counters().completions, 3);
    // Bad inputs are refused, not acted on.
    assert!(
        s.load(
            Step::Fixed {
                goal: [f64::NAN, 0.0, 0.0]
            },
            now
        )
        .is_err()
    );
    let ev = complete(&mut s, 999, 0, 1);
    assert!(ev.is_empty());
    assert_eq!(s.counters().unmatched_completions, 1);
    s.load(
        Step::Offset {
            delta: [0.0, 0.0, 0.02],
        },
        now,
    )
    .unwrap();
    assert!(s.load(Step::Jaw { angle_rad: 0.0 }, now).is_err());
    let (cmd, _) = send_now(&mut s, now, &unlocked);
    assert!(matches!(cmd, ArmCommand::MoveCp { goal, .. } if (goal[2] + 0.08).abs() < 1e-12));
}

/// The cut of `sine`'s first maximum (1 s; window 0.713–1.287 s), its move sent at the
/// planned release (to arrive the 0.2 s jaw prior before the extremum, in the 0.5 s move
/// prior) and done at 0.8 s; the forecast then carries the observation of `seen` (capture
/// time 0.76 s).
fn cut_awaiting_the_jaw(seen: [f64; 6]) -> (Scheduler, SineForecast, u64) {
    let mut s = sched(Mode::Intermittent);
    s.load(CUT, 100 * MS).unwrap();
    let f = sine(100 * MS);
    assert_eq!(
        poll(&mut s, 100 * MS, &f, true).0,
        Decision::WaitUntil(300 * MS)
    );
    let (cmd, _) = send_now(&mut s, 300 * MS, &sine(300 * MS));
    let id = cmd.id().unwrap();
    complete(&mut s, id, 300 * MS, 800 * MS);
    let mut f = sine(780 * MS);
    f.latest = Some(LatestObservation {
        t_ns: 760 * MS,
        pose: seen,
        valid: 0x3f,
    });
    (s, f, 800 * MS)
}

fn truth_at(t_ns: u64) -> [f64; 6] {
    let d = sine(0).value(t_ns);
    [d[0], d[1], d[2], 0.0, 0.0, 0.0]
}

#[test]
fn the_gate_lets_through_an_action_whose_target_is_where_the_goal_assumed() {
    let (mut s, f, now) = cut_awaiting_the_jaw(truth_at(760 * MS));
    let (d, ev) = poll(&mut s, now, &f, true);
    assert!(
        matches!(
            d,
            Decision::Send {
                cmd: ArmCommand::Jaw { .. },
                ..
            }
        ),
        "{d:?}"
    );
    assert!(ev.is_empty(), "{ev:?}");
    assert_eq!(s.counters().holds, 0);
}

#[test]
fn the_gate_holds_an_action_whose_target_moved_and_defers_it_when_the_window_ends() {
    // The target was measured 6 mm off the prediction (across the motion), beyond the 4 mm
    // default tolerance.
    let mut seen = truth_at(760 * MS);
    seen[1] += 0.006;
    let (mut s, f, now) = cut_awaiting_the_jaw(seen);
    let (d, ev) = poll(&mut s, now, &f, true);
    // Held until the last moment the 0.2 s jaw still closes within the error model's slack.
    let last = S + sine_slack_ns() - 200 * MS;
    assert!(
        matches!(d, Decision::WaitUntil(t) if t <= last + 1 && t + SLACK_RESOLUTION >= last),
        "{d:?} {ev:?}"
    );
    match ev.as_slice() {
        [
            SyncEvent::Held {
                miss_m,
                extremum_ns,
                ..
            },
        ] => {
            assert!((miss_m - 0.006).abs() < 5e-4, "{miss_m}");
            assert_eq!(*extremum_ns, Some(S));
        }
        other => panic!("{other:?}"),
    }
    // Still off later in the window: held, counted once.
    let (d, ev) = poll(&mut s, 1_000 * MS, &f, true);
    assert!(
        matches!(d, Decision::WaitUntil(_)) && ev.is_empty(),
        "{d:?} {ev:?}"
    );
    assert_eq!(s.counters().holds, 1);
    // The slack can no longer hold the action: back to planning, for the next extremum.
    let (_, ev) = poll(&mut s, last + 1, &f, true);
    assert!(
        ev.iter().any(|e| matches!(
            e,
            SyncEvent::Deferred {
                reason: DeferReason::GateHeld,
                extremum_ns: Some(S),
                ..
            }
        )),
        "{ev:?}"
    );
    assert_eq!(s.counters().deferrals(DeferReason::GateHeld), 1);
    // The measured target back where it belongs (a later observation): the next window's
    // move is planned as usual.
    let (d, _) = poll(&mut s, last + 100 * MS, &sine(last + 100 * MS), true);
    assert!(matches!(d, Decision::WaitUntil(t) if t > 2 * S), "{d:?}");
}

/// Polls `s` until it sends or refuses, for up to 10 s; every set-point sent is committed.
fn until_refused(s: &mut Scheduler, mut now: u64, f: &SineForecast) -> (u64, Vec<SyncEvent>) {
    for _ in 0..10_000 {
        let (d, ev) = poll(s, now, f, true);
        if ev
            .iter()
            .any(|e| matches!(e, SyncEvent::GoalRefused { .. }))
        {
            assert_eq!(d, Decision::Wait, "nothing is sent with a refusal");
            return (now, ev);
        }
        match d {
            Decision::Send {
                cmd: ArmCommand::ServoCp { .. },
                ..
            } => {
                s.sent(now, &mut |_| {});
                now += 10 * MS;
            }
            Decision::WaitUntil(next) => now = next,
            d => panic!("{d:?} at {now}"),
        }
    }
    panic!("never refused");
}

#[test]
fn a_goal_beyond_the_maximum_correction_or_the_workspace_is_refused_before_sending() {
    // The 10 mm motion needs a 10 mm correction at the maximum: beyond a 5 mm bound.
    let bounded = |mode| SyncConfig {
        max_correction_m: 0.005,
        ..cfg(mode)
    };
    for mode in [Mode::Intermittent, Mode::Full] {
        let mut s = Scheduler::new(&bounded(mode), TARGET, TARGET).unwrap();
        s.load(MOVE, 0).unwrap();
        let (at, ev) = until_refused(&mut s, 0, &sine(0));
        let refused = ev
            .iter()
            .find(|e| matches!(e, SyncEvent::GoalRefused { .. }))
            .unwrap();
        let SyncEvent::GoalRefused {
            correction_m,
            reason,
            ..
        } = *refused
        else {
            unreachable!()
        };
        assert_eq!(reason, GoalRefusal::CorrectionTooLarge, "{mode:?}");
        assert!(correction_m > 0.005, "{mode:?}: {correction_m}");
        let line = refused.refusal_line().unwrap();
        assert!(line.contains("max_correction_m"), "{line}");
        assert!(s.is_halted() && s.counters().goals_refused == 1);
        // Halted: nothing more goes out, whatever the inputs.
        assert_eq!(poll(&mut s, at + S, &sine(at + S), true).0, Decision::Wait);
        assert_eq!(
            poll(&mut s, at + 3 * S, &sine(at + 3 * S), true).0,
            Decision::Wait
        );
    }
    // A fixed goal outside the workspace box.
    let mut s = sched(Mode::Intermittent);
    s.load(
        Step::Fixed {
            goal: [0.0, 0.0, -0.01],
        },
        0,
    )
    .unwrap();
    let (d, ev) = poll(&mut s, 0, &sine(0), true);
    assert_eq!(d, Decision::Wait);
    assert!(
        matches!(
            ev[..],
            [SyncEvent::GoalRefused {
                reason: GoalRefusal::OutsideWorkspace,
                ..
            }]
        ),
        "{ev:?}"
    );
    // Inside both bounds: sent as usual.
    let mut s = sched(Mode::Intermittent);
    s.load(Step::Fixed { goal: TARGET }, 0).unwrap();
    assert!(matches!(
        poll(&mut s, 0, &sine(0), true).0,
        Decision::Send { .. }
    ));
}

/// `sine` made at `now`, Locked or not, carrying an observation of the marker at rest (50 ms
/// old).
fn flickering(now: u64, locked: bool) -> SineForecast {
    let mut f = sine(now);
    f.locked = locked;
    f.latest = Some(LatestObservation {
        t_ns: now.saturating_sub(50 * MS),
        pose: [0.0; 6],
        valid: 0x3f,
    });
    f
}

/// Polls every 0.1 s from 0 (the step loaded at 0), the forecast Locked at the polls
/// `locked(k)`, until the first `move_cp`: its time and goal.
fn first_move(locked: impl Fn(u64) -> bool) -> Option<(u64, [f64; 3])> {
    let mut s = sched(Mode::Intermittent);
    s.load(CUT, 0).unwrap();
    (0..600u64).find_map(|k| {
        let now = k * 100 * MS;
        match poll(&mut s, now, &flickering(now, locked(k)), true).0 {
            Decision::Send {
                cmd: ArmCommand::MoveCp { goal, .. },
                ..
            } => Some((now, goal)),
            _ => None,
        }
    })
}

#[test]
fn an_estimate_locked_for_moments_only_falls_back_to_the_measured_target() {
    let after = (SyncConfig::default().observed_after_s * 1e9) as u64;
    // Locked at one poll every 5 s (each lock after the sine's extremum, its release ahead):
    // the last lock is never `observed_after_s` old, but the estimate is Locked far less than
    // half the time, so after `observed_after_s` the step moves to the measured target.
    let (t, goal) = first_move(|k| k % 50 == 0).expect("the step never moved");
    assert!((after..after + 500 * MS).contains(&t), "moved at {t} ns");
    assert!(
        (0..3).all(|i| (goal[i] - TARGET[i]).abs() < 1e-9),
        "{goal:?}"
    );
    // Never Locked: the same moment, as before.
    let (t, _) = first_move(|_| false).expect("the step never moved");
    assert!((after..after + 200 * MS).contains(&t), "moved at {t} ns");
}
