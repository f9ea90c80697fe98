//! `intersync bench estimator` with tiny trial counts: the shape of its report (accuracy
//! table, breathing comparison, end-to-end latency line), not its speed.

use std::process::Command;

#[test]
fn report_has_the_accuracy_tables_and_the_latency_line() {
    let o = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args([
            "bench",
            "estimator",
            "--trials",
            "3",
            "--seed",
            "5",
            "--e2e-seconds",
            "0.5",
        ])
        .output()
        .unwrap();
    let out = String::from_utf8(o.stdout).unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for needle in [
        "seed 5",
        "(a) stationary sine",
        "3 trials, 3 locked",
        "RMSE/√CRB",
        "vs the paper: period error",
        "(b) Lujan breathing",
        "end-to-end latency on loopback: 200 datagrams/s for 0.5 s",
        "datagrams received 100, accepted 100",
        "target p99 ≤ 1000 µs:",
    ] {
        assert!(out.contains(needle), "missing `{needle}` in:\n{out}");
    }
    let row = |label: &str| {
        out.lines()
            .find(|l| l.starts_with(label))
            .unwrap_or_else(|| panic!("no `{label}` row in:\n{out}"))
            .split_whitespace()
            .filter_map(|w| w.parse::<f64>().ok())
            .collect::<Vec<_>>()
    };
    // RMSE, √CRB, ratio, reported σ: four positive numbers each.
    for label in ["frequency (Hz)", "next extremum (s)"] {
        let v = row(label);
        assert_eq!(v.len(), 4, "{label}: {v:?}");
        assert!(v.iter().all(|x| *x > 0.0), "{label}: {v:?}");
    }
    for label in ["5.0 %", "10.0 %"] {
        assert!(row(label).len() >= 4, "{label}");
    }
    let latency = out.lines().find(|l| l.contains("p50")).unwrap();
    for key in ["p50", "p99", "max"] {
        assert!(latency.contains(key), "{latency}");
    }
}

#[test]
fn bad_arguments_exit_2() {
    for args in [
        ["--trials", "0"],
        ["--e2e-seconds", "-1"],
        ["--traces", "/nonexistent/traces"],
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_intersync"))
            .args(["bench", "estimator"])
            .args(args)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}");
    }
}
