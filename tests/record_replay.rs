//! Recording and replay: the kept recording replays identically; a fresh recording of a
//! simulated trial replays identically and does not change the trial; a recording with one
//! decision or one observation changed is reported divergent (exit 4); truncated, foreign,
//! wrongly-typed and incomplete files are refused with the reason (exit 2).

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use intersync::config::{DEFAULT_TOML, FirmwareConfig};
use intersync::record::{Channels, ReplayError, channels, replay};
use intersync::session::{Task, TrialSpec, run_trial, run_trial_recorded};
use intersync::sim::settings::SimSettings;
use intersync::sync::Mode;

const KEPT: &str = "tests/data/recordings/cutting-intermittent-1.mcap";

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("intersync-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Copies `from` to `to` message by message, through `edit` (topic, message index, data →
/// new data, or `None` to leave the message out); `skip_topic` leaves a channel out, and
/// `rename_schema` gives one topic's schema another name.
fn rewrite(
    from: &Path,
    to: &Path,
    skip_topic: Option<&str>,
    rename_schema: Option<&str>,
    mut edit: impl FnMut(&str, usize, &[u8]) -> Option<Vec<u8>>,
) {
    let bytes = std::fs::read(from).unwrap();
    let mut out =
        mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(to).unwrap())).unwrap();
    let mut ids = BTreeMap::new();
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let topic = m.channel.topic.clone();
        if skip_topic == Some(topic.as_str()) {
            continue;
        }
        let id = *ids.entry(topic.clone()).or_insert_with(|| {
            let s = m.channel.schema.as_ref().unwrap();
            let name = if rename_schema == Some(topic.as_str()) {
                "other.Schema".to_string()
            } else {
                s.name.clone()
            };
            let schema = out.add_schema(&name, &s.encoding, &s.data).unwrap();
            out.add_channel(
                schema,
                &topic,
                &m.channel.message_encoding,
                &BTreeMap::new(),
            )
            .unwrap()
        });
        let n = counts.entry(topic.clone()).or_default();
        let data = edit(&topic, *n, &m.data);
        *n += 1;
        let data: Cow<[u8]> = match data {
            Some(d) => Cow::Owned(d),
            None => m.data.clone(),
        };
        out.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: id,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
            },
            &data,
        )
        .unwrap();
    }
    out.finish().unwrap();
}

fn replay_cli(path: &Path) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(["replay", path.to_str().unwrap()])
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_kept_recording_replays_identically() {
    let r = replay(Path::new(KEPT)).unwrap();
    assert_eq!(r.divergence, None, "{r:?}");
    assert!(r.releases > 10 && r.deferrals > 0 && r.holds > 0, "{r:?}");
    assert!(
        r.observations > 500 && r.estimates > 500 && r.cycles > 10_000,
        "{r:?}"
    );
    let (code, stdout, stderr) = replay_cli(Path::new(KEPT));
    assert_eq!(code, Some(0), "{stdout}{stderr}");
    assert!(stdout.contains("replay: identical"), "{stdout}");
}

#[test]
fn a_fresh_recording_replays_identically_and_leaves_the_trial_unchanged() {
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let sim = SimSettings::embedded(&cfg).unwrap();
    for mode in [Mode::None, Mode::Full] {
        let spec = TrialSpec {
            task: Task::Cutting,
            mode,
            seed: 7,
            time_limit_s: 300.0,
        };
        let path = temp(&format!("fresh-{mode:?}.mcap"));
        let (recorded, summary) =
            run_trial_recorded(&cfg, &sim, &spec, Some(&path), Channels::All).unwrap();
        assert_eq!(recorded, run_trial(&cfg, &sim, &spec).unwrap(), "{mode:?}");
        let summary = summary.unwrap();
        assert_eq!(
            summary.stats.dropped_estimator + summary.stats.dropped_release,
            0
        );
        let r = replay(&path).unwrap();
        assert_eq!(r.divergence, None, "{mode:?}: {r:?}");
        assert!(r.decisions > 0 && r.releases > 0, "{mode:?}: {r:?}");
    }
}

/// A camera looking down at the marker from 0.38 m, turned 90° about its axis.
const REGISTRATION: &str = "[registration]
camera_from_base = [[0.0, -1.0, 0.0, 0.012], [-1.0, 0.0, 0.0, -0.004], [0.0, 0.0, -1.0, 0.38], [0.0, 0.0, 0.0, 1.0]]
marker_home_in_camera = [0.01, -0.02, 0.35, 0.0, 0.0, 0.0]
";

#[test]
fn observations_are_recorded_as_the_camera_sent_them_and_replay_registers_them() {
    let cfg =
        FirmwareConfig::parse("box.toml", &format!("{DEFAULT_TOML}\n{REGISTRATION}")).unwrap();
    let registration = cfg.vision.registration;
    assert!(!registration.is_identity());
    let sim = SimSettings::embedded(&cfg).unwrap();
    let spec = TrialSpec {
        task: Task::Cutting,
        mode: Mode::Intermittent,
        seed: 3,
        time_limit_s: 300.0,
    };
    let path = temp("registered.mcap");
    run_trial_recorded(&cfg, &sim, &spec, Some(&path), Channels::Pipeline).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let mut n = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic != channels::OBSERVATION {
            continue;
        }
        n += 1;
        let o: channels::ObservationMsg = serde_json::from_slice(&m.data).unwrap();
        // In the camera's frame: the marker about 0.35 m in front of the camera, where the
        // simulated camera (mounted as registered) sees it ...
        let raw = o.observation();
        let off_home = ((raw.pose[0] - 0.01).powi(2)
            + (raw.pose[1] + 0.02).powi(2)
            + (raw.pose[2] - 0.35).powi(2))
        .sqrt();
        assert!(off_home < 0.03, "observation {n}: {:?}", raw.pose);
        // ... and, registered, a displacement of a few mm in the base frame.
        let registered = registration.apply(raw).unwrap();
        let moved = registered.pose[..3]
            .iter()
            .map(|v| v * v)
            .sum::<f64>()
            .sqrt();
        assert!(moved < 0.03, "observation {n}: {:?}", registered.pose);
        assert!(raw.pose != registered.pose);
    }
    assert!(n > 500, "{n} observations");
    // The estimates come out bit for bit only if replay registers them as the ingest did.
    let r = replay(&path).unwrap();
    assert_eq!(r.divergence, None, "{r:?}");
    assert_eq!(r.observations, n);
    assert!(r.releases > 0, "{r:?}");
}

#[test]
fn one_changed_decision_is_reported_divergent() {
    let path = temp("tampered-decision.mcap");
    let mut target = None;
    rewrite(Path::new(KEPT), &path, None, None, |topic, i, data| {
        if topic != channels::DECISION || target.is_some() {
            return None;
        }
        let mut v: serde_json::Value = serde_json::from_slice(data).unwrap();
        if v["kind"] != "deferred" {
            return None;
        }
        target = Some(i);
        v["reason"] = "arm_not_ready".into();
        Some(serde_json::to_vec(&v).unwrap())
    });
    let i = target.expect("the kept recording has a deferral");
    let d = replay(&path).unwrap().divergence.expect("divergent");
    assert_eq!(d.at, format!("decision {i}"), "{d}");
    assert!(d.recorded.contains("arm_not_ready"), "{d}");
    let (code, _, stderr) = replay_cli(&path);
    assert_eq!(code, Some(4), "{stderr}");
    assert!(
        stderr.contains(&format!("replay diverged: decision {i}")),
        "{stderr}"
    );
}

#[test]
fn one_changed_observation_makes_the_estimates_diverge() {
    let path = temp("tampered-observation.mcap");
    rewrite(Path::new(KEPT), &path, None, None, |topic, i, data| {
        (topic == channels::OBSERVATION && i == 300).then(|| {
            let mut v: serde_json::Value = serde_json::from_slice(data).unwrap();
            let z = v["pose"][2].as_f64().unwrap();
            v["pose"][2] = (z + 0.002).into();
            serde_json::to_vec(&v).unwrap()
        })
    });
    let d = replay(&path).unwrap().divergence.expect("divergent");
    assert!(d.at.starts_with("estimate "), "{d}");
}

#[test]
fn bad_files_are_refused_with_the_reason() {
    let bytes = std::fs::read(KEPT).unwrap();
    let truncated = temp("truncated.mcap");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let e = replay(&truncated).unwrap_err();
    assert!(matches!(e, ReplayError::Corrupt { .. }), "{e}");
    assert!(e.to_string().contains("truncated"), "{e}");
    let (code, _, stderr) = replay_cli(&truncated);
    assert_eq!(code, Some(2), "{stderr}");

    let text = temp("not-mcap.mcap");
    std::fs::write(&text, "t,x,y,z\n0,0,0,0\n").unwrap();
    assert!(matches!(
        replay(&text).unwrap_err(),
        ReplayError::Corrupt { .. }
    ));

    let missing = temp("missing.mcap");
    rewrite(
        Path::new(KEPT),
        &missing,
        Some(channels::CYCLE),
        None,
        |_, _, _| None,
    );
    let e = replay(&missing).unwrap_err();
    assert!(
        matches!(e, ReplayError::MissingChannel { topic, .. } if topic == channels::CYCLE),
        "{e}"
    );

    let wrong = temp("wrong-schema.mcap");
    rewrite(
        Path::new(KEPT),
        &wrong,
        None,
        Some(channels::DECISION),
        |_, _, _| None,
    );
    let e = replay(&wrong).unwrap_err();
    assert!(
        matches!(e, ReplayError::WrongSchema { topic, .. } if topic == channels::DECISION),
        "{e}"
    );
    assert!(e.to_string().contains("other.Schema"), "{e}");

    let garbled = temp("garbled.mcap");
    rewrite(Path::new(KEPT), &garbled, None, None, |topic, i, _| {
        (topic == channels::CYCLE && i == 3).then(|| b"{\"cycles\": 7}".to_vec())
    });
    let e = replay(&garbled).unwrap_err();
    assert!(
        matches!(e, ReplayError::BadMessage { topic, index: 3, .. } if topic == channels::CYCLE),
        "{e}"
    );

    let unfinished = temp("unfinished.mcap");
    rewrite(
        Path::new(KEPT),
        &unfinished,
        Some(channels::RECORD_STATS),
        None,
        |_, _, _| None,
    );
    assert!(matches!(
        replay(&unfinished).unwrap_err(),
        ReplayError::MissingChannel { .. }
    ));

    let dropped = temp("dropped.mcap");
    rewrite(Path::new(KEPT), &dropped, None, None, |topic, _, data| {
        (topic == channels::RECORD_STATS).then(|| {
            let mut v: serde_json::Value = serde_json::from_slice(data).unwrap();
            v["dropped_release"] = 3.into();
            serde_json::to_vec(&v).unwrap()
        })
    });
    let e = replay(&dropped).unwrap_err();
    assert!(matches!(e, ReplayError::NotReplayable { .. }), "{e}");
    assert!(e.to_string().contains("release 3"), "{e}");
}
