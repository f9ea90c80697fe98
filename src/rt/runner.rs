//! Runs the platform loop on its own real-time thread with a monitor beside it, and
//! gathers the summary. Used by `intersync platform`, `bench latency` and `run`.

use std::sync::atomic::{AtomicBool, Ordering};

use ringbuf::HeapRb;
use ringbuf::traits::Split;

use super::clock::{Clock, NS_PER_S};
use super::controller::PlatformController;
use super::controller::StopReason;
use super::monitor::monitor;
use super::periodic::{CounterSnapshot, LoopCounters, LoopEnd, PeriodicLoop, StopSignal};
use super::setup::{RtReport, RtSettings, RtSetupError, make_current_thread_realtime};
use super::sink::SetpointSink;
use super::stats::{CycleSample, LatencyStats};
use crate::kinematics::Pose;
use crate::safety::{self, Latch, Source};

/// Samples the ring can hold: five seconds at 1 kHz, far beyond the monitor's drain interval.
const SAMPLE_RING: usize = 5_000;
/// The RT loop's heartbeat timeout: far above any scheduling hiccup of a shared machine,
/// below the drives' master-heartbeat timeouts on the box.
const RT_HEARTBEAT_TIMEOUT_NS: u64 = NS_PER_S;

pub struct RunSummary {
    pub end: LoopEnd,
    pub counters: CounterSnapshot,
    pub stats: LatencyStats,
    pub rt: RtReport,
}

pub struct PlatformRun<'a, C: Clock> {
    pub clock: &'a C,
    pub settings: RtSettings,
    pub period_ns: u64,
    pub duration_ns: Option<u64>,
    pub stop: &'a StopSignal,
    pub counters: &'a LoopCounters,
    /// The process's safety latch: read by the loop, raised on a panic or a lost heartbeat.
    pub latch: &'a Latch,
    /// Cycles of quick stop sent after a caught panic of the loop.
    pub quick_stop_cycles: u64,
    /// Histogram range for wake-up latency, in µs.
    pub max_latency_us: usize,
}

impl<C: Clock> PlatformRun<'_, C> {
    /// Runs `controller` into `sink` until it stops; `log` receives the monitor's lines
    /// and the RT setup warnings.
    pub fn run<M, S>(
        &self,
        mut controller: PlatformController<M>,
        mut sink: S,
        mut log: impl FnMut(&str) + Send,
    ) -> Result<RunSummary, RtSetupError>
    where
        M: Fn(f64) -> Pose + Send,
        S: SetpointSink + Send,
    {
        let (mut producer, consumer) = HeapRb::<CycleSample>::new(SAMPLE_RING).split();
        let done = AtomicBool::new(false);
        let (setup_tx, setup_rx) = std::sync::mpsc::sync_channel(1);
        std::thread::scope(|scope| {
            let rt = std::thread::Builder::new()
                .name("intersync-rt".into())
                .spawn_scoped(scope, || {
                    let report = make_current_thread_realtime(&self.settings);
                    let ready = report.is_ok();
                    let _ = setup_tx.send(report);
                    // The loop starts only after setup; the report went out before it.
                    let heartbeat = self.latch.heartbeat(
                        Source::RtLoop,
                        RT_HEARTBEAT_TIMEOUT_NS,
                        self.clock.now_ns(),
                    );
                    let end = ready.then(|| {
                        let mut periodic = PeriodicLoop {
                            clock: self.clock,
                            sink: &mut sink,
                            samples: &mut producer,
                            counters: self.counters,
                            stop: self.stop,
                            latch: self.latch,
                            heartbeat: heartbeat.as_ref(),
                            period_ns: self.period_ns,
                        };
                        let ran = safety::guard(self.latch, Source::RtLoop, || {
                            periodic.run(&mut controller, self.duration_ns)
                        });
                        ran.unwrap_or_else(|| {
                            periodic.quick_stop_for(controller.last(), self.quick_stop_cycles);
                            LoopEnd::Stopped(StopReason::DriveFault)
                        })
                    });
                    if let Some(h) = heartbeat {
                        h.retire();
                    }
                    done.store(true, Ordering::Release);
                    end
                })
                .map_err(|e| RtSetupError::Required(format!("cannot start the RT thread: {e}")))?;
            let report = setup_rx
                .recv()
                .map_err(|_| RtSetupError::Required("the RT thread died during setup".into()));
            if let Ok(Ok(report)) = &report {
                for w in &report.warnings {
                    log(&format!("warning: {w}"));
                }
            }
            let stats = monitor(
                consumer,
                self.counters,
                &done,
                self.max_latency_us,
                self.latch,
                || self.clock.now_ns(),
                &mut log,
            );
            let end = rt
                .join()
                .map_err(|_| RtSetupError::Required("the RT thread panicked".into()))?;
            let rt_report = report??;
            let end =
                end.ok_or_else(|| RtSetupError::Required("the RT loop did not start".into()))?;
            Ok(RunSummary {
                end,
                counters: self.counters.snapshot(),
                stats,
                rt: rt_report,
            })
        })
    }
}
