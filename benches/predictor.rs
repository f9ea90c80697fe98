//! The estimator's speed on quasi-periodic (patient) motion, on 60 s of the vendored lung
//! trace with the ensemble driving a locked estimate: a warm refit with the ensemble run whole,
//! every `update` call of a warm and of a cold refit spread over calls (the worst calls of the
//! update path), the ensemble alone between refits, the per-observation path.

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use intersync::estimator::montecarlo::Camera;
use intersync::estimator::traces::read_interact;
use intersync::estimator::{Estimator, EstimatorConfig, LockState, ModelSource};
use intersync::vision::Observation;
use rand::SeedableRng;
use std::hint::black_box;

fn observations() -> Vec<Observation> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/patient-motion/sabr-high-motion.txt"
    );
    let trace = read_interact(path, std::fs::read_to_string(path).unwrap().as_bytes()).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut v = Vec::new();
    Camera::REFERENCE.observe(&mut rng, 0.0, 140.0, &|t| trace.at(t), &mut v);
    v
}

/// A warm refit with the ensemble recomputed in the same call (`refit_now` on a locked
/// estimator: what `update` does when a refit is due), out of line so that callgrind counts
/// exactly the timed calls (`--toggle-collect='*warm_with_ensemble*'`).
#[inline(never)]
fn warm_with_ensemble(e: &mut Estimator, now: u64) -> usize {
    e.refit_now(now).extrema_len
}

/// One `update`: a stage of a refit in progress, or one between refits, out of line for the
/// same reason (`'*refit_stage*'`).
#[inline(never)]
fn refit_stage(e: &mut Estimator, now: u64) -> usize {
    e.update(now).extrema_len
}

/// Bench each `update` of a refit spread over calls, on the estimator as the previous calls
/// left it, the first at `now`, the next 0.1 s apart (the ensemble recomputed in every call:
/// the worst case), until `done` holds after a call.
fn stages(
    c: &mut Criterion,
    name: &str,
    start: &Estimator,
    now: u64,
    done: &dyn Fn(&Estimator) -> bool,
) {
    let mut before = start.clone();
    for stage in 1.. {
        let t = now + (stage as u64 - 1) * 100_000_000;
        let mut after = before.clone();
        after.update(t);
        c.bench_function(&format!("{name}, update {stage} of the stages"), |b| {
            b.iter_batched_ref(
                || before.clone(),
                |e| black_box(refit_stage(e, t)),
                BatchSize::LargeInput,
            )
        });
        if done(&after) {
            break;
        }
        assert!(stage < 20, "{name}: the refit does not finish");
        before = after;
    }
}

fn predictor(c: &mut Criterion) {
    let obs = observations();
    // 80 s of data, then a moment at which the ensemble drives a locked estimate.
    let split = obs.partition_point(|o| o.t_ns < 80_000_000_000);
    let mut e = Estimator::new(EstimatorConfig::default()).unwrap();
    let mut at = None;
    // Each due refit run whole (`refit_now`, as `update` did before it spread a cold refit
    // over several calls), so the bench measures at the same moment as before.
    let mut next_refit = 0;
    for (i, o) in obs.iter().enumerate() {
        e.push(o).unwrap();
        if i >= split && i % 15 == 0 {
            let s = if o.t_ns >= next_refit {
                next_refit = o.t_ns + (e.config().refit_period_s * 1e9) as u64;
                e.refit_now(o.t_ns)
            } else {
                e.update(o.t_ns)
            };
            if s.state == LockState::Locked && s.source == ModelSource::Ensemble {
                at = Some(i);
                break;
            }
        }
    }
    let at = at.expect("the ensemble locks on the lung trace");
    let now = obs[at].t_ns;
    c.bench_function("ensemble: warm refit + ensemble (60 s, 6 axes)", |b| {
        b.iter(|| black_box(warm_with_ensemble(&mut e, now)))
    });
    e.refit_now(now);
    let later = now + 500_000_000;
    c.bench_function("ensemble: recompute between refits (60 s, 6 axes)", |b| {
        b.iter_batched(
            || e.clone(),
            |mut est| black_box(est.update(later).extrema_len),
            BatchSize::LargeInput,
        )
    });
    // The same with the estimator dropped outside the timing.
    c.bench_function(
        "ensemble: recompute between refits (60 s, 6 axes), drop untimed",
        |b| {
            b.iter_batched_ref(
                || e.clone(),
                |est| black_box(refit_stage(est, later)),
                BatchSize::LargeInput,
            )
        },
    );
    // A warm refit as `update` runs it: due 1 s after the last (its start), its iterations,
    // its finish (which installs the new fit and recomputes the ensemble on it).
    let refits = e.estimate().refits;
    let frequency = e.estimate().frequency_hz;
    stages(
        c,
        "ensemble: warm refit (60 s, 6 axes)",
        &e,
        now + 1_000_000_000,
        &|x| x.estimate().refits > refits && x.estimate().frequency_hz != frequency,
    );
    // A cold refit on the same window (as after a loss of lock): the periodogram, the
    // iterations, the finish with the first ensemble.
    let mut fresh = Estimator::new(EstimatorConfig::default()).unwrap();
    for o in &obs[..=at] {
        fresh.push(o).unwrap();
    }
    stages(
        c,
        "ensemble: cold refit (60 s, 6 axes)",
        &fresh,
        now,
        &|x| x.estimate().frequency_hz > 0.0,
    );
    let next = obs[at + 1..at + 16].to_vec();
    c.bench_function("ensemble: push one observation (locked)", |b| {
        b.iter_batched(
            || (e.clone(), next.clone()),
            |(mut est, o)| {
                for x in &o {
                    est.push(x).unwrap();
                }
                black_box(est.estimate().t_ns)
            },
            BatchSize::LargeInput,
        )
    });
}

criterion_group!(benches, predictor);
criterion_main!(benches);
