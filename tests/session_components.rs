//! The component life cycle and the one scheduler (`session::component`): start before
//! process, each started component stopped once (after a failure too), the schedule on a
//! simulated clock deterministic and paced by the earliest wake, a failing component ending
//! the trial with the release loop holding the arm; and both runtimes' lists from the one
//! assembly.

mod alloc_counter;

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, OnceLock};

use intersync::config::FirmwareConfig;
use intersync::record::ReleaseTap;
use intersync::rt::clock::{Clock, SimClock};
use intersync::session::assembly::{PIPELINE, Release, StepClock};
use intersync::session::component::{self, Component, ComponentError, Failure, Next};
use intersync::session::show::Show;
use intersync::session::{Stopped, Task, TrialSpec, realtime, run_trial, simulated};
use intersync::sim::settings::SimSettings;
use intersync::sync::{
    ArmCommand, ArmPort, ArmSendError, Completion, MeasuredPose, Mode, ReleaseInputs, ReleaseLoop,
    Scheduler, SineForecast, Step, SyncConfig, SyncEvent,
};
use intersync::tasks::{CuttingConfig, cutting_steps};
use ringbuf::HeapRb;
use ringbuf::traits::{Producer, Split};

type Log = Rc<RefCell<Vec<(&'static str, &'static str, u64)>>>;

/// A component that logs its calls: every `period` ns (`None`: each step), finished at
/// `finish_at`, failing at `fail_at` (process) or at its start.
struct Probe {
    name: &'static str,
    log: Log,
    period: Option<u64>,
    finish_at: Option<u64>,
    fail_at: Option<u64>,
    fail_start: bool,
}

impl Probe {
    fn new(name: &'static str, log: &Log, period: Option<u64>) -> Probe {
        Probe {
            name,
            log: Rc::clone(log),
            period,
            finish_at: None,
            fail_at: None,
            fail_start: false,
        }
    }

    fn next(&self, now: u64) -> Next {
        self.period.map_or(Next::EachStep, |p| Next::At(now + p))
    }
}

impl Component for Probe {
    fn name(&self) -> &'static str {
        self.name
    }

    fn start(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        self.log.borrow_mut().push((self.name, "start", now_ns));
        if self.fail_start {
            return Err(ComponentError::fault(self.name, "no socket"));
        }
        Ok(self.next(now_ns))
    }

    fn process(&mut self, now_ns: u64) -> Result<Next, ComponentError> {
        self.log.borrow_mut().push((self.name, "process", now_ns));
        if self.fail_at.is_some_and(|t| now_ns >= t) {
            return Err(ComponentError::stop(
                self.name,
                Stopped::ThreadEnded("probe thread".into()),
            ));
        }
        if self.finish_at.is_some_and(|t| now_ns >= t) {
            return Ok(Next::Finished);
        }
        Ok(self.next(now_ns))
    }

    fn stop(&mut self, now_ns: u64) -> Result<(), ComponentError> {
        self.log.borrow_mut().push((self.name, "stop", now_ns));
        Ok(())
    }
}

fn calls(log: &Log, name: &str, what: &str) -> Vec<u64> {
    log.borrow()
        .iter()
        .filter(|(n, w, _)| *n == name && *w == what)
        .map(|(_, _, t)| *t)
        .collect()
}

/// Pacers every 3 and 5 ns, a follower at each step, a finisher at 20 ns.
fn paced(log: &Log) -> Vec<Box<dyn Component>> {
    // Its first wake is at 20: it sets no pace before.
    let mut finisher = Probe::new("finisher", log, Some(20));
    finisher.finish_at = Some(20);
    vec![
        Box::new(Probe::new("three", log, Some(3))),
        Box::new(Probe::new("follower", log, None)),
        Box::new(Probe::new("five", log, Some(5))),
        Box::new(finisher),
    ]
}

#[test]
fn the_simulated_schedule_steps_to_the_earliest_wake_in_list_order_and_repeats() {
    let run = || {
        let log: Log = Rc::default();
        let clock = SimClock::starting_at(0);
        let ended = component::run(&mut paced(&log), &clock).unwrap();
        (ended, log.borrow().clone())
    };
    let (ended, log) = run();
    let log: Log = Rc::new(RefCell::new(log));
    // Every step is the earliest wake asked for (the first at the start, where the follower
    // runs): the union of both pacers' times up to 20; each pacer only at its own.
    let steps = calls(&log, "follower", "process");
    assert_eq!(steps, vec![0, 3, 5, 6, 9, 10, 12, 15, 18, 20]);
    assert_eq!(calls(&log, "three", "process"), vec![3, 6, 9, 12, 15, 18]);
    assert_eq!(calls(&log, "five", "process"), vec![5, 10, 15, 20]);
    // The finisher runs at its own wake (20) and ends the trial within that step: the step's
    // end is the earliest next wake of the others (21, from "three" at 18).
    assert_eq!(ended.at_ns, 20);
    assert_eq!(ended.step_end_ns, 21);
    // Within a step, list order.
    let at_15: Vec<_> = log
        .borrow()
        .iter()
        .filter(|(_, w, t)| *w == "process" && *t == 15)
        .map(|(n, _, _)| *n)
        .collect();
    assert_eq!(at_15, vec!["three", "follower", "five"]);
    // Deterministic: the same list, the same calls.
    assert_eq!(run().1, *log.borrow());
}

#[test]
fn every_component_starts_before_any_process_and_stops_once_in_reverse_order() {
    let log: Log = Rc::default();
    let clock = SimClock::starting_at(7);
    component::run(&mut paced(&log), &clock).unwrap();
    let log = log.borrow();
    let first_process = log.iter().position(|c| c.1 == "process").unwrap();
    let starts: Vec<_> = log.iter().filter(|c| c.1 == "start").map(|c| c.0).collect();
    assert_eq!(starts, vec!["three", "follower", "five", "finisher"]);
    assert!(log[..first_process].iter().all(|c| c.1 == "start"));
    let stops: Vec<_> = log.iter().filter(|c| c.1 == "stop").map(|c| c.0).collect();
    assert_eq!(stops, vec!["finisher", "five", "follower", "three"]);
    // Nothing after the stops.
    let first_stop = log.iter().position(|c| c.1 == "stop").unwrap();
    assert!(log[first_stop..].iter().all(|c| c.1 == "stop"));
}

#[test]
fn a_component_that_fails_ends_the_schedule_with_its_reason_and_everything_stopped_once() {
    let log: Log = Rc::default();
    let mut failing = Probe::new("failing", &log, Some(4));
    failing.fail_at = Some(8);
    let mut list: Vec<Box<dyn Component>> = vec![
        Box::new(Probe::new("before", &log, Some(2))),
        Box::new(failing),
        Box::new(Probe::new("after", &log, None)),
    ];
    let clock = SimClock::starting_at(0);
    let e = component::run(&mut list, &clock).unwrap_err();
    assert_eq!(e.component, "failing");
    assert_eq!(
        e.failure,
        Failure::Stop(Stopped::ThreadEnded("probe thread".into()))
    );
    for name in ["before", "failing", "after"] {
        assert_eq!(calls(&log, name, "stop"), vec![8], "{name}");
    }
    // The step of the failure went no further than the failing component.
    assert_eq!(calls(&log, "after", "process").last(), Some(&6));
    assert!(calls(&log, "before", "process").contains(&8));
}

#[test]
fn a_start_that_fails_stops_only_what_started() {
    let log: Log = Rc::default();
    let mut broken = Probe::new("broken", &log, Some(1));
    broken.fail_start = true;
    let mut list: Vec<Box<dyn Component>> = vec![
        Box::new(Probe::new("first", &log, Some(1))),
        Box::new(broken),
        Box::new(Probe::new("never", &log, Some(1))),
    ];
    let e = component::run(&mut list, &SimClock::starting_at(0)).unwrap_err();
    assert_eq!(e.to_string(), "broken: no socket");
    assert_eq!(calls(&log, "first", "stop"), vec![0]);
    assert!(calls(&log, "broken", "stop").is_empty());
    assert!(calls(&log, "never", "start").is_empty());
    assert!(log.borrow().iter().all(|c| c.1 != "process"));
}

#[test]
fn a_list_without_a_pace_is_refused_instead_of_spinning() {
    let log: Log = Rc::default();
    let mut list: Vec<Box<dyn Component>> = vec![Box::new(Probe::new("follower", &log, None))];
    let e = component::run(&mut list, &SimClock::starting_at(0)).unwrap_err();
    assert_eq!(e.component, "schedule");
    assert_eq!(calls(&log, "follower", "stop"), vec![0]);
}

/// The arm's last command, shared with the test (a mutex: sending allocates nothing).
#[derive(Clone, Default)]
struct SharedArm(Arc<Mutex<Option<ArmCommand>>>);

impl ArmPort for SharedArm {
    fn send(&mut self, cmd: &ArmCommand) -> Result<(), ArmSendError> {
        *self.0.lock().unwrap() = Some(*cmd);
        Ok(())
    }
}

type TestRelease = Release<
    SineForecast,
    ringbuf::HeapCons<SineForecast>,
    ringbuf::HeapCons<Completion>,
    ringbuf::HeapCons<Step>,
    ringbuf::HeapCons<MeasuredPose>,
    SharedArm,
>;

/// The release loop as a component, a cutting task queued and a forecast in, on `arm`.
fn release(arm: &SharedArm, report: &Arc<OnceLock<intersync::sync::ReleaseReport>>) -> TestRelease {
    let cfg = SyncConfig::default();
    let cut = CuttingConfig::default();
    let (mut s_tx, s_rx) = HeapRb::<Step>::new(64).split();
    for s in cutting_steps(&cut) {
        s_tx.try_push(s).unwrap();
    }
    let (mut f_tx, f_rx) = HeapRb::<SineForecast>::new(4).split();
    f_tx.try_push(SineForecast::new(0, 0, 0.01, 0.25, 0.0, 0, 0.002, 8))
        .unwrap();
    let (e_tx, _events) = HeapRb::<SyncEvent>::new(64).split();
    let ready = Arc::new(AtomicBool::new(true));
    let inputs = ReleaseInputs {
        forecasts: f_rx,
        completions: HeapRb::<Completion>::new(4).split().1,
        steps: s_rx,
        measured: HeapRb::<MeasuredPose>::new(1).split().1,
        arm_ready: Arc::clone(&ready),
        stop: Arc::new(AtomicBool::new(false)),
    };
    let scheduler = Scheduler::new(&cfg, cut.start_m, cut.centre()).unwrap();
    let lp = ReleaseLoop::new(scheduler, inputs, arm.clone(), e_tx, cfg.poll_period_s);
    let step = Arc::new(StepClock::default());
    let clock = ReleaseTap::off().clock(Arc::clone(&step), ready);
    Release::new(lp, step, clock, Arc::clone(report))
}

#[test]
fn a_failure_mid_step_stops_the_release_loop_with_the_arm_held() {
    let arm = SharedArm::default();
    let report = Arc::new(OnceLock::new());
    let log: Log = Rc::default();
    let mut failing = Probe::new("camera", &log, Some(1_000_000));
    failing.fail_at = Some(1_050_000_000);
    let mut list: Vec<Box<dyn Component>> =
        vec![Box::new(release(&arm, &report)), Box::new(failing)];
    let e = component::run(&mut list, &SimClock::starting_at(1_000_000_000)).unwrap_err();
    assert_eq!(e.component, "camera");
    // A step was active (the first move's): the release loop's stop held the arm.
    let report = report
        .get()
        .expect("the release loop reports when it stops");
    assert!(report.stopped_mid_step, "{report:?}");
    assert_eq!(*arm.0.lock().unwrap(), Some(ArmCommand::Hold));
}

#[test]
fn the_release_component_allocates_nothing_per_process() {
    let arm = SharedArm::default();
    let report = Arc::new(OnceLock::new());
    let mut r = release(&arm, &report);
    let clock = SimClock::starting_at(1_000_000_000);
    let mut next = r.start(clock.now_ns()).unwrap();
    let mut step = |next: Next| {
        if let Next::At(t) = next {
            clock.sleep_until(t);
        }
        r.process(clock.now_ns()).unwrap()
    };
    // Warm up (the first step is loaded), then count.
    for _ in 0..10 {
        next = step(next);
    }
    alloc_counter::watch();
    for _ in 0..20_000 {
        next = step(next);
    }
    alloc_counter::unwatch();
    assert_eq!(alloc_counter::allocations(), 0);
    assert!(matches!(next, Next::At(_)), "{next:?}");
    assert!(
        clock.now_ns() > 1_000_000_000 + 1_000_000_000,
        "time went on"
    );
}

struct Quiet;

impl Show for Quiet {
    fn line(&self, _: &str) {}
    fn message(&self, _: &str) {}
    fn status(&self, _: &str, _: &str) {}
    fn end_status(&self) {}
}

#[test]
fn both_runtimes_run_the_one_assembly() {
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let sim = SimSettings::embedded(&cfg).unwrap();
    let pipeline: Vec<_> = PIPELINE.iter().map(|p| p.name()).collect();
    for task in [Task::Cutting, Task::Debridement] {
        let spec = TrialSpec {
            task,
            mode: Mode::Intermittent,
            seed: 3,
            time_limit_s: 10.0,
        };
        let simulated = simulated::component_names(&cfg, &sim, &spec).unwrap();
        let realtime = realtime::component_names(&cfg, &sim, task, &Quiet).unwrap();
        assert_eq!(simulated, pipeline, "{task:?}");
        assert_eq!(realtime, simulated, "{task:?}");
    }
}

#[test]
fn a_simulated_trial_repeats_for_a_seed() {
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let sim = SimSettings::embedded(&cfg).unwrap();
    let spec = |seed| TrialSpec {
        task: Task::Cutting,
        mode: Mode::Intermittent,
        seed,
        time_limit_s: 60.0,
    };
    let a = run_trial(&cfg, &sim, &spec(5)).unwrap();
    let b = run_trial(&cfg, &sim, &spec(5)).unwrap();
    assert!(!a.cuts.is_empty(), "{a:?}");
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
    let c = run_trial(&cfg, &sim, &spec(6)).unwrap();
    assert_ne!(
        format!("{a:?}"),
        format!("{c:?}"),
        "another seed, other draws"
    );
}
