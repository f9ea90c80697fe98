//! The `[vision]` configuration section: where observations arrive and which to accept.
//!
//! Owns the keys, their defaults and their validation (key path relative to the section and
//! the reason). Parsing the addresses is done here once, so the ingest shell can rely on it.

use serde::{Deserialize, Serialize};
use std::net::{IpAddr, SocketAddr};

/// Vision ingest configuration. Every key has a default; unknown keys are an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisionConfig {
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
}

impl Default for VisionConfig {
    fn default() -> Self {
        VisionConfig {
            listen: "127.0.0.1:47800".to_string(),
            allow_sources: vec!["127.0.0.1".to_string()],
            clock_offset_ns: 0,
            ring_capacity: 1024,
            future_tolerance_ns: 5_000_000,
            poll_interval_ms: 50,
        }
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
        if self.future_tolerance_ns > 1_000_000_000 {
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
        Ok(())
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
    }
}
