//! The estimator's end-to-end latency on loopback (`intersync bench estimator`): the
//! estimator service on an ephemeral 127.0.0.1 port, fed real UDP datagrams of a noisy sine
//! from this thread, stopped once the last one had time to be published; its summary holds
//! the publication − arrival latencies.

use std::time::Duration;

use thiserror::Error;

use crate::estimator::EstimatorConfig;
use crate::estimator::service::{EstimatorService, ServiceError, ServiceSummary};
use crate::rt::clock::monotonic_ns;
use crate::vision::config::VisionConfig;
use crate::vision::sender::{SineStream, send_sine};

/// The bench's stream: 200 datagrams/s of a 1 Hz, 25 mm sine on z with 1 mm noise on every
/// axis (the estimator locks after two cycles); `duration_s` is set per run.
pub const STREAM: SineStream = SineStream {
    rate_hz: 200.0,
    duration_s: 0.0,
    frequency_hz: 1.0,
    amplitude: 0.025,
    noise: 0.001,
    axis: 2,
    seed: 1,
};
/// The latency target at p99, ns.
pub const TARGET_P99_NS: u64 = 1_000_000;
/// Longest accepted stream, s.
pub const MAX_S: f64 = 600.0;
/// Time left after the last datagram for the estimator thread to publish it.
const DRAIN: Duration = Duration::from_millis(50);

/// Why the loopback run failed: the machine's sockets or threads.
#[derive(Debug, Error)]
pub enum LoopbackError {
    #[error("estimator service: {0}")]
    Service(#[from] ServiceError),
    #[error("estimator service: no ingest socket")]
    NoSocket,
    #[error("loopback sender: {0}")]
    Sender(#[from] std::io::Error),
}

/// The vision and estimator configs of a loopback run: listening on an ephemeral 127.0.0.1
/// port that accepts only 127.0.0.1, and a rate limit that lets `stream` through.
pub fn loopback_configs(
    vision: &VisionConfig,
    estimator: &EstimatorConfig,
    stream: &SineStream,
) -> (VisionConfig, EstimatorConfig) {
    (
        VisionConfig {
            listen: "127.0.0.1:0".into(),
            allow_sources: vec!["127.0.0.1".into()],
            ..vision.clone()
        },
        EstimatorConfig {
            max_rate_hz: estimator.max_rate_hz.max(stream.rate_hz * 1.25),
            ..estimator.clone()
        },
    )
}

/// Runs the service on an ephemeral loopback port and sends `stream` to it from this thread.
pub fn run_loopback(
    vision: &VisionConfig,
    estimator: &EstimatorConfig,
    stream: &SineStream,
) -> Result<ServiceSummary, LoopbackError> {
    let (vision, estimator) = loopback_configs(vision, estimator, stream);
    let log = (stream.rate_hz * stream.duration_s).ceil() as usize + 16;
    let svc = EstimatorService::spawn(&vision, &estimator, monotonic_ns, log)?;
    let addr = svc.local_addr().ok_or(LoopbackError::NoSocket)?;
    send_sine(stream, addr, monotonic_ns)?;
    std::thread::sleep(DRAIN);
    Ok(svc.stop()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_configs_listen_on_loopback_and_let_the_stream_through() {
        let vision = VisionConfig {
            listen: "0.0.0.0:5005".into(),
            allow_sources: vec!["10.0.0.2".into()],
            ..VisionConfig::default()
        };
        let slow = EstimatorConfig {
            max_rate_hz: 100.0,
            ..EstimatorConfig::default()
        };
        let (v, e) = loopback_configs(&vision, &slow, &STREAM);
        assert_eq!(v.listen, "127.0.0.1:0");
        assert_eq!(v.allow_sources, ["127.0.0.1"]);
        assert_eq!(e.max_rate_hz, 250.0);
        let fast = EstimatorConfig {
            max_rate_hz: 1000.0,
            ..EstimatorConfig::default()
        };
        assert_eq!(
            loopback_configs(&vision, &fast, &STREAM).1.max_rate_hz,
            1000.0
        );
    }

    #[test]
    fn a_short_stream_reaches_the_estimator() {
        let stream = SineStream {
            duration_s: 0.2,
            ..STREAM
        };
        let s = run_loopback(
            &VisionConfig::default(),
            &EstimatorConfig::default(),
            &stream,
        )
        .unwrap();
        assert!(s.ingest.accepted > 0, "{:?}", s.ingest);
        assert!(!s.latency.is_empty());
    }
}
