//! Integration tests of the sawSocketStreamer JSON codec: command and report round trips,
//! every malformed-datagram reason counted by the client core, and the 1 KiB datagram limit.

use intersync::dvrk::codec::{
    MAX_ARM_NAME, decode_command, decode_reports, encode_command, encode_jaw_measured_js,
    encode_measured_cp, encode_operating_state,
};
use intersync::dvrk::link::{Handled, LinkCore};
use intersync::dvrk::{
    ArmMode, ArmPose, Command, CommandKind, DecodeError, EncodeError, MAX_DATAGRAM, OperatingState,
};
use std::net::SocketAddr;

fn rotated(angle: f64, translation: [f64; 3]) -> ArmPose {
    let (s, c) = angle.sin_cos();
    ArmPose {
        rotation: [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]],
        translation,
    }
}

/// serde_json's default float parser may be 1 ulp off the shortest-repr text (exact only
/// with its `float_roundtrip` feature), so decoded values are compared to 1e-15 relative.
fn same_frame(a: &ArmPose, b: &ArmPose) -> bool {
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-15 * x.abs().max(1.0);
    a.rotation
        .iter()
        .flatten()
        .zip(b.rotation.iter().flatten())
        .chain(a.translation.iter().zip(&b.translation))
        .all(|(x, y)| close(*x, *y))
}

fn same_command(a: &Command, b: &Command) -> bool {
    match (a, b) {
        (Command::MoveCp(x), Command::MoveCp(y)) | (Command::ServoCp(x), Command::ServoCp(y)) => {
            same_frame(x, y)
        }
        _ => a == b,
    }
}

fn encode(cmd: &Command) -> Vec<u8> {
    let mut buf = [0u8; MAX_DATAGRAM];
    let n = encode_command(cmd, &mut buf).expect("encodes");
    buf[..n].to_vec()
}

#[test]
fn commands_round_trip_in_the_streamer_format() {
    let goal = rotated(
        1.0 / 3.0,
        [-0.012_345_678_901_234_5, 1e-7, -0.123_456_789_012_345_6],
    );
    for cmd in [
        Command::MoveCp(goal),
        Command::ServoCp(goal),
        Command::JawMoveJp(-0.7),
        Command::Hold,
    ] {
        let bytes = encode(&cmd);
        assert!(bytes.len() < 1024, "{} bytes", bytes.len());
        let back = decode_command(&bytes).expect("decodes");
        assert!(
            same_command(&back, &cmd),
            "{}",
            String::from_utf8_lossy(&bytes)
        );
        // The shape the streamer deserialises: {"<command>": payload}.
        let v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        let obj = v.as_object().unwrap();
        assert_eq!(obj.len(), 1);
        let payload = &obj[cmd.kind().name()];
        match cmd {
            Command::MoveCp(_) | Command::ServoCp(_) => {
                assert_eq!(payload["Goal"]["Rotation"].as_array().unwrap().len(), 3);
                assert_eq!(payload["Goal"]["Translation"][2], goal.translation[2]);
            }
            Command::JawMoveJp(a) => assert_eq!(payload["Goal"][0], a),
            Command::Hold => assert_eq!(payload, ""),
        }
    }
    assert_eq!(encode(&Command::Hold), br#"{"hold":""}"#);
}

#[test]
fn bad_goals_are_typed_encode_errors() {
    let mut buf = [0u8; MAX_DATAGRAM];
    let mut g = rotated(0.2, [0.0, 0.0, -0.1]);
    g.translation[1] = f64::INFINITY;
    assert_eq!(
        encode_command(&Command::MoveCp(g), &mut buf),
        Err(EncodeError::NotFinite {
            kind: CommandKind::MoveCp
        })
    );
    let mut g = rotated(0.2, [0.0, 0.0, -0.1]);
    g.rotation[0][0] *= 2.0;
    let e = encode_command(&Command::ServoCp(g), &mut buf).unwrap_err();
    assert_eq!(
        e,
        EncodeError::NotARotation {
            kind: CommandKind::ServoCp
        }
    );
    assert!(e.to_string().starts_with("servo_cp:"), "{e}");
    assert!(encode_command(&Command::JawMoveJp(f64::NAN), &mut buf).is_err());
    assert_eq!(
        encode_measured_cp("PSM 1", &g, 0.0, &mut buf),
        Err(EncodeError::BadArmName)
    );
}

#[test]
fn reports_round_trip_one_per_datagram_and_all_in_one() {
    let mut buf = [0u8; MAX_DATAGRAM];
    let pose = rotated(-2.5, [0.01, -0.02, -0.15]);
    let n = encode_measured_cp("PSM1", &pose, 12.5, &mut buf).unwrap();
    let back = decode_reports(&buf[..n]).unwrap().measured_cp.unwrap();
    assert!(same_frame(&back, &pose), "{back:?}");
    let os = OperatingState {
        mode: ArmMode::Enabled,
        is_homed: true,
        is_busy: true,
    };
    let n = encode_operating_state(&os, 12.5, &mut buf).unwrap();
    let v: serde_json::Value = serde_json::from_slice(&buf[..n]).unwrap();
    assert_eq!(
        v["operating_state"]["State"], "ENABLED",
        "cisst >= 1.3 writes names"
    );
    assert_eq!(decode_reports(&buf[..n]).unwrap().operating_state, Some(os));
    let n = encode_jaw_measured_js(0.4, 0.0, 12.5, &mut buf).unwrap();
    assert_eq!(
        decode_reports(&buf[..n]).unwrap().jaw_position_rad,
        Some(0.4)
    );

    // Older streamers put every read command in one object; unused ones are skipped.
    let all = br#"{"measured_js":{"Name":["outer_yaw"],"Position":[0.1],"Valid":true},
        "measured_cp":{"AutomaticTimestamp":false,"MovingFrame":"PSM2","Position":{
        "Rotation":[[1,0,0],[0,1,0],[0,0,1]],"Translation":[0.0,0.05,-0.1]},
        "ReferenceFrame":"PSM2_base","Timestamp":19.7,"Valid":true},
        "operating_state":{"State":"FAULT","SubState":"","IsHomed":false,"IsBusy":false}}"#;
    let r = decode_reports(all).unwrap();
    assert_eq!(r.unknown_keys, 1);
    assert_eq!(r.measured_cp.unwrap().translation, [0.0, 0.05, -0.1]);
    let os = r.operating_state.unwrap();
    assert_eq!((os.mode, os.is_homed), (ArmMode::Fault, false));
}

/// One datagram for each reason, with the counter it must bump.
fn malformed() -> Vec<(&'static str, Vec<u8>, DecodeError)> {
    let state = |body: &str| format!(r#"{{"operating_state":{body}}}"#).into_bytes();
    vec![
        ("empty", vec![], DecodeError::Empty),
        (
            "too_large",
            vec![b' '; MAX_DATAGRAM + 1],
            DecodeError::TooLarge {
                len: MAX_DATAGRAM + 1,
            },
        ),
        ("not_json", b"{\"measured_cp\":".to_vec(), DecodeError::NotJson),
        ("not_json", vec![0xff, 0xfe], DecodeError::NotJson),
        ("not_json", b"{} trailing".to_vec(), DecodeError::NotJson),
        ("not_object", b"[1, 2, 3]".to_vec(), DecodeError::NotAnObject),
        ("not_object", b"\"measured_cp\"".to_vec(), DecodeError::NotAnObject),
        (
            "no_known_key",
            br#"{"measured_js":{"Position":[0.0]}}"#.to_vec(),
            DecodeError::NoKnownKey,
        ),
        ("no_known_key", b"{}".to_vec(), DecodeError::NoKnownKey),
        (
            "bad_payload",
            br#"{"measured_cp":{"Position":{"Rotation":[[1,0,0],[0,1,0],[0,0,1]],"Translation":[0,0]}}}"#
                .to_vec(),
            DecodeError::BadPayload { key: "measured_cp" },
        ),
        (
            "bad_payload",
            state(r#"{"State":9,"IsHomed":true,"IsBusy":false}"#),
            DecodeError::BadPayload {
                key: "operating_state",
            },
        ),
        (
            "bad_payload",
            state(r#"{"State":2,"IsHomed":true,"IsBusy":"no"}"#),
            DecodeError::BadPayload {
                key: "operating_state",
            },
        ),
        (
            "bad_payload",
            br#"{"jaw/measured_js":{"Position":[]}}"#.to_vec(),
            DecodeError::BadPayload {
                key: "jaw/measured_js",
            },
        ),
        (
            "not_valid",
            state(r#"{"State":2,"IsHomed":true,"IsBusy":false,"Valid":false}"#),
            DecodeError::NotValid {
                key: "operating_state",
            },
        ),
        (
            "not_rotation",
            br#"{"measured_cp":{"Position":{"Rotation":[[2,0,0],[0,1,0],[0,0,1]],"Translation":[0,0,0]}}}"#
                .to_vec(),
            DecodeError::NotARotation { key: "measured_cp" },
        ),
    ]
}

#[test]
fn every_malformed_datagram_kind_is_rejected_with_its_reason() {
    for (name, bytes, reason) in malformed() {
        assert_eq!(decode_reports(&bytes), Err(reason), "{name}");
    }
    assert_eq!(
        decode_command(br#"{"hold":"","move_cp":{"Goal":{}}}"#),
        Err(DecodeError::BadPayload { key: "move_cp" })
    );
    assert_eq!(
        decode_command(br#"{"hold":"","hold":""}"#),
        Err(DecodeError::MultipleCommands)
    );
    assert_eq!(
        decode_command(br#"{"Freeze":""}"#),
        Err(DecodeError::NoKnownKey)
    );
}

#[test]
fn the_client_core_counts_each_reason_and_ignores_the_datagram() {
    let src: SocketAddr = "127.0.0.1:41000".parse().unwrap();
    let mut core = LinkCore::new(src.ip(), 1_000_000_000);
    let cases = malformed();
    for (i, (_, bytes, _)) in cases.iter().enumerate() {
        assert_eq!(core.on_datagram(bytes, src, i as u64 + 1), Handled::Dropped);
    }
    let c = *core.counters();
    let count = |n: &str| cases.iter().filter(|(k, _, _)| *k == n).count() as u64;
    assert_eq!(c.empty, count("empty"));
    assert_eq!(c.too_large, count("too_large"));
    assert_eq!(c.not_json, count("not_json"));
    assert_eq!(c.not_object, count("not_object"));
    assert_eq!(c.no_known_key, count("no_known_key"));
    assert_eq!(c.bad_payload, count("bad_payload"));
    assert_eq!(c.not_valid, count("not_valid"));
    assert_eq!(c.not_rotation, count("not_rotation"));
    assert_eq!((c.received, c.accepted), (cases.len() as u64, 0));
    assert_eq!(c.dropped(), cases.len() as u64);
    assert_eq!(
        core.state().last_rx_ns,
        0,
        "nothing dropped updated the state"
    );
}

#[test]
fn the_largest_messages_stay_under_one_kibibyte() {
    let mut buf = [0u8; MAX_DATAGRAM];
    // Values whose shortest representation is longest (17 significant digits, exponent).
    let v = -0.123_456_789_012_345_67e-300;
    let (s, c) = (1.0f64 / 3.0).sin_cos();
    let worst = ArmPose {
        rotation: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
        translation: [v, v, v],
    };
    for cmd in [
        Command::MoveCp(worst),
        Command::ServoCp(worst),
        Command::JawMoveJp(v),
    ] {
        let n = encode_command(&cmd, &mut buf).unwrap();
        assert!(n < 1024, "{n}");
    }
    let arm = "A".repeat(MAX_ARM_NAME);
    let n = encode_measured_cp(&arm, &worst, 1e300, &mut buf).unwrap();
    assert!(n < 1024, "{n}");
}
