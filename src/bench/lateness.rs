//! The release-lateness bench: the real release thread on CLOCK_MONOTONIC (optionally
//! SCHED_FIFO, pinned, memory locked) cutting a line on a known sinusoid, against an
//! in-process loopback arm that completes each command after a fixed time. Reports how late
//! the timed releases left (p50, p99, max) and everything the scheduler counted.
//!
//! Helper threads stand in for the estimator (a fresh forecast every 100 ms), the task
//! driver (the cutting steps, repeated) and the arm; they run at normal priority.

use crate::rt::clock::{Clock, MonotonicClock, s_to_ns};
use crate::rt::setup::{RtReport, RtSettings, RtSetupError};
use crate::sync::arm::{ArmCommand, ArmPort, ArmSendError, Completion};
use crate::sync::config::{Mode, SyncConfig};
use crate::sync::forecast::SineForecast;
use crate::sync::scheduler::{Scheduler, SyncConfigError};
use crate::sync::servo_delay::MeasuredPose;
use crate::sync::step::Step;
use crate::sync::thread::{ReleaseInputs, ReleaseLoop, ReleaseReport};
use crate::tasks::{CuttingConfig, cutting_steps};
use ringbuf::HeapRb;
use ringbuf::traits::{Consumer, Observer, Producer, Split};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use thiserror::Error;

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct LatenessBench {
    pub sync: SyncConfig,
    pub cutting: CuttingConfig,
    pub duration_s: f64,
    /// The motion: a sine on x.
    pub motion_hz: f64,
    pub amplitude_m: f64,
    /// Low-velocity window half-height, m.
    pub delta_m: f64,
    /// Loopback arm: time to complete a move and a jaw command, s.
    pub arm_move_s: f64,
    pub arm_jaw_s: f64,
    /// RT setup of the release thread (`None`: a normal thread).
    pub rt: Option<RtSettings>,
}

impl Default for LatenessBench {
    fn default() -> Self {
        let mut sync = SyncConfig::default();
        // Priors at the loopback arm's times (a jaw prior above the 102 ms half-window would
        // make every cut miss its window until the jaw is learned).
        sync.latency.initial_move_s = 0.1;
        sync.latency.initial_jaw_s = 0.03;
        LatenessBench {
            sync,
            cutting: CuttingConfig::default(),
            duration_s: 30.0,
            motion_hz: 1.0,
            amplitude_m: 0.01,
            delta_m: 0.002,
            arm_move_s: 0.1,
            arm_jaw_s: 0.03,
            rt: Some(RtSettings {
                cpu: None,
                priority: 80,
                require_rt: false,
            }),
        }
    }
}

/// What the bench measured.
#[derive(Debug, Clone, PartialEq)]
pub struct LatenessBenchReport {
    pub mode: Mode,
    pub release: ReleaseReport,
    pub rt: RtReport,
}

impl LatenessBenchReport {
    /// One summary line, µs.
    pub fn line(&self) -> String {
        let l = &self.release.lateness;
        let c = &self.release.counters;
        format!(
            "mode {:?}: {} timed releases, lateness p50 {:.1} µs p99 {:.1} µs max {:.1} µs; \
             releases {} actions {} servo {} deferrals {} unreachable {} completions {}",
            self.mode,
            l.count,
            l.p50_ns as f64 / 1e3,
            l.p99_ns as f64 / 1e3,
            l.max_ns as f64 / 1e3,
            c.releases,
            c.actions,
            c.servo_sent,
            c.total_deferrals(),
            c.skipped_unreachable,
            c.completions,
        )
    }
}

#[derive(Debug, Error)]
pub enum BenchError {
    #[error(transparent)]
    Config(#[from] SyncConfigError),
    #[error("bench: {0}")]
    Invalid(String),
    #[error("cannot start a bench thread: {0}")]
    Spawn(#[from] std::io::Error),
    #[error(transparent)]
    Rt(#[from] RtSetupError),
    #[error("the release thread panicked")]
    Panicked,
}

/// The loopback arm's port: hands each command to the arm thread with its send time.
struct LoopbackPort {
    tx: ringbuf::HeapProd<(ArmCommand, u64)>,
}

impl ArmPort for LoopbackPort {
    fn send(&mut self, cmd: &ArmCommand) -> Result<(), ArmSendError> {
        self.tx
            .try_push((*cmd, MonotonicClock.now_ns()))
            .map_err(|_| ArmSendError::WouldBlock)
    }
}

fn spawn_named<F: FnOnce() + Send + 'static>(
    name: &str,
    f: F,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new().name(name.into()).spawn(f)
}

/// Runs the bench for `b.duration_s` of real time.
pub fn run_lateness_bench(b: &LatenessBench) -> Result<LatenessBenchReport, BenchError> {
    for (name, v, lo, hi) in [
        ("duration_s", b.duration_s, 0.1, 86_400.0),
        ("motion_hz", b.motion_hz, 0.01, 20.0),
        ("amplitude_m", b.amplitude_m, 1e-5, 1.0),
        ("delta_m", b.delta_m, 0.0, 1.0),
        ("arm_move_s", b.arm_move_s, 0.0, 10.0),
        ("arm_jaw_s", b.arm_jaw_s, 0.0, 10.0),
    ] {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            return Err(BenchError::Invalid(format!(
                "{name} = {v} is outside [{lo}, {hi}]"
            )));
        }
    }
    let steps = cutting_steps(&b.cutting);
    if steps.is_empty() {
        return Err(BenchError::Invalid(
            "the cutting configuration is invalid".into(),
        ));
    }
    let clock = Arc::new(MonotonicClock);
    let t0 = clock.now_ns();
    let scheduler = Scheduler::new(&b.sync, b.cutting.start_m, b.cutting.centre())?;
    let cap = b.sync.queue_capacity;
    let (mut f_tx, f_rx) = HeapRb::<SineForecast>::new(16).split();
    let (mut c_tx, c_rx) = HeapRb::<Completion>::new(cap).split();
    let (mut s_tx, s_rx) = HeapRb::<Step>::new(cap).split();
    let (e_tx, mut e_rx) = HeapRb::new(cap.max(1024)).split();
    let (a_tx, mut a_rx) = HeapRb::<(ArmCommand, u64)>::new(cap).split();
    let stop = Arc::new(AtomicBool::new(false));
    let helpers_stop = Arc::new(AtomicBool::new(false));
    let arm_ready = Arc::new(AtomicBool::new(true));

    let forecast = SineForecast::new(t0, 0, b.amplitude_m, b.motion_hz, 0.0, t0, b.delta_m, 8);
    let _ = f_tx.try_push(forecast);
    let mut helpers = Vec::new();
    let hs = Arc::clone(&helpers_stop);
    helpers.push(spawn_named("bench-estimator", move || {
        while !hs.load(Ordering::Acquire) {
            std::thread::sleep(Duration::from_millis(100));
            let _ = f_tx.try_push(forecast.remade_at(MonotonicClock.now_ns()));
        }
    })?);
    let hs = Arc::clone(&helpers_stop);
    helpers.push(spawn_named("bench-task", move || {
        let mut i = 0;
        while !hs.load(Ordering::Acquire) {
            while s_tx.vacant_len() > 0 {
                let _ = s_tx.try_push(steps[i % steps.len()]);
                i += 1;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    })?);
    let hs = Arc::clone(&helpers_stop);
    let (move_ns, jaw_ns) = (s_to_ns(b.arm_move_s), s_to_ns(b.arm_jaw_s));
    helpers.push(spawn_named("bench-arm", move || {
        let mut in_flight: Option<Completion> = None;
        while !hs.load(Ordering::Acquire) {
            while let Some((cmd, sent_ns)) = a_rx.try_pop() {
                let dur = match cmd {
                    ArmCommand::MoveCp { .. } => move_ns,
                    ArmCommand::Jaw { .. } => jaw_ns,
                    ArmCommand::ServoCp { .. } | ArmCommand::Hold => continue,
                };
                in_flight = cmd.id().map(|id| Completion {
                    id,
                    sent_ns,
                    done_ns: sent_ns + dur,
                });
            }
            if let Some(c) = in_flight
                && MonotonicClock.now_ns() >= c.done_ns
                && c_tx.try_push(c).is_ok()
            {
                in_flight = None;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    })?);

    let inputs = ReleaseInputs {
        forecasts: f_rx,
        completions: c_rx,
        steps: s_rx,
        // The loopback arm reports no pose: only the release timing is measured.
        measured: HeapRb::<MeasuredPose>::new(1).split().1,
        arm_ready,
        stop: Arc::clone(&stop),
    };
    let lp = ReleaseLoop::new(
        scheduler,
        inputs,
        LoopbackPort { tx: a_tx },
        e_tx,
        b.sync.poll_period_s,
    );
    let until = t0 + s_to_ns(b.duration_s);
    let handle = lp.spawn(Arc::clone(&clock), b.rt, Some(until))?;
    while !handle.is_finished() {
        while e_rx.try_pop().is_some() {}
        std::thread::sleep(Duration::from_millis(20));
    }
    let result = handle.join();
    helpers_stop.store(true, Ordering::Release);
    for h in helpers {
        let _ = h.join();
    }
    let (release, rt) = result.map_err(|_| BenchError::Panicked)??;
    Ok(LatenessBenchReport {
        mode: b.sync.mode,
        release,
        rt,
    })
}
