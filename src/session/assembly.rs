//! The one assembly of a trial: which parts, in which order ([`PIPELINE`]), and the parts both
//! runtimes run as they are ([`Deadline`], [`Release`]). Each runtime says how it makes each
//! part ([`Parts`]: its own peers, or thin adapters over the threads and sockets that talk to
//! the real ones) and gets its list from [`assemble`], which refuses a runtime that builds a
//! different part than asked.
//!
//! The order is the data flow of one step: the time limit; the camera and the estimator
//! (observations in, an estimate out); the arm (its reports in, its health to the release
//! loop); the scorer (contacts the arm completed → the task, which may queue the next steps);
//! the release loop (inputs → one decision); the supervisor (the loop's events and failed
//! commands → the task, the reasons to stop); the platform (its faults); the recorder (the
//! taps to the file). A part that must run before another in a step comes before it.

use std::cell::RefCell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};

use crate::record::tap::RecordedClock;
use crate::rt::clock::Clock;
use crate::session::component::{Component, ComponentError, Next};
use crate::session::supervisor::Supervisor;
use crate::sync::MotionForecast;
use crate::sync::{ArmPort, Completion, Inbox, MeasuredPose, ReleaseLoop, ReleaseReport, Step};

/// A part of the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// The trial's time limit.
    Deadline,
    /// The camera and the estimator it feeds.
    Vision,
    /// The dVRK arm and the client's link to it.
    Arm,
    /// Contacts → the task and its scores (against the platform's measured pose).
    Scorer,
    /// The release loop (the scheduler's shell).
    Release,
    /// The release loop's events → the task; why the trial stops.
    Supervisor,
    /// The Stewart platform: its faults.
    Platform,
    /// The MCAP recording's taps.
    Recorder,
}

/// The parts of a trial, in the order a step runs them.
pub const PIPELINE: [Part; 8] = [
    Part::Deadline,
    Part::Vision,
    Part::Arm,
    Part::Scorer,
    Part::Release,
    Part::Supervisor,
    Part::Platform,
    Part::Recorder,
];

impl Part {
    /// The component's name.
    pub fn name(self) -> &'static str {
        match self {
            Part::Deadline => "deadline",
            Part::Vision => "vision",
            Part::Arm => "arm",
            Part::Scorer => "scorer",
            Part::Release => "release",
            Part::Supervisor => "supervisor",
            Part::Platform => "platform",
            Part::Recorder => "recorder",
        }
    }
}

/// How a runtime makes each part (`new`: nothing starts before [`Component::start`]).
pub trait Parts<'a> {
    fn part(&mut self, part: Part) -> Result<Box<dyn Component + 'a>, ComponentError>;
}

/// The trial's component list, in [`PIPELINE`] order, from the runtime's `parts`.
pub fn assemble<'a>(
    parts: &mut impl Parts<'a>,
) -> Result<Vec<Box<dyn Component + 'a>>, ComponentError> {
    PIPELINE
        .iter()
        .map(|&part| {
            let c = parts.part(part)?;
            if c.name() != part.name() {
                return Err(ComponentError::fault(
                    "assembly",
                    format!(
                        "the runtime made `{}` for the part `{}`",
                        c.name(),
                        part.name()
                    ),
                ));
            }
            Ok(c)
        })
        .collect()
}

/// The trial's time limit: finishes the trial once the clock reaches it.
pub struct Deadline<'a> {
    pub supervisor: &'a RefCell<Supervisor>,
}

impl Component for Deadline<'_> {
    fn name(&self) -> &'static str {
        Part::Deadline.name()
    }

    fn start(&mut self, _now_ns: u64) -> Result<Next, ComponentError> {
        Ok(Next::At(self.supervisor.borrow().limit_ns()))
    }

    fn process(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        let mut s = self.supervisor.borrow_mut();
        Ok(if s.check_time(now_ns) {
            Next::Finished
        } else {
            Next::At(s.limit_ns())
        })
    }

    fn stop(&mut self, _now_ns: u64) -> Result<(), ComponentError> {
        Ok(())
    }
}

/// The release loop's clock inside one [`Component::process`]: the step's time, and the
/// deadline its sleep asked for (the component's next wake) instead of a sleep.
#[derive(Debug, Default)]
pub struct StepClock {
    now: AtomicU64,
    wake: AtomicU64,
}

impl Clock for StepClock {
    fn now_ns(&self) -> u64 {
        self.now.load(Ordering::Relaxed)
    }

    fn sleep_until(&self, deadline_ns: u64) {
        self.wake.store(deadline_ns, Ordering::Relaxed);
    }
}

/// The release loop as a component: one [`ReleaseLoop::cycle`] per process, its sleep the
/// next wake (a cycle that sends runs again at once, as on its thread); stopping holds the
/// arm if a step is active and leaves the loop's report in `report`. Allocation-free after
/// `new`, so it runs on the release thread (`spawn_component`) as on the simulated schedule.
pub struct Release<F, E, C, S, M, P> {
    lp: ReleaseLoop<F, E, C, S, M, P>,
    step: Arc<StepClock>,
    clock: RecordedClock<Arc<StepClock>>,
    report: Arc<OnceLock<ReleaseReport>>,
}

impl<F, E, C, S, M, P> Release<F, E, C, S, M, P> {
    /// `lp` on the step clock `step`, which `clock` records (the release tap's clock around it).
    pub fn new(
        lp: ReleaseLoop<F, E, C, S, M, P>,
        step: Arc<StepClock>,
        clock: RecordedClock<Arc<StepClock>>,
        report: Arc<OnceLock<ReleaseReport>>,
    ) -> Self {
        Release {
            lp,
            step,
            clock,
            report,
        }
    }
}

impl<F, E, C, S, M, P> Component for Release<F, E, C, S, M, P>
where
    F: MotionForecast + Copy,
    E: Inbox<F>,
    C: Inbox<Completion>,
    S: Inbox<Step>,
    M: Inbox<MeasuredPose>,
    P: ArmPort,
{
    fn name(&self) -> &'static str {
        Part::Release.name()
    }

    fn start(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        Ok(Next::At(now_ns))
    }

    fn process(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        self.step.now.store(now_ns, Ordering::Relaxed);
        self.step.wake.store(now_ns, Ordering::Relaxed);
        self.lp.cycle(&self.clock);
        Ok(Next::At(self.step.wake.load(Ordering::Relaxed)))
    }

    fn stop(&mut self, now_ns: u64) -> Result<(), ComponentError> {
        self.step.now.store(now_ns, Ordering::Relaxed);
        let mid_step = self.lp.hold_if_active();
        // Stopped once: the slot is empty.
        let _ = self.report.set(self.lp.report(mid_step));
        Ok(())
    }
}
