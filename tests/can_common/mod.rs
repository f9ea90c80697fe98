//! Helpers shared by the CAN integration tests (tests/can_*.rs): temp dirs, a firmware
//! config derived from the embedded default, running `intersync` with a watchdog, and
//! reading the candump log back with the crate's own parser.

#![allow(dead_code)] // each test crate uses a different subset

use intersync::can::CanFrame;
use intersync::can::candump::parse_line;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// A fresh directory under the system temp dir, removed on drop unless the test failed.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> TempDir {
        let p = std::env::temp_dir().join(format!("intersync-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
    pub fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// The embedded default config as a TOML table.
pub fn default_table() -> toml::Table {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware_cfg/default.toml"),
    )
    .unwrap();
    text.parse().unwrap()
}

/// Sets `table.a.b.c = value`, creating the intermediate tables.
pub fn set(table: &mut toml::Table, path: &str, value: toml::Value) {
    let mut keys: Vec<&str> = path.split('.').collect();
    let last = keys.pop().unwrap();
    let mut t = table;
    for k in keys {
        t = t
            .entry(k)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .unwrap();
    }
    t.insert(last.to_string(), value);
}

/// Writes `table` to `dir/name` and returns the path.
pub fn write_config(dir: &TempDir, name: &str, table: &toml::Table) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, toml::to_string(table).unwrap()).unwrap();
    p
}

pub struct Run {
    pub status: ExitStatus,
    pub stdout: String,
    pub stderr: String,
}

/// Runs the `intersync` binary with `args`; kills it and fails after `limit`.
pub fn intersync(args: &[&str], limit: Duration) -> Run {
    let mut child = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start intersync");
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let t_out = std::thread::spawn(move || {
        let mut s = String::new();
        out.read_to_string(&mut s).map(|_| s)
    });
    let t_err = std::thread::spawn(move || {
        let mut s = String::new();
        err.read_to_string(&mut s).map(|_| s)
    });
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "intersync {args:?} still running after {limit:?}; stderr so far:\n{}",
                t_err.join().unwrap().unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    Run {
        status,
        stdout: t_out.join().unwrap().unwrap(),
        stderr: t_err.join().unwrap().unwrap(),
    }
}

/// Every line of a candump log, parsed by the crate's reader: (epoch ns, frame).
pub fn read_candump(path: &Path) -> Vec<(u64, CanFrame)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .enumerate()
        .map(|(i, l)| {
            let e = parse_line(l, i + 1).unwrap();
            (e.epoch_ns, e.frame)
        })
        .collect()
}

/// A standard-id frame's id (None for an extended one).
pub fn std_id(f: &CanFrame) -> Option<u16> {
    (!f.extended()).then(|| f.raw_id() as u16)
}

/// (controlword, target) of an RPDO1 / (statusword, position) of a TPDO1.
pub fn word_and_i32(f: &CanFrame) -> (u16, i32) {
    let d = f.bytes();
    assert_eq!(d.len(), 6, "PDO length: {f:?}");
    (
        u16::from_le_bytes([d[0], d[1]]),
        i32::from_le_bytes([d[2], d[3], d[4], d[5]]),
    )
}

/// The number after `key ` in `text` (e.g. `"missed deadlines 0"`).
pub fn counter(text: &str, key: &str) -> u64 {
    let at = text
        .find(&format!("{key} "))
        .unwrap_or_else(|| panic!("no `{key}` in:\n{text}"));
    text[at + key.len() + 1..]
        .split(|c: char| !c.is_ascii_digit())
        .next()
        .unwrap()
        .parse()
        .unwrap_or_else(|_| panic!("`{key}` has no number in:\n{text}"))
}

/// The python with python-can, canopen and pyserial for the interop tests (INTERSYNC_HIL_PYTHON).
pub fn hil_python() -> String {
    let p = std::env::var("INTERSYNC_HIL_PYTHON").unwrap_or_else(|_| {
        panic!(
            "INTERSYNC_HIL_PYTHON is not set: run the tests with tools/test.sh, which creates \
             the venv (target/hil-venv) with python-can, canopen and pyserial for this test"
        )
    });
    assert!(
        Path::new(&p).exists(),
        "INTERSYNC_HIL_PYTHON={p} does not exist: run the tests with tools/test.sh"
    );
    p
}

/// The emulator child, killed if the test fails before it exits.
pub struct KillOnDrop(pub std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}
