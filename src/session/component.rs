//! One life cycle for every part of the pipeline, and the one scheduler both runtimes run a
//! trial's list with (copper-rs's tasks, ros2_control's read → update → write).
//!
//! A [`Component`] is constructed (`new`, by the assembly, `session::assembly`), started
//! once, processed at the times it asks for ([`Next`]) and stopped once, whatever ended the
//! trial; time is always a parameter (a component reads no clock). [`run`] schedules a list on
//! a [`Clock`]: it starts the components in list order, then repeatedly processes, in list
//! order, those due at the clock's time and sleeps the clock to the earliest time one asks
//! for, until one reports [`Next::Finished`] or fails; then it stops every started component
//! in reverse list order (the release loop before the arm and the camera it reads). On a
//! `SimClock` a sleep is a jump, so the schedule is deterministic and as fast as the CPU
//! allows (the simulated runtime); on CLOCK_MONOTONIC it is the real-time runtime's
//! supervisor thread. A part that must have its own thread (the release loop, SCHED_FIFO)
//! runs the same life cycle there through [`spawn_component`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use thiserror::Error;

use crate::rt::clock::Clock;
use crate::rt::setup::{RtReport, RtSettings, make_current_thread_realtime};
use crate::session::task::Stopped;

/// Steps in a row at one clock time before the schedule counts as stalled (no component
/// lets time pass).
pub const MAX_STEPS_AT_ONE_TIME: u32 = 10_000;

/// When a component next needs to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    /// At this time (at once when it is not later than the clock).
    At(u64),
    /// At every step of the schedule, whoever set its time: the component catches up to the
    /// step's time (a simulated peer, a tap) and sets no pace of its own.
    EachStep,
    /// The trial is over (done, or stopped for a reason the component has recorded).
    Finished,
}

impl Next {
    fn due(self, now_ns: u64) -> bool {
        match self {
            Next::At(t) => t <= now_ns,
            Next::EachStep => true,
            Next::Finished => false,
        }
    }
}

/// Why a component ends the trial early.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Failure {
    /// The trial must stop for this reason; the trial's outcome reports it (its safe state:
    /// the release loop holds the arm, the platform ramps home, SAFETY.md "Supervisor").
    #[error("{0}")]
    Stop(Stopped),
    /// The component's input (the configuration) is wrong: the trial has no outcome, only
    /// this error (after every component was stopped).
    #[error("{0}")]
    Input(String),
    /// The component could not run (a peer, the machine): the trial has no outcome, only
    /// this error (after every component was stopped).
    #[error("{0}")]
    Fault(String),
}

/// A component's error: which one, and why.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{component}: {failure}")]
pub struct ComponentError {
    pub component: &'static str,
    pub failure: Failure,
}

impl ComponentError {
    /// `component` stops the trial for `why`.
    pub fn stop(component: &'static str, why: Stopped) -> ComponentError {
        ComponentError {
            component,
            failure: Failure::Stop(why),
        }
    }

    /// `component`'s input is wrong, for `reason`.
    pub fn input(component: &'static str, reason: impl std::fmt::Display) -> ComponentError {
        ComponentError {
            component,
            failure: Failure::Input(reason.to_string()),
        }
    }

    /// `component` could not run, for `reason`.
    pub fn fault(component: &'static str, reason: impl std::fmt::Display) -> ComponentError {
        ComponentError {
            component,
            failure: Failure::Fault(reason.to_string()),
        }
    }
}

/// One part of the pipeline with the life cycle new → start → process… → stop.
pub trait Component {
    /// Its name in the assembly (`session::assembly::Part::name`).
    fn name(&self) -> &'static str;
    /// Acquires what it runs on (threads, sockets, first state) at `now_ns`; when to process.
    fn start(&mut self, now_ns: u64) -> Result<Next, ComponentError>;
    /// One step at `now_ns`; when to process next.
    fn process(&mut self, now_ns: u64) -> Result<Next, ComponentError>;
    /// Releases what it runs on (called once, after a failure too, if it started).
    fn stop(&mut self, now_ns: u64) -> Result<(), ComponentError>;
}

/// How a schedule ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ended {
    /// The time of the step in which a component finished.
    pub at_ns: u64,
    /// The end of that step: the earliest time another component asked to run next
    /// (`at_ns` if none), the time a simulated trial lasted to (the release loop's last
    /// sleep, as on a thread).
    pub step_end_ns: u64,
}

/// Runs `list` on `clock` until a component finishes (`Ok`) or fails (`Err`, after every
/// started component was stopped), as the module documentation says. An error of a `stop` is
/// returned when nothing failed before it, or only a [`Failure::Stop`] did (a stop that
/// failed means the trial has no outcome).
pub fn run<K: Clock + ?Sized>(
    list: &mut [Box<dyn Component + '_>],
    clock: &K,
) -> Result<Ended, ComponentError> {
    let mut next = Vec::with_capacity(list.len());
    let result = schedule(list, clock, &mut next);
    // Stop what started, in reverse order, each once.
    let now = clock.now_ns();
    let mut stopped = Ok(());
    for c in list[..next.len()].iter_mut().rev() {
        let r = c.stop(now);
        if stopped.is_ok() {
            stopped = r;
        }
    }
    match (result, stopped) {
        // A stop that could not be done outranks an orderly stop of the trial.
        (Err(e), Ok(()))
        | (
            Err(
                e @ ComponentError {
                    failure: Failure::Input(_) | Failure::Fault(_),
                    ..
                },
            ),
            Err(_),
        ) => Err(e),
        (Ok(_), Err(e)) | (Err(_), Err(e)) => Err(e),
        (Ok(ended), Ok(())) => Ok(ended),
    }
}

fn schedule<K: Clock + ?Sized>(
    list: &mut [Box<dyn Component + '_>],
    clock: &K,
    next: &mut Vec<Next>,
) -> Result<Ended, ComponentError> {
    for c in list.iter_mut() {
        let first = c.start(clock.now_ns())?;
        next.push(first);
    }
    let mut last = None;
    let mut still = 0u32;
    loop {
        let t = clock.now_ns();
        still = if last == Some(t) { still + 1 } else { 0 };
        if still > MAX_STEPS_AT_ONE_TIME {
            return Err(ComponentError::fault(
                "schedule",
                format!("time stopped advancing at {t} ns"),
            ));
        }
        last = Some(t);
        for i in 0..list.len() {
            if next[i].due(t) {
                next[i] = list[i].process(t)?;
                if next[i] == Next::Finished {
                    return Ok(Ended {
                        at_ns: t,
                        step_end_ns: earliest(next).map_or(t, |w| w.max(t)),
                    });
                }
            }
        }
        let Some(wake) = earliest(next) else {
            return Err(ComponentError::fault(
                "schedule",
                "no component asks for a time: nothing sets the pace",
            ));
        };
        if wake > t {
            clock.sleep_until(wake);
        }
    }
}

/// The earliest time a component asked for.
fn earliest(next: &[Next]) -> Option<u64> {
    next.iter()
        .filter_map(|n| match n {
            Next::At(t) => Some(*t),
            _ => None,
        })
        .min()
}

/// A component on its own thread `name`: [`RtSettings`] applied when given (affinity,
/// mlockall, SCHED_FIFO), started, processed at its times on `clock` (absolute sleeps) until it
/// finishes, fails or `stop` is set, then stopped. The thread hands the component back, with
/// its RT setup. Nothing here allocates after the start: a component that does not either is
/// as real-time as its `process`.
pub fn spawn_component<C, K>(
    name: &str,
    mut component: C,
    clock: Arc<K>,
    rt: Option<RtSettings>,
    stop: Arc<AtomicBool>,
) -> std::io::Result<JoinHandle<Result<(C, RtReport), ComponentError>>>
where
    C: Component + Send + 'static,
    K: Clock + 'static,
{
    std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            let report = match rt {
                Some(settings) => make_current_thread_realtime(&settings)
                    .map_err(|e| ComponentError::fault(component.name(), e))?,
                None => RtReport::default(),
            };
            let first = component.start(clock.now_ns())?;
            let result = on_thread(&mut component, first, clock.as_ref(), &stop);
            let stopped = component.stop(clock.now_ns());
            result.and(stopped)?;
            Ok((component, report))
        })
}

fn on_thread<C: Component, K: Clock + ?Sized>(
    c: &mut C,
    mut next: Next,
    clock: &K,
    stop: &AtomicBool,
) -> Result<(), ComponentError> {
    while !stop.load(Ordering::Acquire) {
        match next {
            Next::At(t) => clock.sleep_until(t),
            Next::Finished => return Ok(()),
            Next::EachStep => {
                return Err(ComponentError::fault(
                    c.name(),
                    "on its own thread a component must ask for its times",
                ));
            }
        }
        next = c.process(clock.now_ns())?;
    }
    Ok(())
}
