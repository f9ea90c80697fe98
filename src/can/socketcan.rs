//! Linux SocketCAN backend through the `socketcan` crate: one raw CAN socket, its fd
//! duplicated so the RT thread owns a non-blocking writer and the monitor a reader
//! that polls with a timeout. Error frames are enabled and decoded into `BusError`
//! (bus-off latches `BusStats::bus_off`). Kernels without AF_CAN (the development
//! machines) get a clear `OpenError::SocketCanUnavailable`, probed before anything else.

use crate::can::bus::{
    Bus, BusError, BusEvent, BusStats, CanRx, CanTx, OpenError, RxError, TxError,
};
use crate::can::frame::{CanFrame, from_embedded};
use crate::rt::clock::SharedClock;
use socketcan::{CanFrame as SocketCanFrame, CanSocket, EmbeddedFrame, Socket, SocketOptions};
use std::os::fd::{AsRawFd, OwnedFd};
use std::sync::Arc;
use std::time::Duration;

/// Checks that the kernel has AF_CAN by opening (and closing) a raw CAN socket.
pub fn probe_af_can() -> Result<(), OpenError> {
    // SAFETY: plain socket(2) call; the fd is closed right away when valid.
    let fd = unsafe { libc::socket(libc::AF_CAN, libc::SOCK_RAW, libc::CAN_RAW) };
    if fd < 0 {
        return Err(OpenError::SocketCanUnavailable {
            source: std::io::Error::last_os_error(),
        });
    }
    // SAFETY: fd is a socket we just opened and own.
    unsafe { libc::close(fd) };
    Ok(())
}

/// Opens `iface` for the RT writer and the monitor reader.
pub fn open(iface: &str, clock: SharedClock) -> Result<Bus, OpenError> {
    probe_af_can()?;
    let err = |source| OpenError::SocketCan {
        iface: iface.to_string(),
        source,
    };
    let sock = CanSocket::open(iface).map_err(err)?;
    sock.set_nonblocking(true).map_err(err)?;
    sock.set_error_filter_accept_all().map_err(err)?;
    let dup: OwnedFd = sock.as_raw_socket().try_clone().map_err(err)?.into();
    let stats = Arc::new(BusStats::default());
    Ok(Bus {
        tx: Box::new(SocketCanTx {
            sock,
            stats: stats.clone(),
        }),
        rx: Box::new(SocketCanRx {
            sock: CanSocket::from(dup),
            stats: stats.clone(),
            clock,
            iface: iface.to_string(),
        }),
        stats,
        name: iface.to_string(),
    })
}

struct SocketCanTx {
    sock: CanSocket,
    stats: Arc<BusStats>,
}

/// Maps a write errno to the transmit error the RT loop reacts to.
fn tx_error(errno: i32) -> TxError {
    match errno {
        libc::EAGAIN | libc::ENOBUFS => TxError::QueueFull,
        libc::ENETDOWN => TxError::BusOff,
        e => TxError::Io(e),
    }
}

impl CanTx for SocketCanTx {
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), TxError> {
        if self.stats.is_bus_off() {
            return self.stats.count_tx(Err(TxError::BusOff));
        }
        let f = if frame.rtr() {
            SocketCanFrame::new_remote(embedded_can::Frame::id(frame), frame.len())
        } else {
            SocketCanFrame::new(embedded_can::Frame::id(frame), frame.bytes())
        };
        let r = match f {
            Some(f) => self
                .sock
                .write_frame(&f)
                .map_err(|e| tx_error(e.raw_os_error().unwrap_or(libc::EIO))),
            None => Err(TxError::Io(libc::EINVAL)),
        };
        self.stats.count_tx(r)
    }
}

struct SocketCanRx {
    sock: CanSocket,
    stats: Arc<BusStats>,
    clock: SharedClock,
    iface: String,
}

impl CanRx for SocketCanRx {
    fn recv(&mut self, timeout: Duration) -> Result<Option<BusEvent>, RxError> {
        let mut pfd = libc::pollfd {
            fd: self.sock.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
        // SAFETY: one valid pollfd on our own socket.
        let n = unsafe { libc::poll(&mut pfd, 1, ms) };
        if n <= 0 {
            return Ok(None);
        }
        let io = |source| RxError::Io {
            backend: format!("socketcan:{}", self.iface),
            source,
        };
        let f = match self.sock.read_frame() {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(None),
            Err(e) => return Err(io(e)),
        };
        let t_ns = self.clock.now_ns();
        match f {
            SocketCanFrame::Error(e) => {
                let error = BusError::from_error_frame(e.error_bits(), e.data());
                self.stats.note_bus_error(error);
                Ok(Some(BusEvent::Error { t_ns, error }))
            }
            other => match from_embedded(&other) {
                Some(frame) => {
                    self.stats.rx_frames.incr();
                    Ok(Some(BusEvent::Frame { t_ns, frame }))
                }
                None => {
                    self.stats.rx_malformed.incr();
                    Ok(None)
                }
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_errnos_map_to_tx_errors() {
        assert_eq!(tx_error(libc::EAGAIN), TxError::QueueFull);
        assert_eq!(tx_error(libc::ENOBUFS), TxError::QueueFull);
        assert_eq!(tx_error(libc::ENETDOWN), TxError::BusOff);
        assert_eq!(tx_error(libc::EIO), TxError::Io(libc::EIO));
    }

    #[test]
    fn open_without_af_can_names_the_alternatives() {
        if probe_af_can().is_ok() {
            return; // a kernel with CAN: nothing to check here
        }
        let Err(e) = open("can0", crate::can::bus::monotonic_clock()) else {
            panic!("opened can0 without AF_CAN")
        };
        let m = e.to_string();
        assert!(
            m.contains("SocketCAN is not available in this kernel (socket(AF_CAN) failed:"),
            "{m}"
        );
        assert!(m.contains("use --can slcan:PATH or --can sim"), "{m}");
    }
}
