//! The drives' feedback as `intersync run` scores on it: the CAN link's monitor thread
//! publishes each drive's TPDO1 position lock-free (`rt::sink::FeedbackWriter`), and that
//! path — the monitor decoding a TPDO1, the publication, a reader's copy — does not
//! allocate (a counting allocator watches the thread doing it); on the sim bus the published
//! positions follow the setpoints the loop writes.

mod alloc_counter;

use std::sync::Arc;
use std::time::Duration;

use intersync::can::bus::BusEvent;
use intersync::can::frame::CanFrame;
use intersync::can::link::CanLink;
use intersync::can::master::{FaultFlag, Monitor};
use intersync::can::{Backend, CanConfig};
use intersync::rt::sink::{DriveFeedback, SetpointSink, drive_feedback};

/// TPDO1 of `node`: statusword Operation enabled, actual position `position` counts.
fn tpdo1(node: u8, position: i32, t_ns: u64) -> BusEvent {
    let mut data = [0u8; 6];
    data[..2].copy_from_slice(&0x0637u16.to_le_bytes());
    data[2..].copy_from_slice(&position.to_le_bytes());
    BusEvent::Frame {
        t_ns,
        frame: CanFrame::data_frame(0x180 + u32::from(node), false, &data).unwrap(),
    }
}

#[test]
fn decoding_and_publishing_feedback_does_not_allocate() {
    let (v, n) = alloc_counter::allocations_during(|| vec![1u8; 3]);
    assert_eq!((v.len(), n), (3, 1), "the counting allocator works");

    let cfg = CanConfig::default().canopen_csp;
    let mut monitor = Monitor::new(&cfg, Arc::new(FaultFlag::default()), 0);
    let (mut writer, reader) = drive_feedback();
    let frames: Vec<BusEvent> = (0..60_000u64)
        .map(|k| tpdo1(cfg.node_ids[(k % 6) as usize], k as i32 - 30_000, 1_000 + k))
        .collect();
    let mut last = None;
    let (faults, allocs) = alloc_counter::allocations_during(|| {
        let mut faults = 0;
        for ev in &frames {
            faults += usize::from(monitor.on_event(ev).is_some());
            writer.write(&DriveFeedback {
                counts: monitor.feedback.map(|f| f.map_or(0, |(_, p)| p)),
                at_ns: monitor.feedback_ns,
            });
            last = reader.read();
        }
        faults
    });
    assert_eq!(allocs, 0, "allocations decoding and publishing 60000 TPDOs");
    assert_eq!(faults, 0, "Operation enabled is no fault");
    let last = last.expect("a complete read");
    assert_eq!(last.counts, std::array::from_fn(|i| 29_994 + i as i32));
    assert_eq!(last.at_ns, std::array::from_fn(|i| 60_994 + i as u64));
    assert_eq!(reader.version(), 60_000);
}

#[test]
fn the_sim_link_publishes_the_positions_the_drives_reach() {
    let cfg = CanConfig {
        backend: Backend::Sim,
        ..Default::default()
    };
    let limits = cfg.canopen_csp.drive_limits([-1.5, 1.5], 6.0);
    let (mut sink, link) = CanLink::start(
        &cfg,
        &Default::default(),
        1_000_000,
        &limits,
        Default::default(),
        Default::default(),
        |_| {},
    )
    .expect("sim link starts");
    let reader = link
        .feedback
        .clone()
        .expect("canopen-csp publishes feedback");
    let target = [0.010, -0.020, 0.005, 0.0, 0.015, -0.005];
    for k in 0..400u64 {
        let _ = sink.write(k * 1_000_000, &target);
        std::thread::sleep(Duration::from_millis(1));
    }
    let f = reader.read().expect("a complete read");
    drop(sink);
    link.finish();
    assert!(reader.version() > 0);
    let (oldest, newest) = f.span_ns().expect("every drive reported");
    assert!(newest >= oldest && oldest > 0, "{f:?}");
    for (i, (&c, &t)) in f.counts.iter().zip(&target).enumerate() {
        // 1e6 counts per rad; the 3 ms drives settle long before 400 ms.
        assert!(
            (f64::from(c) - t * 1e6).abs() < 200.0,
            "drive {i}: {c} counts"
        );
    }
}
