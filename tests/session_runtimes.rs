//! One assembly, two runtimes: the same short cutting trial run by `intersync run` (the
//! real-time runtime: threads, CLOCK_MONOTONIC, the simulated CAN bus, camera datagrams and the
//! simulated arm over loopback UDP) and by `sim::closed_loop::run_trial_recorded` (the
//! simulated runtime: one thread, simulated time) drives the task through the same decisions:
//! the same commands sent step by step, the same steps done in the same order, the same cuts
//! scored against the drives' FK, and the same outcome.

mod run_common;

use std::path::Path;

use intersync::config::FirmwareConfig;
use intersync::record::Channels;
use intersync::record::channels::{self, CommandMsg, DecisionMsg};
use intersync::sim::closed_loop::{Task, TrialSpec, run_trial_recorded};
use intersync::sim::settings::SimSettings;

/// The task's decisions in a recording, in order: each command sent (its kind, with the
/// step) and each step done. Deferrals, holds and completions depend on timing and are left
/// out; `servo_cp` (tracking) and `hold` do not occur in intermittent cutting.
fn task_decisions(path: &Path) -> Vec<(String, u64, &'static str)> {
    let bytes = std::fs::read(path).unwrap();
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic != channels::DECISION {
            continue;
        }
        let d: DecisionMsg = serde_json::from_slice(&m.data).unwrap();
        let what = match (&d.kind[..], d.command) {
            ("sent", Some(CommandMsg::MoveCp { .. })) => "move_cp",
            ("sent", Some(CommandMsg::Jaw { .. })) => "jaw",
            ("sent", Some(_)) => "other command",
            ("step_done", _) => "",
            _ => continue,
        };
        out.push((d.kind, d.step, what));
    }
    out
}

#[test]
fn the_realtime_and_the_simulated_runtime_make_the_same_decisions() {
    let dir = std::env::temp_dir().join(format!("intersync-runtimes-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg_path = run_common::short_config(&dir, "short.toml", "127.0.0.1:0", "");
    let text = std::fs::read_to_string(&cfg_path).unwrap();
    let cfg = FirmwareConfig::parse("short.toml", &text).unwrap();

    let sim_mcap = dir.join("sim.mcap");
    let spec = TrialSpec {
        task: Task::Cutting,
        mode: cfg.sync.mode,
        seed: 0,
        time_limit_s: 60.0,
    };
    let settings = SimSettings::embedded(&cfg).unwrap();
    let (sim, _) =
        run_trial_recorded(&cfg, &settings, &spec, Some(&sim_mcap), Channels::All).unwrap();

    let run_mcap = dir.join("run.mcap");
    let json = dir.join("summary.json");
    let run = run_common::run_trial(
        &cfg_path,
        &json,
        60,
        &["--record", run_mcap.to_str().unwrap()],
    );
    assert!(run.status.success(), "{}\n{}", run.stdout, run.stderr);
    let v = &run.summary;

    // The same outcome: finished, every planned cut made, none stopped, against the drives.
    assert!(sim.finished && sim.stopped.is_none(), "{sim:?}");
    assert_eq!(v["finished"], true, "{v}");
    assert!(v["stopped"].is_null(), "{v}");
    assert_eq!(v["increments"].as_u64(), Some(sim.cuts.len() as u64), "{v}");
    assert_eq!(v["planned_increments"], v["increments"], "{v}");
    assert_eq!(v["errors_against"], "drive-feedback", "{v}");

    // The same decisions, in the same order.
    let simulated = task_decisions(&sim_mcap);
    let realtime = task_decisions(&run_mcap);
    assert!(
        simulated.iter().filter(|d| d.2 == "jaw").count() >= 2 * sim.cuts.len(),
        "{simulated:?}"
    );
    assert_eq!(realtime, simulated);
}
