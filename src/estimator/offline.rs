//! The estimator offline on recorded observations (`intersync estimate`): every observation
//! up to a time, mapped into the arm frame by the registration as the ingest does, pushed in
//! order, then one whole refit at that time. Pure: the observations come in as a slice (the
//! caller reads the file), time is a parameter.

use thiserror::Error;

use super::estimate::EstimateReport;
use super::{Estimator, PushError};
use crate::rt::clock::ns_to_s;
use crate::vision::Observation;
use crate::vision::registration::{Registration, Unregistrable};

/// Why the observations give no estimate; rows are 1-based, as the observations' `seq + 1`.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum OfflineError {
    #[error("no observations after the header")]
    Empty,
    #[error("row {row}: the registration cannot map it: {reason:?}")]
    Unregistrable { row: u64, reason: Unregistrable },
    #[error("row {row}: {source}")]
    Refused { row: u64, source: PushError },
    /// Every observation is after `at_ns`.
    #[error("no observation at or before {} s (the first is at {} s)", ns_to_s(*at_ns), ns_to_s(*first_ns))]
    NoneBefore { at_ns: u64, first_ns: u64 },
}

/// Pushes every observation of `rows` stamped at or before `at_ns` (default: the last one's
/// stamp) into `est`, through `registration`, then refits at that time and reports.
pub fn estimate_at(
    est: &mut Estimator,
    registration: &Registration,
    rows: &[Observation],
    at_ns: Option<u64>,
) -> Result<EstimateReport, OfflineError> {
    let last = rows.last().ok_or(OfflineError::Empty)?;
    let at_ns = at_ns.unwrap_or(last.t_ns);
    let mut used = 0usize;
    for raw in rows.iter().take_while(|o| o.t_ns <= at_ns) {
        let obs = registration
            .apply(*raw)
            .map_err(|reason| OfflineError::Unregistrable {
                row: raw.seq + 1,
                reason,
            })?;
        est.push(&obs).map_err(|source| OfflineError::Refused {
            row: obs.seq + 1,
            source,
        })?;
        used += 1;
    }
    if used == 0 {
        return Err(OfflineError::NoneBefore {
            at_ns,
            first_ns: rows[0].t_ns,
        });
    }
    Ok(est.refit_now(at_ns).report())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::EstimatorConfig;
    use crate::rt::clock::s_to_ns;
    use crate::vision::ALL_AXES_VALID;

    /// A 0.25 Hz, 10 mm sine on z at 30 fps for `seconds`.
    fn sine(seconds: f64) -> Vec<Observation> {
        (0..(seconds * 30.0) as u64)
            .map(|i| {
                let t = i as f64 / 30.0;
                let mut pose = [0.0; 6];
                pose[2] = 0.01 * (std::f64::consts::TAU * 0.25 * t).sin();
                Observation {
                    seq: i,
                    t_ns: s_to_ns(t),
                    pose,
                    valid: ALL_AXES_VALID,
                    quality: 1.0,
                }
            })
            .collect()
    }

    fn estimator() -> Estimator {
        Estimator::new(EstimatorConfig::default()).unwrap()
    }

    #[test]
    fn it_uses_only_the_rows_up_to_the_time_asked() {
        let rows = sine(40.0);
        let whole = estimate_at(&mut estimator(), &Registration::default(), &rows, None).unwrap();
        let cut = &rows[..rows.len() / 2];
        let half = estimate_at(&mut estimator(), &Registration::default(), cut, None).unwrap();
        let at = estimate_at(
            &mut estimator(),
            &Registration::default(),
            &rows,
            Some(cut.last().unwrap().t_ns),
        )
        .unwrap();
        assert_eq!(
            serde_json::to_string(&at).unwrap(),
            serde_json::to_string(&half).unwrap()
        );
        assert_ne!(
            serde_json::to_string(&whole).unwrap(),
            serde_json::to_string(&half).unwrap()
        );
    }

    #[test]
    fn no_rows_or_none_before_the_time_is_an_error() {
        let reg = Registration::default();
        assert_eq!(
            estimate_at(&mut estimator(), &reg, &[], None),
            Err(OfflineError::Empty)
        );
        let rows = sine(2.0);
        let e = estimate_at(&mut estimator(), &reg, &rows[5..], Some(1)).unwrap_err();
        assert_eq!(
            e,
            OfflineError::NoneBefore {
                at_ns: 1,
                first_ns: rows[5].t_ns
            }
        );
    }

    #[test]
    fn a_refused_observation_names_its_row() {
        let mut rows = sine(2.0);
        rows[3].t_ns = rows[2].t_ns;
        let e = estimate_at(&mut estimator(), &Registration::default(), &rows, None).unwrap_err();
        assert!(matches!(e, OfflineError::Refused { row: 4, .. }), "{e}");
    }
}
