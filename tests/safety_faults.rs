//! Faults injected through the binary (issue 13): a stalled release, estimator,
//! vision-ingest or dVRK-receiver thread during `run` (its heartbeat is lost: the platform
//! ramps home, exit 3), a stalled RT loop (the process ends, exit 4), a drive in Fault at
//! boot (refused without `--clear-faults`, accepted with it, 0x603F reported either way) and
//! an slcan peer that closes mid-run (quick stop, exit 4). Each checks the documented exit status and the one-line reason.

mod can_common;
mod run_common;

use can_common::*;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

/// The short trial's config, and the simulator's settings with `inject` under `[drives]`.
fn run_config(dir: &TempDir, inject: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let sim = dir.join("sim.toml");
    std::fs::write(&sim, format!("[drives]\ninject = [{inject}]\n")).unwrap();
    (
        run_common::short_config(&dir.0, "run.toml", "127.0.0.1:0", ""),
        sim,
    )
}

/// `intersync run` with `fault` injected 1 s into the trial for 30 s: the stalled thread's
/// heartbeat is lost, the latch names `source`, the platform ramps home, exit 3, and the
/// trial does not go on.
fn a_stalled_thread_ramps_the_platform_home(tag: &str, fault: &str, source: &str) {
    let dir = TempDir::new(tag);
    let (cfg, sim) = run_config(
        &dir,
        &format!(r#"{{ at_s = 1.0, fault = "{fault}", for_s = 30.0 }}"#),
    );
    let r = intersync(
        &[
            "run",
            "--config",
            cfg.to_str().unwrap(),
            "--sim-config",
            sim.to_str().unwrap(),
            "--time-limit",
            "60",
        ],
        Duration::from_secs(90),
    );
    let reason = format!("safety fault ({source}): heartbeat lost (thread dead or stalled)");
    assert_eq!(r.status.code(), Some(3), "{}\n{}", r.stdout, r.stderr);
    assert!(
        r.stderr
            .contains(&format!("platform: stopped: {reason}; ramped home\n")),
        "{}",
        r.stderr
    );
    assert!(
        r.stderr.ends_with(&format!(
            "intersync: platform stopped on a fault: stopped: {reason}; ramped home\n"
        )),
        "{}",
        r.stderr
    );
    assert!(
        r.stdout
            .contains(&format!("run: stopped: the platform stopped: {reason}\n")),
        "{}",
        r.stdout
    );
    assert!(
        r.stdout.contains("not finished"),
        "the trial did not go on: {}",
        r.stdout
    );
}

#[test]
fn a_stalled_release_thread_loses_its_heartbeat_and_the_platform_ramps_home() {
    a_stalled_thread_ramps_the_platform_home(
        "safety-release-stall",
        "release-stall",
        "release thread",
    );
}

#[test]
fn a_stalled_estimator_thread_loses_its_heartbeat_and_the_platform_ramps_home() {
    a_stalled_thread_ramps_the_platform_home(
        "safety-estimator-stall",
        "estimator-stall",
        "estimator",
    );
}

#[test]
fn a_stalled_vision_ingest_thread_loses_its_heartbeat_and_the_platform_ramps_home() {
    a_stalled_thread_ramps_the_platform_home(
        "safety-ingest-stall",
        "ingest-stall",
        "camera ingest",
    );
}

#[test]
fn a_stalled_dvrk_receiver_loses_its_heartbeat_and_the_platform_ramps_home() {
    a_stalled_thread_ramps_the_platform_home("safety-dvrk-stall", "dvrk-stall", "dVRK link");
}

#[test]
fn a_stalled_rt_loop_ends_the_process_with_status_4() {
    let dir = TempDir::new("safety-rt-stall");
    let t = default_table();
    let inject: toml::Table = "inject = [{ at_s = 0.5, fault = \"rt-stall\", for_s = 60.0 }]"
        .parse()
        .unwrap();
    let mut sim = toml::Table::new();
    set(&mut sim, "drives.inject", inject["inject"].clone());
    let cfg = write_config(&dir, "fw.toml", &t);
    let sim = write_config(&dir, "sim.toml", &sim);
    // the stall lasts 60 s: the process must end on its own well before
    let r = intersync(
        &[
            "platform",
            "--config",
            cfg.to_str().unwrap(),
            "--sim-config",
            sim.to_str().unwrap(),
            "--duration",
            "30",
        ],
        Duration::from_secs(20),
    );
    assert_eq!(r.status.code(), Some(4), "{}\n{}", r.stdout, r.stderr);
    assert!(
        r.stderr
            .contains("safety fault (RT loop): heartbeat lost (thread dead or stalled)\n"),
        "{}",
        r.stderr
    );
    assert!(
        r.stderr.ends_with(
            "intersync: the RT loop is stalled; exiting with status 4 (the drives fault on the missing master heartbeat)\n"
        ),
        "{}",
        r.stderr
    );
}

#[test]
fn a_drive_in_fault_at_boot_is_refused_unless_faults_may_be_cleared() {
    let dir = TempDir::new("safety-boot-fault");
    let t = default_table();
    let mut sim = toml::Table::new();
    set(
        &mut sim,
        "drives.actuator.power_on_fault_codes",
        toml::Value::Array([0, 0, 0, 0x2310, 0, 0].map(toml::Value::Integer).to_vec()),
    );
    let cfg = write_config(&dir, "fw.toml", &t);
    let sim = write_config(&dir, "sim.toml", &sim);
    let args = |clear: bool| {
        let mut a = vec![
            "platform",
            "--config",
            cfg.to_str().unwrap(),
            "--sim-config",
            sim.to_str().unwrap(),
            "--duration",
            "1",
        ];
        if clear {
            a.push("--clear-faults");
        }
        intersync(
            &a.iter().map(|s| &**s).collect::<Vec<_>>(),
            Duration::from_secs(60),
        )
    };
    let refused = args(false);
    assert_eq!(
        refused.status.code(),
        Some(1),
        "{}\n{}",
        refused.stdout,
        refused.stderr
    );
    let line = refused.stderr.lines().last().unwrap_or_default();
    assert!(
        line.starts_with("intersync: ")
            && line.contains("drive(s) in Fault at boot: node 4: 0x2310 (continuous over-current); not cleared (clear with --clear-faults or can.canopen_csp.clear_faults_at_boot = true)"),
        "{}",
        refused.stderr
    );
    assert!(!refused.stdout.contains("platform: "), "nothing ran");

    let cleared = args(true);
    assert!(
        cleared.status.success(),
        "{}\n{}",
        cleared.stdout,
        cleared.stderr
    );
    assert!(
        cleared.stderr.contains("warning: CAN node 4 was in Fault at boot with 0x2310 (continuous over-current); fault-reset as allowed"),
        "{}",
        cleared.stderr
    );
    assert!(
        cleared.stdout.contains("platform: completed, ramped home"),
        "{}",
        cleared.stdout
    );
}

#[test]
fn an_slcan_peer_that_closes_mid_run_quick_stops_and_exits_4() {
    let dir = TempDir::new("safety-slcan-close");
    let rec = dir.join("rec.json");
    let mut emu = KillOnDrop(
        Command::new(hil_python())
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/hil/drive_emulator.py"))
            .args(["--out", rec.to_str().unwrap(), "--close-after-syncs", "200"])
            .args(["--duration-s", "60"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()
            .expect("start the drive emulator"),
    );
    let mut line = String::new();
    // kept open to the end: the emulator prints a last line when it exits
    let mut emu_out = BufReader::new(emu.0.stdout.take().unwrap());
    emu_out.read_line(&mut line).unwrap();
    let pty = line
        .strip_prefix("PTY ")
        .unwrap_or_else(|| panic!("no `PTY <path>` from the emulator: {line:?}"))
        .trim()
        .to_string();
    let mut t = default_table();
    set(&mut t, "rt.rate_hz", 200.0.into());
    let cfg = write_config(&dir, "fw.toml", &t);
    let r = intersync(
        &[
            "platform",
            "--config",
            cfg.to_str().unwrap(),
            "--can",
            &format!("slcan:{pty}"),
            "--duration",
            "20",
        ],
        Duration::from_secs(40),
    );
    assert_eq!(r.status.code(), Some(4), "{}\n{}", r.stdout, r.stderr);
    let reason = "quick-stopped: safety fault (CAN monitor): CAN receive failed (backend closed or I/O error)";
    assert!(
        r.stdout.starts_with(&format!("platform: {reason}\n")),
        "{}",
        r.stdout
    );
    assert!(
        r.stderr.ends_with(&format!(
            "intersync: platform stopped on a fault: {reason}\n"
        )),
        "{}",
        r.stderr
    );
    let _ = emu.0.wait();
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&rec).unwrap()).unwrap();
    assert!(
        rec["closed_after_syncs"].as_u64().unwrap() >= 200,
        "the peer closed mid-run: {}",
        rec["closed_after_syncs"]
    );
}
