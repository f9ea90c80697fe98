//! The RT loop's CAN path — `CanSink::write` (CSP encode, SYNC + six RPDOs + master
//! heartbeat, candump tap, non-blocking queueing into the sim bus) — does not allocate:
//! a counting global allocator watches only the writing thread (per-thread counters, so
//! the monitor and candump threads, and tests running in parallel, do not count) for
//! 10⁵ cycles, then 10³ more with the fault flag raised (the quick-stop branch), with the
//! recording's taps on (`--record`: each cycle's setpoints and frames into lock-free rings
//! that the recorder thread drains); and a full platform tap drops and counts per channel,
//! without allocating or blocking.

mod alloc_counter;

use intersync::can::frame::CanFrame;
use intersync::can::link::CanLink;
use intersync::can::master::{FaultKind, FaultReport};
use intersync::can::{Backend, CanConfig};
use intersync::record::Recorder;
use intersync::rt::sink::SetpointSink;
use std::time::Duration;

const CYCLES: u64 = 100_000;
/// Cycles written back to back before a pause lets the monitor drain the 1024-frame
/// sim ring (8 frames a cycle at most).
const BURST: u64 = 100;

#[test]
fn can_sink_write_on_the_sim_bus_does_not_allocate() {
    // the counter itself must see allocations on this thread
    let (v, n) = alloc_counter::allocations_during(|| vec![1u8; 3]);
    assert_eq!((v.len(), n), (3, 1), "the counting allocator works");

    let dir = std::env::temp_dir().join(format!("intersync-can-noalloc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = CanConfig {
        backend: Backend::Sim,
        candump_log: Some(dir.join("can.log")),
        ..Default::default()
    };
    let limits = cfg.canopen_csp.drive_limits([-1.5, 1.5], 6.0);
    let (recorder, mut taps) = Recorder::create(&dir.join("rec.mcap")).unwrap();
    let recorder = recorder.spawn().unwrap();
    let (mut sink, link) = CanLink::start(
        &cfg,
        &Default::default(),
        1_000_000,
        &limits,
        Default::default(),
        taps.can_link(),
        |_| {},
    )
    .expect("sim link starts");
    let mut failed = 0u64;
    let ((), allocs) = alloc_counter::allocations_during(|| {
        for k in 0..CYCLES {
            let s = 1e-3 * (k as f64 * 1e-3).sin();
            let sp = [s, -s, 0.5 * s, 0.0, 2e-4, -s];
            if sink.write(k * 1_000_000, &sp).is_err() {
                // the monitor thread (not RT here) fell behind on a busy machine: let it
                // drain, and keep the normal path under test rather than quick stop
                failed += 1;
                std::thread::sleep(Duration::from_millis(1));
                link.fault.clear();
            }
            if k % BURST == BURST - 1 {
                std::thread::sleep(Duration::from_millis(2));
            }
        }
    });
    assert_eq!(allocs, 0, "allocations in {CYCLES} CanSink::write cycles");
    assert!(
        failed < CYCLES / 10,
        "{failed} of {CYCLES} cycles could not queue their frames"
    );

    link.fault.clear();
    assert!(link.fault.raise(FaultKind::Emcy));
    let (quick_stop_failed, allocs) = alloc_counter::allocations_during(|| {
        (0..1_000u64)
            .filter(|k| sink.write((CYCLES + k) * 1_000_000, &[0.0; 6]).is_err())
            .count()
    });
    assert_eq!(allocs, 0, "allocations in the quick-stop branch");
    assert!(quick_stop_failed < 1_000, "quick-stop frames were queued");

    drop(sink);
    let report = link.finish();
    let recorded = recorder.finish().unwrap();
    // Per cycle that queued its frames: a setpoint and at least seven frames, each recorded
    // or counted dropped.
    let p = &recorded.platform;
    assert!(
        recorded.stats.messages + p.dropped_setpoints + p.dropped_can_frames
            >= 8 * (CYCLES - failed),
        "{recorded}"
    );
    assert!(
        report.stats.tx_frames >= 7 * (CYCLES - failed),
        "{} frames sent",
        report.stats.tx_frames
    );
    let (lines, dropped) = report.candump.expect("candump was on");
    assert!(lines > 0);
    eprintln!(
        "{CYCLES} cycles: {} frames sent, {failed} cycles with a full queue; candump {lines} lines, {dropped} dropped; {recorded}",
        report.stats.tx_frames
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_full_platform_tap_drops_and_counts_per_channel_without_allocating() {
    const CALLS: u64 = 20_000;
    let dir = std::env::temp_dir().join(format!("intersync-tap-full-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (recorder, mut taps) = Recorder::create(&dir.join("full.mcap")).unwrap();
    let mut tap = taps
        .can_link()
        .sink
        .expect("recording: the RT thread's tap is on");
    let frame = CanFrame::std(0x181, &[0x27, 0, 1, 2, 3, 4]);
    let fault = FaultReport {
        kind: FaultKind::Emcy,
        node: Some(3),
        code: Some(0x8611),
        line: "EMCY".into(),
    };
    // Nothing drains the ring: it fills, then every call is dropped and counted.
    let ((), allocs) = alloc_counter::allocations_during(|| {
        for k in 0..CALLS {
            tap.setpoints(k, &[0.1; 6], Some(&[7; 6]));
            tap.frame(k, &frame, true);
            tap.feedback(k, 2, 0x27, -5);
            tap.fault(k, &fault);
        }
    });
    assert_eq!(allocs, 0, "allocations in {} tap calls", 4 * CALLS);
    drop(tap);
    let s = recorder.finish().unwrap();
    // The ring took the first calls in turn (a quarter of its capacity each).
    let kept = |dropped: u64| CALLS - dropped;
    let p = s.platform;
    let per_channel = [
        kept(p.dropped_setpoints),
        kept(p.dropped_can_frames),
        kept(p.dropped_feedback),
        kept(p.dropped_faults),
    ];
    assert!(per_channel.iter().all(|&k| k == per_channel[0]), "{s}");
    assert!(per_channel[0] > 1000 && per_channel[0] < CALLS, "{s}");
    std::fs::remove_dir_all(&dir).unwrap();
}
