//! The arm client: the imperative shell around [`LinkCore`] and the command encoder.
//!
//! Owns two UDP sockets. The receive socket is bound to `dvrk.listen` (where the streamer
//! sends); a receive thread reads it, stamps each datagram with the injected clock, runs it
//! through the core, publishes the latest [`ArmState`] through a lock-free cell and pushes
//! each [`CompletionEvent`] into a fixed-capacity SPSC ring (full: counted, never waited on).
//! The send socket is non-blocking; [`ArmClient::send`] (called from the release thread)
//! checks the arm state, encodes into a fixed buffer and calls `send_to` once, to the IP of
//! `dvrk.streamer` and the port the streamer last sent from: no allocation, no lock, no
//! blocking. The command in flight reaches the receive thread through another lock-free
//! cell, published before the datagram leaves so its reply can never overtake it.

use super::codec::{MAX_DATAGRAM, encode_command};
use super::config::DvrkConfig;
use super::error::{ArmError, StartError};
use super::link::{
    ARM_STATE_WORDS, ArmState, CompletionEvent, Handled, LinkCore, LinkCounters, SENT_WORDS, Sent,
    SentUpdate, SharedLinkCounters, health,
};
use super::message::{Command, CommandKind, Frame};
use super::snapshot::{WordsReader, WordsWriter, words};
use ringbuf::traits::{Consumer, Producer, Split};
use ringbuf::{HeapCons, HeapRb};
use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

fn s_to_ns(s: f64) -> u64 {
    (s * 1e9).round().clamp(0.0, u64::MAX as f64) as u64
}

/// A cloneable, lock-free view of the latest arm state (for monitor or task threads).
#[derive(Debug, Clone)]
pub struct StateReader {
    words: WordsReader<ARM_STATE_WORDS>,
}

impl StateReader {
    /// The latest state; `None` only if the receive thread kept overwriting it during every
    /// read attempt.
    pub fn read(&self) -> Option<ArmState> {
        self.words.read().map(|w| ArmState::from_words(&w))
    }

    /// How many times the state was published (changes whenever a datagram is accepted).
    pub fn version(&self) -> u64 {
        self.words.version()
    }
}

/// The send path's own counters (owned by the release thread, no atomics needed).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SendCounters {
    /// Datagrams sent.
    pub sent: u64,
    /// Commands refused because the arm was not ready or the link was down.
    pub refused: u64,
    /// Commands that failed to encode or send.
    pub failed: u64,
    /// Moves sent while the arm still reported busy (their completion may come early).
    pub sent_while_busy: u64,
}

/// The client for one arm. Owned by the release thread; `Send`, not shared.
pub struct ArmClient {
    send_socket: UdpSocket,
    streamer: SocketAddr,
    learned_port: Arc<AtomicU32>,
    sent: WordsWriter<SENT_WORDS>,
    state: StateReader,
    completions: HeapCons<CompletionEvent>,
    counters: Arc<SharedLinkCounters>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    local_addr: SocketAddr,
    next_id: u64,
    buf: [u8; MAX_DATAGRAM],
    link_timeout_ns: u64,
    send_counters: SendCounters,
}

impl std::fmt::Debug for ArmClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ArmClient")
            .field("local_addr", &self.local_addr)
            .field("peer", &self.peer())
            .field("next_id", &self.next_id)
            .field("send_counters", &self.send_counters)
            .finish_non_exhaustive()
    }
}

impl ArmClient {
    /// Validate `cfg`, bind the sockets and start the receive thread. `clock` returns
    /// CLOCK_MONOTONIC ns (the same clock the caller passes to [`ArmClient::send`]).
    pub fn start<C>(cfg: &DvrkConfig, mut clock: C) -> Result<ArmClient, StartError>
    where
        C: FnMut() -> u64 + Send + 'static,
    {
        cfg.validate().map_err(StartError::config)?;
        let listen = cfg.listen_addr().map_err(StartError::config)?;
        let streamer = cfg.streamer_addr().map_err(StartError::config)?;
        let rx = UdpSocket::bind(listen).map_err(|source| StartError::Bind {
            addr: listen,
            source,
        })?;
        let local_addr = rx.local_addr().map_err(|source| StartError::Socket {
            addr: listen,
            source,
        })?;
        let poll = Duration::from_millis(cfg.poll_interval_ms);
        rx.set_read_timeout(Some(poll))
            .map_err(|source| StartError::Socket {
                addr: local_addr,
                source,
            })?;
        let send_bind = SocketAddr::new(listen.ip(), 0);
        let send_socket = UdpSocket::bind(send_bind).map_err(|source| StartError::Bind {
            addr: send_bind,
            source,
        })?;
        send_socket
            .set_nonblocking(true)
            .map_err(|source| StartError::Socket {
                addr: send_bind,
                source,
            })?;

        let (mut state_w, state_r) = words(ArmState::default().to_words());
        let (sent_w, sent_r) = words([0u64; SENT_WORDS]);
        let (mut prod, completions) =
            HeapRb::<CompletionEvent>::new(cfg.completion_capacity).split();
        let counters = Arc::new(SharedLinkCounters::default());
        let stop = Arc::new(AtomicBool::new(false));
        let learned_port = Arc::new(AtomicU32::new(0));
        let (stop_t, counters_t, port_t) = (
            Arc::clone(&stop),
            Arc::clone(&counters),
            Arc::clone(&learned_port),
        );
        let mut core = LinkCore::new(streamer.ip(), s_to_ns(cfg.command_timeout_s));
        let thread = std::thread::Builder::new()
            .name("dvrk-client-rx".into())
            .spawn(move || {
                // One byte more than the limit, so an oversized datagram is seen as such.
                let mut buf = [0u8; MAX_DATAGRAM + 1];
                let mut sent_version = 0u64;
                let mut deliver = |core: &mut LinkCore, ev: CompletionEvent| {
                    if prod.try_push(ev).is_err() {
                        core.count_ring_full();
                    }
                };
                while !stop_t.load(Ordering::Relaxed) {
                    let received = rx.recv_from(&mut buf);
                    let now = clock();
                    // The command just sent, before the reply that may complete it.
                    let v = sent_r.version();
                    if v != sent_version
                        && let Some(w) = sent_r.read()
                    {
                        sent_version = v;
                        core.on_sent(SentUpdate::from_words(&w));
                    }
                    match received {
                        Ok((n, src)) => {
                            if let Handled::Accepted(ev) = core.on_datagram(&buf[..n], src, now) {
                                port_t.store(u32::from(src.port()), Ordering::Relaxed);
                                state_w.write(&core.state().to_words());
                                if let Some(ev) = ev {
                                    deliver(&mut core, ev);
                                }
                            }
                        }
                        Err(e)
                            if matches!(
                                e.kind(),
                                ErrorKind::WouldBlock
                                    | ErrorKind::TimedOut
                                    | ErrorKind::Interrupted
                            ) => {}
                        Err(_) => {
                            core.count_socket_error();
                            std::thread::sleep(poll);
                        }
                    }
                    if let Some(ev) = core.on_tick(now) {
                        deliver(&mut core, ev);
                    }
                    counters_t.publish(core.counters());
                }
                counters_t.publish(core.counters());
            })
            .map_err(|source| StartError::Spawn {
                thread: "dvrk-client-rx",
                source,
            })?;
        Ok(ArmClient {
            send_socket,
            streamer,
            learned_port,
            sent: sent_w,
            state: StateReader { words: state_r },
            completions,
            counters,
            stop,
            thread: Some(thread),
            local_addr,
            next_id: 1,
            buf: [0u8; MAX_DATAGRAM],
            link_timeout_ns: s_to_ns(cfg.link_timeout_s),
            send_counters: SendCounters::default(),
        })
    }

    /// The bound receive address (useful with port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Where commands go now: the streamer's IP and the port it last sent from (or the
    /// configured port); `None` before the port is known.
    pub fn peer(&self) -> Option<SocketAddr> {
        let learned = self.learned_port.load(Ordering::Relaxed) as u16;
        let port = if learned != 0 {
            learned
        } else {
            self.streamer.port()
        };
        (port != 0).then(|| SocketAddr::new(self.streamer.ip(), port))
    }

    /// Send `cmd` now (`now_ns` on the client's clock: it is the completion's `sent_ns`).
    /// Motion commands are refused with the arm's problem when it is not ready or the link
    /// is down; `hold` is always attempted. Returns the command id its completion will carry.
    /// Non-blocking and allocation-free.
    pub fn send(&mut self, cmd: &Command, now_ns: u64) -> Result<u64, ArmError> {
        let command_id = self.next_id;
        self.send_as(cmd, command_id, now_ns)
    }

    /// [`ArmClient::send`] with a caller-chosen id (e.g. the scheduler's), which the
    /// completion will carry. Ids must differ from one command to the next; do not mix with
    /// [`ArmClient::send`]'s own numbering (it continues after the largest id used).
    pub fn send_as(
        &mut self,
        cmd: &Command,
        command_id: u64,
        now_ns: u64,
    ) -> Result<u64, ArmError> {
        let kind = cmd.kind();
        let state = self.state.read().unwrap_or_default();
        if kind != CommandKind::Hold
            && let Err(e) = health(&state, now_ns, self.link_timeout_ns)
        {
            self.send_counters.refused += 1;
            return Err(e);
        }
        let addr = self.peer().ok_or(ArmError::NotConnected)?;
        let n = encode_command(cmd, &mut self.buf).map_err(|source| {
            self.send_counters.failed += 1;
            ArmError::Encode { kind, source }
        })?;
        self.next_id = self.next_id.max(command_id.saturating_add(1));
        if state.operating.is_busy && matches!(kind, CommandKind::MoveCp | CommandKind::JawMoveJp) {
            self.send_counters.sent_while_busy += 1;
        }
        // The receive thread sees only the latest update: an untracked `servo_cp` must not
        // overwrite the move it is correcting.
        let tracked = kind.is_tracked();
        if tracked {
            self.sent.write(
                &SentUpdate::Sent(Sent {
                    command_id,
                    kind,
                    sent_ns: now_ns,
                })
                .to_words(),
            );
        }
        match self.send_socket.send_to(&self.buf[..n], addr) {
            Ok(_) => {
                self.send_counters.sent += 1;
                Ok(command_id)
            }
            Err(e) => {
                if tracked {
                    self.sent
                        .write(&SentUpdate::Cancelled { command_id }.to_words());
                }
                self.send_counters.failed += 1;
                Err(if e.kind() == ErrorKind::WouldBlock {
                    ArmError::SendWouldBlock { kind, addr }
                } else {
                    ArmError::Send {
                        kind,
                        addr,
                        error: e.kind(),
                    }
                })
            }
        }
    }

    /// `move_cp` to `goal`.
    pub fn move_cp(&mut self, goal: &Frame, now_ns: u64) -> Result<u64, ArmError> {
        self.send(&Command::MoveCp(*goal), now_ns)
    }

    /// `servo_cp` to `goal` (untracked: no completion).
    pub fn servo_cp(&mut self, goal: &Frame, now_ns: u64) -> Result<u64, ArmError> {
        self.send(&Command::ServoCp(*goal), now_ns)
    }

    /// `jaw/move_jp` to `angle_rad`.
    pub fn jaw_move_jp(&mut self, angle_rad: f64, now_ns: u64) -> Result<u64, ArmError> {
        self.send(&Command::JawMoveJp(angle_rad), now_ns)
    }

    /// `hold`: stop where the arm is.
    pub fn hold(&mut self, now_ns: u64) -> Result<u64, ArmError> {
        self.send(&Command::Hold, now_ns)
    }

    /// The next completion or failure of a tracked command, if any. Non-blocking.
    pub fn try_completion(&mut self) -> Option<CompletionEvent> {
        self.completions.try_pop()
    }

    /// Hands the completion stream to another owner (the release loop's inbox, which runs on
    /// the same thread as the sends); afterwards [`ArmClient::try_completion`] finds nothing.
    pub fn take_completions(&mut self) -> HeapCons<CompletionEvent> {
        std::mem::replace(&mut self.completions, HeapRb::new(1).split().1)
    }

    /// The latest arm state (default, i.e. never received, if the read lost every race).
    pub fn state(&self) -> ArmState {
        self.state.read().unwrap_or_default()
    }

    /// A cloneable view of the arm state for other threads.
    pub fn state_reader(&self) -> StateReader {
        self.state.clone()
    }

    /// Whether the arm can take a motion command at `now_ns`: the typed reason if not.
    pub fn health(&self, now_ns: u64) -> Result<(), ArmError> {
        health(&self.state(), now_ns, self.link_timeout_ns)
    }

    /// Wait (sleeping 1 ms at a time; for start-up, not the release loop) until the arm is
    /// ready or `timeout_ns` passed; the last reason on timeout.
    pub fn wait_ready<C: FnMut() -> u64>(
        &self,
        timeout_ns: u64,
        mut clock: C,
    ) -> Result<ArmState, ArmError> {
        let deadline = clock().saturating_add(timeout_ns);
        loop {
            let now = clock();
            let state = self.state();
            match health(&state, now, self.link_timeout_ns) {
                Ok(()) => return Ok(state),
                Err(e) if now >= deadline => return Err(e),
                Err(_) => std::thread::sleep(Duration::from_millis(1)),
            }
        }
    }

    /// The receive side's counters, lock-free.
    pub fn counters(&self) -> LinkCounters {
        self.counters.load()
    }

    pub fn send_counters(&self) -> SendCounters {
        self.send_counters
    }

    /// Stop the receive thread (within one poll interval) and return the final counters.
    pub fn stop(mut self) -> Result<LinkCounters, StartError> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().map_err(|_| StartError::Panicked {
                thread: "dvrk-client-rx",
            })?;
        }
        Ok(self.counters.load())
    }
}

impl Drop for ArmClient {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            // A panicked thread has nothing left to clean up.
            let _ = t.join();
        }
    }
}
