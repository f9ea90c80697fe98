//! A running CAN link for the platform loop: opens the configured backend, boots the drives
//! (canopen-csp), starts the monitor thread and the candump writer, and hands the RT loop a
//! [`CanSink`] that encodes and queues each cycle's frames without blocking.
//!
//! This is the shell between `can` and the RT loop (`crate::rt::sink`) and the safety
//! latch (`crate::safety`): every fault the monitor sees, a receive failure (an slcan peer
//! that closed, a reader or writer that failed) and a panic of the monitor thread raise the
//! latch, so supervision never ends silently. Everything else in `can` stays free of the
//! rest of the crate.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use thiserror::Error;

use super::bus::{self, BusEvent, BusStatsSnapshot, CanRx, CanTx, OpenError, TxError};
use super::candump::{CandumpWriter, TappedTx};
use super::config::{CanConfig, DriveLimits, ProfileKind, SimDrivesConfig};
use super::cycle::{CycleEncoder, CycleFrames, send_cycle};
use super::frame::CanFrame;
use super::master::{self, BootError, CspCycle, FaultFlag, FaultReport, Monitor};
use super::raw::RawEncoder;
use crate::counters::Counter;
use crate::kinematics::Actuators;
use crate::rt::clock::{NS_PER_S, SharedClock, epoch_offset_ns};
use crate::rt::sink::{
    DriveFeedback, FeedbackReader, FeedbackWriter, SetpointSink, SinkError, drive_feedback,
};
use crate::safety::{Latch, Source};

/// How long the monitor thread may go without a heartbeat before the supervisor raises
/// the latch (it wakes every [`MONITOR_POLL`]).
const MONITOR_HEARTBEAT_TIMEOUT_NS: u64 = NS_PER_S;

/// Entries each candump tap can hold before it drops (about 2 s of 1 kHz traffic).
const CANDUMP_TAP_CAPACITY: usize = 16_384;
/// How long the monitor waits for a frame before polling heartbeat deadlines.
const MONITOR_POLL: Duration = Duration::from_millis(2);

#[derive(Debug, Error)]
pub enum LinkError {
    #[error(transparent)]
    Open(#[from] OpenError),
    #[error("CANopen boot failed: {0}")]
    Boot(#[from] BootError),
    #[error("candump log {path}: {source}")]
    Candump {
        path: String,
        source: std::io::Error,
    },
    #[error("CAN monitor thread could not start: {0}")]
    Thread(std::io::Error),
}

enum Encoder {
    Csp(CspCycle),
    Raw(RawEncoder),
}

/// What the link shows a recording (`crate::record` implements it on its lock-free rings):
/// called on the RT thread (each cycle's setpoints, each frame queued) and on the monitor
/// thread (each frame received, each drive report, each fault), so every call returns at
/// once and never allocates, locks or blocks; a full ring drops and counts.
pub trait LinkTap: Send {
    /// The cycle's setpoints (actuator units) at the cycle's deadline, and the drive
    /// targets its RPDOs carry (counts; `None` for the raw profile).
    fn setpoints(&mut self, t_ns: u64, setpoints: &Actuators, targets: Option<&[i32; 6]>);
    /// A frame queued for sending (`sent`) or received, at `t_ns`.
    fn frame(&mut self, t_ns: u64, frame: &CanFrame, sent: bool);
    /// Drive `drive`'s TPDO1 as the monitor decoded it.
    fn feedback(&mut self, t_ns: u64, drive: usize, statusword: u16, position_counts: i32);
    /// A fault the monitor raised.
    fn fault(&mut self, t_ns: u64, report: &FaultReport);
}

/// The link's taps: the RT thread's (setpoints, frames sent) and the monitor thread's
/// (frames received, drive feedback, faults). `None`: not recording.
#[derive(Default)]
pub struct LinkTaps {
    pub sink: Option<Box<dyn LinkTap>>,
    pub monitor: Option<Box<dyn LinkTap>>,
}

/// Hands `tap` each drive report `monitor` took since the report times `last`, and moves
/// `last` on; true when any drive reported.
pub fn tap_feedback<T: LinkTap + ?Sized>(
    monitor: &Monitor,
    last: &mut [u64; 6],
    tap: Option<&mut T>,
) -> bool {
    if monitor.feedback_ns == *last {
        return false;
    }
    if let Some(tap) = tap {
        for (i, (&at, seen)) in monitor.feedback_ns.iter().zip(last.iter()).enumerate() {
            if at != *seen
                && let Some((statusword, position)) = monitor.feedback[i]
            {
                tap.feedback(at, i, statusword, position);
            }
        }
    }
    *last = monitor.feedback_ns;
    true
}

/// A transmit half whose accepted frames also go to a tap (for one cycle's sends).
struct TappedSend<'a> {
    inner: &'a mut dyn CanTx,
    tap: &'a mut dyn LinkTap,
    clock: &'a SharedClock,
}

impl CanTx for TappedSend<'_> {
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), TxError> {
        self.inner.try_send(frame)?;
        self.tap.frame(self.clock.now_ns(), frame, true);
        Ok(())
    }
}

/// Consecutive cycles with a saturated setpoint that raise the safety latch: the drives
/// are no longer told where the platform should be.
pub const SATURATION_FAULT_CYCLES: u32 = 10;

/// The RT loop's end of the link: encode, then queue every frame non-blockingly.
pub struct CanSink {
    tx: Box<dyn CanTx>,
    encoder: Encoder,
    frames: CycleFrames,
    /// Setpoints clamped to the counts' range so far, published for the summary.
    saturated: Arc<Counter>,
    saturated_cycles: u32,
    latch: Arc<Latch>,
    /// `--record`: the setpoints and every frame queued, stamped on `clock`.
    tap: Option<Box<dyn LinkTap>>,
    clock: SharedClock,
}

impl CanSink {
    /// Publishes the encoder's saturation count; a run of saturated cycles is a fault.
    fn note_saturation(&mut self, total: u64) {
        if total > self.saturated.get() {
            self.saturated_cycles += 1;
            if self.saturated_cycles >= SATURATION_FAULT_CYCLES {
                self.latch.raise(
                    Source::RtLoop,
                    "setpoints saturate the drive counts persistently (scale or range)",
                );
            }
        } else {
            self.saturated_cycles = 0;
        }
        self.saturated.set(total);
    }
}

impl SetpointSink for CanSink {
    fn write(&mut self, t_ns: u64, setpoints: &Actuators) -> Result<(), SinkError> {
        // The controller never hands over a non-finite setpoint; if one came, nothing is sent.
        let rejected = |_| SinkError::Rejected;
        let mut tapped;
        let tx: &mut dyn CanTx = match self.tap.as_deref_mut() {
            Some(tap) => {
                tapped = TappedSend {
                    inner: self.tx.as_mut(),
                    tap,
                    clock: &self.clock,
                };
                &mut tapped
            }
            None => self.tx.as_mut(),
        };
        let (outcome, total, targets) = match &mut self.encoder {
            Encoder::Csp(c) => {
                c.encode_cycle(setpoints, &mut self.frames)
                    .map_err(rejected)?;
                (c.send(tx, &self.frames), c.saturated, Some(c.targets()))
            }
            Encoder::Raw(r) => {
                r.encode_cycle(setpoints, &mut self.frames)
                    .map_err(rejected)?;
                (send_cycle(tx, &self.frames), r.saturated, None)
            }
        };
        if let Some(tap) = self.tap.as_deref_mut() {
            tap.setpoints(t_ns, setpoints, targets.as_ref());
        }
        self.note_saturation(total);
        match outcome.first_error {
            None => Ok(()),
            Some(TxError::BusOff) => Err(SinkError::BusOff),
            Some(_) => Err(SinkError::QueueFull),
        }
    }

    fn quick_stop(&mut self) {
        // The raw profile has no controlword: its setpoints are held (see SetpointSink).
        if let Encoder::Csp(c) = &mut self.encoder {
            c.quick_stop();
        }
    }
}

/// The off-RT side of a running link; [`CanLink::finish`] stops it and reports.
pub struct CanLink {
    pub name: String,
    pub fault: Arc<FaultFlag>,
    /// The drives' actual positions at boot in actuator units (canopen-csp; the raw
    /// profile reads nothing back).
    pub actual: Option<Actuators>,
    /// Drives found in Fault at boot and reset because clearing was allowed: (node,
    /// 0x603F error code).
    pub cleared_faults: Vec<(u8, u16)>,
    /// The drives' actual positions as their TPDOs arrive, published lock-free by the
    /// monitor thread (canopen-csp; the raw profile reads nothing back).
    pub feedback: Option<FeedbackReader>,
    stats: Arc<bus::BusStats>,
    saturated: Arc<Counter>,
    stop: Arc<AtomicBool>,
    monitor: Option<JoinHandle<Vec<String>>>,
    candump: Option<CandumpWriter>,
}

/// What the link saw, for the end-of-run summary.
#[derive(Debug, Clone)]
pub struct LinkReport {
    pub stats: BusStatsSnapshot,
    /// Setpoints clamped to the drive counts' range (i32 for canopen-csp, i16 for raw).
    pub saturated: u64,
    /// One line per fault the monitor raised (node, code, meaning).
    pub faults: Vec<String>,
    /// candump lines written and entries dropped, when logging.
    pub candump: Option<(u64, u64)>,
}

impl CanLink {
    /// Opens `cfg`'s backend (`drives`: the simulated drives of the sim backend), boots the drives for a `cycle_ns` loop (writing `limits` to
    /// them, canopen-csp) and starts the monitor. `on_fault` runs on the monitor thread for
    /// each fault (once per fault), after the fault raised `latch`. `taps` see the cyclic
    /// traffic from the end of boot on (`--record`).
    pub fn start(
        cfg: &CanConfig,
        drives: &SimDrivesConfig,
        cycle_ns: u64,
        limits: &DriveLimits,
        latch: Arc<Latch>,
        taps: LinkTaps,
        on_fault: impl Fn(&FaultReport) + Send + 'static,
    ) -> Result<(CanSink, CanLink), LinkError> {
        let clock = bus::monotonic_clock();
        let opened = bus::open(cfg, drives, clock.clone())?;
        let (mut tx, mut rx) = (opened.tx, opened.rx);
        let booted = match cfg.profile {
            ProfileKind::CanopenCsp => Some(master::boot(
                &cfg.canopen_csp,
                cycle_ns,
                limits,
                tx.as_mut(),
                rx.as_mut(),
                &clock,
            )?),
            ProfileKind::Raw => None,
        };
        let (candump, mut candump_taps) = match &cfg.candump_log {
            Some(path) => {
                let (w, t) = CandumpWriter::spawn(
                    path,
                    &opened.name,
                    2,
                    CANDUMP_TAP_CAPACITY,
                    epoch_offset_ns(),
                )
                .map_err(|source| LinkError::Candump {
                    path: path.display().to_string(),
                    source,
                })?;
                (Some(w), t)
            }
            None => (None, Vec::new()),
        };
        let rx_taps = RxTaps {
            candump: candump_taps.pop(),
            record: taps.monitor,
        };
        if let Some(tap) = candump_taps.pop() {
            tx = Box::new(TappedTx {
                inner: tx,
                tap,
                clock: clock.clone(),
            });
        }
        let fault = Arc::new(FaultFlag::default());
        let encoder = match &booted {
            Some(b) => Encoder::Csp(CspCycle::new(&cfg.canopen_csp, cycle_ns, b, fault.clone())),
            None => Encoder::Raw(RawEncoder::new(&cfg.raw)),
        };
        let actual = match (&encoder, &booted) {
            (Encoder::Csp(c), Some(b)) => {
                Some(std::array::from_fn(|i| c.to_units(i, b.actual_counts[i])))
            }
            _ => None,
        };
        let cleared_faults = booted.as_ref().map_or_else(Vec::new, |b| {
            cfg.canopen_csp
                .node_ids
                .iter()
                .zip(b.cleared_faults)
                .filter_map(|(&n, c)| Some((n, c?)))
                .collect()
        });
        let monitor = booted.map(|_| Monitor::new(&cfg.canopen_csp, fault.clone(), clock.now_ns()));
        let (monitor, feedback) = match monitor.map(Monitored::new) {
            Some((m, reader)) => (Some(m), Some(reader)),
            None => (None, None),
        };
        let stop = Arc::new(AtomicBool::new(false));
        let sink_latch = latch.clone();
        let sink_clock = clock.clone();
        let handle = {
            let stop = stop.clone();
            let watched = Watched {
                fault: fault.clone(),
                max_tx_fail_cycles: cfg.canopen_csp.max_tx_fail_cycles,
            };
            std::thread::Builder::new()
                .name("can-monitor".into())
                .spawn(move || {
                    let hb = latch.heartbeat(
                        Source::CanMonitor,
                        MONITOR_HEARTBEAT_TIMEOUT_NS,
                        clock.now_ns(),
                    );
                    let lines = crate::safety::guard(&latch, Source::CanMonitor, || {
                        watch(
                            rx,
                            rx_taps,
                            monitor,
                            watched,
                            Supervision {
                                stop: &stop,
                                latch: &latch,
                                heartbeat: hb.as_ref(),
                            },
                            &clock,
                            on_fault,
                        )
                    })
                    .unwrap_or_else(|| {
                        vec![
                            "CAN fault: the CAN monitor thread panicked; quick stop to every drive"
                                .into(),
                        ]
                    });
                    if let Some(h) = hb {
                        h.retire();
                    }
                    lines
                })
                .map_err(LinkError::Thread)?
        };
        let saturated = Arc::new(Counter::new());
        let sink = CanSink {
            tx,
            encoder,
            frames: CycleFrames::default(),
            saturated: saturated.clone(),
            saturated_cycles: 0,
            latch: sink_latch,
            tap: taps.sink,
            clock: sink_clock,
        };
        Ok((
            sink,
            CanLink {
                name: opened.name,
                fault,
                actual,
                cleared_faults,
                feedback,
                stats: opened.stats,
                saturated,
                stop,
                monitor: Some(handle),
                candump,
            },
        ))
    }

    /// Stops the monitor and the candump writer (the sink must be dropped first, so that
    /// every frame it queued is in the log) and reports.
    pub fn finish(mut self) -> LinkReport {
        self.stop.store(true, Ordering::Release);
        let faults = self.monitor.take().map_or_else(Vec::new, |h| {
            h.join()
                .unwrap_or_else(|_| vec!["CAN monitor thread panicked".to_string()])
        });
        let candump = self.candump.take().map(|w| {
            let dropped = w.dropped();
            (w.finish().unwrap_or(0), dropped)
        });
        LinkReport {
            stats: self.stats.snapshot(),
            saturated: self.saturated.get(),
            faults,
            candump,
        }
    }
}

/// The fault flag as the RT send path raises it (`CspCycle::send`), for the monitor.
struct Watched {
    fault: Arc<FaultFlag>,
    max_tx_fail_cycles: u32,
}

impl Watched {
    /// The report for a fault the RT side latched (the monitor reports its own).
    fn rt_fault(&self) -> Option<FaultReport> {
        master::send_fault_report(self.fault.get()?, self.max_tx_fail_cycles)
    }
}

/// The monitor, and its drive feedback published whenever a TPDO1 moved it.
struct Monitored {
    monitor: Monitor,
    writer: FeedbackWriter,
    /// The report times last published.
    last: [u64; 6],
}

impl Monitored {
    fn new(monitor: Monitor) -> (Monitored, FeedbackReader) {
        let (writer, reader) = drive_feedback();
        let m = Monitored {
            monitor,
            writer,
            last: [0; 6],
        };
        (m, reader)
    }

    /// The monitor's verdict on `ev`; a new position is published (and tapped).
    fn on_event<T: LinkTap + ?Sized>(
        &mut self,
        ev: &BusEvent,
        tap: Option<&mut T>,
    ) -> Option<FaultReport> {
        let report = self.monitor.on_event(ev);
        let m = &self.monitor;
        if tap_feedback(m, &mut self.last, tap) {
            self.writer.write(&DriveFeedback {
                counts: m.feedback.map(|f| f.map_or(0, |(_, position)| position)),
                at_ns: m.feedback_ns,
            });
        }
        report
    }
}

/// Where the monitor thread copies what it receives: the candump log, the recording.
struct RxTaps {
    candump: Option<super::candump::CandumpTap>,
    record: Option<Box<dyn LinkTap>>,
}

/// What the monitor thread reports to: its stop request, the latch and its heartbeat.
struct Supervision<'a> {
    stop: &'a AtomicBool,
    latch: &'a Latch,
    heartbeat: Option<&'a crate::safety::Heartbeat<'a>>,
}

/// The monitor thread: receives every frame (which also drives the sim bus), logs it,
/// and watches heartbeats, EMCY and statuswords, and the faults the RT send path
/// latches (a persistently full transmit queue, bus-off), so that every fault stops the
/// platform loop through the latch and `on_fault`. Each drive position a TPDO reports is
/// published (`Monitored`). A receive failure (backend closed, an
/// slcan peer gone, its reader or writer failing) is a fault too, and ends the watch.
fn watch(
    mut rx: Box<dyn CanRx>,
    mut taps: RxTaps,
    mut monitor: Option<Monitored>,
    watched: Watched,
    sup: Supervision<'_>,
    clock: &SharedClock,
    on_fault: impl Fn(&FaultReport),
) -> Vec<String> {
    let mut lines = Vec::new();
    let reported = std::cell::Cell::new(false);
    let mut report = |r: Option<FaultReport>, taps: &mut RxTaps| {
        if let Some(r) = r {
            reported.set(true);
            sup.latch.raise(Source::CanMonitor, r.kind.reason());
            if let Some(tap) = taps.record.as_deref_mut() {
                tap.fault(clock.now_ns(), &r);
            }
            on_fault(&r);
            lines.push(r.line);
        }
    };
    while !sup.stop.load(Ordering::Acquire) {
        if let Some(hb) = sup.heartbeat {
            hb.beat(clock.now_ns());
        }
        match rx.recv(MONITOR_POLL) {
            Ok(Some(event)) => {
                if let BusEvent::Frame { t_ns, frame } = &event {
                    if let Some(tap) = taps.candump.as_mut() {
                        tap.record(*t_ns, frame);
                    }
                    if let Some(tap) = taps.record.as_deref_mut() {
                        tap.frame(*t_ns, frame, false);
                    }
                }
                let verdict = monitor
                    .as_mut()
                    .and_then(|m| m.on_event(&event, taps.record.as_deref_mut()));
                report(verdict, &mut taps);
            }
            Ok(None) => {}
            Err(e) => {
                watched.fault.raise(master::FaultKind::RxFailed);
                reported.set(true);
                report(
                    Some(FaultReport {
                        kind: master::FaultKind::RxFailed,
                        node: None,
                        code: None,
                        line: format!("CAN fault: {e}; quick stop to every drive"),
                    }),
                    &mut taps,
                );
                break;
            }
        }
        report(
            monitor
                .as_mut()
                .and_then(|m| m.monitor.poll(clock.now_ns())),
            &mut taps,
        );
        if !reported.get() && watched.fault.is_set() {
            // the flag is latched, so nothing else can report: this runs once
            reported.set(true);
            report(watched.rt_fault(), &mut taps);
        }
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::bus::RxError;
    use crate::can::config::CspConfig;

    /// A backend whose receive side fails at once, as an slcan reader does when its peer
    /// closes.
    struct Closed;

    impl CanRx for Closed {
        fn recv(&mut self, _: Duration) -> Result<Option<BusEvent>, RxError> {
            Err(RxError::Closed {
                backend: "slcan:/dev/pts/9".into(),
                reason: "end of file (peer closed)".into(),
            })
        }
    }

    #[test]
    fn a_receive_error_raises_the_latch() {
        let cfg = CspConfig::default();
        let fault = Arc::new(FaultFlag::default());
        let latch = Latch::new();
        let stop = AtomicBool::new(false);
        let seen = std::cell::RefCell::new(Vec::new());
        let lines = watch(
            Box::new(Closed),
            RxTaps {
                candump: None,
                record: None,
            },
            Some(Monitored::new(Monitor::new(&cfg, fault.clone(), 0)).0),
            Watched {
                fault: fault.clone(),
                max_tx_fail_cycles: 3,
            },
            Supervision {
                stop: &stop,
                latch: &latch,
                heartbeat: None,
            },
            &bus::monotonic_clock(),
            |r: &FaultReport| seen.borrow_mut().push(r.kind),
        );
        let want = "CAN fault: CAN backend slcan:/dev/pts/9: receive side closed: end of file (peer closed); quick stop to every drive";
        assert_eq!(
            lines,
            vec![want.to_string()],
            "the watch ends with one fault line"
        );
        assert_eq!(*seen.borrow(), vec![master::FaultKind::RxFailed]);
        assert_eq!(fault.get(), Some(master::FaultKind::RxFailed));
        let trip = latch.state().expect("latched");
        assert_eq!(trip.source, Source::CanMonitor);
        assert_eq!(
            trip.reason,
            "CAN receive failed (backend closed or I/O error)"
        );
        assert!(!trip.source.drives_healthy(), "quick stop");
    }
}
