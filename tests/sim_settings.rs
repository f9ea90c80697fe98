//! The simulator's settings through the binary: a firmware file that still carries one of
//! the simulator's sections is refused (exit 2) with the key and its new home; a
//! `--sim-config` file that changes one setting is what the simulated part runs with; a bad
//! `--sim-config` is refused (exit 2) naming the file and the key, before anything starts,
//! by the commands that simulate that part; a part that is real reads no section of it.

mod sim_common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use sim_common::{sim, sim_config, text};

const DEFAULT: &str = include_str!("../firmware_cfg/default.toml");

fn intersync(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(args)
        .output()
        .unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The embedded default with `extra` appended, written to `dir/fw.toml`.
fn firmware(dir: &Path, extra: &str) -> PathBuf {
    let path = dir.join("fw.toml");
    std::fs::write(&path, format!("{DEFAULT}\n{extra}")).unwrap();
    path
}

#[test]
fn a_firmware_file_with_a_simulator_section_is_refused_with_its_new_home() {
    let dir = sim_common::scratch("settings", "moved");
    for (section, key, home) in [
        ("[camera]\nfps = 30.0\n", "camera", "[camera]"),
        ("[dvrk.sim]\nenabled = false\n", "dvrk.sim", "[arm]"),
        (
            "[can.sim]\ninject = [{ node = 3, at_s = 0.5, fault = \"emcy\" }]\n",
            "can.sim",
            "[drives]",
        ),
        (
            "[tasks.debridement.grasp]\nseed = 3\n",
            "tasks.debridement.grasp",
            "[grasp]",
        ),
        (
            "[experiments.cutting]\ntrials = 1\n",
            "experiments",
            "[experiments]",
        ),
    ] {
        let cfg = firmware(&dir, section);
        for args in [
            vec!["check-config", s(&cfg)],
            vec!["run", "--config", s(&cfg)],
            vec!["platform", "--config", s(&cfg), "--duration", "1"],
            vec!["sim", "cutting", "--config", s(&cfg)],
        ] {
            let o = intersync(&args);
            let err = text(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
            assert!(
                err.starts_with(&format!(
                    "intersync: {}: {key}: moved to the simulator settings: put it in a --sim-config file as {home}",
                    cfg.display()
                )),
                "{args:?}: {err}"
            );
        }
    }
}

#[test]
fn a_sim_config_that_changes_one_setting_is_what_the_simulator_runs() {
    let dir = sim_common::scratch("settings", "override");
    let run = |settings: Option<&Path>, out: &str| -> serde_json::Value {
        let out = dir.join(out);
        let mut args = vec!["cutting", "--trials", "1", "--out", s(&out)];
        if let Some(p) = settings {
            args.extend(["--sim-config", s(p)]);
        }
        let o = sim(&args);
        assert!(o.status.success(), "{}", text(&o.stderr));
        let json = std::fs::read_to_string(out.join("cutting.json")).unwrap();
        serde_json::from_str(&json).unwrap()
    };
    let embedded = run(None, "embedded");
    // Ten cuts take longer than 10 s: the shortened limit stops every trial.
    let short = sim_config(&dir, "[experiments]\ntime_limit_s = 10.0\n");
    let limited = run(Some(&short), "limited");
    let trials = |v: &serde_json::Value| v["trials"].as_array().unwrap().clone();
    assert_eq!(trials(&embedded).len(), 3);
    let intermittent = trials(&embedded)
        .into_iter()
        .find(|t| t["mode"] == "intermittent")
        .unwrap();
    assert_eq!(intermittent["finished"], true, "{embedded}");
    assert!(
        intermittent["time_s"].as_f64().unwrap() > 10.0,
        "{embedded}"
    );
    assert_eq!(trials(&limited).len(), 3);
    for t in trials(&limited) {
        assert_eq!(t["finished"], false, "{t}");
        assert!(t["time_s"].as_f64().unwrap() <= 10.0 + 1e-9, "{t}");
    }
}

#[test]
fn a_bad_sim_config_is_refused_naming_the_file_and_the_key() {
    let dir = sim_common::scratch("settings", "bad");
    // `platform` runs only the drives: it reads `[drives]` alone.
    for (name, settings, key) in [
        ("rate.toml", "[arm]\nrate_hz = 0.0\n", "arm.rate_hz"),
        (
            "node.toml",
            "[drives]\ninject = [{ node = 9, at_s = 1, fault = \"stall\" }]\n",
            "drives.inject[0].node",
        ),
        ("fps.toml", "[camera]\nfps = -1.0\n", "camera.fps"),
        (
            "tau.toml",
            "[drives.actuator]\ntime_constant_s = 0.0\n",
            "drives.actuator.time_constant_s",
        ),
        ("unknown.toml", "[arm]\nenabled = true\n", "arm.enabled"),
    ] {
        let path = dir.join(name);
        std::fs::write(&path, settings).unwrap();
        let mut commands = vec![
            vec!["run", "--sim-config", s(&path)],
            vec!["sim", "cutting", "--trials", "1", "--sim-config", s(&path)],
        ];
        if key.starts_with("drives.") {
            commands.push(vec![
                "platform",
                "--duration",
                "1",
                "--sim-config",
                s(&path),
            ]);
        }
        for args in commands {
            let o = intersync(&args);
            let err = text(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
            assert!(
                err.starts_with(&format!("intersync: {}: {key}: ", path.display())),
                "{args:?}: {err}"
            );
            assert!(text(&o.stdout).is_empty(), "{args:?}: nothing ran");
        }
    }
    let missing = dir.join("missing.toml");
    let o = intersync(&["run", "--sim-config", s(&missing)]);
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.starts_with(&format!("intersync: {}: cannot read: ", missing.display())),
        "{err}"
    );
}

#[test]
fn an_unknown_section_is_refused_by_every_simulated_part() {
    let dir = sim_common::scratch("settings", "section");
    let path = sim_config(&dir, "[platform]\nname = \"x\"\n");
    for args in [
        vec!["run", "--sim-config", s(&path)],
        vec!["platform", "--duration", "1", "--sim-config", s(&path)],
        vec!["sim", "cutting", "--trials", "1", "--sim-config", s(&path)],
    ] {
        let o = intersync(&args);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.starts_with(&format!("intersync: {}: platform: ", path.display())),
            "{args:?}: {err}"
        );
    }
}

#[test]
fn a_part_that_is_real_reads_no_simulator_settings() {
    let dir = sim_common::scratch("settings", "real");
    // Not TOML at all: any part that read the file would refuse it.
    let broken = sim_config(&dir, "bad = [\n");
    // `platform` on the simulated bus reads `[drives]` only: a broken camera is not its.
    let camera = dir.join("camera.toml");
    std::fs::write(&camera, "[camera]\nfps = 0.0\n").unwrap();
    let o = intersync(&["platform", "--duration", "0.2", "--sim-config", s(&camera)]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    // Every part real (the box example, on a serial adapter that is not there): the run
    // gets as far as opening the bus, and stops for that, not for the simulator's file.
    let boxed = concat!(env!("CARGO_MANIFEST_DIR"), "/firmware_cfg/box-example.toml");
    let tty = dir.join("no-such-tty");
    let can = format!("slcan:{}", tty.display());
    for args in [
        vec!["run", "--config", boxed, "--can", &can, "--time-limit", "1"],
        vec![
            "platform",
            "--config",
            boxed,
            "--can",
            &can,
            "--duration",
            "1",
        ],
    ] {
        let o = intersync(&[&args[..], &["--sim-config", s(&broken)]].concat());
        let err = text(&o.stderr);
        assert!(err.starts_with("parts: CAN drives real"), "{args:?}: {err}");
        assert!(err.contains("no-such-tty"), "{args:?}: {err}");
        assert!(!err.contains(s(&broken)), "{args:?}: {err}");
        assert!(!o.status.success(), "{args:?}: {err}");
    }
}
