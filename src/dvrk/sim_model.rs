//! The simulated arm's motion model: a pure, time-parameterised core that the UDP shell
//! ([`super::sim`]) and a simulator on simulated time drive alike.
//!
//! Owns the arm's behaviour, not its transport. Modelled on the dVRK PSM
//! (sawIntuitiveResearchKit `mtsIntuitiveResearchKitArm.cpp`, `mtsIntuitiveResearchKitPSM.cpp`):
//!
//! - Kinematics: the first three joints are yaw and pitch about the remote centre of motion
//!   (the base frame's origin) and the insertion along the shaft; the tip is
//!   `insertion · (sin y cos p, −sin p, −cos y cos p)`, so the tool points down −z at zero.
//!   The orientation is the wrist's, moved about a fixed axis as one more joint.
//! - `move_cp`: as the real arm plans it, inverse kinematics of the goal, then a joint-space
//!   trajectory from where the arm is, every joint under its own velocity and acceleration
//!   limits and all ending together (one normalised trapezoid, the time-synchronised plan of
//!   the arm's trajectory generator). An unreachable goal (outside the yaw/pitch/insertion
//!   limits) raises no busy at all: only busy = false and the arm's error text. An insertion
//!   below its lower limit is clamped to it, as the real inverse kinematics does (40 mm).
//! - `jaw/move_jp`: the jaw on the same kind of trajectory under the jaw's limits; busy at its
//!   start, idle at its end.
//! - `servo_cp`: the arm's position mode. Taking effect, it cancels any running trajectory
//!   (IsBusy clears, the arm stops where it was) and the arm tracks the set-point with a
//!   first-order lag (in joint space). An unreachable set-point is refused with the error.
//! - `hold`: stop where the arm is, dropping every command still waiting.
//!
//! Commands take effect after a seeded random latency, per kind, and always in the order they
//! were received (one command path: a later command never overtakes an earlier one). A
//! trajectory command that takes effect while another runs replaces it, from where the arm is
//! (counted as superseded). Faults are injected by value or scheduled at a time; so is a
//! change of the `servo_cp` path (`servo_change`: a new latency for set-points received
//! from then on, or an arm that takes set-points and no longer moves to them).
//!
//! Life of a model: [`SimArmModel::advance`] to the current time, repeatedly, until it
//! returns `None` (each call stops at one transition, returned so the caller can report
//! it), then [`SimArmModel::command`] any command received at that time. No I/O, no clock.

use super::config::{LatencyConfig, SimArmConfig, SimFault};
use super::message::{ArmMode, ArmPose, Command, OperatingState};
use crate::rt::clock::{ns_to_s, s_to_ns};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use std::collections::VecDeque;

/// The real arm's text when a Cartesian goal has no joint solution.
pub const IK_FAILURE: &str = "unable to solve inverse kinematics";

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

/// The PSM's joint limits as the model uses them: velocity and acceleration of yaw, pitch
/// (rad/s, rad/s²), insertion (m/s, m/s²) and the wrist's rotation (rad/s, rad/s²), and the
/// range of yaw and pitch (±, rad) and of the insertion (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub velocity: [f64; 4],
    pub acceleration: [f64; 4],
    pub yaw_rad: f64,
    pub pitch_rad: f64,
    pub insertion_m: [f64; 2],
}

impl JointLimits {
    /// The limits `cfg` configures.
    pub fn from_config(cfg: &SimArmConfig) -> JointLimits {
        JointLimits {
            velocity: [
                cfg.joint_max_velocity_rad_per_s,
                cfg.joint_max_velocity_rad_per_s,
                cfg.insertion_max_velocity_m_per_s,
                cfg.max_angular_velocity_rad_per_s,
            ],
            acceleration: [
                cfg.joint_max_acceleration_rad_per_s2,
                cfg.joint_max_acceleration_rad_per_s2,
                cfg.insertion_max_acceleration_m_per_s2,
                cfg.max_angular_acceleration_rad_per_s2,
            ],
            yaw_rad: cfg.yaw_limit_rad,
            pitch_rad: cfg.pitch_limit_rad,
            insertion_m: cfg.insertion_limit_m,
        }
    }
}

/// The tip for yaw, pitch and insertion `q` (base frame = remote centre of motion).
fn forward(q: &[f64; 3]) -> Vector3<f64> {
    let [y, p, d] = *q;
    Vector3::new(y.sin() * p.cos(), -p.sin(), -y.cos() * p.cos()) * d
}

/// Yaw, pitch and insertion that put the tip at `tip`; the insertion clamped up to its lower
/// limit, as the real arm does; `Err` outside the limits.
fn inverse(tip: &Vector3<f64>, lim: &JointLimits) -> Result<[f64; 3], &'static str> {
    let d = tip.norm();
    if !(d.is_finite() && d > 1e-9) || d > lim.insertion_m[1] {
        return Err(IK_FAILURE);
    }
    let pitch = (-tip.y / d).clamp(-1.0, 1.0).asin();
    let yaw = tip.x.atan2(-tip.z);
    if yaw.abs() > lim.yaw_rad || pitch.abs() > lim.pitch_rad {
        return Err(IK_FAILURE);
    }
    Ok([yaw, pitch, d.max(lim.insertion_m[0])])
}

/// The arm's configuration: the first three joints and the wrist's orientation.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Joints {
    q: [f64; 3],
    r: UnitQuaternion<f64>,
}

fn rotation_of(f: &ArmPose) -> UnitQuaternion<f64> {
    let r = &f.rotation;
    let m = Matrix3::new(
        r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
    );
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

impl Joints {
    /// The joint solution of `goal`.
    fn solve(goal: &ArmPose, lim: &JointLimits) -> Result<Joints, &'static str> {
        Ok(Joints {
            q: inverse(&Vector3::from(goal.translation), lim)?,
            r: rotation_of(goal),
        })
    }

    fn frame(&self) -> ArmPose {
        let m = self.r.to_rotation_matrix();
        let m = m.matrix();
        let p = forward(&self.q);
        ArmPose {
            rotation: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)])),
            translation: [p.x, p.y, p.z],
        }
    }

    /// A fraction `s` of the way to `to` in joint space (the wrist about a fixed axis).
    fn toward(&self, to: &Joints, s: f64) -> Joints {
        let delta = to.r * self.r.inverse();
        let r = match delta.axis_angle() {
            Some((axis, angle)) => UnitQuaternion::from_axis_angle(&axis, angle * s) * self.r,
            None => self.r,
        };
        Joints {
            q: std::array::from_fn(|i| self.q[i] + (to.q[i] - self.q[i]) * s),
            r,
        }
    }

    /// How far each joint moves to `to`: yaw, pitch, insertion, wrist angle.
    fn distances(&self, to: &Joints) -> [f64; 4] {
        [
            (to.q[0] - self.q[0]).abs(),
            (to.q[1] - self.q[1]).abs(),
            (to.q[2] - self.q[2]).abs(),
            self.r.angle_to(&to.r),
        ]
    }
}

/// A planned joint-space move.
#[derive(Debug, Clone, Copy, PartialEq)]
struct JointMove {
    from: Joints,
    to: Joints,
    /// `None`: already there (zero duration).
    profile: Option<Trapezoid>,
}

impl JointMove {
    /// Every joint under its limits, all ending together: one trapezoid over the normalised
    /// distance, its limits the tightest of the joints that move.
    fn plan(from: Joints, to: Joints, lim: &JointLimits) -> JointMove {
        let (mut vn, mut an) = (f64::INFINITY, f64::INFINITY);
        for (i, dist) in from.distances(&to).into_iter().enumerate() {
            if dist > 1e-12 {
                vn = vn.min(lim.velocity[i] / dist);
                an = an.min(lim.acceleration[i] / dist);
            }
        }
        let profile = vn.is_finite().then(|| Trapezoid::unit(vn, an));
        JointMove { from, to, profile }
    }

    fn duration_ns(&self) -> u64 {
        self.profile.map_or(0, |p| s_to_ns(p.duration_s()))
    }

    fn at(&self, t_s: f64) -> Joints {
        match self.profile {
            Some(p) => self.from.toward(&self.to, p.position(t_s)),
            None => self.to,
        }
    }
}

/// Duration in s of a `move_cp` from `from` to `to` under `limits` (excluding latency);
/// `Err` with the arm's text when either pose is out of reach.
pub fn move_duration_s(
    from: &ArmPose,
    to: &ArmPose,
    limits: &JointLimits,
) -> Result<f64, &'static str> {
    let plan = JointMove::plan(
        Joints::solve(from, limits)?,
        Joints::solve(to, limits)?,
        limits,
    );
    Ok(plan.profile.map_or(0.0, |p| p.duration_s()))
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
                let z: f64 = StandardNormal.sample(&mut self.rng);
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
    /// Trajectories replaced by a newer trajectory command, and trajectory commands still
    /// waiting when a `hold` or a fault dropped them.
    pub superseded: u64,
    /// Trajectories a `servo_cp` cancelled.
    pub cancelled: u64,
    /// `move_cp` and `servo_cp` goals out of reach (the arm's inverse-kinematics error).
    pub unreachable: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Activity {
    Idle,
    Move {
        start_ns: u64,
        plan: JointMove,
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
    limits: JointLimits,
    jaw_velocity: f64,
    jaw_acceleration: f64,
    servo_tau_s: f64,
    latency: LatencySampler,
    jaw_latency: LatencySampler,
    servo_latency: LatencySampler,
    /// The injected change of the `servo_cp` path: from when, its latency, whether the arm
    /// still follows.
    servo_change: Option<(u64, Option<LatencySampler>, bool)>,
    t_ns: u64,
    joints: Joints,
    jaw: f64,
    jaw_rate: f64,
    mode: ArmMode,
    homed: bool,
    answering: bool,
    busy: bool,
    /// Commands received and still waiting out their latency, with their due times
    /// (non-decreasing: commands take effect in the order received).
    pending: VecDeque<(Command, u64)>,
    /// The `servo_cp` set-point in effect (joint solution), tracked with a first-order lag.
    servo_target: Option<Joints>,
    activity: Activity,
    scheduled_fault: Option<(SimFault, u64)>,
    counters: ModelCounters,
}

impl SimArmModel {
    /// An enabled, homed, idle arm at the configured initial pose at `t0_ns`. `cfg` must have
    /// passed [`SimArmConfig::validate`] (which checks the initial pose is reachable).
    pub fn new(cfg: &SimArmConfig, t0_ns: u64) -> SimArmModel {
        let scheduled_fault = (cfg.fault != SimFault::None)
            .then(|| (cfg.fault, t0_ns.saturating_add(s_to_ns(cfg.fault_after_s))));
        let limits = JointLimits::from_config(cfg);
        let start = ArmPose::from_translation(cfg.initial_translation_m);
        // A validated configuration starts in reach; the fallback keeps the model total.
        let joints = Joints::solve(&start, &limits).unwrap_or(Joints {
            q: [0.0, 0.0, limits.insertion_m[0]],
            r: rotation_of(&start),
        });
        SimArmModel {
            limits,
            jaw_velocity: cfg.jaw_max_velocity_rad_per_s,
            jaw_acceleration: cfg.jaw_max_acceleration_rad_per_s2,
            servo_tau_s: cfg.servo_time_constant_s,
            latency: LatencySampler::new(cfg.latency, cfg.seed),
            jaw_latency: LatencySampler::new(cfg.jaw_latency, cfg.seed.wrapping_add(1)),
            servo_latency: LatencySampler::new(cfg.servo_latency, cfg.seed.wrapping_add(2)),
            servo_change: cfg.servo_change.map(|c| {
                (
                    t0_ns.saturating_add(s_to_ns(c.after_s)),
                    c.latency
                        .map(|l| LatencySampler::new(l, cfg.seed.wrapping_add(3))),
                    c.follows,
                )
            }),
            t_ns: t0_ns,
            joints,
            jaw: cfg.initial_jaw_rad,
            jaw_rate: 0.0,
            mode: ArmMode::Enabled,
            homed: true,
            answering: true,
            busy: false,
            pending: VecDeque::new(),
            servo_target: None,
            activity: Activity::Idle,
            scheduled_fault,
            counters: ModelCounters::default(),
        }
    }

    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    pub fn now_ns(&self) -> u64 {
        self.t_ns
    }

    pub fn measured_cp(&self) -> ArmPose {
        self.joints.frame()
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

    /// When the next event happens on its own (end of a trajectory, a command taking effect,
    /// a scheduled fault), if any. Not every event is a transition: a `servo_cp` that takes
    /// effect with nothing to cancel changes no state.
    pub fn next_transition_ns(&self) -> Option<u64> {
        [
            self.activity_end_ns(),
            self.pending.front().map(|&(_, due)| due),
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
        while let Some(at) = self.next_transition_ns().filter(|&at| at <= t_ns) {
            let at = at.max(self.t_ns);
            self.integrate_to(at);
            if let Some(tr) = self.fire(at) {
                return Some(tr);
            }
        }
        self.integrate_to(t_ns);
        None
    }

    fn transition(&self, error: Option<&'static str>) -> Transition {
        Transition {
            at_ns: self.t_ns,
            state: self.operating_state(),
            error,
        }
    }

    fn fire(&mut self, at: u64) -> Option<Transition> {
        if self.activity_end_ns() == Some(at) {
            self.finish_activity();
            Some(self.transition(None))
        } else if self.scheduled_fault.is_some_and(|(_, f_at)| f_at == at) {
            if let Some((fault, _)) = self.scheduled_fault.take() {
                self.apply_fault(fault);
            }
            Some(self.transition(None))
        } else {
            let (cmd, _) = self.pending.pop_front()?;
            self.take_effect(cmd)
        }
    }

    fn finish_activity(&mut self) {
        match self.activity {
            Activity::Move { plan, .. } => self.joints = plan.to,
            Activity::Jaw { to, .. } => {
                self.jaw = to;
                self.jaw_rate = 0.0;
            }
            Activity::Idle => {}
        }
        self.activity = Activity::Idle;
        self.busy = false;
    }

    /// Stop the running trajectory where the arm is; whether one was running.
    fn stop_activity(&mut self) -> bool {
        self.jaw_rate = 0.0;
        let was = self.activity != Activity::Idle;
        self.activity = Activity::Idle;
        was
    }

    /// The command `cmd` takes effect now; the transition to report, if any.
    fn take_effect(&mut self, cmd: Command) -> Option<Transition> {
        let at = self.t_ns;
        match cmd {
            Command::MoveCp(goal) => match Joints::solve(&goal, &self.limits) {
                Ok(to) => {
                    if self.stop_activity() {
                        self.counters.superseded += 1;
                    }
                    self.servo_target = None;
                    let plan = JointMove::plan(self.joints, to, &self.limits);
                    self.activity = Activity::Move { start_ns: at, plan };
                    self.busy = true;
                    Some(self.transition(None))
                }
                Err(why) => {
                    // No trajectory: the arm stays where it is, never busy.
                    self.counters.unreachable += 1;
                    self.stop_activity();
                    self.servo_target = None;
                    self.busy = false;
                    Some(self.transition(Some(why)))
                }
            },
            Command::JawMoveJp(to) => {
                if self.stop_activity() {
                    self.counters.superseded += 1;
                }
                self.servo_target = None;
                let d = (to - self.jaw).abs();
                let profile = (d > 1e-12)
                    .then(|| Trapezoid::unit(self.jaw_velocity / d, self.jaw_acceleration / d));
                self.activity = Activity::Jaw {
                    start_ns: at,
                    from: self.jaw,
                    to,
                    profile,
                };
                self.busy = true;
                Some(self.transition(None))
            }
            Command::ServoCp(goal) => match Joints::solve(&goal, &self.limits) {
                Ok(target) => {
                    let ignored = self
                        .servo_change
                        .as_ref()
                        .is_some_and(|&(from, _, follows)| at >= from && !follows);
                    self.servo_target = (!ignored).then_some(target);
                    if self.stop_activity() {
                        self.counters.cancelled += 1;
                    }
                    std::mem::replace(&mut self.busy, false).then(|| self.transition(None))
                }
                Err(why) => {
                    self.counters.unreachable += 1;
                    Some(self.transition(Some(why)))
                }
            },
            // Hold acts at once (see `command`).
            Command::Hold => None,
        }
    }

    fn integrate_to(&mut self, t_ns: u64) {
        if t_ns <= self.t_ns {
            return;
        }
        match self.activity {
            Activity::Move { start_ns, plan } => {
                self.joints = plan.at(ns_to_s(t_ns.saturating_sub(start_ns)));
            }
            Activity::Jaw {
                start_ns,
                from,
                to,
                profile,
            } => {
                let t = ns_to_s(t_ns.saturating_sub(start_ns));
                if let Some(p) = profile {
                    self.jaw = from + (to - from) * p.position(t);
                    self.jaw_rate = (to - from) * p.velocity(t);
                }
            }
            Activity::Idle => {
                if let Some(target) = self.servo_target {
                    let dt = ns_to_s(t_ns - self.t_ns);
                    let s = 1.0 - (-dt / self.servo_tau_s).exp();
                    self.joints = self.joints.toward(&target, s);
                }
            }
        }
        self.t_ns = t_ns;
    }

    /// Stop all motion where the arm is and drop every waiting command; whether it was busy.
    fn stop_motion(&mut self) -> bool {
        let dropped = self
            .pending
            .drain(..)
            .filter(|(c, _)| !matches!(c, Command::ServoCp(_)))
            .count();
        self.counters.superseded += dropped as u64;
        self.servo_target = None;
        self.stop_activity();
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
        let delay = match cmd {
            Command::MoveCp(_) => self.latency.sample_ns(),
            Command::JawMoveJp(_) => self.jaw_latency.sample_ns(),
            Command::ServoCp(_) => match &mut self.servo_change {
                Some((from, Some(changed), _)) if t_ns >= *from => changed.sample_ns(),
                _ => self.servo_latency.sample_ns(),
            },
            Command::Hold => {
                let changed = self.stop_motion();
                return Ok(changed.then(|| self.transition(None)));
            }
        };
        let after = t_ns.saturating_add(delay);
        let due = self.pending.back().map_or(after, |&(_, d)| d.max(after));
        self.pending.push_back((cmd, due));
        Ok(None)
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
        self.transition(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn cfg(latency_s: f64) -> SimArmConfig {
        SimArmConfig {
            latency: LatencyConfig::Fixed { latency_s },
            jaw_latency: LatencyConfig::Fixed { latency_s },
            servo_latency: LatencyConfig::Fixed { latency_s },
            ..SimArmConfig::default()
        }
    }

    fn drain(m: &mut SimArmModel, t: u64) -> Vec<Transition> {
        std::iter::from_fn(|| m.advance(t)).collect()
    }

    fn shifted(f: &ArmPose, d: [f64; 3]) -> ArmPose {
        let mut g = *f;
        for (t, d) in g.translation.iter_mut().zip(d) {
            *t += d;
        }
        g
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
    fn kinematics_round_trip_about_the_remote_centre() {
        let lim = JointLimits::from_config(&SimArmConfig::default());
        for q in [[0.0, 0.0, 0.12], [0.4, -0.3, 0.15], [-1.2, 0.8, 0.05]] {
            let back = inverse(&forward(&q), &lim).unwrap();
            assert!(
                back.iter().zip(&q).all(|(b, q)| (b - q).abs() < 1e-12),
                "{q:?} -> {back:?}"
            );
        }
        // The default start, 12 cm straight down, is joint zero.
        let q = inverse(&Vector3::new(0.0, 0.0, -0.12), &lim).unwrap();
        assert!(q[0].abs() < 1e-12 && q[1].abs() < 1e-12 && (q[2] - 0.12).abs() < 1e-12);
        // Beyond the insertion range, or pointing up past the yaw limit: no solution.
        assert_eq!(
            inverse(&Vector3::new(0.0, 0.0, -0.3), &lim),
            Err(IK_FAILURE)
        );
        assert_eq!(inverse(&Vector3::new(0.0, 0.0, 0.1), &lim), Err(IK_FAILURE));
        assert_eq!(inverse(&Vector3::new(0.0, 0.0, 0.0), &lim), Err(IK_FAILURE));
        // Too shallow: clamped to 40 mm along the same direction, as the real arm does.
        let q = inverse(&Vector3::new(0.0, 0.0, -0.01), &lim).unwrap();
        assert!((q[2] - 0.04).abs() < 1e-12);
    }

    #[test]
    fn move_waits_its_latency_then_runs_in_joint_space_within_every_joint_limit() {
        let mut m = SimArmModel::new(&cfg(0.2), 0);
        let start = m.measured_cp();
        let mut goal = shifted(&start, [0.03, -0.01, 0.02]);
        let (s, c) = (0.5f64.sin(), 0.5f64.cos());
        goal.rotation = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
        let lim = *m.limits();
        let dur = move_duration_s(&start, &goal, &lim).unwrap();
        // The slowest joint sets the duration: no joint could do it faster alone.
        let (j0, j1) = (
            Joints::solve(&start, &lim).unwrap(),
            Joints::solve(&goal, &lim).unwrap(),
        );
        let alone = j0
            .distances(&j1)
            .iter()
            .enumerate()
            .filter(|(_, d)| **d > 0.0)
            .map(|(i, d)| {
                Trapezoid::unit(lim.velocity[i] / d, lim.acceleration[i] / d).duration_s()
            })
            .fold(0.0, f64::max);
        assert!((dur - alone).abs() < 1e-9, "{dur} vs {alone}");
        assert_eq!(m.command(Command::MoveCp(goal), 0), Ok(None));
        assert!(drain(&mut m, 199 * MS).is_empty());
        assert!(!m.operating_state().is_busy);
        let tr = drain(&mut m, 200 * MS);
        assert_eq!(tr.len(), 1);
        assert!(tr[0].state.is_busy && tr[0].error.is_none());
        // Sample the motion: no joint faster than its limit.
        let mut prev = m.joints;
        let end = 200 * MS + s_to_ns(dur);
        let mut t = 200 * MS;
        while t + MS < end {
            t += MS;
            assert!(drain(&mut m, t).is_empty());
            for (i, d) in prev.distances(&m.joints).iter().enumerate() {
                assert!(
                    d / 1e-3 <= lim.velocity[i] * 1.001,
                    "joint {i}: {}",
                    d / 1e-3
                );
            }
            prev = m.joints;
        }
        let tr = drain(&mut m, end);
        assert_eq!(tr.len(), 1);
        assert_eq!(tr[0].at_ns, end);
        assert!(!tr[0].state.is_busy);
        let f = m.measured_cp();
        let reached = f.translation.iter().zip(&goal.translation);
        assert!(reached.into_iter().all(|(a, b)| (a - b).abs() < 1e-12));
        assert!((f.rotation[1][0] - s).abs() < 1e-9);
    }

    #[test]
    fn real_jaw_limits_close_from_0_6_rad_in_0_44_s_busy_throughout() {
        let mut c = cfg(0.0);
        c.initial_jaw_rad = 0.6;
        let mut m = SimArmModel::new(&c, 0);
        m.command(Command::JawMoveJp(0.0), 0).unwrap();
        let tr = drain(&mut m, 0);
        assert_eq!(tr.len(), 1);
        assert!(tr[0].state.is_busy);
        assert!(drain(&mut m, 430 * MS).is_empty());
        assert!(m.operating_state().is_busy && m.jaw_rad() > 0.0);
        let tr = drain(&mut m, 500 * MS);
        assert_eq!(tr.len(), 1);
        // Triangular at 2×360°/s²: 2·sqrt(0.6 / 4π) = 0.437 s.
        let expected = 2.0 * (0.6 / (4.0 * std::f64::consts::PI)).sqrt();
        assert!(
            (ns_to_s(tr[0].at_ns) - expected).abs() < 1e-6,
            "{:?}",
            tr[0]
        );
        assert!(!tr[0].state.is_busy);
        assert_eq!(m.jaw_rad(), 0.0);
    }

    #[test]
    fn servo_cp_cancels_a_running_move_or_jaw_and_tracks_with_lag() {
        let mut m = SimArmModel::new(&cfg(0.0), 0);
        let start = m.measured_cp();
        let goal = shifted(&start, [0.0, 0.0, 0.05]);
        m.command(Command::MoveCp(goal), 0).unwrap();
        assert!(drain(&mut m, 0)[0].state.is_busy);
        assert!(drain(&mut m, 100 * MS).is_empty());
        let here = m.measured_cp();
        let target = shifted(&here, [0.0, 0.01, 0.0]);
        m.command(Command::ServoCp(target), 100 * MS).unwrap();
        let tr = drain(&mut m, 100 * MS);
        assert_eq!(tr.len(), 1, "the cancel is reported");
        assert!(!tr[0].state.is_busy);
        assert_eq!(m.counters().cancelled, 1);
        // Tracking: one time constant covers 1 − 1/e of the way, in joint space.
        drain(&mut m, 120 * MS);
        let y = m.measured_cp().translation[1] - here.translation[1];
        assert!((y - 0.01 * (1.0 - (-1.0f64).exp())).abs() < 3e-4, "{y}");
        drain(&mut m, 1_000 * MS);
        let f = m.measured_cp();
        assert!((f.translation[1] - target.translation[1]).abs() < 1e-9);
        assert!(
            f.translation[2] < goal.translation[2] - 0.01,
            "the move did not resume"
        );
        // A jaw move is a trajectory too.
        m.command(Command::JawMoveJp(0.6), 1_000 * MS).unwrap();
        assert!(drain(&mut m, 1_000 * MS)[0].state.is_busy);
        drain(&mut m, 1_100 * MS);
        m.command(Command::ServoCp(f), 1_100 * MS).unwrap();
        let tr = drain(&mut m, 1_100 * MS);
        assert!(tr.len() == 1 && !tr[0].state.is_busy);
        assert!(m.jaw_rad() < 0.6 && m.jaw_velocity_rad_per_s() == 0.0);
        // Streaming while idle changes no state: nothing to report.
        m.command(Command::ServoCp(f), 1_200 * MS).unwrap();
        assert!(drain(&mut m, 1_300 * MS).is_empty());
    }

    #[test]
    fn an_unreachable_goal_gives_only_idle_and_the_arms_error() {
        let mut m = SimArmModel::new(&cfg(0.1), 0);
        let far = shifted(&m.measured_cp(), [0.0, 0.0, -0.2]);
        m.command(Command::MoveCp(far), 0).unwrap();
        let tr = drain(&mut m, 1_000 * MS);
        assert_eq!(tr.len(), 1);
        assert_eq!(tr[0].at_ns, 100 * MS);
        assert!(!tr[0].state.is_busy);
        assert_eq!(tr[0].error, Some(IK_FAILURE));
        assert_eq!(m.measured_cp().translation, [0.0, 0.0, -0.12]);
        m.command(Command::ServoCp(far), 1_000 * MS).unwrap();
        let tr = drain(&mut m, 2_000 * MS);
        assert!(tr.len() == 1 && tr[0].error == Some(IK_FAILURE) && !tr[0].state.is_busy);
        assert_eq!(m.counters().unreachable, 2);
    }

    #[test]
    fn commands_take_effect_in_the_order_received() {
        let mut c = cfg(0.0);
        c.servo_latency = LatencyConfig::Uniform {
            min_s: 0.05,
            max_s: 0.6,
        };
        c.jaw_latency = LatencyConfig::Fixed { latency_s: 0.02 };
        let mut m = SimArmModel::new(&c, 0);
        let y0 = m.measured_cp().translation[1];
        // Ten set-points 10 ms apart, each 1 mm further along y, then a jaw move.
        for k in 1..=10u64 {
            let mut goal = m.measured_cp();
            goal.translation[1] = y0 + 0.001 * k as f64;
            drain(&mut m, 10 * k * MS);
            m.command(Command::ServoCp(goal), 10 * k * MS).unwrap();
        }
        m.command(Command::JawMoveJp(0.3), 100 * MS).unwrap();
        assert!(drain(&mut m, 59 * MS).is_empty());
        assert_eq!(m.measured_cp().translation[1], y0, "nothing before 50 ms");
        // The arm never heads back to an older set-point, and the jaw waits for all of them.
        let mut last = y0;
        let mut t = 60 * MS;
        let mut jaw_started = None;
        while t < 2_000 * MS {
            for tr in drain(&mut m, t) {
                if tr.state.is_busy {
                    jaw_started = Some(tr.at_ns);
                }
            }
            let y = m.measured_cp().translation[1];
            assert!(y >= last - 1e-12, "went back at {t}: {y} < {last}");
            last = y;
            t += MS;
        }
        let due = jaw_started.expect("the jaw moved");
        assert!(m.pending.is_empty() && due >= 120 * MS, "{due}");
        assert_eq!(m.jaw_rad(), 0.3);
        // A hold drops what is still waiting.
        m.command(Command::JawMoveJp(0.0), 2_000 * MS).unwrap();
        m.command(Command::Hold, 2_000 * MS).unwrap();
        drain(&mut m, 3_000 * MS);
        assert_eq!(m.jaw_rad(), 0.3);
        assert_eq!(m.counters().superseded, 1);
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
        let draws: Vec<f64> = (0..20_000).map(|_| ns_to_s(s.sample_ns())).collect();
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
        assert!((ns_to_s(v[5_000]) - 0.3).abs() < 0.02, "median");
        assert!(*v.last().unwrap() <= 1_000 * MS);
    }
}
