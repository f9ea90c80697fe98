//! `--motion FILE [--motion-format csv|interact]` through the binary: a vendored patient
//! trace plays on `platform`; bad rows are exit 2 naming the file and line on `platform` and
//! `run`; a trace beyond the workspace is exit 2 with the workspace error.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A vendored patient trace (liver, ~25 mm superior–inferior).
const LIVER: &str = "tests/data/patient-motion/lark-mean-motion-2-111.txt";

fn intersync(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// `body` written to a fresh file named `name`.
fn file(name: &str, body: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("intersync-motion-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, body).unwrap();
    path
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn a_patient_trace_plays_on_the_platform() {
    let out = intersync(&[
        "platform",
        "--motion",
        LIVER,
        "--motion-format",
        "interact",
        "--duration",
        "0.3",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(
        stdout.starts_with("platform: completed, ramped home"),
        "{stdout}"
    );
    assert!(stdout.contains("IK faults 0"), "{stdout}");
}

#[test]
fn bad_rows_are_exit_2_naming_the_file_and_line() {
    let bad = file("bad.txt", "0 0 0 0 0 0 0\n0.2 1 2 3 4 5\n");
    for command in ["platform", "run"] {
        let out = intersync(&[
            command,
            "--motion",
            path(&bad),
            "--motion-format",
            "interact",
        ]);
        assert_eq!(
            out.status.code(),
            Some(2),
            "{command}: {}",
            text(&out.stderr)
        );
        assert_eq!(
            text(&out.stderr),
            format!(
                "intersync: {}: line 2: expected 7 fields, found 6\n",
                bad.display()
            ),
            "{command}"
        );
    }
    let back = file(
        "back.txt",
        "0 0 0 0 0 0 0\n0.2 0 1 0 0 0 0\n0.1 0 2 0 0 0 0\n",
    );
    let out = intersync(&[
        "platform",
        "--motion",
        path(&back),
        "--motion-format",
        "interact",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("back.txt: line 3: t = 0.1 does not increase (previous 0.2)"),
        "{}",
        text(&out.stderr)
    );
    // The trace format is not the default: read as CSV, the first line is a bad header.
    let out = intersync(&["platform", "--motion", LIVER, "--duration", "0.3"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("line 1: expected header `t,x,y,z,roll,pitch,yaw`"),
        "{}",
        text(&out.stderr)
    );
    let out = intersync(&["platform", "--motion", LIVER, "--motion-format", "tsv"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("[possible values: csv, interact]"));
}

#[test]
fn a_trace_beyond_the_workspace_is_the_named_workspace_error() {
    // 120 mm superior–inferior (±60 mm about the mean): beyond the default platform's x.
    let rows: String = (0..=50)
        .map(|k| {
            let t = k as f64 * 0.2;
            let y = 60.0 * (2.0 * std::f64::consts::PI * t / 10.0).sin();
            format!("{t:.1} 0 {y:.4} 0 0 0 0\n")
        })
        .collect();
    let wide = file("wide.txt", &rows);
    let out = intersync(&[
        "platform",
        "--motion",
        path(&wide),
        "--motion-format",
        "interact",
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    let stderr = text(&out.stderr);
    assert!(
        stderr.starts_with(&format!(
            "intersync: profile `{}`: axis x at t = ",
            wide.display()
        )),
        "{stderr}"
    );
    assert!(stderr.contains("outside the workspace"), "{stderr}");
}
