//! Interop with independent CANopen peers: `intersync platform --can slcan:<pty>` on one
//! end of a pty, python-can's slcan bus with six canopen LocalNode drives
//! (tools/hil/drive_emulator.py) on the other. Checks that the drives got our boot
//! sequence (NMT, every SDO write) and answered it; that the RPDO targets they recorded
//! over the 2 s run are those of the loop's cycles, each the counts of the platform IK of
//! the motion profile at its cycle's deadline (the loop's recording, `--record`, gives
//! each cycle's deadline; after deadlines a loaded host made the loop skip, which it
//! counts, the rate limiter's bounded catch-up: `record_common::check_setpoints`), and
//! that no SYNC went out with the set-point of a deadline already superseded; the SYNC
//! period against jitter bounds;
//! and that python-can's `can.LogReader` reads our candump log with the same frames
//! the drives received (tools/hil/check_candump.py).
//!
//! Needs a python with python-can, canopen and pyserial in INTERSYNC_HIL_PYTHON, which
//! tools/test.sh sets up; without it this test fails (it is the interop proof).

mod can_common;
mod record_common;

use can_common::*;
use intersync::can::CanFrame;
use intersync::can::cia402::{cw, obj};
use intersync::can::config::DRIVE_VELOCITY_MARGIN;
use intersync::config::FirmwareConfig;
use intersync::motion::Profile;
use intersync::record::channels::{self, CanFrameMsg, PlatformDropsMsg, RtStatsMsg, SetpointMsg};
use intersync::rt::clock::ns_to_s;
use record_common::{check_setpoints, messages, parse, skipped_deadlines};
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

const RATE_HZ: f64 = 200.0;
const DURATION_S: f64 = 2.0;
const PROFILE: &str = "x";
/// What the emulator's drives report as their actual position at power-on.
const INITIAL_POSITION: i64 = 1000;

fn tools() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/hil")
}

/// One platform cycle as the candump log shows it: the SYNC's time and the six targets.
#[derive(Debug)]
struct Cycle {
    t_ns: u64,
    counter: Option<u8>,
    rpdo: [Option<(u16, i32)>; 6],
}

/// Groups the log into cycles: each SYNC opens one, the RPDOs after it belong to it.
fn cycles(log: &[(u64, CanFrame)], nodes: &[u8; 6]) -> Vec<Cycle> {
    let mut out: Vec<Cycle> = Vec::new();
    for (t, f) in log {
        match std_id(f) {
            Some(0x080) => out.push(Cycle {
                t_ns: *t,
                counter: f.bytes().first().copied(),
                rpdo: [None; 6],
            }),
            Some(id) if (0x201..=0x27F).contains(&id) => {
                let i = nodes
                    .iter()
                    .position(|&n| u16::from(n) == id - 0x200)
                    .unwrap_or_else(|| panic!("RPDO to unknown node 0x{id:03X}"));
                let c = out.last_mut().expect("an RPDO before the first SYNC");
                assert!(
                    c.rpdo[i].is_none(),
                    "two RPDOs to node {} in one cycle",
                    nodes[i]
                );
                c.rpdo[i] = Some(word_and_i32(f));
            }
            _ => {}
        }
    }
    out
}

fn json_i64s(v: &Value) -> Vec<i64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_i64().unwrap())
        .collect()
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn six_canopen_drives_over_slcan_follow_the_platform_ik() {
    let py = hil_python();
    let dir = TempDir::new("interop");
    let (rec_path, log_path) = (dir.join("rec.json"), dir.join("can.log"));
    let mcap_path = dir.join("platform.mcap");

    let mut emu = KillOnDrop(
        Command::new(&py)
            .arg(tools().join("drive_emulator.py"))
            .args(["--out", rec_path.to_str().unwrap()])
            .args(["--initial-position", &INITIAL_POSITION.to_string()])
            .args(["--duration-s", "60", "--idle-exit-s", "1.0"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()
            .expect("start the drive emulator"),
    );
    let emu = &mut emu.0;
    let mut emu_out = BufReader::new(emu.stdout.take().unwrap());
    let mut line = String::new();
    emu_out.read_line(&mut line).unwrap();
    let pty = match line.strip_prefix("PTY ") {
        Some(p) => p.trim().to_string(),
        None => {
            let _ = emu.kill();
            panic!("the emulator did not print `PTY <path>` (got {line:?}); is {py} the venv?");
        }
    };

    let mut t = default_table();
    set(&mut t, "rt.rate_hz", RATE_HZ.into());
    set(
        &mut t,
        "can.candump_log",
        log_path.display().to_string().into(),
    );
    let cfg_path = write_config(&dir, "fw.toml", &t);
    let run = intersync(
        &[
            "platform",
            "--config",
            cfg_path.to_str().unwrap(),
            "--can",
            &format!("slcan:{pty}"),
            "--profile",
            PROFILE,
            "--duration",
            &DURATION_S.to_string(),
            "--record",
            mcap_path.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    let (out, err) = (&run.stdout, &run.stderr);
    if !run.status.success() {
        let _ = emu.kill();
        panic!("intersync platform failed:\n{out}\n{err}");
    }
    assert!(out.contains("platform: completed, ramped home"), "{out}");
    assert!(!err.contains("CAN fault"), "{err}");
    let can_line = out
        .lines()
        .find(|l| l.starts_with("CAN "))
        .unwrap_or_else(|| panic!("no CAN summary line:\n{out}"));
    assert!(can_line.starts_with("CAN slcan"), "{can_line}");
    assert_eq!(counter(can_line, "queue full"), 0, "{can_line}");
    assert_eq!(counter(can_line, "tx errors"), 0, "{can_line}");
    assert_eq!(counter(can_line, "malformed"), 0, "{can_line}");
    assert!(
        counter(can_line, "rx") > 0,
        "the drives answered nothing: {can_line}"
    );
    assert!(
        can_line.ends_with(" lines, 0 dropped"),
        "candump dropped lines: {can_line}"
    );
    assert_eq!(counter(out, "IK faults"), 0, "{out}");
    let missed = counter(out, "missed deadlines");
    // The limiter acts only on the catch-up after skipped deadlines (checked below).
    if missed == 0 {
        assert_eq!(counter(out, "clamps"), 0, "{out}");
    }

    let mut emu_exited = false;
    for _ in 0..150 {
        if emu.try_wait().unwrap().is_some() {
            emu_exited = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    if !emu_exited {
        let _ = emu.kill();
        panic!("the emulator did not exit after the run");
    }
    let mut summary = String::new();
    emu_out.read_line(&mut summary).unwrap();
    assert!(emu.wait().unwrap().success(), "emulator failed: {summary}");
    let rec: Value = serde_json::from_str(&std::fs::read_to_string(&rec_path).unwrap()).unwrap();

    // --- what we sent, from the candump log, against the IK ---
    let cfg = FirmwareConfig::load(&cfg_path).unwrap();
    let csp = &cfg.can.canopen_csp;
    let period_ns = cfg.rt.period_ns();
    assert_eq!(period_ns, 5_000_000);
    let log = read_candump(&log_path);
    let cyc = cycles(&log, &csp.node_ids);
    let n = cyc.len();
    assert!(
        n >= (DURATION_S * RATE_HZ) as usize - 5 - missed as usize,
        "{n} cycles in the log"
    );
    for (j, c) in cyc.iter().enumerate() {
        assert!(
            c.rpdo.iter().all(Option::is_some),
            "cycle {j}: RPDOs {:?}",
            c.rpdo
        );
        // the SYNC counter runs 1..=tpdo_every_n_sync per sent cycle
        let every = usize::from(csp.tpdo_every_n_sync);
        assert_eq!(
            c.counter,
            Some((1 + j % every) as u8),
            "cycle {j}: SYNC counter"
        );
    }
    // Cycle j of the log is the loop's j-th cycle: its deadline and set-points are in the
    // recording, and its RPDOs carry exactly the recorded targets.
    let all = messages(&mcap_path);
    let setpoints: Vec<SetpointMsg> = parse(&all, channels::SETPOINT);
    let drops: Vec<PlatformDropsMsg> = parse(&all, channels::PLATFORM_RECORD_STATS);
    assert_eq!(
        drops,
        vec![PlatformDropsMsg::default()],
        "the recording kept every cycle"
    );
    let stats: Vec<RtStatsMsg> = parse(&all, channels::RT_STATS);
    let stats = stats.last().expect("RT statistics");
    assert_eq!(stats.missed_deadlines, missed);
    assert_eq!(
        setpoints.len(),
        n,
        "a recorded set-point per cycle in the log"
    );
    for (j, (c, s)) in cyc.iter().zip(&setpoints).enumerate() {
        let wire: Vec<i32> = c.rpdo.iter().map(|r| r.unwrap().1).collect();
        assert_eq!(
            Some(&wire[..]),
            s.target_counts.as_ref().map(|t| &t[..]),
            "cycle {j}: the RPDO targets are the recorded cycle's"
        );
    }
    let skipped = skipped_deadlines(&setpoints, period_ns);
    assert!(
        skipped <= missed,
        "{skipped} deadlines missing between cycles, {missed} counted missed"
    );
    // k_j: cycle j's deadline in periods since the first.
    let t0 = setpoints[0].t_ns;
    let k: Vec<u64> = setpoints
        .iter()
        .map(|s| (s.t_ns - t0) / period_ns)
        .collect();
    // Each SYNC went out after its cycle's deadline and before the next (the loop's clock,
    // as the recording stamps the frames it queued): a SYNC sent later carries a superseded
    // set-point. Only a cycle preempted between its wake-up and its send can do that, and
    // the loop counts the deadlines it overran.
    let syncs: Vec<u64> = parse::<CanFrameMsg>(&all, channels::CAN_FRAME)
        .iter()
        .filter(|f| f.direction == "tx" && f.id == 0x080)
        .map(|f| f.t_ns)
        .collect();
    assert_eq!(syncs.len(), n, "a recorded SYNC per cycle");
    let mut stale = 0u64;
    for (j, (&at, s)) in syncs.iter().zip(&setpoints).enumerate() {
        assert!(at >= s.t_ns, "cycle {j}: SYNC sent before its deadline");
        if at - s.t_ns >= period_ns {
            stale += 1;
        }
    }
    assert!(
        stale <= missed,
        "{stale} SYNCs sent a period or more after their deadline, {missed} deadlines missed"
    );
    let profile = cfg.motion.build(Some(PROFILE), Some(DURATION_S)).unwrap();
    let checked = check_setpoints(&cfg, &profile, &setpoints, stats.profile_start_ns);
    assert!(
        checked as u64 + skipped >= (DURATION_S * RATE_HZ) as u64 - 2,
        "{checked} set-points checked against the IK, {skipped} deadlines skipped"
    );
    let counts_of = |t_s: f64| -> Vec<i64> {
        let q = cfg.platform.inverse(&profile.pose_at(t_s)).unwrap();
        q.iter()
            .enumerate()
            .map(|(i, qi)| {
                (qi * csp.counts_per_unit[i]).round() as i64 + i64::from(csp.offset_counts[i])
            })
            .collect()
    };
    let sent = |c: &Cycle, i: usize| i64::from(c.rpdo[i].unwrap().1);
    // The drives power on at INITIAL_POSITION, away from home: the loop first ramps them
    // home within the limits (one period's travel at most per cycle, skipped deadlines or
    // not), then starts the profile (at rest at home).
    let home = counts_of(0.0);
    let at_home = cyc
        .iter()
        .position(|c| (0..6).all(|i| (sent(c, i) - home[i]).abs() <= 1))
        .expect("the targets never reach home");
    let step_max = (cfg.limits.max_velocity_per_s * ns_to_s(period_ns) * csp.counts_per_unit[0])
        .ceil() as i64
        + 1;
    let mut previous = [INITIAL_POSITION; 6];
    for (j, c) in cyc[..at_home].iter().enumerate() {
        for (i, p) in previous.iter_mut().enumerate() {
            let step = (sent(c, i) - *p).abs();
            assert!(
                step <= step_max,
                "ramp-in cycle {j}, axis {i}: a step of {step} counts (limit {step_max})"
            );
            *p = sent(c, i);
        }
    }
    assert!(
        at_home > 0,
        "the drives started at {INITIAL_POSITION} counts, home is {home:?}: no ramp-in"
    );
    for (j, c) in cyc.iter().enumerate() {
        for (i, r) in c.rpdo.iter().enumerate() {
            assert_eq!(
                r.unwrap().0,
                cw::ENABLE_OPERATION,
                "cycle {j}, axis {i}: controlword"
            );
        }
    }
    // the profile really moved the drives
    let span: i64 = (0..6)
        .map(|i| {
            let v: Vec<i64> = cyc
                .iter()
                .map(|c| i64::from(c.rpdo[i].unwrap().1))
                .collect();
            v.iter().max().unwrap() - v.iter().min().unwrap()
        })
        .max()
        .unwrap();
    assert!(span > 10_000, "targets span only {span} counts");

    // --- what the drives received: exactly those RPDOs, in order ---
    assert!(
        summary.starts_with(&format!("recorded {n} SYNC and {} RPDO", 6 * n)),
        "emulator: {summary}; we sent {n} cycles"
    );
    for (i, node) in csp.node_ids.iter().enumerate() {
        let got = rec["rpdo"][node.to_string()]
            .as_array()
            .unwrap_or_else(|| panic!("node {node}: no RPDO recorded"));
        assert_eq!(got.len(), n, "node {node}: RPDO count");
        for (j, (g, c)) in got.iter().zip(&cyc).enumerate() {
            let (word, target) = c.rpdo[i].unwrap();
            assert_eq!(
                (g[1].as_i64(), g[2].as_i64()),
                (Some(i64::from(word)), Some(i64::from(target))),
                "node {node} cycle {j}"
            );
        }
    }
    let counters = json_i64s(&rec["sync_counter"]);
    assert_eq!(counters.len(), n);
    assert!(
        counters
            .iter()
            .enumerate()
            .all(|(j, &c)| c == 1 + (j as i64 % i64::from(csp.tpdo_every_n_sync))),
        "SYNC counters at the drives"
    );

    // --- the boot sequence, as the drives saw it ---
    let ip_exp = -3i64;
    for (i, node) in csp.node_ids.iter().enumerate() {
        let key = node.to_string();
        let nmt = json_i64s(&rec["nmt"][&key]);
        let reset = nmt.iter().position(|&c| c == 0x82 || c == 0x81);
        let start = nmt.iter().position(|&c| c == 0x01);
        assert!(
            matches!((reset, start), (Some(r), Some(s)) if r < s),
            "node {node}: NMT commands {nmt:?} (want a reset, then start)"
        );
        let writes: Vec<(i64, i64, i64)> = rec["sdo"][&key]
            .as_array()
            .unwrap_or_else(|| panic!("node {node}: no SDO write"))
            .iter()
            .map(|w| {
                let v = json_i64s(w);
                (v[0], v[1], v[2])
            })
            .collect();
        let id = i64::from(*node);
        let range = cfg.platform.actuator.range();
        let limit_counts =
            |q: f64| (q * csp.counts_per_unit[i]).round() as i32 + csp.offset_counts[i];
        let every = i64::from(csp.tpdo_every_n_sync);
        let hb = i64::from(csp.producer_heartbeat_ms);
        let consumer = (i64::from(csp.master_node_id) << 16) | i64::from(csp.consumer_heartbeat_ms);
        let od = |o: u16| i64::from(o);
        let map = |o: u16, bits: i64| (od(o) << 16) | bits;
        let config = [
            (od(obj::MODES_OF_OPERATION), 0, i64::from(obj::MODE_CSP)),
            (od(obj::INTERPOLATION_PERIOD), 1, 5),
            (od(obj::INTERPOLATION_PERIOD), 2, ip_exp as u8 as i64),
            (0x1006, 0, 0),
            (0x1019, 0, every),
            (0x1006, 0, (period_ns / 1000) as i64),
            (0x1017, 0, hb),
            (0x1016, 1, consumer),
            (0x1400, 1, 0x8000_0000 | (0x200 + id)),
            (0x1400, 2, 1),
            (0x1600, 0, 0),
            (0x1600, 1, map(obj::CONTROLWORD, 16)),
            (0x1600, 2, map(obj::TARGET_POSITION, 32)),
            (0x1600, 0, 2),
            (0x1400, 1, 0x200 + id),
            (0x1800, 1, 0x8000_0000 | (0x180 + id)),
            (0x1800, 2, every),
            (0x1800, 6, 1 + (i as i64 % every)),
            (0x1A00, 0, 0),
            (0x1A00, 1, map(obj::STATUSWORD, 16)),
            (0x1A00, 2, map(obj::POSITION_ACTUAL, 32)),
            (0x1A00, 0, 2),
            (0x1800, 1, 0x180 + id),
            // the drive-side limits, from the config: the actuator range in counts, the
            // following-error window, the velocity limit with its documented margin
            (0x607D, 1, limit_counts(range[0]) as u32 as i64),
            (0x607D, 2, limit_counts(range[1]) as u32 as i64),
            (0x6065, 0, i64::from(csp.following_error_window_counts)),
            (
                0x607F,
                0,
                (cfg.limits.max_velocity_per_s
                    * csp.counts_per_unit[i].abs()
                    * DRIVE_VELOCITY_MARGIN)
                    .round() as i64,
            ),
        ];
        assert!(
            writes.len() > config.len(),
            "node {node}: {} SDO writes",
            writes.len()
        );
        assert_eq!(
            writes[..config.len()],
            config,
            "node {node}: configuration writes"
        );
        let rest = &writes[config.len()..];
        assert_eq!(
            rest[0],
            (od(obj::TARGET_POSITION), 0, INITIAL_POSITION),
            "node {node}: target set to the actual position read back"
        );
        let walk: Vec<i64> = rest[1..]
            .iter()
            .map(|&(index, sub, v)| {
                assert_eq!((index, sub), (od(obj::CONTROLWORD), 0), "node {node}: walk");
                v
            })
            .collect();
        assert_eq!(
            walk.last(),
            Some(&i64::from(cw::ENABLE_OPERATION)),
            "node {node}: controlword walk {walk:?}"
        );
        let reads = &rec["sdo_reads"][&key];
        assert!(
            reads.as_array().is_some_and(|r| r
                .iter()
                .any(|x| json_i64s(x) == [od(obj::POSITION_ACTUAL), 0])),
            "node {node}: position actual was read: {reads}"
        );
        assert_eq!(
            rec["final"][&key],
            serde_json::json!(["OPERATIONAL", "OE"]),
            "node {node}: final state"
        );
        // within its own limits the drive never clamped a target nor lagged beyond the window
        assert!(
            rec["limited"].get(&key).is_none(),
            "node {node}: {}",
            rec["limited"]
        );
        assert!(rec["following_errors"].get(&key).is_none(), "node {node}");
        // and the drives answered over the bus: their TPDO1s are in our log, carrying
        // the target they latched
        let tpdos: Vec<(u16, i32)> = log
            .iter()
            .filter(|(_, f)| std_id(f) == Some(0x180 + u16::from(*node)))
            .map(|(_, f)| word_and_i32(f))
            .collect();
        assert!(
            tpdos.len() as u64 >= (n as u64 / csp.tpdo_every_n_sync as u64).saturating_sub(2),
            "node {node}: {} TPDOs",
            tpdos.len()
        );
        assert!(
            tpdos.iter().all(|&(sw, _)| sw & 0x6F == 0x27),
            "node {node}: TPDO statuswords {tpdos:?} (Operation enabled)"
        );
        let targets: Vec<i32> = cyc.iter().map(|c| c.rpdo[i].unwrap().1).collect();
        assert!(
            tpdos
                .iter()
                .all(|(_, p)| targets.contains(p) || i64::from(*p) == INITIAL_POSITION),
            "node {node}: TPDO positions {tpdos:?} are latched targets"
        );
    }

    // --- SYNC period ---
    let period = period_ns as f64 * 1e-9;
    let mut d: Vec<f64> = cyc
        .windows(2)
        .zip(k.windows(2))
        .map(|(c, k)| (c[1].t_ns - c[0].t_ns) as f64 * 1e-9 / (k[1] - k[0]) as f64)
        .collect();
    let mean = (cyc[n - 1].t_ns - cyc[0].t_ns) as f64 * 1e-9 / k[n - 1] as f64;
    d.sort_by(f64::total_cmp);
    let (p01, med, p99) = (quantile(&d, 0.01), quantile(&d, 0.5), quantile(&d, 0.99));
    eprintln!(
        "SYNC as sent: mean {:.4} ms, median {:.4} ms, p1 {:.3} ms, p99 {:.3} ms, {missed} skipped",
        mean * 1e3,
        med * 1e3,
        p01 * 1e3,
        p99 * 1e3
    );
    // deadline-locked: the mean is exact up to one wake-up jitter over the whole run
    assert!(
        (mean - period).abs() < 0.005 * period,
        "mean SYNC period {mean}"
    );
    assert!(
        (med - period).abs() < 0.1 * period,
        "median SYNC period {med}"
    );
    assert!(
        p01 > 0.3 * period && p99 < 1.7 * period,
        "SYNC p1 {p01} / p99 {p99}"
    );
    let at_drive: Vec<f64> = rec["sync"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    // Every SYNC reached the drives, at the rate it was sent. The python timestamps come
    // after the pty, the relay and python-can's parsing on a shared host, so a starved peer
    // receives bursts late (the median gap then is a burst's, far below the period): judge
    // the rate over the whole run, where only a late first or last SYNC shifts it, and only
    // print the median and the largest gap.
    assert_eq!(at_drive.len(), n, "SYNCs at the drives");
    let drive_mean = (at_drive[n - 1] - at_drive[0]) / k[n - 1] as f64;
    let mut gaps: Vec<f64> = at_drive
        .windows(2)
        .zip(k.windows(2))
        .map(|(t, k)| (t[1] - t[0]) / (k[1] - k[0]) as f64)
        .collect();
    gaps.sort_by(f64::total_cmp);
    let drive_median = quantile(&gaps, 0.5);
    let drive_max = at_drive.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    eprintln!(
        "SYNC at the drives (python timestamps): mean {:.4} ms, median {:.4} ms, max gap {:.3} ms",
        drive_mean * 1e3,
        drive_median * 1e3,
        drive_max * 1e3
    );
    assert!(
        (drive_mean - period).abs() < 0.1 * period,
        "drive-side mean SYNC period {drive_mean} (median {drive_median}, max gap {drive_max})"
    );

    // --- python-can reads our candump log, and it matches what the drives received ---
    let check = Command::new(&py)
        .arg(tools().join("check_candump.py"))
        .args([&log_path, &rec_path])
        .output()
        .unwrap();
    let check_out = String::from_utf8_lossy(&check.stdout);
    assert!(
        check.status.success(),
        "check_candump.py: {check_out}{}",
        String::from_utf8_lossy(&check.stderr)
    );
    assert!(
        check_out.contains(&format!("({n} SYNC); RPDOs match for 6 node(s)")),
        "{check_out}"
    );
    eprintln!(
        "{check_out}{checked} of {n} cycles checked against the IK; {missed} deadlines missed, \
         {stale} SYNCs a period or more late"
    );
}
