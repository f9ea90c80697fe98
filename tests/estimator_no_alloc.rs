//! Proof that the estimator does not allocate after `new` on quasi-periodic patient motion,
//! where the ensemble predictor drives the outputs (backtests, local fits, refits, tracker).

mod alloc_counter;

use intersync::estimator::montecarlo::Camera;
use intersync::estimator::traces::read_interact;
use intersync::estimator::{Estimator, EstimatorConfig, LockState, ModelSource};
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
    for o in &obs[..split] {
        est.push(o).unwrap();
        est.update(o.t_ns);
    }
    let mut ensemble_locked = 0;
    alloc_counter::watch();
    for o in &obs[split..] {
        est.push(o).unwrap();
        let e = est.update(o.t_ns);
        if e.state == LockState::Locked && e.source == ModelSource::Ensemble {
            ensemble_locked += 1;
        }
    }
    alloc_counter::unwatch();
    assert_eq!(alloc_counter::allocations(), 0);
    assert!(ensemble_locked > 300, "{ensemble_locked}");
}
