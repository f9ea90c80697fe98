//! Intermittent scheduling on irregular windows, on simulated time: a window is chosen by its
//! expected error (how far the predicted target moves over the extremum time's uncertainty),
//! so a vague forecast's window and a sharp end-inhale peak are passed over for a later,
//! better window, and the end-exhale dwell of an asymmetric breath is preferred.

use intersync::estimator::{Extremum, ExtremumKind};
use intersync::sync::{
    ArmCommand, Decision, DeferReason, LatencyConfig, Mode, MotionForecast, Scheduler, Step,
    SyncConfig, SyncEvent,
};
use std::f64::consts::PI;

const S: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;
const TARGET: [f64; 3] = [0.0, 0.01, -0.1];
const CUT: Step = Step::Tissue {
    target: TARGET,
    jaw_rad: Some(0.0),
};
const AMPLITUDE_M: f64 = 0.01;
const FREQUENCY_HZ: f64 = 0.25;

/// Breathing on x at 0.25 Hz with 10 mm amplitude: a sine, or Lujan's asymmetric breath
/// A − 2A·cos⁶(πft) (sharp end-inhale minima at t = 0, 4 s, …; flat end-exhale maxima at
/// 2 s, 6 s, …), with given extrema (their times exact, their σ as set).
struct Breath {
    made_ns: u64,
    lujan: bool,
    extrema: Vec<Extremum>,
}

impl Breath {
    fn x(&self, t_ns: u64) -> f64 {
        let t = t_ns as f64 * 1e-9;
        if self.lujan {
            AMPLITUDE_M - 2.0 * AMPLITUDE_M * (PI * FREQUENCY_HZ * t).cos().powi(6)
        } else {
            AMPLITUDE_M * (2.0 * PI * FREQUENCY_HZ * t).sin()
        }
    }

    /// Extrema at `times` (s), each with its time σ (s).
    fn new(made_ns: u64, lujan: bool, times: &[(f64, f64)]) -> Breath {
        let mut b = Breath {
            made_ns,
            lujan,
            extrema: Vec::new(),
        };
        for &(t_s, std_s) in times {
            let t_ns = (t_s * 1e9) as u64;
            let position = b.x(t_ns);
            b.extrema.push(Extremum {
                t_ns,
                kind: if position > 0.0 {
                    ExtremumKind::Max
                } else {
                    ExtremumKind::Min
                },
                position,
                t_std_s: std_s,
                window_ns: [t_ns - 100 * MS, t_ns + 100 * MS],
            });
        }
        b
    }
}

impl MotionForecast for Breath {
    fn made_ns(&self) -> u64 {
        self.made_ns
    }
    fn is_locked(&self) -> bool {
        true
    }
    fn extrema(&self) -> &[Extremum] {
        &self.extrema
    }
    fn mean_pose(&self) -> [f64; 6] {
        [0.0; 6]
    }
    fn pose(&self, t_ns: u64) -> Option<[f64; 6]> {
        Some([self.x(t_ns), 0.0, 0.0, 0.0, 0.0, 0.0])
    }
}

/// The defaults (2 mm action tolerance, 3 mm window tolerance), with a 0.2 s jaw and a 0.5 s
/// move prior.
fn sched() -> Scheduler {
    let cfg = SyncConfig {
        mode: Mode::Intermittent,
        latency: LatencyConfig {
            initial_jaw_s: 0.2,
            ..LatencyConfig::default()
        },
        ..SyncConfig::default()
    };
    Scheduler::new(&cfg, TARGET, TARGET).unwrap()
}

/// Polls at every time the scheduler names from `t0` until it sends, the forecast made anew
/// at each poll; the extremum the move aims at, the goal, and the events on the way.
fn first_move(mut f: Breath, t0: u64) -> (u64, [f64; 3], Vec<SyncEvent>) {
    let mut s = sched();
    s.load(CUT, t0).unwrap();
    let mut events = Vec::new();
    let mut now = t0;
    for _ in 0..20 {
        f.made_ns = now;
        match s.poll(now, Some(&f), true, &mut |e| events.push(e)) {
            Decision::WaitUntil(t) => now = t,
            Decision::Send {
                cmd: ArmCommand::MoveCp { goal, .. },
                ..
            } => {
                s.sent(now, &mut |e| events.push(e));
                let Some(&SyncEvent::Sent {
                    extremum_ns: Some(e),
                    ..
                }) = events.last()
                else {
                    panic!("{events:?}")
                };
                return (e, goal, events);
            }
            d => panic!("at {now}: {d:?}"),
        }
    }
    panic!("no move: {events:?}")
}

fn uncertain(events: &[SyncEvent]) -> Vec<u64> {
    events
        .iter()
        .filter_map(|e| match *e {
            SyncEvent::Deferred {
                reason: DeferReason::Uncertain,
                extremum_ns,
                ..
            } => extremum_ns,
            _ => None,
        })
        .collect()
}

#[test]
fn the_window_with_the_lower_expected_error_is_chosen() {
    // A sine: the max at 5 s predicted with σ = 0.6 s (the point moves 4.1 mm from the
    // extremum within 1σ, beyond the 3 mm window tolerance), the min at 7 s with σ = 0.1 s
    // (0.1 mm).
    let vague_first = Breath::new(4 * S, false, &[(5.0, 0.6), (7.0, 0.1)]);
    let (e, goal, events) = first_move(vague_first, 4 * S);
    assert_eq!(e, 7 * S, "{events:?}");
    assert_eq!(uncertain(&events), vec![5 * S]);
    assert!((goal[0] + AMPLITUDE_M).abs() < 1e-9, "{goal:?}");
    // Both certain: the first is taken.
    let both = Breath::new(4 * S, false, &[(5.0, 0.1), (7.0, 0.1)]);
    let (e, _, events) = first_move(both, 4 * S);
    assert_eq!(e, 5 * S);
    assert!(uncertain(&events).is_empty(), "{events:?}");
}

#[test]
fn the_end_exhale_dwell_is_preferred_over_a_sharp_end_inhale_peak() {
    // Lujan's breath with the same σ = 0.3 s on every extremum: within 0.3 s the point moves
    // 3.1 mm from the sharp end-inhale minimum at 4 s and 0.003 mm from the end-exhale
    // maximum at 6 s.
    let f = Breath::new(3 * S, true, &[(4.0, 0.3), (6.0, 0.3), (8.0, 0.3)]);
    let (e, goal, events) = first_move(f, 3 * S);
    assert_eq!(e, 6 * S, "{events:?}");
    assert_eq!(uncertain(&events), vec![4 * S]);
    assert!((goal[0] - AMPLITUDE_M).abs() < 1e-9, "{goal:?}");
    // A sine's minimum with the same σ moves 1.1 mm: it qualifies, so the choice above is
    // the shape's, not the kind's.
    let sine = Breath::new(6 * S, false, &[(7.0, 0.3)]);
    let (e, _, events) = first_move(sine, 6 * S);
    assert_eq!(e, 7 * S);
    assert!(uncertain(&events).is_empty(), "{events:?}");
}

/// Polls a step for `for_s` from `t0`, the forecast from `forecast(now)` at each poll, and
/// returns every event and whether anything was sent.
fn wait_for_a_window(
    mut s: Scheduler,
    t0: u64,
    for_s: u64,
    forecast: impl Fn(u64) -> Breath,
) -> (Scheduler, Vec<SyncEvent>, bool) {
    s.load(CUT, t0).unwrap();
    let mut events = Vec::new();
    let mut now = t0;
    let mut sent = false;
    while now < t0 + for_s * S {
        let f = forecast(now);
        match s.poll(now, Some(&f), true, &mut |e| events.push(e)) {
            Decision::WaitUntil(t) => now = t.max(now + MS),
            Decision::Send { .. } => {
                sent = true;
                break;
            }
            d => panic!("at {now}: {d:?}"),
        }
    }
    (s, events, sent)
}

/// The sine's next `n` extrema after `now_ns` (at 1 s, 3 s, 5 s, …), each with time σ
/// `std_s`.
fn extrema_after(now_ns: u64, n: u64, std_s: f64) -> Vec<(f64, f64)> {
    let first = now_ns.saturating_sub(S) / (2 * S) + 1;
    (first..first + n)
        .map(|k| (k as f64 * 2.0 + 1.0, std_s))
        .collect()
}

fn no_window_events(events: &[SyncEvent]) -> Vec<(u64, u64, Option<DeferReason>)> {
    events
        .iter()
        .filter_map(|e| match *e {
            SyncEvent::NoWindow {
                since_ns,
                t_ns,
                reason,
                ..
            } => Some((since_ns, t_ns, reason)),
            _ => None,
        })
        .collect()
}

#[test]
fn a_step_with_no_qualifying_window_is_reported_once_with_its_reason() {
    // Every extremum of a sine predicted with σ = 0.6 s (4.1 mm of expected error, over the
    // 3 mm window tolerance): no window qualifies. Reported after 10 s, once, as Uncertain;
    // the measured-target fallback is pushed past the test.
    let cfg = SyncConfig {
        mode: Mode::Intermittent,
        no_window_report_s: 10.0,
        observed_after_s: 600.0,
        ..SyncConfig::default()
    };
    let vague = |now: u64| Breath::new(now, false, &extrema_after(now, 4, 0.6));
    let t0 = 4 * S;
    let s = Scheduler::new(&cfg, TARGET, TARGET).unwrap();
    let (s, events, sent) = wait_for_a_window(s, t0, 40, vague);
    assert!(!sent, "{events:?}");
    let reported = no_window_events(&events);
    assert_eq!(reported.len(), 1, "{reported:?}");
    let (since_ns, t_ns, reason) = reported[0];
    assert_eq!(since_ns, t0);
    assert!(
        (t0 + 10 * S..t0 + 11 * S).contains(&t_ns),
        "reported at {t_ns} ns, 10 s after {t0}"
    );
    assert_eq!(reason, Some(DeferReason::Uncertain));
    assert_eq!(s.counters().no_window, 1);
    assert!(
        uncertain(&events).len() >= 10,
        "the windows were passed over as they came"
    );

    // A sharp forecast of the same sine: the step goes in its first window, nothing reported.
    let sharp = |now: u64| Breath::new(now, false, &extrema_after(now, 4, 0.1));
    let s = Scheduler::new(&cfg, TARGET, TARGET).unwrap();
    let (s, events, sent) = wait_for_a_window(s, t0, 40, sharp);
    assert!(sent, "{events:?}");
    assert!(no_window_events(&events).is_empty(), "{events:?}");
    assert_eq!(s.counters().no_window, 0);
}
