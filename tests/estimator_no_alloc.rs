//! Proof that the estimator does not allocate after `new` on quasi-periodic patient motion,
//! where the ensemble predictor drives the outputs (backtests, local fits, refits, tracker),
//! with every stage of a refit spread over updates: the warm refits while locked, and the
//! cold refit (periodogram, iterations, finish) that re-acquires after the marker was lost.

mod alloc_counter;

use intersync::estimator::montecarlo::Camera;
use intersync::estimator::traces::read_interact;
use intersync::estimator::{Estimator, EstimatorConfig, LockState, ModelSource};
use intersync::vision::Observation;
use rand::SeedableRng;

#[test]
fn push_and_update_do_not_allocate_with_the_ensemble() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/patient-motion/sabr-high-motion.txt"
    );
    let trace = read_interact(path, std::fs::read_to_string(path).unwrap().as_bytes()).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let mut obs = Vec::new();
    Camera::REFERENCE.observe(&mut rng, 0.0, 150.0, &|t| trace.at(t), &mut obs);
    let mut est = Estimator::new(EstimatorConfig::default()).unwrap();
    let split = obs.partition_point(|o| o.t_ns < 90_000_000_000);
    let lost_at = obs.partition_point(|o| o.t_ns < 130_000_000_000);
    for o in &obs[..split] {
        est.push(o).unwrap();
        est.update(o.t_ns);
    }
    let mut ensemble_locked = 0;
    let refits = est.estimate().refits;
    alloc_counter::watch();
    for o in &obs[split..lost_at] {
        est.push(o).unwrap();
        let e = est.update(o.t_ns);
        if e.state == LockState::Locked && e.source == ModelSource::Ensemble {
            ensemble_locked += 1;
        }
    }
    let warm = est.estimate().refits - refits;
    let cold_before_loss = est.estimate().cold_refits;
    // The marker lost for 2 s (frames without it), then back: Lost, then a cold refit.
    let (mut lost, mut relocked) = (false, false);
    for (k, o) in obs[lost_at..].iter().enumerate() {
        let hidden = k < 30;
        let o = Observation {
            valid: if hidden { 0 } else { o.valid },
            ..*o
        };
        est.push(&o).unwrap();
        let e = est.update(o.t_ns);
        lost |= e.state == LockState::Lost;
        relocked |= lost && !hidden && e.state == LockState::Locked;
    }
    alloc_counter::unwatch();
    assert_eq!(alloc_counter::allocations(), 0);
    assert!(ensemble_locked > 300, "{ensemble_locked}");
    assert!(warm >= 35, "{warm} refits while locked");
    assert!(est.estimate().cold_refits > cold_before_loss);
    assert!(lost && relocked, "lost {lost}, locked again {relocked}");
}
