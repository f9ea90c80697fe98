//! The CLI forms other tools depend on: check-config, ik, fk, bench sync, their output and exit codes.

use std::io::Write;
use std::process::{Command, Output, Stdio};

fn intersync(args: &[&str], stdin: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    child.wait_with_output().unwrap()
}

fn stdout(o: &Output) -> String {
    String::from_utf8(o.stdout.clone()).unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8(o.stderr.clone()).unwrap()
}

#[test]
fn check_config_json_has_the_documented_fields() {
    let o = intersync(&["check-config", "firmware_cfg/default.toml", "--json"], "");
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["actuator"], "rotary");
    assert_eq!(v["base_anchors_m"].as_array().unwrap().len(), 6);
    assert_eq!(v["platform_anchors_m"][5].as_array().unwrap().len(), 3);
    assert!(v["home_height_m"].as_f64().unwrap() > 0.1);
    assert_eq!(v["rod_length_m"], 0.155);
    assert_eq!(v["horn_length_m"], 0.03);
    assert_eq!(v["horn_azimuth_rad"].as_array().unwrap().len(), 6);
    assert!(
        v["actuator_limits"]["max_velocity_per_s"]
            .as_f64()
            .is_some()
    );
    assert!(v["workspace"]["x_m"][1].as_f64().unwrap() > 0.02);
    let load = v["can_bus_load"]["percent"].as_f64().unwrap();
    assert!(load > 50.0 && load <= 80.0, "{load}");
    assert_eq!(v["can_bus_load"]["cycle_hz"], 1000.0);

    let o = intersync(
        &[
            "check-config",
            "firmware_cfg/linear_actuator.toml",
            "--json",
        ],
        "",
    );
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["actuator"], "prismatic");
    assert_eq!(v["stroke_m"], serde_json::json!([0.25, 0.35]));
}

#[test]
fn check_config_text_and_invalid_file() {
    let o = intersync(&["check-config", "firmware_cfg/linear_actuator.toml"], "");
    assert!(o.status.success());
    assert!(stdout(&o).contains("config OK: linear-actuator-bench (prismatic actuators)"));

    let dir = std::env::temp_dir().join(format!("intersync-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.toml");
    let text = include_str!("../firmware_cfg/default.toml")
        .replace("rod_length_m = 0.155", "rod_length_m = 0.02");
    std::fs::write(&bad, text).unwrap();
    let o = intersync(&["check-config", bad.to_str().unwrap()], "");
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o)
            .contains("bad.toml: platform.rod_length_m: must be greater than horn_length_m (0.03)"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn ik_then_fk_round_trips_exactly_printed_floats() {
    let poses = "t,x,y,z,roll,pitch,yaw\n0,0,0,0,0,0,0\n0.5,0.01,-0.004,0.003,0.02,-0.05,0.1\n1,-0.012,0.006,-0.002,-0.03,0.04,-0.2\n";
    let o = intersync(&["ik", "--config", "firmware_cfg/default.toml"], poses);
    assert!(o.status.success(), "{}", stderr(&o));
    let q = stdout(&o);
    assert!(q.starts_with("t,a1,a2,a3,a4,a5,a6\n"));
    // Every printed float parses back to exactly the value IK computes.
    let platform = intersync::config::FirmwareConfig::embedded_default()
        .unwrap()
        .platform;
    let second: Vec<f64> = q
        .lines()
        .nth(2)
        .unwrap()
        .split(',')
        .map(|f| f.parse().unwrap())
        .collect();
    let direct = platform
        .inverse(&intersync::kinematics::Pose::from_array([
            0.01, -0.004, 0.003, 0.02, -0.05, 0.1,
        ]))
        .unwrap();
    assert_eq!(&second[1..], &direct[..]);

    let o = intersync(&["fk", "--config", "firmware_cfg/default.toml"], &q);
    assert!(o.status.success(), "{}", stderr(&o));
    let back = stdout(&o);
    assert!(back.starts_with("t,x,y,z,roll,pitch,yaw\n"));
    for (a, b) in poses.lines().skip(1).zip(back.lines().skip(1)) {
        for (x, y) in a.split(',').zip(b.split(',')) {
            let (x, y): (f64, f64) = (x.parse().unwrap(), y.parse().unwrap());
            assert!((x - y).abs() < 1e-9, "{a} vs {b}");
        }
    }
}

#[test]
fn ik_reads_a_file_with_input() {
    let dir = std::env::temp_dir().join(format!("intersync-ik-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("poses.csv");
    std::fs::write(&path, "t,x,y,z,roll,pitch,yaw\n0,0,0,0.001,0,0,0\n").unwrap();
    let o = intersync(&["ik", "--input", path.to_str().unwrap()], "");
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(stdout(&o).lines().count(), 2);
}

#[test]
fn unreachable_pose_exits_2_naming_line_and_leg() {
    let poses = "t,x,y,z,roll,pitch,yaw\n0,0,0,0,0,0,0\n1,0,0,0.001,0,0,0\n2,0,0,0.03,0,0,0\n";
    let o = intersync(&["ik", "--config", "firmware_cfg/default.toml"], poses);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.starts_with("intersync: line 4: leg "), "{e}");
    assert!(
        e.contains("horn angle") || e.contains("cannot reach"),
        "{e}"
    );
}

#[test]
fn malformed_csv_exits_2_with_the_line_number() {
    for (input, expected) in [
        ("t,x,y\n0,0,0\n", "line 1: expected header"),
        (
            "t,x,y,z,roll,pitch,yaw\n0,0,0,0,0,0,0\n1,0,0,zero,0,0,0\n",
            "line 3: column `z`: `zero` is not a number",
        ),
        (
            "t,x,y,z,roll,pitch,yaw\n0,0,0,0,0,0\n",
            "line 2: expected 7 fields, found 6",
        ),
        (
            "t,x,y,z,roll,pitch,yaw\n0,0,,0,0,0,0\n",
            "line 2: column `y`: value is missing",
        ),
    ] {
        let o = intersync(&["ik"], input);
        assert_eq!(o.status.code(), Some(2), "{input}");
        assert!(stderr(&o).contains(expected), "{}", stderr(&o));
    }
    let o = intersync(&["fk"], "t,a1,a2,a3,a4,a5,a6\n0,0,0,0,0,0,nan\n");
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("line 2: column `a6`: value is not finite"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn fk_exits_2_on_non_convergence_and_out_of_range_values() {
    let o = intersync(
        &["fk"],
        "t,a1,a2,a3,a4,a5,a6\n0,1.5,-1.5,1.5,-1.5,1.5,-1.5\n",
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).starts_with("intersync: line 2: "),
        "{}",
        stderr(&o)
    );
    let o = intersync(&["fk"], "t,a1,a2,a3,a4,a5,a6\n0,0,0,0,0,0,3\n");
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("line 2: leg 6: actuator value 3 outside"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn an_unreadable_input_file_exits_1() {
    let o = intersync(&["ik", "--input", "/nonexistent/poses.csv"], "");
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("/nonexistent/poses.csv: "),
        "{}",
        stderr(&o)
    );
}

#[test]
fn bench_sync_reports_release_lateness_and_rejects_a_bad_duration() {
    let o = intersync(&["bench", "sync", "--duration", "1.5", "--no-rt"], "");
    assert!(o.status.success(), "{}", stderr(&o));
    let line = stdout(&o);
    assert!(line.starts_with("mode Intermittent: "), "{line}");
    let releases: u64 = line
        .split_whitespace()
        .nth(2)
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no release count in {line}"));
    assert!(releases > 0, "no timed release in 1.5 s: {line}");
    assert!(line.contains("lateness p50 "), "{line}");

    let o = intersync(&["bench", "sync", "--duration", "0", "--no-rt"], "");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("duration_s = 0 is outside"),
        "{}",
        stderr(&o)
    );
}
