//! `[deployment] require_real` through the binary: a simulated part the box config requires
//! real is refused before anything starts, a `--can` override included.

use std::process::Command;

const BOX: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/firmware_cfg/box-example.toml");

fn refused(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(args)
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert_eq!(out.status.code(), Some(2), "{stdout}\n{stderr}");
    assert!(stdout.is_empty(), "{stdout}");
    stderr
}

#[test]
fn run_with_a_simulated_can_override_on_the_box_is_refused() {
    let stderr = refused(&["run", "--config", BOX, "--can", "sim", "--time-limit", "5"]);
    assert!(
        stderr.contains("parts: CAN drives SIMULATED (six simulated CiA 402 drives), camera real"),
        "{stderr}"
    );
    assert!(
        stderr.contains(
            "box-example.toml: deployment.require_real: requires a real `can`, but can.backend selects"
        ),
        "{stderr}"
    );
    // Refused before the platform loop, the camera or the arm started.
    assert!(
        !stderr.contains("platform:") && !stderr.contains("run: "),
        "{stderr}"
    );
}

#[test]
fn platform_with_a_simulated_can_override_on_the_box_is_refused() {
    let stderr = refused(&[
        "platform",
        "--config",
        BOX,
        "--can",
        "sim",
        "--duration",
        "1",
    ]);
    // `platform` uses only the CAN part, and names only it.
    assert!(
        stderr.starts_with("parts: CAN drives SIMULATED (six simulated CiA 402 drives)\n"),
        "{stderr}"
    );
    assert!(stderr.contains("requires a real `can`"), "{stderr}");
    assert!(!stderr.contains("cycles"), "{stderr}");
}
