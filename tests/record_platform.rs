//! The platform channels of a recording: `platform --record` on the sim bus records each
//! cycle's setpoints (the controller's IK of the profile, but for the limiter's bounded
//! catch-up after deadlines a loaded host made the loop skip, and the RPDO targets), every CAN
//! frame (a SYNC, six RPDOs and the master heartbeat per cycle, the drives' TPDOs), the
//! drives' feedback (following the setpoints, Operation enabled) and what the taps dropped;
//! `sim cutting --record` records the platform and the safety channels too, and a fault of
//! the simulated platform is recorded with the tripped safety state.

mod record_common;

use std::path::PathBuf;
use std::process::Command;

use intersync::can::config::{SimDrivesConfig, SimFault, SimInjection};
use intersync::can::master::FaultKind;
use intersync::config::FirmwareConfig;
use intersync::record::Recorder;
use intersync::record::channels::{
    self, CanFrameMsg, FeedbackMsg, PlatformDropsMsg, PlatformFaultMsg, RtStatsMsg, SafetyMsg,
    SetpointMsg,
};
use intersync::sim::platform::SimPlatform;
use record_common::{check_setpoints, messages, parse, skipped_deadlines};

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("intersync-recplat-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// The number after `key ` in `text`.
fn number_after(text: &str, key: &str) -> u64 {
    let at = text
        .find(key)
        .unwrap_or_else(|| panic!("{key:?} in {text}"))
        + key.len();
    text[at..]
        .trim_start()
        .split(|c: char| !c.is_ascii_digit())
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

#[test]
fn platform_record_has_setpoints_frames_and_feedback_that_check_out() {
    const DURATION_S: f64 = 3.0;
    let path = temp("platform.mcap");
    let out = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(["platform", "--can", "sim", "--duration", "3", "--record"])
        .arg(&path)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}{stderr}");
    let cycles = number_after(&stdout, "cycles");
    let all = messages(&path);
    let setpoints: Vec<SetpointMsg> = parse(&all, channels::SETPOINT);
    let frames: Vec<CanFrameMsg> = parse(&all, channels::CAN_FRAME);
    let feedback: Vec<FeedbackMsg> = parse(&all, channels::FEEDBACK);
    let drops: Vec<PlatformDropsMsg> = parse(&all, channels::PLATFORM_RECORD_STATS);
    let [drops] = drops[..] else {
        panic!("one drop count message: {drops:?}")
    };
    assert!(
        stderr.contains(&format!(
            "CAN frames {}, feedback {}",
            drops.dropped_can_frames, drops.dropped_feedback
        )),
        "the summary line carries the drops: {stderr}"
    );

    // One setpoint per cycle that sent one (the loop's last cycle, stopped, sends none).
    let n = setpoints.len() as u64 + drops.dropped_setpoints;
    assert!(
        n == cycles || n + 1 == cycles,
        "{n} setpoints, {cycles} cycles"
    );
    let stats: Vec<RtStatsMsg> = parse(&all, channels::RT_STATS);
    let stats = stats.last().expect("RT statistics");
    let missed = stats.missed_deadlines;
    // Every deadline of the run was served or counted as skipped (a late wake-up or an
    // overrun on a loaded host), and every gap in the setpoints' times is one of those
    // (or a setpoint the tap dropped).
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let period_ns = cfg.rt.period_ns();
    let skipped = skipped_deadlines(&setpoints, period_ns);
    assert!(
        skipped <= missed + drops.dropped_setpoints,
        "{skipped} deadlines missing between setpoints, {missed} counted missed"
    );
    assert!(
        cycles + missed > 3000,
        "{cycles} cycles and {missed} missed deadlines in {DURATION_S} s"
    );

    // The setpoints are the controller's IK of the profile from its t = 0 (the sim bus's
    // drives power on at 0 counts, 14 mrad from home on the embedded default: the legs ramp
    // in first), and the RPDO targets their counts.
    let profile = cfg.motion.build(None, Some(DURATION_S)).unwrap();
    let t0 = stats.profile_start_ns;
    assert!(
        t0 > setpoints[0].t_ns,
        "the profile starts after the ramp in"
    );
    // From where the drives are: the first cycle's target, or (when the loop woke too late
    // for its first deadline and served a later one) the limiter's first step from there,
    // one period's travel at the velocity limit at most, far short of home.
    let first_step = (cfg.limits.max_velocity_per_s
        * period_ns as f64
        * 1e-9
        * cfg.can.canopen_csp.counts_per_unit[0])
        .ceil() as i32;
    let first = setpoints[0].target_counts.expect("RPDO targets");
    assert!(
        first.iter().all(|c| c.abs() <= first_step),
        "from where the drives are (0 counts): {first:?}, {missed} deadlines missed"
    );
    let checked = check_setpoints(&cfg, &profile, &setpoints, t0);
    assert!(
        checked as u64 + missed > 2900,
        "{checked} setpoints checked, {missed} deadlines missed"
    );
    let moved = setpoints
        .iter()
        .map(|s| s.position[0])
        .fold(f64::NEG_INFINITY, f64::max)
        - setpoints
            .iter()
            .map(|s| s.position[0])
            .fold(f64::INFINITY, f64::min);
    assert!(moved > 0.01, "the profile moves leg 1: {moved} rad");

    let csp = &cfg.can.canopen_csp;
    // The frames: per cycle a SYNC, six RPDOs and, every 100 ms, the master heartbeat.
    let sent = |id: u32| {
        frames
            .iter()
            .filter(|f| f.direction == "tx" && f.id == id)
            .count() as u64
    };
    let cycles_sent = setpoints.len() as u64 + drops.dropped_setpoints;
    let heartbeat_every = u64::from(csp.producer_heartbeat_ms) * 1_000_000 / period_ns;
    let mut expected_tx = 0;
    for (id, count) in std::iter::once((0x080, cycles_sent))
        .chain((1..=6).map(|n| (0x200 + n, cycles_sent)))
        .chain(std::iter::once((
            0x700 + u32::from(csp.master_node_id),
            cycles_sent.div_ceil(heartbeat_every),
        )))
    {
        let got = sent(id);
        expected_tx += count;
        assert!(
            got <= count && got + drops.dropped_can_frames >= count,
            "id 0x{id:03X}: {got} frames sent, {count} expected, {} dropped",
            drops.dropped_can_frames
        );
    }
    let tx = frames.iter().filter(|f| f.direction == "tx").count() as u64;
    assert!(
        tx <= expected_tx && tx + drops.dropped_can_frames >= expected_tx,
        "{tx} frames sent, {expected_tx} expected"
    );
    for f in &frames {
        assert_eq!(usize::from(f.dlc), f.data.len(), "{f:?}");
    }
    // Each RPDO carries Enable operation and its setpoint's target.
    let rpdo1 = frames
        .iter()
        .filter(|f| f.direction == "tx" && f.id == 0x201);
    for (f, s) in rpdo1.zip(&setpoints) {
        assert_eq!(f.data[..2], [0x0F, 0x00], "Enable operation");
        let target = i32::from_le_bytes(f.data[2..6].try_into().unwrap());
        assert_eq!(Some(target), s.target_counts.map(|t| t[0]));
    }

    // The feedback: every drive's TPDO (one per 20 SYNCs), Operation enabled, following
    // its targets within the drives' lag.
    let tpdos = frames
        .iter()
        .filter(|f| f.direction == "rx" && (0x181..=0x186).contains(&f.id))
        .count() as u64;
    assert!(
        tpdos + drops.dropped_can_frames >= cycles_sent / u64::from(csp.tpdo_every_n_sync) * 6,
        "{tpdos} TPDOs"
    );
    assert!(feedback.len() as u64 + drops.dropped_feedback >= tpdos / 6 - 1);
    let max_step: Vec<i64> = (0..6)
        .map(|i| {
            setpoints
                .windows(2)
                .map(|w| {
                    let t = |s: &SetpointMsg| i64::from(s.target_counts.unwrap()[i]);
                    (t(&w[1]) - t(&w[0])).abs()
                })
                .max()
                .unwrap()
        })
        .collect();
    let mut compared = 0;
    for f in &feedback {
        for (i, &step) in max_step.iter().enumerate() {
            if f.at_ns[i] == 0 {
                continue;
            }
            assert_eq!(f.statusword[i] & 0x6F, 0x27, "Operation enabled: {f:?}");
            // The target in force when the drive reported (the latest setpoint before it).
            let k = setpoints.partition_point(|s| s.t_ns <= f.at_ns[i]);
            let Some(s) = k.checked_sub(1).map(|k| &setpoints[k]) else {
                continue;
            };
            let target = i64::from(s.target_counts.unwrap()[i]);
            let lag = (i64::from(f.position_counts[i]) - target).abs();
            assert!(
                lag <= 10 * step + 10,
                "drive {i}: at {} counts, target {target} (largest step {step})",
                f.position_counts[i],
            );
            compared += 1;
        }
    }
    assert!(compared > 100 * 6, "{compared} reports compared");
}

/// `sim cutting --trials 1` recorded with `extra` options into a fresh directory; the
/// intermittent trial's file.
fn sim_cutting_recorded(name: &str, extra: &[&str]) -> PathBuf {
    let dir = temp(name);
    let out = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .args(["sim", "cutting", "--trials", "1"])
        .args(extra)
        .arg("--record")
        .arg(&dir)
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    dir.join("cutting-intermittent-1.mcap")
}

#[test]
fn a_recorded_sim_trial_has_the_platform_and_safety_channels() {
    let path = sim_cutting_recorded("sim-rec", &[]);
    let all = messages(&path);
    let setpoints: Vec<SetpointMsg> = parse(&all, channels::SETPOINT);
    let frames: Vec<CanFrameMsg> = parse(&all, channels::CAN_FRAME);
    let feedback: Vec<FeedbackMsg> = parse(&all, channels::FEEDBACK);
    let safety: Vec<SafetyMsg> = parse(&all, channels::SAFETY);
    let drops: Vec<PlatformDropsMsg> = parse(&all, channels::PLATFORM_RECORD_STATS);
    assert_eq!(
        drops,
        vec![PlatformDropsMsg::default()],
        "sim drains every step"
    );
    assert!(setpoints.len() > 10_000, "{}", setpoints.len());
    let period_ns = FirmwareConfig::embedded_default().unwrap().rt.period_ns();
    assert!(
        setpoints
            .windows(2)
            .all(|w| w[1].t_ns - w[0].t_ns == period_ns),
        "one setpoint per cycle"
    );
    let syncs = frames
        .iter()
        .filter(|f| f.direction == "tx" && f.id == 0x080)
        .count();
    assert_eq!(syncs, setpoints.len(), "a SYNC per cycle");
    assert!(frames.iter().any(|f| f.direction == "rx"));
    assert!(feedback.len() > setpoints.len() / 40, "{}", feedback.len());
    assert_eq!(
        safety.first().map(|s| s.state.as_str()),
        Some("ok"),
        "{safety:?}"
    );
    assert!(!all.contains_key(channels::PLATFORM_FAULT), "no fault");
}

#[test]
fn a_pipeline_only_sim_recording_leaves_the_platform_out_and_still_replays() {
    let path = sim_cutting_recorded("sim-rec-pipeline", &["--record-pipeline-only"]);
    let all = messages(&path);
    for channel in [
        channels::SETPOINT,
        channels::CAN_FRAME,
        channels::FEEDBACK,
        channels::SAFETY,
    ] {
        assert!(!all.contains_key(channel), "{channel} recorded");
    }
    let replayed = Command::new(env!("CARGO_BIN_EXE_intersync"))
        .arg("replay")
        .arg(&path)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&replayed.stdout).into_owned()
        + &String::from_utf8_lossy(&replayed.stderr);
    assert!(replayed.status.success(), "{text}");
    assert!(text.contains("replay: identical"), "{text}");
}

#[test]
fn a_fault_of_the_simulated_platform_is_recorded_with_the_tripped_safety_state() {
    let cfg = FirmwareConfig::embedded_default().unwrap();
    let drives = SimDrivesConfig {
        inject: vec![SimInjection {
            node: Some(4),
            at_s: 0.5,
            fault: SimFault::Emcy,
            code: Some(0x8611),
            for_s: None,
        }],
        ..SimDrivesConfig::default()
    };
    let path = temp("sim-fault.mcap");
    let (mut recorder, mut taps) = Recorder::create(&path).unwrap();
    let start = 1_000_000_000;
    let mut p = SimPlatform::new(&cfg, &drives, start).unwrap();
    p.record_into(&mut taps);
    for k in 1..=20 {
        p.advance(start + k * 100_000_000);
        recorder.drain().unwrap();
    }
    assert_eq!(p.report().fault, Some(FaultKind::Emcy));
    recorder.finish().unwrap();
    let all = messages(&path);
    let faults: Vec<PlatformFaultMsg> = parse(&all, channels::PLATFORM_FAULT);
    let [fault] = &faults[..] else {
        panic!("one fault: {faults:?}")
    };
    assert_eq!(
        (fault.kind.as_str(), fault.node, fault.code),
        ("Emcy", Some(4), Some(0x8611))
    );
    assert!(fault.t_ns >= start + 500_000_000, "{fault:?}");
    let safety: Vec<SafetyMsg> = parse(&all, channels::SAFETY);
    let states: Vec<(&str, Option<&str>)> = safety
        .iter()
        .map(|s| (s.state.as_str(), s.source.as_deref()))
        .collect();
    assert_eq!(states, [("ok", None), ("tripped", Some("CAN monitor"))]);
    assert_eq!(safety[1].t_ns, fault.t_ns);
    // The drives were told Quick stop after it: the RPDOs' controlword changes.
    let frames: Vec<CanFrameMsg> = parse(&all, channels::CAN_FRAME);
    let emcy = frames
        .iter()
        .find(|f| f.direction == "rx" && f.id == 0x084)
        .expect("the EMCY frame");
    assert_eq!(emcy.data[..2], [0x11, 0x86]);
    assert!(
        frames
            .iter()
            .any(|f| f.direction == "tx" && f.id == 0x204 && f.data[..2] == [0x02, 0x00]),
        "quick stop sent"
    );
}
