//! Client ↔ simulated arm sessions over loopback UDP: completions at busy → idle including
//! the command latency, jaw moves, hold, injected faults as typed errors, timeouts when the
//! arm goes silent, and the 1 KiB datagram limit on everything the arm sends.

use intersync::dvrk::codec::decode_reports;
use intersync::dvrk::{
    self, ArmError, ArmPose, CommandKind, CompletionEvent, DvrkConfig, DvrkLink, LatencyConfig,
    SimArmConfig, SimFault, move_duration_s,
};
use intersync::rt::clock::{Clock, MonotonicClock};
use std::net::UdpSocket;
use std::time::Duration;

const MS: u64 = 1_000_000;

fn now() -> u64 {
    MonotonicClock.now_ns()
}

/// The link on loopback, and the simulated arm behind it.
struct Config {
    dvrk: DvrkConfig,
    arm: SimArmConfig,
}

fn config(latency_s: f64) -> Config {
    Config {
        dvrk: DvrkConfig {
            listen: "127.0.0.1:0".into(),
            streamer: "127.0.0.1:0".into(),
            command_timeout_s: 5.0,
            ..DvrkConfig::default()
        },
        arm: SimArmConfig {
            latency: LatencyConfig::Fixed { latency_s },
            jaw_latency: LatencyConfig::Fixed { latency_s },
            jaw_max_velocity_rad_per_s: 2.0,
            jaw_max_acceleration_rad_per_s2: 10.0,
            ..SimArmConfig::default()
        },
    }
}

fn start(cfg: &Config) -> DvrkLink {
    let link = dvrk::start(&cfg.dvrk, &cfg.arm, now).expect("link starts");
    link.client
        .wait_ready(2_000 * MS, now)
        .expect("simulated arm ready");
    link
}

fn next_event(link: &mut DvrkLink, timeout_ns: u64) -> CompletionEvent {
    let deadline = now() + timeout_ns;
    loop {
        if let Some(ev) = link.client.try_completion() {
            return ev;
        }
        assert!(now() < deadline, "no completion within {timeout_ns} ns");
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn wait_until(what: &str, timeout_ns: u64, mut cond: impl FnMut() -> bool) {
    let deadline = now() + timeout_ns;
    while !cond() {
        assert!(now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn offset(f: &ArmPose, dx: f64) -> ArmPose {
    let mut g = *f;
    g.translation[0] += dx;
    g
}

#[test]
fn move_cp_completes_at_busy_to_idle_after_latency_and_profile() {
    let cfg = config(0.2);
    let mut link = start(&cfg);
    let start_pose = link.client.state().pose;
    let goal = offset(&start_pose, 0.01);
    let limits = intersync::dvrk::JointLimits::from_config(&cfg.arm);
    let duration_s = move_duration_s(&start_pose, &goal, &limits).expect("in reach");
    let expected_ns = 200 * MS + (duration_s * 1e9) as u64;

    let sent_at = now();
    let id = link.client.move_cp(&goal, sent_at).expect("sent");
    let done = next_event(&mut link, 3_000 * MS).expect("completes");
    assert_eq!((done.command_id, done.kind), (id, CommandKind::MoveCp));
    assert_eq!(done.sent_ns, sent_at);
    assert!(
        done.duration_ns() + 1_000 >= expected_ns,
        "completed in {} ns, before latency + profile {expected_ns} ns",
        done.duration_ns()
    );
    assert!(
        done.duration_ns() < expected_ns + 250 * MS,
        "completed {} ns after it should",
        done.duration_ns() - expected_ns
    );
    // The pose that preceded the idle report is the goal.
    let s = link.client.state();
    assert!(!s.operating.is_busy);
    assert!((s.pose.translation[0] - goal.translation[0]).abs() < 1e-9);
    let counters = link.stop().unwrap();
    assert_eq!((counters.completed, counters.failed), (1, 0));
    assert_eq!(counters.dropped(), 0);
}

#[test]
fn jaw_move_completes_and_the_jaw_reaches_its_goal() {
    let mut link = start(&config(0.05));
    let id = link.client.jaw_move_jp(0.8, now()).unwrap();
    let done = next_event(&mut link, 3_000 * MS).unwrap();
    assert_eq!((done.command_id, done.kind), (id, CommandKind::JawMoveJp));
    // Trapezoid over 0.8 rad at 2 rad/s, 10 rad/s²: 0.6 s, plus 50 ms latency.
    assert!(
        done.duration_ns() >= 650 * MS - 1_000,
        "{}",
        done.duration_ns()
    );
    // A caller-chosen id (the scheduler's) is carried through.
    let id = link
        .client
        .send_as(&intersync::dvrk::Command::JawMoveJp(0.8), 7_000, now())
        .unwrap();
    let again = next_event(&mut link, 3_000 * MS).unwrap();
    assert_eq!(again.command_id, id);
    assert_eq!(id, 7_000);
    let reader = link.client.state_reader();
    wait_until("a jaw report after the move", 500 * MS, || {
        reader.read().is_some_and(|s| s.jaw_ns > done.done_ns)
    });
    assert!((link.client.state().jaw_rad - 0.8).abs() < 1e-9);
}

#[test]
fn hold_stops_a_move_short_and_completes() {
    let mut link = start(&config(0.0));
    let goal = offset(&link.client.state().pose, 0.1);
    link.client.move_cp(&goal, now()).unwrap();
    let reader = link.client.state_reader();
    wait_until("the move to start", 1_000 * MS, || {
        reader.read().is_some_and(|s| s.operating.is_busy)
    });
    std::thread::sleep(Duration::from_millis(200));
    let hold_id = link.client.hold(now()).unwrap();
    let done = next_event(&mut link, 1_000 * MS).unwrap();
    assert_eq!((done.command_id, done.kind), (hold_id, CommandKind::Hold));
    std::thread::sleep(Duration::from_millis(50));
    let x = link.client.state().pose.translation[0];
    assert!(x < goal.translation[0] - 0.05, "stopped at {x}");
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(link.client.state().pose.translation[0], x, "holds");
    assert_eq!(
        link.client.counters().superseded,
        1,
        "the move was replaced"
    );
    assert!(
        link.client.try_completion().is_none(),
        "no completion for the move"
    );
}

#[test]
fn injected_faults_fail_the_move_and_refuse_the_next() {
    let mut link = start(&config(0.3));
    let goal = offset(&link.client.state().pose, 0.01);
    let id = link.client.move_cp(&goal, now()).unwrap();
    link.sim.as_ref().unwrap().inject(SimFault::Fault);
    let failure = next_event(&mut link, 1_000 * MS).unwrap_err();
    assert_eq!((failure.command_id, failure.cause), (id, ArmError::Fault));
    assert!(failure.to_string().contains("FAULT"), "{failure}");
    assert_eq!(link.client.health(now()), Err(ArmError::Fault));
    assert_eq!(link.client.move_cp(&goal, now()), Err(ArmError::Fault));
    assert!(link.client.hold(now()).is_ok(), "hold is always attempted");
    assert_eq!(link.client.send_counters().refused, 1);

    let sim = link.sim.as_ref().unwrap();
    sim.inject(SimFault::None);
    link.client.wait_ready(1_000 * MS, now).expect("recovered");
    sim.inject(SimFault::Unhome);
    wait_until("unhomed", 1_000 * MS, || {
        link.client.health(now()) == Err(ArmError::NotHomed)
    });
    assert_eq!(link.client.jaw_move_jp(0.1, now()), Err(ArmError::NotHomed));
    sim.inject(SimFault::Disable);
    wait_until("disabled", 1_000 * MS, || {
        matches!(link.client.health(now()), Err(ArmError::NotEnabled { .. }))
    });
    // Flush the hold's completion, then nothing else.
    while link.client.try_completion().is_some() {}
    let counters = link.sim.take().unwrap().stop().unwrap();
    assert_eq!(counters.malformed, 0);
}

#[test]
fn a_silent_arm_times_the_command_out_and_the_link_reports_it() {
    let mut cfg = config(0.3);
    cfg.dvrk.command_timeout_s = 0.5;
    cfg.dvrk.link_timeout_s = 0.2;
    let mut link = start(&cfg);
    let goal = offset(&link.client.state().pose, 0.05);
    let sent = now();
    let id = link.client.move_cp(&goal, sent).unwrap();
    link.sim.as_ref().unwrap().inject(SimFault::Silence);
    let failure = next_event(&mut link, 2_000 * MS).unwrap_err();
    assert_eq!(failure.command_id, id);
    assert!(
        matches!(
            failure.cause,
            ArmError::CommandTimeout { limit_ms: 500, .. }
        ),
        "{failure}"
    );
    assert!(failure.at_ns - sent >= 500 * MS);
    wait_until("link timeout", 1_000 * MS, || {
        matches!(link.client.health(now()), Err(ArmError::LinkTimeout { .. }))
    });
    let e = link.client.move_cp(&goal, now()).unwrap_err();
    assert!(
        e.to_string().contains("no datagram from the streamer"),
        "{e}"
    );
    assert!(link.sim.as_ref().unwrap().counters().ignored_silent == 0);
}

#[test]
fn everything_the_simulated_arm_sends_is_one_report_under_1_kib() {
    // Listen as the client would, without a client, to see the raw datagrams.
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let cfg = SimArmConfig {
        latency: LatencyConfig::Fixed { latency_s: 0.0 },
        ..SimArmConfig::default()
    };
    let arm = "A".repeat(intersync::dvrk::codec::MAX_ARM_NAME);
    let sim = dvrk::sim::spawn(
        &cfg,
        &arm,
        "127.0.0.1:0".parse().unwrap(),
        rx.local_addr().unwrap(),
        now,
    )
    .unwrap();
    let mut buf = [0u8; 2048];
    let mut per_kind = [0u32; 3];
    let deadline = now() + 5_000 * MS;
    while per_kind.iter().any(|n| *n < 30) {
        assert!(now() < deadline, "reports so far {per_kind:?}");
        let Ok((n, src)) = rx.recv_from(&mut buf) else {
            continue;
        };
        assert_eq!(src, sim.local_addr(), "sent from the streamer socket");
        assert_ne!(src.port(), 0);
        assert!(n < 1024, "{n} bytes");
        let r = decode_reports(&buf[..n]).expect("well-formed report");
        let kinds = [
            r.measured_cp.is_some(),
            r.operating_state.is_some(),
            r.jaw_position_rad.is_some(),
        ];
        assert_eq!(
            kinds.iter().filter(|k| **k).count(),
            1,
            "one report per datagram"
        );
        for (count, present) in per_kind.iter_mut().zip(kinds) {
            *count += u32::from(present);
        }
    }
    let c = sim.stop().unwrap();
    assert_eq!(c.send_errors, 0);
}

#[test]
fn reports_from_another_port_are_dropped_and_never_redirect_commands() {
    let cfg = config(0.0);
    let mut link = start(&cfg);
    let streamer = link.sim.as_ref().unwrap().local_addr();
    assert_eq!(
        link.client.peer(),
        Some(streamer),
        "pinned at first contact"
    );
    let forger = UdpSocket::bind("127.0.0.1:0").unwrap();
    let to = link.client.local_addr();
    let forged = [
        &br#"{"jaw/measured_js":{"Name":["jaw"],"Position":[0.3],"Velocity":null,"Effort":null}}"#[..],
        br#"{"operating_state":{"State":"ENABLED","IsHomed":true,"IsBusy":false}}"#,
        br#"{"measured_cp":{"Position":{"Rotation":[[1,0,0],[0,1,0],[0,0,1]],"Translation":[0.3,-0.4,0.5]}}}"#,
        b"not json",
    ];
    for d in forged {
        forger.send_to(d, to).unwrap();
    }
    wait_until("forgeries counted", 1_000 * MS, || {
        link.client.counters().wrong_port == 4
    });
    assert_eq!(link.client.peer(), Some(streamer), "the pin did not move");
    let goal = offset(&link.client.state().pose, 0.01);
    let id = link.client.move_cp(&goal, now()).unwrap();
    let done = next_event(&mut link, 3_000 * MS).unwrap();
    assert_eq!(
        done.command_id, id,
        "the move went to the arm and completed"
    );
    assert_eq!(link.client.state().fault, None);
    assert_eq!(link.client.counters().not_json, 0, "never decoded");
}

#[test]
fn one_socket_keeps_the_telemetry_flowing_after_commands() {
    // The simulated streamer, like osaSocket, sends to whoever sent it a datagram last: with
    // commands sent from a second socket the reports would go there and the client would
    // hear nothing after its first command.
    let cfg = config(0.0);
    let mut link = start(&cfg);
    for i in 0..3 {
        let goal = offset(&link.client.state().pose, 0.005);
        link.client.move_cp(&goal, now()).unwrap();
        next_event(&mut link, 3_000 * MS).expect("completes");
        let v = link.client.state_reader().version();
        let reader = link.client.state_reader();
        wait_until("reports after the command", 500 * MS, || {
            reader.version() > v + 5
        });
        assert_eq!(link.client.health(now()), Ok(()), "move {i}");
    }
    let sim = link.sim.take().unwrap();
    let c = sim.stop().unwrap();
    assert_eq!(c.redirected, 0, "commands came from where the reports go");
    assert!(c.executed >= 3);
}
