//! The release thread: the imperative shell around [`Scheduler`]. It sleeps to each release on
//! a [`Clock`] (absolute deadlines), sends through an [`ArmPort`], and measures how late each
//! timed release left (actual send − scheduled) into a fixed histogram.
//!
//! Real-time rules on this thread: after [`ReleaseLoop::new`] nothing allocates, locks, prints
//! or blocks except the deadline sleep and the port's non-blocking send. Inputs arrive through
//! [`Inbox`]es (SPSC rings, or the estimator's and the arm state's seqlocks through adapters:
//! forecasts, completions, steps and the arm's measured poses) and the ready and
//! stop flags are atomics; events leave through an SPSC ring (dropped and counted when full).

use super::arm::{ArmCommand, ArmPort, Completion};
use super::forecast::MotionForecast;
use super::scheduler::{Decision, LoadError, Scheduler, SyncCounters, SyncEvent};
use super::servo_delay::{MeasuredPose, ServoDelaySummary};
use super::step::Step;
use crate::rt::clock::{Clock, s_to_ns};
use crate::rt::setup::{RtReport, RtSettings, RtSetupError, make_current_thread_realtime};
use crate::rt::stats::Histogram;
use ringbuf::traits::{Consumer, Producer};
use ringbuf::{HeapCons, HeapProd};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Lateness histogram: 1 µs bins up to 50 ms (beyond is overflow; the maximum stays exact).
const LATENESS_BIN_NS: u64 = 1_000;
const LATENESS_BINS: usize = 50_000;

/// A non-blocking source of inputs.
pub trait Inbox<T> {
    /// The next input, if one is waiting.
    fn take(&mut self) -> Option<T>;
}

impl<T> Inbox<T> for HeapCons<T> {
    fn take(&mut self) -> Option<T> {
        self.try_pop()
    }
}

/// Everything the release thread reads.
pub struct ReleaseInputs<E, C, S, M> {
    /// New forecasts (the latest one wins).
    pub forecasts: E,
    pub completions: C,
    pub steps: S,
    /// The arm's measured poses (full mode learns its servo delay from them).
    pub measured: M,
    /// Set by the arm client while the arm is enabled, homed and error-free.
    pub arm_ready: Arc<AtomicBool>,
    /// Set to end the thread; it sends `Hold` if a step is active.
    pub stop: Arc<AtomicBool>,
}

/// Release lateness, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LatenessSummary {
    pub count: u64,
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub max_ns: u64,
    /// Releases later than the histogram span (50 ms).
    pub overflow: u64,
}

/// What a run of the release thread did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReleaseReport {
    pub counters: SyncCounters,
    pub lateness: LatenessSummary,
    /// Events dropped because the event ring was full.
    pub events_dropped: u64,
    /// Steps refused by the scheduler (non-finite values).
    pub steps_rejected: u64,
    /// Whether a step was still active when the thread stopped.
    pub stopped_mid_step: bool,
    /// Full mode's servo delay at the end.
    pub servo_delay: ServoDelaySummary,
}

/// The release thread's state; [`ReleaseLoop::run`] is its body.
pub struct ReleaseLoop<F, E, C, S, M, P> {
    scheduler: Scheduler,
    inputs: ReleaseInputs<E, C, S, M>,
    port: P,
    events: HeapProd<SyncEvent>,
    forecast: Option<F>,
    poll_ns: u64,
    lateness: Histogram,
    events_dropped: u64,
    steps_rejected: u64,
}

fn push_event(events: &mut HeapProd<SyncEvent>, dropped: &mut u64, e: SyncEvent) {
    if events.try_push(e).is_err() {
        *dropped += 1;
    }
}

impl<F, E, C, S, M, P> ReleaseLoop<F, E, C, S, M, P>
where
    F: MotionForecast + Copy,
    E: Inbox<F>,
    C: Inbox<Completion>,
    S: Inbox<Step>,
    M: Inbox<MeasuredPose>,
    P: ArmPort,
{
    /// Allocates everything the loop needs. `poll_period_s` bounds how long the thread sleeps
    /// before looking at its inputs again (the scheduler's config value).
    pub fn new(
        scheduler: Scheduler,
        inputs: ReleaseInputs<E, C, S, M>,
        port: P,
        events: HeapProd<SyncEvent>,
        poll_period_s: f64,
    ) -> Self {
        ReleaseLoop {
            scheduler,
            inputs,
            port,
            events,
            forecast: None,
            poll_ns: s_to_ns(poll_period_s).max(1),
            lateness: Histogram::new(LATENESS_BIN_NS, LATENESS_BINS),
            events_dropped: 0,
            steps_rejected: 0,
        }
    }

    pub fn scheduler(&self) -> &Scheduler {
        &self.scheduler
    }

    pub fn port(&self) -> &P {
        &self.port
    }

    /// The lateness of the timed releases so far.
    pub fn lateness(&self) -> LatenessSummary {
        LatenessSummary {
            count: self.lateness.count(),
            p50_ns: self.lateness.quantile_ns(0.5),
            p99_ns: self.lateness.quantile_ns(0.99),
            max_ns: self.lateness.max_ns(),
            overflow: self.lateness.overflow(),
        }
    }

    /// One pass: read the inputs, decide, and either send or sleep (to the release time or
    /// one poll period, whichever is sooner).
    pub fn cycle<K: Clock + ?Sized>(&mut self, clock: &K) {
        let now = clock.now_ns();
        while let Some(f) = self.inputs.forecasts.take() {
            self.forecast = Some(f);
        }
        while let Some(m) = self.inputs.measured.take() {
            self.scheduler.on_measured(m);
        }
        let (events, dropped) = (&mut self.events, &mut self.events_dropped);
        let mut sink = |e| push_event(events, dropped, e);
        while let Some(c) = self.inputs.completions.take() {
            self.scheduler.on_completion(&c, now, &mut sink);
        }
        if self.scheduler.is_idle()
            && let Some(step) = self.inputs.steps.take()
        {
            match self.scheduler.load(step, now) {
                Ok(()) => {}
                Err(LoadError::NotFinite | LoadError::Busy) => self.steps_rejected += 1,
            }
        }
        let ready = self.inputs.arm_ready.load(Ordering::Acquire);
        match self
            .scheduler
            .poll(now, self.forecast.as_ref(), ready, &mut sink)
        {
            Decision::Send { cmd, due_ns, timed } => {
                let t = clock.now_ns();
                match self.port.send(&cmd) {
                    Ok(()) => {
                        self.scheduler.sent(t, &mut sink);
                        if timed {
                            self.lateness.record(t.saturating_sub(due_ns));
                        }
                    }
                    Err(_) => {
                        self.scheduler.send_failed();
                        clock.sleep_until(now.saturating_add(self.poll_ns));
                    }
                }
            }
            Decision::WaitUntil(t) => clock.sleep_until(t.min(now.saturating_add(self.poll_ns))),
            Decision::Wait => clock.sleep_until(now.saturating_add(self.poll_ns)),
        }
    }

    /// Runs until the stop flag is set or, when given, the clock passes `until_ns`. Sends
    /// `Hold` when it stops with a step active.
    pub fn run<K: Clock + ?Sized>(&mut self, clock: &K, until_ns: Option<u64>) -> ReleaseReport {
        while !self.inputs.stop.load(Ordering::Acquire)
            && until_ns.is_none_or(|u| clock.now_ns() < u)
        {
            self.cycle(clock);
        }
        let stopped_mid_step = self.hold_if_active();
        self.report(stopped_mid_step)
    }

    /// The loop's safe stop: sends `Hold` if a step is active; whether one was.
    pub fn hold_if_active(&mut self) -> bool {
        let active = !self.scheduler.is_idle();
        if active && self.port.send(&ArmCommand::Hold).is_err() {
            self.scheduler.send_failed();
        }
        active
    }

    /// What the loop did so far (`stopped_mid_step`: what [`ReleaseLoop::hold_if_active`]
    /// said when it stopped).
    pub fn report(&self, stopped_mid_step: bool) -> ReleaseReport {
        ReleaseReport {
            counters: *self.scheduler.counters(),
            lateness: self.lateness(),
            events_dropped: self.events_dropped,
            steps_rejected: self.steps_rejected,
            stopped_mid_step,
            servo_delay: self.scheduler.servo_delay().summary(),
        }
    }
}

impl<F, E, C, S, M, P> ReleaseLoop<F, E, C, S, M, P>
where
    F: MotionForecast + Copy + Send + 'static,
    E: Inbox<F> + Send + 'static,
    C: Inbox<Completion> + Send + 'static,
    S: Inbox<Step> + Send + 'static,
    M: Inbox<MeasuredPose> + Send + 'static,
    P: ArmPort + Send + 'static,
{
    /// Starts the release thread: applies `rt` (affinity, mlockall, SCHED_FIFO) when given,
    /// then runs the loop on `clock`. The thread returns what [`ReleaseLoop::run`] reports,
    /// with the RT setup it got.
    pub fn spawn<K: Clock + 'static>(
        mut self,
        clock: Arc<K>,
        rt: Option<RtSettings>,
        until_ns: Option<u64>,
    ) -> std::io::Result<std::thread::JoinHandle<Result<(ReleaseReport, RtReport), RtSetupError>>>
    {
        std::thread::Builder::new()
            .name("intersync-release".into())
            .spawn(move || {
                let report = match rt {
                    Some(settings) => make_current_thread_realtime(&settings)?,
                    None => RtReport::default(),
                };
                Ok((self.run(clock.as_ref(), until_ns), report))
            })
    }
}
