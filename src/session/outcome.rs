//! What a trial reports, whichever runtime ran it: one [`Outcome`] (built by the
//! [`Supervisor`](super::supervisor::Supervisor)), and the two formats read from it: `sim`'s
//! [`TrialResult`] (serialised whole in a shard's partial result) and `run`'s [`RunSummary`]
//! (its `--json`, with the real-time pipeline's link and ingest counters).

use serde::{Deserialize, Serialize};

use crate::dvrk;
use crate::record::channels::RecordStatsMsg;
use crate::session::supervisor::{ScoredAt, ScoredContact};
use crate::session::task::{Contact, Cut, Grasp, Stopped, Task, TaskOutcome};
use crate::sync::{LatenessSummary, Mode, ServoDelaySummary, SyncCounters};
use crate::vision::validate::DropCounters;

/// One trial's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub task: Task,
    pub mode: Mode,
    /// Cutting: every planned cut made and the last step done. Debridement: every inclusion
    /// removed within the attempt budget. Never when the trial stopped.
    pub finished: bool,
    /// Why it ended early, if it did.
    pub stopped: Option<Stopped>,
    pub time_limit_s: f64,
    /// Cuts (cutting) or inclusions (debridement) planned.
    pub planned: usize,
    /// Each contact, with the pose it was scored against.
    pub contacts: Vec<ScoredContact>,
    /// The task's own account (cuts, grasps, inclusions removed).
    pub scored: TaskOutcome,
    /// From the start of the time limit to the end, capped at the limit, s.
    pub duration_s: f64,
    pub counters: SyncCounters,
    pub lateness: LatenessSummary,
    /// Full mode's servo delay at the end (learned from the arm's measured pose, or the
    /// prior).
    pub servo_delay: ServoDelaySummary,
    /// The first step that found no usable window for `sync.no_window_report_s`, and why.
    pub no_window: Option<String>,
}

impl Outcome {
    /// Why the trial stopped, in words (`None`: it did not).
    pub fn stopped_line(&self) -> Option<String> {
        self.stopped.as_ref().map(|s| match s {
            Stopped::TimeLimit => format!("time limit of {} s reached", self.time_limit_s),
            other => other.to_string(),
        })
    }
}

/// `sim`'s account of one trial (serialised whole in a shard's partial result, `sim --shard`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialResult {
    pub task: Task,
    pub mode: Mode,
    /// Cutting: every planned cut made and the last step done. Debridement: every inclusion
    /// removed within the attempt budget.
    pub finished: bool,
    /// Why it ended early, if it did (a debridement that ran out of attempts did not stop
    /// early: it is simply not finished).
    pub stopped: Option<Stopped>,
    /// Cutting only: each cut.
    pub cuts: Vec<Cut>,
    /// Cutting only: the largest cut error, mm (`None` without cuts).
    pub max_error_mm: Option<f64>,
    /// Debridement only: each attempt.
    pub grasps: Vec<Grasp>,
    /// Debridement only: inclusions on the phantom and removed.
    pub inclusions: usize,
    pub removed: usize,
    /// Simulated duration of the trial, s.
    pub time_s: f64,
    /// Full mode's servo delay at the end (learned from the arm's measured pose, or the
    /// prior).
    pub servo_delay: ServoDelaySummary,
    /// Actions the gate held (`SyncCounters::holds`).
    pub holds: u64,
    /// The first step that found no usable window for `sync.no_window_report_s`, and why
    /// (`SyncEvent::no_window_line`).
    pub no_window: Option<String>,
}

impl From<Outcome> for TrialResult {
    fn from(o: Outcome) -> TrialResult {
        TrialResult {
            task: o.task,
            mode: o.mode,
            finished: o.finished,
            stopped: o.stopped,
            cuts: o.scored.cuts,
            max_error_mm: o.scored.max_error_mm,
            grasps: o.scored.grasps,
            inclusions: o.scored.inclusions,
            removed: o.scored.removed,
            time_s: o.duration_s,
            servo_delay: o.servo_delay,
            holds: o.counters.holds,
            no_window: o.no_window,
        }
    }
}

/// Release lateness in ms.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct LatenessMs {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// One cut: when it happened, how far the tip was from the line and against which pose of
/// the platform.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ScoredCut {
    pub increment: usize,
    pub t_s: f64,
    /// Against the pose `pose` says.
    pub error_mm: f64,
    /// The same cut against the commanded pose, for comparison.
    pub commanded_error_mm: f64,
    #[serde(flatten)]
    pub at: ScoredAt,
}

/// One grasp attempt (debridement): inclusion, time, the gripper's distance from the
/// inclusion in the tissue frame, whether it held, and against which pose of the platform.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct GraspScore {
    #[serde(flatten)]
    pub grasp: Grasp,
    #[serde(flatten)]
    pub at: ScoredAt,
}

/// The dVRK link at the end of the trial.
#[derive(Debug, Clone, Serialize)]
pub struct DvrkSummary {
    /// The streamer address commands went to (configured or pinned at first contact).
    pub streamer: Option<String>,
    pub link: dvrk::LinkCounters,
    pub send: dvrk::SendCounters,
}

/// `run`'s account of its trial (its `--json`).
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub task: Task,
    pub mode: Mode,
    /// Cutting: every planned cut made. Debridement: every inclusion removed within the
    /// attempt budget. Never when the trial stopped.
    pub finished: bool,
    /// Why the trial ended early, if it did.
    pub stopped: Option<String>,
    /// Cutting only: cuts made and planned.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub increments: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub planned_increments: Option<usize>,
    pub cuts: Vec<ScoredCut>,
    /// Debridement only: each grasp attempt.
    pub grasps: Vec<GraspScore>,
    /// Debridement only: grasp attempts, those that held, inclusions and removed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grasp_attempts: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grasp_successes: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub inclusions: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub removed: Option<usize>,
    /// What the errors are against: `drive-feedback` (every contact against FK of the
    /// drives' feedback), `commanded` (none), `mixed`, or `none` without contacts.
    pub errors_against: &'static str,
    /// Over the cuts (cutting) or the grasps (debridement: the gripper's distance from the
    /// inclusion), mm.
    pub max_error_mm: Option<f64>,
    pub mean_error_mm: Option<f64>,
    pub duration_s: f64,
    pub releases: u64,
    pub deferred: u64,
    /// Actions the gate held (beam hold).
    pub holds: u64,
    /// Arm goals refused before sending (workspace box, maximum correction).
    pub goals_refused: u64,
    pub release_lateness_ms: LatenessMs,
    /// Full mode's servo delay at the end: learned from the measured pose, or the prior.
    pub servo_delay: ServoDelaySummary,
    /// The vision ingest counters (every drop reason, the pinned and first other sender).
    pub vision: DropCounters,
    /// The dVRK link's counters (every drop reason, link faults, arm messages, sends).
    pub dvrk: DvrkSummary,
    /// `--record`: messages written and dropped per tap.
    pub recorded: Option<RecordStatsMsg>,
}

impl RunSummary {
    /// `run`'s summary of `o`, with the ingest's and the dVRK link's counters.
    pub fn new(o: &Outcome, vision: DropCounters, dvrk: DvrkSummary) -> RunSummary {
        let mut cuts = Vec::new();
        let mut grasps = Vec::new();
        for c in &o.contacts {
            match c.contact {
                Contact::Cut(cut) => cuts.push(ScoredCut {
                    increment: cuts.len() + 1,
                    t_s: cut.t_s,
                    error_mm: cut.error_mm,
                    commanded_error_mm: c.commanded_error_mm.unwrap_or(cut.error_mm),
                    at: c.at,
                }),
                Contact::Grasp(grasp) => grasps.push(GraspScore { grasp, at: c.at }),
            }
        }
        let errors: Vec<f64> = o.contacts.iter().map(|c| c.contact.error_mm()).collect();
        let on_feedback = o
            .contacts
            .iter()
            .filter(|c| c.at.pose.is_measured())
            .count();
        let errors_against = match on_feedback {
            _ if o.contacts.is_empty() => "none",
            n if n == o.contacts.len() => "drive-feedback",
            0 => "commanded",
            _ => "mixed",
        };
        let cutting = o.task == Task::Cutting;
        let debridement = |v: usize| (!cutting).then_some(v);
        let ms = |ns: u64| ns as f64 * 1e-6;
        RunSummary {
            task: o.task,
            mode: o.mode,
            finished: o.finished,
            stopped: o.stopped_line(),
            increments: cutting.then_some(cuts.len()),
            planned_increments: cutting.then_some(o.planned),
            grasp_attempts: debridement(grasps.len()),
            grasp_successes: debridement(grasps.iter().filter(|g| g.grasp.success).count()),
            inclusions: debridement(o.scored.inclusions),
            removed: debridement(o.scored.removed),
            max_error_mm: errors.iter().copied().reduce(f64::max),
            mean_error_mm: (!errors.is_empty())
                .then(|| errors.iter().sum::<f64>() / errors.len() as f64),
            cuts,
            grasps,
            errors_against,
            duration_s: o.duration_s,
            releases: o.counters.releases,
            deferred: o.counters.total_deferrals(),
            holds: o.counters.holds,
            goals_refused: o.counters.goals_refused,
            release_lateness_ms: LatenessMs {
                p50: ms(o.lateness.p50_ns),
                p99: ms(o.lateness.p99_ns),
                max: ms(o.lateness.max_ns),
            },
            servo_delay: o.servo_delay,
            vision,
            dvrk,
            recorded: None,
        }
    }
}

/// What a run's errors are against, for its summary: how many contacts were scored against
/// FK of the drives' feedback, the first that was not (and why), the cuts against the
/// commanded pose, and how far the platform was from its command.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoringBasis {
    /// Contacts scored (cuts, then grasps), and those against the measured pose.
    pub contacts: usize,
    pub measured: usize,
    /// Whether the contacts are cuts (otherwise grasps).
    pub cuts: bool,
    /// The first contact not against the measured pose: what it was against, in words.
    pub other: Option<String>,
    /// The cuts against the commanded pose: max and mean, mm (`None` without cuts).
    pub commanded_mm: Option<(f64, f64)>,
    /// The platform's largest distance from its command at a contact, mm (`None`: never
    /// measured).
    pub platform_offset_mm: Option<f64>,
}

impl RunSummary {
    /// What the errors are against (`None` without contacts).
    pub fn scoring_basis(&self) -> Option<ScoringBasis> {
        let scored: Vec<ScoredAt> = self
            .cuts
            .iter()
            .map(|c| c.at)
            .chain(self.grasps.iter().map(|g| g.at))
            .collect();
        if scored.is_empty() {
            return None;
        }
        let commanded: Vec<f64> = self.cuts.iter().map(|c| c.commanded_error_mm).collect();
        Some(ScoringBasis {
            contacts: scored.len(),
            measured: scored.iter().filter(|c| c.pose.is_measured()).count(),
            cuts: !commanded.is_empty(),
            other: scored
                .iter()
                .find(|c| !c.pose.is_measured())
                .map(|c| c.pose.line()),
            commanded_mm: (!commanded.is_empty()).then(|| {
                (
                    commanded.iter().copied().fold(0.0, f64::max),
                    commanded.iter().sum::<f64>() / commanded.len() as f64,
                )
            }),
            platform_offset_mm: scored
                .iter()
                .filter_map(|c| c.platform_offset_mm)
                .reduce(f64::max),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::measured::{Fallback, PoseBasis};

    fn at(pose: PoseBasis, offset: Option<f64>) -> ScoredAt {
        ScoredAt {
            pose,
            platform_offset_mm: offset,
            platform_m: [0.0; 3],
        }
    }

    fn summary(cuts: Vec<ScoredCut>, grasps: Vec<GraspScore>) -> RunSummary {
        RunSummary {
            task: Task::Cutting,
            mode: Mode::Intermittent,
            finished: true,
            stopped: None,
            increments: None,
            planned_increments: None,
            cuts,
            grasps,
            grasp_attempts: None,
            grasp_successes: None,
            inclusions: None,
            removed: None,
            errors_against: "mixed",
            max_error_mm: None,
            mean_error_mm: None,
            duration_s: 1.0,
            releases: 0,
            deferred: 0,
            holds: 0,
            goals_refused: 0,
            release_lateness_ms: LatenessMs {
                p50: 0.0,
                p99: 0.0,
                max: 0.0,
            },
            servo_delay: ServoDelaySummary::default(),
            vision: DropCounters::default(),
            dvrk: DvrkSummary {
                streamer: None,
                link: Default::default(),
                send: Default::default(),
            },
            recorded: None,
        }
    }

    #[test]
    fn the_basis_counts_measured_cuts_and_takes_the_commanded_max_and_mean() {
        let measured = PoseBasis::DriveFeedback { age_ms: 1.0 };
        let commanded = PoseBasis::Commanded {
            why: Fallback::FkFailed,
        };
        let cut = |commanded_error_mm, at| ScoredCut {
            increment: 1,
            t_s: 0.0,
            error_mm: 0.5,
            commanded_error_mm,
            at,
        };
        let s = summary(
            vec![
                cut(1.0, at(measured, Some(0.3))),
                cut(3.0, at(commanded, None)),
                cut(2.0, at(measured, Some(0.7))),
            ],
            vec![],
        );
        let b = s.scoring_basis().unwrap();
        assert_eq!(
            b,
            ScoringBasis {
                contacts: 3,
                measured: 2,
                cuts: true,
                other: Some(commanded.line()),
                commanded_mm: Some((3.0, 2.0)),
                platform_offset_mm: Some(0.7),
            }
        );
        assert_eq!(summary(vec![], vec![]).scoring_basis(), None);
    }

    #[test]
    fn grasps_have_no_commanded_figures() {
        let grasp = GraspScore {
            grasp: Grasp {
                inclusion: 0,
                t_s: 1.0,
                error_mm: 0.4,
                success: true,
            },
            at: at(PoseBasis::DriveFeedback { age_ms: 2.0 }, None),
        };
        let b = summary(vec![], vec![grasp]).scoring_basis().unwrap();
        assert_eq!((b.contacts, b.measured, b.cuts), (1, 1, false));
        assert_eq!(
            (b.other, b.commanded_mm, b.platform_offset_mm),
            (None, None, None)
        );
    }
}
