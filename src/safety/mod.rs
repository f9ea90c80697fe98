//! The one latched safety state of the process, and the heartbeats that feed it.
//!
//! Any thread raises the [`Latch`] with a [`Source`] and a static reason; the first raise
//! wins and stays until the process ends, later ones are only counted. The platform loop
//! reads it every cycle (lock-free, no allocation) and brings the platform to its safe
//! state: a ramp home when the drives are healthy ([`Source::drives_healthy`]), a quick stop
//! when they are not. The CLI turns the latched trip into the exit status and the one-line
//! reason printed at the end ([`ExitStatus`]).
//!
//! API for the other threads (estimator, release thread, dVRK receiver, camera ingest):
//! - `latch.raise(Source::Estimator, "what went wrong")` from anywhere, any time;
//! - `let hb = latch.heartbeat(Source::Release, timeout_ns)?` once, then `hb.beat(now_ns)`
//!   every iteration; a supervisor calling `latch.check_heartbeats(now_ns)` raises
//!   `source` with "heartbeat lost" once a beat is older than its timeout (a dead or
//!   stalled thread). `hb.retire()` when the thread ends on purpose;
//! - a thread that cannot hold a `Heartbeat` (it does not know the latch) is watched by
//!   its progress instead: a counter it advances every iteration, which a supervisor feeds
//!   to a [`ProgressWatch`] (a heartbeat that beats whenever the counter moved);
//! - `guard(&latch, source, || body())` runs a thread body and turns a panic into a raise
//!   (`"thread panicked"`) instead of a silent death.
//!
//! Exit statuses (see SAFETY.md, "Supervisor"): 0 completed or stopped on request, 1
//! system failure, 2 bad input, 3 safety fault with the platform ramped home, 4 safety
//! fault with the drives quick-stopped.

use std::sync::atomic::{AtomicU8, AtomicU64, AtomicUsize, Ordering};

use crate::counters::Counter;

/// Who raised the latch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[repr(u8)]
pub enum Source {
    /// The platform RT loop (a panic, or a setpoint it could not produce).
    RtLoop = 1,
    /// The CAN monitor: a drive fault (EMCY, statusword, heartbeat), bus-off, a full
    /// transmit queue, a receive error or overflow.
    CanMonitor = 2,
    /// The slcan adapter's reader or writer thread (peer closed, I/O error).
    Slcan = 3,
    /// The phase estimator.
    Estimator = 4,
    /// The release scheduler thread.
    Release = 5,
    /// The dVRK link's receiver.
    Dvrk = 6,
    /// The camera / vision ingest.
    Camera = 7,
    /// The supervisor itself (e.g. a thread that never started).
    Supervisor = 8,
}

impl Source {
    const ALL: [Source; 8] = [
        Source::RtLoop,
        Source::CanMonitor,
        Source::Slcan,
        Source::Estimator,
        Source::Release,
        Source::Dvrk,
        Source::Camera,
        Source::Supervisor,
    ];

    fn from_u8(v: u8) -> Option<Source> {
        Source::ALL.into_iter().find(|s| *s as u8 == v)
    }

    pub fn name(self) -> &'static str {
        match self {
            Source::RtLoop => "RT loop",
            Source::CanMonitor => "CAN monitor",
            Source::Slcan => "slcan adapter",
            Source::Estimator => "estimator",
            Source::Release => "release thread",
            Source::Dvrk => "dVRK link",
            Source::Camera => "camera ingest",
            Source::Supervisor => "supervisor",
        }
    }

    /// Whether the drives can still be trusted to follow a ramp home after a trip from
    /// this source. A CAN-side trip (a drive fault, a bus or adapter that is gone) or an RT
    /// loop that failed means no: the drives get quick stop.
    pub fn drives_healthy(self) -> bool {
        !matches!(self, Source::RtLoop | Source::CanMonitor | Source::Slcan)
    }
}

/// A latched trip: who, and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Trip {
    pub source: Source,
    pub reason: &'static str,
}

impl Trip {
    /// The exit status for a run that ended on this trip.
    pub fn exit_status(&self) -> ExitStatus {
        if self.source.drives_healthy() {
            ExitStatus::FaultRampedHome
        } else {
            ExitStatus::FaultQuickStop
        }
    }

    /// "safety fault (SOURCE): REASON".
    pub fn line(&self) -> String {
        format!("safety fault ({}): {}", self.source.name(), self.reason)
    }
}

/// The documented exit statuses of `intersync run` and `intersync platform`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ExitStatus {
    Ok = 0,
    SystemFailure = 1,
    BadInput = 2,
    /// A safety fault stopped the run; the platform ramped home.
    FaultRampedHome = 3,
    /// A safety fault stopped the run; the drives were quick-stopped.
    FaultQuickStop = 4,
}

/// Heartbeat slots a latch holds.
pub const HEARTBEATS: usize = 16;

/// "being recorded": the source is set, the reason is still being stored.
const WRITING: u8 = 0x80;
/// A free heartbeat slot / a retired one.
const FREE: u8 = 0;
const RETIRED: u8 = 0xFF;

/// The latched safety state. Lock-free: every method is a few atomic operations.
#[derive(Debug, Default)]
pub struct Latch {
    /// 0 clear, `source | WRITING` while the reason is stored, then `source`.
    state: AtomicU8,
    reason_ptr: AtomicUsize,
    reason_len: AtomicUsize,
    /// Raises after the first (ignored, counted).
    later: Counter,
    hb_source: [AtomicU8; HEARTBEATS],
    hb_timeout_ns: [AtomicU64; HEARTBEATS],
    hb_last_ns: [AtomicU64; HEARTBEATS],
}

impl Latch {
    pub fn new() -> Latch {
        Latch::default()
    }

    /// Latches `source` and `reason` unless the latch is already raised (then counts the
    /// raise). True when this call latched it.
    pub fn raise(&self, source: Source, reason: &'static str) -> bool {
        let code = source as u8;
        if self
            .state
            .compare_exchange(0, code | WRITING, Ordering::AcqRel, Ordering::Acquire)
            .is_err()
        {
            self.later.incr();
            return false;
        }
        self.reason_ptr
            .store(reason.as_ptr() as usize, Ordering::Relaxed);
        self.reason_len.store(reason.len(), Ordering::Relaxed);
        self.state.store(code, Ordering::Release);
        true
    }

    /// Whether anything raised the latch (cheap: one load; for the RT loop).
    pub fn is_raised(&self) -> bool {
        self.state.load(Ordering::Acquire) != 0
    }

    /// The source of the trip, as soon as it is raised.
    pub fn source(&self) -> Option<Source> {
        Source::from_u8(self.state.load(Ordering::Acquire) & !WRITING)
    }

    /// The latched trip; the reason reads "(being recorded)" for the instant between the
    /// raise and the reason's store.
    pub fn state(&self) -> Option<Trip> {
        let s = self.state.load(Ordering::Acquire);
        let source = Source::from_u8(s & !WRITING)?;
        let reason = if s & WRITING != 0 {
            "(being recorded)"
        } else {
            let ptr = self.reason_ptr.load(Ordering::Relaxed) as *const u8;
            let len = self.reason_len.load(Ordering::Relaxed);
            // SAFETY: ptr and len were taken from a `&'static str` in `raise` and published
            // by the Release store of `state` that the Acquire load above observed.
            unsafe { std::str::from_utf8_unchecked(std::slice::from_raw_parts(ptr, len)) }
        };
        Some(Trip { source, reason })
    }

    /// Raises after the first one (each ignored).
    pub fn later_raises(&self) -> u64 {
        self.later.get()
    }

    /// A heartbeat for `source` that counts as lost `timeout_ns` after its last beat (the
    /// first beat is due `timeout_ns` after `now_ns`). None when every slot is taken.
    pub fn heartbeat(&self, source: Source, timeout_ns: u64, now_ns: u64) -> Option<Heartbeat<'_>> {
        let slot = self.hb_source.iter().position(|s| {
            s.compare_exchange(FREE, source as u8, Ordering::AcqRel, Ordering::Acquire)
                .is_ok()
        })?;
        self.hb_timeout_ns[slot].store(timeout_ns, Ordering::Relaxed);
        self.hb_last_ns[slot].store(now_ns, Ordering::Release);
        Some(Heartbeat { latch: self, slot })
    }

    /// Raises the latch for the first heartbeat older than its timeout at `now_ns`;
    /// returns its source. A stale heartbeat of the source the latch already holds is not
    /// raised again (it is the trip itself, not a later fault: recounting it would inflate
    /// `later_raises` and mask a later slot, e.g. the RT loop's, behind it).
    pub fn check_heartbeats(&self, now_ns: u64) -> Option<Source> {
        for i in 0..HEARTBEATS {
            let code = self.hb_source[i].load(Ordering::Acquire);
            if code == FREE || code == RETIRED {
                continue;
            }
            let last = self.hb_last_ns[i].load(Ordering::Acquire);
            let timeout = self.hb_timeout_ns[i].load(Ordering::Relaxed);
            if now_ns.saturating_sub(last) > timeout {
                let source = Source::from_u8(code)?;
                if self.source() == Some(source) {
                    continue;
                }
                self.raise(source, "heartbeat lost (thread dead or stalled)");
                return Some(source);
            }
        }
        None
    }
}

/// One thread's heartbeat (see [`Latch::heartbeat`]).
#[derive(Debug)]
pub struct Heartbeat<'a> {
    latch: &'a Latch,
    slot: usize,
}

impl Heartbeat<'_> {
    /// The thread is alive at `now_ns`.
    pub fn beat(&self, now_ns: u64) {
        self.latch.hb_last_ns[self.slot].store(now_ns, Ordering::Release);
    }

    /// The thread ends on purpose: its heartbeat is no longer watched.
    pub fn retire(self) {
        self.latch.hb_source[self.slot].store(RETIRED, Ordering::Release);
    }
}

/// A heartbeat beaten on another thread's behalf: [`ProgressWatch::observe`] beats it when
/// the thread's progress counter (loop iterations, publications) moved since the last
/// observation, so a thread whose counter stands still for its timeout raises its source
/// at the next [`Latch::check_heartbeats`], as a dead or stalled thread.
#[derive(Debug)]
pub struct ProgressWatch<'a> {
    heartbeat: Heartbeat<'a>,
    last: Option<u64>,
}

impl<'a> ProgressWatch<'a> {
    /// Watches `source`, lost `timeout_ns` after its counter last moved (first due
    /// `timeout_ns` after `now_ns`). None when every heartbeat slot is taken.
    pub fn new(latch: &'a Latch, source: Source, timeout_ns: u64, now_ns: u64) -> Option<Self> {
        Some(ProgressWatch {
            heartbeat: latch.heartbeat(source, timeout_ns, now_ns)?,
            last: None,
        })
    }

    /// The thread's counter read at `now_ns`; beats when it moved.
    pub fn observe(&mut self, progress: u64, now_ns: u64) {
        if self.last != Some(progress) {
            self.last = Some(progress);
            self.heartbeat.beat(now_ns);
        }
    }

    /// The thread is about to end on purpose: no longer watched.
    pub fn retire(self) {
        self.heartbeat.retire();
    }
}

/// Runs `body`, turning a panic into a raise of `source` ("thread panicked"); None then.
pub fn guard<T>(latch: &Latch, source: Source, body: impl FnOnce() -> T) -> Option<T> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(body)) {
        Ok(v) => Some(v),
        Err(_) => {
            latch.raise(source, "thread panicked");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_raise_wins_and_later_ones_are_counted() {
        let l = Latch::new();
        assert!(!l.is_raised());
        assert_eq!(l.state(), None);
        assert!(l.raise(Source::CanMonitor, "EMCY"));
        assert!(!l.raise(Source::Estimator, "lost"));
        assert!(!l.raise(Source::RtLoop, "x"));
        assert_eq!(
            l.state(),
            Some(Trip {
                source: Source::CanMonitor,
                reason: "EMCY"
            })
        );
        assert_eq!(l.source(), Some(Source::CanMonitor));
        assert_eq!(l.later_raises(), 2);
        assert_eq!(
            l.state().unwrap().line(),
            "safety fault (CAN monitor): EMCY"
        );
        assert_eq!(l.state().unwrap().exit_status(), ExitStatus::FaultQuickStop);
    }

    #[test]
    fn concurrent_raises_latch_exactly_one() {
        let l = Latch::new();
        let shared = &l;
        let wins: usize = std::thread::scope(|s| {
            let hs: Vec<_> = Source::ALL
                .iter()
                .map(|&src| s.spawn(move || usize::from(shared.raise(src, src.name()))))
                .collect();
            hs.into_iter().map(|h| h.join().unwrap()).sum()
        });
        assert_eq!(wins, 1);
        let t = l.state().unwrap();
        assert_eq!(t.reason, t.source.name(), "reason belongs to the winner");
        assert_eq!(l.later_raises(), Source::ALL.len() as u64 - 1);
    }

    #[test]
    fn a_stalled_heartbeat_raises_its_source_and_a_retired_one_does_not() {
        let l = Latch::new();
        let rt = l.heartbeat(Source::RtLoop, 100, 0).unwrap();
        let rel = l.heartbeat(Source::Release, 50, 0).unwrap();
        rel.retire();
        rt.beat(80);
        assert_eq!(l.check_heartbeats(180), None);
        assert!(!l.is_raised());
        assert_eq!(l.check_heartbeats(181), Some(Source::RtLoop));
        assert_eq!(
            l.state(),
            Some(Trip {
                source: Source::RtLoop,
                reason: "heartbeat lost (thread dead or stalled)"
            })
        );
    }

    #[test]
    fn a_thread_whose_progress_stands_still_raises_its_source() {
        let l = Latch::new();
        let mut release = ProgressWatch::new(&l, Source::Release, 100, 0).unwrap();
        let mut estimator = ProgressWatch::new(&l, Source::Estimator, 100, 0).unwrap();
        // the release thread advances its counter every observation, the estimator's
        // stops at 7 from t = 50
        for (t, progress) in [(0u64, 1u64), (50, 7), (100, 7), (150, 7)] {
            release.observe(t, t);
            estimator.observe(progress, t);
            assert_eq!(l.check_heartbeats(t), None, "t = {t}");
        }
        // its last beat was at 50 (7 arrived): t = 150 is exactly the timeout, 151 beyond
        release.observe(151, 151);
        estimator.observe(7, 151);
        assert_eq!(l.check_heartbeats(151), Some(Source::Estimator));
        assert_eq!(l.state().unwrap().source, Source::Estimator);
        assert_eq!(
            l.state().unwrap().exit_status(),
            ExitStatus::FaultRampedHome
        );
        // a retired watch is not checked any more
        let l = Latch::new();
        let w = ProgressWatch::new(&l, Source::Dvrk, 10, 0).unwrap();
        w.retire();
        assert_eq!(l.check_heartbeats(1_000), None);
    }

    #[test]
    fn the_stale_heartbeat_that_tripped_is_not_recounted_nor_masks_a_later_one() {
        let l = Latch::new();
        let estimator = l.heartbeat(Source::Estimator, 100, 0).unwrap();
        let rt = l.heartbeat(Source::RtLoop, 100, 0).unwrap();
        estimator.beat(0);
        rt.beat(150);
        assert_eq!(l.check_heartbeats(101), Some(Source::Estimator));
        // The estimator stays stale while the session shuts down: not a later fault.
        assert_eq!(l.check_heartbeats(200), None);
        assert_eq!(l.later_raises(), 0);
        // The RT loop stalls too: found behind the estimator's slot, and counted.
        assert_eq!(l.check_heartbeats(251), Some(Source::RtLoop));
        assert_eq!(l.later_raises(), 1);
        assert_eq!(
            l.state().unwrap().source,
            Source::Estimator,
            "the first trip stays"
        );
    }

    #[test]
    fn slots_run_out_cleanly() {
        let l = Latch::new();
        let hs: Vec<_> = (0..HEARTBEATS)
            .map(|_| l.heartbeat(Source::Camera, 1, 0).unwrap())
            .collect();
        assert!(l.heartbeat(Source::Camera, 1, 0).is_none());
        assert_eq!(hs.len(), HEARTBEATS);
    }

    #[test]
    fn a_panic_becomes_a_raise() {
        let l = Latch::new();
        assert_eq!(guard(&l, Source::Dvrk, || 7), Some(7));
        assert!(!l.is_raised());
        let prev = std::panic::take_hook();
        std::panic::set_hook(Box::new(|_| {}));
        let r: Option<()> = guard(&l, Source::Dvrk, || panic!("boom"));
        std::panic::set_hook(prev);
        assert_eq!(r, None);
        assert_eq!(
            l.state(),
            Some(Trip {
                source: Source::Dvrk,
                reason: "thread panicked"
            })
        );
        assert!(l.state().unwrap().source.drives_healthy());
        assert_eq!(
            l.state().unwrap().exit_status(),
            ExitStatus::FaultRampedHome
        );
    }
}
