//! CAN benches: one canopen-csp cycle's encoding (target ≤ 200 ns) and the slcan write
//! path end-to-end through a pty (target ≥ 10 000 frames/s).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use intersync::can::config::CspConfig;
use intersync::can::master::{Booted, CspCycle, FaultFlag};
use intersync::can::{CanFrame, CycleEncoder, CycleFrames, TxError, slcan};
use std::hint::black_box;
use std::os::fd::AsFd;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

fn encode(c: &mut Criterion) {
    let cfg = CspConfig::default();
    let mut cycle = CspCycle::new(
        &cfg,
        1_000_000,
        &Booted {
            actual_counts: [0; 6],
            cleared_faults: [None; 6],
        },
        Arc::new(FaultFlag::default()),
    );
    let mut frames = CycleFrames::default();
    let sp = [0.001, -0.002, 0.003, 0.0005, -0.0001, 0.002];
    c.bench_function("can/encode_cycle_csp", |b| {
        b.iter(|| {
            cycle.encode_cycle(black_box(&sp), &mut frames).unwrap();
            black_box(&frames);
        })
    });
    let f = CanFrame::data_frame(0x201, false, &[0x0F, 0, 1, 2, 3, 4]).unwrap();
    let mut line = [0u8; slcan::MAX_LINE];
    c.bench_function("can/slcan_encode_line", |b| {
        b.iter(|| black_box(slcan::encode_line(black_box(&f), &mut line)))
    });
}

fn slcan_write_path(c: &mut Criterion) {
    let pty = nix::pty::openpty(None, None).unwrap();
    let path = nix::unistd::ttyname(&pty.slave).unwrap();
    let bus = slcan::open(&path, 1_000_000, intersync::can::bus::monotonic_clock()).unwrap();
    let mut tx = bus.tx;
    let lines = Arc::new(AtomicU64::new(0));
    let l = lines.clone();
    let master = pty.master;
    std::thread::spawn(move || {
        let mut buf = [0u8; 65536];
        while let Ok(n) = nix::unistd::read(master.as_fd(), &mut buf) {
            if n == 0 {
                break;
            }
            l.fetch_add(
                buf[..n].iter().filter(|&&b| b == b'\r').count() as u64,
                Ordering::Relaxed,
            );
        }
    });
    while lines.load(Ordering::Relaxed) < 3 {
        std::thread::yield_now(); // C, S8, O
    }
    let f = CanFrame::data_frame(0x201, false, &[0x0F, 0, 1, 2, 3, 4]).unwrap();
    const BATCH: u64 = 512;
    let mut g = c.benchmark_group("can");
    g.throughput(Throughput::Elements(BATCH));
    g.bench_function("slcan_write_path_pty", |b| {
        b.iter(|| {
            let target = lines.load(Ordering::Relaxed) + BATCH;
            let mut queued = 0;
            while queued < BATCH {
                match tx.try_send(&f) {
                    Ok(()) => queued += 1,
                    Err(TxError::QueueFull) => std::thread::yield_now(),
                    Err(e) => panic!("{e}"),
                }
            }
            while lines.load(Ordering::Relaxed) < target {
                std::thread::yield_now();
            }
        })
    });
    g.finish();
}

criterion_group!(benches, encode, slcan_write_path);
criterion_main!(benches);
