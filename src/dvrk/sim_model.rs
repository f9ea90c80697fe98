//! The simulated arm's motion model: a pure, time-parameterised core that the UDP shell
//! ([`super::sim`]) and a simulator on simulated time drive alike.
//!
//! Owns the arm's behaviour, not its transport: `move_cp` and `jaw/move_jp` start after a
//! seeded random command latency and follow a trapezoidal velocity profile under velocity and
//! acceleration limits (Cartesian: translation along the straight line, rotation about the
//! fixed axis of R₀ᵀR₁, one normalised profile so both end together and neither exceeds its
//! limits); `servo_cp` takes effect after its own seeded latency (in the order sent) and is
//! then tracked with a first-order lag; `hold` stops where the arm is. IsBusy rises when a move starts and falls when it ends (or is stopped). Faults are
//! injected by value or scheduled at a time.
//!
//! Life of a model: [`SimArmModel::advance`] to the current time, repeatedly, until it
//! returns `None` (each call stops at one transition, returned so the caller can report
//! it), then [`SimArmModel::command`] any command received at that time. No I/O, no clock.

use super::config::{LatencyConfig, SimArmConfig, SimFault};
use super::message::{ArmMode, Command, Frame, OperatingState};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;

const NS_PER_S: f64 = 1e9;

fn s_to_ns(s: f64) -> u64 {
    (s * NS_PER_S).round().clamp(0.0, u64::MAX as f64) as u64
}

/// A trapezoidal velocity profile over a distance of 1 (callers scale it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    accel: f64,
    v_peak: f64,
    t_acc_s: f64,
    duration_s: f64,
}

impl Trapezoid {
    /// The fastest profile over distance 1 with speed ≤ `v_max` and |acceleration| ≤
    /// `a_max` (both > 0). Triangular when `v_max` cannot be reached.
    pub fn unit(v_max: f64, a_max: f64) -> Trapezoid {
        if v_max * v_max / a_max >= 1.0 {
            let t_acc_s = (1.0 / a_max).sqrt();
            Trapezoid {
                accel: a_max,
                v_peak: a_max * t_acc_s,
                t_acc_s,
                duration_s: 2.0 * t_acc_s,
            }
        } else {
            Trapezoid {
                accel: a_max,
                v_peak: v_max,
                t_acc_s: v_max / a_max,
                duration_s: 1.0 / v_max + v_max / a_max,
            }
        }
    }

    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Fraction of the distance covered at `t_s` after the start (0 before, 1 after).
    pub fn position(&self, t_s: f64) -> f64 {
        let (a, ta, tt) = (self.accel, self.t_acc_s, self.duration_s);
        if t_s <= 0.0 {
            0.0
        } else if t_s < ta {
            0.5 * a * t_s * t_s
        } else if t_s < tt - ta {
            0.5 * a * ta * ta + self.v_peak * (t_s - ta)
        } else if t_s < tt {
            1.0 - 0.5 * a * (tt - t_s) * (tt - t_s)
        } else {
            1.0
        }
    }

    /// d(position)/dt at `t_s`.
    pub fn velocity(&self, t_s: f64) -> f64 {
        let (a, ta, tt) = (self.accel, self.t_acc_s, self.duration_s);
        if t_s <= 0.0 || t_s >= tt {
            0.0
        } else if t_s < ta {
            a * t_s
        } else if t_s < tt - ta {
            self.v_peak
        } else {
            a * (tt - t_s)
        }
    }
}

/// Cartesian limits of the simulated arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartesianLimits {
    pub velocity_m_per_s: f64,
    pub acceleration_m_per_s2: f64,
    pub angular_velocity_rad_per_s: f64,
    pub angular_acceleration_rad_per_s2: f64,
}

/// Rotation and translation as nalgebra values.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pose {
    p: Vector3<f64>,
    q: UnitQuaternion<f64>,
}

impl Pose {
    fn from_frame(f: &Frame) -> Pose {
        let r = &f.rotation;
        let m = Matrix3::new(
            r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
        );
        Pose {
            p: Vector3::from(f.translation),
            q: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m)),
        }
    }

    fn to_frame(self) -> Frame {
        let m = self.q.to_rotation_matrix();
        let m = m.matrix();
        Frame {
            rotation: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)])),
            translation: [self.p.x, self.p.y, self.p.z],
        }
    }

    /// Move a fraction `s` of the way to `to` (straight line, rotation about a fixed axis).
    fn toward(&self, to: &Pose, s: f64) -> Pose {
        let delta = to.q * self.q.inverse();
        let q = match delta.axis_angle() {
            Some((axis, angle)) => UnitQuaternion::from_axis_angle(&axis, angle * s) * self.q,
            None => self.q,
        };
        Pose {
            p: self.p + (to.p - self.p) * s,
            q,
        }
    }
}

/// A planned Cartesian move.
#[derive(Debug, Clone, Copy, PartialEq)]
struct CartesianMove {
    from: Pose,
    to: Pose,
    /// `None`: already there (zero duration).
    profile: Option<Trapezoid>,
}

impl CartesianMove {
    fn plan(from: Pose, to: Pose, lim: &CartesianLimits) -> CartesianMove {
        let d = (to.p - from.p).norm();
        let theta = from.q.angle_to(&to.q);
        // The normalised profile's limits are the tightest of the two axes that move.
        let (mut vn, mut an) = (f64::INFINITY, f64::INFINITY);
        for (dist, v, a) in [
            (d, lim.velocity_m_per_s, lim.acceleration_m_per_s2),
            (
                theta,
                lim.angular_velocity_rad_per_s,
                lim.angular_acceleration_rad_per_s2,
            ),
        ] {
            if dist > 1e-12 {
                vn = vn.min(v / dist);
                an = an.min(a / dist);
            }
        }
        let profile = vn.is_finite().then(|| Trapezoid::unit(vn, an));
        CartesianMove { from, to, profile }
    }

    fn duration_ns(&self) -> u64 {
        self.profile.map_or(0, |p| s_to_ns(p.duration_s()))
    }

    fn at(&self, t_s: f64) -> Pose {
        match self.profile {
            Some(p) => self.from.toward(&self.to, p.position(t_s)),
            None => self.to,
        }
    }
}

/// Duration in s of a `move_cp` from `from` to `to` under `limits` (excluding latency).
pub fn move_duration_s(from: &Frame, to: &Frame, limits: &CartesianLimits) -> f64 {
    CartesianMove::plan(Pose::from_frame(from), Pose::from_frame(to), limits)
        .profile
        .map_or(0.0, |p| p.duration_s())
}

/// Seeded draws of the command latency.
#[derive(Debug, Clone)]
pub struct LatencySampler {
    dist: LatencyConfig,
    rng: ChaCha8Rng,
}

impl LatencySampler {
    pub fn new(dist: LatencyConfig, seed: u64) -> LatencySampler {
        LatencySampler {
            dist,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The next latency in ns.
    pub fn sample_ns(&mut self) -> u64 {
        let s = match self.dist {
            LatencyConfig::Fixed { latency_s } => latency_s,
            LatencyConfig::Uniform { min_s, max_s } => {
                min_s + (max_s - min_s) * self.rng.random::<f64>()
            }
            LatencyConfig::Lognormal {
                median_s,
                sigma,
                max_s,
            } => {
                // Box–Muller: u1 in (0, 1] so the logarithm is finite.
                let u1 = 1.0 - self.rng.random::<f64>();
                let u2 = self.rng.random::<f64>();
                let z = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                (median_s * (sigma * z).exp()).min(max_s)
            }
        };
        s_to_ns(s)
    }
}

/// An operating-state change worth reporting at once (the streamer's `operating_state` event).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transition {
    pub at_ns: u64,
    pub state: OperatingState,
    /// The arm's error message that comes with this change, as the real arm raises it on its
    /// interface (e.g. an inverse-kinematics failure on `move_cp`); the streamer forwards it.
    pub error: Option<&'static str>,
}

/// Why a command was not executed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// The arm is not enabled and homed (motion commands only).
    NotReady,
    /// The arm is silenced: it ignores everything.
    Silent,
}

/// What the model counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ModelCounters {
    pub commands: u64,
    /// Motion commands refused because the arm was not enabled and homed.
    pub refused: u64,
    /// Commands ignored while silenced.
    pub ignored_silent: u64,
    /// Moves still waiting out their latency when a newer command replaced them.
    pub superseded: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Activity {
    Idle,
    Move {
        start_ns: u64,
        plan: CartesianMove,
    },
    Jaw {
        start_ns: u64,
        from: f64,
        to: f64,
        profile: Option<Trapezoid>,
    },
}

/// The simulated arm.
#[derive(Debug, Clone)]
pub struct SimArmModel {
    limits: CartesianLimits,
    jaw_velocity: f64,
    jaw_acceleration: f64,
    servo_tau_s: f64,
    latency: LatencySampler,
    jaw_latency: LatencySampler,
    servo_latency: LatencySampler,
    t_ns: u64,
    pose: Pose,
    jaw: f64,
    jaw_rate: f64,
    mode: ArmMode,
    homed: bool,
    answering: bool,
    busy: bool,
    queued: Option<(Command, u64)>,
    /// The latest `servo_cp` goal in effect, tracked with a first-order lag.
    servo_target: Option<Pose>,
    /// `servo_cp` goals received and still waiting out their latency, with their due times
    /// (non-decreasing: corrections take effect in the order sent).
    servo_pending: VecDeque<(Pose, u64)>,
    activity: Activity,
    scheduled_fault: Option<(SimFault, u64)>,
    counters: ModelCounters,
}

impl SimArmModel {
    /// An enabled, homed, idle arm at the configured initial pose at `t0_ns`. `cfg` must have
    /// passed [`SimArmConfig::validate`].
    pub fn new(cfg: &SimArmConfig, t0_ns: u64) -> SimArmModel {
        let scheduled_fault = (cfg.fault != SimFault::None)
            .then(|| (cfg.fault, t0_ns.saturating_add(s_to_ns(cfg.fault_after_s))));
        SimArmModel {
            limits: CartesianLimits {
                velocity_m_per_s: cfg.max_velocity_m_per_s,
                acceleration_m_per_s2: cfg.max_acceleration_m_per_s2,
                angular_velocity_rad_per_s: cfg.max_angular_velocity_rad_per_s,
                angular_acceleration_rad_per_s2: cfg.max_angular_acceleration_rad_per_s2,
            },
            jaw_velocity: cfg.jaw_max_velocity_rad_per_s,
            jaw_acceleration: cfg.jaw_max_acceleration_rad_per_s2,
            servo_tau_s: cfg.servo_time_constant_s,
            latency: LatencySampler::new(cfg.latency, cfg.seed),
            jaw_latency: LatencySampler::new(cfg.jaw_latency, cfg.seed.wrapping_add(1)),
            servo_latency: LatencySampler::new(cfg.servo_latency, cfg.seed.wrapping_add(2)),
            t_ns: t0_ns,
            pose: Pose::from_frame(&Frame::from_translation(cfg.initial_translation_m)),
            jaw: cfg.initial_jaw_rad,
            jaw_rate: 0.0,
            mode: ArmMode::Enabled,
            homed: true,
            answering: true,
            busy: false,
            queued: None,
            servo_target: None,
            servo_pending: VecDeque::new(),
            activity: Activity::Idle,
            scheduled_fault,
            counters: ModelCounters::default(),
        }
    }

    pub fn limits(&self) -> &CartesianLimits {
        &self.limits
    }

    pub fn now_ns(&self) -> u64 {
        self.t_ns
    }

    pub fn measured_cp(&self) -> Frame {
        self.pose.to_frame()
    }

    pub fn jaw_rad(&self) -> f64 {
        self.jaw
    }

    pub fn jaw_velocity_rad_per_s(&self) -> f64 {
        self.jaw_rate
    }

    pub fn operating_state(&self) -> OperatingState {
        OperatingState {
            mode: self.mode,
            is_homed: self.homed,
            is_busy: self.busy,
        }
    }

    /// False while silenced: the shell sends nothing.
    pub fn is_answering(&self) -> bool {
        self.answering
    }

    pub fn counters(&self) -> &ModelCounters {
        &self.counters
    }

    fn activity_end_ns(&self) -> Option<u64> {
        match self.activity {
            Activity::Move { start_ns, plan } => Some(start_ns.saturating_add(plan.duration_ns())),
            Activity::Jaw {
                start_ns, profile, ..
            } => Some(start_ns.saturating_add(profile.map_or(0, |p| s_to_ns(p.duration_s())))),
            Activity::Idle => None,
        }
    }

    /// When the next transition happens on its own (end of a move, start of a queued one,
    /// a scheduled fault), if any.
    pub fn next_transition_ns(&self) -> Option<u64> {
        [
            self.activity_end_ns(),
            self.queued.map(|(_, due)| due),
            self.scheduled_fault.map(|(_, at)| at),
        ]
        .into_iter()
        .flatten()
        .min()
    }

    /// Advance toward `t_ns`, stopping at the first transition on the way (returned; call
    /// again). `None`: the model is at `t_ns` (or later) with nothing left to report.
    pub fn advance(&mut self, t_ns: u64) -> Option<Transition> {
        let t_ns = t_ns.max(self.t_ns);
        match self.next_transition_ns() {
            Some(at) if at <= t_ns => {
                let at = at.max(self.t_ns);
                self.integrate_to(at);
                Some(self.fire(at))
            }
            _ => {
                self.integrate_to(t_ns);
                None
            }
        }
    }

    fn fire(&mut self, at: u64) -> Transition {
        if self.activity_end_ns() == Some(at) {
            self.finish_activity();
        } else if self.scheduled_fault.is_some_and(|(_, f_at)| f_at == at) {
            if let Some((fault, _)) = self.scheduled_fault.take() {
                self.apply_fault(fault);
            }
        } else if let Some((cmd, _)) = self.queued.take() {
            self.start(cmd, at);
        }
        Transition {
            at_ns: at,
            state: self.operating_state(),
            error: None,
        }
    }

    fn finish_activity(&mut self) {
        match self.activity {
            Activity::Move { plan, .. } => self.pose = plan.to,
            Activity::Jaw { to, .. } => {
                self.jaw = to;
                self.jaw_rate = 0.0;
            }
            Activity::Idle => {}
        }
        self.activity = Activity::Idle;
        self.busy = false;
    }

    fn start(&mut self, cmd: Command, at: u64) {
        match cmd {
            Command::MoveCp(goal) => {
                self.servo_target = None;
                let plan = CartesianMove::plan(self.pose, Pose::from_frame(&goal), &self.limits);
                self.activity = Activity::Move { start_ns: at, plan };
            }
            Command::JawMoveJp(to) => {
                let d = (to - self.jaw).abs();
                let profile = (d > 1e-12)
                    .then(|| Trapezoid::unit(self.jaw_velocity / d, self.jaw_acceleration / d));
                self.activity = Activity::Jaw {
                    start_ns: at,
                    from: self.jaw,
                    to,
                    profile,
                };
            }
            // Only moves are queued.
            Command::ServoCp(_) | Command::Hold => return,
        }
        self.busy = true;
    }

    /// Integrate to `t_ns`, putting each pending `servo_cp` goal into effect at its due time.
    fn integrate_to(&mut self, t_ns: u64) {
        while let Some(&(goal, due)) = self.servo_pending.front() {
            if due > t_ns {
                break;
            }
            self.integrate_segment(due);
            self.servo_target = Some(goal);
            self.servo_pending.pop_front();
        }
        self.integrate_segment(t_ns);
    }

    fn integrate_segment(&mut self, t_ns: u64) {
        if t_ns <= self.t_ns {
            return;
        }
        match self.activity {
            Activity::Move { start_ns, plan } => {
                self.pose = plan.at((t_ns.saturating_sub(start_ns)) as f64 / NS_PER_S);
            }
            Activity::Jaw {
                start_ns,
                from,
                to,
                profile,
            } => {
                let t = (t_ns.saturating_sub(start_ns)) as f64 / NS_PER_S;
                if let Some(p) = profile {
                    self.jaw = from + (to - from) * p.position(t);
                    self.jaw_rate = (to - from) * p.velocity(t);
                }
            }
            Activity::Idle => {}
        }
        // servo_cp tracks whenever no move_cp owns the Cartesian pose (also while the jaw moves).
        if let (Some(target), false) = (
            self.servo_target,
            matches!(self.activity, Activity::Move { .. }),
        ) {
            let dt = (t_ns - self.t_ns) as f64 / NS_PER_S;
            let s = 1.0 - (-dt / self.servo_tau_s).exp();
            self.pose = self.pose.toward(&target, s);
        }
        self.t_ns = t_ns;
    }

    /// Stop all motion where the arm is; the transition if it was busy.
    fn stop_motion(&mut self) -> bool {
        if self.queued.take().is_some() {
            self.counters.superseded += 1;
        }
        self.servo_target = None;
        self.servo_pending.clear();
        self.activity = Activity::Idle;
        self.jaw_rate = 0.0;
        std::mem::replace(&mut self.busy, false)
    }

    /// Execute a command received at `t_ns` (after [`SimArmModel::advance`] to `t_ns`
    /// returned `None`). `Ok(Some(_))`: the operating state changed at once.
    pub fn command(&mut self, cmd: Command, t_ns: u64) -> Result<Option<Transition>, Refusal> {
        self.integrate_to(t_ns);
        let t_ns = self.t_ns;
        self.counters.commands += 1;
        if !self.answering {
            self.counters.ignored_silent += 1;
            return Err(Refusal::Silent);
        }
        let ready = self.mode == ArmMode::Enabled && self.homed;
        if !ready && cmd != Command::Hold {
            self.counters.refused += 1;
            return Err(Refusal::NotReady);
        }
        let changed = match cmd {
            Command::MoveCp(_) | Command::JawMoveJp(_) => {
                if self.queued.is_some() {
                    self.counters.superseded += 1;
                }
                let delay = match cmd {
                    Command::JawMoveJp(_) => self.jaw_latency.sample_ns(),
                    _ => self.latency.sample_ns(),
                };
                let due = t_ns.saturating_add(delay);
                self.queued = Some((cmd, due));
                false
            }
            // A correction: in effect after its latency (never before an earlier one), then
            // tracked unless a move_cp owns the pose, and from the move's end if one does. It
            // never cancels a queued or running move or jaw, so their completions stand.
            Command::ServoCp(goal) => {
                let after = t_ns.saturating_add(self.servo_latency.sample_ns());
                let due = self
                    .servo_pending
                    .back()
                    .map_or(after, |&(_, d)| d.max(after));
                self.servo_pending.push_back((Pose::from_frame(&goal), due));
                false
            }
            Command::Hold => self.stop_motion(),
        };
        Ok(changed.then(|| Transition {
            at_ns: t_ns,
            state: self.operating_state(),
            error: None,
        }))
    }

    fn apply_fault(&mut self, fault: SimFault) {
        match fault {
            SimFault::None => {
                self.mode = ArmMode::Enabled;
                self.homed = true;
                self.answering = true;
            }
            SimFault::Fault => {
                self.stop_motion();
                self.mode = ArmMode::Fault;
            }
            SimFault::Unhome => {
                self.stop_motion();
                self.homed = false;
            }
            SimFault::Disable => {
                self.stop_motion();
                self.mode = ArmMode::Disabled;
            }
            SimFault::Silence => self.answering = false,
        }
    }

    /// Inject `fault` at `t_ns` (`SimFault::None` recovers: enabled, homed, answering).
    /// Returns the state to report.
    pub fn inject(&mut self, fault: SimFault, t_ns: u64) -> Transition {
        self.integrate_to(t_ns);
        self.apply_fault(fault);
        Transition {
            at_ns: self.t_ns,
            state: self.operating_state(),
            error: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn cfg(latency_s: f64) -> SimArmConfig {
        SimArmConfig {
            latency: LatencyConfig::Fixed { latency_s },
            servo_latency: LatencyConfig::Fixed { latency_s },
            ..SimArmConfig::default()
        }
    }

    fn drain(m: &mut SimArmModel, t: u64) -> Vec<Transition> {
        std::iter::from_fn(|| m.advance(t)).collect()
    }

    #[test]
    fn trapezoid_respects_limits_and_ends_at_one() {
        for (v, a) in [(0.5, 2.0), (10.0, 1.0)] {
            let p = Trapezoid::unit(v, a);
            let n = 10_000;
            let dt = p.duration_s() / n as f64;
            let mut prev = 0.0;
            for k in 0..=n {
                let t = k as f64 * dt;
                let s = p.position(t);
                assert!(s >= prev - 1e-12 && s <= 1.0 + 1e-12);
                assert!(p.velocity(t) <= v + 1e-9);
                prev = s;
            }
            assert!((p.position(p.duration_s()) - 1.0).abs() < 1e-12);
            assert!(p.velocity(0.5 * dt) <= a * dt);
        }
        // Trapezoidal case: 1/v + v/a.
        assert!((Trapezoid::unit(0.5, 2.0).duration_s() - 2.25).abs() < 1e-12);
        // Triangular case: 2·sqrt(1/a).
        assert!((Trapezoid::unit(10.0, 1.0).duration_s() - 2.0).abs() < 1e-12);
    }

    #[test]
    fn move_waits_its_latency_then_runs_its_profile_within_limits() {
        let mut m = SimArmModel::new(&cfg(0.2), 0);
        let start = m.measured_cp();
        let mut goal = start;
        goal.translation[0] += 0.02;
        let (s, c) = (0.5f64.sin(), 0.5f64.cos());
        goal.rotation = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
        let dur = move_duration_s(&start, &goal, m.limits());
        assert_eq!(m.command(Command::MoveCp(goal), 0), Ok(None));
        assert!(drain(&mut m, 199 * MS).is_empty());
        assert!(!m.operating_state().is_busy);
        let tr = drain(&mut m, 200 * MS);
        assert_eq!(tr.len(), 1);
        assert!(tr[0].state.is_busy);
        // Sample the motion: speed never above the limits.
        let lim = *m.limits();
        let mut prev = m.measured_cp();
        let step = MS;
        let end = 200 * MS + s_to_ns(dur);
        let mut t = 200 * MS;
        while t + step < end {
            t += step;
            assert!(drain(&mut m, t).is_empty());
            let now = m.measured_cp();
            let dp = (now.translation[0] - prev.translation[0]).abs() / 1e-3;
            assert!(dp <= lim.velocity_m_per_s * 1.001, "{dp}");
            prev = now;
        }
        let tr = drain(&mut m, end);
        assert_eq!(tr.len(), 1);
        assert_eq!(tr[0].at_ns, end);
        assert!(!tr[0].state.is_busy);
        let f = m.measured_cp();
        assert!((f.translation[0] - goal.translation[0]).abs() < 1e-12);
        assert!((f.rotation[1][0] - s).abs() < 1e-9);
    }

    #[test]
    fn hold_stops_short_and_servo_tracks_with_lag() {
        let mut m = SimArmModel::new(&cfg(0.0), 0);
        let mut goal = m.measured_cp();
        goal.translation[2] += 0.05;
        m.command(Command::MoveCp(goal), 0).unwrap();
        assert_eq!(drain(&mut m, 0).len(), 1);
        assert!(drain(&mut m, 300 * MS).is_empty());
        let tr = m.command(Command::Hold, 300 * MS).unwrap().unwrap();
        assert!(!tr.state.is_busy);
        let z = m.measured_cp().translation[2];
        assert!(drain(&mut m, 2_000 * MS).is_empty());
        assert_eq!(m.measured_cp().translation[2], z, "held");
        assert!(z < goal.translation[2]);

        let mut target = m.measured_cp();
        target.translation[1] = 0.01;
        assert_eq!(m.command(Command::ServoCp(target), 2_000 * MS), Ok(None));
        drain(&mut m, 2_020 * MS); // one time constant
        let y = m.measured_cp().translation[1];
        assert!((y - 0.01 * (1.0 - (-1.0f64).exp())).abs() < 1e-9, "{y}");
        assert!(!m.operating_state().is_busy);
    }

    #[test]
    fn servo_goals_take_effect_after_their_latency_in_the_order_sent() {
        let mut c = cfg(0.0);
        c.servo_latency = LatencyConfig::Uniform {
            min_s: 0.05,
            max_s: 0.6,
        };
        let mut m = SimArmModel::new(&c, 0);
        let y0 = m.measured_cp().translation[1];
        // Ten corrections 10 ms apart, each 1 mm further along y.
        for k in 1..=10u64 {
            let mut goal = m.measured_cp();
            goal.translation[1] = y0 + 0.001 * k as f64;
            drain(&mut m, 10 * k * MS);
            m.command(Command::ServoCp(goal), 10 * k * MS).unwrap();
        }
        assert!(drain(&mut m, 59 * MS).is_empty());
        assert_eq!(
            m.measured_cp().translation[1],
            y0,
            "nothing before the 50 ms minimum"
        );
        // Due times never decrease, so the arm never heads back to an older goal.
        let mut last = y0;
        let mut t = 60 * MS;
        while t < 1_500 * MS {
            drain(&mut m, t);
            let y = m.measured_cp().translation[1];
            assert!(y >= last - 1e-12, "went back at {t}: {y} < {last}");
            last = y;
            t += MS;
        }
        assert!(
            (last - (y0 + 0.01)).abs() < 1e-6,
            "settles on the last goal: {last}"
        );
        // A hold drops the corrections still in flight.
        let mut goal = m.measured_cp();
        goal.translation[1] = y0;
        m.command(Command::ServoCp(goal), 1_500 * MS).unwrap();
        m.command(Command::Hold, 1_500 * MS).unwrap();
        drain(&mut m, 3_000 * MS);
        assert!((m.measured_cp().translation[1] - (y0 + 0.01)).abs() < 1e-6);
    }

    #[test]
    fn faults_refuse_motion_and_recovery_restores_it() {
        let mut c = cfg(0.0);
        c.fault = SimFault::Fault;
        c.fault_after_s = 1.0;
        let mut m = SimArmModel::new(&c, 0);
        assert_eq!(m.next_transition_ns(), Some(1_000 * MS));
        let tr = drain(&mut m, 1_500 * MS);
        assert_eq!(tr.len(), 1);
        assert_eq!(tr[0].state.mode, ArmMode::Fault);
        let goal = m.measured_cp();
        assert_eq!(
            m.command(Command::MoveCp(goal), 1_500 * MS),
            Err(Refusal::NotReady)
        );
        assert!(m.command(Command::Hold, 1_500 * MS).is_ok());
        m.inject(SimFault::None, 1_600 * MS);
        assert!(m.command(Command::JawMoveJp(0.5), 1_600 * MS).is_ok());
        m.inject(SimFault::Silence, 1_600 * MS);
        assert_eq!(m.command(Command::Hold, 1_600 * MS), Err(Refusal::Silent));
        let n = m.counters();
        assert_eq!((n.refused, n.ignored_silent, n.commands), (1, 1, 4));
    }

    #[test]
    fn default_latency_spreads_over_the_papers_0_576_s() {
        let mut s = LatencySampler::new(SimArmConfig::default().latency, 1);
        let draws: Vec<f64> = (0..20_000).map(|_| s.sample_ns() as f64 / 1e9).collect();
        let lo = draws.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = draws.iter().cloned().fold(0.0, f64::max);
        assert!((hi - lo - 0.576).abs() < 0.002, "spread {}", hi - lo);
        let mut again = LatencySampler::new(SimArmConfig::default().latency, 1);
        assert_eq!(again.sample_ns(), s_to_ns(draws[0]), "seeded");
        let mut ln = LatencySampler::new(
            LatencyConfig::Lognormal {
                median_s: 0.3,
                sigma: 0.5,
                max_s: 1.0,
            },
            3,
        );
        let mut v: Vec<u64> = (0..10_001).map(|_| ln.sample_ns()).collect();
        v.sort_unstable();
        assert!((v[5_000] as f64 / 1e9 - 0.3).abs() < 0.02, "median");
        assert!(*v.last().unwrap() <= 1_000 * MS);
    }
}
