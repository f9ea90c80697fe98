//! The vision ingest thread: the imperative shell around the datagram codec and validator.
//!
//! Owns the UDP socket. For every datagram it reads the arrival time from an injected clock,
//! decodes, validates and pushes a [`Received`] into the producer half of a fixed-capacity
//! `ringbuf` SPSC ring whose consumer half belongs to the estimator thread. A full ring is
//! counted, never waited on. The thread stops within one poll interval of [`IngestHandle::stop`]
//! (socket read timeout + an `AtomicBool`), and its counters are published lock-free through
//! [`SharedCounters`]. The per-datagram decision lives in [`IngestCore`], which is pure. The
//! optional HMAC key (`vision.hmac_key_file`) is read here, once, before the thread starts.

use super::Received;
use super::auth::{AuthKey, KeyError};
use super::config::VisionConfig;
use super::datagram::decode_with;
use super::registration::Registration;
use super::validate::{DropCounters, DropReason, Validator};
use crate::seqlock::{SeqReader, seqlock};
use ringbuf::traits::{Producer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};
use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::{JoinHandle, Thread};
use std::time::Duration;
use thiserror::Error;

/// Receive buffer size: larger than a datagram so an oversized one is seen as `WrongSize`.
const RECV_BUF: usize = 128;

/// Why the ingest thread could not start or stopped badly.
#[derive(Debug, Error)]
pub enum IngestError {
    #[error("vision.{key}: {reason}")]
    Config { key: String, reason: String },
    #[error("vision.hmac_key_file: {0}")]
    Key(#[from] KeyError),
    #[error("cannot bind UDP {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("cannot set the read timeout on UDP {addr}: {source}")]
    Socket {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("cannot spawn the vision ingest thread: {0}")]
    Spawn(std::io::Error),
    #[error("the vision ingest thread panicked")]
    Panicked,
}

/// The pure per-datagram path: authenticate, decode, validate, count.
#[derive(Debug, Clone)]
pub struct IngestCore {
    validator: Validator,
    key: Option<AuthKey>,
    registration: Registration,
}

impl IngestCore {
    /// `key`: with one, only version-2 datagrams with a good tag are accepted; accepted
    /// observations are mapped into the arm frame by `registration`.
    pub fn new(validator: Validator, key: Option<AuthKey>, registration: Registration) -> Self {
        IngestCore {
            validator,
            key,
            registration,
        }
    }

    /// Handle one datagram from `src` that arrived at `arrival_ns`; `None` when dropped (the
    /// reason is counted).
    pub fn handle(&mut self, bytes: &[u8], src: SocketAddr, arrival_ns: u64) -> Option<Received> {
        self.validator.counters_mut().received += 1;
        let obs = match decode_with(bytes, self.key.as_ref()) {
            Ok(o) => o,
            Err(e) => {
                self.validator
                    .counters_mut()
                    .count(&DropReason::Datagram(e));
                return None;
            }
        };
        let obs = self
            .validator
            .accept(
                obs,
                SocketAddr::new(src.ip().to_canonical(), src.port()),
                arrival_ns,
            )
            .ok()?;
        match self.registration.apply(obs) {
            Ok(registered) => Some(Received {
                obs: registered,
                raw: obs,
                arrival_ns,
            }),
            Err(e) => {
                self.validator
                    .counters_mut()
                    .count(&DropReason::Unregistrable(e));
                None
            }
        }
    }

    /// Push into the ring, counting acceptance or overflow. Never blocks.
    pub fn deliver<P: Producer<Item = Received>>(&mut self, prod: &mut P, r: Received) {
        let c = self.validator.counters_mut();
        if prod.try_push(r).is_ok() {
            c.accepted += 1;
        } else {
            c.ring_full += 1;
        }
    }

    pub fn counters(&self) -> &DropCounters {
        self.validator.counters()
    }

    fn count_socket_error(&mut self) {
        self.validator.counters_mut().socket_errors += 1;
    }
}

/// The ingest counters as published by the ingest thread, readable from any thread without
/// locks (a single-writer sequence lock holding a [`DropCounters`] copy).
#[derive(Debug, Clone)]
pub struct SharedCounters {
    reader: SeqReader<DropCounters>,
}

impl SharedCounters {
    /// Times the counters were published: the ingest thread's progress (it publishes once
    /// per datagram or `vision.poll_interval_ms`), for the supervisor's heartbeat.
    pub fn version(&self) -> u64 {
        self.reader.version()
    }

    /// The latest published counters (a consistent set).
    pub fn load(&self) -> DropCounters {
        loop {
            // The writer publishes at most a few times per datagram or poll interval, so a
            // read only fails while it is preempted mid-write: let it finish.
            if let Some(c) = self.reader.read() {
                return c;
            }
            std::thread::yield_now();
        }
    }
}

/// A running ingest thread.
#[derive(Debug)]
pub struct IngestHandle {
    stop: Arc<AtomicBool>,
    counters: SharedCounters,
    thread: Option<JoinHandle<()>>,
    local_addr: SocketAddr,
}

impl IngestHandle {
    /// Whether the thread has ended before `stop` (it only ends on `stop`, or by panicking).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// The bound address (useful with port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The counters, lock-free.
    pub fn counters(&self) -> DropCounters {
        self.counters.load()
    }

    /// A shareable handle on the counters, for a monitor thread.
    pub fn shared_counters(&self) -> SharedCounters {
        self.counters.clone()
    }

    /// Ask the thread to stop, wait for it (at most about one poll interval) and return the
    /// final counters.
    pub fn stop(mut self) -> Result<DropCounters, IngestError> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().map_err(|_| IngestError::Panicked)?;
        }
        Ok(self.counters.load())
    }
}

impl Drop for IngestHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            // A panicked thread has nothing left to clean up.
            let _ = t.join();
        }
    }
}

/// Bind the socket and start the ingest thread. `max_age_ns` is the estimator window;
/// `clock` returns CLOCK_MONOTONIC ns (e.g. [`monotonic_ns`](crate::rt::clock::monotonic_ns)) or a simulated clock;
/// `wake`, when given, is unparked after every observation pushed into the ring (the consumer
/// thread parks while the ring is empty). Returns the handle and the consumer half of the ring.
pub fn spawn<C>(
    cfg: &VisionConfig,
    max_age_ns: u64,
    mut clock: C,
    wake: Option<Thread>,
) -> Result<(IngestHandle, HeapCons<Received>), IngestError>
where
    C: FnMut() -> u64 + Send + 'static,
{
    let validator = Validator::new(cfg, max_age_ns)
        .map_err(|(key, reason)| IngestError::Config { key, reason })?;
    let key = cfg
        .hmac_key_file
        .as_deref()
        .map(|p| AuthKey::from_file(Path::new(p)))
        .transpose()?;
    let registration = cfg.registration;
    let addr = cfg
        .listen_addr()
        .map_err(|(key, reason)| IngestError::Config { key, reason })?;
    let socket = UdpSocket::bind(addr).map_err(|source| IngestError::Bind { addr, source })?;
    let local_addr = socket
        .local_addr()
        .map_err(|source| IngestError::Socket { addr, source })?;
    socket
        .set_read_timeout(Some(Duration::from_millis(cfg.poll_interval_ms)))
        .map_err(|source| IngestError::Socket { addr, source })?;
    let (mut prod, cons): (HeapProd<Received>, HeapCons<Received>) =
        HeapRb::<Received>::new(cfg.ring_capacity).split();
    let stop = Arc::new(AtomicBool::new(false));
    let (mut counters_t, reader) = seqlock(*validator.counters());
    let stop_t = Arc::clone(&stop);
    let poll = Duration::from_millis(cfg.poll_interval_ms);
    let thread = std::thread::Builder::new()
        .name("vision-ingest".into())
        .spawn(move || {
            let mut core = IngestCore::new(validator, key, registration);
            let mut buf = [0u8; RECV_BUF];
            while !stop_t.load(Ordering::Relaxed) {
                match socket.recv_from(&mut buf) {
                    Ok((n, src)) => {
                        let now = clock();
                        if let Some(r) = core.handle(&buf[..n], src, now) {
                            core.deliver(&mut prod, r);
                            if let Some(t) = &wake {
                                t.unpark();
                            }
                        }
                    }
                    Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
                    Err(e) if e.kind() == ErrorKind::Interrupted => {}
                    Err(_) => {
                        core.count_socket_error();
                        std::thread::sleep(poll);
                    }
                }
                counters_t.write(*core.counters());
            }
            counters_t.write(*core.counters());
        })
        .map_err(IngestError::Spawn)?;
    Ok((
        IngestHandle {
            stop,
            counters: SharedCounters { reader },
            thread: Some(thread),
            local_addr,
        },
        cons,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rt::clock::monotonic_ns;
    use crate::vision::Observation;
    use crate::vision::datagram::encode;
    use ringbuf::traits::Consumer;
    use std::net::{IpAddr, Ipv4Addr};

    const LOCAL: SocketAddr = SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), 5000);

    fn obs(seq: u64, t_ns: u64) -> Observation {
        Observation {
            seq,
            t_ns,
            pose: [0.01, 0.0, 0.0, 0.0, 0.0, 0.0],
            valid: 0x3f,
            quality: 1.0,
        }
    }

    fn core() -> IngestCore {
        IngestCore::new(
            Validator::new(&VisionConfig::default(), 60_000_000_000).unwrap(),
            None,
            Registration::default(),
        )
    }

    #[test]
    fn accepted_observations_are_registered_into_the_arm_frame() {
        use crate::vision::registration::isometry_of_pose;
        // A camera looking down at the marker from 0.4 m (its z along the base's −z).
        let camera_from_base = isometry_of_pose(&[0.0, 0.0, 0.4, std::f64::consts::PI, 0.0, 0.0]);
        let home = isometry_of_pose(&[0.0, 0.0, 0.4, 0.0, 0.0, 0.0]);
        let registration = Registration::new(camera_from_base, home);
        let mut c = IngestCore::new(
            Validator::new(&VisionConfig::default(), 60_000_000_000).unwrap(),
            None,
            registration,
        );
        // The marker 10 mm along the base's +x: the camera sees +x too (the turn is about
        // x), and 5 mm up (+z of the base): the camera sees it 5 mm nearer.
        let seen = registration.camera_pose_of(&[0.01, 0.0, 0.005, 0.0, 0.0, 0.0]);
        assert!((seen[2] - 0.395).abs() < 1e-12, "{seen:?}");
        let camera_obs = Observation {
            pose: seen,
            ..obs(1, 100)
        };
        let r = c.handle(&encode(&camera_obs), LOCAL, 1_000).expect("valid");
        for (got, want) in r.obs.pose.iter().zip([0.01, 0.0, 0.005, 0.0, 0.0, 0.0]) {
            assert!((got - want).abs() < 1e-12, "{:?}", r.obs.pose);
        }
        // What a recording keeps: the datagram as sent, in the camera's frame.
        assert_eq!(r.raw, camera_obs);
        assert_eq!(Ok(r.obs), registration.apply(r.raw));
        // Only some translation axes: counted, never delivered unregistered.
        let partial = Observation {
            valid: 0b111_011,
            ..obs(2, 200)
        };
        assert!(c.handle(&encode(&partial), LOCAL, 1_000).is_none());
        assert_eq!(c.counters().unregistrable, 1);
        assert_eq!(c.counters().dropped(), 1);
    }

    #[test]
    fn core_counts_decode_errors_and_ring_overflow() {
        let mut c = core();
        assert!(c.handle(&[0u8; 10], LOCAL, 1_000).is_none());
        let (mut prod, mut cons) = HeapRb::<Received>::new(2).split();
        for k in 0..3 {
            let r = c
                .handle(&encode(&obs(k, 100 + k)), LOCAL, 1_000)
                .expect("valid");
            assert_eq!(r.arrival_ns, 1_000);
            assert_eq!(r.latency_ns(), 900 - k);
            c.deliver(&mut prod, r);
        }
        let n = c.counters();
        assert_eq!(
            (n.received, n.wrong_size, n.accepted, n.ring_full),
            (4, 1, 2, 1)
        );
        assert_eq!(cons.try_pop().map(|r| r.obs.seq), Some(0));
    }

    #[test]
    fn ipv4_mapped_sources_match_the_allow_list() {
        let mut c = core();
        let mapped: SocketAddr = "[::ffff:127.0.0.1]:5000".parse().unwrap();
        assert!(c.handle(&encode(&obs(1, 100)), mapped, 1_000).is_some());
    }

    #[test]
    fn thread_receives_over_loopback_and_stops() {
        let cfg = VisionConfig {
            listen: "127.0.0.1:0".into(),
            poll_interval_ms: 10,
            ..VisionConfig::default()
        };
        let (h, mut cons) = spawn(&cfg, 60_000_000_000, monotonic_ns, None).unwrap();
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        let t0 = monotonic_ns();
        for k in 0..5u64 {
            tx.send_to(&encode(&obs(k, t0 + k)), h.local_addr())
                .unwrap();
        }
        tx.send_to(b"junk", h.local_addr()).unwrap();
        let mut got = Vec::new();
        let deadline = monotonic_ns() + 2_000_000_000;
        while got.len() < 5 && monotonic_ns() < deadline {
            match cons.try_pop() {
                Some(r) => got.push(r),
                None => std::thread::sleep(Duration::from_millis(1)),
            }
        }
        assert_eq!(
            got.iter().map(|r| r.obs.seq).collect::<Vec<_>>(),
            vec![0, 1, 2, 3, 4]
        );
        assert!(got.iter().all(|r| r.arrival_ns >= r.obs.t_ns));
        while h.counters().wrong_size == 0 && monotonic_ns() < deadline {
            std::thread::sleep(Duration::from_millis(1));
        }
        let final_counts = h.stop().unwrap();
        assert_eq!(final_counts.accepted, 5);
        assert_eq!(final_counts.wrong_size, 1);
    }

    #[test]
    fn bad_config_names_the_key() {
        let cfg = VisionConfig {
            listen: "bad".into(),
            ..VisionConfig::default()
        };
        let Err(e) = spawn(&cfg, 1, monotonic_ns, None) else {
            panic!("bad listen address accepted")
        };
        assert!(e.to_string().starts_with("vision.listen:"), "{e}");
    }
}
