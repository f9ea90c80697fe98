//! End-to-end CAN faults through the `intersync platform` binary on the sim backend: a
//! fault injected into one simulated drive (the simulator's `[drives] inject`) must stop the platform
//! loop with a fault line naming the node, the code and its meaning, and every drive
//! must get quick stop (read back from the candump log: the RPDO controlwords and the
//! drives' TPDO statuswords). A stalled bus must show up as counted full TX queues.

mod can_common;

use can_common::*;
use intersync::can::CanFrame;
use intersync::can::cia402::{State, cw};
use std::time::Duration;

const RATE_HZ: f64 = 200.0;
const STOP_RAMP_S: f64 = 0.5;
const NODES: [u16; 6] = [1, 2, 3, 4, 5, 6];

struct FaultRun {
    run: Run,
    log: Vec<(u64, CanFrame)>,
}

/// `intersync platform --profile x --duration 6` on the sim bus with `inject` (the TOML
/// array under the simulator's `[drives]`, `--sim-config`), logging to candump.
fn platform_with(tag: &str, inject: &str, edit: impl FnOnce(&mut toml::Table)) -> FaultRun {
    let dir = TempDir::new(tag);
    let mut t = default_table();
    edit(&mut t);
    set(&mut t, "rt.rate_hz", RATE_HZ.into());
    set(&mut t, "rt.stop_ramp_s", STOP_RAMP_S.into());
    let log = dir.join("can.log");
    set(&mut t, "can.candump_log", log.display().to_string().into());
    let inject: toml::Table = format!("inject = {inject}").parse().unwrap();
    let mut sim = toml::Table::new();
    set(&mut sim, "drives.inject", inject["inject"].clone());
    let cfg = write_config(&dir, "fw.toml", &t);
    let sim = write_config(&dir, "sim.toml", &sim);
    let run = intersync(
        &[
            "platform",
            "--config",
            cfg.to_str().unwrap(),
            "--sim-config",
            sim.to_str().unwrap(),
            "--can",
            "sim",
            "--profile",
            "x",
            "--duration",
            "6",
        ],
        Duration::from_secs(60),
    );
    let log = read_candump(&log);
    FaultRun { run, log }
}

fn rpdos(log: &[(u64, CanFrame)], node: u16) -> Vec<(u64, u16, i32)> {
    log.iter()
        .filter(|(_, f)| std_id(f) == Some(0x200 + node))
        .map(|(t, f)| {
            let (w, target) = word_and_i32(f);
            (*t, w, target)
        })
        .collect()
}

fn tpdo_states(log: &[(u64, CanFrame)], node: u16, after_ns: u64) -> Vec<Option<State>> {
    log.iter()
        .filter(|(t, f)| *t > after_ns && std_id(f) == Some(0x180 + node))
        .map(|(_, f)| State::from_statusword(word_and_i32(f).0))
        .collect()
}

/// The loop stopped on the drive fault with `line` on stderr and in the summary; every
/// drive was switched to quick stop from one cycle on and held its last target; the
/// drives report Quick stop active (the faulted one: `faulted_state`). Returns the time
/// of the first quick-stop RPDO.
fn assert_quick_stopped(r: &FaultRun, line: &str, node: u16, faulted_state: State) -> u64 {
    let (out, err) = (&r.run.stdout, &r.run.stderr);
    assert!(
        !r.run.status.success(),
        "a drive fault must fail the run:\n{out}\n{err}"
    );
    assert!(err.contains(line), "stderr lacks {line:?}:\n{err}");
    assert!(out.contains(line), "summary lacks {line:?}:\n{out}");
    assert!(
        out.contains("platform: quick-stopped: safety fault (CAN monitor): "),
        "{out}"
    );
    assert!(
        err.contains("platform stopped on a fault: quick-stopped: safety fault (CAN monitor): "),
        "{err}"
    );
    assert_eq!(r.run.status.code(), Some(4), "exit status 4: quick stop");
    assert_eq!(
        err.matches("CAN fault:").count(),
        1,
        "one fault line, the first fault:\n{err}"
    );
    let first_qs = rpdos(&r.log, 1)
        .iter()
        .find(|x| x.1 == cw::QUICK_STOP)
        .unwrap_or_else(|| panic!("no quick stop RPDO in the log; {out}"))
        .0;
    for n in NODES {
        let all = rpdos(&r.log, n);
        let (before, after): (Vec<(u64, u16, i32)>, Vec<_>) =
            all.iter().partition(|x| x.0 < first_qs);
        assert!(
            before.len() > 50,
            "node {n}: {} RPDOs before the fault",
            before.len()
        );
        assert!(
            before.iter().all(|x| x.1 == cw::ENABLE_OPERATION),
            "node {n}: enable operation before the fault"
        );
        assert!(
            after.iter().all(|x| x.1 == cw::QUICK_STOP),
            "node {n}: every RPDO from the fault on is quick stop"
        );
        // quick stop goes on for stop_ramp_s while the drives decelerate, then the loop ends
        let ramp_cycles = (STOP_RAMP_S * RATE_HZ) as usize;
        assert!(
            (ramp_cycles / 2..=ramp_cycles + 5).contains(&after.len()),
            "node {n}: {} quick-stop RPDOs, expected ≈ {ramp_cycles}",
            after.len()
        );
        let held = after[0].2;
        assert!(
            after.iter().all(|x| x.2 == held),
            "node {n}: the last target is held"
        );
        assert_eq!(held, before.last().unwrap().2, "node {n}: held target");
        let states = tpdo_states(&r.log, n, first_qs + 20_000_000);
        assert!(!states.is_empty(), "node {n}: no TPDO after the fault");
        let want = if n == node {
            faulted_state
        } else {
            State::QuickStopActive
        };
        assert!(
            states.iter().all(|s| *s == Some(want)),
            "node {n}: statuswords after the fault {states:?}, want {want:?}"
        );
    }
    first_qs
}

/// Time of the first frame with standard id `id`.
fn first(log: &[(u64, CanFrame)], id: u16) -> Option<u64> {
    log.iter().find(|(_, f)| std_id(f) == Some(id)).map(|x| x.0)
}

fn first_sync(log: &[(u64, CanFrame)]) -> u64 {
    first(log, 0x080).expect("a SYNC in the log")
}

#[test]
fn emcy_from_a_drive_stops_the_platform_with_quick_stop() {
    let r = platform_with(
        "fault-emcy",
        "[{ node = 3, at_s = 0.5, fault = \"emcy\", code = 0x2310 }]",
        |_| {},
    );
    let qs = assert_quick_stopped(
        &r,
        "CAN fault: node 3: EMCY 0x2310 (continuous over-current), error register 0x01; quick stop to every drive",
        3,
        State::Fault,
    );
    let emcy = first(&r.log, 0x083).expect("the EMCY is in the log");
    let t0 = first_sync(&r.log);
    let at = (emcy - t0) as f64 * 1e-9;
    assert!(
        (0.5..0.6).contains(&at),
        "EMCY at {at} s after the first SYNC"
    );
    let reaction_ms = (qs as f64 - emcy as f64) * 1e-6;
    assert!(
        (0.0..=100.0).contains(&reaction_ms),
        "quick stop {reaction_ms} ms after the EMCY"
    );
}

#[test]
fn lost_heartbeat_stops_the_platform_with_quick_stop() {
    let r = platform_with(
        "fault-heartbeat",
        "[{ node = 5, at_s = 0.5, fault = \"heartbeat-stop\" }]",
        // The box's timeout (the embedded default is more lenient for shared machines).
        |t| set(t, "can.canopen_csp.consumer_heartbeat_ms", 300.into()),
    );
    let err = r.run.stderr.clone();
    let line = err
        .lines()
        .find(|l| l.starts_with("CAN fault: node 5: "))
        .unwrap_or_else(|| panic!("no fault line for node 5:\n{err}"));
    assert!(
        line.contains("heartbeat")
            && line.contains("timeout 300 ms")
            && line.contains("0x8130 (life guard error or heartbeat error)")
            && line.ends_with("; quick stop to every drive"),
        "{line}"
    );
    let qs = assert_quick_stopped(&r, line, 5, State::QuickStopActive);
    let last_hb = r
        .log
        .iter()
        .filter(|(t, f)| std_id(f) == Some(0x705) && *t < qs)
        .map(|x| x.0)
        .next_back()
        .expect("node 5's heartbeats before the fault");
    let silent_ms = (qs - last_hb) as f64 * 1e-6;
    assert!(
        (300.0..=450.0).contains(&silent_ms),
        "quick stop {silent_ms} ms after node 5's last heartbeat"
    );
    assert!(
        r.log
            .iter()
            .all(|(t, f)| std_id(f) != Some(0x705) || *t <= last_hb),
        "node 5 stayed silent"
    );
}

#[test]
fn following_error_of_a_stalled_drive_stops_the_platform_with_quick_stop() {
    let r = platform_with(
        "fault-stall",
        "[{ node = 2, at_s = 0.5, fault = \"stall\" }]",
        |_| {},
    );
    let qs = assert_quick_stopped(
        &r,
        "CAN fault: node 2: EMCY 0x8611 (following error), error register 0x01; quick stop to every drive",
        2,
        State::Fault,
    );
    let t0 = first_sync(&r.log);
    assert!(qs > t0 + 500_000_000, "the stall starts at 0.5 s");
    // the drive faulted because its demand left the window while it stood still
    let stalled_target = rpdos(&r.log, 2)
        .iter()
        .rfind(|x| x.0 <= t0 + 500_000_000)
        .unwrap()
        .2;
    let last_target = rpdos(&r.log, 2).iter().rfind(|x| x.0 < qs).unwrap().2;
    assert!(
        (i64::from(last_target) - i64::from(stalled_target)).abs() > 50_000,
        "demand {last_target} vs stalled position ≈ {stalled_target}"
    );
}

#[test]
fn a_stalled_bus_fills_the_tx_queue_and_is_counted() {
    // the 1024-frame sim ring holds ≈ 0.68 s of 200 Hz cycles: stall the bus for 1 s, with
    // a heartbeat timeout long enough that the full queue, not the silence, trips first
    let r = platform_with(
        "fault-txfull",
        "[{ at_s = 0.5, fault = \"bus-stall\", for_s = 1.0 }]",
        |t| set(t, "can.canopen_csp.consumer_heartbeat_ms", 3000.into()),
    );
    let (out, err) = (&r.run.stdout, &r.run.stderr);
    let loop_full = counter(out, "TX queue full");
    let can_full = counter(out, "queue full");
    assert!(loop_full > 0, "the loop counted no full TX queue:\n{out}");
    assert!(
        can_full > 0,
        "the CAN link counted no full TX queue:\n{out}"
    );
    assert!(
        err.contains("CAN fault: ") && err.contains("transmit queue full"),
        "a persistently full TX queue is a fault:\n{err}"
    );
    assert_eq!(r.run.status.code(), Some(4), "{out}\n{err}");
    assert!(
        out.contains(
            "platform: quick-stopped: safety fault (CAN monitor): CAN frames could not be queued"
        ),
        "{out}"
    );
    // after the stall the quick stop reaches every drive
    let t0 = first_sync(&r.log);
    for n in NODES {
        let qs: Vec<_> = rpdos(&r.log, n)
            .into_iter()
            .filter(|x| x.1 == cw::QUICK_STOP)
            .collect();
        assert!(!qs.is_empty(), "node {n}: no quick stop after the stall");
        assert!(
            qs[0].0 > t0 + 500_000_000,
            "node {n}: quick stop before the stall"
        );
    }
}
