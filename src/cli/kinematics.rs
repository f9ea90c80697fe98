//! `intersync ik` and `intersync fk`: kinematics over CSV streams.

use std::io::{BufRead, BufWriter, Write};
use std::path::PathBuf;

use super::{Failure, load_config};
use crate::kinematics::{AXIS_NAMES, FkParams, FkTrack, LEGS, Pose};
use crate::table::{TimeOrder, read_rows};

#[derive(Debug, clap::Args)]
pub struct KinematicsArgs {
    /// Firmware config (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Input CSV (default: standard input).
    #[arg(long)]
    input: Option<PathBuf>,
}

const POSE_HEADER: [&str; 7] = ["t", "x", "y", "z", "roll", "pitch", "yaw"];
const ACTUATOR_HEADER: [&str; 7] = ["t", "a1", "a2", "a3", "a4", "a5", "a6"];

fn open_input(path: &Option<PathBuf>) -> Result<Box<dyn BufRead>, Failure> {
    Ok(match path {
        Some(p) => Box::new(std::io::BufReader::new(
            std::fs::File::open(p).map_err(|e| Failure::system(format!("{}: {e}", p.display())))?,
        )),
        None => Box::new(std::io::stdin().lock()),
    })
}

/// Writes `t,v1..v6`; `{:?}` prints the shortest text that parses back to the same bits.
fn write_row(out: &mut impl Write, t: f64, values: &[f64; LEGS]) -> Result<(), Failure> {
    write!(out, "{t:?}").map_err(Failure::system)?;
    for v in values {
        write!(out, ",{v:?}").map_err(Failure::system)?;
    }
    writeln!(out).map_err(Failure::system)
}

pub fn ik(args: &KinematicsArgs) -> Result<(), Failure> {
    let cfg = load_config(args.config.as_deref())?;
    let rows = read_rows(open_input(&args.input)?, &POSE_HEADER, TimeOrder::Any)
        .map_err(Failure::input)?;
    let mut out = BufWriter::new(std::io::stdout().lock());
    writeln!(out, "{}", ACTUATOR_HEADER.join(",")).map_err(Failure::system)?;
    for row in rows {
        let [t, pose @ ..] = row.complete(&POSE_HEADER).map_err(Failure::input)?;
        let q = cfg
            .platform
            .inverse(&Pose::from_array(pose))
            .map_err(|e| Failure::input(format!("line {}: {e}", row.line)))?;
        write_row(&mut out, t, &q)?;
    }
    out.flush().map_err(Failure::system)
}

pub fn fk(args: &KinematicsArgs) -> Result<(), Failure> {
    let cfg = load_config(args.config.as_deref())?;
    let rows = read_rows(open_input(&args.input)?, &ACTUATOR_HEADER, TimeOrder::Any)
        .map_err(Failure::input)?;
    let mut out = BufWriter::new(std::io::stdout().lock());
    writeln!(
        out,
        "{}",
        ["t"]
            .iter()
            .chain(&AXIS_NAMES)
            .copied()
            .collect::<Vec<_>>()
            .join(",")
    )
    .map_err(Failure::system)?;
    let mut track = FkTrack::new(FkParams::default());
    for row in rows {
        let [t, q @ ..] = row.complete(&ACTUATOR_HEADER).map_err(Failure::input)?;
        let pose = track
            .next(&cfg.platform, &q)
            .map_err(|e| Failure::input(format!("line {}: {e}", row.line)))?;
        write_row(&mut out, t, &pose.to_array())?;
    }
    out.flush().map_err(Failure::system)
}
