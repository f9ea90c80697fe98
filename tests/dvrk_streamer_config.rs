//! The shipped sawSocketStreamer configuration matches what the client expects.

use intersync::dvrk::codec::ReportKey;
use intersync::dvrk::{CommandKind, DvrkConfig};

#[test]
fn streamer_json_matches_the_default_client() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/firmware_cfg/dvrk-streamer.json"
    );
    let text = std::fs::read_to_string(path).expect("firmware_cfg/dvrk-streamer.json");
    let v: serde_json::Value = serde_json::from_str(&text).expect("plain JSON");
    let listen = DvrkConfig::default().listen_addr().unwrap();
    assert_eq!(v["ip"], listen.ip().to_string());
    // The streamer reads the port as a string.
    assert_eq!(v["port"], listen.port().to_string());
    let names = |key: &str| -> Vec<(String, String)> {
        v[key]
            .as_array()
            .unwrap_or_else(|| panic!("{key}"))
            .iter()
            .map(|e| {
                (
                    e["name"].as_str().unwrap().to_string(),
                    e["type"].as_str().unwrap().to_string(),
                )
            })
            .collect()
    };
    let reads = names("read-commands");
    for (key, ty) in [
        (ReportKey::MeasuredCp, "prmPositionCartesianGet"),
        (ReportKey::OperatingState, "prmOperatingState"),
        (ReportKey::JawMeasuredJs, "prmStateJoint"),
    ] {
        assert!(reads.contains(&(key.name().into(), ty.into())), "{key}");
    }
    let writes = names("write-commands");
    for (kind, ty) in [
        (CommandKind::MoveCp, "prmPositionCartesianSet"),
        (CommandKind::ServoCp, "prmPositionCartesianSet"),
        (CommandKind::JawMoveJp, "prmPositionJointSet"),
    ] {
        assert!(writes.contains(&(kind.name().into(), ty.into())), "{kind}");
    }
    assert_eq!(
        v["void-commands"],
        serde_json::json!([CommandKind::Hold.name()])
    );
    assert_eq!(
        v["write-events"],
        serde_json::json!([
            ReportKey::OperatingState.name(),
            ReportKey::Error.name(),
            ReportKey::Warning.name()
        ])
    );
}
