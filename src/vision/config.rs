//! The `[vision]` configuration section: where observations arrive and which to accept.
//!
//! Owns the keys, their defaults and their validation (key path relative to the section and
//! the reason). Parsing the addresses is done here once, so the ingest shell can rely on it.

use crate::rt::clock::NS_PER_S;
use serde::{Deserialize, Serialize};
use std::net::{IpAddr, SocketAddr};

/// Vision ingest configuration. Every key has a default; unknown keys are an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisionConfig {
    /// Where observations come from: `sim`, the simulated camera (the embedded default;
    /// its model is the simulator's `[camera]`), or `udp`, a real tracker's datagrams.
    pub backend: crate::peer::PeerBackend,
    /// UDP address the ingest thread binds, `host:port`.
    pub listen: String,
    /// Source IP addresses accepted; datagrams from any other address are dropped and counted.
    pub allow_sources: Vec<String>,
    /// Added to every datagram's capture time to put it on the controller's CLOCK_MONOTONIC
    /// (non-zero for a tracker on another host).
    pub clock_offset_ns: i64,
    /// Capacity of the SPSC ring between the ingest and estimator threads, in observations.
    pub ring_capacity: usize,
    /// How far in the future (after the offset) a capture time may be before it is dropped.
    pub future_tolerance_ns: u64,
    /// Socket read timeout: how often the ingest thread checks its stop flag.
    pub poll_interval_ms: u64,
    /// Largest |x|, |y|, |z| of a valid axis, m; beyond it the observation is dropped
    /// (`out_of_range`). 1 m holds any marker of a bench-top surgical workspace.
    pub max_translation_m: f64,
    /// Largest |roll|, |pitch|, |yaw| of a valid axis, rad (π: any angle the tracker reports
    /// in (−π, π]).
    pub max_rotation_rad: f64,
    /// The one sender (`host:port`) accepted. Unset: the first sender that passes the other
    /// checks is pinned. Either way datagrams from any other address or port are dropped
    /// (`other_sender`).
    pub pin_sender: Option<String>,
    /// With no `pin_sender`, another sender replaces the pinned one only after the pinned one
    /// has sent nothing decodable for this long, s (`sender_switches`). The same silence,
    /// or this long without an accepted observation, re-anchors the jump checks.
    pub sender_timeout_s: f64,
    /// Largest change of the capture-to-arrival latency between successive accepted
    /// observations, ns; a larger one is a time jump (`time_jump`), e.g. frames stamped
    /// "now" among a camera's that carry its latency.
    pub max_time_jump_ns: u64,
    /// A position jump (`position_jump`): the marker moved more than
    /// `max_jump_m + max_speed_m_s · Δt` (translation, m) since the last accepted observation.
    pub max_jump_m: f64,
    /// See `max_jump_m`, m/s.
    pub max_speed_m_s: f64,
    /// File holding the HMAC-SHA256 key (hex, at least 32 bytes). Set: only version-2
    /// datagrams with a good tag are accepted. Unset: version 2 is refused.
    pub hmac_key_file: Option<String>,
    /// Camera-to-arm registration, from the config's `[registration]` section (not a
    /// `[vision]` key; identity without one).
    #[serde(skip)]
    pub registration: crate::vision::registration::Registration,
}

impl Default for VisionConfig {
    fn default() -> Self {
        VisionConfig {
            backend: crate::peer::PeerBackend::Sim,
            listen: "127.0.0.1:47800".to_string(),
            allow_sources: vec!["127.0.0.1".to_string()],
            clock_offset_ns: 0,
            ring_capacity: 1024,
            future_tolerance_ns: 5_000_000,
            poll_interval_ms: 50,
            max_translation_m: 1.0,
            max_rotation_rad: std::f64::consts::PI,
            pin_sender: None,
            sender_timeout_s: 1.0,
            max_time_jump_ns: 20_000_000,
            max_jump_m: 0.01,
            max_speed_m_s: 0.5,
            hmac_key_file: None,
            registration: Default::default(),
        }
    }
}

/// `Err((key, reason))` unless `lo < v <= hi` (NaN fails).
fn in_range(key: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), (String, String)> {
    if v > lo && v <= hi {
        Ok(())
    } else {
        Err((key.into(), format!("{v} {unit} is outside ({lo}, {hi}]")))
    }
}

/// Largest accepted ring capacity (observations).
pub const MAX_RING_CAPACITY: usize = 1 << 20;

impl VisionConfig {
    /// Check every key; on failure return (key path relative to the section, reason).
    pub fn validate(&self) -> Result<(), (String, String)> {
        self.listen_addr()?;
        self.allowed_sources()?;
        if self.ring_capacity < 2 || self.ring_capacity > MAX_RING_CAPACITY {
            return Err((
                "ring_capacity".into(),
                format!("{} is outside 2..={MAX_RING_CAPACITY}", self.ring_capacity),
            ));
        }
        if self.future_tolerance_ns > NS_PER_S {
            return Err((
                "future_tolerance_ns".into(),
                format!("{} ns is more than 1 s", self.future_tolerance_ns),
            ));
        }
        if self.poll_interval_ms == 0 || self.poll_interval_ms > 1000 {
            return Err((
                "poll_interval_ms".into(),
                format!("{} is outside 1..=1000", self.poll_interval_ms),
            ));
        }
        in_range("max_translation_m", self.max_translation_m, 0.0, 10.0, "m")?;
        let tau = std::f64::consts::TAU;
        in_range("max_rotation_rad", self.max_rotation_rad, 0.0, tau, "rad")?;
        in_range("sender_timeout_s", self.sender_timeout_s, 0.0, 60.0, "s")?;
        in_range("max_jump_m", self.max_jump_m, 0.0, 1.0, "m")?;
        in_range("max_speed_m_s", self.max_speed_m_s, 0.0, 10.0, "m/s")?;
        if self.max_time_jump_ns == 0 || self.max_time_jump_ns > NS_PER_S {
            return Err((
                "max_time_jump_ns".into(),
                format!("{} is outside 1..=1000000000", self.max_time_jump_ns),
            ));
        }
        if let Some(pin) = self.pinned_sender()?
            && !self.allowed_sources()?.contains(&pin.ip())
        {
            return Err((
                "pin_sender".into(),
                format!("{pin} is not in allow_sources"),
            ));
        }
        if self.hmac_key_file.as_deref().is_some_and(str::is_empty) {
            return Err(("hmac_key_file".into(), "is empty".into()));
        }
        Ok(())
    }

    /// The parsed `pin_sender`, if set.
    pub fn pinned_sender(&self) -> Result<Option<SocketAddr>, (String, String)> {
        self.pin_sender
            .as_deref()
            .map(|s| {
                s.parse::<SocketAddr>().map_err(|e| {
                    (
                        "pin_sender".to_string(),
                        format!("`{s}` is not an address `host:port`: {e}"),
                    )
                })
            })
            .transpose()
    }

    /// The parsed listen address.
    pub fn listen_addr(&self) -> Result<SocketAddr, (String, String)> {
        self.listen.parse().map_err(|e| {
            (
                "listen".to_string(),
                format!("`{}` is not an address `host:port`: {e}", self.listen),
            )
        })
    }

    /// The parsed allow-list (at least one address).
    pub fn allowed_sources(&self) -> Result<Vec<IpAddr>, (String, String)> {
        if self.allow_sources.is_empty() {
            return Err((
                "allow_sources".into(),
                "is empty: no observation could be accepted".into(),
            ));
        }
        self.allow_sources
            .iter()
            .enumerate()
            .map(|(i, s)| {
                s.parse::<IpAddr>().map_err(|e| {
                    (
                        format!("allow_sources[{i}]"),
                        format!("`{s}` is not an IP address: {e}"),
                    )
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        let c = VisionConfig::default();
        assert_eq!(c.validate(), Ok(()));
        assert_eq!(c.listen_addr().unwrap().port(), 47800);
    }

    #[test]
    fn unknown_keys_are_rejected_and_missing_keys_default() {
        let c: VisionConfig = serde_json::from_str(r#"{"clock_offset_ns": -5}"#).unwrap();
        assert_eq!(c.clock_offset_ns, -5);
        assert_eq!(c.ring_capacity, 1024);
        let e = serde_json::from_str::<VisionConfig>(r#"{"ring_size": 5}"#).unwrap_err();
        assert!(e.to_string().contains("ring_size"), "{e}");
    }

    #[test]
    fn bad_values_name_their_key() {
        let key = |c: VisionConfig| c.validate().unwrap_err().0;
        assert_eq!(
            key(VisionConfig {
                listen: "nowhere".into(),
                ..Default::default()
            }),
            "listen"
        );
        assert_eq!(
            key(VisionConfig {
                allow_sources: vec!["127.0.0.1".into(), "10.0.0.300".into()],
                ..Default::default()
            }),
            "allow_sources[1]"
        );
        assert_eq!(
            key(VisionConfig {
                allow_sources: vec![],
                ..Default::default()
            }),
            "allow_sources"
        );
        assert_eq!(
            key(VisionConfig {
                ring_capacity: 1,
                ..Default::default()
            }),
            "ring_capacity"
        );
        assert_eq!(
            key(VisionConfig {
                future_tolerance_ns: 2_000_000_000,
                ..Default::default()
            }),
            "future_tolerance_ns"
        );
        assert_eq!(
            key(VisionConfig {
                poll_interval_ms: 0,
                ..Default::default()
            }),
            "poll_interval_ms"
        );
        for (k, c) in [
            (
                "max_translation_m",
                VisionConfig {
                    max_translation_m: f64::NAN,
                    ..Default::default()
                },
            ),
            (
                "max_rotation_rad",
                VisionConfig {
                    max_rotation_rad: 0.0,
                    ..Default::default()
                },
            ),
            (
                "sender_timeout_s",
                VisionConfig {
                    sender_timeout_s: f64::INFINITY,
                    ..Default::default()
                },
            ),
            (
                "max_jump_m",
                VisionConfig {
                    max_jump_m: -1.0,
                    ..Default::default()
                },
            ),
            (
                "max_speed_m_s",
                VisionConfig {
                    max_speed_m_s: 11.0,
                    ..Default::default()
                },
            ),
            (
                "max_time_jump_ns",
                VisionConfig {
                    max_time_jump_ns: 0,
                    ..Default::default()
                },
            ),
            (
                "pin_sender",
                VisionConfig {
                    pin_sender: Some("127.0.0.1".into()),
                    ..Default::default()
                },
            ),
            (
                "pin_sender",
                VisionConfig {
                    pin_sender: Some("10.0.0.1:5000".into()),
                    ..Default::default()
                },
            ),
            (
                "hmac_key_file",
                VisionConfig {
                    hmac_key_file: Some(String::new()),
                    ..Default::default()
                },
            ),
        ] {
            assert_eq!(key(c), k);
        }
    }
}
