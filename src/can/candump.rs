//! candump log format (`(1436509052.249713) can0 181#1122334455667788`, `123#R` or
//! `123#R4` for remote frames), as written by `candump -L` and read by can-utils and
//! python-can's `LogReader`. `format_line` and `parse_line` are pure; the writer runs
//! on its own thread and is fed through lock-free SPSC taps (one per producing thread),
//! so the RT transmit path only pushes; a full tap drops the entry and counts it.

use crate::can::bus::{CanTx, TxError};
use crate::can::frame::CanFrame;
use crate::counters::Counter;
use crate::rt::clock::{NS_PER_S, SharedClock};
use ringbuf::traits::{Consumer, Observer, Producer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;
use thiserror::Error;

/// Appends one candump line (with `\n`) for `frame` at `epoch_ns` to `out`.
pub fn format_line(out: &mut String, epoch_ns: u64, iface: &str, f: &CanFrame) {
    let (s, us) = (epoch_ns / NS_PER_S, (epoch_ns % NS_PER_S) / 1000);
    let _ = if f.extended() {
        write!(out, "({s}.{us:06}) {iface} {:08X}#", f.raw_id())
    } else {
        write!(out, "({s}.{us:06}) {iface} {:03X}#", f.raw_id())
    };
    if f.rtr() {
        out.push('R');
        if !f.is_empty() {
            let _ = write!(out, "{}", f.len());
        }
    } else {
        for b in f.bytes() {
            let _ = write!(out, "{b:02X}");
        }
    }
    out.push('\n');
}

/// A candump line that could not be read.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("candump line {line_no}: {reason}: {text:?}")]
pub struct CandumpError {
    pub line_no: usize,
    pub reason: &'static str,
    pub text: String,
}

/// One parsed log entry.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Entry {
    pub epoch_ns: u64,
    pub iface: String,
    pub frame: CanFrame,
}

/// Parses one candump line (`line_no` is 1-based, for the error).
pub fn parse_line(line: &str, line_no: usize) -> Result<Entry, CandumpError> {
    let bad = |reason| CandumpError {
        line_no,
        reason,
        text: line.to_string(),
    };
    let mut parts = line.split_whitespace();
    let (Some(ts), Some(iface), Some(body), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(bad("expected `(timestamp) iface id#data`"));
    };
    let ts = ts
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| bad("timestamp not in parentheses"))?;
    let (sec, frac) = ts
        .split_once('.')
        .ok_or_else(|| bad("timestamp has no fraction"))?;
    let sec: u64 = sec
        .parse()
        .map_err(|_| bad("timestamp seconds are not a number"))?;
    if frac.is_empty() || frac.len() > 9 || !frac.bytes().all(|c| c.is_ascii_digit()) {
        return Err(bad("timestamp fraction is not 1..9 digits"));
    }
    let frac_ns: u64 = format!("{frac:0<9}")
        .parse()
        .map_err(|_| bad("timestamp fraction"))?;
    let (id, data) = body
        .split_once('#')
        .ok_or_else(|| bad("no # between id and data"))?;
    if id.len() != 3 && id.len() != 8 {
        return Err(bad("id must have 3 (standard) or 8 (extended) hex digits"));
    }
    let ext = id.len() == 8;
    let raw = u32::from_str_radix(id, 16).map_err(|_| bad("id is not hex"))?;
    let frame = if let Some(dlc) = data.strip_prefix('R').or_else(|| data.strip_prefix('r')) {
        let dlc = if dlc.is_empty() {
            0
        } else {
            dlc.parse()
                .map_err(|_| bad("remote length is not a digit"))?
        };
        CanFrame::remote_frame(raw, ext, dlc)
    } else {
        if !data.is_ascii() || data.len() % 2 != 0 || data.len() > 16 {
            return Err(bad("data must be 0..8 hex byte pairs"));
        }
        let mut d = [0u8; 8];
        for (i, b) in d.iter_mut().take(data.len() / 2).enumerate() {
            *b = u8::from_str_radix(&data[2 * i..2 * i + 2], 16)
                .map_err(|_| bad("data is not hex"))?;
        }
        CanFrame::data_frame(raw, ext, &d[..data.len() / 2])
    }
    .map_err(|_| bad("id or length out of range"))?;
    let epoch_ns = sec
        .checked_mul(NS_PER_S)
        .and_then(|s| s.checked_add(frac_ns))
        .ok_or_else(|| bad("timestamp out of range"))?;
    Ok(Entry {
        epoch_ns,
        iface: iface.to_string(),
        frame,
    })
}

/// Producer side of the log, owned by one thread. `record` never blocks or allocates.
pub struct CandumpTap {
    prod: HeapProd<(u64, CanFrame)>,
    dropped: Arc<Counter>,
}

impl CandumpTap {
    /// Queues `frame` seen at monotonic `t_ns`; a full tap counts a drop.
    pub fn record(&mut self, t_ns: u64, frame: &CanFrame) {
        if self.prod.try_push((t_ns, *frame)).is_err() {
            self.dropped.incr();
        }
    }
}

/// Wraps a transmit half so every frame it queues is also logged.
pub struct TappedTx<T: CanTx> {
    pub inner: T,
    pub tap: CandumpTap,
    pub clock: SharedClock,
}

impl<T: CanTx> CanTx for TappedTx<T> {
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), TxError> {
        self.inner.try_send(frame)?;
        self.tap.record(self.clock.now_ns(), frame);
        Ok(())
    }
}

/// The writer thread's handle.
pub struct CandumpWriter {
    stop: Arc<AtomicBool>,
    dropped: Arc<Counter>,
    handle: Option<JoinHandle<std::io::Result<u64>>>,
}

impl CandumpWriter {
    /// Creates `path` and starts the writer with `taps` producers of `capacity` entries.
    /// `epoch_offset_ns` converts the monotonic times to wall-clock (realtime − monotonic).
    pub fn spawn(
        path: &Path,
        iface: &str,
        taps: usize,
        capacity: usize,
        epoch_offset_ns: u64,
    ) -> std::io::Result<(Self, Vec<CandumpTap>)> {
        let file = std::fs::File::create(path)?;
        let dropped = Arc::new(Counter::new());
        let stop = Arc::new(AtomicBool::new(false));
        let mut producers = Vec::new();
        let mut consumers: Vec<HeapCons<(u64, CanFrame)>> = Vec::new();
        for _ in 0..taps {
            let (p, c) = HeapRb::new(capacity.max(1)).split();
            producers.push(CandumpTap {
                prod: p,
                dropped: dropped.clone(),
            });
            consumers.push(c);
        }
        let iface = iface.to_string();
        let st = stop.clone();
        let handle = std::thread::Builder::new()
            .name("candump".into())
            .spawn(move || {
                let mut w = std::io::BufWriter::new(file);
                let (mut batch, mut text, mut lines) = (Vec::new(), String::new(), 0u64);
                loop {
                    let stopping = st.load(Ordering::Acquire);
                    batch.clear();
                    for c in &mut consumers {
                        batch.extend(c.pop_iter());
                    }
                    batch.sort_by_key(|e| e.0);
                    text.clear();
                    for (t, f) in &batch {
                        format_line(&mut text, t.saturating_add(epoch_offset_ns), &iface, f);
                    }
                    w.write_all(text.as_bytes())?;
                    lines += batch.len() as u64;
                    let all_gone = consumers.iter().all(|c| !c.write_is_held() && c.is_empty());
                    if batch.is_empty() {
                        w.flush()?;
                        if stopping || all_gone {
                            return Ok(lines);
                        }
                        std::thread::sleep(Duration::from_millis(2));
                    }
                }
            })?;
        Ok((
            Self {
                stop,
                dropped,
                handle: Some(handle),
            },
            producers,
        ))
    }

    /// Entries dropped because a tap was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.get()
    }

    /// Drains what is queued, flushes and returns the number of lines written.
    pub fn finish(mut self) -> std::io::Result<u64> {
        self.stop.store(true, Ordering::Release);
        match self.handle.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(std::io::Error::other("candump writer thread panicked")),
            None => Ok(0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(ns: u64, f: &CanFrame) -> String {
        let mut s = String::new();
        format_line(&mut s, ns, "can0", f);
        s
    }

    #[test]
    fn formats_like_candump_l() {
        let f = CanFrame::data_frame(
            0x181,
            false,
            &[0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88],
        )
        .unwrap();
        assert_eq!(
            line(1_436_509_052_249_713_000, &f),
            "(1436509052.249713) can0 181#1122334455667788\n"
        );
        assert_eq!(
            line(
                5_000_001_000,
                &CanFrame::remote_frame(0x123, false, 0).unwrap()
            ),
            "(5.000001) can0 123#R\n"
        );
        assert_eq!(
            line(0, &CanFrame::remote_frame(0x1ABCDEF, true, 4).unwrap()),
            "(0.000000) can0 01ABCDEF#R4\n"
        );
        assert_eq!(
            line(0, &CanFrame::data_frame(0x80, false, &[]).unwrap()),
            "(0.000000) can0 080#\n"
        );
    }

    #[test]
    fn parses_what_it_formats_and_reports_bad_lines() {
        for f in [
            CanFrame::data_frame(0x7FF, false, &[1, 2, 3]).unwrap(),
            CanFrame::data_frame(0x1FFF_FFFF, true, &[0xFF; 8]).unwrap(),
            CanFrame::remote_frame(0x701, false, 1).unwrap(),
            CanFrame::data_frame(0x80, false, &[]).unwrap(),
        ] {
            let l = line(1_700_000_000_123_456_000, &f);
            let e = parse_line(l.trim_end(), 1).unwrap();
            assert_eq!(
                (e.epoch_ns, e.iface.as_str(), e.frame),
                (1_700_000_000_123_456_000, "can0", f)
            );
        }
        for (bad, reason) in [
            ("1.0 can0 123#", "timestamp not in parentheses"),
            ("(1.0) can0", "expected `(timestamp) iface id#data`"),
            (
                "(1.0) can0 12#00",
                "id must have 3 (standard) or 8 (extended) hex digits",
            ),
            ("(1.0) can0 123#0", "data must be 0..8 hex byte pairs"),
            // Even in bytes, but not pairs of characters: refused, not sliced mid-character.
            ("(1.0) can0 123#0é0", "data must be 0..8 hex byte pairs"),
            ("(1.0) can0 1é#00", "id is not hex"),
            ("(1.0) can0 123#ZZ", "data is not hex"),
            ("(1.0) can0 800#", "id or length out of range"),
            ("(x.0) can0 123#", "timestamp seconds are not a number"),
            ("(1.0) can0 123#R9", "id or length out of range"),
        ] {
            let e = parse_line(bad, 7).unwrap_err();
            assert_eq!((e.line_no, e.reason), (7, reason), "{bad}");
        }
    }

    #[test]
    fn writer_thread_logs_every_tap_and_counts_drops() {
        let dir = std::env::temp_dir().join(format!("intersync-candump-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.log");
        let (w, mut taps) = CandumpWriter::spawn(&path, "can0", 2, 4, NS_PER_S).unwrap();
        let mut b = taps.pop().unwrap();
        let mut a = taps.pop().unwrap();
        a.record(2_000, &CanFrame::data_frame(0x2, false, &[2]).unwrap());
        b.record(1_000, &CanFrame::data_frame(0x1, false, &[1]).unwrap());
        for _ in 0..10 {
            b.record(3_000, &CanFrame::EMPTY);
        }
        drop((a, b));
        let dropped = w.dropped();
        let n = w.finish().unwrap();
        assert_eq!(
            n + dropped,
            12,
            "every record is either logged or counted as dropped"
        );
        let text = std::fs::read_to_string(&path).unwrap();
        let entries: Vec<_> = text
            .lines()
            .enumerate()
            .map(|(i, l)| parse_line(l, i + 1).unwrap())
            .collect();
        assert_eq!(entries.len() as u64, n);
        assert!(text.contains("(1.000001) can0 001#01\n"), "{text}");
        assert!(text.contains("(1.000002) can0 002#02\n"), "{text}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
