//! slcan (Lawicel ASCII) backend for USB-serial CAN adapters and ptys. The codec is
//! pure: `encode_line` writes `t`/`T`/`r`/`R` lines into a stack buffer, `LineParser`
//! turns bytes from the adapter into frames, CR/BEL acknowledgements and ignored
//! lines (`z`, `Z`, host commands a peer may send such as `C`, `S8`, `O`), and reports
//! malformed lines with their text. The shell opens the device in raw termios mode,
//! sets the bitrate (`S0`..`S8`) and opens the channel (`O`); a writer thread drains a
//! lock-free SPSC ring (ringbuf) that the RT thread pushes into, and a reader thread
//! parses incoming lines for the monitor. The RT side never touches the fd.

use crate::can::bus::{Bus, BusEvent, BusStats, CanRx, CanTx, OpenError, RxError, TxError};
use crate::can::config::SLCAN_BITRATES;
use crate::can::frame::CanFrame;
use crate::rt::clock::SharedClock;
use nix::sys::termios;
use ringbuf::traits::{Consumer, Observer, Producer, Split};
use ringbuf::{HeapCons, HeapProd, HeapRb};
use std::os::fd::{AsFd, AsRawFd, OwnedFd};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::time::Duration;
use thiserror::Error;

/// Longest line the codec produces: `T` + 8 id + 1 dlc + 16 data + CR.
pub const MAX_LINE: usize = 27;
/// Longest line accepted from the adapter (frame + 4-digit timestamp, with margin).
const MAX_IN_LINE: usize = 40;
/// Frames the RT side may queue ahead of the writer thread.
pub const TX_RING: usize = 1024;
const RX_QUEUE: usize = 8192;

const HEX: &[u8; 16] = b"0123456789ABCDEF";

/// The `Sn` digit for a bitrate.
pub fn bitrate_code(bps: u32) -> Option<u8> {
    SLCAN_BITRATES
        .iter()
        .position(|&b| b == bps)
        .map(|i| i as u8)
}

/// Encodes one frame as an slcan line (CR-terminated) into `buf`; returns its length.
pub fn encode_line(f: &CanFrame, buf: &mut [u8; MAX_LINE]) -> usize {
    let (kind, digits) = match (f.extended(), f.rtr()) {
        (false, false) => (b't', 3),
        (true, false) => (b'T', 8),
        (false, true) => (b'r', 3),
        (true, true) => (b'R', 8),
    };
    buf[0] = kind;
    let id = f.raw_id();
    for i in 0..digits {
        buf[1 + i] = HEX[((id >> (4 * (digits - 1 - i))) & 0xF) as usize];
    }
    let mut n = 1 + digits;
    buf[n] = b'0' + f.len() as u8;
    n += 1;
    for &b in f.bytes() {
        buf[n] = HEX[(b >> 4) as usize];
        buf[n + 1] = HEX[(b & 0xF) as usize];
        n += 2;
    }
    buf[n] = b'\r';
    n + 1
}

/// One complete item from the adapter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Line {
    CanFrame(CanFrame),
    /// CR: the last command succeeded.
    Ack,
    /// BEL: the last command failed.
    Nack,
    /// A line this host does not act on (`z`/`Z` transmit acks, version, status and
    /// host commands echoed or sent by a peer).
    Ignored,
}

/// A line from the adapter that could not be understood.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SlcanError {
    #[error("slcan line {line:?}: {reason}")]
    BadLine { line: String, reason: &'static str },
    #[error("slcan line longer than {MAX_IN_LINE} bytes, discarded")]
    TooLong,
}

fn hex_val(c: u8) -> Option<u32> {
    (c as char).to_digit(16)
}

fn hex_field(s: &[u8]) -> Option<u32> {
    s.iter()
        .try_fold(0u32, |acc, &c| Some(acc << 4 | hex_val(c)?))
}

/// Parses one line (without its terminator).
pub fn parse_line(line: &[u8]) -> Result<Line, SlcanError> {
    let bad = |reason| SlcanError::BadLine {
        line: String::from_utf8_lossy(line).into_owned(),
        reason,
    };
    let Some(&kind) = line.first() else {
        return Ok(Line::Ack);
    };
    let (ext, rtr) = match kind {
        b't' => (false, false),
        b'T' => (true, false),
        b'r' => (false, true),
        b'R' => (true, true),
        _ => return Ok(Line::Ignored),
    };
    let digits = if ext { 8 } else { 3 };
    if line.len() < 2 + digits {
        return Err(bad("too short for id and length"));
    }
    let id = hex_field(&line[1..1 + digits]).ok_or_else(|| bad("id is not hex"))?;
    let dlc = hex_val(line[1 + digits])
        .filter(|&d| d <= 8)
        .ok_or_else(|| bad("length is not 0..8"))? as usize;
    let rest = &line[2 + digits..];
    let data_chars = if rtr { 0 } else { 2 * dlc };
    // an optional 4-digit timestamp may follow the data
    if rest.len() != data_chars && rest.len() != data_chars + 4 {
        return Err(bad("data length does not match the length digit"));
    }
    if !rest.iter().all(|c| c.is_ascii_hexdigit()) {
        return Err(bad("data is not hex"));
    }
    let frame = if rtr {
        CanFrame::remote_frame(id, ext, dlc)
    } else {
        let mut d = [0u8; 8];
        for (i, b) in d.iter_mut().take(dlc).enumerate() {
            *b = hex_field(&rest[2 * i..2 * i + 2]).unwrap_or(0) as u8;
        }
        CanFrame::data_frame(id, ext, &d[..dlc])
    };
    frame
        .map(Line::CanFrame)
        .map_err(|_| bad("id out of range"))
}

/// Splits the adapter's byte stream into lines at CR (and BEL, which stands alone).
#[derive(Debug, Default)]
pub struct LineParser {
    buf: Vec<u8>,
    overflow: bool,
}

impl LineParser {
    pub fn new() -> Self {
        Self {
            buf: Vec::with_capacity(MAX_IN_LINE),
            overflow: false,
        }
    }

    /// Feeds one byte; returns a parsed item when it completes one.
    pub fn push(&mut self, b: u8) -> Option<Result<Line, SlcanError>> {
        match b {
            b'\r' | b'\n' => {
                if self.overflow {
                    self.overflow = false;
                    self.buf.clear();
                    return Some(Err(SlcanError::TooLong));
                }
                if b == b'\n' && self.buf.is_empty() {
                    return None; // LF after CR
                }
                let r = parse_line(&self.buf);
                self.buf.clear();
                Some(r)
            }
            0x07 => {
                self.buf.clear();
                self.overflow = false;
                Some(Ok(Line::Nack))
            }
            _ if self.overflow => None,
            _ if self.buf.len() >= MAX_IN_LINE => {
                self.overflow = true;
                None
            }
            _ => {
                self.buf.push(b);
                None
            }
        }
    }
}

fn write_all(fd: &OwnedFd, mut bytes: &[u8]) -> std::io::Result<()> {
    while !bytes.is_empty() {
        match nix::unistd::write(fd.as_fd(), bytes) {
            Ok(n) => bytes = &bytes[n..],
            Err(nix::errno::Errno::EINTR) => {}
            Err(nix::errno::Errno::EAGAIN) => std::thread::sleep(Duration::from_micros(50)),
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}

/// Opens the adapter at `path`, sets `bitrate_bps` and opens the channel.
pub fn open(path: &Path, bitrate_bps: u32, clock: SharedClock) -> Result<Bus, OpenError> {
    let err = |reason: String| OpenError::Slcan {
        path: path.display().to_string(),
        reason,
    };
    let code = bitrate_code(bitrate_bps)
        .ok_or_else(|| err(format!("bitrate {bitrate_bps} has no S code")))?;
    let fd: OwnedFd = nix::fcntl::open(
        path,
        nix::fcntl::OFlag::O_RDWR | nix::fcntl::OFlag::O_NOCTTY | nix::fcntl::OFlag::O_CLOEXEC,
        nix::sys::stat::Mode::empty(),
    )
    .map_err(|e| err(format!("open failed: {e}")))?;
    let mut t = termios::tcgetattr(&fd)
        .map_err(|e| err(format!("not a serial device or pty (tcgetattr: {e})")))?;
    termios::cfmakeraw(&mut t);
    termios::cfsetspeed(&mut t, termios::BaudRate::B115200)
        .map_err(|e| err(format!("cfsetspeed: {e}")))?;
    termios::tcsetattr(&fd, termios::SetArg::TCSANOW, &t)
        .map_err(|e| err(format!("tcsetattr: {e}")))?;
    let init = [b'C', b'\r', b'S', b'0' + code, b'\r', b'O', b'\r'];
    write_all(&fd, &init).map_err(|e| err(format!("writing C/S{code}/O: {e}")))?;
    from_fd(fd, &path.display().to_string(), clock).map_err(OpenError::Thread)
}

/// Starts the writer and reader threads on an already configured fd.
pub fn from_fd(fd: OwnedFd, name: &str, clock: SharedClock) -> std::io::Result<Bus> {
    let fd = Arc::new(fd);
    let stats = Arc::new(BusStats::default());
    let (prod, cons) = HeapRb::<CanFrame>::new(TX_RING).split();
    let (ev_tx, ev_rx) = sync_channel(RX_QUEUE);
    let (wfd, wstats, wevents) = (fd.clone(), stats.clone(), ev_tx.clone());
    std::thread::Builder::new()
        .name("slcan-writer".into())
        .spawn(move || {
            let failed = wevents.clone();
            if caught(|| writer(wfd, cons, wstats, wevents)) {
                let _ = failed.send(Err("slcan writer thread panicked".into()));
            }
        })?;
    let (rfd, rstats) = (fd.clone(), stats.clone());
    let alive = Arc::new(AtomicBool::new(true));
    let ralive = alive.clone();
    let critical_drop = Arc::new(AtomicBool::new(false));
    let rcritical = critical_drop.clone();
    std::thread::Builder::new()
        .name("slcan-reader".into())
        .spawn(move || {
            let failed = ev_tx.clone();
            if caught(|| reader(rfd, ev_tx, rstats, clock, ralive, rcritical)) {
                let _ = failed.send(Err("slcan reader thread panicked".into()));
            }
        })?;
    Ok(Bus {
        tx: Box::new(SlcanTx {
            prod,
            stats: stats.clone(),
        }),
        rx: Box::new(SlcanRx {
            events: ev_rx,
            name: name.to_string(),
            alive,
            critical_drop,
        }),
        stats,
        name: "slcan0".into(),
    })
}

/// Whether `body` panicked (the panic is caught and reported by the caller).
fn caught(body: impl FnOnce()) -> bool {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(body)).is_err()
}

/// Whether losing `f` loses supervision: an EMCY or a TPDO (statusword and position).
fn is_critical(f: &CanFrame) -> bool {
    let id = f.raw_id();
    !f.extended() && ((0x81..=0xFF).contains(&id) || (0x181..=0x1FF).contains(&id))
}

/// Writer thread: drains the ring in batches into one write per batch; exits once the
/// RT producer is dropped and the ring is empty, or on the first failed write (reported
/// to the monitor as a receive-side error, so that it raises the fault; the RT side then
/// sees its frames refused as closed).
fn writer(
    fd: Arc<OwnedFd>,
    mut cons: HeapCons<CanFrame>,
    stats: Arc<BusStats>,
    events: SyncSender<RxItem>,
) {
    let mut out = Vec::with_capacity(64 * MAX_LINE);
    let mut line = [0u8; MAX_LINE];
    loop {
        out.clear();
        while out.len() < 63 * MAX_LINE {
            let Some(f) = cons.try_pop() else { break };
            let n = encode_line(&f, &mut line);
            out.extend_from_slice(&line[..n]);
        }
        if out.is_empty() {
            if !cons.write_is_held() {
                return;
            }
            std::thread::sleep(Duration::from_micros(100));
            continue;
        }
        if let Err(e) = write_all(&fd, &out) {
            stats.tx_errors.incr();
            let _ = events.send(Err(format!("writer: write failed: {e}")));
            return;
        }
    }
}

type RxItem = Result<BusEvent, String>;

/// Reader thread: parses the adapter's bytes and forwards frames to the monitor.
fn reader(
    fd: Arc<OwnedFd>,
    events: SyncSender<RxItem>,
    stats: Arc<BusStats>,
    clock: SharedClock,
    alive: Arc<AtomicBool>,
    critical_drop: Arc<AtomicBool>,
) {
    let mut parser = LineParser::new();
    let mut buf = [0u8; 4096];
    loop {
        let mut pfd = libc::pollfd {
            fd: fd.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd on an fd we hold open.
        let n = unsafe { libc::poll(&mut pfd, 1, 100) };
        if !alive.load(Ordering::Acquire) {
            return; // the monitor dropped its receive half
        }
        if n == 0 {
            continue;
        }
        let got = match nix::unistd::read(fd.as_fd(), &mut buf) {
            Ok(0) => Err("end of file (peer closed)".to_string()),
            Ok(n) => Ok(n),
            Err(nix::errno::Errno::EINTR | nix::errno::Errno::EAGAIN) => continue,
            Err(e) => Err(format!("read failed: {e}")),
        };
        let n = match got {
            Ok(n) => n,
            Err(reason) => {
                let _ = events.send(Err(reason));
                return;
            }
        };
        let t_ns = clock.now_ns();
        for &b in &buf[..n] {
            match parser.push(b) {
                Some(Ok(Line::CanFrame(frame))) => {
                    stats.rx_frames.incr();
                    match events.try_send(Ok(BusEvent::Frame { t_ns, frame })) {
                        Ok(()) => {}
                        Err(TrySendError::Full(_)) => {
                            stats.rx_dropped.incr();
                            if is_critical(&frame) {
                                critical_drop.store(true, Ordering::Release);
                            }
                        }
                        Err(TrySendError::Disconnected(_)) => return,
                    }
                }
                Some(Ok(Line::Nack)) => {
                    stats.adapter_nacks.incr();
                }
                Some(Err(_)) => {
                    stats.rx_malformed.incr();
                }
                Some(Ok(Line::Ack | Line::Ignored)) | None => {}
            }
        }
    }
}

struct SlcanTx {
    prod: HeapProd<CanFrame>,
    stats: Arc<BusStats>,
}

impl CanTx for SlcanTx {
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), TxError> {
        let r = if !self.prod.read_is_held() {
            Err(TxError::Closed)
        } else {
            self.prod.try_push(*frame).map_err(|_| TxError::QueueFull)
        };
        self.stats.count_tx(r)
    }
}

struct SlcanRx {
    events: Receiver<RxItem>,
    name: String,
    alive: Arc<AtomicBool>,
    /// Set by the reader when a full queue dropped an EMCY or a TPDO.
    critical_drop: Arc<AtomicBool>,
}

impl Drop for SlcanRx {
    fn drop(&mut self) {
        self.alive.store(false, Ordering::Release);
    }
}

impl CanRx for SlcanRx {
    fn recv(&mut self, timeout: Duration) -> Result<Option<BusEvent>, RxError> {
        if self.critical_drop.load(Ordering::Acquire) {
            return Err(RxError::Closed {
                backend: format!("slcan:{}", self.name),
                reason: "receive queue full: an EMCY or TPDO frame was dropped".into(),
            });
        }
        match self.events.recv_timeout(timeout) {
            Ok(Ok(ev)) => Ok(Some(ev)),
            Ok(Err(reason)) => Err(RxError::Closed {
                backend: format!("slcan:{}", self.name),
                reason,
            }),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(RxError::Closed {
                backend: format!("slcan:{}", self.name),
                reason: "reader thread ended".into(),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn line(f: &CanFrame) -> String {
        let mut b = [0u8; MAX_LINE];
        let n = encode_line(f, &mut b);
        String::from_utf8(b[..n].to_vec()).unwrap()
    }

    fn parse_all(bytes: &[u8]) -> Vec<Result<Line, SlcanError>> {
        let mut p = LineParser::new();
        bytes.iter().filter_map(|&b| p.push(b)).collect()
    }

    #[test]
    fn encodes_all_four_kinds() {
        assert_eq!(
            line(&CanFrame::data_frame(0x181, false, &[0x11, 0x22, 0xAB]).unwrap()),
            "t18131122AB\r"
        );
        assert_eq!(
            line(&CanFrame::data_frame(0x1234_5678, true, &[]).unwrap()),
            "T123456780\r"
        );
        assert_eq!(
            line(&CanFrame::remote_frame(0x701, false, 1).unwrap()),
            "r7011\r"
        );
        assert_eq!(
            line(&CanFrame::remote_frame(0x1F, true, 8).unwrap()),
            "R0000001F8\r"
        );
        assert_eq!(
            line(&CanFrame::data_frame(0x1FFF_FFFF, true, &[0xFF; 8]).unwrap()).len(),
            MAX_LINE
        );
        assert_eq!(bitrate_code(1_000_000), Some(8));
        assert_eq!(bitrate_code(10_000), Some(0));
        assert_eq!(bitrate_code(33_000), None);
    }

    #[test]
    fn parses_frames_acks_and_ignores_host_commands() {
        let got = parse_all(
            b"t1813112233\r\x07\rz\rZ\rC\rS8\rO\rV1013\rT1234567820102\rr7000\rt0011AA1234\r",
        );
        let f = |id, ext, d: &[u8]| Ok(Line::CanFrame(CanFrame::data_frame(id, ext, d).unwrap()));
        assert_eq!(
            got,
            vec![
                f(0x181, false, &[0x11, 0x22, 0x33]),
                Ok(Line::Nack),
                Ok(Line::Ack),
                Ok(Line::Ignored),
                Ok(Line::Ignored),
                Ok(Line::Ignored),
                Ok(Line::Ignored),
                Ok(Line::Ignored),
                Ok(Line::Ignored),
                f(0x1234_5678, true, &[0x01, 0x02]),
                Ok(Line::CanFrame(
                    CanFrame::remote_frame(0x700, false, 0).unwrap()
                )),
                f(0x001, false, &[0xAA]),
            ]
        );
    }

    #[test]
    fn malformed_lines_are_errors_with_the_text() {
        for bad in [
            "t18",
            "t1819",
            "tXYZ1AA",
            "t1812AA",
            "t181211ZZ",
            "T12345",
            "t8001AA",
            "t1813AABBCC1",
        ] {
            let r = parse_line(bad.as_bytes());
            match r {
                Err(SlcanError::BadLine { line, .. }) => assert_eq!(line, bad),
                other => panic!("{bad}: {other:?}"),
            }
        }
        let mut long = vec![b't'; 100];
        long.push(b'\r');
        long.extend_from_slice(b"t0010\r");
        let got = parse_all(&long);
        assert_eq!(got[0], Err(SlcanError::TooLong));
        assert_eq!(
            got[1],
            Ok(Line::CanFrame(CanFrame::data_frame(1, false, &[]).unwrap()))
        );
    }

    proptest! {
        #[test]
        fn encode_parse_round_trip(id in 0u32..0x2000_0000, ext: bool, rtr: bool, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
            let id = if ext { id } else { id & 0x7FF };
            let f = if rtr { CanFrame::remote_frame(id, ext, data.len()).unwrap() } else { CanFrame::data_frame(id, ext, &data).unwrap() };
            let mut b = [0u8; MAX_LINE];
            let n = encode_line(&f, &mut b);
            prop_assert_eq!(parse_line(&b[..n - 1]), Ok(Line::CanFrame(f)));
        }

        #[test]
        fn parser_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            let _ = parse_all(&bytes);
        }
    }

    #[test]
    fn pty_loopback_writes_init_and_frames_and_reads_frames() {
        let pty = nix::pty::openpty(None, None).unwrap();
        let path = nix::unistd::ttyname(&pty.slave).unwrap();
        let bus = open(&path, 500_000, crate::can::bus::monotonic_clock()).unwrap();
        let (mut tx, mut rx) = (bus.tx, bus.rx);
        tx.try_send(
            &CanFrame::data_frame(0x601, false, &[0x40, 0x41, 0x60, 0, 0, 0, 0, 0]).unwrap(),
        )
        .unwrap();
        let mut got = Vec::new();
        let mut buf = [0u8; 256];
        let want = b"C\rS6\rO\rt60184041600000000000\r";
        let t0 = std::time::Instant::now();
        while got.len() < want.len() && t0.elapsed() < Duration::from_secs(5) {
            let mut pfd = libc::pollfd {
                fd: pty.master.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: valid pollfd on the pty master we own.
            if unsafe { libc::poll(&mut pfd, 1, 100) } > 0 {
                let n = nix::unistd::read(pty.master.as_fd(), &mut buf).unwrap();
                got.extend_from_slice(&buf[..n]);
            }
        }
        assert_eq!(got, want);
        write_all(&pty.master, b"\rz\rt5814AABBCCDD\rtQQ\r\x07").unwrap();
        let ev = rx.recv(Duration::from_secs(5)).unwrap().unwrap();
        let BusEvent::Frame { frame, .. } = ev else {
            panic!("{ev:?}")
        };
        assert_eq!(
            frame,
            CanFrame::data_frame(0x581, false, &[0xAA, 0xBB, 0xCC, 0xDD]).unwrap()
        );
        let t0 = std::time::Instant::now();
        while bus.stats.snapshot().adapter_nacks == 0 && t0.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(5));
        }
        let s = bus.stats.snapshot();
        assert_eq!(
            (s.tx_frames, s.rx_frames, s.rx_malformed, s.adapter_nacks),
            (1, 1, 1, 1)
        );
    }

    #[test]
    fn full_ring_is_counted_queue_full() {
        let (prod, _cons) = HeapRb::<CanFrame>::new(4).split();
        let stats = Arc::new(BusStats::default());
        let mut tx = SlcanTx {
            prod,
            stats: stats.clone(),
        };
        for _ in 0..4 {
            tx.try_send(&CanFrame::EMPTY).unwrap();
        }
        assert_eq!(tx.try_send(&CanFrame::EMPTY), Err(TxError::QueueFull));
        assert_eq!(stats.snapshot().tx_queue_full, 1);
        drop(_cons);
        assert_eq!(tx.try_send(&CanFrame::EMPTY), Err(TxError::Closed));
    }

    #[test]
    fn open_reports_bad_paths_and_bitrates() {
        let e = open(
            Path::new("/nonexistent/tty"),
            1_000_000,
            crate::can::bus::monotonic_clock(),
        )
        .err()
        .unwrap();
        assert!(
            e.to_string()
                .starts_with("slcan /nonexistent/tty: open failed"),
            "{e}"
        );
        let e = open(
            Path::new("/dev/null"),
            1_000_000,
            crate::can::bus::monotonic_clock(),
        )
        .err()
        .unwrap();
        assert!(e.to_string().contains("not a serial device or pty"), "{e}");
        let e = open(
            Path::new("/dev/null"),
            42,
            crate::can::bus::monotonic_clock(),
        )
        .err()
        .unwrap();
        assert!(e.to_string().contains("bitrate 42 has no S code"), "{e}");
    }
}
