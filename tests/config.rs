//! One test for each documented config error: each names the file, key path and reason.

use intersync::config::{ConfigError, FirmwareConfig};

const DEFAULT: &str = include_str!("../firmware_cfg/default.toml");
const LINEAR: &str = include_str!("../firmware_cfg/linear_actuator.toml");

fn error_of(text: &str) -> ConfigError {
    FirmwareConfig::parse("firmware_cfg/x.toml", text).unwrap_err()
}

/// The default with `key = value` lines replaced (or appended to `section` when absent).
fn edit(base: &str, section: &str, key: &str, value: Option<&str>) -> String {
    let mut out = String::new();
    let mut done = false;
    let mut current = String::new();
    for line in base.lines() {
        if line.starts_with('[') {
            if current == section && !done {
                if let Some(v) = value {
                    out.push_str(&format!("{key} = {v}\n"));
                }
                done = true;
            }
            current = line.trim_matches(|c| c == '[' || c == ']').to_string();
        }
        if current == section && line.split('=').next().map(str::trim) == Some(key) {
            if let Some(v) = value {
                out.push_str(&format!("{key} = {v}\n"));
            }
            done = true;
            continue;
        }
        out.push_str(line);
        out.push('\n');
    }
    if let (false, Some(v)) = (done, value) {
        out.push_str(&format!("{key} = {v}\n"));
    }
    out
}

fn assert_invalid(text: &str, path: &str, reason_contains: &str) {
    let err = error_of(text);
    assert_eq!(err.path(), Some(path), "{err}");
    let msg = err.to_string();
    assert!(
        msg.starts_with(&format!("firmware_cfg/x.toml: {path}: ")),
        "{msg}"
    );
    assert!(msg.contains(reason_contains), "{msg}");
}

#[test]
fn shipped_configs_are_valid() {
    FirmwareConfig::embedded_default().unwrap();
    FirmwareConfig::parse("linear", LINEAR).unwrap();
}

#[test]
fn rod_not_longer_than_horn() {
    let err = error_of(&edit(DEFAULT, "platform", "rod_length_m", Some("0.02")));
    assert_eq!(
        err.to_string(),
        "firmware_cfg/x.toml: platform.rod_length_m: must be greater than horn_length_m (0.03)"
    );
}

#[test]
fn unknown_keys() {
    assert_invalid(
        &edit(DEFAULT, "platform", "colour", Some("\"red\"")),
        "platform.colour",
        "unknown field `colour`",
    );
    assert_invalid(
        &edit(DEFAULT, "platform.anchors", "base_radius", Some("0.1")),
        "platform.anchors.base_radius",
        "unknown field `base_radius`",
    );
    assert_invalid(
        &format!("{DEFAULT}\n[extras]\nx = 1\n"),
        "extras",
        "unknown field `extras`",
    );
}

#[test]
fn wrong_types_and_missing_keys() {
    assert_invalid(
        &edit(DEFAULT, "platform", "horn_length_m", Some("\"long\"")),
        "platform.horn_length_m",
        "invalid type",
    );
    assert_invalid(
        &edit(DEFAULT, "platform", "horn_length_m", None),
        "platform.horn_length_m",
        "is required",
    );
    assert_invalid(
        &edit(DEFAULT, "platform", "actuator", Some("\"hydraulic\"")),
        "platform.actuator",
        "unknown variant",
    );
    assert_invalid(
        &edit(DEFAULT, "platform.anchors", "base_radius_m", None),
        "platform.anchors.base_radius_m",
        "is required",
    );
    assert_invalid(
        &edit(DEFAULT, "platform", "horn_range_rad", Some("[1.0]")),
        "platform.horn_range_rad",
        "",
    );
}

#[test]
fn values_out_of_range() {
    assert_invalid(
        &edit(DEFAULT, "platform", "horn_length_m", Some("-0.01")),
        "platform.horn_length_m",
        "greater than 0",
    );
    assert_invalid(
        &edit(DEFAULT, "platform", "horn_length_m", Some("nan")),
        "platform.horn_length_m",
        "finite",
    );
    assert_invalid(
        &edit(DEFAULT, "platform", "horn_range_rad", Some("[0.5, -0.5]")),
        "platform.horn_range_rad",
        "min < max",
    );
    assert_invalid(
        &edit(DEFAULT, "platform", "horn_range_rad", Some("[-4.0, 0.5]")),
        "platform.horn_range_rad",
        "within [-π, π]",
    );
    assert_invalid(
        &edit(DEFAULT, "platform.anchors", "base_spacing_rad", Some("2.5")),
        "platform.anchors.base_spacing_rad",
        "[0, 2π/3)",
    );
    assert_invalid(
        &edit(DEFAULT, "limits", "max_velocity_rad_per_s", Some("0")),
        "limits.max_velocity_rad_per_s",
        "greater than 0",
    );
    assert_invalid(
        &edit(LINEAR, "platform", "stroke_m", Some("[0.3, 0.2]")),
        "platform.stroke_m",
        "min < max",
    );
    assert_invalid(
        &edit(LINEAR, "platform", "stroke_m", Some("[-0.1, 0.2]")),
        "platform.stroke_m",
        "greater than 0",
    );
}

#[test]
fn keys_of_the_other_actuator_kind() {
    assert_invalid(
        &edit(DEFAULT, "platform", "stroke_m", Some("[0.2, 0.3]")),
        "platform.stroke_m",
        "does not apply to a rotary platform",
    );
    assert_invalid(
        &edit(LINEAR, "platform", "rod_length_m", Some("0.2")),
        "platform.rod_length_m",
        "does not apply to a prismatic platform",
    );
    assert_invalid(
        &edit(LINEAR, "platform", "stroke_m", None),
        "platform.stroke_m",
        "is required",
    );
    assert_invalid(
        &edit(DEFAULT, "limits", "max_velocity_m_per_s", Some("1.0")),
        "limits.max_velocity_m_per_s",
        "does not apply to a rotary",
    );
}

/// The linear config with its multi-line `platform_m = [...]` list cut out.
fn linear_without_platform_anchors() -> String {
    let start = LINEAR.find("platform_m = [").unwrap();
    let end = start + LINEAR[start..].find("]\n\n").unwrap() + 2;
    format!("{}{}", &LINEAR[..start], &LINEAR[end..])
}

#[test]
fn anchor_lists() {
    assert_invalid(
        &linear_without_platform_anchors(),
        "platform.anchors.platform_m",
        "required when base_m",
    );
    assert_invalid(
        &edit(LINEAR, "platform.anchors", "base_radius_m", Some("0.1")),
        "platform.anchors.base_radius_m",
        "cannot be combined",
    );
    let five = LINEAR.replacen("    [0.147010, -0.029800, 0.000000],\n", "", 1);
    assert_invalid(&five, "platform.anchors.base_m", "invalid length 5");
    assert_invalid(
        &edit(LINEAR, "platform", "home_height_m", None),
        "platform.home_height_m",
        "asymmetric",
    );
}

#[test]
fn geometry_that_cannot_stand() {
    // A rod too short to span the horizontal distance between its anchors.
    let short = edit(
        &edit(DEFAULT, "platform", "rod_length_m", Some("0.03")),
        "platform",
        "horn_length_m",
        Some("0.02"),
    );
    assert_invalid(&short, "platform.rod_length_m", "too short");
    // An explicit home height that no leg can reach.
    assert_invalid(
        &edit(LINEAR, "platform", "home_height_m", Some("0.5")),
        "platform.home_height_m",
        "home pose is unreachable: leg 1",
    );
}

#[test]
fn syntax_errors_name_the_line() {
    let err = error_of("[platform]\nactuator = \"rotary\"\nhorn_length_m = = 3\n");
    let ConfigError::Syntax { line, .. } = err else {
        panic!("{err}")
    };
    assert_eq!(line, 3);
}

#[test]
fn unreadable_file() {
    let err = FirmwareConfig::load("/nonexistent/x.toml".as_ref()).unwrap_err();
    assert!(matches!(err, ConfigError::Io { .. }));
    assert!(
        err.to_string()
            .starts_with("/nonexistent/x.toml: cannot read")
    );
}

#[test]
fn rt_section() {
    assert_invalid(
        &edit(DEFAULT, "rt", "rate_hz", Some("0.0")),
        "rt.rate_hz",
        "[1, 20000]",
    );
    assert_invalid(
        &edit(DEFAULT, "rt", "priority", Some("120")),
        "rt.priority",
        "[1, 99]",
    );
    assert_invalid(
        &edit(DEFAULT, "rt", "cpu", Some("4096")),
        "rt.cpu",
        "does not exist",
    );
    assert_invalid(
        &edit(DEFAULT, "rt", "stop_ramp_s", Some("-1.0")),
        "rt.stop_ramp_s",
        "greater than 0",
    );
    assert_invalid(
        &edit(DEFAULT, "rt", "ik_fault_timeout_s", Some("nan")),
        "rt.ik_fault_timeout_s",
        "greater than 0",
    );
    assert_invalid(
        &edit(DEFAULT, "rt", "rate", Some("1.0")),
        "rt.rate",
        "unknown field",
    );
}

#[test]
fn can_bus_load_over_80_percent_is_rejected_with_the_numbers() {
    // 1050 Hz: the mean load (794 bits a cycle) is 83%, though the busiest cycle still fits.
    let err = error_of(&edit(DEFAULT, "rt", "rate_hz", Some("1050.0")));
    assert_eq!(err.path(), Some("can"), "{err}");
    let msg = err.to_string();
    assert!(msg.contains("exceeds 80%"), "{msg}");
    assert!(
        msg.contains("frames and") && msg.contains("bits per cycle") && msg.contains("1050 Hz"),
        "{msg}"
    );
    // 1500 Hz: the busiest cycle (870 bits) does not fit in 666 bit times at all.
    let err = error_of(&edit(DEFAULT, "rt", "rate_hz", Some("1500.0")));
    assert!(
        err.to_string().contains("peak cycle needs 870 bit times"),
        "{err}"
    );
    let ok = FirmwareConfig::embedded_default().unwrap();
    assert!(ok.bus_load.percent > 50.0 && ok.bus_load.percent <= 80.0);
}

#[test]
fn the_simulators_sections_are_refused_with_their_new_home() {
    for (section, path, home) in [
        (
            "[can.sim.drive]\ntime_constant_s = 0.01\n",
            "can.sim",
            "[drives]",
        ),
        ("[can.sim]\ninject = []\n", "can.sim", "[drives]"),
        (
            "[dvrk.sim.servo_latency]\ndistribution = \"fixed\"\nlatency_s = 0.1\n",
            "dvrk.sim",
            "[arm]",
        ),
        ("[dvrk.sim]\nenabled = false\n", "dvrk.sim", "[arm]"),
        ("[camera]\nsimulated = false\n", "camera", "[camera]"),
        (
            "[tasks.debridement.grasp]\nregistration_error_m = 0.0\n",
            "tasks.debridement.grasp",
            "[grasp]",
        ),
        (
            "[experiments]\ntime_limit_s = 60.0\n",
            "experiments",
            "[experiments]",
        ),
    ] {
        assert_invalid(
            &format!("{DEFAULT}\n{section}"),
            path,
            &format!("moved to the simulator settings: put it in a --sim-config file as {home}"),
        );
    }
    // The box facts that replace the simulator's switches.
    assert_invalid(
        &format!("{DEFAULT}\n[camera]\nsimulated = false\n"),
        "camera",
        "`vision.backend = \"sim\" | \"udp\"`",
    );
    assert_invalid(
        &format!("{DEFAULT}\n[dvrk.sim]\nenabled = false\n"),
        "dvrk.sim",
        "`dvrk.backend = \"sim\" | \"udp\"`",
    );
}

#[test]
fn simulator_model_parameters() {
    use intersync::sim::settings::SimSettings;
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let invalid = |text: &str, path: &str, reason: &str| {
        let err = SimSettings::parse("sim-x.toml", text, &cfg).unwrap_err();
        assert_eq!(err.path(), Some(path), "{err}");
        let msg = err.to_string();
        assert!(msg.starts_with(&format!("sim-x.toml: {path}: ")), "{msg}");
        assert!(msg.contains(reason), "{msg}");
    };
    invalid(
        "[drives.actuator]\ntime_constant_s = 0\n",
        "drives.actuator.time_constant_s",
        "outside (0, 10]",
    );
    invalid(
        "[arm.servo_latency]\ndistribution = \"uniform\"\nmin_s = 0.5\nmax_s = 0.1\n",
        "arm.servo_latency.max_s",
        "below min_s",
    );
    invalid(
        "[grasp]\ninclusion_size_m = [0.005, 0.008, 0.002]\n",
        "grasp.inclusion_size_m[1]",
        "does not fit the gripper's throw",
    );
    invalid(
        "[grasp]\nregistration_error_m = -0.001\n",
        "grasp.registration_error_m",
        "outside [0, 0.1]",
    );
    invalid(
        "[drives]\ninject = [{ node = 7, at_s = 1, fault = \"emcy\" }]\n",
        "drives.inject[0].node",
        "is not one of can.canopen_csp.node_ids",
    );
    assert_invalid(
        &edit(DEFAULT, "estimator", "still", Some("{ span_s = 0.5 }")),
        "estimator.still.span_s",
        "outside [1,",
    );
}

const BOX: &str = include_str!("../firmware_cfg/box-example.toml");

#[test]
fn the_box_example_is_valid_and_requires_every_part_real() {
    let cfg = FirmwareConfig::parse("box", BOX).unwrap();
    let parts = cfg.parts(None);
    assert!(parts.iter().all(|p| p.real), "{parts:?}");
    assert_eq!(cfg.deployment.require_real.len(), 3);
}

#[test]
fn a_required_part_the_config_simulates_is_refused() {
    assert_invalid(
        &edit(BOX, "can", "backend", Some("\"sim\"")),
        "deployment.require_real",
        "requires a real `can`, but can.backend selects the six simulated CiA 402 drives",
    );
    assert_invalid(
        &edit(BOX, "vision", "backend", Some("\"sim\"")),
        "deployment.require_real",
        "requires a real `camera`, but vision.backend selects the simulated camera",
    );
    assert_invalid(
        &edit(BOX, "dvrk", "backend", Some("\"sim\"")),
        "deployment.require_real",
        "requires a real `arm`, but dvrk.backend selects the simulated arm",
    );
    // Opt-in: dropping a part from the list lets it be simulated.
    let arm_simulated = edit(
        &edit(BOX, "dvrk", "backend", Some("\"sim\"")),
        "deployment",
        "require_real",
        Some("[\"can\", \"camera\"]"),
    );
    FirmwareConfig::parse("box", &arm_simulated).unwrap();
}

#[test]
fn deployment_section_errors() {
    assert_invalid(
        &format!("{DEFAULT}\n[deployment]\nrequire_real = [\"can\", \"can\"]\n"),
        "deployment.require_real",
        "names `can` twice",
    );
    let err = error_of(&edit(BOX, "deployment", "require_real", Some("[\"gpu\"]")));
    let msg = err.to_string();
    assert!(msg.contains("gpu") && msg.contains("can"), "{msg}");
}

fn registration_config(dir: &std::path::Path, section: &str) -> std::path::PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join("box.toml");
    std::fs::write(&path, format!("{DEFAULT}\n[registration]\n{section}\n")).unwrap();
    path
}

fn scratch(tag: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "intersync-registration-{tag}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/registration");
const HOME: &str = "marker_home_in_camera = [0.01, -0.02, 0.35, 0.0, 0.0, 0.0]";

#[test]
fn the_dvrk_registration_file_sets_the_frames_and_the_pivot() {
    let dir = scratch("file");
    let opencv = FirmwareConfig::load(&registration_config(
        &dir,
        &format!("file = \"{FIXTURES}/PSM1-registration-open-cv.json\"\n{HOME}"),
    ))
    .unwrap();
    let r = opencv.vision.registration;
    assert!(!r.is_identity());
    // The camera at (−0.004, 0.012, 0.38) in the base, looking down; the marker 0.35 m in
    // front of it, at (0.01, −0.02) in its image plane.
    let pivot = r.marker_home_in_base();
    let expected = [0.016, 0.002, 0.03];
    for (got, want) in pivot.iter().zip(expected) {
        assert!((got - want).abs() < 1e-12, "{pivot:?}");
    }
    assert_eq!(opencv.sync.marker_origin_m, Some(pivot));
    // The dVRK-format twin gives the same registration.
    let dvrk = FirmwareConfig::load(&registration_config(
        &dir,
        &format!(
            "file = \"{FIXTURES}/PSM1-registration-dVRK.json\"\nconvention = \"dvrk\"\n{HOME}"
        ),
    ))
    .unwrap();
    let d = dvrk.vision.registration.marker_home_in_base();
    for (a, b) in d.iter().zip(pivot) {
        assert!((a - b).abs() < 1e-12, "{d:?} vs {pivot:?}");
    }
    // A relative path is read from the config file's directory; a set pivot is kept.
    std::fs::copy(
        format!("{FIXTURES}/PSM1-registration-open-cv.json"),
        dir.join("reg.json"),
    )
    .unwrap();
    let relative = FirmwareConfig::load(&registration_config(
        &dir,
        &format!("file = \"reg.json\"\n{HOME}"),
    ))
    .unwrap();
    assert_eq!(relative.vision.registration, r);
    let kept = dir.join("kept.toml");
    std::fs::write(
        &kept,
        format!(
            "{}\n[registration]\nfile = \"reg.json\"\n{HOME}\n",
            edit(DEFAULT, "sync", "marker_origin_m", Some("[0.0, 0.0, 0.01]"))
        ),
    )
    .unwrap();
    let kept = FirmwareConfig::load(&kept).unwrap();
    assert_eq!(kept.sync.marker_origin_m, Some([0.0, 0.0, 0.01]));
    let inline = FirmwareConfig::load(&registration_config(
        &dir,
        &format!(
            "camera_from_base = [[0.0, -1.0, 0.0, 0.012], [-1.0, 0.0, 0.0, -0.004], [0.0, 0.0, -1.0, 0.38], [0.0, 0.0, 0.0, 1.0]]\n{HOME}"
        ),
    ))
    .unwrap();
    assert_eq!(inline.vision.registration, r);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn registration_errors_name_the_key_and_the_file() {
    let dir = scratch("errors");
    let check = |section: &str, key: &str, reason: &str| {
        let err = FirmwareConfig::load(&registration_config(&dir, section)).unwrap_err();
        assert_eq!(err.path(), Some(key), "{err}");
        assert!(err.to_string().contains(reason), "{err}");
    };
    check(
        HOME,
        "registration.file",
        "is required (or `camera_from_base`)",
    );
    check(
        &format!(
            "file = \"a.json\"\ncamera_from_base = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]\n{HOME}"
        ),
        "registration.file",
        "not both",
    );
    check(
        &format!("file = \"missing.json\"\n{HOME}"),
        "registration.file",
        "missing.json: cannot read",
    );
    std::fs::write(
        dir.join("junk.json"),
        "{\"base-frame\": {\"transform\": [1, 2]}}",
    )
    .unwrap();
    check(
        &format!("file = \"junk.json\"\n{HOME}"),
        "registration.file",
        "junk.json: not a dVRK registration",
    );
    std::fs::write(
        dir.join("mirror.json"),
        "{\"base-frame\": {\"reference-frame\": \"c\", \"transform\": [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}}",
    )
    .unwrap();
    check(
        &format!("file = \"mirror.json\"\n{HOME}"),
        "registration.file",
        "mirror.json: base-frame.transform: its rotation is a reflection",
    );
    check(
        &format!(
            "camera_from_base = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.1, 1.0]]\n{HOME}"
        ),
        "registration.camera_from_base",
        "last row must be [0, 0, 0, 1]",
    );
    check(
        &format!(
            "camera_from_base = [[1.0, 0.0, 0.0, 20.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]\n{HOME}"
        ),
        "registration.camera_from_base",
        "farther than 10 m",
    );
    check(
        "camera_from_base = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]",
        "registration.marker_home_in_camera",
        "is required",
    );
    let _ = std::fs::remove_dir_all(&dir);
}
