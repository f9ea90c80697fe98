//! `intersync sim EXPERIMENT --shard K/N` and `intersync sim merge` through the binary: three
//! shards merged give the single run's `NAME.md`, `.json` and `.svg` byte for byte (every
//! experiment of `sim all`, `cutting --motion` and `patient --traces`), and a merge refuses
//! a missing, repeated or foreign slice, as `--shard` refuses a bad K/N. Short trials keep
//! each run to about a second.

mod sim_common;

use std::path::{Path, PathBuf};
use std::process::Output;

use sim_common::{sim, sim_config, text};

/// Trials of at most 40 s, the least tail a recording may have, and short lists
/// ([`sim_common::SHORT_LISTS`]).
const SMALL: &str = "
[experiments]
time_limit_s = 40.0
recording_tail_s = 60.0
";

const LIVER: &str = "tests/data/patient-motion/lark-mean-motion-2-111.txt";

const SHARDS: u32 = 3;

/// The simulator's settings of the runs.
fn small() -> String {
    format!("{SMALL}{}", sim_common::SHORT_LISTS)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `intersync sim ARGS --sim-config SIM --out DIR`; asserts success.
fn sim_ok(args: &[&str], cfg: &Path, out: &Path) -> String {
    let mut all = args.to_vec();
    all.extend(["--sim-config", s(cfg), "--out", s(out)]);
    let o = sim(&all);
    assert!(o.status.success(), "{args:?}: {}", text(&o.stderr));
    text(&o.stdout)
}

/// `intersync sim merge DIRS --out OUT`.
fn merge(dirs: &[&Path], out: &Path) -> Output {
    let mut args = vec!["merge"];
    args.extend(dirs.iter().map(|d| s(d)));
    args.extend(["--out", s(out)]);
    sim(&args)
}

/// Runs `args` whole into `dir/single` and as three shards into `dir/shard-K`; returns the
/// single run's directory and the shards'.
fn single_and_shards(dir: &Path, args: &[&str]) -> (PathBuf, Vec<PathBuf>) {
    let cfg = sim_config(dir, &small());
    let single = dir.join("single");
    sim_ok(args, &cfg, &single);
    let shards = (1..=SHARDS)
        .map(|k| {
            let out = dir.join(format!("shard-{k}"));
            let shard = format!("{k}/{SHARDS}");
            let mut sharded = args.to_vec();
            sharded.extend(["--shard", &shard]);
            let stdout = sim_ok(&sharded, &cfg, &out);
            assert!(stdout.contains(&format!("shard {shard}, ")), "{stdout}");
            out
        })
        .collect();
    (single, shards)
}

/// The files of `dir` by name, with their bytes.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let path = e.unwrap().path();
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&path).unwrap())
        })
        .collect();
    out.sort();
    out
}

/// Merges `shards` into `dir/merged` and asserts it holds exactly the single run's files.
fn assert_merge_is_single(dir: &Path, single: &Path, shards: &[PathBuf], names: &[&str]) {
    let merged = dir.join("merged");
    let dirs: Vec<&Path> = shards.iter().map(PathBuf::as_path).collect();
    let o = merge(&dirs, &merged);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let want = files(single);
    let expected: Vec<String> = names
        .iter()
        .flat_map(|n| ["json", "md", "svg"].map(|ext| format!("{n}.{ext}")))
        .collect();
    let mut got_names: Vec<String> = want.iter().map(|(n, _)| n.clone()).collect();
    got_names.sort();
    let mut expected_sorted = expected.clone();
    expected_sorted.sort();
    assert_eq!(got_names, expected_sorted, "the single run's files");
    let got = files(&merged);
    assert_eq!(got.len(), want.len());
    for ((gn, gb), (wn, wb)) in got.iter().zip(&want) {
        assert_eq!(gn, wn);
        assert!(gb == wb, "{gn} differs from the single run's");
    }
}

#[test]
fn three_shards_merged_are_the_single_run_of_every_experiment() {
    let dir = sim_common::scratch("shard", "all");
    let (single, shards) = single_and_shards(&dir, &["all", "--trials", "1"]);
    // Each shard holds its own slice of every experiment.
    for (k, shard) in shards.iter().enumerate() {
        let name = format!("cutting.shard-{}-of-{SHARDS}.json", k + 1);
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(shard.join(name)).unwrap()).unwrap();
        assert_eq!(v["run"]["experiment"], "cutting");
        assert_eq!(v["shard"]["index"], k + 1);
        assert_eq!(v["planned"], 3);
        assert_eq!(v["trials"].as_array().unwrap().len(), 1);
    }
    assert_merge_is_single(
        &dir,
        &single,
        &shards,
        &[
            "cutting",
            "frequency-sweep",
            "multi-axis",
            "debridement",
            "latency",
        ],
    );
}

#[test]
fn recordings_and_traces_merge_to_the_single_run() {
    let dir = sim_common::scratch("shard", "recordings");
    let (single, shards) = single_and_shards(
        &dir,
        &[
            "cutting",
            "--motion",
            LIVER,
            "--motion-format",
            "interact",
            "--trials",
            "2",
            "--seed",
            "7",
        ],
    );
    assert_merge_is_single(&dir.join("motion"), &single, &shards, &["cutting"]);

    // Patient over a directory with a trace and a file that cannot be played (a skipped row).
    let traces = dir.join("traces");
    std::fs::create_dir_all(&traces).unwrap();
    std::fs::copy(LIVER, traces.join("b-liver.txt")).unwrap();
    std::fs::write(traces.join("a-broken.txt"), "not a trace\n").unwrap();
    let patient = dir.join("patient");
    std::fs::create_dir_all(&patient).unwrap();
    let (single, shards) = single_and_shards(
        &patient,
        &["patient", "--traces", s(&traces), "--trials", "1"],
    );
    let md = std::fs::read_to_string(single.join("patient.md")).unwrap();
    assert!(
        md.contains("a-broken.txt") && md.contains("skipped"),
        "{md}"
    );
    assert_merge_is_single(&patient, &single, &shards, &["patient"]);
}

/// Shards 1..=3 of `sim cutting --trials 1` into `dir/shard-K`, and the config.
fn cutting_shards(dir: &Path) -> (PathBuf, Vec<PathBuf>) {
    let cfg = sim_config(dir, &small());
    let shards = (1..=SHARDS)
        .map(|k| {
            let out = dir.join(format!("shard-{k}"));
            let shard = format!("{k}/{SHARDS}");
            sim_ok(&["cutting", "--trials", "1", "--shard", &shard], &cfg, &out);
            out
        })
        .collect();
    (cfg, shards)
}

/// A merge that must be refused: exit 2, nothing written, and `why` in the message.
fn assert_refused(dirs: &[&Path], out: &Path, why: &str) {
    let o = merge(dirs, out);
    let stderr = text(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains(why), "want `{why}` in: {stderr}");
    assert!(!out.join("cutting.json").exists(), "{why}: wrote output");
}

#[test]
fn a_merge_refuses_missing_repeated_and_foreign_slices() {
    let dir = sim_common::scratch("shard", "refusals");
    let (cfg, shards) = cutting_shards(&dir);
    let [one, two, three] = [&shards[0], &shards[1], &shards[2]].map(PathBuf::as_path);
    let out = dir.join("merged");

    assert_refused(
        &[one, three],
        &out,
        "sim merge cutting: shard 2/3 is missing (have 1/3, 3/3)",
    );

    let again = dir.join("again");
    std::fs::create_dir_all(&again).unwrap();
    std::fs::copy(
        two.join("cutting.shard-2-of-3.json"),
        again.join("cutting.shard-2-of-3.json"),
    )
    .unwrap();
    assert_refused(&[one, two, three, &again], &out, "shard 2/3 is given twice");

    let other_seed = dir.join("seed-2");
    sim_ok(
        &["cutting", "--trials", "1", "--shard", "3/3", "--seed", "2"],
        &cfg,
        &other_seed,
    );
    assert_refused(&[one, two, &other_seed], &out, "its seed differs");

    let other_n = dir.join("of-4");
    sim_ok(
        &["cutting", "--trials", "1", "--shard", "4/4"],
        &cfg,
        &other_n,
    );
    assert_refused(
        &[one, two, three, &other_n],
        &out,
        "its shard count N differs",
    );

    let other_cfg = dir.join("other-config");
    std::fs::create_dir_all(&other_cfg).unwrap();
    let changed = sim_config(&other_cfg, &format!("{}\n# another run\n", small()));
    sim_ok(
        &["cutting", "--trials", "1", "--shard", "1/3"],
        &changed,
        &other_cfg.join("out"),
    );
    assert_refused(
        &[&other_cfg.join("out"), two, three],
        &out,
        "its sim_config differs",
    );

    // A slice whose trial was swapped for another's: the merge knows the plan.
    let tampered = dir.join("tampered");
    std::fs::create_dir_all(&tampered).unwrap();
    let slice = std::fs::read_to_string(three.join("cutting.shard-3-of-3.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&slice).unwrap();
    v["trials"][0]["trial"] = serde_json::json!(2);
    std::fs::write(
        tampered.join("cutting.shard-3-of-3.json"),
        serde_json::to_string(&v).unwrap(),
    )
    .unwrap();
    assert_refused(
        &[one, two, &tampered],
        &out,
        "condition `intermittent`, trial 1: missing from the slices",
    );

    assert_refused(&[&dir.join("nothing-here")], &out, "cannot read");
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    assert_refused(&[&empty], &out, "no shard results");

    // The three slices themselves do merge.
    let o = merge(&[one, two, three], &out);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(out.join("cutting.json").exists());
}

#[test]
fn a_bad_shard_is_refused_naming_the_option() {
    for bad in ["0/3", "4/3", "3", "1/0", "x/2"] {
        let o = sim(&["cutting", "--shard", bad, "--out", "/nonexistent/never"]);
        let stderr = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{bad}: {stderr}");
        assert!(stderr.contains("--shard"), "{bad}: {stderr}");
    }
}
