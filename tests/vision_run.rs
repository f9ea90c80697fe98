//! Forged vision datagrams during `intersync run`: while the simulated camera streams, a
//! second local process sends "now"-stamped mirror-image frames, huge and NaN poses to the
//! ingest port. The trial must finish unharmed and the summary (text and `--json`) must
//! report what was dropped and who.

mod run_common;

use intersync::rt::clock::monotonic_ns;
use intersync::vision::datagram::encode;
use intersync::vision::{ALL_AXES_VALID, Observation};
use std::io::Read;
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// The short trial of tests/run_common, the ingest on `port`.
fn short_config(dir: &std::path::Path, port: u16) -> std::path::PathBuf {
    run_common::short_config(dir, "short.toml", &format!("127.0.0.1:{port}"), "")
}

#[test]
fn forged_datagrams_during_run_are_dropped_counted_and_reported() {
    let dir = std::env::temp_dir().join(format!("intersync-vision-run-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // A free port: bind, read, release.
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let cfg = short_config(&dir, port);
    let json = dir.join("summary.json");
    let mut child = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args([
            "run",
            "--config",
            cfg.to_str().unwrap(),
            "--json",
            json.to_str().unwrap(),
            "--time-limit",
            "60",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The trial loop prints its status ("run: …, estimator …", one whole line each when not a
    // terminal) once the camera is streaming; forge from then on.
    let mut stderr = child.stderr.take().unwrap();
    let streaming = Arc::new(AtomicBool::new(false));
    let reader = {
        let streaming = Arc::clone(&streaming);
        std::thread::spawn(move || {
            let (mut text, mut buf) = (Vec::new(), [0u8; 4096]);
            while let Ok(n) = stderr.read(&mut buf) {
                if n == 0 {
                    break;
                }
                text.extend_from_slice(&buf[..n]);
                if text.windows(6).any(|w| w == b"\nrun: ") {
                    streaming.store(true, Ordering::Release);
                }
            }
            String::from_utf8_lossy(&text).into_owned()
        })
    };
    let started = Instant::now();
    while !streaming.load(Ordering::Acquire) && started.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(streaming.load(Ordering::Acquire), "the trial did not start");
    std::thread::sleep(Duration::from_millis(500));
    let forger = UdpSocket::bind("127.0.0.1:0").unwrap();
    let forger_addr = forger.local_addr().unwrap();
    let sent = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let forging = {
        let (sent, stop) = (Arc::clone(&sent), Arc::clone(&stop));
        std::thread::spawn(move || {
            let t0 = monotonic_ns();
            for k in 0u64.. {
                if stop.load(Ordering::Acquire) {
                    break;
                }
                let now = monotonic_ns();
                let t = (now - t0) as f64 * 1e-9;
                // The mirror image of the platform's 20 mm, 0.25 Hz sine, stamped "now".
                let mut pose = [
                    -0.02 * (std::f64::consts::TAU * 0.25 * t).sin(),
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ];
                match k % 10 {
                    3 => pose[0] = 1e300,
                    7 => pose[1] = f64::NAN,
                    _ => {}
                }
                let obs = Observation {
                    seq: k,
                    t_ns: now,
                    pose,
                    valid: ALL_AXES_VALID,
                    quality: 1.0,
                };
                if forger.send_to(&encode(&obs), ("127.0.0.1", port)).is_ok() {
                    sent.fetch_add(1, Ordering::Relaxed);
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };
    let out = child.wait_with_output().unwrap();
    stop.store(true, Ordering::Release);
    forging.join().unwrap();
    let stderr = reader.join().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    // The trial is unharmed: finished, cutting at the extrema of the real motion.
    assert_eq!(v["finished"], true, "{v}\n{stderr}");
    let max = v["max_error_mm"].as_f64().unwrap();
    assert!(max < 6.0, "max error {max} mm");
    // Every forged datagram was dropped under its reason; the camera's kept flowing.
    let vision = &v["vision"];
    let count = |k: &str| {
        vision[k]
            .as_u64()
            .unwrap_or_else(|| panic!("{k}: {vision}"))
    };
    let sent = sent.load(Ordering::Relaxed);
    assert!(sent > 20, "only {sent} forged datagrams sent");
    let forged_dropped = count("other_sender") + count("out_of_range") + count("not_finite");
    // Those sent after the run stopped its ingest (while the platform ramps home) are lost.
    assert!(
        forged_dropped >= sent / 2 && forged_dropped <= sent,
        "{forged_dropped} of {sent}: {vision}"
    );
    // The hazard itself: "now"-stamped frames made the order check drop the camera's.
    assert_eq!(count("out_of_order"), 0, "{vision}");
    assert!(
        count("out_of_range") >= 1 && count("not_finite") >= 1,
        "{vision}"
    );
    assert_eq!(count("sender_switches"), 0, "{vision}");
    assert_eq!(vision["first_other_sender"], forger_addr.to_string());
    assert!(count("accepted") > 50, "{vision}");
    assert!(
        stdout.contains("run: vision: WARNING") && stdout.contains(&forger_addr.to_string()),
        "{stdout}"
    );
    assert!(stdout.contains("run: vision: received "), "{stdout}");
}
