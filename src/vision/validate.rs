//! Stateful acceptance of decoded observations, with one counter per drop reason.
//!
//! Owns the rules that decide whether an observation may reach the estimator: the source
//! allow-list, the clock offset of a tracker on another host, the future and age limits, and
//! sequence-number ordering. Pure: the current time is a parameter. The ingest thread owns a
//! [`Validator`] and publishes its [`DropCounters`].

use super::Observation;
use super::config::VisionConfig;
use super::datagram::DatagramError;
use serde::Serialize;
use std::net::IpAddr;
use thiserror::Error;

/// Why an observation was not delivered. Each reason has a counter in [`DropCounters`].
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum DropReason {
    #[error("undecodable datagram: {0}")]
    Datagram(#[from] DatagramError),
    #[error("source {0} is not in vision.allow_sources")]
    SourceNotAllowed(IpAddr),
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
}

/// Counts of what the ingest path received, delivered and dropped, by reason.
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
    pub source_not_allowed: u64,
    pub future: u64,
    pub too_old: u64,
    pub duplicate: u64,
    pub out_of_order: u64,
    /// Accepted observations whose sequence number went backwards with a newer capture time
    /// (the sender restarted); not a drop.
    pub sender_restarts: u64,
    /// Valid observations lost because the ring was full.
    pub ring_full: u64,
    /// Socket read errors other than the poll timeout.
    pub socket_errors: u64,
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
            DropReason::SourceNotAllowed(_) => &mut self.source_not_allowed,
            DropReason::Future { .. } => &mut self.future,
            DropReason::TooOld { .. } => &mut self.too_old,
            DropReason::Duplicate { .. } => &mut self.duplicate,
            DropReason::OutOfOrder { .. } => &mut self.out_of_order,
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
            + self.source_not_allowed
            + self.future
            + self.too_old
            + self.duplicate
            + self.out_of_order
            + self.ring_full
    }
}

/// The acceptance rules and their state (the last accepted sequence number and time).
#[derive(Debug, Clone)]
pub struct Validator {
    allow: Vec<IpAddr>,
    clock_offset_ns: i64,
    future_tolerance_ns: u64,
    max_age_ns: u64,
    last: Option<(u64, u64)>,
    counters: DropCounters,
}

impl Validator {
    /// Build from a validated configuration. `max_age_ns` is the estimator window: older
    /// observations could not be used anyway.
    pub fn new(cfg: &VisionConfig, max_age_ns: u64) -> Result<Self, (String, String)> {
        cfg.validate()?;
        Ok(Validator {
            allow: cfg.allowed_sources()?,
            clock_offset_ns: cfg.clock_offset_ns,
            future_tolerance_ns: cfg.future_tolerance_ns,
            max_age_ns,
            last: None,
            counters: DropCounters::default(),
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

    /// Decide about one decoded observation from `src` at controller time `now_ns`. On
    /// acceptance the returned observation carries the offset-corrected capture time; on a drop
    /// the reason has already been counted.
    pub fn accept(
        &mut self,
        obs: Observation,
        src: IpAddr,
        now_ns: u64,
    ) -> Result<Observation, DropReason> {
        let r = self.check(obs, src, now_ns);
        match &r {
            Ok(o) => {
                if self.last.is_some_and(|(last_seq, _)| o.seq < last_seq) {
                    self.counters.sender_restarts += 1;
                }
                self.last = Some((o.seq, o.t_ns));
            }
            Err(reason) => self.counters.count(reason),
        }
        r
    }

    fn check(&self, obs: Observation, src: IpAddr, now_ns: u64) -> Result<Observation, DropReason> {
        if !self.allow.contains(&src) {
            return Err(DropReason::SourceNotAllowed(src));
        }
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
        if let Some((last_seq, last_t)) = self.last {
            if obs.seq == last_seq {
                return Err(DropReason::Duplicate { seq: obs.seq });
            }
            // Capture times must increase; a smaller sequence number with a newer capture
            // time is a restarted sender and is accepted.
            if t_ns <= last_t {
                return Err(DropReason::OutOfOrder {
                    seq: obs.seq,
                    t_ns,
                    last_seq,
                    last_t_ns: last_t,
                });
            }
        }
        Ok(Observation { t_ns, ..obs })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::Ipv4Addr;

    const LOCAL: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);
    const S: u64 = 1_000_000_000;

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
            assert!(
                v.accept(obs(k, 100 * S + k * 66_000_000), LOCAL, 101 * S)
                    .is_ok()
            );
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
        assert!(v.accept(obs(6, 51 * S), LOCAL, 60 * S).is_ok());
        let c = v.counters();
        assert_eq!((c.duplicate, c.out_of_order), (1, 2));
    }

    #[test]
    fn a_restarted_sender_is_accepted_and_counted() {
        let mut v = validator(0);
        assert!(v.accept(obs(1000, 50 * S), LOCAL, 60 * S).is_ok());
        assert!(v.accept(obs(0, 51 * S), LOCAL, 60 * S).is_ok());
        assert_eq!(v.counters().sender_restarts, 1);
        assert!(v.accept(obs(1, 52 * S), LOCAL, 60 * S).is_ok());
    }

    #[test]
    fn drops_sources_not_allowed() {
        let mut v = validator(0);
        let other = IpAddr::V4(Ipv4Addr::new(127, 0, 0, 2));
        assert_eq!(
            v.accept(obs(1, 50 * S), other, 60 * S),
            Err(DropReason::SourceNotAllowed(other))
        );
        assert_eq!(v.counters().source_not_allowed, 1);
        // The rejected one did not advance the sequence state.
        assert!(v.accept(obs(1, 50 * S), LOCAL, 60 * S).is_ok());
    }
}
