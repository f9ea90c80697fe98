//! Platform motion never steps, through the binary on the sim bus, read back from the
//! candump log: drives powered on away from home are ramped in within the limits (both
//! shipped configs); one SIGINT or SIGTERM during `platform` or `run` ramps the targets back
//! to home with Enable operation kept; a panic on the RT thread quick-stops the drives and
//! exits with status 4 and its reason.

mod can_common;

use can_common::*;
use intersync::can::CanFrame;
use intersync::can::cia402::cw;
use intersync::config::FirmwareConfig;
use intersync::kinematics::Pose;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const NODES: [u16; 6] = [1, 2, 3, 4, 5, 6];

/// (controlword, target) of every RPDO1 of `node`, in order.
fn rpdos(log: &[(u64, CanFrame)], node: u16) -> Vec<(u16, i32)> {
    log.iter()
        .filter(|(_, f)| std_id(f) == Some(0x200 + node))
        .map(|(_, f)| word_and_i32(f))
        .collect()
}

/// EMCY frames with a non-zero error code.
fn emcys(log: &[(u64, CanFrame)]) -> Vec<CanFrame> {
    log.iter()
        .filter(|(_, f)| matches!(std_id(f), Some(0x81..=0xFF)) && f.bytes()[..2] != [0, 0])
        .map(|(_, f)| *f)
        .collect()
}

/// Home and the limits of `cfg`, in drive counts per leg: (home, max step per cycle,
/// max change of step per cycle).
fn home_counts(cfg: &Path) -> ([i32; 6], [f64; 6], [f64; 6]) {
    let c = FirmwareConfig::load(cfg).unwrap();
    let home = c.platform.inverse(&Pose::ZERO).unwrap();
    let csp = &c.can.canopen_csp;
    let dt = 1.0 / c.rt.rate_hz;
    let k = csp.counts_per_unit;
    (
        std::array::from_fn(|i| (home[i] * k[i]).round() as i32 + csp.offset_counts[i]),
        std::array::from_fn(|i| c.limits.max_velocity_per_s * dt * k[i].abs()),
        std::array::from_fn(|i| c.limits.max_acceleration_per_s2 * dt * dt * k[i].abs()),
    )
}

/// Every node's targets start at its power-on position, move within the velocity and
/// acceleration limits (one count of rounding each way), end at home, always with Enable
/// operation.
fn assert_ramped(log: &[(u64, CanFrame)], cfg: &Path, initial: [i32; 6]) {
    let (home, v_step, a_step) = home_counts(cfg);
    assert!(emcys(log).is_empty(), "EMCY in the log: {:?}", emcys(log));
    for (i, n) in NODES.into_iter().enumerate() {
        let r = rpdos(log, n);
        assert!(r.len() > 100, "node {n}: {} RPDOs", r.len());
        assert!(
            r.iter().all(|x| x.0 == cw::ENABLE_OPERATION),
            "node {n}: Enable operation throughout"
        );
        let t: Vec<i64> = std::iter::once(initial[i])
            .chain(r.iter().map(|x| x.1))
            .map(i64::from)
            .collect();
        let steps: Vec<i64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        let max_step = steps.iter().map(|s| s.abs()).max().unwrap();
        assert!(
            max_step as f64 <= v_step[i] + 1.0,
            "node {n}: a step of {max_step} counts, limit {}",
            v_step[i]
        );
        let max_dstep = steps.windows(2).map(|w| (w[1] - w[0]).abs()).max().unwrap();
        assert!(
            max_dstep as f64 <= a_step[i] + 2.0,
            "node {n}: a step change of {max_dstep} counts, limit {}",
            a_step[i]
        );
        assert_eq!(r.last().unwrap().1, home[i], "node {n}: back at home");
    }
}

fn platform_away_from_home(tag: &str, cfg_text: &str, initial: Option<[i32; 6]>) {
    let dir = TempDir::new(tag);
    let mut t: toml::Table = cfg_text.parse().unwrap();
    let log = dir.join("can.log");
    set(&mut t, "can.candump_log", log.display().to_string().into());
    let mut sim = toml::Table::new();
    if let Some(at) = initial {
        let v = toml::Value::Array(at.iter().map(|&c| i64::from(c).into()).collect());
        set(&mut sim, "drives.actuator.initial_position_counts", v);
        // servos that can follow what [limits] allows (6 rad/s at 1e6 counts/rad; the sim
        // drive's default is 2e6 counts/s): the ramp in may use it
        set(
            &mut sim,
            "drives.actuator.max_velocity_counts_per_s",
            8.0e6.into(),
        );
    }
    let cfg = write_config(&dir, "fw.toml", &t);
    let sim = write_config(&dir, "sim.toml", &sim);
    let r = intersync(
        &[
            "platform",
            "--config",
            cfg.to_str().unwrap(),
            "--sim-config",
            sim.to_str().unwrap(),
            "--can",
            "sim",
            "--duration",
            "1",
        ],
        Duration::from_secs(60),
    );
    assert!(r.status.success(), "{}\n{}", r.stdout, r.stderr);
    assert!(
        r.stdout.starts_with("platform: completed, ramped home\n"),
        "{}",
        r.stdout
    );
    assert_ramped(&read_candump(&log), &cfg, initial.unwrap_or([0; 6]));
}

#[test]
fn rotary_drives_powered_on_away_from_home_are_ramped_in() {
    // Horns up to 1.2 rad from home (1e6 counts per rad) on the embedded default.
    platform_away_from_home(
        "motion-rotary",
        include_str!("../firmware_cfg/default.toml"),
        Some([1_200_000, -800_000, 300_000, -1_200_000, 0, 600_000]),
    );
}

#[test]
fn linear_actuators_powered_on_retracted_are_ramped_in() {
    // The shipped linear-actuator config: the drives power on at 0 counts (fully retracted,
    // 35 mm below home); this used to stop at cycle 3 with EMCY 0x8611.
    platform_away_from_home(
        "motion-linear",
        include_str!("../firmware_cfg/linear_actuator.toml"),
        None,
    );
}

/// A config file with a candump log at `log`, a 0.5 s stop ramp, ephemeral UDP ports and
/// a short two-cut trial (for `run`).
fn signal_config(dir: &TempDir, log: &Path) -> std::path::PathBuf {
    let mut t = default_table();
    set(&mut t, "can.candump_log", log.display().to_string().into());
    set(&mut t, "rt.stop_ramp_s", 0.5.into());
    set(&mut t, "vision.listen", "127.0.0.1:0".into());
    set(&mut t, "dvrk.listen", "127.0.0.1:0".into());
    write_config(dir, "fw.toml", &t)
}

/// Starts `intersync ARGS`, waits for the platform loop's first status line, sends `sig`
/// and returns (exit code, stdout, stderr).
fn signal_during(args: &[&str], sig: libc::c_int) -> (Option<i32>, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = BufReader::new(child.stderr.take().unwrap());
    let mut seen = String::new();
    let mut line = String::new();
    while !line.starts_with("platform: ") {
        line.clear();
        if stderr.read_line(&mut line).unwrap_or(0) == 0 {
            let _ = child.kill();
            panic!("exited before the loop ran:\n{seen}");
        }
        seen.push_str(&line);
    }
    // SAFETY: kill(2) on our own child.
    assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, sig) }, 0);
    let rest = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut stderr, &mut s);
        s
    });
    let started = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if started.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("did not stop within 30 s of the signal");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut out = String::new();
    let _ = std::io::Read::read_to_string(&mut child.stdout.take().unwrap(), &mut out);
    (status.code(), out, seen + &rest.join().unwrap())
}

/// One signal: the candump log shows every target back at home, Enable operation kept.
fn assert_ramped_home_on(tag: &str, command: &str, sig: libc::c_int) {
    let dir = TempDir::new(tag);
    let log = dir.join("can.log");
    let cfg = signal_config(&dir, &log);
    let c = cfg.to_str().unwrap();
    let args: Vec<&str> = match command {
        "platform" => vec!["platform", "--config", c, "--profile", "x"],
        _ => vec!["run", "--config", c, "--time-limit", "60"],
    };
    let (code, out, err) = signal_during(&args, sig);
    assert_eq!(code, Some(0), "{out}\n{err}");
    assert!(
        format!("{out}{err}").contains("platform: stopped on request, ramped home\n"),
        "{out}\n{err}"
    );
    let frames = read_candump(&log);
    let (home, ..) = home_counts(&cfg);
    assert!(emcys(&frames).is_empty(), "{:?}", emcys(&frames));
    for (i, n) in NODES.into_iter().enumerate() {
        let r = rpdos(&frames, n);
        assert!(
            r.iter().all(|x| x.0 == cw::ENABLE_OPERATION),
            "node {n}: Enable operation kept"
        );
        assert_eq!(
            r.last().unwrap().1,
            home[i],
            "node {n}: target back at home"
        );
    }
}

#[test]
fn sigint_during_platform_ramps_home() {
    assert_ramped_home_on("motion-int-platform", "platform", libc::SIGINT);
}

#[test]
fn sigterm_during_platform_ramps_home() {
    assert_ramped_home_on("motion-term-platform", "platform", libc::SIGTERM);
}

#[test]
fn sigint_during_run_ramps_home() {
    assert_ramped_home_on("motion-int-run", "run", libc::SIGINT);
}

#[test]
fn sigterm_during_run_ramps_home() {
    assert_ramped_home_on("motion-term-run", "run", libc::SIGTERM);
}

#[test]
fn a_panic_on_the_rt_thread_quick_stops_and_exits_4() {
    let dir = TempDir::new("motion-panic");
    let log = dir.join("can.log");
    let mut t = default_table();
    set(&mut t, "can.candump_log", log.display().to_string().into());
    set(&mut t, "rt.stop_ramp_s", 0.5.into());
    let inject: toml::Table = "inject = [{ at_s = 0.5, fault = \"rt-panic\" }]"
        .parse()
        .unwrap();
    let mut sim = toml::Table::new();
    set(&mut sim, "drives.inject", inject["inject"].clone());
    let cfg = write_config(&dir, "fw.toml", &t);
    let sim = write_config(&dir, "sim.toml", &sim);
    let r = intersync(
        &[
            "platform",
            "--config",
            cfg.to_str().unwrap(),
            "--sim-config",
            sim.to_str().unwrap(),
            "--duration",
            "5",
        ],
        Duration::from_secs(60),
    );
    assert_eq!(r.status.code(), Some(4), "{}\n{}", r.stdout, r.stderr);
    assert!(
        r.stdout
            .starts_with("platform: quick-stopped: safety fault (RT loop): thread panicked\n"),
        "{}",
        r.stdout
    );
    assert!(
        r.stderr.ends_with(
            "intersync: platform stopped on a fault: quick-stopped: safety fault (RT loop): thread panicked\n"
        ),
        "{}",
        r.stderr
    );
    let frames = read_candump(&log);
    for n in NODES {
        let r = rpdos(&frames, n);
        let first_qs = r
            .iter()
            .position(|x| x.0 == cw::QUICK_STOP)
            .unwrap_or_else(|| panic!("node {n}: no quick stop after the panic"));
        assert!(first_qs > 400, "node {n}: quick stop from {first_qs}");
        assert!(
            r[first_qs..].iter().all(|x| x.0 == cw::QUICK_STOP),
            "node {n}: quick stop to the end"
        );
    }
}
