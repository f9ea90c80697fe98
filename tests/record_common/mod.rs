//! What the platform-recording tests share: reading a recording's messages by topic, and
//! checking its setpoints against the controller's IK of the profile and the RPDO targets
//! against their counts.

use std::collections::BTreeMap;
use std::path::Path;

use intersync::config::FirmwareConfig;
use intersync::motion::{Profile, Ramped};
use intersync::record::channels::SetpointMsg;

/// A recording's messages by topic (JSON values, in file order).
pub type Recorded = BTreeMap<String, Vec<serde_json::Value>>;

pub fn messages(path: &Path) -> Recorded {
    let bytes = std::fs::read(path).unwrap();
    let mut out = Recorded::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        out.entry(m.channel.topic.clone()).or_default().push(v);
    }
    out
}

/// The messages of `topic` as `T` (none when the channel has none).
pub fn parse<T: serde::de::DeserializeOwned>(all: &Recorded, topic: &str) -> Vec<T> {
    all.get(topic)
        .map(|v| {
            v.iter()
                .map(|m| serde_json::from_value(m.clone()).unwrap())
                .collect()
        })
        .unwrap_or_default()
}

/// Checks that every setpoint from `profile_start_ns` on (and before the profile's end) is
/// the IK of `profile` at its time since then, on the cycle grid, and that every setpoint's
/// RPDO targets are its counts; returns how many were checked against the IK.
pub fn check_setpoints(
    cfg: &FirmwareConfig,
    profile: &Ramped,
    setpoints: &[SetpointMsg],
    profile_start_ns: u64,
) -> usize {
    let period_ns = cfg.rt.period_ns();
    let end_s = profile.duration_s().unwrap_or(f64::INFINITY);
    let mut checked = 0;
    for s in setpoints.iter().filter(|s| s.t_ns >= profile_start_ns) {
        assert_eq!(
            (s.t_ns - profile_start_ns) % period_ns,
            0,
            "on the cycle grid"
        );
        let t_s = (s.t_ns - profile_start_ns) as f64 * 1e-9;
        if t_s < end_s {
            let q = cfg.platform.inverse(&profile.pose_at(t_s)).unwrap();
            for (i, (got, want)) in s.position.iter().zip(q).enumerate() {
                assert!(
                    (got - want).abs() < 1e-9,
                    "leg {i} at profile t = {t_s} s: {got} vs IK {want}"
                );
            }
            checked += 1;
        }
    }
    let csp = &cfg.can.canopen_csp;
    for s in setpoints {
        let want: [i32; 6] = std::array::from_fn(|i| {
            ((s.position[i] * csp.counts_per_unit[i]).round() + f64::from(csp.offset_counts[i]))
                as i32
        });
        assert_eq!(
            s.target_counts,
            Some(want),
            "the RPDO targets are the counts"
        );
    }
    checked
}
