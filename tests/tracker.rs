//! The marker tracker (tools/tracker/) against a synthetic video it did not make:
//! tools/tracker/render_synthetic.py draws an ArUco marker moving on a known 6-DoF
//! trajectory through a pinhole camera; the tracker reads the video and sends observation
//! datagrams to a socket of this test, which decodes them with intersync's own receiver
//! code. Checks the poses against the trajectory, the capture times against the frame
//! times, that `intersync estimate` on the received observations locks at the trajectory's
//! frequency, the authenticated (v2) path, and the error paths (bad calibration, unreadable
//! video, marker not in view).
//!
//! Needs a python with OpenCV and numpy in INTERSYNC_HIL_PYTHON, which tools/test.sh sets
//! up; without it this test fails (it is the tracker's proof).

use intersync::rt::clock::monotonic_ns;
use intersync::vision::Observation;
use intersync::vision::auth::AuthKey;
use intersync::vision::datagram::{DatagramError, decode, decode_with};
use nalgebra::Rotation3;
use serde_json::Value;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::Duration;

/// The trajectory's frequency and frame rate (render_synthetic.py's defaults, passed
/// explicitly so this test states them).
const FREQUENCY_HZ: f64 = 0.2;
const FPS: f64 = 15.0;
const MARKER_ID: &str = "7";
/// Pose tolerances, per axis, on every frame. The camera is 640×480 px with f = 800 px and
/// the 40 mm marker is about 0.3 m away (107 px wide). 1 mm across the image is 2.7 px, but
/// 1 mm of depth is a 0.33 % change of the marker's apparent size (0.36 px), and 1° of tilt
/// about 0.2 px at the corners: both bounds ask for corners good to about 0.2 px, which
/// OpenCV's sub-pixel ArUco corners meet on a sharp image with σ = 2 grey levels of noise.
/// Depth is the largest error: it reads about 0.2 % short, as the refined corners sit
/// 0.1–0.2 px inside the true ones on this rendering.
const MAX_TRANSLATION_ERROR_M: f64 = 1e-3;
const MAX_ROTATION_ERROR_RAD: f64 = 1.0 * std::f64::consts::PI / 180.0;
/// `intersync estimate` must find the trajectory's frequency within 0.5 %.
const MAX_RELATIVE_FREQUENCY_ERROR: f64 = 0.005;

fn hil_python() -> String {
    let p = std::env::var("INTERSYNC_HIL_PYTHON").unwrap_or_else(|_| {
        panic!(
            "INTERSYNC_HIL_PYTHON is not set: run the tests with tools/test.sh, which creates \
             the venv (target/hil-venv) with OpenCV and numpy for this test"
        )
    });
    assert!(
        Path::new(&p).exists(),
        "INTERSYNC_HIL_PYTHON={p} does not exist: run the tests with tools/test.sh"
    );
    p
}

fn tool(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tools/tracker")
        .join(name)
}

struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> TempDir {
        let p =
            std::env::temp_dir().join(format!("intersync-tracker-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
    fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// One rendered video: its files and ground truth.
struct Rendered {
    video: PathBuf,
    calibration: PathBuf,
    truth: Vec<Truth>,
}

struct Truth {
    visible: bool,
    pose: [f64; 6],
}

fn render(dir: &Path, duration_s: f64, blank: Option<&str>) -> Rendered {
    let (video, truth, calibration) = (
        dir.join("marker.mkv"),
        dir.join("truth.csv"),
        dir.join("camera.yml"),
    );
    let mut cmd = Command::new(hil_python());
    cmd.arg(tool("render_synthetic.py"))
        .args(["--video", video.to_str().unwrap()])
        .args(["--truth", truth.to_str().unwrap()])
        .args(["--calibration", calibration.to_str().unwrap()])
        .args(["--duration", &duration_s.to_string()])
        .args(["--fps", &FPS.to_string()])
        .args(["--frequency", &FREQUENCY_HZ.to_string()])
        .args(["--marker-id", MARKER_ID]);
    if let Some(b) = blank {
        cmd.args(["--blank", b]);
    }
    let out = cmd.output().expect("the renderer runs");
    assert!(
        out.status.success(),
        "render_synthetic.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&truth).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("frame,t,visible,x,y,z,roll,pitch,yaw"));
    let truth = lines
        .enumerate()
        .map(|(i, l)| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f[0].parse::<usize>().unwrap(), i);
            let mut pose = [0.0; 6];
            for (p, v) in pose.iter_mut().zip(&f[3..9]) {
                *p = v.parse().unwrap();
            }
            Truth {
                visible: f[2] == "1",
                pose,
            }
        })
        .collect();
    Rendered {
        video,
        calibration,
        truth,
    }
}

/// A 2 s video shared by the short tests (rendered once).
fn short_video() -> &'static Rendered {
    static DIR: OnceLock<(TempDir, Rendered)> = OnceLock::new();
    &DIR.get_or_init(|| {
        let dir = TempDir::new("short");
        let r = render(&dir.0, 2.0, None);
        (dir, r)
    })
    .1
}

/// The tracker child, killed if the test fails before it exits.
struct KillOnDrop(Option<Child>);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut()
            && c.try_wait().ok().flatten().is_none()
        {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A datagram as received, with its arrival time on CLOCK_MONOTONIC.
struct Received {
    bytes: Vec<u8>,
    arrival_ns: u64,
}

/// Run the tracker with `args` on `--port` of a socket of ours; every datagram it sent and
/// its exit output.
fn run_tracker(args: &[&str]) -> (Vec<Received>, Output) {
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let port = rx.local_addr().unwrap().port().to_string();
    let mut child = KillOnDrop(Some(
        Command::new(hil_python())
            .arg(tool("tracker.py"))
            .args(args)
            .args(["--port", &port])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the tracker starts"),
    ));
    let mut got = Vec::new();
    let mut buf = [0u8; 512];
    let mut exited = false;
    loop {
        match rx.recv_from(&mut buf) {
            Ok((n, _)) => got.push(Received {
                bytes: buf[..n].to_vec(),
                arrival_ns: monotonic_ns(),
            }),
            // One quiet read timeout after the exit: everything sent has arrived.
            Err(_) if exited => break,
            Err(_) => {}
        }
        if !exited {
            exited = child.0.as_mut().unwrap().try_wait().unwrap().is_some();
        }
    }
    let out = child.0.take().unwrap().wait_with_output().unwrap();
    (got, out)
}

fn summary(out: &Output) -> Value {
    let text = String::from_utf8_lossy(&out.stdout);
    let last = text.lines().last().unwrap_or_else(|| {
        panic!(
            "no summary on stdout; stderr: {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    serde_json::from_str(last).unwrap()
}

fn count(s: &Value, key: &str) -> u64 {
    s[key].as_u64().unwrap_or_else(|| panic!("{key} in {s}"))
}

fn frame_offset_ns(i: u64) -> u64 {
    (i as f64 * 1e9 / FPS).round() as u64
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

fn rotation(p: &[f64; 6]) -> Rotation3<f64> {
    Rotation3::from_euler_angles(p[3], p[4], p[5])
}

#[test]
fn poses_from_a_synthetic_video_match_its_trajectory_and_lock_the_estimator() {
    let dir = TempDir::new("accuracy");
    // 30 s (six periods) with frames 100..112 out of view.
    let r = render(&dir.0, 30.0, Some("100:112"));
    let (start_ns, offset_ns): (u64, i64) = (1_000_000_000_000, -250_000_000);
    let (got, out) = run_tracker(&[
        "--video",
        r.video.to_str().unwrap(),
        "--calibration",
        r.calibration.to_str().unwrap(),
        "--marker-id",
        MARKER_ID,
        "--no-pace",
        "--start-ns",
        &start_ns.to_string(),
        "--clock-offset-ns",
        &offset_ns.to_string(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = summary(&out);
    let visible: Vec<u64> = (0..r.truth.len() as u64)
        .filter(|&i| r.truth[i as usize].visible)
        .collect();
    assert_eq!(r.truth.len(), 450);
    assert_eq!(count(&s, "frames"), 450, "{s}");
    assert_eq!(count(&s, "no_marker"), 12, "{s}");
    assert_eq!(count(&s, "sent"), visible.len() as u64, "{s}");
    assert_eq!(s["stamp"], "video");

    let obs: Vec<Observation> = got
        .iter()
        .map(|d| decode(&d.bytes).expect("a valid version-1 datagram"))
        .collect();
    // One datagram per frame in view, in order, seq = frame index: the hidden frames are
    // counted, not sent.
    assert_eq!(obs.iter().map(|o| o.seq).collect::<Vec<_>>(), visible);

    let (mut max_t, mut max_r, mut max_angle) = ([0.0f64; 3], [0.0f64; 3], 0.0f64);
    let (mut sq_t, mut sq_r) = ([0.0f64; 3], [0.0f64; 3]);
    for o in &obs {
        let truth = &r.truth[o.seq as usize].pose;
        let want_t = start_ns.checked_add_signed(offset_ns).unwrap() + frame_offset_ns(o.seq);
        assert!(
            o.t_ns.abs_diff(want_t) <= 1,
            "frame {}: t_ns {} is not start + offset + frame / fps = {want_t}",
            o.seq,
            o.t_ns
        );
        assert_eq!(o.valid, 0x3F);
        assert!(o.quality > 0.5 && o.quality <= 1.0, "quality {}", o.quality);
        for a in 0..3 {
            let e = (o.pose[a] - truth[a]).abs();
            let er = wrap(o.pose[a + 3] - truth[a + 3]).abs();
            max_t[a] = max_t[a].max(e);
            max_r[a] = max_r[a].max(er);
            sq_t[a] += e * e;
            sq_r[a] += er * er;
        }
        max_angle = max_angle.max(rotation(&o.pose).angle_to(&rotation(truth)));
    }
    let n = obs.len() as f64;
    let (mm, deg) = (1e3, 180.0 / std::f64::consts::PI);
    eprintln!(
        "tracker accuracy over {} frames: translation x y z max {:.3} {:.3} {:.3} mm, RMS \
         {:.3} {:.3} {:.3} mm; roll pitch yaw max {:.3} {:.3} {:.3}°, RMS {:.3} {:.3} {:.3}°; \
         rotation angle max {:.3}°",
        obs.len(),
        max_t[0] * mm,
        max_t[1] * mm,
        max_t[2] * mm,
        (sq_t[0] / n).sqrt() * mm,
        (sq_t[1] / n).sqrt() * mm,
        (sq_t[2] / n).sqrt() * mm,
        max_r[0] * deg,
        max_r[1] * deg,
        max_r[2] * deg,
        (sq_r[0] / n).sqrt() * deg,
        (sq_r[1] / n).sqrt() * deg,
        (sq_r[2] / n).sqrt() * deg,
        max_angle * deg
    );
    for a in 0..3 {
        assert!(
            max_t[a] <= MAX_TRANSLATION_ERROR_M,
            "axis {a}: {} m",
            max_t[a]
        );
        assert!(
            max_r[a] <= MAX_ROTATION_ERROR_RAD,
            "angle {a}: {} rad",
            max_r[a]
        );
    }
    assert!(max_angle <= MAX_ROTATION_ERROR_RAD, "{max_angle} rad");

    // The received observations, as `intersync estimate` reads them.
    let mut csv = String::from("t,x,y,z,roll,pitch,yaw\n");
    for o in &obs {
        csv += &format!("{}", o.t_ns as f64 * 1e-9);
        for v in o.pose {
            csv += &format!(",{v}");
        }
        csv += "\n";
    }
    let path = dir.join("received.csv");
    std::fs::write(&path, csv).unwrap();
    let est = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(["estimate", "--input", path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        est.status.success(),
        "{}",
        String::from_utf8_lossy(&est.stderr)
    );
    let e: Value = serde_json::from_slice(&est.stdout).unwrap();
    eprintln!(
        "intersync estimate on them: {} at {} Hz (σ {} Hz), dominant axis {}",
        e["state"], e["frequency_hz"], e["frequency_std_hz"], e["dominant_axis"]
    );
    assert_eq!(e["state"], "locked", "{e}");
    let f = e["frequency_hz"].as_f64().unwrap();
    assert!(
        (f / FREQUENCY_HZ - 1.0).abs() <= MAX_RELATIVE_FREQUENCY_ERROR,
        "{f} Hz, the trajectory's is {FREQUENCY_HZ} Hz"
    );
    // z moves 8 mm, x 3 mm, y 2 mm.
    assert_eq!(e["dominant_axis"], "z", "{e}");
}

fn key_file(dir: &Path) -> (PathBuf, AuthKey) {
    let bytes: Vec<u8> = (0..32u8).map(|i| i.wrapping_mul(37) ^ 0x5a).collect();
    let path = dir.join("vision.key");
    let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    std::fs::write(&path, hex + "\n").unwrap();
    (path, AuthKey::new(&bytes).unwrap())
}

#[test]
fn with_a_key_it_sends_authenticated_datagrams_paced_at_the_frame_times() {
    let v = short_video();
    let dir = TempDir::new("signed");
    let (path, key) = key_file(&dir.0);
    let before = monotonic_ns();
    let (got, out) = run_tracker(&[
        "--video",
        v.video.to_str().unwrap(),
        "--calibration",
        v.calibration.to_str().unwrap(),
        "--marker-id",
        MARKER_ID,
        "--hmac-key-file",
        path.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(count(&summary(&out), "sent"), 30);
    assert_eq!(got.len(), 30);
    let mut t0 = None;
    for (i, d) in got.iter().enumerate() {
        assert_eq!(d.bytes.len(), 92);
        assert_eq!(decode(&d.bytes), Err(DatagramError::Unverifiable));
        let o = decode_with(&d.bytes, Some(&key)).expect("the tag verifies");
        assert_eq!(o.seq, i as u64);
        // Frame 0 is stamped when the tracker read it (CLOCK_MONOTONIC, this host), the
        // others at 1/fps steps from it; paced, no frame is sent before its time.
        let t0 = *t0.get_or_insert(o.t_ns);
        assert!(
            t0 >= before,
            "frame 0 at {t0} ns, before the tracker started ({before} ns)"
        );
        assert_eq!(o.t_ns - t0, frame_offset_ns(i as u64));
        assert!(
            d.arrival_ns >= o.t_ns,
            "frame {i} arrived at {} ns, before its capture time {} ns",
            d.arrival_ns,
            o.t_ns
        );
    }
}

#[test]
fn frames_without_the_tracked_marker_are_counted_not_sent() {
    let v = short_video();
    let (got, out) = run_tracker(&[
        "--video",
        v.video.to_str().unwrap(),
        "--calibration",
        v.calibration.to_str().unwrap(),
        "--marker-id",
        "3",
        "--no-pace",
    ]);
    assert!(out.status.success());
    let s = summary(&out);
    assert_eq!(
        (count(&s, "frames"), count(&s, "no_marker")),
        (30, 30),
        "{s}"
    );
    assert_eq!(count(&s, "sent"), 0);
    assert!(got.is_empty());
}

/// Run the tracker on the short video with `calibration`; its exit code and stderr, after
/// checking it sent nothing.
fn refused(calibration: &Path, video: &Path) -> (i32, String) {
    let (got, out) = run_tracker(&[
        "--video",
        video.to_str().unwrap(),
        "--calibration",
        calibration.to_str().unwrap(),
        "--marker-id",
        MARKER_ID,
        "--no-pace",
    ]);
    assert!(
        got.is_empty(),
        "a refused input sent {} datagrams",
        got.len()
    );
    (
        out.status.code().unwrap(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_calibration_files_are_refused_naming_the_file_and_the_key() {
    let v = short_video();
    let good = std::fs::read_to_string(&v.calibration).unwrap();
    let dir = TempDir::new("calibration");
    let replace = |from: &str, to: &str| {
        assert!(good.contains(from), "{from:?} not in {good}");
        good.replacen(from, to, 1)
    };
    let without_marker: String = good
        .lines()
        .filter(|l| !l.starts_with("marker_length_m"))
        .map(|l| format!("{l}\n"))
        .collect();
    let cases: Vec<(&str, String, &str)> = vec![
        ("no-marker.yml", without_marker, "marker_length_m: missing"),
        (
            "negative-marker.yml",
            good.replace("marker_length_m: 0.04", "marker_length_m: -0.04"),
            "marker_length_m: -0.04",
        ),
        (
            "focal.yml",
            replace("data: [ 800.", "data: [ -800."),
            "camera_matrix: focal lengths",
        ),
        (
            "distortion.yml",
            replace("cols: 5", "cols: 3")
                .replace("data: [ 0., 0., 0., 0., 0. ]", "data: [ 0., 0., 0. ]"),
            "distortion_coefficients: 1x3",
        ),
        (
            "size.yml",
            replace("image_width: 640", "image_width: 800"),
            "image_width, image_height: the calibration is for 800x480 px, the frames are 640x480 px",
        ),
        (
            "not-opencv.yml",
            "camera_matrix: [1, 2\n".to_string(),
            "not an OpenCV FileStorage",
        ),
    ];
    for (name, text, reason) in &cases {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let (code, err) = refused(&path, &v.video);
        assert_eq!(code, 2, "{name}: {err}");
        assert!(
            err.contains(&format!("{}: {reason}", path.display())),
            "{name}: expected `{}: {reason}` in {err}",
            path.display()
        );
    }
    let missing = dir.join("missing.yml");
    let (code, err) = refused(&missing, &v.video);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains(&format!(
            "{}: cannot read the calibration file",
            missing.display()
        )),
        "{err}"
    );
}

#[test]
fn an_unreadable_video_is_refused_naming_it() {
    let v = short_video();
    let dir = TempDir::new("video");
    let text = dir.join("notes.mkv");
    std::fs::write(&text, "this is not a video\n").unwrap();
    let (code, err) = refused(&v.calibration, &text);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains(&format!("{}: cannot open as a video", text.display())),
        "{err}"
    );
    let missing = dir.join("missing.mkv");
    let (code, err) = refused(&v.calibration, &missing);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains(&format!("{}: cannot read the video", missing.display())),
        "{err}"
    );
}
