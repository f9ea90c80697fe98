//! The task on the closed loop, one implementation for `intersync run` and `sim`: the steps
//! it queues for the release loop, which arm commands are contacts with the tissue (each
//! cut, each grasp), and how each contact is scored against the platform's pose at its
//! instant.
//!
//! Cutting ([`Cutting`]) queues `tasks::cutting_steps` and scores each closed-jaw command's
//! completion, the arm tip reported with it against the cut line at the platform pose of that
//! instant ([`CutLine::deviation`]); a cut farther than `tasks.cutting.disengage_m` stops the
//! trial. Debridement ([`Debridement`]) queues one attempt at a time (`tasks::Debridement`),
//! aimed at the inclusion as registered (with the registration error drawn per attempt from
//! the [`Phantom`]), and judges each grasp when the jaw has closed by the gripper geometry
//! ([`GraspConfig::holds`]) in the tissue frame at that instant.
//!
//! The driver of a runtime feeds it the release loop's events ([`TaskDriver::on_sent`],
//! [`TaskDriver::on_step_done`]) and each contact's completion with the platform pose it
//! chose ([`TaskDriver::on_completion`]): `sim` the simulated drives' FK, `run` FK of the
//! drives' feedback. Times are on the runtime's clock, `start_ns` its profile's t = 0.

use ringbuf::HeapProd;
use ringbuf::traits::Producer;
use serde::{Deserialize, Serialize};

use crate::kinematics::Pose;
use crate::rt::clock::ns_to_s;
use crate::session::scoring::{CutLine, in_tissue};
use crate::sim::grasp::{GraspConfig, Phantom};
use crate::sync::{ArmCommand, Step};
use crate::tasks::{self, CuttingConfig, DebridementConfig, cut_count, cutting_steps};

/// The task a trial performs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// `tasks.cutting`: cut the line in increments; scored per cut.
    Cutting,
    /// `tasks.debridement`: grasp and remove each inclusion; scored per grasp.
    Debridement,
}

impl Task {
    /// The task named `s` (`cutting` or `debridement`).
    pub fn parse(s: &str) -> Result<Task, String> {
        match s {
            "cutting" => Ok(Task::Cutting),
            "debridement" => Ok(Task::Debridement),
            _ => Err(format!("`{s}` is not a task: cutting or debridement")),
        }
    }
}

/// Why a trial ended before its last step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Stopped {
    /// Cut `increment` (1-based) was `error_mm` from the line, beyond `disengage_m`.
    Disengaged { increment: usize, error_mm: f64 },
    /// The arm failed a command (fault, not homed, not enabled, timeout).
    ArmFailure(String),
    /// The scheduler refused a goal (workspace box or maximum correction) before sending it.
    GoalRefused(String),
    /// Full mode: the arm did not follow its `servo_cp` set-points (the tracking monitor's
    /// hold timed out), so a cut would lead or trail the tissue.
    NotTracking(String),
    /// The platform stopped on a drive fault (the CAN monitor's line).
    PlatformFault(String),
    /// The trial's time limit passed.
    TimeLimit,
    /// A thread of the real-time pipeline ended early (`run`: a panic; none ends on its own).
    ThreadEnded(String),
    /// The safety latch tripped (`run`: the trip's line); the platform ramps home.
    Latched(String),
    /// The process was asked to stop (a signal).
    StopRequested,
}

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Stopped::Disengaged {
                increment,
                error_mm,
            } => write!(
                f,
                "cut {increment} was {error_mm:.1} mm from the line: the scissors left the gauze"
            ),
            Stopped::ArmFailure(why) => write!(f, "arm: {why}"),
            Stopped::GoalRefused(line) | Stopped::NotTracking(line) => write!(f, "{line}"),
            Stopped::PlatformFault(line) => write!(f, "platform: {line}"),
            Stopped::TimeLimit => write!(f, "time limit reached"),
            Stopped::ThreadEnded(which) => write!(f, "the {which} ended early"),
            Stopped::Latched(line) => write!(f, "the platform stopped: {line}"),
            Stopped::StopRequested => write!(f, "stop requested"),
        }
    }
}

/// One cut of a cutting trial.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Cut {
    /// Time since the profile's start, s.
    pub t_s: f64,
    /// Distance of the scissor tip from the line in the moving tissue frame, mm.
    pub error_mm: f64,
}

/// One grasp attempt of a debridement trial.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Grasp {
    /// Index into `tasks.debridement.inclusions_m`.
    pub inclusion: usize,
    /// When the jaw closed, s since the profile's start.
    pub t_s: f64,
    /// Distance of the gripper from the inclusion at that instant, in the moving tissue
    /// frame, mm (registration error included).
    pub error_mm: f64,
    pub success: bool,
}

/// A contact with the tissue, scored.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Contact {
    Cut(Cut),
    Grasp(Grasp),
}

impl Contact {
    /// The contact's error, mm: the tip from the cut line, or the gripper from the inclusion.
    pub fn error_mm(&self) -> f64 {
        match self {
            Contact::Cut(c) => c.error_mm,
            Contact::Grasp(g) => g.error_mm,
        }
    }
}

/// What a completion did: the contact it scored (none for other commands) and the stop it
/// asks for.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Scored {
    pub contact: Option<Contact>,
    pub stop: Option<Stopped>,
}

/// The task's part of a trial's outcome.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TaskOutcome {
    /// Cutting: every planned cut made and the last step done. Debridement: every inclusion
    /// removed within the attempt budget. Never when the trial stopped.
    pub finished: bool,
    /// Cutting only: each cut, and the largest error (mm).
    pub cuts: Vec<Cut>,
    pub max_error_mm: Option<f64>,
    /// Debridement only: each attempt, inclusions on the phantom and removed.
    pub grasps: Vec<Grasp>,
    pub inclusions: usize,
    pub removed: usize,
}

/// The configured task `task` on a runtime whose profile's t = 0 is `start_ns`; `grasp` and `seed` are the
/// debridement phantom's (registration errors, inclusion yaws).
pub fn driver(
    task: Task,
    cfg: &tasks::TasksConfig,
    grasp: &GraspConfig,
    seed: u64,
    start_ns: u64,
) -> Box<dyn TaskDriver> {
    match task {
        Task::Cutting => Box::new(Cutting::new(&cfg.cutting, start_ns)),
        Task::Debridement => Box::new(Debridement::new(&cfg.debridement, grasp, seed, start_ns)),
    }
}

/// A task on the closed loop: the steps it queues, and how it scores what the arm did.
pub trait TaskDriver {
    /// The most steps the task ever has queued at once.
    fn queue_capacity(&self) -> usize;
    /// The point the tissue turns about (the scoring's centre): the 6-D correction's pivot
    /// unless `sync.marker_origin_m` is set.
    fn centre(&self) -> [f64; 3];
    /// Queue the first steps.
    fn start(&mut self, steps: &mut HeapProd<Step>);
    /// The release loop sent `cmd`.
    fn on_sent(&mut self, cmd: &ArmCommand);
    /// Step `step` (0-based, in queue order) is done; true when the task is complete.
    fn on_step_done(&mut self, step: u64, steps: &mut HeapProd<Step>) -> bool;
    /// Whether the completion of command `id` is a contact to score (so a driver that must
    /// wait for the platform's pose at its instant knows to).
    fn scores(&self, id: u64) -> bool;
    /// Command `id` completed with the tool tip at `tip` at `at_ns`, the platform then at
    /// `pose`; a stop ends the trial.
    fn on_completion(&mut self, id: u64, tip: &[f64; 3], at_ns: u64, pose: &Pose) -> Scored;
    /// The task's part of the outcome; `stopped`: the trial ended early.
    fn finish(&mut self, stopped: bool) -> TaskOutcome;
}

/// Pattern cutting: each closing of the jaw on a cut point is a cut, scored against the line;
/// a cut off the gauze ends the trial.
pub struct Cutting {
    start_ns: u64,
    steps: Vec<Step>,
    planned: usize,
    closed_rad: f64,
    line: CutLine,
    disengage_m: f64,
    cut_ids: Vec<u64>,
    cuts: Vec<Cut>,
    last_done: bool,
}

impl Cutting {
    pub fn new(cfg: &CuttingConfig, start_ns: u64) -> Cutting {
        let steps = cutting_steps(cfg);
        Cutting {
            start_ns,
            planned: cut_count(&steps),
            steps,
            closed_rad: cfg.jaw_closed_rad,
            line: CutLine::of(cfg),
            disengage_m: cfg.disengage_m,
            cut_ids: Vec::new(),
            cuts: Vec::new(),
            last_done: false,
        }
    }
}

impl TaskDriver for Cutting {
    fn queue_capacity(&self) -> usize {
        self.steps.len().max(1)
    }

    fn centre(&self) -> [f64; 3] {
        self.line.centre()
    }

    fn start(&mut self, steps: &mut HeapProd<Step>) {
        for step in self.steps.iter().copied() {
            let _ = steps.try_push(step);
        }
    }

    fn on_sent(&mut self, cmd: &ArmCommand) {
        if let ArmCommand::Jaw { angle_rad, id } = *cmd
            && angle_rad == self.closed_rad
        {
            self.cut_ids.push(id);
        }
    }

    fn on_step_done(&mut self, step: u64, _: &mut HeapProd<Step>) -> bool {
        self.last_done |= step + 1 == self.steps.len() as u64;
        self.last_done
    }

    fn scores(&self, id: u64) -> bool {
        self.cut_ids.contains(&id)
    }

    fn on_completion(&mut self, id: u64, tip: &[f64; 3], at_ns: u64, pose: &Pose) -> Scored {
        if !self.scores(id) {
            return Scored::default();
        }
        let error = self.line.deviation(tip, pose);
        let cut = Cut {
            t_s: ns_to_s(at_ns.saturating_sub(self.start_ns)),
            error_mm: error * 1e3,
        };
        self.cuts.push(cut);
        Scored {
            contact: Some(Contact::Cut(cut)),
            stop: (error > self.disengage_m).then_some(Stopped::Disengaged {
                increment: self.cuts.len(),
                error_mm: error * 1e3,
            }),
        }
    }

    fn finish(&mut self, stopped: bool) -> TaskOutcome {
        TaskOutcome {
            finished: self.last_done && !stopped && self.cuts.len() == self.planned,
            max_error_mm: self.cuts.iter().map(|c| c.error_mm).reduce(f64::max),
            cuts: std::mem::take(&mut self.cuts),
            ..TaskOutcome::default()
        }
    }
}

/// Debridement: one attempt at a time on the first inclusion still there, aimed at where the
/// vision system registers it; the grasp is judged by [`GraspConfig::holds`] when the jaw has
/// closed, and the next attempt is queued when this one's last step is done.
pub struct Debridement {
    start_ns: u64,
    task: tasks::Debridement,
    inclusions_m: Vec<[f64; 3]>,
    grasp: GraspConfig,
    phantom: Phantom,
    /// The tissue's centre of rotation: the middle of the layout.
    centre: [f64; 3],
    closed_rad: f64,
    /// Steps queued so far.
    queued: u64,
    /// The attempt under way: its inclusion, its last step, its grasp's jaw command id once
    /// sent, and whether that grasp held.
    attempt: Option<AttemptState>,
    grasps: Vec<Grasp>,
}

#[derive(Debug, Clone, Copy)]
struct AttemptState {
    inclusion: usize,
    last_step: u64,
    grasp_id: Option<u64>,
    held: bool,
}

impl Debridement {
    pub fn new(
        cfg: &DebridementConfig,
        grasp: &GraspConfig,
        seed: u64,
        start_ns: u64,
    ) -> Debridement {
        Debridement {
            start_ns,
            task: tasks::Debridement::new(cfg.clone()),
            inclusions_m: cfg.inclusions_m.clone(),
            grasp: grasp.clone(),
            phantom: Phantom::new(grasp, cfg.inclusions_m.len(), seed),
            centre: cfg.centre(),
            closed_rad: cfg.jaw_closed_rad,
            queued: 0,
            attempt: None,
            grasps: Vec::new(),
        }
    }

    /// Queue the next attempt; false when there is none (all removed, or the budget spent).
    fn queue_next(&mut self, steps: &mut HeapProd<Step>) -> bool {
        let Some(mut attempt) = self.task.next_attempt() else {
            self.attempt = None;
            return false;
        };
        for step in attempt.steps.iter_mut() {
            if let Step::Tissue { target, .. } = step {
                *target = self.phantom.register(target);
            }
        }
        for step in attempt.steps {
            let _ = steps.try_push(step);
        }
        self.queued += attempt.steps.len() as u64;
        self.attempt = Some(AttemptState {
            inclusion: attempt.inclusion,
            last_step: self.queued - 1,
            grasp_id: None,
            held: false,
        });
        true
    }
}

impl TaskDriver for Debridement {
    fn queue_capacity(&self) -> usize {
        tasks::debridement::ATTEMPT_STEPS
    }

    fn centre(&self) -> [f64; 3] {
        self.centre
    }

    fn start(&mut self, steps: &mut HeapProd<Step>) {
        self.queue_next(steps);
    }

    fn on_sent(&mut self, cmd: &ArmCommand) {
        if let (ArmCommand::Jaw { angle_rad, id }, Some(a)) = (*cmd, self.attempt.as_mut())
            && angle_rad == self.closed_rad
            && a.grasp_id.is_none()
        {
            a.grasp_id = Some(id);
        }
    }

    fn on_step_done(&mut self, step: u64, steps: &mut HeapProd<Step>) -> bool {
        let Some(a) = self.attempt else {
            return true;
        };
        if step != a.last_step {
            return false;
        }
        // The attempt is the task's current one, so the record is accepted.
        let _ = self.task.record(a.inclusion, a.held);
        !self.queue_next(steps)
    }

    fn scores(&self, id: u64) -> bool {
        self.attempt.is_some_and(|a| a.grasp_id == Some(id))
    }

    fn on_completion(&mut self, id: u64, tip: &[f64; 3], at_ns: u64, pose: &Pose) -> Scored {
        let Some(a) = self.attempt.as_mut().filter(|a| a.grasp_id == Some(id)) else {
            return Scored::default();
        };
        let centre = self.inclusions_m[a.inclusion];
        let at = in_tissue(tip, pose, &self.centre);
        let offset: [f64; 3] = std::array::from_fn(|i| at[i] - centre[i]);
        a.held = self.grasp.holds(&offset, self.phantom.yaw_rad(a.inclusion));
        let grasp = Grasp {
            inclusion: a.inclusion,
            t_s: ns_to_s(at_ns.saturating_sub(self.start_ns)),
            error_mm: offset.iter().map(|d| d * d).sum::<f64>().sqrt() * 1e3,
            success: a.held,
        };
        self.grasps.push(grasp);
        Scored {
            contact: Some(Contact::Grasp(grasp)),
            stop: None,
        }
    }

    fn finish(&mut self, stopped: bool) -> TaskOutcome {
        let outcome = self.task.outcome();
        TaskOutcome {
            finished: outcome.finished && !stopped,
            inclusions: outcome.inclusions,
            removed: outcome.removed,
            grasps: std::mem::take(&mut self.grasps),
            ..TaskOutcome::default()
        }
    }
}
