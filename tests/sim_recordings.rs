//! `intersync sim` on recordings through the binary: `cutting` and `debridement --motion`
//! (every mode, seeded offsets shared by the modes, output independent of `--jobs`), and
//! `patient --traces` (a row per trace and mode; a trace that does not fit the platform is a
//! skipped row with its reason, exit 2 only when nothing can run). A 60 s time limit keeps
//! every trial short.

mod sim_common;

use std::path::{Path, PathBuf};

use sim_common::{sim, sim_config, text};
const TRACES: &str = "tests/data/patient-motion";
const LIVER: &str = "tests/data/patient-motion/lark-mean-motion-2-111.txt";
/// The liver trace's length, s (its last row).
const LIVER_S: f64 = 313.8;

fn scratch(name: &str) -> PathBuf {
    sim_common::scratch("rec", name)
}

/// The simulator's settings with 60 s trials (the least tail a recording may have).
fn short(dir: &Path) -> PathBuf {
    sim_config(
        dir,
        "[experiments]\ntime_limit_s = 60.0\nrecording_tail_s = 60.0\n",
    )
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn json(path: PathBuf) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

fn cutting_on_liver(dir: &Path, out: &str, seed: &str, jobs: &str, trials: &str) -> String {
    let cfg = short(dir);
    let out = dir.join(out);
    let o = sim(&[
        "cutting",
        "--motion",
        LIVER,
        "--motion-format",
        "interact",
        "--trials",
        trials,
        "--seed",
        seed,
        "--jobs",
        jobs,
        "--sim-config",
        s(&cfg),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    std::fs::read_to_string(out.join("cutting.json")).unwrap()
}

#[test]
fn cutting_on_a_recording_runs_every_mode_from_a_shared_seeded_offset() {
    let dir = scratch("cutting");
    let body = cutting_on_liver(&dir, "a", "1", "2", "1");
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    let trials = v["trials"].as_array().unwrap();
    let modes: Vec<&str> = trials.iter().map(|t| t["mode"].as_str().unwrap()).collect();
    assert_eq!(modes, ["none", "full", "intermittent"]);
    let offset = trials[0]["offset_s"].as_f64().unwrap();
    assert!((0.0..=LIVER_S - 60.0).contains(&offset), "{offset}");
    for t in trials {
        assert_eq!(t["trial"], 1);
        assert_eq!(
            t["offset_s"].as_f64(),
            Some(offset),
            "the modes share the stretch"
        );
        assert!(t["finished"].is_boolean());
        let time = t["time_s"].as_f64().unwrap();
        assert!(time > 0.0 && time <= 60.0 + 1e-9, "{time}");
        assert_eq!(t["max_error_mm"].is_null(), t["finished"] == false);
    }
    let md = std::fs::read_to_string(dir.join("a/cutting.md")).unwrap();
    assert!(
        md.contains("recording `lark-mean-motion-2-111.txt`"),
        "{md}"
    );
    assert!(dir.join("a/cutting.svg").exists());
}

#[test]
fn seeds_reproduce_and_jobs_do_not_change_the_output() {
    let dir = scratch("seeds");
    let one = cutting_on_liver(&dir, "j1", "5", "1", "2");
    let two = cutting_on_liver(&dir, "j2", "5", "2", "2");
    assert_eq!(one, two);
    let other = cutting_on_liver(&dir, "s6", "6", "2", "2");
    let offsets = |body: &str| -> Vec<f64> {
        let v: serde_json::Value = serde_json::from_str(body).unwrap();
        v["trials"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t["offset_s"].as_f64().unwrap())
            .collect()
    };
    let (a, b) = (offsets(&one), offsets(&other));
    assert_eq!(a.len(), 6);
    assert_ne!(a[0], a[1], "each trial has its own offset");
    assert_ne!(a, b, "another seed, other offsets");
}

#[test]
fn debridement_on_a_recording_keeps_its_modes() {
    let dir = scratch("debridement");
    let cfg = short(&dir);
    let out = dir.join("out");
    let o = sim(&[
        "debridement",
        "--motion",
        LIVER,
        "--motion-format",
        "interact",
        "--trials",
        "1",
        "--sim-config",
        s(&cfg),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let v = json(out.join("debridement.json"));
    let trials = v["trials"].as_array().unwrap();
    let modes: Vec<&str> = trials.iter().map(|t| t["mode"].as_str().unwrap()).collect();
    assert_eq!(modes, ["none", "intermittent"]);
    assert_eq!(trials[0]["offset_s"], trials[1]["offset_s"]);
    assert_eq!(v["modes"].as_array().unwrap().len(), 2);
}

#[test]
fn patient_writes_a_row_per_trace_and_mode() {
    let dir = scratch("patient");
    let cfg = short(&dir);
    let out = dir.join("out");
    let o = sim(&[
        "patient",
        "--traces",
        TRACES,
        "--trials",
        "1",
        "--sim-config",
        s(&cfg),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let md = std::fs::read_to_string(out.join("patient.md")).unwrap();
    let names = [
        "lark-mean-motion-2-111.txt",
        "prostate-erratic.txt",
        "sabr-high-motion.txt",
    ];
    for name in names {
        for who in ["No Sync", "Full Sync", "Int. Sync"] {
            let rows = md
                .lines()
                .filter(|l| l.starts_with(&format!("| {name}")) && l.contains(who))
                .count();
            assert_eq!(rows, 1, "{name} {who}:\n{md}");
        }
    }
    let v = json(out.join("patient.json"));
    let traces = v["traces"].as_array().unwrap();
    let got: Vec<&str> = traces
        .iter()
        .map(|t| t["trace"].as_str().unwrap())
        .collect();
    assert_eq!(got, names);
    for t in traces {
        assert!(t["skipped"].is_null(), "{t}");
        assert_eq!(t["modes"].as_array().unwrap().len(), 3);
        assert_eq!(t["trials"].as_array().unwrap().len(), 3);
    }
    assert!(
        std::fs::read_to_string(out.join("patient.svg"))
            .unwrap()
            .contains("<svg")
    );
}

#[test]
fn a_trace_that_does_not_fit_is_a_skipped_row_and_exit_2_only_if_none_runs() {
    let dir = scratch("skip");
    let cfg = short(&dir);
    let traces = dir.join("traces");
    std::fs::create_dir_all(&traces).unwrap();
    // ±60 mm superior–inferior: beyond the default platform's x.
    let wide: String = (0..=1000)
        .map(|k| {
            let t = k as f64 * 0.2;
            let y = 60.0 * (2.0 * std::f64::consts::PI * t / 4.0).sin();
            format!("{t:.1} 0 {y:.4} 0 0 0 0\n")
        })
        .collect();
    std::fs::write(traces.join("a-wide.txt"), wide).unwrap();
    std::fs::write(traces.join("notes.md"), "not a trace").unwrap();
    let out = dir.join("out");
    let o = sim(&[
        "patient",
        "--traces",
        s(&traces),
        "--sim-config",
        s(&cfg),
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o.stderr));
    let stderr = text(&o.stderr);
    assert!(stderr.contains("no trace could run"), "{stderr}");
    assert!(stderr.contains("a-wide.txt: axis x at t = "), "{stderr}");
    std::fs::copy(LIVER, traces.join("b-liver.txt")).unwrap();
    let o = sim(&[
        "patient",
        "--traces",
        s(&traces),
        "--trials",
        "1",
        "--sim-config",
        s(&cfg),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let v = json(out.join("patient.json"));
    let traces_json = v["traces"].as_array().unwrap();
    assert_eq!(traces_json.len(), 2);
    assert_eq!(traces_json[0]["trace"], "a-wide.txt");
    let why = traces_json[0]["skipped"].as_str().unwrap();
    assert!(why.contains("outside the workspace"), "{why}");
    assert_eq!(traces_json[1]["modes"].as_array().unwrap().len(), 3);
    let md = std::fs::read_to_string(out.join("patient.md")).unwrap();
    assert!(
        md.lines()
            .any(|l| l.starts_with("| a-wide.txt") && l.contains("skipped")),
        "{md}"
    );
}

#[test]
fn recordings_and_traces_are_refused_where_they_do_not_apply() {
    let dir = scratch("refused");
    let out = dir.join("out");
    let refused = |args: &[&str], says: &str| {
        let o = sim(&[args, &["--out", s(&out)]].concat());
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o.stderr));
        assert!(
            text(&o.stderr).contains(says),
            "{args:?}: {}",
            text(&o.stderr)
        );
    };
    refused(&["multi-axis", "--motion", LIVER], "--motion applies to");
    refused(&["all", "--motion", LIVER], "--motion applies to");
    refused(
        &["cutting", "--traces", TRACES],
        "--traces DIR goes with `sim patient`",
    );
    refused(&["patient"], "--traces DIR goes with `sim patient`");
    refused(&["patient", "--traces", s(&dir)], "no trace files (*.txt)");
    let bad = dir.join("bad.txt");
    std::fs::write(&bad, "0 0 0 0 0 0 0\n0.2 0 0 0 0 0 zero\n").unwrap();
    let o = sim(&[
        "cutting",
        "--motion",
        s(&bad),
        "--motion-format",
        "interact",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert_eq!(
        text(&o.stderr),
        format!(
            "intersync: sim cutting: {}: line 2: column `rz`: `zero` is not a number\n",
            bad.display()
        ),
        "named once, with its line"
    );
}
