//! Pattern cutting: a straight line on the moving tissue, cut in increments. Open the jaw,
//! reach the start of the line, then for each increment move to the next point and close the
//! jaw there (synchronised: the cut happens on the tissue), then open it (not synchronised).

use super::config::CuttingConfig;
use crate::sync::Step;

/// Points along the line: the start, then one per increment, the last one at the line's end.
pub fn cut_points(cfg: &CuttingConfig) -> Vec<[f64; 3]> {
    let Some(d) = cfg.unit_direction() else {
        return Vec::new();
    };
    if !(cfg.length_m > 0.0 && cfg.increment_m > 0.0) {
        return Vec::new();
    }
    // A remainder below a micrometre is rounding, not one more increment.
    let n = ((cfg.length_m / cfg.increment_m) - 1e-6)
        .ceil()
        .clamp(1.0, 10_000.0) as usize;
    (0..=n)
        .map(|k| {
            let s = (k as f64 * cfg.increment_m).min(cfg.length_m);
            [
                cfg.start_m[0] + s * d[0],
                cfg.start_m[1] + s * d[1],
                cfg.start_m[2] + s * d[2],
            ]
        })
        .collect()
}

/// The whole cutting trial as steps (empty for a configuration that fails validation).
pub fn cutting_steps(cfg: &CuttingConfig) -> Vec<Step> {
    if cfg.validate().is_err() {
        return Vec::new();
    }
    let points = cut_points(cfg);
    let mut steps = Vec::with_capacity(2 * points.len() + 1);
    steps.push(Step::Jaw {
        angle_rad: cfg.jaw_open_rad,
    });
    for (k, &target) in points.iter().enumerate() {
        if k == 0 {
            steps.push(Step::Tissue {
                target,
                jaw_rad: None,
            });
        } else {
            steps.push(Step::Tissue {
                target,
                jaw_rad: Some(cfg.jaw_closed_rad),
            });
            steps.push(Step::Jaw {
                angle_rad: cfg.jaw_open_rad,
            });
        }
    }
    steps
}

/// The number of cuts in a step sequence: tissue steps that close the jaw on the point.
pub fn cut_count(steps: &[Step]) -> usize {
    steps
        .iter()
        .filter(|s| {
            matches!(
                s,
                Step::Tissue {
                    jaw_rad: Some(_),
                    ..
                }
            )
        })
        .count()
}
