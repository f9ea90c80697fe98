//! The platform loop on the simulated clock: exact deadlines, overrun skipping and the
//! catch-up after it, a late wake-up serving the latest deadline passed, the ramp in from the drives' positions, the ramp home on a stop
//! request (ending at home), quick stop on a second request or a drive-side trip of the
//! safety latch, clamps and rate limits, and persistent IK faults.

use intersync::config::FirmwareConfig;
use intersync::kinematics::{Actuators, Pose};
use intersync::rt::clock::{Clock, SimClock};
use intersync::rt::controller::{ControllerTiming, LoopState, PlatformController, StopReason};
use intersync::rt::periodic::{LoopCounters, LoopEnd, PeriodicLoop, StopSignal};
use intersync::rt::sink::{SetpointSink, SinkError};
use intersync::rt::stats::CycleSample;
use intersync::safety::{Latch, Source};
use ringbuf::HeapRb;
use ringbuf::traits::{Consumer, Split};

const PERIOD_NS: u64 = 1_000_000;
const TIMING: ControllerTiming = ControllerTiming {
    period_s: 1e-3,
    stop_ramp_s: 0.5,
    ik_fault_timeout_s: 0.05,
};

/// Records every write; runs `hook(cycle)` inside the cycle, e.g. to make it slow.
struct Recorder<F: FnMut(usize)> {
    writes: Vec<(u64, Actuators)>,
    /// The first write from which quick stop was commanded.
    quick_stop_from: Option<usize>,
    hook: F,
}

impl<F: FnMut(usize)> SetpointSink for Recorder<F> {
    fn write(&mut self, t_ns: u64, setpoints: &Actuators) -> Result<(), SinkError> {
        (self.hook)(self.writes.len());
        self.writes.push((t_ns, *setpoints));
        Ok(())
    }

    fn quick_stop(&mut self) {
        self.quick_stop_from.get_or_insert(self.writes.len());
    }
}

fn sine(t: f64) -> Pose {
    Pose {
        x: 0.01 * (2.0 * std::f64::consts::PI * 0.5 * t).sin(),
        ..Pose::ZERO
    }
}

/// 1 cm of x at 0.5 Hz from rest: no clamp but where a deadline is skipped.
fn swing(t: f64) -> Pose {
    Pose {
        x: 0.005 * (1.0 - (2.0 * std::f64::consts::PI * 0.5 * t).cos()),
        ..Pose::ZERO
    }
}

struct Run {
    end: LoopEnd,
    writes: Vec<(u64, Actuators)>,
    quick_stop_from: Option<usize>,
    profile_start_ns: Option<u64>,
    samples: Vec<CycleSample>,
    counters: intersync::rt::periodic::CounterSnapshot,
    home: Actuators,
    state: LoopState,
}

fn run_with<C: Clock>(
    motion: impl Fn(f64) -> Pose,
    duration_ns: Option<u64>,
    stop: &StopSignal,
    clock: &C,
    hook: impl FnMut(usize),
) -> Run {
    run_from(None, motion, duration_ns, stop, &Latch::new(), clock, hook)
}

/// `run_with` from the drives' actual positions `start` (None: at home) and with `latch`.
fn run_from<C: Clock>(
    start: Option<Actuators>,
    motion: impl Fn(f64) -> Pose,
    duration_ns: Option<u64>,
    stop: &StopSignal,
    latch: &Latch,
    clock: &C,
    hook: impl FnMut(usize),
) -> Run {
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let mut controller = PlatformController::new(cfg.platform, cfg.limits, TIMING, motion).unwrap();
    if let Some(start) = start {
        controller = controller.starting_at(&start).unwrap();
    }
    let mut sink = Recorder {
        writes: Vec::new(),
        quick_stop_from: None,
        hook,
    };
    let (mut producer, mut consumer) = HeapRb::<CycleSample>::new(100_000).split();
    let counters = LoopCounters::default();
    let end = PeriodicLoop {
        clock,
        sink: &mut sink,
        samples: &mut producer,
        counters: &counters,
        stop,
        latch,
        heartbeat: None,
        period_ns: PERIOD_NS,
    }
    .run(&mut controller, duration_ns);
    let samples = std::iter::from_fn(|| consumer.try_pop()).collect();
    Run {
        end,
        writes: sink.writes,
        quick_stop_from: sink.quick_stop_from,
        profile_start_ns: controller.profile_start_ns(),
        samples,
        counters: counters.snapshot(),
        home: *controller.home(),
        state: controller.state(),
    }
}

#[test]
fn wakes_on_exact_deadlines_and_stops_after_the_duration() {
    let clock = SimClock::starting_at(7_000_000_123);
    let stop = StopSignal::default();
    let r = run_with(sine, Some(2_000 * PERIOD_NS), &stop, &clock, |_| {});
    assert_eq!(r.end, LoopEnd::Completed);
    let first = 7_000_000_123 + PERIOD_NS;
    for (k, (t, _)) in r.writes.iter().enumerate() {
        assert_eq!(*t, first + k as u64 * PERIOD_NS, "cycle {k}");
    }
    // Two seconds of motion (the sine is back at 0 m at t = 2 s but moving), then the ramp.
    assert!(r.writes.len() >= 2_000 + 500, "{}", r.writes.len());
    assert!(r.samples.iter().all(|s| s.latency_ns == 0 && s.missed == 0));
    assert_eq!(r.counters.cycles, r.samples.len() as u64);
    assert_eq!(r.writes.last().unwrap().1, r.home);
}

#[test]
fn an_overrun_is_counted_and_its_deadlines_skipped() {
    let clock = SimClock::starting_at(0);
    let stop = StopSignal::default();
    let slow = |cycle: usize| {
        if cycle == 10 {
            clock.advance(3 * PERIOD_NS + PERIOD_NS / 2);
        }
    };
    let r = run_with(sine, Some(100 * PERIOD_NS), &stop, &clock, slow);
    let t: Vec<u64> = r.writes.iter().map(|(t, _)| *t / PERIOD_NS).collect();
    assert_eq!(
        &t[8..13],
        &[9, 10, 11, 15, 16],
        "cycle 10 (deadline 11) overran by 3.5 periods"
    );
    assert_eq!(r.counters.missed_deadlines, 3);
    assert_eq!(r.samples[10].missed, 3);
    assert_eq!(r.samples[10].compute_ns, 3 * PERIOD_NS + PERIOD_NS / 2);
    assert!(
        r.samples
            .iter()
            .enumerate()
            .all(|(i, s)| i == 10 || s.missed == 0)
    );
}

#[test]
fn a_stop_request_ramps_home_smoothly_and_a_second_stops_at_once() {
    let clock = SimClock::starting_at(0);
    let stop = StopSignal::default();
    let r = run_with(sine, None, &stop, &clock, |cycle| {
        if cycle == 700 {
            stop.request();
        }
    });
    assert_eq!(r.end, LoopEnd::Stopped(StopReason::Requested));
    // Requested during cycle 700's write: the ramp starts with cycle 701 and lasts 0.5 s.
    assert!(
        (1_200..=1_205).contains(&r.writes.len()),
        "{}",
        r.writes.len()
    );
    assert_eq!(r.writes.last().unwrap().1, r.home);
    let leg0: Vec<f64> = r.writes.iter().map(|(_, q)| q[0]).collect();
    let max_step = leg0
        .windows(2)
        .skip(700)
        .map(|w| (w[1] - w[0]).abs())
        .fold(0.0, f64::max);
    assert!(
        max_step < 6.0 * 1e-3,
        "ramp steps stay under the velocity limit: {max_step}"
    );

    let clock = SimClock::starting_at(0);
    let stop = StopSignal::default();
    let r = run_with(sine, None, &stop, &clock, |cycle| {
        if cycle == 700 || cycle == 710 {
            stop.request();
        }
    });
    assert_eq!(r.end, LoopEnd::Stopped(StopReason::Immediate));
    // The second request (cycle 710's write) quick-stops from cycle 711 on: the setpoints
    // are held while quick stop goes out for the 0.5 s stop time, then the loop ends.
    assert_eq!(r.quick_stop_from, Some(711));
    assert!(
        (1_210..=1_212).contains(&r.writes.len()),
        "{}",
        r.writes.len()
    );
    let held = r.writes[710].1;
    assert!(r.writes[711..].iter().all(|(_, q)| *q == held));
    assert_eq!(r.state, LoopState::Stopped(StopReason::Immediate));
}

#[test]
fn too_fast_motion_is_clamped_and_rate_limited() {
    let clock = SimClock::starting_at(0);
    let stop = StopSignal::default();
    // A 15 mm step at t = 0.1 s: IK can reach it, the legs must not jump there.
    let step = |t: f64| Pose {
        z: if t < 0.1 { 0.0 } else { 0.015 },
        ..Pose::ZERO
    };
    let r = run_with(step, Some(400 * PERIOD_NS), &stop, &clock, |_| {});
    assert!(r.counters.clamps > 0);
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let (v_max, a_max) = (
        cfg.limits.max_velocity_per_s,
        cfg.limits.max_acceleration_per_s2,
    );
    let dt = 1e-3;
    for leg in 0..6 {
        let q: Vec<f64> = r.writes.iter().map(|(_, q)| q[leg]).collect();
        let v: Vec<f64> = q.windows(2).map(|w| (w[1] - w[0]) / dt).collect();
        assert!(
            v.iter().all(|v| v.abs() <= v_max + 1e-9),
            "leg {leg} velocity"
        );
        assert!(
            v.windows(2)
                .all(|w| (w[1] - w[0]).abs() <= a_max * dt + 1e-9),
            "leg {leg} acceleration"
        );
    }
    // It still gets there: 0.3 s after the step the legs are at the stepped pose.
    let target = cfg.platform.inverse(&step(1.0)).unwrap();
    let at = r.writes[399].1;
    assert!(
        (0..6).all(|i| (at[i] - target[i]).abs() < 1e-3),
        "{at:?} vs {target:?}"
    );
}

#[test]
fn a_brief_ik_fault_holds_and_recovers() {
    let clock = SimClock::starting_at(0);
    let stop = StopSignal::default();
    let glitch = |t: f64| {
        if (0.2..0.22).contains(&t) {
            Pose {
                x: 1.0,
                ..Pose::ZERO
            }
        } else {
            sine(t)
        }
    };
    let r = run_with(glitch, Some(500 * PERIOD_NS), &stop, &clock, |_| {});
    assert_eq!(r.end, LoopEnd::Completed);
    assert_eq!(r.counters.ik_faults, 20);
}

#[test]
fn a_persistent_ik_fault_ramps_home_and_stops() {
    let clock = SimClock::starting_at(0);
    let stop = StopSignal::default();
    let broken = |t: f64| {
        if t >= 0.3 {
            Pose {
                x: 1.0,
                ..Pose::ZERO
            }
        } else {
            sine(t)
        }
    };
    let r = run_with(broken, None, &stop, &clock, |_| {});
    assert_eq!(r.end, LoopEnd::Stopped(StopReason::PersistentIkFault));
    // Held from t = 0.3 s for the 50 ms timeout, then the 0.5 s ramp home.
    assert!(
        (51..=52).contains(&r.counters.ik_faults),
        "{}",
        r.counters.ik_faults
    );
    assert!((850..=855).contains(&r.writes.len()), "{}", r.writes.len());
    assert_eq!(r.writes.last().unwrap().1, r.home);
}

#[test]
fn a_drive_side_trip_quick_stops_and_holds() {
    let clock = SimClock::starting_at(0);
    let (stop, latch) = (StopSignal::default(), Latch::new());
    let r = run_from(None, sine, None, &stop, &latch, &clock, |cycle| {
        if cycle == 100 {
            latch.raise(Source::CanMonitor, "EMCY from a drive");
        }
    });
    assert_eq!(r.end, LoopEnd::Stopped(StopReason::DriveFault));
    assert_eq!(r.quick_stop_from, Some(101));
    assert!(
        (600..=602).contains(&r.writes.len()),
        "quick stop held for 0.5 s after cycle 100: {}",
        r.writes.len()
    );
    let held = r.writes[100].1;
    assert!(r.writes[101..].iter().all(|(_, q)| *q == held));
}

#[test]
fn a_trip_from_a_healthy_source_ramps_home() {
    let clock = SimClock::starting_at(0);
    let (stop, latch) = (StopSignal::default(), Latch::new());
    let r = run_from(None, sine, None, &stop, &latch, &clock, |cycle| {
        if cycle == 700 {
            latch.raise(Source::Estimator, "estimator thread panicked");
        }
    });
    assert_eq!(r.end, LoopEnd::Stopped(StopReason::SafetyFault));
    assert_eq!(r.quick_stop_from, None);
    assert_eq!(r.writes.last().unwrap().1, r.home);
    assert!(
        (1_200..=1_205).contains(&r.writes.len()),
        "{}",
        r.writes.len()
    );
}

/// Every leg's setpoints move at most `v_max` per period and change velocity by at most
/// `a_max` per period (a small tolerance for rounding).
fn assert_within_limits(writes: &[(u64, Actuators)], from: Actuators) {
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let (v_max, a_max) = (
        cfg.limits.max_velocity_per_s,
        cfg.limits.max_acceleration_per_s2,
    );
    let dt = 1e-3;
    for leg in 0..6 {
        let q: Vec<f64> = std::iter::once(from[leg])
            .chain(writes.iter().map(|(_, q)| q[leg]))
            .collect();
        let v: Vec<f64> = std::iter::once(0.0)
            .chain(q.windows(2).map(|w| (w[1] - w[0]) / dt))
            .collect();
        for (k, w) in v.windows(2).enumerate() {
            assert!(
                w[1].abs() <= v_max + 1e-6,
                "leg {leg} write {k}: v = {}",
                w[1]
            );
            assert!(
                (w[1] - w[0]).abs() <= a_max * dt + 1e-6,
                "leg {leg} write {k}: dv = {}",
                w[1] - w[0]
            );
        }
    }
}

#[test]
fn drives_away_from_home_are_ramped_in_before_the_profile_starts() {
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let home = cfg.platform.inverse(&Pose::ZERO).unwrap();
    // Horns powered on up to 1.2 rad away from home, both ways.
    let start: Actuators = std::array::from_fn(|i| home[i] + [1.2, -0.8, 0.3, -1.2, 0.0, 0.6][i]);
    let clock = SimClock::starting_at(0);
    let (stop, latch) = (StopSignal::default(), Latch::new());
    let r = run_from(
        Some(start),
        sine,
        Some(1_000 * PERIOD_NS),
        &stop,
        &latch,
        &clock,
        |_| {},
    );
    assert_eq!(r.end, LoopEnd::Completed);
    assert_within_limits(&r.writes, start);
    // 1.2 rad within 6 rad/s and 120 rad/s²: a smootherstep of ≥ 0.375 s, × 1.25.
    let p = r.profile_start_ns.expect("the profile started") / PERIOD_NS;
    assert!((468..=470).contains(&p), "profile t = 0 at cycle {p}");
    assert_eq!(
        r.writes[p as usize - 1].1,
        home,
        "at home when the profile starts"
    );
    // then the profile's second of motion and its ramp home
    assert!(r.writes.len() as u64 >= p + 1_000);
    assert_eq!(r.writes.last().unwrap().1, home);
}

#[test]
fn a_start_outside_the_actuator_range_is_refused() {
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let c = PlatformController::new(cfg.platform, cfg.limits, TIMING, sine).unwrap();
    let e = c
        .starting_at(&[0.0, 0.0, 1.6, 0.0, 0.0, 0.0])
        .err()
        .expect("1.6 rad is beyond the horn range");
    assert_eq!(
        e.to_string(),
        "leg 2: actual position 1.6 is outside the actuator range [-1.5707963267948966, 1.5707963267948966]; refusing to move it"
    );
}

#[test]
fn after_skipped_deadlines_the_legs_catch_up_within_the_limits() {
    // z at 0.1 m/s, fast enough that 4 periods of it are more than one period's worth of
    // the velocity limit: the catch-up must take several cycles.
    let rise = |t: f64| Pose {
        z: 0.1 * t.min(0.1),
        ..Pose::ZERO
    };
    let clock = SimClock::starting_at(0);
    let stop = StopSignal::default();
    let slow = |cycle: usize| {
        if cycle == 50 {
            clock.advance(3 * PERIOD_NS + PERIOD_NS / 2);
        }
    };
    let r = run_with(rise, Some(300 * PERIOD_NS), &stop, &clock, slow);
    assert_eq!(r.counters.missed_deadlines, 3);
    assert!(r.counters.clamps > 0, "the jump after the gap was limited");
    assert_within_limits(&r.writes, r.home);
}

/// The simulated clock, but the sleep to deadline `late_at` wakes `by_ns` after it (the RT
/// thread scheduled late, as on a loaded host).
struct LateWake {
    clock: SimClock,
    late_at: u64,
    by_ns: u64,
}

impl Clock for LateWake {
    fn now_ns(&self) -> u64 {
        self.clock.now_ns()
    }

    fn sleep_until(&self, deadline_ns: u64) {
        let late = if deadline_ns == self.late_at {
            self.by_ns
        } else {
            0
        };
        self.clock.sleep_until(deadline_ns + late);
    }
}

#[test]
fn a_late_wake_serves_the_latest_deadline_passed_and_the_legs_catch_up() {
    const LATE: u64 = 500;
    // Woken 1.5 periods after deadline 500, mid-swing: the cycle goes out after deadline
    // 501, so it must carry deadline 501's set-point (the old loop sent deadline 500's, a
    // period stale, then jumped two periods at once). The catch-up is the limiter's.
    let clock = LateWake {
        clock: SimClock::starting_at(0),
        late_at: LATE * PERIOD_NS,
        by_ns: PERIOD_NS + PERIOD_NS / 2,
    };
    let stop = StopSignal::default();
    let sent_at = std::cell::RefCell::new(Vec::new());
    let r = run_with(swing, Some(1_000 * PERIOD_NS), &stop, &clock, |_| {
        sent_at.borrow_mut().push(clock.now_ns())
    });
    assert_eq!(r.end, LoopEnd::Completed);
    let deadlines: Vec<u64> = r.writes.iter().map(|(t, _)| t / PERIOD_NS).collect();
    let at = LATE as usize - 1;
    assert_eq!(
        &deadlines[at - 2..at + 3],
        &[LATE - 2, LATE - 1, LATE + 1, LATE + 2, LATE + 3],
        "deadline {LATE} skipped"
    );
    for (k, ((t, _), at)) in r.writes.iter().zip(sent_at.borrow().iter()).enumerate() {
        assert!(
            *at >= *t && at - t < PERIOD_NS,
            "write {k} at {at} ns carries the set-point of deadline {t} ns: stale"
        );
    }
    assert_eq!(r.counters.missed_deadlines, 1);
    let late = &r.samples[at];
    assert_eq!((late.latency_ns, late.missed), (clock.by_ns, 1));
    // Each set-point is the IK at its deadline, but for the limiter's catch-up right after
    // the gap: a lag no larger than the legs' travel over the skipped period, gone within a
    // few cycles.
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let ik = |t_ns: u64| {
        let t_s = (t_ns - PERIOD_NS - r.profile_start_ns.unwrap()) as f64 * 1e-9;
        cfg.platform.inverse(&swing(t_s)).unwrap()
    };
    let skipped_travel = (0..6)
        .map(|i| (ik((LATE + 1) * PERIOD_NS)[i] - ik(LATE * PERIOD_NS)[i]).abs())
        .fold(0.0, f64::max);
    let lag: Vec<f64> = r.writes[..990]
        .iter()
        .map(|(t, q)| (0..6).map(|i| (q[i] - ik(*t)[i]).abs()).fold(0.0, f64::max))
        .collect();
    let off: Vec<usize> = (0..lag.len()).filter(|&k| lag[k] > 1e-12).collect();
    assert!(
        r.counters.clamps > 0 && !off.is_empty(),
        "a limited catch-up"
    );
    assert!(
        off.iter().all(|k| (at..at + 5).contains(k)),
        "off the IK only just after the gap: {off:?}"
    );
    assert!(
        lag.iter().all(|&l| l <= skipped_travel),
        "lag {:?} beyond the travel skipped, {skipped_travel}",
        &lag[at..at + 5]
    );
    assert_within_limits(&r.writes, r.home);
}

/// A sink that refuses every write in the given cycles with `error`.
struct Refusing {
    error: SinkError,
    cycles: std::ops::Range<usize>,
    seen: usize,
}

impl SetpointSink for Refusing {
    fn write(&mut self, _t_ns: u64, _setpoints: &Actuators) -> Result<(), SinkError> {
        self.seen += 1;
        if self.cycles.contains(&(self.seen - 1)) {
            Err(self.error)
        } else {
            Ok(())
        }
    }
}

fn run_refusing(error: SinkError) -> (LoopEnd, intersync::rt::periodic::CounterSnapshot) {
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let mut controller = PlatformController::new(cfg.platform, cfg.limits, TIMING, sine).unwrap();
    let mut sink = Refusing {
        error,
        cycles: 10..13,
        seen: 0,
    };
    let (mut producer, _consumer) = HeapRb::<CycleSample>::new(1_000).split();
    let (clock, counters, stop, latch) = (
        SimClock::starting_at(0),
        LoopCounters::default(),
        StopSignal::default(),
        Latch::new(),
    );
    let end = PeriodicLoop {
        clock: &clock,
        sink: &mut sink,
        samples: &mut producer,
        counters: &counters,
        stop: &stop,
        latch: &latch,
        heartbeat: None,
        period_ns: PERIOD_NS,
    }
    .run(&mut controller, Some(200 * PERIOD_NS));
    (end, counters.snapshot())
}

#[test]
fn sink_refusals_are_counted_and_bus_off_stops_the_platform() {
    let (end, c) = run_refusing(SinkError::QueueFull);
    assert_eq!(
        (end, c.queue_full, c.rejected, c.bus_off),
        (LoopEnd::Completed, 3, 0, 0)
    );
    let (end, c) = run_refusing(SinkError::Rejected);
    assert_eq!(
        (end, c.queue_full, c.rejected, c.bus_off),
        (LoopEnd::Completed, 0, 3, 0)
    );
    let (end, c) = run_refusing(SinkError::BusOff);
    assert_eq!(
        end,
        LoopEnd::Stopped(StopReason::DriveFault),
        "bus-off quick-stops"
    );
    assert!(c.bus_off >= 1);
}
