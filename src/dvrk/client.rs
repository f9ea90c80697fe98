//! The arm client: the imperative shell around [`LinkCore`] and the command encoder.
//!
//! Owns one UDP socket, bound to `dvrk.listen`, for receiving and for sending: the
//! sawSocketStreamer sends every report to the source of the last datagram it received
//! (`osaSocket::Receive`), so commands must leave from the port the reports come to. A
//! receive thread reads the socket, stamps each datagram with the injected clock, runs it
//! through the core (source pinning, completion rule, pose checks, latched faults), publishes
//! the latest [`ArmState`] through a lock-free cell and pushes each [`CompletionEvent`] into a
//! fixed-capacity SPSC ring (full: counted, never waited on), and each of the arm's warnings
//! into another (full: dropped; `arm_warnings` counts them all) for the shell to print
//! ([`ArmClient::take_warnings`]): the client prints nothing itself.
//! [`ArmClient::send`] (called from the release thread) checks the arm state, encodes into a
//! fixed buffer and sends once with `MSG_DONTWAIT` on the same socket, to the configured or
//! pinned streamer address only: no allocation, no lock, no blocking. The command in flight
//! reaches the receive thread through another lock-free cell, published before the datagram
//! leaves so its reply can never overtake it.

use super::codec::{MAX_DATAGRAM, encode_command};
use super::config::DvrkConfig;
use super::error::{ArmError, ArmText, StartError};
use super::link::{
    ARM_STATE_WORDS, ArmState, CompletionEvent, Handled, LinkChecks, LinkCore, LinkCounters,
    SENT_WORDS, Sent, SentUpdate, SharedLinkCounters, health,
};
use super::message::{ArmPose, Command, CommandKind};
use crate::counters::{Counter, counters};
use crate::rt::clock::s_to_ns;
use crate::seqlock::{SeqReader, SeqWriter, seqlock};
use nix::sys::socket::{MsgFlags, SockaddrStorage, sendto};
use ringbuf::traits::{Consumer, Producer, Split};
use ringbuf::{HeapCons, HeapRb};
use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// How many of the arm's warnings wait for the shell; more are dropped (and counted in
/// `arm_warnings` with the others).
const WARNING_CAPACITY: usize = 16;

/// A cloneable, lock-free view of the latest arm state (for monitor or task threads).
#[derive(Debug, Clone)]
pub struct StateReader {
    words: SeqReader<[u64; ARM_STATE_WORDS]>,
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

counters! {
    /// The send path's counters (owned by the release thread, published after each send).
    SendCounters, SharedSendCounters;
    /// Datagrams sent.
    sent,
    /// Commands refused because the arm was not ready, the link was down or a fault latched.
    refused,
    /// Commands that failed to encode or send.
    failed,
    /// Moves sent while the arm still reported busy (the pose check decides their end).
    sent_while_busy,
}

/// A cloneable, lock-free view of the client's counters, for whoever reports them after the
/// client itself went to the release thread.
#[derive(Debug, Clone)]
pub struct CounterReader {
    link: Arc<SharedLinkCounters>,
    send: Arc<SharedSendCounters>,
    streamer: SocketAddr,
    learned_port: Arc<AtomicU32>,
    polls: Arc<Counter>,
}

impl CounterReader {
    /// Iterations of the receive thread so far: its progress, for the supervisor's
    /// heartbeat (it iterates at least every `dvrk.poll_interval_ms`).
    pub fn polls(&self) -> u64 {
        self.polls.get()
    }

    /// The receive side's counters.
    pub fn link(&self) -> LinkCounters {
        self.link.snapshot()
    }

    /// The send side's counters.
    pub fn send(&self) -> SendCounters {
        self.send.snapshot()
    }

    /// Where commands go (see [`ArmClient::peer`]).
    pub fn peer(&self) -> Option<SocketAddr> {
        peer_of(self.streamer, &self.learned_port)
    }
}

fn peer_of(streamer: SocketAddr, learned_port: &AtomicU32) -> Option<SocketAddr> {
    let port = match streamer.port() {
        0 => learned_port.load(Ordering::Relaxed) as u16,
        p => p,
    };
    (port != 0).then(|| SocketAddr::new(streamer.ip(), port))
}

/// The client for one arm. Owned by the release thread; `Send`, not shared.
pub struct ArmClient {
    socket: UdpSocket,
    streamer: SocketAddr,
    learned_port: Arc<AtomicU32>,
    sent: SeqWriter<[u64; SENT_WORDS]>,
    state: StateReader,
    completions: HeapCons<CompletionEvent>,
    warnings: HeapCons<ArmText>,
    counters: Arc<SharedLinkCounters>,
    polls: Arc<Counter>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    local_addr: SocketAddr,
    next_id: u64,
    buf: [u8; MAX_DATAGRAM],
    link_timeout_ns: u64,
    send_counters: SendCounters,
    shared_send: Arc<SharedSendCounters>,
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
    /// Validate `cfg`, bind the socket and start the receive thread. `clock` returns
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
        // The same socket (a second descriptor of it): sends leave from `dvrk.listen`.
        let socket = rx.try_clone().map_err(|source| StartError::Socket {
            addr: local_addr,
            source,
        })?;

        let (mut state_w, state_r) = seqlock(ArmState::default().to_words());
        let (sent_w, sent_r) = seqlock([0u64; SENT_WORDS]);
        let (mut prod, completions) =
            HeapRb::<CompletionEvent>::new(cfg.completion_capacity).split();
        let (mut warning_tx, warning_rx) = HeapRb::<ArmText>::new(WARNING_CAPACITY).split();
        let counters = Arc::new(SharedLinkCounters::default());
        let stop = Arc::new(AtomicBool::new(false));
        let learned_port = Arc::new(AtomicU32::new(0));
        let polls = Arc::new(Counter::new());
        let (stop_t, counters_t, port_t, polls_t) = (
            Arc::clone(&stop),
            Arc::clone(&counters),
            Arc::clone(&learned_port),
            Arc::clone(&polls),
        );
        let mut core = LinkCore::with_checks(streamer, LinkChecks::of(cfg));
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
                            let warnings = core.counters().arm_warnings;
                            if let Handled::Accepted(ev) = core.on_datagram(&buf[..n], src, now) {
                                if let Some(peer) = core.peer() {
                                    port_t.store(u32::from(peer.port()), Ordering::Relaxed);
                                }
                                if core.counters().arm_warnings != warnings
                                    && let Some(w) = core.last_warning()
                                {
                                    let _ = warning_tx.try_push(w);
                                }
                                state_w.write(core.state().to_words());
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
                    polls_t.incr();
                }
                counters_t.publish(core.counters());
            })
            .map_err(|source| StartError::Spawn {
                thread: "dvrk-client-rx",
                source,
            })?;
        Ok(ArmClient {
            socket,
            streamer,
            learned_port,
            sent: sent_w,
            state: StateReader { words: state_r },
            completions,
            warnings: warning_rx,
            counters,
            polls,
            stop,
            thread: Some(thread),
            local_addr,
            next_id: 1,
            buf: [0u8; MAX_DATAGRAM],
            link_timeout_ns: s_to_ns(cfg.link_timeout_s),
            send_counters: SendCounters::default(),
            shared_send: Arc::new(SharedSendCounters::default()),
        })
    }

    /// The bound address, where reports come and commands leave from (useful with port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Where commands go: the configured streamer address, or its IP with the port pinned
    /// at first contact; `None` before the port is known.
    pub fn peer(&self) -> Option<SocketAddr> {
        peer_of(self.streamer, &self.learned_port)
    }

    /// A view of the counters that stays valid after the client moved to another thread.
    pub fn counter_reader(&self) -> CounterReader {
        CounterReader {
            link: Arc::clone(&self.counters),
            send: Arc::clone(&self.shared_send),
            streamer: self.streamer,
            learned_port: Arc::clone(&self.learned_port),
            polls: Arc::clone(&self.polls),
        }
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
        let r = self.send_inner(cmd, command_id, now_ns);
        self.shared_send.publish(&self.send_counters);
        r
    }

    fn send_inner(&mut self, cmd: &Command, command_id: u64, now_ns: u64) -> Result<u64, ArmError> {
        let kind = cmd.kind();
        let state = self.state.read().unwrap_or_default();
        if kind != CommandKind::Hold
            && let Err(e) = health(&state, now_ns, self.link_timeout_ns)
        {
            self.send_counters.refused += 1;
            return Err(e);
        }
        let addr = self.peer().ok_or_else(|| {
            self.send_counters.refused += 1;
            ArmError::NotConnected
        })?;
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
            self.sent
                .write(SentUpdate::Sent(Sent::of(cmd, command_id, now_ns)).to_words());
        }
        let dest = SockaddrStorage::from(addr);
        let sent = sendto(
            self.socket.as_raw_fd(),
            &self.buf[..n],
            &dest,
            MsgFlags::MSG_DONTWAIT,
        )
        .map_err(std::io::Error::from);
        match sent {
            Ok(_) => {
                self.send_counters.sent += 1;
                Ok(command_id)
            }
            Err(e) => {
                if tracked {
                    self.sent
                        .write(SentUpdate::Cancelled { command_id }.to_words());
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
    pub fn move_cp(&mut self, goal: &ArmPose, now_ns: u64) -> Result<u64, ArmError> {
        self.send(&Command::MoveCp(*goal), now_ns)
    }

    /// `servo_cp` to `goal` (untracked: no completion).
    pub fn servo_cp(&mut self, goal: &ArmPose, now_ns: u64) -> Result<u64, ArmError> {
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

    /// Hands the arm's warnings (each `warning` event's text, in order) to another owner:
    /// the shell, which prints them on its console. Afterwards this client keeps none.
    pub fn take_warnings(&mut self) -> HeapCons<ArmText> {
        std::mem::replace(&mut self.warnings, HeapRb::new(1).split().1)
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
        self.counters.snapshot()
    }

    /// The send side's counters.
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
        Ok(self.counters.snapshot())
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
