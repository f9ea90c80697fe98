//! The simulated platform on the embedded default: the truth pose is the commanded profile
//! through the real controller, CANopen master and simulated drives, so it follows the
//! profile with the drives' lag (one cycle of RPDO latency, half a cycle of hold, the 3 ms
//! first-order response); boot goes through the real sequence; two instances agree to the
//! bit; a drive fault, injected from the config or through the test hook, is reported and
//! stops the platform. How fast it runs is printed by `simulating_60_s_costs` (run with
//! `--nocapture`), never asserted.

use intersync::can::canopen::NmtState;
use intersync::can::cia402::State;
use intersync::can::config::{ProfileKind, SimDrivesConfig, SimFault, SimInjection};
use intersync::can::master::FaultKind;
use intersync::can::sim_drive::InjectedFault;
use intersync::config::FirmwareConfig;
use intersync::kinematics::Pose;
use intersync::motion::Profile;
use intersync::rt::controller::{LoopState, StopReason};
use intersync::sim::platform::{PlatformSimError, SimPlatform};

const START: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;

fn cfg() -> FirmwareConfig {
    FirmwareConfig::embedded_default().unwrap()
}

fn position_error(a: &Pose, b: &Pose) -> f64 {
    (a.translation() - b.translation()).norm()
}

fn inject(node: Option<u8>, at_s: f64, fault: SimFault, code: Option<u16>) -> SimInjection {
    SimInjection {
        node,
        at_s,
        fault,
        code,
        for_s: None,
    }
}

/// How the truth pose compares with the commanded profile over 20 s, sampled every 10 ms.
struct Lag {
    /// The lag that best explains the pose (pose(t) ≈ profile(t − lag)), s.
    best_s: f64,
    best_rms_m: f64,
    /// RMS and largest position error against the profile at the same time.
    rms_m: f64,
    max_error_m: f64,
    v_peak_m_per_s: f64,
}

/// The simulator's drives: the embedded settings' (the defaults).
fn drives() -> SimDrivesConfig {
    SimDrivesConfig::default()
}

/// The drives with `inject`.
fn injecting(inject: Vec<SimInjection>) -> SimDrivesConfig {
    SimDrivesConfig { inject, ..drives() }
}

fn lag(cfg: &FirmwareConfig, drives: &SimDrivesConfig) -> (Lag, SimPlatform) {
    let profile = cfg.motion.build(None, None).unwrap();
    let mut p = SimPlatform::new(cfg, drives, START).unwrap();
    let lags: Vec<f64> = (0..=80).map(|i| f64::from(i) * 0.25e-3).collect();
    let mut sq = vec![0.0; lags.len()];
    let (mut max_error, mut v_peak, mut n) = (0.0f64, 0.0f64, 0usize);
    for k in 0..2000u64 {
        let t_s = (k * 10) as f64 * 1e-3;
        let pose = p.pose_at(START + k * 10 * MS);
        assert!(pose.is_finite());
        max_error = max_error.max(position_error(&pose, &profile.pose_at(t_s)));
        v_peak = v_peak.max(profile.twist_at(t_s).translation().norm());
        for (s, lag) in sq.iter_mut().zip(&lags) {
            *s += position_error(&pose, &profile.pose_at(t_s - lag)).powi(2);
        }
        n += 1;
    }
    let rms: Vec<f64> = sq.iter().map(|s| (s / n as f64).sqrt()).collect();
    let (best_s, best_rms_m) = rms
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, r)| (lags[i], *r))
        .unwrap();
    let lag = Lag {
        best_s,
        best_rms_m,
        rms_m: rms[0],
        max_error_m: max_error,
        v_peak_m_per_s: v_peak,
    };
    (lag, p)
}

/// One cycle of RPDO latency, half a cycle of zero-order hold, the drive's time constant.
fn expected_lag_s(cfg: &FirmwareConfig, drives: &SimDrivesConfig) -> f64 {
    1.5 * cfg.rt.period_ns() as f64 * 1e-9 + drives.actuator.time_constant_s
}

#[test]
fn the_pose_follows_the_profile_with_the_drives_lag() {
    let cfg = cfg();
    let expected = expected_lag_s(&cfg, &drives());
    assert!((expected - 4.5e-3).abs() < 1e-9, "1 kHz, 3 ms");
    let (l, p) = lag(&cfg, &drives());
    let v = l.v_peak_m_per_s;
    assert!(v > 0.02, "the x profile moves: {v} m/s");
    // The error is the lag times the velocity: bounded by a 5 ms lag at peak velocity…
    assert!(
        l.max_error_m < 5e-3 * v,
        "max error {} m, {v} m/s",
        l.max_error_m
    );
    // …and not zero: the drives are in the loop.
    assert!(l.max_error_m > 0.5 * expected * v, "{}", l.max_error_m);
    // The pose at t is the profile at t − 4.5 ms, to the sampling of the lags.
    assert!(
        (l.best_s - expected).abs() <= 0.5e-3,
        "best lag {} s",
        l.best_s
    );
    assert!(
        l.best_rms_m < 0.1 * l.rms_m,
        "{} vs {}",
        l.best_rms_m,
        l.rms_m
    );
    let r = p.report();
    assert!(r.faults.is_empty(), "{:?}", r.faults);
    assert_eq!(r.fk_failures, 0);
    assert_eq!(r.controller.ik_faults, 0);
    assert_eq!(r.loop_state, LoopState::Running);
    // The drives really trail the setpoints (a few mrad at this speed).
    assert!(r.max_tracking_error.iter().all(|&e| e > 1e-4 && e < 0.01));
}

#[test]
fn a_slower_drive_lags_by_its_time_constant() {
    let cfg = cfg();
    let mut slow = drives();
    slow.actuator.time_constant_s = 0.010;
    let expected = expected_lag_s(&cfg, &slow);
    let (l, p) = lag(&cfg, &slow);
    assert!(
        (l.best_s - expected).abs() <= 0.5e-3,
        "best lag {} s",
        l.best_s
    );
    assert!(l.max_error_m < (expected + 0.5e-3) * l.v_peak_m_per_s);
    assert!(p.report().faults.is_empty());
}

#[test]
fn the_drives_boot_through_the_real_sequence_before_the_start() {
    let cfg = cfg();
    let period = cfg.rt.period_ns();
    let p = SimPlatform::new(&cfg, &drives(), START).unwrap();
    let r = p.report();
    // Boot ends one loop period before the first cycle, as the real loop starts.
    assert_eq!(r.boot.end_ns, START - period);
    assert!(r.boot.start_ns < r.boot.end_ns);
    // NMT, 23 SDO writes per drive, then per drive: read actual, set target, the walk.
    assert!(r.boot.frames_sent > 2 + 6 * 23 + 6 * 3, "{:?}", r.boot);
    assert!(r.boot.frames_received >= r.boot.frames_sent, "{:?}", r.boot);
    // The drives power on at home, and boot set their targets there.
    let home = cfg.platform.inverse(&Pose::ZERO).unwrap();
    let scale = cfg.can.canopen_csp.counts_per_unit;
    for (i, c) in r.boot.actual_counts.iter().enumerate() {
        assert_eq!(*c, (home[i] * scale[i]).round() as i32);
    }
    for d in &r.drives {
        assert_eq!(d.state, State::OperationEnabled, "{d:?}");
        assert_eq!(d.nmt, NmtState::Operational, "{d:?}");
    }
    assert_eq!(r.cycles, 0);
    assert_eq!(r.last_cycle_ns, None);
    assert_eq!(r.frames_sent, 0);
    // Starting too early for boot is an error that says how long boot takes.
    match SimPlatform::new(&cfg, &drives(), 10 * MS) {
        Err(e @ PlatformSimError::BootTooLong { .. }) => {
            assert!(e.to_string().contains("booting the simulated drives takes"));
        }
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("booted in 10 ms"),
    }
}

#[test]
fn cycles_send_sync_rpdos_and_heartbeats_and_the_drives_answer() {
    let cfg = cfg();
    let mut p = SimPlatform::new(&cfg, &drives(), START).unwrap();
    p.advance(START + 999 * MS);
    let r = p.report();
    assert_eq!(r.cycles, 1000);
    assert_eq!(r.last_cycle_ns, Some(START + 999 * MS));
    // SYNC + 6 RPDOs per cycle, plus the master heartbeat every producer_heartbeat_ms.
    let hb = 1000 / u64::from(cfg.can.canopen_csp.producer_heartbeat_ms);
    assert_eq!(r.frames_sent, 1000 * 7 + hb);
    // A TPDO per drive every tpdo_every_n_sync SYNCs and a heartbeat per drive.
    let tpdos = 6 * 1000 / u64::from(cfg.can.canopen_csp.tpdo_every_n_sync);
    assert!(
        r.frames_received >= tpdos + 6 * (hb - 1),
        "{}",
        r.frames_received
    );
    assert_eq!(r.frames_refused, 0);
    assert_eq!(r.malformed, 0);
    assert!(r.faults.is_empty());
    // advance is idempotent and never goes back
    p.advance(START);
    assert_eq!(p.report().cycles, 1000);
}

#[test]
fn two_instances_give_identical_poses() {
    let cfg = cfg();
    let mut a = SimPlatform::new(&cfg, &drives(), START).unwrap();
    let mut b = SimPlatform::new(&cfg, &drives(), START).unwrap();
    // camera-like queries ahead, scoring-like queries a little in the past
    let times: Vec<u64> = (0..300u64)
        .flat_map(|k| {
            [
                START + k * 66_666_667,
                (START + k * 66_666_667).saturating_sub(37 * MS),
            ]
        })
        .collect();
    let pa: Vec<Pose> = times.iter().map(|&t| a.pose_at(t)).collect();
    let pb: Vec<Pose> = times.iter().map(|&t| b.pose_at(t)).collect();
    assert_eq!(pa, pb);
    assert_eq!(a.report(), b.report());
    assert!(pa.iter().any(|p| p.x.abs() > 0.01), "the platform moved");
}

#[test]
fn queries_in_the_past_read_the_history() {
    let cfg = cfg();
    let mut p = SimPlatform::new(&cfg, &drives(), START).unwrap();
    // Before the motion starts the platform rests at home.
    let rest = p.pose_at(START - 500 * MS);
    assert!(position_error(&rest, &Pose::ZERO) < 1e-5, "{rest:?}");
    let later = p.pose_at(START + 7_300 * MS);
    let again_past = p.pose_at(START + 7_000 * MS);
    let back = p.pose_at(START + 7_300 * MS);
    // the same time gives the same pose (to FK's tolerance: its guess differs)
    assert!(position_error(&later, &back) < 1e-12, "{later:?} {back:?}");
    assert!(
        position_error(&later, &again_past) > 1e-4,
        "it moved in 300 ms"
    );
    // Between two cycles the pose lies between theirs.
    let (p0, p1, mid) = (
        p.pose_at(START + 7_100 * MS),
        p.pose_at(START + 7_101 * MS),
        p.pose_at(START + 7_100 * MS + 500_000),
    );
    assert!(
        (mid.x - 0.5 * (p0.x + p1.x)).abs() < 1e-7,
        "{p0:?} {mid:?} {p1:?}"
    );
    assert_eq!(p.report().stale_queries, 0);
    // Older than the history (4 s): the oldest pose kept.
    p.advance(START + 10_000 * MS);
    let stale = p.pose_at(START + 1_000 * MS);
    let oldest = p.pose_at(START + 10_000 * MS - 4_000 * MS + MS);
    assert!(
        position_error(&stale, &oldest) < 1e-4,
        "{stale:?} {oldest:?}"
    );
    assert_eq!(p.report().stale_queries, 1);
}

/// Runs to `until_ms` after the start; returns the first time (ms after start) a fault
/// was latched.
fn first_fault_ms(p: &mut SimPlatform, until_ms: u64) -> Option<u64> {
    (0..=until_ms).find(|&ms| {
        p.advance(START + ms * MS);
        p.report().fault.is_some()
    })
}

#[test]
fn an_injected_emcy_is_reported_and_freezes_the_platform() {
    let cfg = cfg();
    let drives = injecting(vec![inject(Some(3), 2.0, SimFault::Emcy, Some(0x2310))]);
    let mut p = SimPlatform::new(&cfg, &drives, START).unwrap();
    assert_eq!(first_fault_ms(&mut p, 3000), Some(2000));
    let r = p.report();
    assert_eq!(r.fault, Some(FaultKind::Emcy));
    assert_eq!(r.faults.len(), 1, "{:?}", r.faults);
    assert_eq!(r.faults[0].node, Some(3));
    assert_eq!(r.faults[0].code, Some(0x2310));
    assert!(
        r.faults[0].line.contains("EMCY 0x2310"),
        "{}",
        r.faults[0].line
    );
    // The drive is in Fault, the others in Quick stop: nothing moves any more, while the
    // controller ramps home and stops.
    let frozen = p.pose_at(START + 2_100 * MS);
    p.advance(START + 6_000 * MS);
    assert_eq!(p.pose_at(START + 5_900 * MS), frozen);
    let r = p.report();
    assert_eq!(r.loop_state, LoopState::Stopped(StopReason::DriveFault));
    assert_eq!(r.drives[2].state, State::Fault);
    assert!(
        r.drives
            .iter()
            .filter(|d| d.node != 3)
            .all(|d| d.state == State::QuickStopActive),
        "{:?}",
        r.drives
    );
    // An unfaulted run is where the profile puts it, not frozen.
    let mut ok = SimPlatform::new(&self::cfg(), &self::drives(), START).unwrap();
    assert!(position_error(&ok.pose_at(START + 5_900 * MS), &frozen) > 1e-3);
}

#[test]
fn a_drive_faulted_through_the_test_hook_is_caught_by_its_statusword() {
    let cfg = cfg();
    let mut p = SimPlatform::new(&cfg, &drives(), START).unwrap();
    p.advance(START + 1_000 * MS);
    // The EMCY goes nowhere: the monitor must notice the Fault state in the next TPDO.
    let mut lost = Vec::new();
    p.network_mut().drive_mut(4).unwrap().inject(
        InjectedFault::Emcy(0x5530),
        START + 1_000 * MS,
        &mut lost,
    );
    assert_eq!(lost.len(), 1);
    let at = first_fault_ms(&mut p, 1_100).unwrap();
    let every = u64::from(cfg.can.canopen_csp.tpdo_every_n_sync);
    assert!((1_001..=1_000 + every).contains(&at), "{at}");
    let r = p.report();
    assert_eq!(r.fault, Some(FaultKind::DriveFault));
    assert_eq!(r.faults[0].node, Some(4));
    assert!(r.faults[0].line.contains("node 4"), "{}", r.faults[0].line);
}

#[test]
fn a_silent_drive_is_caught_by_the_heartbeat_consumer() {
    let cfg = cfg();
    let drives = injecting(vec![inject(Some(5), 1.0, SimFault::HeartbeatStop, None)]);
    let timeout_ms = u64::from(cfg.can.canopen_csp.consumer_heartbeat_ms);
    let producer_ms = u64::from(cfg.can.canopen_csp.producer_heartbeat_ms);
    let mut p = SimPlatform::new(&cfg, &drives, START).unwrap();
    let at = first_fault_ms(&mut p, 1_000 + timeout_ms + 100).unwrap();
    assert!(
        (1_000 + timeout_ms - producer_ms..=1_000 + timeout_ms + 1).contains(&at),
        "{at}"
    );
    let r = p.report();
    assert_eq!(r.fault, Some(FaultKind::HeartbeatLost));
    assert_eq!(r.faults[0].node, Some(5));
    assert_eq!(r.faults[0].code, Some(0x8130));
}

#[test]
fn a_stalled_bus_fills_the_queue_and_faults_the_transmit_path() {
    let cfg = cfg();
    let drives = injecting(vec![SimInjection {
        for_s: Some(0.5),
        ..inject(None, 1.0, SimFault::BusStall, None)
    }]);
    let mut p = SimPlatform::new(&cfg, &drives, START).unwrap();
    let at = first_fault_ms(&mut p, 1_500).unwrap();
    // 1024 queued frames at 7 to 8 per cycle, then max_tx_fail_cycles refusals
    assert!((1_100..1_200).contains(&at), "{at}");
    let r = p.report();
    assert_eq!(r.fault, Some(FaultKind::TxFailed));
    assert!(r.frames_refused > 0);
    assert!(
        r.faults[0].line.contains("transmit queue full"),
        "{:?}",
        r.faults
    );
}

#[test]
fn configs_it_cannot_simulate_are_refused_with_their_key() {
    let mut raw = cfg();
    raw.can.profile = ProfileKind::Raw;
    let e = SimPlatform::new(&raw, &drives(), START).err().unwrap();
    assert!(e.to_string().starts_with("can.profile:"), "{e}");
    let bad = injecting(vec![inject(Some(9), 1.0, SimFault::Stall, None)]);
    let e = SimPlatform::new(&cfg(), &bad, START).err().unwrap();
    assert!(e.to_string().starts_with("drives.inject[0].node:"), "{e}");
    let mut huge = cfg();
    huge.can.canopen_csp.offset_counts = [i32::MIN; 6];
    let e = SimPlatform::new(&huge, &drives(), START).err().unwrap();
    assert!(
        e.to_string()
            .starts_with("can.canopen_csp.offset_counts[0]:"),
        "{e}"
    );
    huge.can.canopen_csp.offset_counts = [0; 6];
    huge.can.canopen_csp.counts_per_unit = [1e15; 6];
    let e = SimPlatform::new(&huge, &drives(), START).err().unwrap();
    assert!(
        e.to_string()
            .starts_with("can.canopen_csp.counts_per_unit[0]:"),
        "{e}"
    );
}

/// A speed figure, not a check: 60 s of the default profile with a camera-rate query.
#[test]
fn simulating_60_s_costs() {
    let cfg = cfg();
    let t0 = std::time::Instant::now();
    let mut p = SimPlatform::new(&cfg, &drives(), START).unwrap();
    let boot = t0.elapsed();
    let t1 = std::time::Instant::now();
    let mut sum = 0.0;
    for k in 0..=900u64 {
        sum += p.pose_at(START + k * 66_666_667).x;
    }
    let wall = t1.elapsed().as_secs_f64();
    let r = p.report();
    println!(
        "sim platform: boot {boot:?}; 60 s simulated ({} cycles, {} FK) in {:.1} ms: \
         {:.0} cycles/s, {:.2} µs per cycle, {:.1} ms per simulated second, {:.0}x real time \
         (checksum {sum:.3})",
        r.cycles,
        r.fk_evaluations,
        wall * 1e3,
        r.cycles as f64 / wall,
        wall * 1e6 / r.cycles as f64,
        wall * 1e3 / 60.0,
        60.0 / wall
    );
    assert!(r.faults.is_empty());
}
