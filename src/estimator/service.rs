//! The estimator thread: the imperative shell that drains the vision ingest ring into an
//! [`Estimator`], updates it and publishes each [`Estimate`] for real-time readers.
//!
//! Owns the thread, its clock reads and the publication. The ingest thread unparks it after
//! every observation it pushes; it drains the ring, calls [`Estimator::update`] at the current
//! CLOCK_MONOTONIC time and writes a [`Published`] snapshot into a seqlock. Without data it
//! still updates every `missing_timeout_s / 4`, so a vanished marker turns the published state
//! `Lost` within 1.25 × `missing_timeout_s`. Readers ([`EstimateReader`]) copy the latest
//! snapshot without locks, allocation or blocking.
//!
//! **Nothing downstream may act on a snapshot that is not `Locked`**: use
//! [`EstimateReader::locked`], which returns an estimate only when it is `Locked` and fresh.
//!
//! Per update it records the arrival time at the socket of the oldest datagram the update
//! included and the publication time, in a log allocated at start (end-to-end latency).

use super::{ConfigError, Estimate, Estimator, EstimatorConfig, LockState};
use crate::rt::clock::{s_to_duration, s_to_ns};
use crate::seqlock::{SeqReader, SeqWriter, seqlock};
use crate::vision::Received;
use crate::vision::config::VisionConfig;
use crate::vision::ingest::{self, IngestError, IngestHandle};
use crate::vision::validate::DropCounters;
use ringbuf::HeapCons;
use ringbuf::traits::Consumer;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::sync_channel;
use std::thread::JoinHandle;
use std::time::Duration;
use thiserror::Error;

/// One published snapshot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Published {
    pub estimate: Estimate,
    /// Arrival at the socket (CLOCK_MONOTONIC ns) of the oldest datagram this update included;
    /// `None` for an update without new data.
    pub arrival_ns: Option<u64>,
    /// When the snapshot was published, CLOCK_MONOTONIC ns.
    pub published_ns: u64,
    /// Observations included in this update.
    pub observations: u32,
    /// Updates published so far (this one included).
    pub updates: u64,
}

impl Published {
    const EMPTY: Published = Published {
        estimate: Estimate::EMPTY,
        arrival_ns: None,
        published_ns: 0,
        observations: 0,
        updates: 0,
    };

    /// The estimate when it is `Locked`, the only state whose predictions may be acted on.
    pub fn locked(&self) -> Option<&Estimate> {
        (self.estimate.state == LockState::Locked).then_some(&self.estimate)
    }
}

/// A real-time reader of the published snapshots. Cheap to clone; reading copies the snapshot
/// and never locks, allocates or blocks.
#[derive(Debug, Clone)]
pub struct EstimateReader {
    cell: SeqReader<Published>,
    max_age_ns: u64,
}

impl EstimateReader {
    /// The latest snapshot whatever its state (monitoring); `None` only when every read attempt
    /// overlapped a write (keep the previous copy).
    pub fn latest(&self) -> Option<Published> {
        self.cell.read()
    }

    /// The latest estimate if it is `Locked` and was published at most `missing_timeout_s`
    /// before `now_ns` (older means the estimator thread has stalled). This is what a release
    /// decision must use.
    pub fn locked(&self, now_ns: u64) -> Option<Estimate> {
        let p = self.cell.read()?;
        if p.updates == 0 || now_ns.saturating_sub(p.published_ns) > self.max_age_ns {
            return None;
        }
        p.locked().copied()
    }

    /// Snapshots published so far.
    pub fn version(&self) -> u64 {
        self.cell.version()
    }
}

/// One update's end-to-end timing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LatencySample {
    /// Arrival at the socket of the oldest datagram in the update, ns.
    pub arrival_ns: u64,
    /// Publication of the snapshot, ns.
    pub published_ns: u64,
}

impl LatencySample {
    pub fn latency_ns(&self) -> u64 {
        self.published_ns.saturating_sub(self.arrival_ns)
    }
}

/// p50, p99 and max of a set of latencies, ns (nearest rank).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LatencyQuantiles {
    pub count: usize,
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub max_ns: u64,
}

impl LatencyQuantiles {
    /// `None` for no samples.
    pub fn of(samples: &[LatencySample]) -> Option<LatencyQuantiles> {
        let mut v: Vec<u64> = samples.iter().map(LatencySample::latency_ns).collect();
        v.sort_unstable();
        let n = v.len();
        let rank = |q: f64| v[((q * n as f64).ceil() as usize).clamp(1, n) - 1];
        (n > 0).then(|| LatencyQuantiles {
            count: n,
            p50_ns: rank(0.5),
            p99_ns: rank(0.99),
            max_ns: v[n - 1],
        })
    }
}

/// What the estimator thread did, returned by [`EstimatorService::stop`].
#[derive(Debug, Clone)]
pub struct ServiceSummary {
    /// One sample per update that included data, up to the log capacity.
    pub latency: Vec<LatencySample>,
    /// Updates with data that did not fit in the log.
    pub latency_dropped: u64,
    /// Observations the estimator refused (time not increasing, non-finite axis).
    pub push_errors: u64,
    /// The last snapshot published.
    pub last: Published,
    /// The ingest thread's final counters.
    pub ingest: DropCounters,
}

/// Why the service could not start or stopped badly.
#[derive(Debug, Error)]
pub enum ServiceError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Ingest(#[from] IngestError),
    #[error("cannot spawn the estimator thread: {0}")]
    Spawn(std::io::Error),
    #[error("the estimator thread panicked")]
    Panicked,
}

struct Worker {
    estimator: Estimator,
    writer: SeqWriter<Published>,
    latency: Vec<LatencySample>,
    latency_dropped: u64,
    push_errors: u64,
    last: Published,
    /// `--record`: what the estimator receives and publishes.
    tap: Box<dyn ServiceTap>,
}

/// Sees each observation the estimator receives (before the push) and each estimate it
/// publishes, on the estimator thread (`intersync run --record`). Must not block.
pub trait ServiceTap: Send {
    fn received(&mut self, r: &Received);
    fn published(&mut self, e: &Estimate);
}

/// No tap.
impl ServiceTap for () {
    fn received(&mut self, _: &Received) {}
    fn published(&mut self, _: &Estimate) {}
}

impl Worker {
    /// Push everything in the ring; (oldest arrival, count).
    fn drain(&mut self, cons: &mut HeapCons<Received>) -> (Option<u64>, u32) {
        let (mut first, mut n) = (None, 0u32);
        while let Some(r) = cons.try_pop() {
            self.tap.received(&r);
            if self.estimator.push(&r.obs).is_err() {
                self.push_errors += 1;
            }
            first.get_or_insert(r.arrival_ns);
            n = n.saturating_add(1);
        }
        (first, n)
    }

    fn publish(&mut self, estimate: Estimate, arrival_ns: Option<u64>, observations: u32, at: u64) {
        self.last = Published {
            estimate,
            arrival_ns,
            published_ns: at,
            observations,
            updates: self.last.updates + 1,
        };
        self.writer.write(self.last);
        if let Some(arrival_ns) = arrival_ns {
            if self.latency.len() < self.latency.capacity() {
                self.latency.push(LatencySample {
                    arrival_ns,
                    published_ns: at,
                });
            } else {
                self.latency_dropped += 1;
            }
        }
    }

    /// Until `stop`, then one last drain.
    fn run<C: Fn() -> u64>(
        &mut self,
        cons: &mut HeapCons<Received>,
        clock: &C,
        stop: &AtomicBool,
        idle: Duration,
    ) {
        let idle_ns = idle.as_nanos() as u64;
        let mut last_update_ns = 0u64;
        loop {
            let stopping = stop.load(Ordering::Acquire);
            let (arrival, n) = self.drain(cons);
            let now = clock();
            if n > 0 || now.saturating_sub(last_update_ns) >= idle_ns {
                let estimate = *self.estimator.update(now);
                self.tap.published(&estimate);
                // Read after the update, just before the write: what a reader waits for.
                let at = clock();
                self.publish(estimate, arrival, n, at);
                last_update_ns = now;
            } else if !stopping {
                std::thread::park_timeout(idle);
            }
            if stopping {
                return;
            }
        }
    }
}

/// The running estimator thread and the ingest thread feeding it.
#[derive(Debug)]
pub struct EstimatorService {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Worker>>,
    ingest: Option<IngestHandle>,
    reader: EstimateReader,
}

impl EstimatorService {
    /// Bind the ingest socket and start both threads. `clock` returns CLOCK_MONOTONIC ns
    /// (e.g. [`monotonic_ns`](crate::rt::clock::monotonic_ns)); `latency_log` is the number of latency samples
    /// kept (allocated here).
    pub fn spawn<C>(
        vision: &VisionConfig,
        estimator: &EstimatorConfig,
        clock: C,
        latency_log: usize,
    ) -> Result<EstimatorService, ServiceError>
    where
        C: Fn() -> u64 + Send + Clone + 'static,
    {
        Self::spawn_recorded(vision, estimator, clock, latency_log, Box::new(()))
    }

    /// [`EstimatorService::spawn`], with the estimator's inputs and outputs put on `tap`.
    pub fn spawn_recorded<C>(
        vision: &VisionConfig,
        estimator: &EstimatorConfig,
        clock: C,
        latency_log: usize,
        tap: Box<dyn ServiceTap>,
    ) -> Result<EstimatorService, ServiceError>
    where
        C: Fn() -> u64 + Send + Clone + 'static,
    {
        let est = Estimator::new(estimator.clone())?;
        let (writer, cell) = seqlock(Published::EMPTY);
        let idle = s_to_duration(estimator.missing_timeout_s / 4.0);
        let reader = EstimateReader {
            cell,
            max_age_ns: s_to_ns(estimator.missing_timeout_s),
        };
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx) = sync_channel::<HeapCons<Received>>(1);
        let mut worker = Worker {
            estimator: est,
            writer,
            latency: Vec::with_capacity(latency_log),
            latency_dropped: 0,
            push_errors: 0,
            last: Published::EMPTY,
            tap,
        };
        let (stop_t, clock_t) = (Arc::clone(&stop), clock.clone());
        let thread = std::thread::Builder::new()
            .name("estimator".into())
            .spawn(move || {
                // The ring arrives once the ingest socket is bound; none means it failed.
                if let Ok(mut cons) = rx.recv() {
                    worker.run(&mut cons, &clock_t, &stop_t, idle);
                }
                worker
            })
            .map_err(ServiceError::Spawn)?;
        let wake = thread.thread().clone();
        let (ingest, cons) = match ingest::spawn(vision, estimator.window_ns(), clock, Some(wake)) {
            Ok(x) => x,
            Err(e) => {
                drop(tx);
                // The thread exits at once without a ring; its result adds nothing to `e`.
                let _ = thread.join();
                return Err(e.into());
            }
        };
        // The receiver lives until the thread has received or exited: only a panic loses it.
        tx.send(cons).map_err(|_| ServiceError::Panicked)?;
        Ok(EstimatorService {
            stop,
            thread: Some(thread),
            ingest: Some(ingest),
            reader,
        })
    }

    /// The thread of the service that has ended before `stop`, if any: `"estimator"` or
    /// `"vision ingest"` (neither ends on its own but by panicking).
    pub fn ended_thread(&self) -> Option<&'static str> {
        if self.thread.as_ref().is_none_or(JoinHandle::is_finished) {
            Some("estimator")
        } else if self.ingest.as_ref().is_none_or(IngestHandle::is_finished) {
            Some("vision ingest")
        } else {
            None
        }
    }

    /// The ingest socket's address (useful with port 0).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.ingest.as_ref().map(IngestHandle::local_addr)
    }

    /// A reader of the published snapshots.
    pub fn reader(&self) -> EstimateReader {
        self.reader.clone()
    }

    /// The ingest counters, lock-free.
    pub fn ingest_counters(&self) -> Option<DropCounters> {
        self.ingest.as_ref().map(IngestHandle::counters)
    }

    /// The ingest thread's progress (see `SharedCounters::version`).
    pub fn ingest_progress(&self) -> Option<u64> {
        self.ingest.as_ref().map(|h| h.shared_counters().version())
    }

    /// Stop the ingest thread, then the estimator thread (after it has drained the ring), and
    /// return what they did.
    pub fn stop(mut self) -> Result<ServiceSummary, ServiceError> {
        let ingest = match self.ingest.take() {
            Some(h) => h.stop()?,
            None => DropCounters::default(),
        };
        let worker = self.join()?;
        Ok(ServiceSummary {
            latency: worker.latency,
            latency_dropped: worker.latency_dropped,
            push_errors: worker.push_errors,
            last: worker.last,
            ingest,
        })
    }

    fn join(&mut self) -> Result<Worker, ServiceError> {
        self.stop.store(true, Ordering::Release);
        let t = self.thread.take().ok_or(ServiceError::Panicked)?;
        t.thread().unpark();
        t.join().map_err(|_| ServiceError::Panicked)
    }
}

impl Drop for EstimatorService {
    fn drop(&mut self) {
        drop(self.ingest.take());
        if self.thread.is_some() {
            // A panicked thread has nothing left to clean up.
            let _ = self.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rt::clock::monotonic_ns;
    use crate::vision::sender::{SineStream, send_sine};

    fn reader_with(p: Published) -> EstimateReader {
        EstimateReader {
            cell: seqlock(p).1,
            max_age_ns: 500,
        }
    }

    #[test]
    fn only_fresh_locked_snapshots_are_actionable() {
        let mut p = Published {
            published_ns: 1_000,
            updates: 1,
            ..Published::EMPTY
        };
        assert!(p.locked().is_none());
        assert!(reader_with(p).locked(1_000).is_none());
        p.estimate.state = LockState::Locked;
        assert!(p.locked().is_some());
        let r = reader_with(p);
        assert!(r.locked(1_500).is_some());
        assert!(r.locked(1_501).is_none(), "stale snapshot acted on");
        p.estimate.state = LockState::Lost;
        assert!(reader_with(p).locked(1_000).is_none());
    }

    #[test]
    fn quantiles_use_nearest_rank() {
        let s: Vec<LatencySample> = (1..=200u64)
            .map(|k| LatencySample {
                arrival_ns: 10,
                published_ns: 10 + k,
            })
            .collect();
        let q = LatencyQuantiles::of(&s).unwrap();
        assert_eq!(
            (q.count, q.p50_ns, q.p99_ns, q.max_ns),
            (200, 100, 198, 200)
        );
        assert!(LatencyQuantiles::of(&[]).is_none());
    }

    /// Real datagrams over loopback: the service locks on a 2 Hz sine, publishes one snapshot
    /// per datagram with arrival ≤ publication, and turns Lost once the datagrams stop.
    #[test]
    fn locks_over_loopback_then_loses_the_marker() {
        let vision = VisionConfig {
            listen: "127.0.0.1:0".into(),
            poll_interval_ms: 10,
            ..VisionConfig::default()
        };
        let est = EstimatorConfig {
            window_s: 10.0,
            max_rate_hz: 250.0,
            band_hz: [0.5, 5.0],
            refit_period_s: 0.25,
            ..EstimatorConfig::default()
        };
        let svc = EstimatorService::spawn(&vision, &est, monotonic_ns, 4096).unwrap();
        let reader = svc.reader();
        assert!(reader.latest().unwrap().locked().is_none());
        let stream = SineStream {
            rate_hz: 200.0,
            duration_s: 2.0,
            frequency_hz: 2.0,
            amplitude: 0.02,
            noise: 0.0005,
            axis: 2,
            seed: 4,
        };
        let sent = send_sine(&stream, svc.local_addr().unwrap(), monotonic_ns).unwrap();
        let e = reader
            .locked(monotonic_ns())
            .expect("locked right after the stream");
        assert!((e.frequency_hz - 2.0).abs() < 0.01, "{}", e.frequency_hz);
        assert_eq!(e.dominant_axis, 2);
        // No datagram for longer than missing_timeout_s: the published state must drop.
        std::thread::sleep(s_to_duration(est.missing_timeout_s * 1.5));
        let now = monotonic_ns();
        assert!(reader.locked(now).is_none());
        let p = reader.latest().unwrap();
        assert_eq!(p.estimate.state, LockState::Lost);
        assert_eq!(p.arrival_ns, None);
        assert!(now - p.published_ns < s_to_ns(est.missing_timeout_s));
        let s = svc.stop().unwrap();
        assert_eq!((s.ingest.accepted, s.push_errors), (sent, 0));
        let included: u64 = s.latency.len() as u64 + s.latency_dropped;
        assert!(included > 0 && included <= sent);
        assert!(s.latency.iter().all(|l| l.published_ns >= l.arrival_ns));
        assert!(s.last.updates >= included);
    }

    #[test]
    fn bad_vision_config_is_reported() {
        let vision = VisionConfig {
            listen: "nowhere".into(),
            ..VisionConfig::default()
        };
        let e = EstimatorService::spawn(&vision, &EstimatorConfig::default(), || 0, 1).unwrap_err();
        assert!(e.to_string().starts_with("vision.listen:"), "{e}");
        let bad = EstimatorConfig {
            extrema_count: 0,
            ..EstimatorConfig::default()
        };
        let e = EstimatorService::spawn(&VisionConfig::default(), &bad, || 0, 1).unwrap_err();
        assert!(e.to_string().starts_with("estimator.extrema_count:"), "{e}");
    }
}
