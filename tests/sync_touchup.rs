//! Intermittent mode's touch-up before the jaw (`[sync] touchup_max_m`), on the simulated
//! clock: applied from the latest observation, bounded, refused when the window leaves no
//! time for it.

use intersync::estimator::LatestObservation;
use intersync::sync::{
    ArmCommand, Completion, Decision, LatencyConfig, MeasuredPose, Mode, Scheduler, SineForecast,
    Step, SyncConfig,
};

const MS: u64 = 1_000_000;
const TARGET: [f64; 3] = [0.0, 0.01, -0.1];
const CUT: Step = Step::Tissue {
    target: TARGET,
    jaw_rad: Some(0.0),
};

/// 10 mm at 0.25 Hz on x: a maximum at 1 s (window about 0.71–1.29 s).
fn sine(now: u64) -> SineForecast {
    SineForecast::new(now, 0, 0.01, 0.25, 0.0, 0, 0.001, 6)
}

/// A 0.2 s jaw prior, a 0.2 s servo delay prior (the touch-up's lead) and touch-ups of up to
/// 4 mm.
fn cfg() -> SyncConfig {
    SyncConfig {
        mode: Mode::Intermittent,
        servo_lookahead_s: 0.2,
        touchup_max_m: 0.004,
        latency: LatencyConfig {
            initial_jaw_s: 0.2,
            ..LatencyConfig::default()
        },
        ..SyncConfig::default()
    }
}

fn poll(s: &mut Scheduler, now: u64, f: &SineForecast) -> Decision {
    s.poll(now, Some(f), true, &mut |_| {})
}

/// The cut at the maximum: the move released at 0.1 s (to arrive one servo delay before the
/// jaw's 0.8 s start, in the 0.5 s move prior) and done at `done_ns`; the forecast then
/// carries an observation 10 ms before, the target `off_y_m` across the motion from where
/// the prediction puts it. Returns the move's goal.
fn cut_moved(done_ns: u64, off_y_m: f64) -> (Scheduler, SineForecast, [f64; 3]) {
    let mut s = Scheduler::new(&cfg(), TARGET, TARGET).unwrap();
    s.load(CUT, 0).unwrap();
    assert_eq!(poll(&mut s, 0, &sine(0)), Decision::WaitUntil(100 * MS));
    let (goal, id) = match poll(&mut s, 100 * MS, &sine(100 * MS)) {
        Decision::Send {
            cmd: ArmCommand::MoveCp { goal, id },
            ..
        } => (goal, id),
        d => panic!("{d:?}"),
    };
    s.sent(100 * MS, &mut |_| {});
    let c = Completion {
        id,
        sent_ns: 100 * MS,
        done_ns,
    };
    s.on_completion(&c, done_ns, &mut |_| {});
    let seen_ns = done_ns - 10 * MS;
    let truth = sine(0).value(seen_ns);
    let mut f = sine(done_ns - 20 * MS);
    f.latest = Some(LatestObservation {
        t_ns: seen_ns,
        pose: [truth[0], truth[1] + off_y_m, truth[2], 0.0, 0.0, 0.0],
        valid: 0x3f,
    });
    (s, f, goal)
}

#[test]
fn the_touch_up_moves_the_goal_onto_the_measured_target_before_the_jaw() {
    let (mut s, f, moved_to) = cut_moved(550 * MS, 0.0015);
    // One servo delay before the jaw's start, not before.
    assert_eq!(poll(&mut s, 550 * MS, &f), Decision::WaitUntil(600 * MS));
    let goal = match poll(&mut s, 600 * MS, &f) {
        Decision::Send {
            cmd: ArmCommand::ServoCp { goal, .. },
            ..
        } => goal,
        d => panic!("expected the touch-up, got {d:?}"),
    };
    s.sent(600 * MS, &mut |_| {});
    // The 1.5 mm departure is corrected, across the motion (the goal at the extremum was the
    // move's).
    assert!(
        (goal[1] - moved_to[1] - 0.0015).abs() < 1e-4,
        "{goal:?} {moved_to:?}"
    );
    assert!((goal[0] - moved_to[0]).abs() < 1e-4 && (goal[2] - moved_to[2]).abs() < 1e-4);
    assert_eq!(s.counters().touchups, 1);
    // The jaw waits for the arm's measured pose on the set-point…
    let d = poll(&mut s, 700 * MS, &f);
    assert!(matches!(d, Decision::WaitUntil(t) if t > 800 * MS), "{d:?}");
    s.on_measured(MeasuredPose {
        t_ns: 750 * MS,
        position: goal,
    });
    // …then goes at its planned start, the gate passing it against the new goal.
    assert_eq!(poll(&mut s, 760 * MS, &f), Decision::WaitUntil(800 * MS));
    let d = poll(&mut s, 800 * MS, &f);
    assert!(
        matches!(
            d,
            Decision::Send {
                cmd: ArmCommand::Jaw { .. },
                due_ns,
                ..
            } if due_ns == 800 * MS
        ),
        "{d:?}"
    );
    assert_eq!(s.counters().holds, 0);
}

#[test]
fn a_departure_beyond_the_touch_ups_bound_is_left_to_the_gate() {
    let (mut s, f, _) = cut_moved(550 * MS, 0.006);
    assert_eq!(poll(&mut s, 550 * MS, &f), Decision::WaitUntil(600 * MS));
    // No set-point: the jaw's start is awaited, and there the gate holds the action.
    assert_eq!(poll(&mut s, 600 * MS, &f), Decision::WaitUntil(800 * MS));
    let d = poll(&mut s, 800 * MS, &f);
    assert!(matches!(d, Decision::WaitUntil(_)), "{d:?}");
    assert_eq!(s.counters().touchups, 0);
    assert_eq!(s.counters().holds, 1);
}

#[test]
fn the_touch_up_is_refused_when_the_window_leaves_no_servo_delay_for_it() {
    // Done at 1.05 s: a set-point sent now is on only at 1.25 s, past the jaw's last start
    // in the window (1 s + the 0.41 s slack − the 0.2 s jaw).
    let (mut s, f, _) = cut_moved(1_050 * MS, 0.0015);
    let d = poll(&mut s, 1_050 * MS, &f);
    assert!(
        matches!(
            d,
            Decision::Send {
                cmd: ArmCommand::Jaw { .. },
                ..
            }
        ),
        "the jaw at once, no touch-up: {d:?}"
    );
    assert_eq!(s.counters().touchups, 0);
    assert_eq!(s.counters().touchups_refused, 1);
}

#[test]
fn off_by_default_the_move_arrives_at_the_jaws_start_and_no_touch_up_is_sent() {
    let mut s = Scheduler::new(
        &SyncConfig {
            touchup_max_m: 0.0,
            ..cfg()
        },
        TARGET,
        TARGET,
    )
    .unwrap();
    s.load(CUT, 0).unwrap();
    // Released to arrive at 0.8 s, the jaw's start.
    assert_eq!(poll(&mut s, 0, &sine(0)), Decision::WaitUntil(300 * MS));
    assert_eq!(SyncConfig::default().touchup_max_m, 0.0);
}
