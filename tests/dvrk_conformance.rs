//! The client decodes datagrams as cisst writes them (tests/data/dvrk/, see its README):
//! both `State` encodings, the extra fields (`Name`, `Velocity` and `Effort` as `null`, frame
//! names, timestamps), and the arm's message events.

use intersync::dvrk::codec::decode_reports;
use intersync::dvrk::link::{Handled, LinkCore};
use intersync::dvrk::{ArmError, ArmMode, CommandKind, LinkFault, OperatingState};
use std::net::SocketAddr;

fn fixture(name: &str) -> Vec<u8> {
    let path = format!("{}/tests/data/dvrk/{name}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

#[test]
fn both_state_encodings_decode_to_the_same_state() {
    let want = OperatingState {
        mode: ArmMode::Enabled,
        is_homed: true,
        is_busy: true,
    };
    for f in [
        "operating_state.cisst-1.3.json",
        "operating_state.cisst-1.2.json",
    ] {
        let r = decode_reports(&fixture(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert_eq!(r.operating_state, Some(want), "{f}");
        assert_eq!(r.unknown_keys, 0, "{f}");
    }
    let r = decode_reports(&fixture("operating_state.fault.json")).unwrap();
    assert_eq!(r.operating_state.unwrap().mode, ArmMode::Fault);
}

#[test]
fn poses_and_jaw_decode_with_the_fields_cisst_adds() {
    let r = decode_reports(&fixture("measured_cp.json")).unwrap();
    let p = r.measured_cp.unwrap();
    assert_eq!(p.translation, [0.0123456789, -0.0234567891, -0.1234567891]);
    assert_eq!(p.rotation[2], [0.0, 0.0, -1.0]);
    let r = decode_reports(&fixture("jaw_measured_js.json")).unwrap();
    assert_eq!(r.jaw_position_rad, Some(0.5235987755982988));
}

#[test]
fn message_events_decode_and_an_error_fails_the_move_with_the_arms_text() {
    let e = decode_reports(&fixture("error.json")).unwrap();
    assert_eq!(
        e.error.unwrap().as_str(),
        "PSM1: unable to solve inverse kinematics"
    );
    let w = decode_reports(&fixture("warning.json")).unwrap();
    assert!(w.warning.unwrap().as_str().contains("joint limits"));
    assert!(decode_reports(&fixture("status.json")).unwrap().status);

    let src: SocketAddr = "127.0.0.1:41000".parse().unwrap();
    let mut core = LinkCore::new(src.ip(), 1_000_000_000);
    for (i, f) in ["measured_cp.json", "operating_state.cisst-1.3.json"]
        .iter()
        .enumerate()
    {
        let h = core.on_datagram(&fixture(f), src, (i as u64 + 1) * 1_000_000);
        assert_eq!(h, Handled::Accepted(None), "{f}");
    }
    let goal = intersync::dvrk::ArmPose::from_translation([0.3, 0.0, 0.0]);
    core.on_sent(intersync::dvrk::link::SentUpdate::Sent(
        intersync::dvrk::link::Sent::of(&intersync::dvrk::Command::MoveCp(goal), 9, 5_000_000),
    ));
    let Handled::Accepted(Some(Err(f))) = core.on_datagram(&fixture("error.json"), src, 6_000_000)
    else {
        panic!("the error event did not fail the move");
    };
    assert_eq!((f.command_id, f.kind), (9, CommandKind::MoveCp));
    assert_eq!(
        f.cause,
        ArmError::Latched(LinkFault::Arm(intersync::dvrk::ArmText::new(
            "PSM1: unable to solve inverse kinematics"
        )))
    );
    assert_eq!(core.counters().arm_errors, 1);
    let h = core.on_datagram(&fixture("warning.json"), src, 7_000_000);
    assert_eq!(h, Handled::Accepted(None));
    assert_eq!(core.counters().arm_warnings, 1);
}
