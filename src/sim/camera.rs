//! The simulated stereo camera: samples the marker's true pose at a frame rate with timing
//! jitter, adds measurement noise, drops frames, and delivers real observation datagrams
//! over UDP after a latency, exactly as the tracker on the box would.
//!
//! [`CameraModel`] is pure (seeded, time in, observation out); [`spawn`] is the thread.

use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

use crate::counters::Counter;
use crate::estimator::montecarlo::gaussian;
use crate::kinematics::Pose;
use crate::rt::clock::{Clock, s_to_ns, s_to_signed_ns};
use crate::vision::datagram::encode;
use crate::vision::registration::Registration;
use crate::vision::{ALL_AXES_VALID, Observation};

/// The simulated camera: the simulator's `[camera]` (it runs when `vision.backend = "sim"`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub fps: f64,
    /// Standard deviation of the position noise per axis.
    pub noise_m: f64,
    /// Standard deviation of the orientation noise per axis.
    pub noise_rad: f64,
    /// Standard deviation of the capture-time jitter around the nominal frame time.
    pub jitter_s: f64,
    /// Fraction of frames lost (no detection).
    pub drop_fraction: f64,
    /// Capture-to-send delay (image processing, stereo matching).
    pub latency_s: f64,
    pub seed: u64,
    /// How far the camera really sits from where `[registration]` puts it (a pose in the
    /// base frame: x, y, z m; roll, pitch, yaw rad; default zero): a registration error.
    pub mount_error: [f64; 6],
    /// Where the camera is mounted: the registration moved by `mount_error` (set from the
    /// firmware config's `[registration]` when the settings load, not a `[camera]` key;
    /// identity without one).
    #[serde(skip)]
    pub mount: Registration,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            fps: 15.0,
            noise_m: 0.001,
            noise_rad: 0.005,
            jitter_s: 0.002,
            drop_fraction: 0.1,
            latency_s: 0.04,
            seed: 7,
            mount_error: [0.0; 6],
            mount: Registration::default(),
        }
    }
}

impl CameraConfig {
    pub fn validate(&self) -> Result<(), (String, String)> {
        let bad = |k: &str, r: String| Err((k.to_string(), r));
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 1000.0) {
            return bad("fps", format!("must be in (0, 1000], got {}", self.fps));
        }
        for (k, v) in [
            ("noise_m", self.noise_m),
            ("noise_rad", self.noise_rad),
            ("jitter_s", self.jitter_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(k, format!("must be ≥ 0, got {v}"));
            }
        }
        if !(0.0..1.0).contains(&self.drop_fraction) {
            return bad(
                "drop_fraction",
                format!("must be in [0, 1), got {}", self.drop_fraction),
            );
        }
        if self.jitter_s * 3.0 >= 0.5 / self.fps {
            return bad(
                "jitter_s",
                format!(
                    "3σ must stay under half a frame ({:.4} s), got {}",
                    0.5 / self.fps,
                    self.jitter_s
                ),
            );
        }
        if let Some(v) = self
            .mount_error
            .iter()
            .find(|v| !(v.is_finite() && v.abs() <= 1.0))
        {
            return bad(
                "mount_error",
                format!("each component must be within ±1 (m or rad), got {v}"),
            );
        }
        if !(self.latency_s.is_finite() && self.latency_s >= 0.0 && self.latency_s < 1.0 / self.fps)
        {
            return bad(
                "latency_s",
                format!(
                    "must be in [0, {:.4}) s (one frame), got {}",
                    1.0 / self.fps,
                    self.latency_s
                ),
            );
        }
        Ok(())
    }
}

/// One frame's fate: when it is captured, and whether the marker was detected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraFrame {
    pub capture_ns: u64,
    pub detected: bool,
}

/// The camera's noise and timing, seeded and deterministic.
#[derive(Debug, Clone)]
pub struct CameraModel {
    cfg: CameraConfig,
    rng: ChaCha8Rng,
    seq: u64,
}

impl CameraModel {
    pub fn new(cfg: &CameraConfig) -> CameraModel {
        CameraModel {
            cfg: cfg.clone(),
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            seq: 0,
        }
    }

    /// Frame `k` of a camera started at `start_ns`.
    pub fn frame(&mut self, start_ns: u64, k: u64) -> CameraFrame {
        let nominal = start_ns + s_to_ns(k as f64 / self.cfg.fps);
        let jitter = s_to_signed_ns(gaussian(&mut self.rng) * self.cfg.jitter_s);
        let detected = self.rng.random::<f64>() >= self.cfg.drop_fraction;
        CameraFrame {
            capture_ns: nominal.saturating_add_signed(jitter),
            detected,
        }
    }

    /// The observation of `truth` captured at `capture_ns`, with measurement noise, in the
    /// camera's frame (its mount; the base frame without a registration).
    pub fn observe(&mut self, capture_ns: u64, truth: &Pose) -> Observation {
        let t = self.cfg.mount.camera_pose_of(&truth.to_array());
        let pose = std::array::from_fn(|i| {
            let sigma = if i < 3 {
                self.cfg.noise_m
            } else {
                self.cfg.noise_rad
            };
            t[i] + sigma * gaussian(&mut self.rng)
        });
        self.seq += 1;
        Observation {
            seq: self.seq,
            t_ns: capture_ns,
            pose,
            valid: ALL_AXES_VALID,
            quality: 1.0,
        }
    }

    pub fn latency_ns(&self) -> u64 {
        s_to_ns(self.cfg.latency_s)
    }
}

/// The running camera thread.
pub struct CameraThread {
    stop: Arc<AtomicBool>,
    sent: Arc<Counter>,
    handle: JoinHandle<std::io::Result<()>>,
}

impl CameraThread {
    /// Whether the thread has ended (it only ends on `stop` or a socket error).
    pub fn is_finished(&self) -> bool {
        self.handle.is_finished()
    }

    /// Stops the camera; returns how many datagrams it sent.
    pub fn stop(self) -> std::io::Result<u64> {
        self.stop.store(true, Ordering::Release);
        self.handle
            .join()
            .map_err(|_| std::io::Error::other("camera thread panicked"))??;
        Ok(self.sent.get())
    }
}

/// Starts a camera that captures `truth(capture_ns)` from `start_ns` on and sends each
/// detection to `dest` after the configured latency.
pub fn spawn<C, T>(
    cfg: &CameraConfig,
    clock: C,
    start_ns: u64,
    dest: SocketAddr,
    truth: T,
) -> std::io::Result<CameraThread>
where
    C: Clock + 'static,
    T: Fn(u64) -> Pose + Send + 'static,
{
    let socket = UdpSocket::bind(if dest.is_ipv4() {
        "0.0.0.0:0"
    } else {
        "[::]:0"
    })?;
    socket.connect(dest)?;
    let mut model = CameraModel::new(cfg);
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(Counter::new());
    let (stop_flag, sent_count) = (stop.clone(), sent.clone());
    let handle = std::thread::Builder::new()
        .name("sim-camera".into())
        .spawn(move || {
            let latency = model.latency_ns();
            for k in 0.. {
                if stop_flag.load(Ordering::Acquire) {
                    return Ok(());
                }
                let frame = model.frame(start_ns, k);
                clock.sleep_until(frame.capture_ns);
                if !frame.detected {
                    continue;
                }
                let obs = model.observe(frame.capture_ns, &truth(frame.capture_ns));
                clock.sleep_until(frame.capture_ns + latency);
                // Loopback UDP to a listening ingest: a refused send means it has stopped.
                if socket.send(&encode(&obs)).is_ok() {
                    sent_count.incr();
                }
            }
            Ok(())
        })?;
    Ok(CameraThread { stop, sent, handle })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rt::clock::{NS_PER_S, ns_to_s};

    #[test]
    fn frames_keep_the_rate_and_drop_about_the_configured_fraction() {
        let cfg = CameraConfig::default();
        let mut m = CameraModel::new(&cfg);
        let frames: Vec<CameraFrame> = (0..15_000).map(|k| m.frame(NS_PER_S, k)).collect();
        let dropped = frames.iter().filter(|f| !f.detected).count() as f64 / frames.len() as f64;
        assert!((dropped - 0.1).abs() < 0.01, "{dropped}");
        let span = ns_to_s(frames.last().unwrap().capture_ns - frames[0].capture_ns);
        assert!((span - 14_999.0 / 15.0).abs() < 0.01, "{span}");
        let jitter: Vec<f64> = frames
            .iter()
            .enumerate()
            .map(|(k, f)| ns_to_s(f.capture_ns) - 1.0 - k as f64 / 15.0)
            .collect();
        let rms = (jitter.iter().map(|j| j * j).sum::<f64>() / jitter.len() as f64).sqrt();
        assert!((rms - 0.002).abs() < 2e-4, "{rms}");
    }

    #[test]
    fn observations_are_the_truth_plus_noise_of_the_configured_size() {
        let cfg = CameraConfig::default();
        let mut m = CameraModel::new(&cfg);
        let truth = Pose {
            x: 0.01,
            y: -0.02,
            yaw: 0.1,
            ..Pose::ZERO
        };
        let obs: Vec<Observation> = (0..20_000).map(|k| m.observe(k, &truth)).collect();
        for (axis, sigma) in [(0, 0.001), (1, 0.001), (5, 0.005)] {
            let e: Vec<f64> = obs
                .iter()
                .map(|o| o.pose[axis] - truth.to_array()[axis])
                .collect();
            let mean = e.iter().sum::<f64>() / e.len() as f64;
            let sd = (e.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / e.len() as f64).sqrt();
            assert!(
                mean.abs() < 3.0 * sigma / (e.len() as f64).sqrt() + 1e-12,
                "axis {axis} bias {mean}"
            );
            assert!((sd / sigma - 1.0).abs() < 0.03, "axis {axis} sd {sd}");
        }
        assert_eq!(obs.last().unwrap().seq, 20_000);
        assert!(obs.iter().all(|o| o.valid == ALL_AXES_VALID));
    }

    #[test]
    fn the_same_seed_gives_the_same_camera() {
        let cfg = CameraConfig::default();
        let (mut a, mut b) = (CameraModel::new(&cfg), CameraModel::new(&cfg));
        for k in 0..100 {
            assert_eq!(a.frame(0, k), b.frame(0, k));
            assert_eq!(a.observe(k, &Pose::ZERO), b.observe(k, &Pose::ZERO));
        }
    }

    #[test]
    fn bad_settings_name_the_key() {
        let check = |f: fn(&mut CameraConfig), key: &str| {
            let mut c = CameraConfig::default();
            f(&mut c);
            assert_eq!(c.validate().unwrap_err().0, key);
        };
        check(|c| c.fps = 0.0, "fps");
        check(|c| c.noise_m = -1.0, "noise_m");
        check(|c| c.drop_fraction = 1.0, "drop_fraction");
        check(|c| c.jitter_s = 0.05, "jitter_s");
        check(|c| c.latency_s = 0.2, "latency_s");
        assert!(CameraConfig::default().validate().is_ok());
    }

    #[test]
    fn the_thread_sends_real_datagrams_to_a_listener() {
        use crate::rt::clock::MonotonicClock;
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_read_timeout(Some(std::time::Duration::from_secs(2)))
            .unwrap();
        let cfg = CameraConfig {
            fps: 200.0,
            latency_s: 0.001,
            jitter_s: 0.0002,
            drop_fraction: 0.0,
            ..CameraConfig::default()
        };
        let cam = spawn(
            &cfg,
            MonotonicClock,
            MonotonicClock.now_ns(),
            rx.local_addr().unwrap(),
            |_| Pose {
                z: 0.005,
                ..Pose::ZERO
            },
        )
        .unwrap();
        let mut buf = [0u8; 128];
        let mut got = Vec::new();
        while got.len() < 10 {
            let n = rx.recv(&mut buf).unwrap();
            got.push(crate::vision::datagram::decode(&buf[..n]).unwrap());
        }
        let sent = cam.stop().unwrap();
        assert!(sent >= 10);
        assert!(
            got.windows(2)
                .all(|w| w[1].seq == w[0].seq + 1 && w[1].t_ns > w[0].t_ns)
        );
        assert!(got.iter().all(|o| (o.pose[2] - 0.005).abs() < 0.006));
    }
}
