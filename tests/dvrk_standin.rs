//! `intersync run` with `dvrk.backend = "udp"` against an independent streamer stand-in
//! (tools/hil/dvrk_streamer.py, written from the sawSocketStreamer / osaSocket / dVRK arm
//! semantics): it sends from an ephemeral port and replies to the last sender, so the trial
//! only completes if the client receives and sends on one socket. Then each arm-link hazard
//! injected on loopback: forged reports from another port (redirect, busy flap, wild pose),
//! a forged pose from the streamer itself, the arm going to FAULT, and an unreachable goal
//! that the arm answers with only an error message.
//!
//! Needs INTERSYNC_HIL_PYTHON (tools/test.sh sets it; the stand-in uses the standard
//! library only); without it these tests fail, as the CAN interop test does.

mod run_common;

use serde_json::Value;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

fn hil_python() -> String {
    let p = std::env::var("INTERSYNC_HIL_PYTHON").unwrap_or_else(|_| {
        panic!(
            "INTERSYNC_HIL_PYTHON is not set: run the tests with tools/test.sh, which creates \
             the venv (target/hil-venv) this test runs tools/hil/dvrk_streamer.py with"
        )
    });
    assert!(
        Path::new(&p).exists(),
        "INTERSYNC_HIL_PYTHON={p} does not exist: run the tests with tools/test.sh"
    );
    p
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("intersync-standin-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A free loopback UDP port for the client (the stand-in must know it before either starts).
fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The embedded default, the real arm link on `port`, a short trial (two 5 mm cuts on a
/// 20 mm, 0.25 Hz motion) with `cutting` keys added to `[tasks.cutting]` (and `[sync]` keys
/// after a line `[sync]` in it).
fn config(dir: &Path, port: u16, cutting: &str) -> PathBuf {
    let (cutting, sync) = cutting.split_once("[sync]\n").unwrap_or((cutting, ""));
    let text = run_common::short_trial("127.0.0.1:0", &format!("127.0.0.1:{port}"))
        .replace("[tasks.cutting]\n", &format!("[tasks.cutting]\n{cutting}"))
        .replace("[sync]\n", &format!("[sync]\n{sync}"))
        .replace("[dvrk]\n", "[dvrk]\nbackend = \"udp\"\n");
    let path = dir.join("standin.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn standin(port: u16, args: &[&str]) -> Child {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/hil/dvrk_streamer.py");
    Command::new(hil_python())
        .arg(script)
        .args(["--dest", &format!("127.0.0.1:{port}"), "--duration", "120"])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the stand-in")
}

struct Outcome {
    ok: bool,
    status: Option<i32>,
    stdout: String,
    stderr: String,
    summary: Value,
    standin: Value,
}

/// Run `intersync run --mode mode` against a stand-in started with `args`.
fn run(tag: &str, mode: &str, cutting: &str, args: &[&str]) -> Outcome {
    let dir = temp_dir(tag);
    let port = free_port();
    let cfg = config(&dir, port, cutting);
    let json = dir.join("summary.json");
    let mut arm = standin(port, args);
    let out = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(["run", "--config", cfg.to_str().unwrap(), "--mode", mode])
        .args(["--json", json.to_str().unwrap(), "--time-limit", "60"])
        .output()
        .unwrap();
    // SIGTERM: the stand-in prints its counters and exits.
    let _ = Command::new("kill")
        .args(["-TERM", &arm.id().to_string()])
        .status();
    let _ = arm.wait();
    let mut arm_out = String::new();
    if let Some(mut s) = arm.stdout.take() {
        std::io::Read::read_to_string(&mut s, &mut arm_out).unwrap();
    }
    let standin = serde_json::from_str(arm_out.trim()).unwrap_or(Value::Null);
    let summary = std::fs::read_to_string(&json)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    Outcome {
        ok: out.status.success(),
        status: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).into(),
        stderr: String::from_utf8_lossy(&out.stderr).into(),
        summary,
        standin,
    }
}

impl Outcome {
    fn context(&self) -> String {
        format!(
            "stdout:\n{}\nstderr:\n{}\nstand-in: {}",
            self.stdout, self.stderr, self.standin
        )
    }

    fn link(&self, key: &str) -> u64 {
        self.summary["dvrk"]["link"][key]
            .as_u64()
            .unwrap_or(u64::MAX)
    }
}

#[test]
fn a_full_trial_tracks_with_servo_cp_and_finishes_against_the_real_streamer_semantics() {
    // servo_cp cancels a trajectory on the real arm, so full mode streams servo_cp only and
    // never has a move_cp cancelled under it. The stand-in applies a servo_cp as it arrives
    // (about 0.03 s to the measured pose), far from the default prior (0.358 s, the simulated
    // arm's): full mode learns the delay from the measured pose, on the default config.
    let o = run("full", "full", "", &[]);
    assert!(o.ok, "{}", o.context());
    let s = &o.summary;
    assert_eq!(s["finished"], true, "{}", o.context());
    assert_eq!(s["increments"], 2);
    // Full mode's cut error is the spread of the jaw's 0.44 s close while the arm waits at
    // the predicted point: on the gauze (the 10 mm disengage limit), not intermittent's mm.
    assert!(
        s["max_error_mm"].as_f64().unwrap() < 10.0,
        "{}",
        o.context()
    );
    // The delay was learned from the measured pose, near the stand-in's, not the prior.
    let d = &s["servo_delay"];
    assert_eq!(d["learned"], true, "{}", o.context());
    let delay = d["delay_s"].as_f64().unwrap();
    assert!((0.0..0.15).contains(&delay), "{}", o.context());
    // No move was cancelled by the stream, and none completed off its goal.
    assert_eq!(o.link("idle_off_goal"), 0, "{}", o.context());
    assert_eq!(o.standin["redirected"], 0, "{}", o.context());
}

#[test]
fn an_arm_that_is_enabled_before_its_first_pose_is_waited_for_not_planned_from_the_origin() {
    // The stand-in reports ENABLED for a second before it publishes any measured_cp. The
    // scheduler starts from the arm's pose, so start-up must wait for one: before, full
    // mode ramped from (0, 0, 0) and had its first set-point refused (a CI flake whenever
    // the state came in before the pose).
    let o = run("no-pose", "full", "", &["--pose-after", "1.0"]);
    assert!(o.ok, "{}", o.context());
    assert_eq!(o.summary["finished"], true, "{}", o.context());
    assert_eq!(o.summary["increments"], 2, "{}", o.context());
    assert_eq!(o.summary["goals_refused"], 0, "{}", o.context());
}

#[test]
fn an_intermittent_trial_finishes_against_the_real_streamer_semantics() {
    // The real PSM limits, State written as an integer (cisst 1.2.x).
    let o = run(
        "intermittent",
        "intermittent",
        "",
        &["--state-encoding", "integer"],
    );
    assert!(o.ok, "{}", o.context());
    let s = &o.summary;
    assert_eq!(s["finished"], true, "{}", o.context());
    assert_eq!(s["increments"], 2);
    assert!(s["max_error_mm"].as_f64().unwrap() < 6.0, "{}", o.context());
    // Every command came from the port the reports go to: the stand-in never redirected.
    assert_eq!(o.standin["redirected"], 0, "{}", o.context());
    assert!(o.standin["commands"].as_u64().unwrap() >= 4);
    assert_eq!(o.link("wrong_port") + o.link("implausible_pose"), 0);
    assert!(o.link("completed") >= 4, "{}", o.context());
    assert!(
        o.stdout.contains("run: dvrk: streamer 127.0.0.1:"),
        "{}",
        o.stdout
    );
}

#[test]
fn forged_reports_from_another_port_are_dropped_and_never_redirect_commands() {
    for attack in ["redirect", "flap", "pose"] {
        let o = run(
            attack,
            "intermittent",
            "",
            &["--attack", attack, "--attack-after", "0.5"],
        );
        assert!(o.ok, "{attack}: {}", o.context());
        assert_eq!(o.summary["finished"], true, "{attack}: {}", o.context());
        assert!(o.link("wrong_port") > 10, "{attack}: {}", o.context());
        assert_eq!(o.link("implausible_pose"), 0, "{attack}");
        // The arm got every command (and no forged pose was taken for the tip).
        assert!(o.standin["commands"].as_u64().unwrap() >= 4, "{attack}");
        assert!(
            o.summary["max_error_mm"].as_f64().unwrap() < 6.0,
            "{attack}: {}",
            o.context()
        );
        assert!(
            o.stdout.contains("from another port"),
            "{attack}: {}",
            o.stdout
        );
    }
}

#[test]
fn a_forged_pose_from_the_streamer_stops_the_task_as_a_link_fault() {
    let o = run("wildpose", "intermittent", "", &["--forge-pose-after", "3"]);
    let s = &o.summary;
    assert_eq!(s["finished"], false, "{}", o.context());
    let why = s["stopped"].as_str().unwrap_or("");
    assert!(
        why.contains("measured_cp 707 mm from the base origin"),
        "{}",
        o.context()
    );
    assert_eq!(o.link("implausible_pose"), 1);
}

#[test]
fn an_arm_fault_stops_the_task() {
    let o = run("fault", "intermittent", "", &["--fault-after", "3"]);
    let why = o.summary["stopped"].as_str().unwrap_or("");
    assert!(why.contains("FAULT"), "{}", o.context());
    assert_eq!(o.summary["finished"], false);
    // The supervisor's latch: the platform ramped home, exit status 3 with the reason.
    assert_eq!(o.status, Some(3), "{}", o.context());
    assert!(
        o.stderr
            .contains("safety fault (dVRK link): arm fault or dVRK link fault"),
        "{}",
        o.context()
    );
}

#[test]
fn an_unreachable_goal_stops_the_task_with_the_arms_error_not_a_timeout() {
    // The line 300 mm deep: beyond the PSM's 240 mm insertion, so the IK fails (the arm
    // workspace bound, which would refuse it before sending, is widened to let it through).
    let o = run(
        "ik",
        "intermittent",
        "start_m = [0.0, -0.005, -0.3]\n[sync]\nworkspace_min_m = [-0.1, -0.1, -0.4]\n",
        &[],
    );
    let why = o.summary["stopped"].as_str().unwrap_or("");
    assert!(
        why.contains("dVRK arm error: PSM1: unable to solve inverse kinematics"),
        "{}",
        o.context()
    );
    assert!(!why.contains("not complete"), "not a timeout: {why}");
    assert_eq!(o.link("arm_errors"), 1);
    assert_eq!(o.standin["ik_failures"], 1);
}
