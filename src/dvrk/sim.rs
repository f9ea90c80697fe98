//! The simulated arm's UDP shell: a thread that speaks the sawSocketStreamer protocol over
//! loopback around a [`SimArmModel`], with the real streamer's socket behaviour.
//!
//! Owns the simulated streamer's socket. Like the real one it is not bound to a chosen port
//! (it binds `dvrk.streamer`, whose port must be 0: the OS picks one), it first sends to the
//! client's `dvrk.listen` (the streamer configuration's `ip`/`port`) and then to the source of
//! the last datagram it received, whoever sent it (`osaSocket::Receive` replaces its
//! destination with each datagram's source). Every `1 / rate_hz` it sends `measured_cp`,
//! `operating_state` and `jaw/measured_js`, one per datagram as the current streamer does;
//! at every model transition it sends the arm's events first, as the streamer processes
//! queued events before its read commands: the arm's `error` message when the transition
//! carries one ([`Transition::error`], as `{"error": {"Counter", "Message", "Timestamp"}}`),
//! then `operating_state`, then `measured_cp`. `State` is written as `sim.state_encoding`
//! says (a name by default). Between reports it waits on the socket for commands with a read
//! timeout that ends at the next periodic report or model transition. Faults are injected
//! through [`SimArmHandle::inject`] (an atomic mailbox the thread reads every wake-up). It
//! needs a real clock: for simulated time, drive [`SimArmModel`] directly.

use super::codec::{
    MAX_DATAGRAM, ReportKey, StateEncoding, decode_command, encode_jaw_measured_js,
    encode_measured_cp, encode_message_event, encode_operating_state_as,
};
use super::config::{SimArmConfig, SimFault};
use super::error::StartError;
use super::sim_model::{SimArmModel, Transition};
use crate::counters::counters;
use crate::rt::clock::{hz_to_period_ns, ns_to_s};
use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// Longest single wait, so the stop flag and injections are seen promptly.
const MAX_WAIT_NS: u64 = 20_000_000;
/// Shortest read timeout (a zero timeout is an error for the socket).
const MIN_WAIT_NS: u64 = 20_000;

counters! {
    /// What the simulated arm's thread counted.
    SimCounters, SharedSimCounters;
    /// Command datagrams received.
    received,
    /// Commands executed or queued.
    executed,
    /// Dropped: not a well-formed single command (any decode reason).
    malformed,
    /// Motion commands refused (not enabled or not homed).
    refused,
    /// Commands ignored while silenced.
    ignored_silent,
    /// Queued moves replaced by a newer command before they started.
    superseded,
    /// Report datagrams sent.
    sent,
    /// Error events sent (transitions that carried the arm's error).
    errors_sent,
    /// Times the destination changed to a new datagram source.
    redirected,
    /// Reports that failed to encode or send.
    send_errors,
    /// Periodic reports skipped because the thread woke too late for them.
    missed_periods,
    /// Socket receive errors other than timeouts.
    socket_errors,
}

const NO_REQUEST: u8 = u8::MAX;

fn fault_code(f: SimFault) -> u8 {
    match f {
        SimFault::None => 0,
        SimFault::Fault => 1,
        SimFault::Unhome => 2,
        SimFault::Disable => 3,
        SimFault::Silence => 4,
    }
}

fn fault_from_code(c: u8) -> Option<SimFault> {
    [
        SimFault::None,
        SimFault::Fault,
        SimFault::Unhome,
        SimFault::Disable,
        SimFault::Silence,
    ]
    .into_iter()
    .find(|f| fault_code(*f) == c)
}

/// A running simulated arm.
#[derive(Debug)]
pub struct SimArmHandle {
    stop: Arc<AtomicBool>,
    inject: Arc<AtomicU8>,
    counters: Arc<SharedSimCounters>,
    thread: Option<JoinHandle<()>>,
    local_addr: SocketAddr,
}

impl SimArmHandle {
    /// The simulated streamer's address (its ephemeral port: where commands go).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Inject a fault at the thread's next wake-up (at most ~20 ms); `SimFault::None`
    /// recovers. A second request before then replaces the first.
    pub fn inject(&self, fault: SimFault) {
        self.inject.store(fault_code(fault), Ordering::Relaxed);
    }

    pub fn counters(&self) -> SimCounters {
        self.counters.snapshot()
    }

    /// Stop the thread and return its final counters.
    pub fn stop(mut self) -> Result<SimCounters, StartError> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().map_err(|_| StartError::Panicked {
                thread: "dvrk-sim-arm",
            })?;
        }
        Ok(self.counters.snapshot())
    }
}

impl Drop for SimArmHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            // A panicked thread has nothing left to clean up.
            let _ = t.join();
        }
    }
}

struct Shell {
    socket: UdpSocket,
    /// Where reports go: `dvrk.listen` at first, then the last datagram's source.
    client: SocketAddr,
    arm: String,
    encoding: StateEncoding,
    t0_ns: u64,
    buf: [u8; MAX_DATAGRAM],
    counters: SimCounters,
}

impl Shell {
    fn send(&mut self, n: Result<usize, super::codec::EncodeError>) {
        let ok = n.is_ok_and(|n| self.socket.send_to(&self.buf[..n], self.client).is_ok());
        if ok {
            self.counters.sent += 1;
        } else {
            self.counters.send_errors += 1;
        }
    }

    fn stamp(&self, t_ns: u64) -> f64 {
        ns_to_s(t_ns.saturating_sub(self.t0_ns))
    }

    fn report_pose(&mut self, model: &SimArmModel, t_ns: u64) {
        let n = encode_measured_cp(
            &self.arm,
            &model.measured_cp(),
            self.stamp(t_ns),
            &mut self.buf,
        );
        self.send(n);
    }

    fn report_transition(&mut self, model: &SimArmModel, tr: &Transition) {
        if !model.is_answering() {
            return;
        }
        let stamp = self.stamp(tr.at_ns);
        if let Some(text) = tr.error {
            self.counters.errors_sent += 1;
            let n = encode_message_event(
                ReportKey::Error,
                text,
                self.counters.errors_sent,
                stamp,
                &mut self.buf,
            );
            self.send(n);
        }
        let n = encode_operating_state_as(&tr.state, stamp, self.encoding, &mut self.buf);
        self.send(n);
        self.report_pose(model, tr.at_ns);
    }

    fn report_periodic(&mut self, model: &SimArmModel, t_ns: u64) {
        if !model.is_answering() {
            return;
        }
        self.report_pose(model, t_ns);
        let n = encode_operating_state_as(
            &model.operating_state(),
            self.stamp(t_ns),
            self.encoding,
            &mut self.buf,
        );
        self.send(n);
        let n = encode_jaw_measured_js(
            model.jaw_rad(),
            model.jaw_velocity_rad_per_s(),
            self.stamp(t_ns),
            &mut self.buf,
        );
        self.send(n);
    }

    fn drain(&mut self, model: &mut SimArmModel, t_ns: u64) {
        while let Some(tr) = model.advance(t_ns) {
            self.report_transition(model, &tr);
        }
    }
}

/// Bind `bind` (port 0, as the real streamer's socket is never bound to a port) and start the
/// simulated arm `arm`, reporting to `client` until a datagram comes from elsewhere. `clock`
/// returns CLOCK_MONOTONIC ns.
pub fn spawn<C>(
    cfg: &SimArmConfig,
    arm: &str,
    bind: SocketAddr,
    client: SocketAddr,
    clock: C,
) -> Result<SimArmHandle, StartError>
where
    C: Fn() -> u64 + Send + 'static,
{
    cfg.validate()
        .map_err(|(k, r)| StartError::config((format!("sim.{k}"), r)))?;
    let socket = UdpSocket::bind(bind).map_err(|source| StartError::Bind { addr: bind, source })?;
    let local_addr = socket
        .local_addr()
        .map_err(|source| StartError::Socket { addr: bind, source })?;
    let stop = Arc::new(AtomicBool::new(false));
    let inject = Arc::new(AtomicU8::new(NO_REQUEST));
    let counters = Arc::new(SharedSimCounters::default());
    let (stop_t, inject_t, counters_t) = (
        Arc::clone(&stop),
        Arc::clone(&inject),
        Arc::clone(&counters),
    );
    let period_ns = hz_to_period_ns(cfg.rate_hz);
    let cfg = cfg.clone();
    let arm = arm.to_string();
    let thread = std::thread::Builder::new()
        .name("dvrk-sim-arm".into())
        .spawn(move || {
            let t0 = clock();
            let mut model = SimArmModel::new(&cfg, t0);
            let mut shell = Shell {
                socket,
                client,
                arm,
                encoding: cfg.state_encoding,
                t0_ns: t0,
                buf: [0u8; MAX_DATAGRAM],
                counters: SimCounters::default(),
            };
            let mut rx = [0u8; MAX_DATAGRAM + 1];
            let mut next_report = t0;
            while !stop_t.load(Ordering::Relaxed) {
                let now = clock();
                if let Some(fault) = fault_from_code(inject_t.swap(NO_REQUEST, Ordering::Relaxed)) {
                    shell.drain(&mut model, now);
                    // Reported at once, except when silenced (then nothing is sent).
                    let tr = model.inject(fault, now);
                    shell.report_transition(&model, &tr);
                }
                shell.drain(&mut model, now);
                if now >= next_report {
                    shell.report_periodic(&model, now);
                    next_report += period_ns;
                    if next_report <= now {
                        let behind = (now - next_report) / period_ns + 1;
                        shell.counters.missed_periods += behind;
                        next_report += behind * period_ns;
                    }
                }
                let wake = model
                    .next_transition_ns()
                    .map_or(next_report, |t| t.min(next_report));
                let wait = wake.saturating_sub(clock()).clamp(MIN_WAIT_NS, MAX_WAIT_NS);
                if shell
                    .socket
                    .set_read_timeout(Some(Duration::from_nanos(wait)))
                    .is_err()
                {
                    shell.counters.socket_errors += 1;
                }
                match shell.socket.recv_from(&mut rx) {
                    Ok((n, src)) => {
                        shell.counters.received += 1;
                        // osaSocket::Receive: every datagram's source becomes the destination.
                        if src != shell.client {
                            shell.counters.redirected += 1;
                            shell.client = src;
                        }
                        let t = clock();
                        shell.drain(&mut model, t);
                        match decode_command(&rx[..n]) {
                            // A refusal is counted by the model.
                            Ok(cmd) => {
                                if let Ok(tr) = model.command(cmd, t) {
                                    shell.counters.executed += 1;
                                    if let Some(tr) = tr {
                                        shell.report_transition(&model, &tr);
                                    }
                                }
                            }
                            Err(_) => shell.counters.malformed += 1,
                        }
                    }
                    Err(e)
                        if matches!(
                            e.kind(),
                            ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                        ) => {}
                    Err(_) => {
                        shell.counters.socket_errors += 1;
                        std::thread::sleep(Duration::from_nanos(MAX_WAIT_NS));
                    }
                }
                let m = model.counters();
                shell.counters.refused = m.refused;
                shell.counters.ignored_silent = m.ignored_silent;
                shell.counters.superseded = m.superseded;
                counters_t.publish(&shell.counters);
            }
            counters_t.publish(&shell.counters);
        })
        .map_err(|source| StartError::Spawn {
            thread: "dvrk-sim-arm",
            source,
        })?;
    Ok(SimArmHandle {
        stop,
        inject,
        counters,
        thread: Some(thread),
        local_addr,
    })
}
