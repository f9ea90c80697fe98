//! Estimator, ring and codec speed: full refit over a 900-sample window (warm, and cold with
//! the periodogram, whole and as the stages `update` spreads it over), the per-observation
//! path, one SPSC ring push + pop, datagram decode.

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use intersync::estimator::montecarlo::Camera;
use intersync::estimator::{Estimator, EstimatorConfig, LockState};
use intersync::vision::datagram::{decode, encode};
use intersync::vision::{ALL_AXES_VALID, Observation, Received};
use rand::SeedableRng;
use ringbuf::HeapRb;
use ringbuf::traits::{Consumer, Producer, Split};
use std::f64::consts::TAU;
use std::hint::black_box;

const T0: f64 = 1000.0;

/// 60 s at 15 fps with 10 % drops: ≈ 810 samples; 66.7 s gives the 900-sample window.
fn window_obs(axes: u8) -> Vec<Observation> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let cam = Camera {
        axes,
        drop_fraction: 0.0,
        ..Camera::REFERENCE
    };
    let w = TAU * 0.2;
    let mut v = Vec::new();
    cam.observe(
        &mut rng,
        T0,
        60.0,
        &|t| {
            let s = (w * t).sin();
            [0.005 * s, 0.002 * s, 0.025 * s, 0.01 * s, 0.0, 0.0]
        },
        &mut v,
    );
    v
}

fn loaded(axes: u8) -> (Estimator, u64) {
    let obs = window_obs(axes);
    let mut e = Estimator::new(EstimatorConfig::default()).unwrap();
    for o in &obs {
        e.push(o).unwrap();
    }
    let now = obs.last().unwrap().t_ns;
    (e, now)
}

/// One `update` of a cold refit in progress, out of line so that callgrind can count the
/// instructions of exactly the timed calls (`--toggle-collect='*cold_stage*'`).
#[inline(never)]
fn cold_stage(e: &mut Estimator, now: u64) -> f64 {
    e.update(now).frequency_hz
}

/// A whole cold refit (`refit_now`), out of line for the same reason (`'*cold_whole*'`).
#[inline(never)]
fn cold_whole(e: &mut Estimator, now: u64) -> f64 {
    e.refit_now(now).frequency_hz
}

fn refit(c: &mut Criterion) {
    for (name, axes) in [("6 axes", ALL_AXES_VALID), ("1 axis", 0b100)] {
        let (mut e, now) = loaded(axes);
        assert_eq!(e.estimate().samples, 0);
        assert_eq!(e.refit_now(now).state, LockState::Locked);
        assert_eq!(e.estimate().samples, 900);
        c.bench_function(&format!("refit warm 900 samples {name}"), |b| {
            b.iter(|| black_box(e.refit_now(now).frequency_hz))
        });
        let (fresh, _) = loaded(axes);
        c.bench_function(
            &format!("refit cold (periodogram) 900 samples {name}"),
            |b| {
                b.iter_batched(
                    || fresh.clone(),
                    |mut e| black_box(e.refit_now(now).frequency_hz),
                    BatchSize::LargeInput,
                )
            },
        );
        // The same with the estimator dropped outside the timing (the row above also times
        // the release of its buffers).
        c.bench_function(
            &format!("refit cold (periodogram) 900 samples {name}, drop untimed"),
            |b| {
                b.iter_batched_ref(
                    || fresh.clone(),
                    |e| black_box(cold_whole(e, now)),
                    BatchSize::LargeInput,
                )
            },
        );
        // The cold refit as `update` runs it: one stage per call, each timed on its own (the
        // estimator as the previous calls left it; the last stage installs the model).
        let mut before = fresh.clone();
        for stage in 1.. {
            let mut after = before.clone();
            let locked = after.update(now).state == LockState::Locked;
            c.bench_function(
                &format!("refit cold, update {stage} of the stages, 900 samples {name}"),
                |b| {
                    b.iter_batched_ref(
                        || before.clone(),
                        |e| black_box(cold_stage(e, now)),
                        BatchSize::LargeInput,
                    )
                },
            );
            if locked {
                break;
            }
            assert!(stage < 20, "the cold refit does not finish");
            before = after;
        }
    }
}

fn per_observation(c: &mut Criterion) {
    let (mut e, now) = loaded(ALL_AXES_VALID);
    e.refit_now(now);
    let w = TAU * 0.2;
    let mut t = now;
    let mut seq = 0u64;
    c.bench_function("push one observation (window + tracker), locked", |b| {
        b.iter(|| {
            t += 66_666_667;
            seq += 1;
            let ts = t as f64 * 1e-9;
            let z = 0.025 * (w * ts).sin();
            let o = Observation {
                seq,
                t_ns: t,
                pose: [0.0, 0.0, z, 0.0, 0.0, 0.0],
                valid: ALL_AXES_VALID,
                quality: 1.0,
            };
            black_box(e.push(&o)).unwrap();
        })
    });
    let (mut e, now) = loaded(ALL_AXES_VALID);
    e.refit_now(now);
    c.bench_function("update without refit (outputs, 4 extrema)", |b| {
        b.iter(|| black_box(e.update(now + 1).extrema_len))
    });
}

fn ring(c: &mut Criterion) {
    let (mut prod, mut cons) = HeapRb::<Received>::new(1024).split();
    let obs = Observation {
        seq: 1,
        t_ns: 2,
        pose: [0.1; 6],
        valid: ALL_AXES_VALID,
        quality: 1.0,
    };
    let r = Received {
        obs,
        raw: obs,
        arrival_ns: 3,
    };
    c.bench_function("ring push + pop (Received)", |b| {
        b.iter(|| {
            let _ = prod.try_push(black_box(r));
            black_box(cons.try_pop())
        })
    });
    let bytes = encode(&r.obs);
    c.bench_function("datagram decode", |b| {
        b.iter(|| black_box(decode(black_box(&bytes))))
    });
}

criterion_group!(benches, refit, per_observation, ring);
criterion_main!(benches);
