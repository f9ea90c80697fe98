//! Per-trial seeds: one fixed mixing of (run seed, experiment, condition, trial), so a run
//! gives the same trials for a seed whatever the number of worker threads and the order in
//! which they finish.
//!
//! Conditions enter by their key (`"full"`, `"0.25hz"`, …), not their position, so adding a
//! condition to a list leaves the others' trials as they were.

/// SplitMix64's step: a bijective 64-bit mix with good avalanche.
fn splitmix(z: u64) -> u64 {
    let z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    let z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// 64-bit FNV-1a of a name.
fn fnv1a(name: &str) -> u64 {
    name.bytes().fold(0xCBF2_9CE4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01B3)
    })
}

/// The seed of trial `trial` (1-based) of `condition` in `experiment` for run seed
/// `run_seed`. Never 0, which would keep the configured seeds of every part.
pub fn trial_seed(run_seed: u64, experiment: &str, condition: &str, trial: u32) -> u64 {
    let h = splitmix(run_seed);
    let h = splitmix(h ^ fnv1a(experiment));
    let h = splitmix(h ^ fnv1a(condition));
    splitmix(h ^ u64::from(trial)).max(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mixing_is_fixed() {
        // Pinned: changing these values changes every published simulation result.
        assert_eq!(fnv1a(""), 0xCBF2_9CE4_8422_2325);
        assert_eq!(fnv1a("a"), 0xAF63_DC4C_8601_EC8C);
        assert_eq!(splitmix(0), 0xE220_A839_7B1D_CDAF);
        assert_eq!(trial_seed(1, "cutting", "full", 1), 0x16C4_B09F_6D79_BAFD);
    }

    #[test]
    fn every_part_changes_the_seed() {
        let base = trial_seed(1, "cutting", "full", 1);
        let others = [
            trial_seed(2, "cutting", "full", 1),
            trial_seed(1, "latency", "full", 1),
            trial_seed(1, "cutting", "none", 1),
            trial_seed(1, "cutting", "full", 2),
        ];
        for (i, s) in others.iter().enumerate() {
            assert_ne!(*s, base, "part {i}");
            assert_ne!(*s, 0);
        }
        // Not merely a sum of the parts: swapping trial and seed changes it.
        assert_ne!(
            trial_seed(1, "cutting", "full", 2),
            trial_seed(2, "cutting", "full", 1)
        );
    }
}
