//! One assembly, two runtimes: the same short cutting trial run by `intersync run` (the
//! real-time runtime: threads, CLOCK_MONOTONIC, the simulated CAN bus, camera datagrams and the
//! simulated arm over loopback UDP) and by `session::run_trial_recorded` (the
//! simulated runtime: one thread, simulated time) drives the task through the same decisions:
//! the same commands sent step by step, the same steps done in the same order, the same cuts
//! scored against the drives' FK, and the same outcome; and a fault of a simulated drive
//! stops the trial in both, with the platform in its documented safe state (quick stop).

mod run_common;

use std::path::Path;

use intersync::config::FirmwareConfig;
use intersync::record::Channels;
use intersync::record::channels::{self, CommandMsg, DecisionMsg};
use intersync::session::{Stopped, Task, TrialSpec, run_trial, run_trial_recorded};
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

#[test]
fn a_drive_fault_stops_the_trial_in_both_runtimes_and_quick_stops_the_platform() {
    let dir = std::env::temp_dir().join(format!("intersync-runtimes-fault-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // An EMCY from drive 3 four seconds in: before the estimator's 12 s window allows a cut.
    let inject = "[[drives.inject]]\nnode = 3\nat_s = 4.0\nfault = \"emcy\"\ncode = 0x2310\n";
    let sim_path = dir.join("fault-sim.toml");
    std::fs::write(&sim_path, inject).unwrap();
    let cfg_path = run_common::short_config(&dir, "fault.toml", "127.0.0.1:0", "");
    let text = std::fs::read_to_string(&cfg_path).unwrap();
    let cfg = FirmwareConfig::parse("fault.toml", &text).unwrap();
    let settings = SimSettings::parse("fault-sim.toml", inject, &cfg).unwrap();

    let sim = run_trial(
        &cfg,
        &settings,
        &TrialSpec {
            task: Task::Cutting,
            mode: cfg.sync.mode,
            seed: 0,
            time_limit_s: 60.0,
        },
    )
    .unwrap();
    assert!(!sim.finished && sim.cuts.is_empty(), "{sim:?}");
    match &sim.stopped {
        Some(Stopped::PlatformFault(line)) => assert!(line.contains("0x2310"), "{line}"),
        other => panic!("the simulated trial must stop on the drive fault: {other:?}"),
    }

    let json = dir.join("fault.json");
    let run = run_common::run_trial(
        &cfg_path,
        &json,
        60,
        &["--can", "sim", "--sim-config", sim_path.to_str().unwrap()],
    );
    let v = &run.summary;
    // SAFETY.md, "Supervisor": a drive-side fault quick-stops the drives, exit status 4.
    assert_eq!(run.status.code(), Some(4), "{}\n{}", run.stdout, run.stderr);
    assert!(run.stderr.contains("quick-stopped"), "{}", run.stderr);
    assert_eq!(v["finished"], false, "{v}");
    assert_eq!(v["increments"].as_u64(), Some(0), "{v}");
    let stopped = v["stopped"].as_str().unwrap_or_default();
    assert!(
        stopped.starts_with("the platform stopped: safety fault"),
        "{v}"
    );
}
