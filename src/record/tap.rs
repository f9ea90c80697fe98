//! The taps the pipeline writes into: fixed-capacity SPSC rings (allocated when the recording
//! starts) that drop and count when full, never block, and never allocate; and the wrappers
//! that put them around the release loop's clock, inboxes and arm port.
//!
//! A tap that is off ([`Tap::off`], [`ReleaseTap::off`]) costs one branch per call, so the
//! pipeline is built the same way with or without `--record`.
//!
//! The platform's taps ([`PlatformTap`]) take the CAN link's setpoints, frames, drive
//! feedback and faults: one ring per producing thread (the RT thread, the CAN monitor; the
//! simulated platform's one thread), dropping and counting per channel.
//!
//! The release loop's clock, inboxes and arm port share one ring, so the calls keep the
//! order they were made in: a bounded lock-free queue (`crossbeam_queue::ArrayQueue`), which
//! every wrapper can push to through a shared reference, so the release thread takes no lock.

use std::ops::Deref;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use crossbeam_queue::ArrayQueue;

use ringbuf::traits::{Consumer, Producer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};

use crate::can::frame::CanFrame;
use crate::can::link::LinkTap;
use crate::can::master::{FaultKind, FaultReport};
use crate::counters::{Counter, counters};
use crate::dvrk::link::ArmState;
use crate::estimator::Estimate;
use crate::kinematics::Actuators;
use crate::rt::clock::Clock;
use crate::rt::periodic::CounterSnapshot;
use crate::safety::Trip;
use crate::sync::{
    ArmCommand, ArmPort, ArmSendError, Completion, Inbox, MeasuredPose, Step, SyncEvent,
};
use crate::vision::Observation;

/// The producer end of a tap (or nothing, when not recording).
pub struct Tap<T>(Option<(HeapProd<T>, Arc<Counter>)>);

/// The consumer end, read by the recorder.
pub(super) struct TapOut<T> {
    pub(super) ring: HeapCons<T>,
    pub(super) dropped: Arc<Counter>,
}

/// A tap of `capacity` items.
pub(super) fn tap<T>(capacity: usize) -> (Tap<T>, TapOut<T>) {
    let (prod, ring) = HeapRb::new(capacity.max(1)).split();
    let dropped = Arc::new(Counter::new());
    (
        Tap(Some((prod, Arc::clone(&dropped)))),
        TapOut { ring, dropped },
    )
}

impl<T> Tap<T> {
    /// A tap that records nothing.
    pub fn off() -> Tap<T> {
        Tap(None)
    }

    /// Puts `item` in the ring, or counts it dropped when the ring is full.
    pub fn put(&mut self, item: T) {
        if let Some((prod, dropped)) = &mut self.0
            && prod.try_push(item).is_err()
        {
            dropped.incr();
        }
    }

    pub fn is_on(&self) -> bool {
        self.0.is_some()
    }
}

impl<T> TapOut<T> {
    pub(super) fn dropped(&self) -> u64 {
        self.dropped.get()
    }

    pub(super) fn pop(&mut self) -> Option<T> {
        self.ring.try_pop()
    }
}

/// What the estimator received and published, in its order. Unboxed: the ring holds the
/// estimates in place, so the estimator thread never allocates to record one.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
pub enum EstimatorItem {
    /// As the camera sent it (before registration).
    Observation {
        arrival_ns: u64,
        raw: Observation,
    },
    Estimate(Estimate),
}

impl crate::estimator::service::ServiceTap for Tap<EstimatorItem> {
    fn received(&mut self, r: &crate::vision::Received) {
        self.put(EstimatorItem::Observation {
            arrival_ns: r.arrival_ns,
            raw: r.raw,
        });
    }

    fn published(&mut self, e: &Estimate) {
        self.put(EstimatorItem::Estimate(*e));
    }
}

/// What the driver of a session saw: scheduler events, the arm, the platform loop, the latch.
#[derive(Debug, Clone, Copy)]
pub enum SessionItem {
    Decision(SyncEvent),
    Arm(ArmState),
    Rt {
        t_ns: u64,
        counters: CounterSnapshot,
        /// The profile's t = 0 (0 until the legs have ramped in).
        profile_start_ns: u64,
    },
    Safety {
        t_ns: u64,
        trip: Option<Trip>,
    },
}

/// One thing the release loop did, on its clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReleaseCall {
    /// A clock read, with the arm-ready flag sampled with it.
    Now {
        t_ns: u64,
        ready: bool,
    },
    /// The estimate taken from the inbox (its time), or none.
    Forecast(Option<u64>),
    Completion(Option<Completion>),
    Step(Option<Step>),
    /// A look at the arm's measured poses (full mode's servo-delay learner).
    Measured(Option<MeasuredPose>),
    Send {
        cmd: ArmCommand,
        result: Result<(), ArmSendError>,
    },
    /// The cycle's closing sleep (deadline).
    Sleep(u64),
}

/// The release loop's tap, shared by its wrappers (all on the release thread).
#[derive(Clone)]
pub struct ReleaseTap(Option<Arc<ReleaseRing>>);

/// The release loop's ring and the count of calls dropped because it was full; the recorder
/// pops from it.
pub(super) struct ReleaseRing {
    queue: ArrayQueue<ReleaseCall>,
    dropped: Counter,
}

impl ReleaseRing {
    /// A ring of `capacity` calls (allocated here, once).
    pub(super) fn new(capacity: usize) -> Arc<ReleaseRing> {
        Arc::new(ReleaseRing {
            queue: ArrayQueue::new(capacity.max(1)),
            dropped: Counter::new(),
        })
    }

    pub(super) fn pop(&self) -> Option<ReleaseCall> {
        self.queue.pop()
    }

    pub(super) fn dropped(&self) -> u64 {
        self.dropped.get()
    }
}

impl ReleaseTap {
    pub fn off() -> ReleaseTap {
        ReleaseTap(None)
    }

    pub(super) fn of(ring: &Arc<ReleaseRing>) -> ReleaseTap {
        ReleaseTap(Some(Arc::clone(ring)))
    }

    fn put(&self, call: ReleaseCall) {
        if let Some(ring) = &self.0
            && ring.queue.push(call).is_err()
        {
            ring.dropped.incr();
        }
    }

    /// `inner` (an inbox or the arm port) with its calls recorded.
    pub fn around<T>(&self, inner: T) -> Recorded<T> {
        Recorded {
            inner,
            tap: self.clone(),
        }
    }

    /// `inner` with its reads recorded, each with the arm-ready flag sampled with it.
    pub fn clock<C>(&self, inner: C, ready: Arc<AtomicBool>) -> RecordedClock<C> {
        RecordedClock {
            inner,
            ready,
            tap: self.clone(),
        }
    }
}

/// A release-loop input or the arm port, recorded.
pub struct Recorded<T> {
    inner: T,
    tap: ReleaseTap,
}

impl<T> Recorded<T> {
    pub fn inner(&self) -> &T {
        &self.inner
    }
}

impl<I: Inbox<Estimate>> Inbox<Estimate> for Recorded<I> {
    fn take(&mut self) -> Option<Estimate> {
        let e = self.inner.take();
        self.tap
            .put(ReleaseCall::Forecast(e.as_ref().map(|e| e.t_ns)));
        e
    }
}

impl<I: Inbox<Completion>> Inbox<Completion> for Recorded<I> {
    fn take(&mut self) -> Option<Completion> {
        let c = self.inner.take();
        self.tap.put(ReleaseCall::Completion(c));
        c
    }
}

impl<I: Inbox<Step>> Inbox<Step> for Recorded<I> {
    fn take(&mut self) -> Option<Step> {
        let s = self.inner.take();
        self.tap.put(ReleaseCall::Step(s));
        s
    }
}

impl<I: Inbox<MeasuredPose>> Inbox<MeasuredPose> for Recorded<I> {
    fn take(&mut self) -> Option<MeasuredPose> {
        let m = self.inner.take();
        self.tap.put(ReleaseCall::Measured(m));
        m
    }
}

impl<P: ArmPort> ArmPort for Recorded<P> {
    fn send(&mut self, cmd: &ArmCommand) -> Result<(), ArmSendError> {
        let r = self.inner.send(cmd);
        self.tap.put(ReleaseCall::Send {
            cmd: *cmd,
            result: r,
        });
        r
    }
}

/// The release loop's clock, recorded.
pub struct RecordedClock<C> {
    inner: C,
    ready: Arc<AtomicBool>,
    tap: ReleaseTap,
}

impl<C> Clock for RecordedClock<C>
where
    C: Deref + Send + Sync,
    C::Target: Clock,
{
    fn now_ns(&self) -> u64 {
        let t_ns = self.inner.now_ns();
        self.tap.put(ReleaseCall::Now {
            t_ns,
            ready: self.ready.load(Ordering::Acquire),
        });
        t_ns
    }

    fn sleep_until(&self, deadline_ns: u64) {
        self.tap.put(ReleaseCall::Sleep(deadline_ns));
        self.inner.sleep_until(deadline_ns);
    }
}

/// What the platform's CAN link (or the simulated platform) showed the recording.
#[derive(Debug, Clone, Copy)]
pub enum PlatformItem {
    Setpoints {
        t_ns: u64,
        position: Actuators,
        targets: Option<[i32; 6]>,
    },
    Frame {
        t_ns: u64,
        frame: CanFrame,
        sent: bool,
    },
    Feedback {
        t_ns: u64,
        drive: usize,
        statusword: u16,
        position_counts: i32,
    },
    Fault {
        t_ns: u64,
        kind: FaultKind,
        node: Option<u8>,
        code: Option<u32>,
    },
    /// The simulated platform's safety state (the threaded runs sample the latch instead).
    Safety { t_ns: u64, trip: Option<Trip> },
}

counters! {
    /// What the platform taps dropped, per channel (shared by the link's two taps).
    PlatformDropCounts, PlatformDrops;
    setpoints,
    frames,
    feedback,
    faults,
}

/// A platform tap: the producer end of one SPSC ring (one per producing thread) that drops
/// and counts per channel when full; never blocks or allocates. Off: records nothing.
pub struct PlatformTap(Option<(HeapProd<PlatformItem>, Arc<PlatformDrops>)>);

/// A platform tap of `capacity` items counting into `drops`, and its consumer end.
pub(super) fn platform_tap(
    capacity: usize,
    drops: &Arc<PlatformDrops>,
) -> (PlatformTap, HeapCons<PlatformItem>) {
    let (prod, cons) = HeapRb::new(capacity.max(1)).split();
    (PlatformTap(Some((prod, Arc::clone(drops)))), cons)
}

impl PlatformTap {
    pub fn off() -> PlatformTap {
        PlatformTap(None)
    }

    pub fn is_on(&self) -> bool {
        self.0.is_some()
    }

    /// Puts `item` in the ring, or counts it dropped on its channel.
    pub fn put(&mut self, item: PlatformItem) {
        let Some((prod, drops)) = &mut self.0 else {
            return;
        };
        if prod.try_push(item).is_err() {
            let counter = match item {
                PlatformItem::Setpoints { .. } => &drops.setpoints,
                PlatformItem::Frame { .. } => &drops.frames,
                PlatformItem::Feedback { .. } => &drops.feedback,
                PlatformItem::Fault { .. } | PlatformItem::Safety { .. } => &drops.faults,
            };
            counter.incr();
        }
    }

    /// As a CAN link tap (`None` when off, so the link skips it).
    pub fn boxed(self) -> Option<Box<dyn LinkTap>> {
        self.is_on().then(|| Box::new(self) as Box<dyn LinkTap>)
    }
}

impl LinkTap for PlatformTap {
    fn setpoints(&mut self, t_ns: u64, setpoints: &Actuators, targets: Option<&[i32; 6]>) {
        self.put(PlatformItem::Setpoints {
            t_ns,
            position: *setpoints,
            targets: targets.copied(),
        });
    }

    fn frame(&mut self, t_ns: u64, frame: &CanFrame, sent: bool) {
        self.put(PlatformItem::Frame {
            t_ns,
            frame: *frame,
            sent,
        });
    }

    fn feedback(&mut self, t_ns: u64, drive: usize, statusword: u16, position_counts: i32) {
        self.put(PlatformItem::Feedback {
            t_ns,
            drive,
            statusword,
            position_counts,
        });
    }

    fn fault(&mut self, t_ns: u64, report: &FaultReport) {
        self.put(PlatformItem::Fault {
            t_ns,
            kind: report.kind,
            node: report.node,
            code: report.code,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc;
    use std::time::Duration;

    /// How long a producer may take to put its items before the test calls it blocked (a
    /// hang detector, not a speed bound: the puts take microseconds).
    const BLOCKED: Duration = Duration::from_secs(60);

    /// Runs `produce` on its own thread with nobody consuming, and fails if it does not
    /// return: a full tap must drop, not wait for the recorder.
    fn returns_without_a_consumer<R: Send + 'static>(
        produce: impl FnOnce() -> R + Send + 'static,
    ) -> R {
        let (done, finished) = mpsc::channel();
        std::thread::spawn(move || {
            let _ = done.send(produce());
        });
        finished
            .recv_timeout(BLOCKED)
            .expect("a full tap blocked its producer")
    }

    #[test]
    fn a_full_tap_keeps_the_first_items_and_counts_the_rest_dropped() {
        let (mut tap, mut out) = tap::<u32>(4);
        let tap = returns_without_a_consumer(move || {
            for i in 0..10 {
                tap.put(i);
            }
            tap
        });
        assert_eq!(out.dropped(), 6);
        let kept: Vec<u32> = std::iter::from_fn(|| out.pop()).collect();
        assert_eq!(kept, [0, 1, 2, 3]);
        // Room again: the next item is kept, and the count stays.
        let mut tap = tap;
        tap.put(10);
        assert_eq!(out.pop(), Some(10));
        assert_eq!(out.dropped(), 6);
    }

    #[test]
    fn a_full_release_ring_drops_and_counts_the_latest_calls_in_order() {
        let ring = ReleaseRing::new(3);
        let tap = ReleaseTap::of(&ring);
        returns_without_a_consumer(move || {
            for t_ns in 0..5 {
                tap.put(ReleaseCall::Sleep(t_ns));
            }
        });
        assert_eq!(ring.dropped(), 2);
        let kept: Vec<ReleaseCall> = std::iter::from_fn(|| ring.pop()).collect();
        assert_eq!(
            kept,
            [0, 1, 2].map(ReleaseCall::Sleep),
            "the calls kept are the first, in the order made"
        );
    }

    #[test]
    fn a_full_platform_tap_counts_each_dropped_item_on_its_own_channel() {
        let drops = Arc::new(PlatformDrops::default());
        let (mut tap, mut out) = platform_tap(2, &drops);
        let setpoints = PlatformItem::Setpoints {
            t_ns: 0,
            position: [0.0; 6],
            targets: None,
        };
        let feedback = PlatformItem::Feedback {
            t_ns: 0,
            drive: 1,
            statusword: 0x0237,
            position_counts: 0,
        };
        let fault = PlatformItem::Fault {
            t_ns: 0,
            kind: FaultKind::Emcy,
            node: Some(1),
            code: None,
        };
        let mut tap = returns_without_a_consumer(move || {
            tap.put(setpoints); // kept
            tap.put(setpoints); // kept: the ring is full from here
            tap.put(setpoints);
            tap.put(feedback);
            tap.put(feedback);
            tap.put(fault);
            tap
        });
        let counts = drops.snapshot();
        assert_eq!(
            (
                counts.setpoints,
                counts.frames,
                counts.feedback,
                counts.faults
            ),
            (1, 0, 2, 1)
        );
        assert!(out.try_pop().is_some() && out.try_pop().is_some());
        assert!(out.try_pop().is_none());
        tap.put(fault);
        assert!(
            out.try_pop().is_some(),
            "room again after the recorder read"
        );
        assert_eq!(drops.snapshot().faults, 1);
    }
}
