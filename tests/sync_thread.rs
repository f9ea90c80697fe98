//! The release thread's shell on simulated time driving a cutting trial, and the scheduler
//! on a real `Estimate` from the phase estimator.

mod sync_common;

use intersync::estimator::{Estimator, EstimatorConfig, LockState};
use intersync::rt::clock::{Clock, SimClock};
use intersync::sync::{
    ArmCommand, ArmPort, ArmSendError, Completion, Decision, LatencyConfig, MeasuredPose, Mode,
    MotionForecast, ReleaseInputs, ReleaseLoop, Scheduler, SineForecast, Step, SyncConfig,
    SyncEvent,
};
use intersync::tasks::{CuttingConfig, cutting_steps};
use ringbuf::HeapRb;
use ringbuf::traits::{Consumer, Producer, Split};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use sync_common::noisy_marker;

const MS: u64 = 1_000_000;

#[derive(Default)]
struct RecordingArm {
    sent: Vec<(ArmCommand, u64)>,
    clock: Arc<SimClock>,
    refuse_next: bool,
}

impl ArmPort for RecordingArm {
    fn send(&mut self, cmd: &ArmCommand) -> Result<(), ArmSendError> {
        if self.refuse_next {
            self.refuse_next = false;
            return Err(ArmSendError::WouldBlock);
        }
        self.sent.push((*cmd, self.clock.now_ns()));
        Ok(())
    }
}

#[test]
fn the_shell_runs_a_cutting_trial_releasing_on_time_and_cutting_inside_windows() {
    let clock = Arc::new(SimClock::starting_at(0));
    // The jaw here takes 100 ms: so does its prior.
    let cfg = SyncConfig {
        latency: LatencyConfig {
            initial_jaw_s: 0.1,
            ..LatencyConfig::default()
        },
        ..SyncConfig::default()
    };
    let cut = CuttingConfig {
        length_m: 0.01,
        ..CuttingConfig::default()
    };
    let steps = cutting_steps(&cut);
    // 0.25 Hz, 10 mm, δ = 2 mm: windows of ±410 ms around each extremum.
    let motion = SineForecast::new(0, 0, 0.01, 0.25, 0.0, 0, 0.002, 8);
    let (mut f_tx, f_rx) = HeapRb::<SineForecast>::new(4).split();
    let (mut c_tx, c_rx) = HeapRb::<Completion>::new(16).split();
    let (mut s_tx, s_rx) = HeapRb::<Step>::new(64).split();
    let (e_tx, mut e_rx) = HeapRb::<SyncEvent>::new(4096).split();
    for s in &steps {
        s_tx.try_push(*s).unwrap();
    }
    f_tx.try_push(motion).unwrap();
    let inputs = ReleaseInputs {
        forecasts: f_rx,
        completions: c_rx,
        steps: s_rx,
        measured: HeapRb::<MeasuredPose>::new(1).split().1,
        arm_ready: Arc::new(AtomicBool::new(true)),
        stop: Arc::new(AtomicBool::new(false)),
    };
    let arm = RecordingArm {
        clock: Arc::clone(&clock),
        refuse_next: true,
        ..RecordingArm::default()
    };
    let sched = Scheduler::new(&cfg, cut.start_m, cut.centre()).unwrap();
    let mut lp = ReleaseLoop::new(sched, inputs, arm, e_tx, cfg.poll_period_s);
    let mut seen = 0;
    let mut pending: Option<Completion> = None;
    let mut events = Vec::new();
    let mut last_forecast = 0;
    while lp.scheduler().counters().steps_done < steps.len() as u64 && clock.now_ns() < 120_000 * MS
    {
        lp.cycle(clock.as_ref());
        let now = clock.now_ns();
        // The "estimator" republishes every 100 ms.
        if now >= last_forecast + 100 * MS {
            last_forecast = now;
            let _ = f_tx.try_push(motion.remade_at(now));
        }
        for &(cmd, t) in &lp.port().sent[seen..] {
            let dur = match cmd {
                ArmCommand::MoveCp { .. } => 400 * MS,
                ArmCommand::Jaw { .. } => 100 * MS,
                _ => continue,
            };
            pending = cmd.id().map(|id| Completion {
                id,
                sent_ns: t,
                done_ns: t + dur,
            });
        }
        seen = lp.port().sent.len();
        if let Some(c) = pending
            && now >= c.done_ns
        {
            c_tx.try_push(c).unwrap();
            pending = None;
        }
        while let Some(e) = e_rx.try_pop() {
            events.push(e);
        }
    }
    let c = *lp.scheduler().counters();
    assert_eq!(c.steps_done, steps.len() as u64, "{c:?}");
    assert_eq!(c.releases, 5);
    assert_eq!(c.actions, 4);
    assert_eq!(c.send_failures, 1);
    // On simulated time every timed release leaves exactly when scheduled.
    let l = lp.lateness();
    assert!(l.count >= 5);
    assert_eq!((l.p50_ns, l.p99_ns, l.max_ns), (0, 0, 0));
    // Each cut (jaw close of a tissue step) is sent and done inside its extremum's window.
    let mut cuts = 0;
    for e in &events {
        if let SyncEvent::Sent {
            cmd: ArmCommand::Jaw { angle_rad, .. },
            sent_ns,
            extremum_ns: Some(s),
            ..
        } = *e
        {
            assert_eq!(angle_rad, cut.jaw_closed_rad);
            let x = motion
                .remade_at(s - 1_000 * MS)
                .extrema()
                .iter()
                .find(|x| x.t_ns == s)
                .copied()
                .unwrap();
            assert!(sent_ns >= x.window_ns[0] && sent_ns + 100 * MS <= x.window_ns[1]);
            cuts += 1;
        }
    }
    assert_eq!(cuts, 4);
    // After the first move the latency model learns 400 ms; cuts close on their extremum.
    for e in &events {
        if let SyncEvent::Sent {
            cmd: ArmCommand::MoveCp { .. },
            sent_ns,
            due_ns,
            extremum_ns: Some(s),
            ..
        } = *e
        {
            assert_eq!(sent_ns, due_ns);
            // The move's L̂ (the 500 ms prior, then 400 ms) plus, for a cut, the jaw's (the
            // 200 ms prior, then 100 ms): the jaw closes at the extremum.
            let lead = s - due_ns;
            let fits = [500, 400].iter().any(|m| {
                [0, 200, 100]
                    .iter()
                    .any(|j| lead.abs_diff((m + j) * MS) <= 3 * MS)
            });
            assert!(fits, "{lead}");
        }
    }
}

#[test]
fn intermittent_plans_on_a_real_estimate() {
    let mut est = Estimator::new(EstimatorConfig::default()).unwrap();
    let w = std::f64::consts::TAU * 0.25;
    let truth = |t: f64| 0.01 * (w * t).sin();
    let dt = 1e9 / 15.0;
    let mut t_ns = 0;
    for i in 0..(40 * 15) {
        t_ns = 1_000 * MS + (i as f64 * dt) as u64;
        let t = t_ns as f64 * 1e-9;
        est.push(&noisy_marker(i, t_ns, truth(t))).unwrap();
    }
    let e = *est.refit_now(t_ns);
    assert_eq!(e.state, LockState::Locked);
    assert_eq!(e.dominant_axis, 0);
    let d = e.displacement(t_ns + 300 * MS).unwrap();
    let want = truth((t_ns + 300 * MS) as f64 * 1e-9);
    assert!((d[0] - want).abs() < 1e-3, "{d:?} vs {want}");
    let mut s = Scheduler::new(
        &SyncConfig {
            mode: Mode::Intermittent,
            // The marker rests 0.1 m below home: a correction beyond the default bound.
            max_correction_m: 0.15,
            ..SyncConfig::default()
        },
        [0.0, 0.0, -0.1],
        [0.0, 0.0, -0.1],
    )
    .unwrap();
    let step = Step::Tissue {
        target: [0.0, 0.0, -0.1],
        jaw_rad: None,
    };
    s.load(step, t_ns).unwrap();
    let first = MotionForecast::extrema(&e)
        .iter()
        .find(|x| x.t_ns >= t_ns + 500 * MS)
        .copied()
        .unwrap();
    let mut ev = Vec::new();
    let d = s.poll(t_ns, Some(&e), true, &mut |x| ev.push(x));
    let release = match d {
        Decision::WaitUntil(r) => r,
        d => panic!("{d:?}"),
    };
    assert_eq!(release + 500 * MS, first.t_ns);
    match s.poll(release, Some(&e), true, &mut |x| ev.push(x)) {
        Decision::Send {
            cmd: ArmCommand::MoveCp { goal, .. },
            ..
        } => {
            // The goal follows the tissue to its extremum (±10 mm on x).
            assert!((goal[0].abs() - 0.01).abs() < 1e-3, "{goal:?}");
        }
        d => panic!("{d:?}"),
    }
}
