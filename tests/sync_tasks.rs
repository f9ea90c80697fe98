//! Task step sequences: which steps are synchronised, where they go, retries and budgets.

use intersync::sync::Step;
use intersync::tasks::{CuttingConfig, Debridement, DebridementConfig, TaskError, cutting_steps};

#[test]
fn cutting_is_open_reach_then_cut_and_open_per_increment() {
    let cfg = CuttingConfig::default();
    let steps = cutting_steps(&cfg);
    // 50 mm in 2.5 mm increments: 20 cuts, each a synchronised close and an open.
    assert_eq!(steps.len(), 2 + 2 * 20);
    assert_eq!(steps[0], Step::Jaw { angle_rad: 0.6 });
    assert_eq!(
        steps[1],
        Step::Tissue {
            target: cfg.start_m,
            jaw_rad: None
        }
    );
    for k in 1..=20 {
        let Step::Tissue { target, jaw_rad } = steps[2 * k] else {
            panic!("{:?}", steps[2 * k]);
        };
        assert_eq!(jaw_rad, Some(0.0));
        let along = target[1] - cfg.start_m[1];
        assert!((along - 0.0025 * k as f64).abs() < 1e-12, "{k}: {along}");
        assert_eq!((target[0], target[2]), (cfg.start_m[0], cfg.start_m[2]));
        assert_eq!(steps[2 * k + 1], Step::Jaw { angle_rad: 0.6 });
        assert!(steps[2 * k].is_synchronised() && !steps[2 * k + 1].is_synchronised());
    }
    // A remainder is one short last cut ending exactly at the line's end.
    let odd = CuttingConfig {
        length_m: 0.011,
        increment_m: 0.004,
        direction: [0.0, 2.0, 0.0],
        ..CuttingConfig::default()
    };
    let s = cutting_steps(&odd);
    assert_eq!(s.len(), 2 + 2 * 3);
    let Step::Tissue { target, .. } = s[6] else {
        panic!()
    };
    assert!((target[1] - odd.start_m[1] - 0.011).abs() < 1e-12);
    // An invalid line gives no steps rather than a panic.
    let bad = CuttingConfig {
        direction: [0.0; 3],
        ..CuttingConfig::default()
    };
    assert!(cutting_steps(&bad).is_empty());
}

#[test]
fn debridement_grasps_lifts_drops_and_retries_within_the_budget() {
    let cfg = DebridementConfig::default();
    let mut d = Debridement::new(cfg.clone());
    let a = d.next_attempt().unwrap();
    assert_eq!(a.inclusion, 0);
    assert_eq!(
        a.steps,
        [
            Step::Jaw { angle_rad: 0.6 },
            Step::Tissue {
                target: cfg.inclusions_m[0],
                jaw_rad: Some(0.0)
            },
            Step::Offset {
                delta: [0.0, 0.0, 0.02]
            },
            Step::Fixed { goal: cfg.drop_m },
            Step::Jaw { angle_rad: 0.6 },
        ]
    );
    let sync: Vec<bool> = a.steps.iter().map(Step::is_synchronised).collect();
    assert_eq!(sync, [false, true, false, false, false]);
    // A miss retries the same inclusion.
    d.record(0, false).unwrap();
    assert_eq!(d.next_attempt().unwrap().inclusion, 0);
    assert_eq!(
        d.record(3, true),
        Err(TaskError::WrongInclusion {
            expected: Some(0),
            got: 3
        })
    );
    d.record(0, true).unwrap();
    assert_eq!(d.next_attempt().unwrap().inclusion, 1);
    // Two misses per hit: the 20-grasp budget runs out after 18 more with 6 more removed.
    let mut k = 0;
    while let Some(a) = d.next_attempt() {
        d.record(a.inclusion, k % 3 == 2).unwrap();
        k += 1;
    }
    let o = d.outcome();
    assert_eq!(
        (o.attempts, o.removed, o.inclusions, o.finished),
        (20, 7, 10, false)
    );
    // All hits: finished in 10.
    let mut d = Debridement::new(cfg);
    while let Some(a) = d.next_attempt() {
        d.record(a.inclusion, true).unwrap();
    }
    assert_eq!(d.outcome().attempts, 10);
    assert!(d.outcome().finished);
    assert!(d.record(0, true).is_err());
}

#[test]
fn cut_count_counts_the_tissue_steps_that_close_the_jaw() {
    let cfg = intersync::tasks::CuttingConfig::default();
    let steps = intersync::tasks::cutting_steps(&cfg);
    // 50 mm in 2.5 mm increments: 21 points, the first only approached, then 20 cuts.
    assert_eq!(intersync::tasks::cut_count(&steps), 20);
    assert_eq!(intersync::tasks::cut_count(&[]), 0);
}
