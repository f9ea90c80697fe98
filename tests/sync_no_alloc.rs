//! Proof that the release thread does not allocate: a counting global allocator watches the
//! thread running the release loop on real `Estimate` snapshots, in all three modes, through
//! cutting trials with completions, servo streaming (the servo delay learned from the measured
//! pose of an arm that follows the set-points 80 ms late) and deferrals; with its `--record`
//! taps off and on (the recorder draining them on its own thread).

mod alloc_counter;
mod sync_common;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use intersync::estimator::{Estimate, Estimator, EstimatorConfig, LockState};
use intersync::record::Recorder;
use intersync::rt::clock::{Clock, SimClock};
use intersync::sync::{
    ArmCommand, ArmPort, ArmSendError, Completion, MeasuredPose, Mode, ReleaseInputs, ReleaseLoop,
    Scheduler, Step, SyncConfig, SyncEvent,
};
use intersync::tasks::{CuttingConfig, cutting_steps};
use ringbuf::HeapRb;
use ringbuf::traits::{Consumer, Observer, Producer, Split};
use sync_common::noisy_marker;

const MS: u64 = 1_000_000;
const S: u64 = 1_000 * MS;

/// How late the arm's measured pose follows the servo set-points.
const SERVO_DELAY_NS: u64 = 80 * MS;
/// Set-points the arm keeps (more than the delay spans at 100 Hz).
const KEPT: usize = 32;

/// The arm: remembers the last command and its last servo set-points in a fixed ring (no
/// allocation).
struct FixedArm {
    clock: Arc<SimClock>,
    last: Option<(ArmCommand, u64)>,
    sent: u64,
    servo: [(u64, [f64; 3]); KEPT],
    next: usize,
}

impl FixedArm {
    /// Where the arm is at `t_ns`: the newest set-point sent `SERVO_DELAY_NS` before.
    fn position(&self, t_ns: u64) -> Option<[f64; 3]> {
        (1..=KEPT)
            .map(|k| self.servo[(self.next + KEPT - k) % KEPT])
            .find(|&(t, _)| t > 0 && t + SERVO_DELAY_NS <= t_ns)
            .map(|(_, p)| p)
    }
}

impl ArmPort for FixedArm {
    fn send(&mut self, cmd: &ArmCommand) -> Result<(), ArmSendError> {
        let now = self.clock.now_ns();
        self.last = Some((*cmd, now));
        self.sent += 1;
        if let ArmCommand::ServoCp { goal, .. } = *cmd {
            self.servo[self.next] = (now, goal);
            self.next = (self.next + 1) % KEPT;
        }
        Ok(())
    }
}

/// Estimator snapshots every 100 ms from 40 s to 40 s + `span_s` of a 0.25 Hz, 10 mm motion.
fn snapshots(span_s: u64) -> Vec<Estimate> {
    let mut est = Estimator::new(EstimatorConfig::default()).unwrap();
    let w = std::f64::consts::TAU * 0.25;
    let mut out = Vec::new();
    let frame = S / 15;
    let mut i = 0u64;
    loop {
        let t_ns = S + i * frame;
        let t = t_ns as f64 * 1e-9;
        est.push(&noisy_marker(i, t_ns, 0.01 * (w * t).sin()))
            .unwrap();
        if t_ns >= 40 * S && i.is_multiple_of(2) {
            out.push(*est.update_whole(t_ns));
        }
        if t_ns > (40 + span_s) * S {
            return out;
        }
        i += 1;
    }
}

#[test]
fn the_release_loop_does_not_allocate() {
    release_loop_trials(None);
}

#[test]
fn the_recorded_release_loop_does_not_allocate() {
    let dir = std::env::temp_dir().join(format!("intersync-sync-alloc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    release_loop_trials(Some(&dir));
    for mode in ["Intermittent", "Full", "None"] {
        let file = dir.join(format!("{mode}.mcap"));
        assert!(std::fs::metadata(&file).unwrap().len() > 1_000, "{file:?}");
    }
}

/// The three modes' trials, recorded into `record/MODE.mcap` when given; asserts no
/// allocation on the release thread and that the trials did their work.
fn release_loop_trials(record: Option<&std::path::Path>) {
    let record = record.map(std::path::Path::to_path_buf);
    let handle = std::thread::spawn(move || {
        let snaps = snapshots(40);
        assert!(snaps.iter().all(|e| e.state == LockState::Locked));
        let steps = cutting_steps(&CuttingConfig::default());
        let mut results = Vec::with_capacity(3);
        for mode in [Mode::Intermittent, Mode::Full, Mode::None] {
            // The marker rests 0.1 m below home here, so every goal is corrected by that much:
            // beyond the default bound, which is not under test.
            let cfg = SyncConfig {
                mode,
                max_correction_m: 0.15,
                ..SyncConfig::default()
            };
            let clock = Arc::new(SimClock::starting_at(snaps[0].t_ns));
            let (mut f_tx, f_rx) = HeapRb::<Estimate>::new(4).split();
            let (mut c_tx, c_rx) = HeapRb::<Completion>::new(16).split();
            let (mut s_tx, s_rx) = HeapRb::<Step>::new(64).split();
            let (e_tx, mut e_rx) = HeapRb::<SyncEvent>::new(256).split();
            let (mut m_tx, m_rx) = HeapRb::<MeasuredPose>::new(16).split();
            let file = record.as_ref().map(|d| d.join(format!("{mode:?}.mcap")));
            let (recorder, taps) = Recorder::start(file.as_deref()).unwrap();
            let recorder = recorder.map(|r| r.spawn().unwrap());
            let ready = Arc::new(AtomicBool::new(true));
            let inputs = ReleaseInputs {
                forecasts: taps.release.around(f_rx),
                completions: taps.release.around(c_rx),
                steps: taps.release.around(s_rx),
                measured: taps.release.around(m_rx),
                arm_ready: Arc::clone(&ready),
                stop: Arc::new(AtomicBool::new(false)),
            };
            let arm = taps.release.around(FixedArm {
                clock: Arc::clone(&clock),
                last: None,
                sent: 0,
                servo: [(0, [0.0; 3]); KEPT],
                next: 0,
            });
            let release_clock = taps.release.clock(Arc::clone(&clock), ready);
            let sched = Scheduler::new(&cfg, [0.0, -0.025, -0.1], [0.0, 0.0, -0.1]).unwrap();
            let mut lp = ReleaseLoop::<Estimate, _, _, _, _, _>::new(
                sched,
                inputs,
                arm,
                e_tx,
                cfg.poll_period_s,
            );
            let end = snaps[snaps.len() - 1].t_ns;
            let (mut next_snap, mut next_step, mut seen) = (0, 0, 0);
            let mut pending: Option<Completion> = None;
            let mut cycles = 0u64;
            let mut next_report = 0u64;

            alloc_counter::watch();
            while clock.now_ns() < end {
                let now = clock.now_ns();
                while next_snap < snaps.len() && snaps[next_snap].t_ns <= now {
                    let _ = f_tx.try_push(snaps[next_snap]);
                    next_snap += 1;
                }
                while s_tx.vacant_len() > 0 {
                    let _ = s_tx.try_push(steps[next_step % steps.len()]);
                    next_step += 1;
                }
                // The arm reports its pose every 10 ms.
                if now >= next_report {
                    next_report = now + 10 * MS;
                    if let Some(position) = lp.port().inner().position(now) {
                        let _ = m_tx.try_push(MeasuredPose {
                            t_ns: now,
                            position,
                        });
                    }
                }
                lp.cycle(&release_clock);
                cycles += 1;
                if lp.port().inner().sent != seen {
                    seen = lp.port().inner().sent;
                    if let Some((cmd, t)) = lp.port().inner().last {
                        let dur = match cmd {
                            ArmCommand::MoveCp { .. } => Some(350 * MS),
                            ArmCommand::Jaw { .. } => Some(80 * MS),
                            _ => None,
                        };
                        if let (Some(dur), Some(id)) = (dur, cmd.id()) {
                            pending = Some(Completion {
                                id,
                                sent_ns: t,
                                done_ns: t + dur,
                            });
                        }
                    }
                }
                if let Some(c) = pending
                    && clock.now_ns() >= c.done_ns
                {
                    let _ = c_tx.try_push(c);
                    pending = None;
                }
                while e_rx.try_pop().is_some() {}
            }
            let report = lp.run(&release_clock, Some(clock.now_ns()));
            alloc_counter::unwatch();
            if let Some(r) = recorder {
                // Simulated time outruns the recorder's 10 ms drains here: the full tap
                // drops and counts (never blocks), so only what was written is checked.
                let summary = r.finish().unwrap();
                assert!(summary.stats.messages > 10, "{summary}");
            }
            results.push((mode, report, cycles));
        }
        (alloc_counter::allocations(), results)
    });
    let (allocations, results) = handle.join().unwrap();
    assert_eq!(allocations, 0, "{results:?}");
    for (mode, report, cycles) in &results {
        let c = &report.counters;
        assert!(*cycles > 10_000, "{mode:?}: {cycles}");
        assert!(c.completions > 10, "{mode:?}: {c:?}");
        match mode {
            Mode::Intermittent => assert!(c.releases >= 8 && c.actions >= 5, "{c:?}"),
            Mode::Full => {
                assert!(c.servo_sent > 1_000, "{c:?}");
                let d = report.servo_delay;
                assert!(d.learned && (d.delay_s - 0.08).abs() < 0.015, "{d:?}");
            }
            Mode::None => assert!(c.releases >= 20, "{c:?}"),
        }
    }
}
