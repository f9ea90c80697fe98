//! Cutting on a vendored patient trace (liver, sharp irregular end-inhale peaks): intermittent
//! finishes every cut, closer to the line than full synchronisation on the same stretch.

use intersync::config::FirmwareConfig;
use intersync::motion::{PlaybackFormat, PlaybackSpec, ProfileSpec};
use intersync::session::{Task, TrialSpec, run_trial};
use intersync::sim::settings::SimSettings;
use intersync::sync::Mode;

#[test]
fn on_a_liver_trace_intermittent_finishes_with_less_error_than_full() {
    let mut cfg = FirmwareConfig::embedded_default().unwrap();
    let mut trace = PlaybackSpec::of(
        "tests/data/patient-motion/lark-mean-motion-2-111.txt",
        PlaybackFormat::Interact,
    );
    // The first trial of `sim patient` on this trace (seed 1).
    trace.start_s = 41.775;
    cfg.motion
        .profiles
        .insert("trace".into(), ProfileSpec::Playback(trace));
    cfg.motion.profile = "trace".into();
    let trial = |mode| {
        let spec = TrialSpec {
            task: Task::Cutting,
            mode,
            seed: 1,
            time_limit_s: 250.0,
        };
        run_trial(&cfg, &SimSettings::embedded(&cfg).unwrap(), &spec).unwrap()
    };
    let intermittent = trial(Mode::Intermittent);
    let full = trial(Mode::Full);
    assert!(intermittent.finished, "{intermittent:?}");
    assert_eq!(intermittent.cuts.len(), 10);
    let (i, f) = (
        intermittent.max_error_mm.unwrap(),
        full.max_error_mm.unwrap(),
    );
    assert!(i < f, "intermittent {i} mm, full {f} mm: {full:?}");
}
