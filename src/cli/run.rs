//! `intersync run`: the main job. Parses the arguments, runs the platform and one trial of
//! the assembly on the real-time runtime (`session::realtime::run`: the platform loop on the
//! CAN drives, the camera, the estimator, the dVRK link, the release scheduler, the task —
//! the same task driver and supervisor as `sim` — scored against the platform's measured
//! pose, FK of the drives' feedback at the instant of each cut or grasp), shows its lines on
//! the console while it runs, then prints the summary (text, and `--json`).

use std::path::PathBuf;

use super::console::CONSOLE;
use super::motion::MotionArgs;
use super::platform::{can_text, platform_failure, summary_text};
use super::{Failure, SimConfigArg, announce_parts, load_config};
use crate::can::Backend;
use crate::session::error::TrialError;
use crate::session::outcome::{DvrkSummary, RunSummary, ScoringBasis};
use crate::session::platform::checked_profile;
use crate::session::realtime::{self, RunSpec};
use crate::session::task::Task;
use crate::sync::Mode;
use crate::vision::validate::DropCounters;

impl From<TrialError> for Failure {
    fn from(e: TrialError) -> Failure {
        match e {
            TrialError::Input(m) => Failure::input(m),
            TrialError::System(m) => Failure::system(m),
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Firmware config (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Synchronisation mode (default: sync.mode).
    #[arg(long, value_parser = parse_mode)]
    mode: Option<Mode>,
    /// The task: cutting (`[tasks.cutting]`) or debridement (`[tasks.debridement]`).
    #[arg(long, value_parser = Task::parse, default_value = "cutting")]
    task: Task,
    /// Write the summary as JSON to PATH.
    #[arg(long)]
    json: Option<PathBuf>,
    /// CAN backend: socketcan:IFACE, slcan:PATH or sim (default: can.backend).
    #[arg(long, value_name = "BACKEND")]
    can: Option<Backend>,
    /// Give up on the trial after this many seconds.
    #[arg(long, default_value_t = 85.0)]
    time_limit: f64,
    /// Refuse to start without SCHED_FIFO and mlockall.
    #[arg(long)]
    require_rt: bool,
    /// Fault-reset drives found in Fault at boot (reported with their error codes).
    #[arg(long)]
    clear_faults: bool,
    #[command(flatten)]
    motion: MotionArgs,
    /// Record the session as MCAP (see `intersync replay` and the README).
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// The simulated parts (camera, arm, drives) and the debridement grasp model.
    #[command(flatten)]
    sim: SimConfigArg,
}

pub(super) fn parse_mode(s: &str) -> Result<Mode, String> {
    match s {
        "none" => Ok(Mode::None),
        "full" => Ok(Mode::Full),
        "intermittent" => Ok(Mode::Intermittent),
        _ => Err(format!("`{s}` is not a mode: none, full or intermittent")),
    }
}

pub fn run(args: &RunArgs) -> Result<(), Failure> {
    let mut cfg = load_config(args.config.as_deref())?;
    args.motion.apply(&mut cfg);
    cfg.can.canopen_csp.clear_faults_at_boot |= args.clear_faults;
    if let Some(mode) = args.mode {
        cfg.sync.mode = mode;
    }
    if !(args.time_limit.is_finite() && args.time_limit > 0.0) {
        return Err(Failure::input(format!(
            "--time-limit must be greater than 0 s, got {}",
            args.time_limit
        )));
    }
    let profile = checked_profile(&cfg, None, None)?;
    let bus = args.can.as_ref().unwrap_or(&cfg.can.backend);
    let sim = (args.sim.source()).parts(&cfg, bus, args.task == Task::Debridement)?;
    announce_parts(&cfg, &cfg.parts(args.can.as_ref()))?;
    let report = realtime::run(
        &cfg,
        RunSpec {
            profile,
            task: args.task,
            time_limit_s: args.time_limit,
            can: args.can.as_ref(),
            require_rt: args.require_rt,
            record: args.record.as_deref(),
            sim: &sim,
        },
        &*CONSOLE,
    )?;
    eprint!("{}", summary_text(&report.platform));
    eprintln!("{}", can_text(&report.platform));
    let summary = report.trial?;
    if let Some(recorded) = &report.recorded {
        eprintln!("run: {recorded}");
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&summary).map_err(Failure::system)?;
        std::fs::write(path, text + "\n")
            .map_err(|e| Failure::system(format!("{}: {e}", path.display())))?;
    }
    print!("{}", summary_lines(&summary));
    platform_failure(&report.platform).map_or(Ok(()), Err)
}

fn summary_lines(s: &RunSummary) -> String {
    let mm = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.2} mm"));
    let progress = match s.task {
        Task::Cutting => format!(
            "{}/{} increments",
            s.increments.unwrap_or(0),
            s.planned_increments.unwrap_or(0)
        ),
        Task::Debridement => format!(
            "{}/{} inclusions removed, {} grasp attempts ({} held)",
            s.removed.unwrap_or(0),
            s.inclusions.unwrap_or(0),
            s.grasp_attempts.unwrap_or(0),
            s.grasp_successes.unwrap_or(0)
        ),
    };
    let mut out = format!(
        "run: mode {:?}, {} in {:.1} s: {progress}, max error {}, mean error {}\n",
        s.mode,
        if s.finished {
            "finished"
        } else {
            "not finished"
        },
        s.duration_s,
        mm(s.max_error_mm),
        mm(s.mean_error_mm)
    );
    if let Some(why) = &s.stopped {
        out.push_str(&format!("run: stopped: {why}\n"));
    }
    if let Some(basis) = s.scoring_basis() {
        out.push_str(&basis_line(&basis));
    }
    let l = s.release_lateness_ms;
    out.push_str(&format!(
        "run: {} releases, {} deferred, {} held at the gate; release lateness p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms\n",
        s.releases, s.deferred, s.holds, l.p50, l.p99, l.max
    ));
    let d = s.servo_delay;
    out.push_str(&format!(
        "run: servo delay {:.3} s ({} from {} measured poses); tracking residual at the actions up to {:.2} mm, {} held on it\n",
        d.delay_s,
        if d.learned {
            "learned"
        } else {
            "the prior, not learned"
        },
        d.samples,
        d.max_residual_mm,
        d.tracking_holds
    ));
    out.push_str(&vision_lines(&s.vision));
    out.push_str(&dvrk_lines(&s.dvrk));
    out
}

/// What the errors are against: how many contacts against FK of the drives' feedback, why
/// the others were not; the cuts' errors against the commanded pose, and how far the platform
/// was from its command.
fn basis_line(b: &ScoringBasis) -> String {
    let mut out = format!(
        "run: errors against the platform's measured pose (FK of drive feedback) for {}/{} {}",
        b.measured,
        b.contacts,
        if b.cuts { "cuts" } else { "grasps" }
    );
    if let Some(other) = &b.other {
        out.push_str(&format!("; {} against {other}", b.contacts - b.measured));
    }
    if let Some((max, mean)) = b.commanded_mm {
        out.push_str(&format!(
            "; against the commanded pose: max {max:.2} mm, mean {mean:.2} mm"
        ));
    }
    if let Some(off) = b.platform_offset_mm {
        out.push_str(&format!("; platform off its command by up to {off:.2} mm"));
    }
    out.push('\n');
    out
}

/// Every dVRK link counter on one line, then a warning for anything dropped or faulted.
fn dvrk_lines(d: &DvrkSummary) -> String {
    let join = |v: Vec<(&str, u64)>| {
        v.iter()
            .map(|(k, n)| format!("{k} {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut out = format!(
        "run: dvrk: streamer {}; {}; sends: {}\n",
        d.streamer.as_deref().unwrap_or("never heard"),
        join(d.link.named()),
        join(d.send.named())
    );
    let l = &d.link;
    if l.dropped() + l.implausible_pose + l.arm_errors + l.idle_off_goal > 0 {
        out.push_str(&format!(
            "run: dvrk: WARNING dropped {} datagrams ({} from another host, {} from another port), {} implausible poses, {} arm errors, {} busy periods that ended off the goal\n",
            l.dropped(),
            l.wrong_source,
            l.wrong_port,
            l.implausible_pose,
            l.arm_errors,
            l.idle_off_goal
        ));
    }
    out
}

/// Every vision counter on one line, then one line per sender event worth an operator's eye.
fn vision_lines(v: &DropCounters) -> String {
    let counts: Vec<String> = v.named().iter().map(|(k, n)| format!("{k} {n}")).collect();
    let mut out = format!("run: vision: {}\n", counts.join(", "));
    if let (Some(other), Some(pinned)) = (v.first_other_sender, v.pinned_sender) {
        out.push_str(&format!(
            "run: vision: WARNING {} datagrams from a second sender (first {other}) dropped; pinned sender {pinned}\n",
            v.other_sender
        ));
    }
    if v.sender_switches > 0 {
        out.push_str(&format!(
            "run: vision: WARNING the sender changed {} times after the pinned one went silent\n",
            v.sender_switches
        ));
    }
    if v.time_jump
        + v.position_jump
        + v.out_of_range
        + v.bad_tag
        + v.unauthenticated
        + v.unverifiable
        > 0
    {
        out.push_str(&format!(
            "run: vision: WARNING dropped {} out-of-range, {} time-jump, {} position-jump ({} re-anchors), {} bad-tag, {} unauthenticated, {} unverifiable datagrams\n",
            v.out_of_range, v.time_jump, v.position_jump, v.reanchors, v.bad_tag, v.unauthenticated, v.unverifiable
        ));
    }
    out
}
