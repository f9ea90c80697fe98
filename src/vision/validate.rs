//! Stateful acceptance of decoded observations, with one counter per drop reason.
//!
//! Owns the rules that decide whether an observation may reach the estimator: the source
//! allow-list, the physical range of every valid axis, the one pinned sender, the clock
//! offset of a tracker on another host, the future and age limits, sequence-number ordering,
//! and the time and position jump checks against the last accepted observation. Pure: the
//! current time is a parameter. Every comparison is written so that NaN fails it. The ingest
//! thread owns a [`Validator`] and publishes its [`DropCounters`].
//!
//! Sender pinning: the configured `vision.pin_sender`, or else the first sender whose
//! observation is accepted, is the only one accepted. Without a configured pin, another
//! sender takes over only once the pinned one has been silent (no decodable datagram) for
//! `vision.sender_timeout_s`; the switch is counted and recorded. Jumps are measured against
//! the last accepted observation while it is fresher than `sender_timeout_s`; an older one no
//! longer anchors them, so a genuine step ends in a re-anchor (counted) after that long.

use super::Observation;
use super::config::VisionConfig;
use super::datagram::DatagramError;
use crate::rt::clock::{ns_to_s, s_to_ns};
use serde::Serialize;
use std::net::{IpAddr, SocketAddr};
use thiserror::Error;

/// Why an observation was not delivered. Each reason has a counter in [`DropCounters`].
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum DropReason {
    #[error("undecodable datagram: {0}")]
    Datagram(#[from] DatagramError),
    #[error("source {0} is not in vision.allow_sources")]
    SourceNotAllowed(IpAddr),
    #[error(
        "axis `{axis}` = {value} is outside the physical range (vision.max_translation_m / max_rotation_rad)"
    )]
    OutOfRange { axis: &'static str, value: f64 },
    #[error("sender {src} is not the pinned sender {pinned}")]
    OtherSender { src: SocketAddr, pinned: SocketAddr },
    #[error("capture time {t_ns} ns is {ahead_ns} ns in the future")]
    Future { t_ns: u64, ahead_ns: u64 },
    #[error("capture time is {age_ns} ns old, older than the estimator window")]
    TooOld { age_ns: u64 },
    #[error("sequence number {seq} repeats the last accepted one")]
    Duplicate { seq: u64 },
    #[error(
        "sequence {seq} at {t_ns} ns is not after the last accepted ({last_seq} at {last_t_ns} ns)"
    )]
    OutOfOrder {
        seq: u64,
        t_ns: u64,
        last_seq: u64,
        last_t_ns: u64,
    },
    #[error(
        "the capture-to-arrival latency changed by {change_ns} ns since the last accepted observation"
    )]
    TimeJump { change_ns: i64 },
    #[error(
        "the marker moved {distance_m} m since the last accepted observation, limit {limit_m} m"
    )]
    PositionJump { distance_m: f64, limit_m: f64 },
    #[error("the registration cannot map it: {0:?}")]
    Unregistrable(super::registration::Unregistrable),
}

/// Counts of what the ingest path received, delivered and dropped, by reason, and which
/// senders it saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct DropCounters {
    /// Datagrams read from the socket.
    pub received: u64,
    /// Observations delivered to the ring.
    pub accepted: u64,
    pub wrong_size: u64,
    pub bad_magic: u64,
    pub bad_version: u64,
    pub reserved_bits: u64,
    pub not_finite: u64,
    pub bad_quality: u64,
    /// Version-1 datagrams while a key is configured.
    pub unauthenticated: u64,
    /// Version-2 datagrams whose tag does not match the key.
    pub bad_tag: u64,
    /// Version-2 datagrams while no key is configured.
    pub unverifiable: u64,
    pub source_not_allowed: u64,
    /// A valid axis beyond `max_translation_m` / `max_rotation_rad`.
    pub out_of_range: u64,
    /// Datagrams from a sender other than the pinned one.
    pub other_sender: u64,
    pub future: u64,
    pub too_old: u64,
    pub duplicate: u64,
    pub out_of_order: u64,
    pub time_jump: u64,
    pub position_jump: u64,
    /// Observations the camera-to-arm registration cannot map (some, not all, of x, y, z or
    /// of roll, pitch, yaw valid).
    pub unregistrable: u64,
    /// Accepted observations whose sequence number went backwards with a newer capture time
    /// (the sender restarted); not a drop.
    pub sender_restarts: u64,
    /// Times another sender replaced a pinned one that had gone silent; not a drop.
    pub sender_switches: u64,
    /// Accepted observations that re-anchored the jump checks after a run of jumps (the
    /// last accepted one had aged out); not a drop.
    pub reanchors: u64,
    /// Valid observations lost because the ring was full.
    pub ring_full: u64,
    /// Socket read errors other than the poll timeout.
    pub socket_errors: u64,
    /// The sender currently pinned.
    pub pinned_sender: Option<SocketAddr>,
    /// The first sender dropped as `other_sender`.
    pub first_other_sender: Option<SocketAddr>,
}

impl DropCounters {
    /// Count one drop under its reason.
    pub fn count(&mut self, reason: &DropReason) {
        let c = match reason {
            DropReason::Datagram(DatagramError::WrongSize { .. }) => &mut self.wrong_size,
            DropReason::Datagram(DatagramError::BadMagic { .. }) => &mut self.bad_magic,
            DropReason::Datagram(DatagramError::BadVersion { .. }) => &mut self.bad_version,
            DropReason::Datagram(DatagramError::ReservedBits { .. }) => &mut self.reserved_bits,
            DropReason::Datagram(DatagramError::NotFinite { .. }) => &mut self.not_finite,
            DropReason::Datagram(DatagramError::BadQuality { .. }) => &mut self.bad_quality,
            DropReason::Datagram(DatagramError::Unauthenticated) => &mut self.unauthenticated,
            DropReason::Datagram(DatagramError::BadTag) => &mut self.bad_tag,
            DropReason::Datagram(DatagramError::Unverifiable) => &mut self.unverifiable,
            DropReason::SourceNotAllowed(_) => &mut self.source_not_allowed,
            DropReason::OutOfRange { .. } => &mut self.out_of_range,
            DropReason::OtherSender { src, .. } => {
                self.first_other_sender.get_or_insert(*src);
                &mut self.other_sender
            }
            DropReason::Future { .. } => &mut self.future,
            DropReason::TooOld { .. } => &mut self.too_old,
            DropReason::Duplicate { .. } => &mut self.duplicate,
            DropReason::OutOfOrder { .. } => &mut self.out_of_order,
            DropReason::TimeJump { .. } => &mut self.time_jump,
            DropReason::PositionJump { .. } => &mut self.position_jump,
            DropReason::Unregistrable(_) => &mut self.unregistrable,
        };
        *c += 1;
    }

    /// Sum of all drops (everything received and not accepted, ring overflow included).
    pub fn dropped(&self) -> u64 {
        self.wrong_size
            + self.bad_magic
            + self.bad_version
            + self.reserved_bits
            + self.not_finite
            + self.bad_quality
            + self.unauthenticated
            + self.bad_tag
            + self.unverifiable
            + self.source_not_allowed
            + self.out_of_range
            + self.other_sender
            + self.future
            + self.too_old
            + self.duplicate
            + self.out_of_order
            + self.time_jump
            + self.position_jump
            + self.unregistrable
            + self.ring_full
    }

    /// Every counter by name, in a fixed order (for printing).
    pub fn named(&self) -> [(&'static str, u64); 26] {
        [
            ("received", self.received),
            ("accepted", self.accepted),
            ("wrong_size", self.wrong_size),
            ("bad_magic", self.bad_magic),
            ("bad_version", self.bad_version),
            ("reserved_bits", self.reserved_bits),
            ("not_finite", self.not_finite),
            ("bad_quality", self.bad_quality),
            ("unauthenticated", self.unauthenticated),
            ("bad_tag", self.bad_tag),
            ("unverifiable", self.unverifiable),
            ("source_not_allowed", self.source_not_allowed),
            ("out_of_range", self.out_of_range),
            ("other_sender", self.other_sender),
            ("future", self.future),
            ("too_old", self.too_old),
            ("duplicate", self.duplicate),
            ("out_of_order", self.out_of_order),
            ("time_jump", self.time_jump),
            ("position_jump", self.position_jump),
            ("unregistrable", self.unregistrable),
            ("sender_restarts", self.sender_restarts),
            ("sender_switches", self.sender_switches),
            ("reanchors", self.reanchors),
            ("ring_full", self.ring_full),
            ("socket_errors", self.socket_errors),
        ]
    }
}

/// The last accepted observation: what ordering and the jump checks compare against.
#[derive(Debug, Clone, Copy)]
struct Anchor {
    seq: u64,
    /// Offset-corrected capture time.
    t_ns: u64,
    arrival_ns: u64,
    pose: [f64; 6],
    valid: u8,
}

/// The acceptance rules and their state (the pinned sender, the last accepted observation).
#[derive(Debug, Clone)]
pub struct Validator {
    allow: Vec<IpAddr>,
    clock_offset_ns: i64,
    future_tolerance_ns: u64,
    max_age_ns: u64,
    max_translation_m: f64,
    max_rotation_rad: f64,
    configured_sender: Option<SocketAddr>,
    sender_timeout_ns: u64,
    max_time_jump_ns: u64,
    max_jump_m: f64,
    max_speed_m_s: f64,
    /// The pinned sender and when a decodable datagram last came from it.
    pinned: Option<(SocketAddr, u64)>,
    last: Option<Anchor>,
    jumps_since_accept: u64,
    counters: DropCounters,
}

impl Validator {
    /// Build from a validated configuration. `max_age_ns` is the estimator window: older
    /// observations could not be used anyway.
    pub fn new(cfg: &VisionConfig, max_age_ns: u64) -> Result<Self, (String, String)> {
        cfg.validate()?;
        let configured_sender = cfg.pinned_sender()?;
        Ok(Validator {
            allow: cfg.allowed_sources()?,
            clock_offset_ns: cfg.clock_offset_ns,
            future_tolerance_ns: cfg.future_tolerance_ns,
            max_age_ns,
            max_translation_m: cfg.max_translation_m,
            max_rotation_rad: cfg.max_rotation_rad,
            configured_sender,
            sender_timeout_ns: s_to_ns(cfg.sender_timeout_s),
            max_time_jump_ns: cfg.max_time_jump_ns,
            max_jump_m: cfg.max_jump_m,
            max_speed_m_s: cfg.max_speed_m_s,
            pinned: configured_sender.map(|a| (a, 0)),
            last: None,
            jumps_since_accept: 0,
            counters: DropCounters {
                pinned_sender: configured_sender,
                ..DropCounters::default()
            },
        })
    }

    /// The counters so far.
    pub fn counters(&self) -> &DropCounters {
        &self.counters
    }

    /// Mutable access for the shell to count what happens outside the rules (decode errors,
    /// ring overflow, socket errors).
    pub fn counters_mut(&mut self) -> &mut DropCounters {
        &mut self.counters
    }

    /// Decide about one decoded observation from `src` arriving at controller time `now_ns`.
    /// On acceptance the returned observation carries the offset-corrected capture time; on
    /// a drop the reason has already been counted.
    pub fn accept(
        &mut self,
        obs: Observation,
        src: SocketAddr,
        now_ns: u64,
    ) -> Result<Observation, DropReason> {
        if let Some((pinned, heard)) = &mut self.pinned
            && *pinned == src
        {
            *heard = now_ns;
        }
        let r = self.check(obs, src, now_ns);
        match &r {
            Ok((o, switching)) => {
                if *switching {
                    if self.pinned.is_some() {
                        self.counters.sender_switches += 1;
                    }
                    self.pinned = Some((src, now_ns));
                    self.counters.pinned_sender = Some(src);
                    self.last = None;
                    self.jumps_since_accept = 0;
                }
                if self.last.is_some_and(|a| o.seq < a.seq) {
                    self.counters.sender_restarts += 1;
                }
                if self.jumps_since_accept > 0 && !self.anchored(now_ns) {
                    self.counters.reanchors += 1;
                }
                self.jumps_since_accept = 0;
                self.last = Some(Anchor {
                    seq: o.seq,
                    t_ns: o.t_ns,
                    arrival_ns: now_ns,
                    pose: o.pose,
                    valid: o.valid,
                });
            }
            Err(reason) => {
                if matches!(
                    reason,
                    DropReason::TimeJump { .. } | DropReason::PositionJump { .. }
                ) {
                    self.jumps_since_accept += 1;
                }
                self.counters.count(reason);
            }
        }
        r.map(|(o, _)| o)
    }

    /// Whether the last accepted observation is recent enough to anchor the jump checks.
    fn anchored(&self, now_ns: u64) -> bool {
        self.last
            .is_some_and(|a| now_ns.saturating_sub(a.arrival_ns) <= self.sender_timeout_ns)
    }

    /// The checks, without side effects; `Ok((obs, true))` when `src` becomes the pinned
    /// sender on acceptance.
    fn check(
        &self,
        obs: Observation,
        src: SocketAddr,
        now_ns: u64,
    ) -> Result<(Observation, bool), DropReason> {
        if !self.allow.contains(&src.ip()) {
            return Err(DropReason::SourceNotAllowed(src.ip()));
        }
        for (i, v) in obs.pose.iter().enumerate() {
            let bound = if i < 3 {
                self.max_translation_m
            } else {
                self.max_rotation_rad
            };
            // Written so that NaN fails: only a value known to be within passes.
            let within = v.abs() <= bound;
            if obs.is_valid(i) && !within {
                return Err(DropReason::OutOfRange {
                    axis: super::AXIS_NAMES[i],
                    value: *v,
                });
            }
        }
        let switching = match self.pinned {
            None => true,
            Some((pinned, _)) if pinned == src => false,
            Some((pinned, heard))
                if self.configured_sender.is_some()
                    || now_ns.saturating_sub(heard) <= self.sender_timeout_ns =>
            {
                return Err(DropReason::OtherSender { src, pinned });
            }
            Some(_) => true,
        };
        let local = i128::from(obs.t_ns) + i128::from(self.clock_offset_ns);
        let now = i128::from(now_ns);
        if local > now + i128::from(self.future_tolerance_ns) {
            let ahead = u64::try_from(local - now).unwrap_or(u64::MAX);
            return Err(DropReason::Future {
                t_ns: obs.t_ns,
                ahead_ns: ahead,
            });
        }
        if local < 0 || now - local > i128::from(self.max_age_ns) {
            let age = u64::try_from(now - local).unwrap_or(u64::MAX);
            return Err(DropReason::TooOld { age_ns: age });
        }
        // Within [0, now + tolerance], so it fits in u64.
        let t_ns = u64::try_from(local).unwrap_or(u64::MAX);
        let obs = Observation { t_ns, ..obs };
        let Some(last) = self.last.filter(|_| !switching) else {
            return Ok((obs, switching));
        };
        if obs.seq == last.seq {
            return Err(DropReason::Duplicate { seq: obs.seq });
        }
        // Capture times must increase; a smaller sequence number with a newer capture
        // time is a restarted sender and is accepted.
        if t_ns <= last.t_ns {
            return Err(DropReason::OutOfOrder {
                seq: obs.seq,
                t_ns,
                last_seq: last.seq,
                last_t_ns: last.t_ns,
            });
        }
        if self.anchored(now_ns) {
            self.check_jumps(&obs, &last, now_ns)?;
        }
        Ok((obs, false))
    }

    fn check_jumps(&self, obs: &Observation, last: &Anchor, now_ns: u64) -> Result<(), DropReason> {
        let latency = i128::from(now_ns) - i128::from(obs.t_ns);
        let last_latency = i128::from(last.arrival_ns) - i128::from(last.t_ns);
        let change = latency - last_latency;
        if change.unsigned_abs() > u128::from(self.max_time_jump_ns) {
            return Err(DropReason::TimeJump {
                change_ns: i64::try_from(change).unwrap_or(i64::MAX),
            });
        }
        let both = obs.valid & last.valid;
        let distance_m = (0..3)
            .filter(|i| both & (1 << i) != 0)
            .map(|i| (obs.pose[i] - last.pose[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        let dt_s = ns_to_s(obs.t_ns - last.t_ns);
        let limit_m = self.max_jump_m + self.max_speed_m_s * dt_s;
        // Written so that NaN fails.
        if distance_m <= limit_m {
            Ok(())
        } else {
            Err(DropReason::PositionJump {
                distance_m,
                limit_m,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rt::clock::NS_PER_S;
    use std::net::{Ipv4Addr, SocketAddrV4};

    const LOCAL: SocketAddr = SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::LOCALHOST, 5000));
    const FORGER: SocketAddr = SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::LOCALHOST, 6000));
    const S: u64 = NS_PER_S;
    /// The camera's capture-to-arrival latency in these tests.
    const LATENCY: u64 = 40_000_000;
    /// Frame period, 15 Hz.
    const FRAME: u64 = 66_666_667;

    /// Stream `n` genuine frames from `from` (seq `seq0`.., frame period, 40 ms latency,
    /// x = 0.01 m) starting at capture time `t0`, asserting each is accepted; returns the
    /// capture time of the next frame.
    fn stream(v: &mut Validator, from: SocketAddr, seq0: u64, t0: u64, n: u64) -> u64 {
        for k in 0..n {
            let t = t0 + k * FRAME;
            let mut o = obs(seq0 + k, t);
            o.pose[0] = 0.01;
            assert_eq!(v.accept(o, from, t + LATENCY).map(|o| o.seq), Ok(seq0 + k));
        }
        t0 + n * FRAME
    }

    fn obs(seq: u64, t_ns: u64) -> Observation {
        Observation {
            seq,
            t_ns,
            pose: [0.0; 6],
            valid: 0x3f,
            quality: 1.0,
        }
    }

    fn validator(offset: i128) -> Validator {
        let offset = i64::try_from(offset).unwrap();
        let cfg = VisionConfig {
            clock_offset_ns: offset,
            ..VisionConfig::default()
        };
        Validator::new(&cfg, 60 * S).unwrap()
    }

    #[test]
    fn accepts_an_ordered_stream() {
        let mut v = validator(0);
        for k in 0..10 {
            let t = 100 * S + k * 66_000_000;
            assert!(v.accept(obs(k, t), LOCAL, t + LATENCY).is_ok());
        }
        assert_eq!(v.counters().dropped(), 0);
    }

    #[test]
    fn applies_the_clock_offset() {
        let mut v = validator(-5 * i128::from(S));
        let o = v.accept(obs(1, 105 * S), LOCAL, 100 * S).unwrap();
        assert_eq!(o.t_ns, 100 * S);
    }

    #[test]
    fn drops_the_future_beyond_tolerance() {
        let mut v = validator(0);
        assert!(
            v.accept(obs(1, 100 * S + 4_000_000), LOCAL, 100 * S)
                .is_ok()
        );
        let r = v.accept(obs(2, 100 * S + 6_000_000), LOCAL, 100 * S);
        assert_eq!(
            r,
            Err(DropReason::Future {
                t_ns: 100 * S + 6_000_000,
                ahead_ns: 6_000_000
            })
        );
        assert_eq!(v.counters().future, 1);
    }

    #[test]
    fn drops_what_is_older_than_the_window() {
        let mut v = validator(0);
        let r = v.accept(obs(1, 39 * S), LOCAL, 100 * S);
        assert_eq!(r, Err(DropReason::TooOld { age_ns: 61 * S }));
        let r = v.accept(obs(2, 1), LOCAL, 100 * S);
        assert!(matches!(r, Err(DropReason::TooOld { .. })));
        // A large negative offset cannot wrap around.
        let mut v = validator(-200 * i128::from(S));
        assert!(matches!(
            v.accept(obs(1, 100 * S), LOCAL, 100 * S),
            Err(DropReason::TooOld { .. })
        ));
        assert_eq!(v.counters().too_old, 1);
    }

    #[test]
    fn drops_duplicates_and_out_of_order() {
        let mut v = validator(0);
        assert!(v.accept(obs(5, 50 * S), LOCAL, 60 * S).is_ok());
        assert_eq!(
            v.accept(obs(5, 50 * S), LOCAL, 60 * S),
            Err(DropReason::Duplicate { seq: 5 })
        );
        assert!(matches!(
            v.accept(obs(4, 49 * S), LOCAL, 60 * S),
            Err(DropReason::OutOfOrder { .. })
        ));
        // Newer sequence but time not increasing.
        assert!(matches!(
            v.accept(obs(6, 50 * S), LOCAL, 60 * S),
            Err(DropReason::OutOfOrder { .. })
        ));
        assert!(v.accept(obs(6, 51 * S), LOCAL, 61 * S).is_ok());
        let c = v.counters();
        assert_eq!((c.duplicate, c.out_of_order), (1, 2));
    }

    #[test]
    fn a_restarted_sender_is_accepted_and_counted() {
        let mut v = validator(0);
        assert!(v.accept(obs(1000, 50 * S), LOCAL, 60 * S).is_ok());
        assert!(v.accept(obs(0, 51 * S), LOCAL, 61 * S).is_ok());
        assert_eq!(v.counters().sender_restarts, 1);
        assert!(v.accept(obs(1, 52 * S), LOCAL, 62 * S).is_ok());
    }

    #[test]
    fn drops_sources_not_allowed() {
        let mut v = validator(0);
        let other = SocketAddr::new(IpAddr::V4(Ipv4Addr::new(127, 0, 0, 2)), 5000);
        assert_eq!(
            v.accept(obs(1, 50 * S), other, 60 * S),
            Err(DropReason::SourceNotAllowed(other.ip()))
        );
        assert_eq!(v.counters().source_not_allowed, 1);
        // The rejected one did not advance the sequence state.
        assert!(v.accept(obs(1, 50 * S), LOCAL, 60 * S).is_ok());
    }

    #[test]
    fn huge_nan_and_out_of_range_values_are_dropped_and_counted() {
        let mut v = validator(0);
        let t = 50 * S;
        for (axis, value) in [
            (0, 1e300),
            (1, -1.5),
            (2, f64::INFINITY),
            (0, f64::NAN),
            (3, 4.0),
            (5, f64::NEG_INFINITY),
        ] {
            let mut o = obs(1, t);
            o.pose[axis] = value;
            let r = v.accept(o, LOCAL, t + LATENCY);
            assert!(
                matches!(r, Err(DropReason::OutOfRange { axis: a, .. }) if a == crate::vision::AXIS_NAMES[axis]),
                "{axis} {value}: {r:?}"
            );
        }
        assert_eq!(v.counters().out_of_range, 6);
        // Nothing was pinned or anchored by them.
        assert_eq!(v.counters().pinned_sender, None);
        // An axis whose bit is clear is not checked; values at the bound pass.
        let mut o = obs(1, t);
        o.valid = 0b11_1110;
        o.pose[0] = 1e300;
        o.pose[1] = 1.0;
        o.pose[4] = -std::f64::consts::PI;
        assert!(v.accept(o, LOCAL, t + LATENCY).is_ok());
    }

    #[test]
    fn the_first_sender_is_pinned_and_a_second_one_is_dropped() {
        let mut v = validator(0);
        let mut t = stream(&mut v, LOCAL, 0, 50 * S, 5);
        for k in 0..20 {
            // Forged frames stamped "now", ahead of the camera's, from another port.
            let now = t + LATENCY + k;
            let mut forged = obs(1000 + k, now);
            forged.pose[0] = -0.01;
            assert_eq!(
                v.accept(forged, FORGER, now),
                Err(DropReason::OtherSender {
                    src: FORGER,
                    pinned: LOCAL
                })
            );
            t = stream(&mut v, LOCAL, 5 + k, t, 1);
        }
        let c = v.counters();
        assert_eq!((c.other_sender, c.accepted), (20, 0));
        assert_eq!(c.pinned_sender, Some(LOCAL));
        assert_eq!(c.first_other_sender, Some(FORGER));
        assert_eq!(c.dropped(), 20);
    }

    #[test]
    fn another_sender_takes_over_only_after_the_pinned_one_is_silent() {
        let mut v = validator(0);
        let t = stream(&mut v, LOCAL, 0, 50 * S, 5);
        let last_heard = t - FRAME + LATENCY;
        // Still within the timeout: dropped.
        let early = last_heard + S - LATENCY;
        assert!(matches!(
            v.accept(obs(0, early), FORGER, early + LATENCY),
            Err(DropReason::OtherSender { .. })
        ));
        // Silent for longer than the timeout: the new sender is pinned, counted.
        let late = last_heard + S + FRAME;
        stream(&mut v, FORGER, 0, late, 3);
        let c = v.counters();
        assert_eq!((c.sender_switches, c.other_sender), (1, 1));
        assert_eq!(c.pinned_sender, Some(FORGER));
        // The old sender is now the other one.
        let t = late + 3 * FRAME;
        assert!(matches!(
            v.accept(obs(5, t), LOCAL, t + LATENCY),
            Err(DropReason::OtherSender { .. })
        ));
    }

    #[test]
    fn a_configured_sender_is_never_displaced() {
        let cfg = VisionConfig {
            pin_sender: Some(LOCAL.to_string()),
            ..VisionConfig::default()
        };
        let mut v = Validator::new(&cfg, 60 * S).unwrap();
        assert_eq!(v.counters().pinned_sender, Some(LOCAL));
        // The forger comes first, and long after the pinned sender was last heard.
        for k in 0..3 {
            let t = 50 * S + k * 10 * S;
            assert!(matches!(
                v.accept(obs(k, t), FORGER, t + LATENCY),
                Err(DropReason::OtherSender { .. })
            ));
        }
        stream(&mut v, LOCAL, 0, 90 * S, 3);
        assert_eq!(v.counters().sender_switches, 0);
    }

    #[test]
    fn a_time_jump_is_dropped_and_the_stream_goes_on() {
        let mut v = validator(0);
        let t = stream(&mut v, LOCAL, 0, 50 * S, 5);
        // Same sender, stamped at arrival: the latency drops by 40 ms.
        assert_eq!(
            v.accept(obs(5, t + LATENCY), LOCAL, t + LATENCY),
            Err(DropReason::TimeJump {
                change_ns: -(LATENCY as i64)
            })
        );
        // Within the threshold (20 ms) is jitter, not a jump.
        let mut o = obs(6, t + FRAME - 15_000_000);
        o.pose[0] = 0.01;
        assert!(v.accept(o, LOCAL, t + FRAME + LATENCY).is_ok());
        assert_eq!(v.counters().time_jump, 1);
    }

    #[test]
    fn a_position_jump_is_dropped_and_a_lasting_step_reanchors_after_the_timeout() {
        let mut v = validator(0);
        let mut t = stream(&mut v, LOCAL, 0, 50 * S, 5);
        // A 0.9 m step stays above 10 mm + 0.5 m/s · Δt for the whole 1 s timeout.
        let mut seq = 5;
        let mut dropped = 0;
        loop {
            let mut o = obs(seq, t);
            o.pose[0] = 0.91;
            let r = v.accept(o, LOCAL, t + LATENCY);
            seq += 1;
            t += FRAME;
            match r {
                Err(DropReason::PositionJump {
                    distance_m,
                    limit_m,
                }) => {
                    assert!((distance_m - 0.9).abs() < 1e-12 && distance_m > limit_m);
                    dropped += 1;
                }
                Ok(_) => break,
                Err(e) => panic!("{e}"),
            }
            assert!(dropped < 100, "never re-anchored");
        }
        // Dropped while the last accepted frame was within sender_timeout_s (1 s): 14 frames
        // of 66.67 ms.
        assert_eq!(dropped, 14);
        let c = v.counters();
        assert_eq!((c.position_jump, c.reanchors), (14, 1));
        // The new position is the anchor now.
        let mut o = obs(seq, t);
        o.pose[0] = 0.911;
        assert!(v.accept(o, LOCAL, t + LATENCY).is_ok());
    }

    #[test]
    fn movement_within_the_speed_limit_is_no_jump() {
        let mut v = validator(0);
        let t = stream(&mut v, LOCAL, 0, 50 * S, 2);
        // 40 mm after one frame is below 43 mm; 1 s later 0.4 m is below 0.51 m.
        let mut o = obs(2, t);
        o.pose[0] = 0.05;
        assert!(v.accept(o, LOCAL, t + LATENCY).is_ok());
        let mut o = obs(3, t + S);
        o.pose[0] = 0.45;
        let r = v.accept(o, LOCAL, t + S + LATENCY);
        // The anchor is 1 s old: exactly at the timeout it still anchors.
        assert!(r.is_ok(), "{r:?}");
        assert_eq!(v.counters().position_jump, 0);
    }
}
