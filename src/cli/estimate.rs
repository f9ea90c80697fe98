//! `intersync estimate` and `intersync bench estimator`: the phase estimator offline on a CSV
//! of observations, and its accuracy (Monte Carlo against the Cramér–Rao bound) and
//! end-to-end latency (real UDP datagrams on loopback through ingest, ring, estimator thread
//! and published snapshot).

use std::path::PathBuf;

use super::{Failure, load_config};
use crate::bench::loopback::{self, run_loopback};
use crate::bench::traces::{TraceDirError, read_trace_dir, run_traces};
use crate::estimator::montecarlo::{BenchReport, Camera, run_reference};
use crate::estimator::offline::{OfflineError, estimate_at};
use crate::estimator::service::{LatencyQuantiles, ServiceSummary};
use crate::estimator::traces::TraceReport;
use crate::estimator::{Estimator, LockState};
use crate::rt::clock::{ns_to_s, s_to_ns};
use crate::vision::csv::{CsvError, read_csv_file};
use crate::vision::sender::SineStream;

#[derive(Debug, clap::Args)]
pub struct EstimateArgs {
    /// Observations: CSV `t,x,y,z,roll,pitch,yaw` (t in s; an empty field = axis not observed).
    #[arg(long)]
    input: PathBuf,
    /// Firmware config whose `estimator` section is used (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Estimate at this time, s: only rows with t ≤ T are used (default: the last row's t).
    #[arg(long, value_name = "T")]
    at: Option<f64>,
    /// Number of upcoming extrema to predict (overrides estimator.extrema_count).
    #[arg(long, value_name = "K")]
    extrema: Option<usize>,
    /// Sliding window length, s (overrides estimator.window_s).
    #[arg(long, value_name = "S")]
    window: Option<f64>,
}

#[derive(Debug, clap::Args)]
pub struct EstimatorBenchArgs {
    /// Monte Carlo trials of the stationary case (the breathing case runs trials / 50).
    #[arg(long, default_value_t = 1000)]
    trials: u32,
    /// Seed of the Monte Carlo trials.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Seconds of loopback datagrams for the end-to-end latency (0 skips it).
    #[arg(long, default_value_t = 5.0)]
    e2e_seconds: f64,
    /// Also replay every `*.txt` trace (IntERAct format) in DIR through the camera and the
    /// estimator, beside a fixed-window fit and a one-period local fit.
    #[arg(long, value_name = "DIR")]
    traces: Option<PathBuf>,
}

pub fn estimate(args: &EstimateArgs) -> Result<(), Failure> {
    let cfg = load_config(args.config.as_deref())?;
    let mut est_cfg = cfg.estimator.clone();
    if let Some(k) = args.extrema {
        est_cfg.extrema_count = k;
    }
    if let Some(w) = args.window {
        est_cfg.window_s = w;
    }
    if let Some(t) = args.at
        && !(t.is_finite() && t >= 0.0)
    {
        return Err(Failure::input(format!(
            "--at must be a finite time ≥ 0 s, got {t}"
        )));
    }
    let mut est = Estimator::new(est_cfg).map_err(Failure::input)?;
    let rows = read_csv_file(&args.input).map_err(|e| match e {
        CsvError::Io { .. } => Failure::system(&e),
        _ => Failure::input(format!("{}: {e}", args.input.display())),
    })?;
    let at_ns = args.at.map(s_to_ns);
    let report = estimate_at(&mut est, &cfg.vision.registration, &rows, at_ns).map_err(|e| {
        let input = args.input.display();
        match e {
            OfflineError::NoneBefore { at_ns, first_ns } => Failure::input(format!(
                "{input}: no observation at or before --at {} s (the first is at {} s)",
                ns_to_s(at_ns),
                ns_to_s(first_ns)
            )),
            _ => Failure::input(format!("{input}: {e}")),
        }
    })?;
    let text = serde_json::to_string(&report).map_err(Failure::system)?;
    println!("{text}");
    Ok(())
}

pub fn bench(args: &EstimatorBenchArgs) -> Result<(), Failure> {
    if args.trials == 0 {
        return Err(Failure::input("--trials must be at least 1"));
    }
    if !(args.e2e_seconds.is_finite() && (0.0..=loopback::MAX_S).contains(&args.e2e_seconds)) {
        return Err(Failure::input(format!(
            "--e2e-seconds must be within [0, {}], got {}",
            loopback::MAX_S,
            args.e2e_seconds
        )));
    }
    let traces = match &args.traces {
        Some(dir) => read_trace_dir(dir).map_err(|e| match e {
            TraceDirError::Read { .. } => Failure::system(e),
            TraceDirError::Dir { .. } => Failure::input(format!("--traces {e}")),
            TraceDirError::Parse(_) => Failure::input(e),
        })?,
        None => vec![],
    };
    let report = run_reference(args.trials, args.seed).map_err(Failure::input)?;
    print!("{}", accuracy_text(&report));
    if args.traces.is_some() {
        let rows = run_traces(&traces, args.seed).map_err(Failure::input)?;
        print!("{}", traces_text(&rows, args.seed));
    }
    if args.e2e_seconds > 0.0 {
        let cfg = load_config(None)?;
        let stream = SineStream {
            duration_s: args.e2e_seconds,
            ..loopback::STREAM
        };
        let summary =
            run_loopback(&cfg.vision, &cfg.estimator, &stream).map_err(Failure::system)?;
        print!("{}", latency_text(&stream, &summary));
    }
    Ok(())
}

fn traces_text(rows: &[TraceReport], seed: u64) -> String {
    let cam = Camera::REFERENCE;
    let mut out = format!(
        "\n(c) recorded traces through the camera ({} fps, ±{} ms jitter, {} % dropped, σ = {} mm \
         and {} mrad), seed {seed}: predictions about every 1 s after 60 s; timing error = \
         predicted next extremum − nearest truth extremum of the same kind (target along the \
         trace's principal direction, turning points of prominence ≥ {} of its 5–95 % range); \
         position error = predicted position − true target along the estimator's direction at \
         the predicted time; errors over the Locked instants, RMS; fixed = sine fit over the 60 s \
         window, local = one-period sine fit at its frequency; σ ratio = RMS reported σ / timing \
         RMSE\n\n\
         {:<28} {:>7} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>7}\n",
        cam.fps,
        cam.jitter_s * 1e3,
        cam.drop_fraction * 100.0,
        cam.noise * 1e3,
        cam.noise * 1e3,
        crate::estimator::traces::PROMINENCE,
        "trace",
        "length",
        "locked",
        "t est",
        "t fixed",
        "t local",
        "mm est",
        "mm fixed",
        "mm local",
        "est/loc",
        "σ ratio",
    );
    for r in rows {
        out += &format!(
            "{:<28} {:>6.0}s {:>6.1}% {:>7.3}s {:>7.3}s {:>7.3}s {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>7.2}\n",
            r.name,
            r.duration_s,
            r.locked_fraction * 100.0,
            r.timing_rmse_s,
            r.fixed_timing_rmse_s,
            r.local_timing_rmse_s,
            r.position_rmse_m * 1e3,
            r.fixed_position_rmse_m * 1e3,
            r.local_position_rmse_m * 1e3,
            r.position_rmse_m / r.local_position_rmse_m,
            r.sigma_ratio,
        );
    }
    out
}

/// The paper's figures (Patel, Krishnan et al.): period error and phase (timing) error.
const PAPER_PERIOD_ERROR: f64 = 0.03;
const PAPER_PHASE_ERROR_S: f64 = 0.22;

fn accuracy_text(r: &BenchReport) -> String {
    let s = &r.stationary;
    let sc = &s.scenario;
    let cam = &sc.camera;
    let mut out = format!(
        "estimator accuracy, Monte Carlo, seed {}\n\
         \n\
         (a) stationary sine: A = {} mm on {}, f = {} Hz, noise σ = {} mm on all axes, {} fps, \
         ±{} ms jitter, {} % frames dropped, {} s of data; {} trials, {} locked\n\
         \n\
         {:<22} {:>12} {:>12} {:>10} {:>12}\n",
        s.seed,
        sc.amplitude * 1e3,
        crate::vision::AXIS_NAMES[sc.axis],
        sc.frequency_hz,
        cam.noise * 1e3,
        cam.fps,
        cam.jitter_s * 1e3,
        cam.drop_fraction * 100.0,
        sc.duration_s,
        s.trials,
        s.locked_trials,
        "quantity",
        "RMSE",
        "√CRB",
        "RMSE/√CRB",
        "reported σ",
    );
    out += &format!(
        "{:<22} {:>12.3e} {:>12.3e} {:>10.2} {:>12.3e}\n",
        "frequency (Hz)",
        s.frequency_rmse_hz,
        s.frequency_crb_std_hz,
        s.frequency_ratio,
        s.frequency_reported_std_hz
    );
    out += &format!(
        "{:<22} {:>12.4} {:>12.4} {:>10.2} {:>12.4}\n",
        "next extremum (s)",
        s.extremum_rmse_s,
        s.extremum_crb_std_s,
        s.extremum_ratio,
        s.extremum_reported_std_s
    );
    let rel = s.frequency_rmse_hz / sc.frequency_hz;
    out += &format!(
        "\nvs the paper: period error {:.3} % (paper {} %, {:.0}× lower), \
         extremum timing error {:.4} s (paper {} s, {:.0}× lower)\n",
        rel * 100.0,
        PAPER_PERIOD_ERROR * 100.0,
        PAPER_PERIOD_ERROR / rel,
        s.extremum_rmse_s,
        PAPER_PHASE_ERROR_S,
        PAPER_PHASE_ERROR_S / s.extremum_rmse_s
    );
    if let Some(b) = r.breathing.first() {
        let bs = &b.scenario;
        out += &format!(
            "\n(b) Lujan breathing z0 − b·cos^{}(πt/τ − φ): τ = {} s, b = {} mm, same camera, \
             {} s warm-up then {} s of predictions about every {} s; next-extremum timing error \
             of the estimator vs a plain sine fit over the fixed {} s window and a naive \
             one-period local sine fit at that fit's frequency; σ ratio = RMS reported σ / RMSE\n\
             \n\
             {:<12} {:>6} {:>11} {:>7} {:>8} {:>17} {:>7} {:>17} {:>12} {:>15} {:>17} {:>8}\n",
            2 * bs.n,
            bs.period_s,
            bs.depth * 1e3,
            bs.warmup_s,
            bs.duration_s,
            bs.predict_every_s,
            r.config.window_s,
            "variability",
            "trials",
            "predictions",
            "locked",
            "tracker",
            "estimator RMSE s",
            "z RMS",
            "sine-fit RMSE s",
            "improvement",
            "vs paper 0.22 s",
            "local-fit RMSE s",
            "σ ratio",
        );
    }
    for b in &r.breathing {
        out += &format!(
            "{:<12} {:>6} {:>11} {:>6.1}% {:>7.1}% {:>17.4} {:>7.2} {:>17.4} {:>11.1}× {:>14.1}× {:>17.4} {:>8.2}\n",
            format!("{:.1} %", b.scenario.variability * 100.0),
            b.trials,
            b.predictions,
            b.locked_fraction * 100.0,
            b.tracker_fraction * 100.0,
            b.tracker_rmse_s,
            b.tracker_z_rms,
            b.baseline_rmse_s,
            b.improvement,
            PAPER_PHASE_ERROR_S / b.tracker_rmse_s,
            b.local_rmse_s,
            b.sigma_ratio,
        );
    }
    out
}

fn latency_text(stream: &SineStream, s: &ServiceSummary) -> String {
    let us = |ns: u64| ns as f64 * 1e-3;
    let state = match s.last.estimate.state {
        LockState::Acquiring => "acquiring",
        LockState::Locked => "locked",
        LockState::Lost => "lost",
        LockState::Still => "still",
    };
    let mut out = format!(
        "\nend-to-end latency on loopback: {} datagrams/s for {} s ({} Hz sine on {}), \
         UDP 127.0.0.1 → ingest → ring → estimator thread → published snapshot\n\
         datagrams received {}, accepted {}, dropped {}; updates with data {}; final state {}, \
         {:.4} Hz\n",
        stream.rate_hz,
        stream.duration_s,
        stream.frequency_hz,
        crate::vision::AXIS_NAMES[stream.axis],
        s.ingest.received,
        s.ingest.accepted,
        s.ingest.dropped(),
        s.latency.len() as u64 + s.latency_dropped,
        state,
        s.last.estimate.frequency_hz,
    );
    match LatencyQuantiles::of(&s.latency) {
        Some(q) => {
            out += &format!(
                "publication − arrival at the socket: p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs \
                 over {} updates; target p99 ≤ {:.0} µs: {}\n",
                us(q.p50_ns),
                us(q.p99_ns),
                us(q.max_ns),
                q.count,
                us(loopback::TARGET_P99_NS),
                if q.p99_ns <= loopback::TARGET_P99_NS {
                    "met"
                } else {
                    "NOT met"
                }
            );
        }
        None => out += "publication − arrival at the socket: no update received data\n",
    }
    out
}
