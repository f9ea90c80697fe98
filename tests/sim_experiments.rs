//! `intersync sim` through the binary: the documented output files and JSON shapes, seeds
//! that give the same bytes whatever the number of workers, and the errors for a bad
//! `[experiments]` value, an unknown experiment and an unwritable `--out`. Small settings
//! keep each run to a fraction of a second.

mod sim_common;

use std::path::{Path, PathBuf};

use sim_common::{sim, sim_config, text};

/// Trials of at most 200 s (and short lists, [`sim_common::SHORT_LISTS`]).
const SMALL: &str = "
[experiments]
time_limit_s = 200.0
";

/// Every experiment, as `intersync sim` names it.
const EXPERIMENTS: [&str; 5] = [
    "cutting",
    "frequency-sweep",
    "multi-axis",
    "debridement",
    "latency",
];

/// A fresh directory for one test.
fn scratch(name: &str) -> PathBuf {
    sim_common::scratch("sim", name)
}

/// Runs `experiment` with the small config into `dir/out`; returns the output directory and
/// what was printed.
fn run_small(dir: &Path, experiment: &str, extra_args: &[&str]) -> (PathBuf, String) {
    std::fs::create_dir_all(dir).unwrap();
    let cfg = sim_config(dir, &format!("{SMALL}{}", sim_common::SHORT_LISTS));
    let out = dir.join("out");
    let mut args = vec![
        experiment,
        "--sim-config",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra_args);
    let o = sim(&args);
    assert!(o.status.success(), "{}", text(&o.stderr));
    (out, text(&o.stdout))
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn assert_svg(path: &Path) {
    let svg = std::fs::read_to_string(path).unwrap();
    assert!(svg.starts_with("<svg"), "{}", path.display());
    assert!(svg.contains("xmlns=\"http://www.w3.org/2000/svg\""));
    assert!(svg.trim_end().ends_with("</svg>"), "{}", path.display());
}

#[test]
fn cutting_writes_the_documented_json_table_and_figure() {
    let (out, stdout) = run_small(&scratch("cutting"), "cutting", &["--trials", "2"]);
    assert!(
        stdout.contains("| Controller | Trial 1 Finish |"),
        "{stdout}"
    );
    assert!(stdout.contains("sim cutting: 6 trials, "), "{stdout}");
    assert!(stdout.contains("× real time)"), "{stdout}");

    let v = json(&out.join("cutting.json"));
    let top: Vec<&String> = v.as_object().unwrap().keys().collect();
    assert_eq!(top, ["trials"]);
    let trials = v["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 6);
    for (i, t) in trials.iter().enumerate() {
        let mut keys: Vec<&String> = t.as_object().unwrap().keys().collect();
        keys.sort();
        assert_eq!(
            keys,
            ["finished", "max_error_mm", "mode", "time_s", "trial"],
            "{t}"
        );
        assert_eq!(t["mode"], ["none", "full", "intermittent"][i / 2], "{t}");
        assert_eq!(t["trial"], (i % 2 + 1) as u64, "{t}");
        let finished = t["finished"].as_bool().unwrap();
        assert_eq!(t["max_error_mm"].is_null(), !finished, "{t}");
        if finished {
            assert!(t["max_error_mm"].as_f64().unwrap() >= 0.0);
        }
        assert!(t["time_s"].as_f64().unwrap() > 0.0, "{t}");
    }
    let md = std::fs::read_to_string(out.join("cutting.md")).unwrap();
    assert!(md.contains("| No Sync "), "{md}");
    assert!(md.contains("| Int. Sync "), "{md}");
    assert_svg(&out.join("cutting.svg"));
}

#[test]
fn the_same_seed_gives_the_same_bytes_on_one_or_two_workers() {
    let dir = scratch("jobs");
    let (one, _) = run_small(&dir.join("a"), "latency", &["--jobs", "1", "--seed", "7"]);
    let (two, _) = run_small(&dir.join("b"), "latency", &["--jobs", "2", "--seed", "7"]);
    let (other, _) = run_small(&dir.join("c"), "latency", &["--jobs", "2", "--seed", "8"]);
    let read = |d: &Path| std::fs::read(d.join("latency.json")).unwrap();
    assert_eq!(read(&one), read(&two));
    assert_ne!(read(&one), read(&other), "the seed changes the trials");
    assert_eq!(
        std::fs::read(one.join("latency.md")).unwrap(),
        std::fs::read(two.join("latency.md")).unwrap()
    );
}

#[test]
fn all_runs_every_experiment_with_its_documented_shape() {
    let dir = scratch("all");
    let (out, _) = run_small(&dir, "all", &["--trials", "1"]);
    for name in EXPERIMENTS {
        assert!(out.join(format!("{name}.md")).is_file(), "{name}");
        assert_svg(&out.join(format!("{name}.svg")));
    }
    let sweep = json(&out.join("frequency-sweep.json"));
    assert_eq!(sweep["mode"], "intermittent");
    assert_eq!(sweep["trials"][1]["frequency_hz"], 0.2);

    let multi = json(&out.join("multi-axis.json"));
    assert_eq!(multi["motions"][1]["motion"], "6d");
    assert_eq!(multi["trials"].as_array().unwrap().len(), 2);

    let deb = json(&out.join("debridement.json"));
    let modes = deb["modes"].as_array().unwrap();
    assert_eq!(modes.len(), 2);
    assert_eq!(modes[0]["mode"], "none");
    assert_eq!(modes[1]["mode"], "intermittent");
    for t in deb["trials"].as_array().unwrap() {
        let attempted = t["attempted"].as_u64().unwrap();
        assert!((1..=20).contains(&attempted), "{t}");
        assert!(t["successful"].as_u64().unwrap() <= attempted, "{t}");
    }

    let lat = json(&out.join("latency.json"));
    assert_eq!(lat["points"].as_array().unwrap().len(), 4);
    assert_eq!(lat["points"][3]["spread_s"], 0.576);
    assert_eq!(lat["points"][3]["mode"], "intermittent");
}

#[test]
fn a_bad_experiments_value_names_the_key() {
    let dir = scratch("bad");
    let cfg = sim_config(&dir, "[experiments.latency]\nspreads_s = [0.1, 0.9]\n");
    let o = sim(&["latency", "--sim-config", cfg.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let err = text(&o.stderr);
    assert!(err.contains("experiments.latency.spreads_s[1]"), "{err}");
    let cfg = sim_config(&dir, "[experiments.cutting]\ntrails = 3\n");
    let o = sim(&["cutting", "--sim-config", cfg.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("trails"), "{}", text(&o.stderr));
}

#[test]
fn an_unknown_experiment_is_rejected_with_the_valid_names() {
    let o = sim(&["table-9"]);
    assert_eq!(o.status.code(), Some(2));
    let err = text(&o.stderr);
    for name in EXPERIMENTS {
        assert!(err.contains(name), "{err}");
    }
}

#[test]
fn an_unwritable_out_fails_before_any_trial() {
    let dir = scratch("unwritable");
    let file = dir.join("a-file");
    std::fs::write(&file, "").unwrap();
    let out = file.join("out");
    let o = sim(&["cutting", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o.stderr);
    assert!(err.contains("--out") && err.contains("a-file"), "{err}");
    assert!(text(&o.stdout).is_empty());
}
