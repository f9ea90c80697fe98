//! A synthetic observation sender: real UDP datagrams of a noisy sine at a fixed rate, the
//! in-process twin of `tools/send_observations.py`, for loopback tests and the end-to-end
//! latency bench.
//!
//! Owns nothing but its own socket. Capture times are read from the injected clock at send
//! time, so on one host they are directly comparable with the receiver's arrival times.

use super::datagram::encode;
use super::{ALL_AXES_VALID, Observation};
use crate::rt::clock::{hz_to_period_ns, ns_to_s};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use std::f64::consts::TAU;
use std::net::{Ipv4Addr, Ipv6Addr, SocketAddr, UdpSocket};
use std::time::Duration;

/// What to send: `amplitude · sin(2π · frequency_hz · (t − t_start))` on `axis`, plus
/// independent Gaussian noise of standard deviation `noise` on all six axes (all valid).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SineStream {
    pub rate_hz: f64,
    pub duration_s: f64,
    pub frequency_hz: f64,
    pub amplitude: f64,
    pub noise: f64,
    pub axis: usize,
    pub seed: u64,
}

/// Send `s` to `dest` from an ephemeral local port, one datagram every `1 / rate_hz` on the
/// clock's time line; returns the number sent.
pub fn send_sine<C: Fn() -> u64>(
    s: &SineStream,
    dest: SocketAddr,
    clock: C,
) -> std::io::Result<u64> {
    let bind: SocketAddr = if dest.is_ipv4() {
        (Ipv4Addr::UNSPECIFIED, 0).into()
    } else {
        (Ipv6Addr::UNSPECIFIED, 0).into()
    };
    let socket = UdpSocket::bind(bind)?;
    let mut rng = ChaCha8Rng::seed_from_u64(s.seed);
    let period_ns = hz_to_period_ns(s.rate_hz);
    let count = (s.duration_s * s.rate_hz).floor() as u64;
    let t0 = clock();
    for k in 0..count {
        let deadline = t0 + k * period_ns;
        let now = clock();
        if deadline > now {
            std::thread::sleep(Duration::from_nanos(deadline - now));
        }
        let t_ns = clock();
        let t = ns_to_s(t_ns - t0);
        let mut pose: [f64; 6] = std::array::from_fn(|_| {
            let n: f64 = StandardNormal.sample(&mut rng);
            s.noise * n
        });
        pose[s.axis.min(5)] += s.amplitude * (TAU * s.frequency_hz * t).sin();
        let obs = Observation {
            seq: k,
            t_ns,
            pose,
            valid: ALL_AXES_VALID,
            quality: 1.0,
        };
        socket.send_to(&encode(&obs), dest)?;
    }
    Ok(count)
}
