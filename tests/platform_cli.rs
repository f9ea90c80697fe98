//! `intersync platform` and `intersync bench latency` end to end: the summary, the response
//! to SIGINT (ramp home; a second one stops at once), missing RT privileges, bad profiles.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn intersync(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_intersync"));
    c.args(args).current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// A copy of the default config with a short stop ramp, in a fresh temporary directory.
fn short_ramp_config(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("intersync-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("box.toml");
    let cfg = include_str!("../firmware_cfg/default.toml")
        .replace("stop_ramp_s = 2.0", "stop_ramp_s = 0.5");
    std::fs::write(&path, cfg).unwrap();
    path
}

/// Starts the platform and waits until its loop reports its first second.
fn start_platform(config: &std::path::Path) -> (Child, BufReader<std::process::ChildStderr>) {
    let mut child = intersync(&[
        "platform",
        "--config",
        config.to_str().unwrap(),
        "--profile",
        "x",
    ])
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let mut stderr = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    while line.is_empty() || !line.starts_with("platform: ") {
        line.clear();
        if stderr.read_line(&mut line).unwrap_or(0) == 0 {
            let status = child.wait();
            panic!("platform exited before running: {status:?}");
        }
    }
    (child, stderr)
}

fn signal(child: &Child, sig: libc::c_int) {
    // SAFETY: plain kill(2) on our own child.
    assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, sig) }, 0);
}

fn wait(child: Child, limit: Duration) -> Output {
    let started = Instant::now();
    let id = child.id();
    let out = std::thread::spawn(move || child.wait_with_output().unwrap());
    while !out.is_finished() {
        if started.elapsed() > limit {
            // SAFETY: kill(2) on our child that failed to stop.
            unsafe { libc::kill(id as libc::pid_t, libc::SIGKILL) };
            panic!("platform did not stop within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    out.join().unwrap()
}

#[test]
fn platform_runs_for_its_duration_and_prints_a_summary() {
    let o = intersync(&["platform", "--profile", "debridement", "--duration", "0.5"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let s = text(&o.stdout);
    assert!(s.starts_with("platform: completed, ramped home\n"), "{s}");
    assert!(s.contains("missed deadlines "), "{s}");
    assert!(s.contains("clamps 0, IK faults 0"), "{s}");
    assert!(s.contains("wake-up latency: p50 "), "{s}");
    assert!(s.contains("compute per cycle: p50 "), "{s}");
}

#[test]
fn sigint_ramps_home_then_stops() {
    let config = short_ramp_config("sigint");
    let (child, _stderr) = start_platform(&config);
    signal(&child, libc::SIGINT);
    let o = wait(child, Duration::from_secs(20));
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stdout).starts_with("platform: stopped on request, ramped home\n"),
        "{}",
        text(&o.stdout)
    );
}

#[test]
fn a_second_signal_stops_at_once() {
    let config = short_ramp_config("twice");
    let (child, _stderr) = start_platform(&config);
    signal(&child, libc::SIGTERM);
    signal(&child, libc::SIGINT);
    let o = wait(child, Duration::from_secs(20));
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stdout).starts_with("platform: quick-stopped (second stop request), not ramped\n"),
        "{}",
        text(&o.stdout)
    );
}

/// Runs the command with CAP_SYS_NICE and CAP_IPC_LOCK dropped and RT limits at zero
/// (`setpriv` and `prlimit` from util-linux), so neither SCHED_FIFO nor mlockall is allowed.
fn unprivileged(args: &[&str]) -> Output {
    Command::new("setpriv")
        .args([
            "--bounding-set=-sys_nice,-ipc_lock",
            "--inh-caps=-sys_nice,-ipc_lock",
            "--",
            "prlimit",
            "--rtprio=0",
            "--memlock=65536",
        ])
        .arg(env!("CARGO_BIN_EXE_intersync"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("setpriv and prlimit (util-linux) are required for this test")
}

#[test]
fn without_rt_privileges_it_warns_and_runs_or_refuses_with_require_rt() {
    let o = unprivileged(&["platform", "--profile", "x", "--duration", "0.2"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let e = text(&o.stderr);
    assert!(e.contains("warning: SCHED_FIFO priority 80 refused"), "{e}");
    assert!(e.contains("warning: mlockall failed"), "{e}");
    assert!(
        e.contains("LimitRTPRIO") && e.contains("CAP_SYS_NICE") && e.contains("limits.conf"),
        "{e}"
    );

    let o = unprivileged(&[
        "platform",
        "--profile",
        "x",
        "--duration",
        "0.2",
        "--require-rt",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o.stdout));
    assert!(
        text(&o.stderr).contains("real-time setup required (--require-rt) but: "),
        "{}",
        text(&o.stderr)
    );
    assert!(text(&o.stdout).is_empty());
}

#[test]
fn bench_latency_prints_cyclictest_lines() {
    let o = intersync(&[
        "bench",
        "latency",
        "--duration",
        "0.3",
        "--histogram",
        "20",
        "--interval-us",
        "500",
    ])
    .output()
    .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let s = text(&o.stdout);
    let lines: Vec<&str> = s.lines().collect();
    let t: Vec<&str> = lines[0].split_whitespace().collect();
    assert_eq!(&t[..2], &["T:", "0"], "{}", lines[0]);
    for field in ["P:80", "I:500", "C:", "Min:", "Act:", "Avg:", "Max:"] {
        assert!(lines[0].contains(field), "{field} in {}", lines[0]);
    }
    assert_eq!(lines[1], "# Histogram");
    for (us, row) in lines[2..22].iter().enumerate() {
        let (bin, count) = row.split_once(' ').unwrap();
        assert_eq!(bin, format!("{us:06}"));
        assert_eq!(count.len(), 6, "{row}");
    }
    for (line, prefix) in lines[22..28].iter().zip([
        "# Total:",
        "# Min Latencies:",
        "# Avg Latencies:",
        "# Max Latencies:",
        "# Histogram Overflows:",
        "compute per cycle: p50 ",
    ]) {
        assert!(line.starts_with(prefix), "{line}");
    }
    let compute = lines[27];
    assert!(
        compute.contains(" p99 ") && compute.contains(" p99.9 ") && compute.contains(" max "),
        "{compute}"
    );
}

#[test]
fn bad_profiles_exit_2_before_moving() {
    let o = intersync(&["platform", "--profile", "nope", "--duration", "1"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(
        text(&o.stderr).contains("unknown profile `nope`; valid names: x, 3d, 6d, debridement"),
        "{}",
        text(&o.stderr)
    );

    let dir = std::env::temp_dir().join(format!("intersync-wide-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("wide.toml");
    let wide = "\n[motion.profiles.wide.sine]\nx = { amplitude_m = 0.08, frequency_hz = 0.2 }\n";
    std::fs::write(
        &path,
        format!("{}{wide}", include_str!("../firmware_cfg/default.toml")),
    )
    .unwrap();
    let o = intersync(&[
        "platform",
        "--config",
        path.to_str().unwrap(),
        "--profile",
        "wide",
        "--duration",
        "10",
    ])
    .output()
    .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(
        text(&o.stderr).contains("profile `wide`: axis x at t = "),
        "{}",
        text(&o.stderr)
    );
    assert!(text(&o.stdout).is_empty());
}
