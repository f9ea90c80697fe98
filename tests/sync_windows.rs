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
