//! Forged and broken vision input through the real ingest thread on loopback: huge, NaN,
//! inf and out-of-range poses, a second sender stamping "now" while the camera streams,
//! HMAC-tagged datagrams (good, bad, missing), and the Python reference sender's version-2
//! datagrams decoded by the Rust receiver.

use intersync::rt::clock::monotonic_ns;
use intersync::vision::auth::AuthKey;
use intersync::vision::config::VisionConfig;
use intersync::vision::datagram::{DatagramError, decode_with, encode, encode_signed};
use intersync::vision::ingest::{IngestHandle, spawn};
use intersync::vision::validate::DropCounters;
use intersync::vision::{ALL_AXES_VALID, Observation, Received};
use ringbuf::HeapCons;
use ringbuf::traits::Consumer;
use std::net::UdpSocket;
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

const LATENCY_NS: u64 = 40_000_000;
const WINDOW_NS: u64 = 60_000_000_000;

fn start(cfg: VisionConfig) -> (IngestHandle, HeapCons<Received>) {
    let cfg = VisionConfig {
        listen: "127.0.0.1:0".into(),
        poll_interval_ms: 5,
        ..cfg
    };
    spawn(&cfg, WINDOW_NS, monotonic_ns, None).unwrap()
}

/// A camera-like observation: captured 40 ms before now.
fn genuine(seq: u64, x: f64) -> Observation {
    Observation {
        seq,
        t_ns: monotonic_ns() - LATENCY_NS,
        pose: [x, 0.0, 0.02, 0.0, 0.0, 0.0],
        valid: ALL_AXES_VALID,
        quality: 1.0,
    }
}

/// Wait until `done(counters)` holds (at most 5 s) and return the counters.
fn wait_for(h: &IngestHandle, done: impl Fn(&DropCounters) -> bool) -> DropCounters {
    let deadline = monotonic_ns() + 5_000_000_000;
    loop {
        let c = h.counters();
        if done(&c) || monotonic_ns() > deadline {
            return c;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn drain(cons: &mut HeapCons<Received>) -> Vec<Observation> {
    std::iter::from_fn(|| cons.try_pop().map(|r| r.obs)).collect()
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("intersync-vision-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn key_file(dir: &std::path::Path, byte: u8) -> (PathBuf, AuthKey) {
    let path = dir.join(format!("key-{byte:02x}.hex"));
    std::fs::write(&path, format!("{}\n", format!("{byte:02x}").repeat(32))).unwrap();
    (path, AuthKey::new(&[byte; 32]).unwrap())
}

#[test]
fn huge_nan_inf_and_out_of_range_poses_never_reach_the_ring() {
    let (h, mut cons) = start(VisionConfig::default());
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let send = |o: &Observation| tx.send_to(&encode(o), h.local_addr()).unwrap();
    send(&genuine(0, 0.01));
    let mut seq = 1;
    for (axis, v) in [
        (0, 1e300),
        (1, f64::NAN),
        (2, f64::INFINITY),
        (0, -2.0),
        (5, 7.0),
    ] {
        let mut o = genuine(seq, 0.01);
        o.pose[axis] = v;
        send(&o);
        seq += 1;
    }
    send(&genuine(seq, 0.011));
    let c = wait_for(&h, |c| c.received == 7);
    let got = drain(&mut cons);
    assert_eq!(got.iter().map(|o| o.seq).collect::<Vec<_>>(), vec![0, 6]);
    assert!(got.iter().all(|o| o.pose.iter().all(|v| v.abs() <= 1.0)));
    assert_eq!((c.out_of_range, c.not_finite, c.accepted), (3, 2, 2));
    assert_eq!(c.dropped(), 5);
}

#[test]
fn a_second_sender_stamping_now_cannot_displace_the_camera() {
    let (h, mut cons) = start(VisionConfig::default());
    let camera = UdpSocket::bind("127.0.0.1:0").unwrap();
    let forger = UdpSocket::bind("127.0.0.1:0").unwrap();
    let dest = h.local_addr();
    camera.send_to(&encode(&genuine(0, 0.01)), dest).unwrap();
    wait_for(&h, |c| c.accepted == 1);
    let frames = 40u64;
    let mut got = drain(&mut cons);
    for k in 1..frames {
        // The forger leads the camera: its frames carry no latency, a mirror-image pose.
        let now = monotonic_ns();
        let forged = Observation {
            seq: 10_000 + k,
            t_ns: now,
            pose: [-0.01, 0.0, 0.02, 0.0, 0.0, 0.0],
            valid: ALL_AXES_VALID,
            quality: 1.0,
        };
        forger.send_to(&encode(&forged), dest).unwrap();
        forger.send_to(&encode(&forged), dest).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        camera.send_to(&encode(&genuine(k, 0.01)), dest).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        got.extend(drain(&mut cons));
    }
    let c = wait_for(&h, |c| c.received == 3 * frames - 2);
    got.extend(drain(&mut cons));
    // Every camera frame reached the ring, in order; no forged one did.
    assert_eq!(
        got.iter().map(|o| o.seq).collect::<Vec<_>>(),
        (0..frames).collect::<Vec<_>>()
    );
    assert!(got.iter().all(|o| o.pose[0] == 0.01));
    assert_eq!(c.other_sender, 2 * (frames - 1));
    assert_eq!(c.pinned_sender, Some(camera.local_addr().unwrap()));
    assert_eq!(c.first_other_sender, Some(forger.local_addr().unwrap()));
    assert_eq!((c.out_of_order, c.sender_switches), (0, 0));
}

#[test]
fn time_and_position_jumps_from_the_pinned_sender_are_dropped() {
    let (h, mut cons) = start(VisionConfig::default());
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let send = |o: &Observation| tx.send_to(&encode(o), h.local_addr()).unwrap();
    send(&genuine(0, 0.01));
    // Stamped at arrival: 40 ms less latency than the stream.
    let mut now_stamped = genuine(1, 0.01);
    now_stamped.t_ns += LATENCY_NS;
    send(&now_stamped);
    // 0.5 m away a few ms later.
    send(&genuine(2, 0.51));
    send(&genuine(3, 0.0105));
    let c = wait_for(&h, |c| c.received == 4);
    assert_eq!(
        drain(&mut cons).iter().map(|o| o.seq).collect::<Vec<_>>(),
        vec![0, 3]
    );
    assert_eq!((c.time_jump, c.position_jump), (1, 1));
}

#[test]
fn with_a_key_only_good_tags_pass() {
    let dir = temp_dir("hmac");
    let (path, key) = key_file(&dir, 0x5a);
    let (_, wrong) = key_file(&dir, 0x5b);
    let (h, mut cons) = start(VisionConfig {
        hmac_key_file: Some(path.display().to_string()),
        ..VisionConfig::default()
    });
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let dest = h.local_addr();
    tx.send_to(&encode_signed(&genuine(0, 0.01), &key), dest)
        .unwrap();
    let mut tampered = encode_signed(&genuine(1, 0.01), &key);
    tampered[24] ^= 0x40;
    tx.send_to(&tampered, dest).unwrap();
    tx.send_to(&encode_signed(&genuine(2, 0.01), &wrong), dest)
        .unwrap();
    tx.send_to(&encode(&genuine(3, 0.01)), dest).unwrap();
    tx.send_to(&encode_signed(&genuine(4, 0.01), &key), dest)
        .unwrap();
    let c = wait_for(&h, |c| c.received == 5);
    assert_eq!(
        drain(&mut cons).iter().map(|o| o.seq).collect::<Vec<_>>(),
        vec![0, 4]
    );
    assert_eq!((c.bad_tag, c.unauthenticated, c.accepted), (2, 1, 2));
}

#[test]
fn without_a_key_version_2_is_refused_and_counted() {
    let dir = temp_dir("nokey");
    let (_, key) = key_file(&dir, 0x11);
    let (h, mut cons) = start(VisionConfig::default());
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    tx.send_to(&encode_signed(&genuine(0, 0.01), &key), h.local_addr())
        .unwrap();
    tx.send_to(&encode(&genuine(1, 0.01)), h.local_addr())
        .unwrap();
    let c = wait_for(&h, |c| c.received == 2);
    assert_eq!(drain(&mut cons).len(), 1);
    assert_eq!((c.unverifiable, c.accepted), (1, 1));
}

#[test]
fn a_bad_key_file_is_refused_naming_the_file() {
    let dir = temp_dir("badkey");
    let short = dir.join("short.hex");
    std::fs::write(&short, "00112233").unwrap();
    for path in [short, dir.join("missing.hex")] {
        let cfg = VisionConfig {
            listen: "127.0.0.1:0".into(),
            hmac_key_file: Some(path.display().to_string()),
            ..VisionConfig::default()
        };
        let Err(e) = spawn(&cfg, WINDOW_NS, monotonic_ns, None) else {
            panic!("{} accepted as a key file", path.display())
        };
        let text = e.to_string();
        assert!(text.starts_with("vision.hmac_key_file: "), "{text}");
        assert!(text.contains(&path.display().to_string()), "{text}");
    }
}

/// Run the Python reference sender on a one-row CSV towards a socket of ours and return the
/// datagram it sent.
fn python_datagram(dir: &std::path::Path, key: Option<&std::path::Path>) -> Vec<u8> {
    let csv = dir.join("one.csv");
    std::fs::write(
        &csv,
        "t,x,y,z,roll,pitch,yaw\n0,0.0125,-0.003,,0.01,,-0.2\n",
    )
    .unwrap();
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let port = rx.local_addr().unwrap().port().to_string();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tools/send_observations.py");
    let mut cmd = Command::new("python3");
    cmd.args([script, "--csv", csv.to_str().unwrap(), "--port", &port]);
    if let Some(k) = key {
        cmd.args(["--hmac-key-file", k.to_str().unwrap()]);
    }
    let out = cmd.output().expect("python3 runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut buf = [0u8; 256];
    let (n, _) = rx.recv_from(&mut buf).unwrap();
    buf[..n].to_vec()
}

#[test]
fn the_python_sender_and_the_rust_receiver_agree_on_version_2() {
    let dir = temp_dir("python");
    let (path, key) = key_file(&dir, 0xc3);
    let (_, wrong) = key_file(&dir, 0xc4);
    let b = python_datagram(&dir, Some(&path));
    assert_eq!(b.len(), 92);
    let o = decode_with(&b, Some(&key)).expect("Python's tag verifies");
    assert_eq!(o.seq, 0);
    assert_eq!(o.valid, 0b10_1011);
    assert_eq!(o.pose, [0.0125, -0.003, 0.0, 0.01, 0.0, -0.2]);
    // The signed part is the version-1 layout with version 2 (Python sends NaN for an
    // unobserved axis, which the tag covers and the decoder reads as 0).
    assert_eq!(&b[..6], b"ISOB\x02\x00");
    assert!(f64::from_le_bytes(b[40..48].try_into().unwrap()).is_nan());
    assert_eq!(decode_with(&b, Some(&wrong)), Err(DatagramError::BadTag));
    assert_eq!(decode_with(&b, None), Err(DatagramError::Unverifiable));
    // Without a key the sender still speaks version 1.
    let v1 = python_datagram(&dir, None);
    assert_eq!(v1.len(), 76);
    assert_eq!(decode_with(&v1, None).map(|o| o.pose), Ok(o.pose));
    assert_eq!(
        decode_with(&v1, Some(&key)),
        Err(DatagramError::Unauthenticated)
    );
}
