//! The trial's decisions, written once for both runtimes: what the release loop's events do
//! to the task, when a contact (cut or grasp) is scored and against which platform pose, why
//! the trial stops (arm health, command failures, refused goals, the time limit, a stop the
//! runtime reports) and what it reports when it ends ([`Outcome`]).
//!
//! Pure: no clock, no thread, no I/O. Each runtime feeds it facts with their times (the
//! real-time runtime on CLOCK_MONOTONIC, the simulated one on its `SimClock`) and the platform
//! pose through [`PlatformView`]; the supervisor owns the task driver and the producer end of
//! the release loop's step ring (the consumer goes to the release loop).
//!
//! Order: the task hears of each contact only once the platform's pose around its instant is
//! known ([`PlatformView::at`] says when), and of the steps done after it only after that; a
//! release-loop `Sent` reaches the task at once. Once the trial has stopped no contact is
//! scored any more.

use std::collections::VecDeque;

use ringbuf::traits::Split;
use ringbuf::{HeapCons, HeapProd, HeapRb};
use serde::Serialize;

use crate::dvrk::ArmError;
use crate::kinematics::Pose;
use crate::rt::clock::{ns_to_s, s_to_ns};
use crate::session::measured::{PoseBasis, offset_m, position_m};
use crate::session::outcome::Outcome;
use crate::session::scoring::CutLine;
use crate::session::task::{self, Contact, Stopped, Task, TaskDriver};
use crate::sim::grasp::GraspConfig;
use crate::sync::{LatenessSummary, Mode, ServoDelaySummary, Step, SyncCounters, SyncEvent};
use crate::tasks::{TasksConfig, cut_count, cutting_steps};

/// The platform at the instant of a contact: the pose it is scored against, what that pose
/// is, and the commanded pose of the same instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlatformAt {
    pub pose: Pose,
    pub basis: PoseBasis,
    pub commanded: Pose,
}

/// Where a runtime's platform was: FK of the (real or simulated) drives, or the command.
pub trait PlatformView {
    /// The platform at `at_ns`, seen at `now_ns`; `None` while it cannot be known yet (the
    /// drives' feedback around the instant is not in).
    fn at(&mut self, at_ns: u64, now_ns: u64) -> Option<PlatformAt>;
}

/// The platform pose a contact was scored against.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ScoredAt {
    /// What the error is against: FK of the drives' feedback, or the commanded pose (why).
    pub pose: PoseBasis,
    /// How far the measured platform was from its commanded position (`None`: not measured).
    pub platform_offset_mm: Option<f64>,
    /// The platform's position the error is against, m.
    pub platform_m: [f64; 3],
}

/// One scored contact: the task's score, the pose it was against and, for a cut, the same
/// cut against the commanded pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredContact {
    pub contact: Contact,
    pub at: ScoredAt,
    pub commanded_error_mm: Option<f64>,
}

/// What waits for the task, in the release loop's order.
#[derive(Debug, Clone, Copy)]
enum Pending {
    /// Command `id` completed with the tip at `tip` at `at_ns`.
    Contact {
        id: u64,
        tip: [f64; 3],
        at_ns: u64,
    },
    StepDone(u64),
}

/// The trial's decision state: the task, what waits for it, and why the trial ends.
pub struct Supervisor {
    task: Task,
    mode: Mode,
    driver: Box<dyn TaskDriver>,
    steps: HeapProd<Step>,
    planned: usize,
    line: CutLine,
    from_ns: u64,
    limit_ns: u64,
    time_limit_s: f64,
    pending: VecDeque<Pending>,
    contacts: Vec<ScoredContact>,
    stopped: Option<Stopped>,
    done: bool,
    no_window: Option<String>,
}

impl Supervisor {
    /// The configured `task` in `mode`, its profile's t = 0 at `start_ns`, stopped
    /// `time_limit_s` after `limit_from_ns`; `grasp` and `seed` are the debridement phantom's
    /// (the simulator's `[grasp]`). Returns the
    /// consumer end of the step ring, for the release loop.
    pub fn new(
        task: Task,
        mode: Mode,
        cfg: &TasksConfig,
        grasp: &GraspConfig,
        seed: u64,
        start_ns: u64,
        (limit_from_ns, time_limit_s): (u64, f64),
    ) -> (Supervisor, HeapCons<Step>) {
        let driver = task::driver(task, cfg, grasp, seed, start_ns);
        let (steps, step_rx) = HeapRb::<Step>::new(driver.queue_capacity()).split();
        let planned = match task {
            Task::Cutting => cut_count(&cutting_steps(&cfg.cutting)),
            Task::Debridement => cfg.debridement.inclusions_m.len(),
        };
        let supervisor = Supervisor {
            task,
            mode,
            driver,
            steps,
            planned,
            line: CutLine::of(&cfg.cutting),
            from_ns: limit_from_ns,
            limit_ns: limit_from_ns.saturating_add(s_to_ns(time_limit_s)),
            time_limit_s,
            pending: VecDeque::with_capacity(64),
            contacts: Vec::with_capacity(planned),
            stopped: None,
            done: false,
            no_window: None,
        };
        (supervisor, step_rx)
    }

    /// The point the tissue turns about (the scheduler's and the scoring's centre).
    pub fn centre(&self) -> [f64; 3] {
        self.driver.centre()
    }

    /// Cuts (cutting) or inclusions (debridement) planned.
    pub fn planned(&self) -> usize {
        self.planned
    }

    /// When the time limit passes (the runtime's clock).
    pub fn limit_ns(&self) -> u64 {
        self.limit_ns
    }

    /// Seconds from the time limit's start to `now_ns`.
    pub fn elapsed_s(&self, now_ns: u64) -> f64 {
        ns_to_s(now_ns.saturating_sub(self.from_ns))
    }

    /// Queue the task's first steps.
    pub fn start(&mut self) {
        self.driver.start(&mut self.steps);
    }

    /// Whether the trial is over: stopped, or the task complete.
    pub fn over(&self) -> bool {
        self.stopped.is_some() || self.done
    }

    pub fn stopped(&self) -> Option<&Stopped> {
        self.stopped.as_ref()
    }

    /// The contacts scored so far, in order.
    pub fn contacts(&self) -> &[ScoredContact] {
        &self.contacts
    }

    /// The trial stops for `why` unless it already has; true if this is its reason.
    pub fn stop(&mut self, why: Stopped) -> bool {
        let first = self.stopped.is_none();
        self.stopped.get_or_insert(why);
        first
    }

    /// Stops the trial once `now_ns` reaches the time limit; true if it has.
    pub fn check_time(&mut self, now_ns: u64) -> bool {
        if now_ns >= self.limit_ns {
            self.stop(Stopped::TimeLimit);
        }
        now_ns >= self.limit_ns
    }

    /// The arm's health at a look: whether the release loop may act on it. A FAULT, an arm
    /// error or an impossible pose stops the trial, command in flight or not.
    pub fn arm_health(&mut self, health: &Result<(), ArmError>) -> bool {
        if let Err(e @ (ArmError::Fault | ArmError::Latched(_))) = health {
            self.stop(Stopped::ArmFailure(e.to_string()));
        }
        health.is_ok()
    }

    /// One release-loop event. Returns the no-usable-window line the first time a step has
    /// none, for the runtime to show.
    pub fn on_event(&mut self, event: &SyncEvent) -> Option<&str> {
        match *event {
            SyncEvent::Sent { cmd, .. } => self.driver.on_sent(&cmd),
            // At once unless a contact waits: then behind it.
            SyncEvent::StepDone { step, .. } if self.pending.is_empty() => {
                self.done |= self.driver.on_step_done(step, &mut self.steps);
            }
            SyncEvent::StepDone { step, .. } => self.pending.push_back(Pending::StepDone(step)),
            SyncEvent::GoalRefused { .. } => {
                if let Some(line) = event.refusal_line() {
                    self.stop(Stopped::GoalRefused(line));
                }
            }
            SyncEvent::TrackingLost { .. } => {
                if let Some(line) = event.refusal_line() {
                    self.stop(Stopped::NotTracking(line));
                }
            }
            SyncEvent::NoWindow { .. } if self.no_window.is_none() => {
                self.no_window = event.no_window_line();
                return self.no_window.as_deref();
            }
            _ => {}
        }
        None
    }

    /// Whether command `id`'s completion is a contact to score.
    pub fn scores(&self, id: u64) -> bool {
        self.driver.scores(id)
    }

    /// Command `id` completed with the tool tip at `tip` at `at_ns` (the arm state's pose
    /// time); kept for [`Supervisor::settle`] if it is a contact.
    pub fn completed(&mut self, id: u64, tip: [f64; 3], at_ns: u64) {
        if self.driver.scores(id) {
            self.pending.push_back(Pending::Contact { id, tip, at_ns });
        }
    }

    /// Hands the task what waits for it, in order, as far as `platform` knows the pose at
    /// each contact's instant at `now_ns`. Returns how many contacts it scored.
    pub fn settle(&mut self, now_ns: u64, platform: &mut dyn PlatformView) -> usize {
        let before = self.contacts.len();
        while let Some(&next) = self.pending.front() {
            match next {
                Pending::Contact { .. } if self.stopped.is_some() => {}
                Pending::Contact { id, tip, at_ns } => {
                    let Some(at) = platform.at(at_ns, now_ns) else {
                        break;
                    };
                    self.score(id, &tip, at_ns, &at);
                }
                Pending::StepDone(step) => {
                    self.done |= self.driver.on_step_done(step, &mut self.steps);
                }
            }
            self.pending.pop_front();
        }
        self.contacts.len() - before
    }

    fn score(&mut self, id: u64, tip: &[f64; 3], at_ns: u64, at: &PlatformAt) {
        let scored = self.driver.on_completion(id, tip, at_ns, &at.pose);
        if let Some(contact) = scored.contact {
            let measured = at.basis.is_measured();
            self.contacts.push(ScoredContact {
                contact,
                at: ScoredAt {
                    pose: at.basis,
                    platform_offset_mm: measured.then(|| offset_m(&at.pose, &at.commanded) * 1e3),
                    platform_m: position_m(&at.pose),
                },
                commanded_error_mm: matches!(contact, Contact::Cut(_))
                    .then(|| self.line.deviation(tip, &at.commanded) * 1e3),
            });
        }
        if let Some(stop) = scored.stop {
            self.stop(stop);
        }
    }

    /// The outcome, the trial having lasted from the time limit's start to `end_ns` (capped
    /// at the limit: the last wait may pass it), with the release loop's `release` figures.
    pub fn finish(mut self, end_ns: u64, release: ReleaseFigures) -> Outcome {
        let task = self.driver.finish(self.stopped.is_some());
        Outcome {
            task: self.task,
            mode: self.mode,
            finished: task.finished,
            stopped: self.stopped,
            time_limit_s: self.time_limit_s,
            planned: self.planned,
            contacts: std::mem::take(&mut self.contacts),
            scored: task,
            duration_s: ns_to_s(end_ns.min(self.limit_ns).saturating_sub(self.from_ns)),
            counters: release.counters,
            lateness: release.lateness,
            servo_delay: release.servo_delay,
            no_window: self.no_window,
        }
    }
}

/// The release loop's figures at the end of a trial.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReleaseFigures {
    pub counters: SyncCounters,
    pub lateness: LatenessSummary,
    pub servo_delay: ServoDelaySummary,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::FirmwareConfig;
    use crate::rt::clock::NS_PER_S;
    use crate::sync::ArmCommand;

    const START_NS: u64 = NS_PER_S;

    /// The platform a fixed `offset_m` along x from its command (at home), known from
    /// `known_from_ns` on (`now_ns` at or after it).
    struct Offset {
        offset_m: f64,
        known_from_ns: u64,
    }

    impl PlatformView for Offset {
        fn at(&mut self, _at_ns: u64, now_ns: u64) -> Option<PlatformAt> {
            (now_ns >= self.known_from_ns).then_some(PlatformAt {
                pose: Pose {
                    x: self.offset_m,
                    ..Pose::ZERO
                },
                basis: PoseBasis::DriveFeedback { age_ms: 1.0 },
                commanded: Pose::ZERO,
            })
        }
    }

    fn cutting(limit_s: f64) -> (Supervisor, TasksConfig) {
        let cfg = FirmwareConfig::embedded_default().unwrap();
        let (s, _) = Supervisor::new(
            Task::Cutting,
            Mode::Intermittent,
            &cfg.tasks,
            &GraspConfig::default(),
            0,
            START_NS,
            (START_NS, limit_s),
        );
        (s, cfg.tasks)
    }

    fn cut(s: &mut Supervisor, tasks: &TasksConfig, id: u64, tip: [f64; 3], at_ns: u64) {
        let sent = SyncEvent::Sent {
            step: 1,
            cmd: ArmCommand::Jaw {
                angle_rad: tasks.cutting.jaw_closed_rad,
                id,
            },
            due_ns: at_ns,
            sent_ns: at_ns,
            extremum_ns: None,
        };
        assert_eq!(s.on_event(&sent), None);
        assert!(s.scores(id));
        s.completed(id, tip, at_ns);
    }

    fn figures() -> ReleaseFigures {
        ReleaseFigures {
            counters: SyncCounters::default(),
            lateness: LatenessSummary::default(),
            servo_delay: ServoDelaySummary::default(),
        }
    }

    #[test]
    fn a_contact_and_the_steps_after_it_wait_for_the_platform_pose() {
        let (mut s, tasks) = cutting(60.0);
        let steps = cutting_steps(&tasks.cutting).len() as u64;
        let centre = CutLine::of(&tasks.cutting).centre();
        cut(&mut s, &tasks, 7, centre, START_NS + 5);
        // The last step is done, but the cut before it is not scored yet: the task waits.
        s.on_event(&SyncEvent::StepDone {
            step: steps - 1,
            t_ns: START_NS + 6,
        });
        let mut view = Offset {
            offset_m: 0.002,
            known_from_ns: START_NS + 100,
        };
        assert_eq!(s.settle(START_NS + 50, &mut view), 0);
        assert!(!s.over() && s.contacts().is_empty());
        assert_eq!(s.settle(START_NS + 100, &mut view), 1);
        assert!(s.over() && s.stopped().is_none());
        // Against the measured pose 2 mm off (across the line), 0 mm against the command.
        let c = s.contacts()[0];
        assert!((c.contact.error_mm() - 2.0).abs() < 1e-9, "{c:?}");
        assert!(c.commanded_error_mm.unwrap().abs() < 1e-9, "{c:?}");
        assert!(
            (c.at.platform_offset_mm.unwrap() - 2.0).abs() < 1e-9,
            "{c:?}"
        );
        let outcome = s.finish(START_NS + 200, figures());
        assert_eq!(outcome.scored.cuts.len(), 1);
        assert!((outcome.duration_s - 200e-9).abs() < 1e-12);
    }

    #[test]
    fn a_stop_ends_scoring_and_names_its_first_reason() {
        let (mut s, tasks) = cutting(60.0);
        let centre = CutLine::of(&tasks.cutting).centre();
        // Far off the line: the scissors left the gauze.
        let mut view = Offset {
            offset_m: 2.0 * tasks.cutting.disengage_m,
            known_from_ns: 0,
        };
        cut(&mut s, &tasks, 3, centre, START_NS + 5);
        cut(&mut s, &tasks, 4, centre, START_NS + 6);
        assert_eq!(s.settle(START_NS + 10, &mut view), 1);
        assert!(matches!(
            s.stopped(),
            Some(Stopped::Disengaged { increment: 1, .. })
        ));
        assert!(!s.stop(Stopped::TimeLimit));
        assert!(s.arm_health(&Ok(())));
        let outcome = s.finish(START_NS + 20, figures());
        assert!(!outcome.finished && outcome.contacts.len() == 1);
        assert!(outcome.stopped_line().unwrap().starts_with("cut 1 was "));
    }

    #[test]
    fn arm_faults_stop_the_trial_and_a_missing_link_only_holds_it() {
        let (mut s, _) = cutting(60.0);
        assert!(!s.arm_health(&Err(ArmError::NotConnected)));
        assert!(!s.over());
        assert!(!s.arm_health(&Err(ArmError::Fault)));
        assert_eq!(
            s.stopped().map(ToString::to_string).as_deref(),
            Some(format!("arm: {}", ArmError::Fault).as_str())
        );
    }

    #[test]
    fn the_time_limit_and_the_first_no_window_line() {
        let (mut s, _) = cutting(2.0);
        let no_window = |step| SyncEvent::NoWindow {
            step,
            since_ns: START_NS,
            t_ns: START_NS + 1,
            reason: None,
        };
        assert!(
            s.on_event(&no_window(0))
                .is_some_and(|l| l.starts_with("step 0:"))
        );
        assert_eq!(s.on_event(&no_window(1)), None);
        assert!(!s.check_time(START_NS + 1_999_999_999));
        assert!(s.check_time(START_NS + 2_000_000_000));
        let outcome = s.finish(START_NS + 3_000_000_000, figures());
        assert_eq!(outcome.duration_s, 2.0);
        assert_eq!(
            outcome.stopped_line().as_deref(),
            Some("time limit of 2 s reached")
        );
        assert!(outcome.no_window.unwrap().starts_with("step 0:"));
    }
}
