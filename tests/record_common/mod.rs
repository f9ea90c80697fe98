//! What the platform-recording tests share: reading a recording's messages by topic, and
//! checking its setpoints against the controller's IK of the profile (with the rate
//! limiter's bounded catch-up after skipped deadlines) and the RPDO targets against their
//! counts.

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

/// Deadlines the loop skipped between consecutive setpoints (it counts each one as a
/// missed deadline): the setpoints' times step by one period otherwise.
#[allow(dead_code)] // not every test that includes this module runs on a real clock
pub fn skipped_deadlines(setpoints: &[SetpointMsg], period_ns: u64) -> u64 {
    setpoints
        .windows(2)
        .map(|w| (w[1].t_ns - w[0].t_ns) / period_ns - 1)
        .sum()
}

/// Checks that every setpoint from `profile_start_ns` on (and before the profile's end) is
/// the IK of `profile` at its time since then, on the cycle grid, and that every setpoint's
/// RPDO targets are its counts; returns how many were checked against the IK.
///
/// After skipped deadlines (a late or overrun cycle; the loop counts them) the IK jumps by
/// the travel over the gap, and the rate limiter spreads that step over the next cycles
/// (CSP drives interpolate each target over one period: a jump there is a velocity step).
/// So right after a gap a setpoint may be off the IK, by no more than the jump asked for
/// and only until the catch-up within the acceleration limit is over; everywhere else it
/// is the IK exactly. A failure names the gap and the deadlines skipped so far.
pub fn check_setpoints(
    cfg: &FirmwareConfig,
    profile: &Ramped,
    setpoints: &[SetpointMsg],
    profile_start_ns: u64,
) -> usize {
    let period_ns = cfg.rt.period_ns();
    let end_s = profile.duration_s().unwrap_or(f64::INFINITY);
    let a_max = cfg.limits.max_acceleration_per_s2;
    let mut checked = 0;
    let mut skipped = 0;
    // The catch-up under way: (the gap's end, until when, the largest jump asked for).
    let mut catch_up: Option<(u64, u64, f64)> = None;
    for (k, s) in setpoints.iter().enumerate() {
        if s.t_ns < profile_start_ns {
            continue;
        }
        assert_eq!(
            (s.t_ns - profile_start_ns) % period_ns,
            0,
            "on the cycle grid"
        );
        let t_s = (s.t_ns - profile_start_ns) as f64 * 1e-9;
        if t_s >= end_s {
            continue;
        }
        let q = cfg.platform.inverse(&profile.pose_at(t_s)).unwrap();
        let gap = k
            .checked_sub(1)
            .map_or(0, |j| (s.t_ns - setpoints[j].t_ns) / period_ns - 1);
        if gap > 0 {
            skipped += gap;
            let last = setpoints[k - 1].position;
            let jump = (0..6).map(|i| (q[i] - last[i]).abs()).fold(0.0, f64::max);
            let jump = catch_up.map_or(jump, |(_, _, j)| jump.max(j));
            // bang-bang over the jump takes 2·√(jump/a); twice that, and three periods
            let took = 4.0 * (jump / a_max).sqrt() + 3.0 * period_ns as f64 * 1e-9;
            catch_up = Some((s.t_ns, s.t_ns + (took * 1e9) as u64, jump));
        }
        for (i, (got, want)) in s.position.iter().zip(q).enumerate() {
            let lag = (got - want).abs();
            if lag < 1e-9 {
                continue;
            }
            let Some((from, jump)) = catch_up
                .filter(|&(_, until, _)| s.t_ns <= until)
                .map(|(from, _, jump)| (from, jump))
            else {
                panic!(
                    "leg {i} at profile t = {t_s} s: {got} vs IK {want}, and no catch-up \
                     after skipped deadlines under way (last gap ended at {:?} ns; {skipped} \
                     deadlines skipped in the profile so far)",
                    catch_up.map(|(from, _, _)| from)
                );
            };
            assert!(
                lag <= jump + 1e-9,
                "leg {i} at profile t = {t_s} s: {got} vs IK {want}, lagging more than \
                 the jump {jump} asked for after the deadlines skipped before {from} ns \
                 ({skipped} skipped in the profile so far)"
            );
        }
        checked += 1;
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
