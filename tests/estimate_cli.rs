//! `intersync estimate`: the JSON estimate of a CSV of observations, `--at`, the overrides,
//! and exit status 2 naming the line for every kind of bad CSV.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::TAU;
use std::path::PathBuf;
use std::process::{Command, Output};

const HEADER: &str = "t,x,y,z,roll,pitch,yaw\n";

fn intersync(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8(o.stderr.clone()).unwrap()
}

/// A file under the target directory, unique per test.
fn write(name: &str, text: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("estimate_cli");
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    intersync::estimator::montecarlo::gaussian(rng)
}

/// 15 fps: y = 20 mm · sin(2π·f·t + 0.3) with 1 mm noise on every axis, 0.5 mm on the others;
/// the frequency is `f_before` up to `switch_s` and `f_after` from then on.
fn sine_csv(duration_s: f64, f_before: f64, f_after: f64, switch_s: f64) -> String {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut out = String::from(HEADER);
    for k in 0..(duration_s * 15.0) as usize {
        let t = k as f64 / 15.0;
        let f = if t < switch_s { f_before } else { f_after };
        let y = 0.02 * (TAU * f * t + 0.3).sin();
        let n: Vec<f64> = (0..6).map(|_| 0.001 * gaussian(&mut rng)).collect();
        out += &format!(
            "{t},{},{},{},{},{},{}\n",
            0.5 * n[0],
            y + n[1],
            0.5 * n[2],
            n[3],
            n[4],
            n[5]
        );
    }
    out
}

fn json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", stderr(o));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn a_sine_is_locked_on_its_axis_with_k_extrema() {
    let p = write("sine.csv", &sine_csv(60.0, 0.25, 0.25, f64::INFINITY));
    let v = json(&intersync(&[
        "estimate",
        "--input",
        p.to_str().unwrap(),
        "--extrema",
        "3",
    ]));
    assert_eq!(v["state"], "locked");
    assert_eq!(v["dominant_axis"], "y");
    let d: Vec<f64> = v["dominant_direction"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(
        d.len() == 3 && d[0].abs() < 0.05 && d[2].abs() < 0.05 && d[1] > 0.99,
        "{d:?}"
    );
    let f = v["frequency_hz"].as_f64().unwrap();
    let f_std = v["frequency_std_hz"].as_f64().unwrap();
    assert!(
        (f - 0.25).abs() < 5.0 * f_std && f_std < 1e-4,
        "{f} ± {f_std}"
    );
    let amp = v["axes"]["y"]["amplitude"].as_f64().unwrap();
    assert!((amp - 0.02).abs() < 5e-4, "{amp}");
    let now = v["t"].as_f64().unwrap();
    assert!((now - 899.0 / 15.0).abs() < 1e-9, "{now}");
    let extrema = v["extrema"].as_array().unwrap();
    assert_eq!(extrema.len(), 3);
    let mut previous = now;
    for x in extrema {
        let t = x["t"].as_f64().unwrap();
        let w = x["window"].as_array().unwrap();
        let (lo, hi) = (w[0].as_f64().unwrap(), w[1].as_f64().unwrap());
        assert!(t > previous && lo < t && t < hi, "{x}");
        // Extrema of a 0.25 Hz sine are 2 s apart; maxima at +20 mm, minima at −20 mm.
        assert!(t - previous < 2.1, "{x}");
        let pos = x["position"].as_f64().unwrap();
        let sign = if x["kind"] == "max" { 1.0 } else { -1.0 };
        assert!((pos - sign * 0.02).abs() < 1e-3, "{x}");
        previous = t;
    }
}

#[test]
fn window_override_limits_the_samples() {
    let p = write("window.csv", &sine_csv(60.0, 0.25, 0.25, f64::INFINITY));
    let v = json(&intersync(&[
        "estimate",
        "--input",
        p.to_str().unwrap(),
        "--window",
        "20",
    ]));
    assert_eq!(v["state"], "locked");
    assert!(v["span_s"].as_f64().unwrap() <= 20.0);
    // Both ends are in the window: samples 599..=899.
    assert_eq!(v["samples"], 301);
    assert_eq!(v["extrema"].as_array().unwrap().len(), 4);
}

#[test]
fn at_in_the_middle_uses_only_earlier_rows() {
    // 0.25 Hz until 40 s, then 0.5 Hz: an estimate at 30 s must not see the change.
    let p = write("switch.csv", &sine_csv(80.0, 0.25, 0.5, 40.0));
    let v = json(&intersync(&[
        "estimate",
        "--input",
        p.to_str().unwrap(),
        "--at",
        "30",
    ]));
    assert!((v["t"].as_f64().unwrap() - 30.0).abs() < 1e-9, "{}", v["t"]);
    assert_eq!(v["samples"], 451, "rows with t ≤ 30 s");
    assert_eq!(v["state"], "locked");
    assert!((v["frequency_hz"].as_f64().unwrap() - 0.25).abs() < 1e-3);
    assert!(v["extrema"][0]["t"].as_f64().unwrap() > 30.0);
    // Without --at, the last 60 s mix both frequencies: at least it is no longer 0.25 Hz.
    let all = json(&intersync(&["estimate", "--input", p.to_str().unwrap()]));
    assert!((all["frequency_hz"].as_f64().unwrap() - 0.25).abs() > 1e-2);
}

#[test]
fn every_kind_of_bad_csv_exits_2_naming_the_line() {
    let good = "0,0,0.01,0,0,0,0\n";
    let cases = [
        ("empty", String::new(), "line 1:"),
        ("header", "t,x,y,z\n0,0,0,0\n".into(), "line 1: bad header"),
        (
            "fields",
            format!("{HEADER}{good}0.1,0,0\n"),
            "line 3: 3 fields",
        ),
        (
            "number",
            format!("{HEADER}{good}0.1,0,abc,0,0,0,0\n"),
            "line 3: column `y`",
        ),
        (
            "repeat",
            format!("{HEADER}{good}{good}"),
            "line 3: time 0 s is not after",
        ),
        (
            "finite",
            format!("{HEADER}0.1,0,inf,0,0,0,0\n"),
            "line 2: column `y`",
        ),
        (
            "no_time",
            format!("{HEADER}{good},0,0,0,0,0,0\n"),
            "line 3: column `t` is empty",
        ),
        (
            "negative",
            format!("{HEADER}-1,0,0,0,0,0,0\n"),
            "line 2: time -1 s",
        ),
        ("rows", HEADER.to_string(), "no observations"),
    ];
    for (name, text, message) in cases {
        let p = write(&format!("bad_{name}.csv"), &text);
        let o = intersync(&["estimate", "--input", p.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{name}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(e.contains(message), "{name}: {e}");
        assert!(e.contains(&format!("bad_{name}.csv")), "{name}: {e}");
    }
}

#[test]
fn bad_arguments_and_missing_files() {
    let p = write("args.csv", &sine_csv(10.0, 0.25, 0.25, f64::INFINITY));
    let input = p.to_str().unwrap();
    let status = |args: &[&str]| {
        let o = intersync(args);
        (o.status.code(), stderr(&o))
    };
    let (code, e) = status(&["estimate", "--input", input, "--extrema", "9"]);
    assert_eq!(code, Some(2));
    assert!(e.contains("estimator.extrema_count"), "{e}");
    let (code, e) = status(&["estimate", "--input", input, "--window", "0.5"]);
    assert_eq!(code, Some(2));
    assert!(e.contains("estimator.window_s"), "{e}");
    let (code, e) = status(&["estimate", "--input", input, "--at=-3"]);
    assert_eq!(code, Some(2));
    assert!(e.contains("--at"), "{e}");
    let late = write("late.csv", &format!("{HEADER}5,0,0.01,0,0,0,0\n"));
    let (code, e) = status(&["estimate", "--input", late.to_str().unwrap(), "--at", "1"]);
    assert_eq!(code, Some(2));
    assert!(e.contains("no observation at or before --at 1 s"), "{e}");
    let (code, e) = status(&["estimate", "--input", "/nonexistent/obs.csv"]);
    assert_eq!(code, Some(1));
    assert!(e.contains("/nonexistent/obs.csv"), "{e}");
}
