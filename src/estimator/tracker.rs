//! The phase tracker: an extended Kalman filter on the dominant channel between refits.
//!
//! Owns the per-observation update. State x = [ψ, ω, o, s]: fundamental phase (rad),
//! frequency (rad/s), offset correction and amplitude scale of the batch shape, so the
//! channel is `c + o + s·f(ψ − φ_c)`. The frequency is an Ornstein–Uhlenbeck process
//! reverting to the batch frequency ω̄ with a one-period time constant and a stationary
//! spread `FREQUENCY_SPREAD · cycle_variability · ω̄`; o and s random-walk by the same
//! relative variability per period. This is the model of quasi-periodic breathing: every cycle has its own period and
//! depth, so the phase wanders and must be followed rather than averaged. Innovations beyond
//! a gate are down-weighted (Huber on the normalised innovation). No allocation.

use super::fit::MAX_TERMS;
use super::model::{Coefs, PhaseModel};
use crate::rt::clock::ns_to_s;
use nalgebra::{Matrix4, RowVector4, Vector4};
use std::f64::consts::TAU;

/// OU spread per unit of cycle variability. With independent per-cycle periods of relative
/// spread v the phase wanders by (2πv)² per cycle; an OU frequency with a one-period time
/// constant accumulates σ²τ²(e⁻² − 4e⁻¹ − 1 + 2) ≈ 0.336 σ²τ² per period, so matching the two
/// gives σ = 2πv / (τ √0.336) ≈ 1.73 v ω̄.
const FREQUENCY_SPREAD: f64 = 1.725;

/// Normalised innovations beyond this are down-weighted.
const INNOVATION_GATE: f64 = 3.0;

/// The shape the tracker follows, from the last batch fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct TrackerShape {
    pub(super) terms: usize,
    /// Channel coefficients in θ = ψ − φ_c.
    pub(super) coef: Coefs,
    pub(super) phi_c: f64,
    pub(super) omega_mean: f64,
    /// Measurement noise standard deviation of the channel.
    pub(super) noise: f64,
    /// Channel fundamental amplitude.
    pub(super) amplitude: f64,
    pub(super) variability: f64,
}

impl TrackerShape {
    fn eval(&self, theta: f64) -> (f64, f64) {
        let (s1, c1) = theta.sin_cos();
        let (mut ch, mut sh) = (c1, s1);
        let (mut v, mut d) = (0.0, 0.0);
        for h in 0..self.terms.min(MAX_TERMS) {
            let (p, q) = (self.coef[1 + 2 * h], self.coef[2 + 2 * h]);
            v += p * ch + q * sh;
            d += (h + 1) as f64 * (q * ch - p * sh);
            let nc = ch * c1 - sh * s1;
            sh = sh * c1 + ch * s1;
            ch = nc;
        }
        (v, d)
    }

    fn tau(&self) -> f64 {
        TAU / self.omega_mean
    }
}

/// EKF state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Tracker {
    shape: TrackerShape,
    t_ns: u64,
    x: Vector4<f64>,
    p: Matrix4<f64>,
    /// Exponentially weighted mean of ν²/S over about one period.
    nis: f64,
    diverged: bool,
}

impl Tracker {
    /// Start at `t_ns` with phase `psi`, frequency `omega` and their covariance `cov`,
    /// offset/scale uncertainties `offset_var`, `scale_var`.
    pub(super) fn new(
        shape: TrackerShape,
        t_ns: u64,
        psi: f64,
        omega: f64,
        cov: [[f64; 2]; 2],
        offset_var: f64,
        scale_var: f64,
    ) -> Self {
        let mut p = Matrix4::zeros();
        p[(0, 0)] = cov[0][0];
        p[(0, 1)] = cov[0][1];
        p[(1, 0)] = cov[1][0];
        p[(1, 1)] = cov[1][1];
        p[(2, 2)] = offset_var;
        p[(3, 3)] = scale_var;
        Tracker {
            shape,
            t_ns,
            x: Vector4::new(psi.rem_euclid(TAU), omega, 0.0, 1.0),
            p,
            nis: 1.0,
            diverged: false,
        }
    }

    /// Adopt a new batch shape, keeping the phase and the absolute offset and amplitude.
    pub(super) fn rebase(&mut self, shape: TrackerShape) {
        let abs_offset = self.shape.coef[0] + self.x[2];
        let abs_amp = self.shape.amplitude * self.x[3];
        self.x[2] = abs_offset - shape.coef[0];
        if shape.amplitude > 0.0 {
            self.x[3] = abs_amp / shape.amplitude;
            let r = self.shape.amplitude / shape.amplitude;
            self.p[(3, 3)] *= r * r;
        }
        self.shape = shape;
    }

    pub(super) fn diverged(&self) -> bool {
        self.diverged
    }

    pub(super) fn nis(&self) -> f64 {
        self.nis
    }

    fn predict_to(&mut self, t_ns: u64) {
        if t_ns <= self.t_ns {
            return;
        }
        let dt = ns_to_s(t_ns - self.t_ns);
        let tau = self.shape.tau();
        let rho = (-dt / tau).exp();
        let g = tau * (1.0 - rho);
        let wm = self.shape.omega_mean;
        let dev = self.x[1] - wm;
        self.x[0] = (self.x[0] + wm * dt + dev * g).rem_euclid(TAU);
        self.x[1] = wm + rho * dev;
        let mut f = Matrix4::identity();
        f[(0, 1)] = g;
        f[(1, 1)] = rho;
        let v = self.shape.variability;
        let s2 = (FREQUENCY_SPREAD * v * wm).powi(2);
        let xr = dt / tau;
        let mut q = Matrix4::zeros();
        q[(0, 0)] = s2 * tau * tau * (2.0 * xr - 3.0 + 4.0 * rho - rho * rho);
        q[(0, 1)] = s2 * tau * (1.0 - rho) * (1.0 - rho);
        q[(1, 0)] = q[(0, 1)];
        q[(1, 1)] = s2 * (1.0 - rho * rho);
        q[(2, 2)] = (v * self.shape.amplitude).powi(2) * xr;
        q[(3, 3)] = v * v * xr;
        self.p = f * self.p * f.transpose() + q;
        self.t_ns = t_ns;
    }

    /// One observation `y` of the channel at `t_ns`.
    pub(super) fn update(&mut self, t_ns: u64, y: f64) {
        let dt = ns_to_s(t_ns.saturating_sub(self.t_ns));
        self.predict_to(t_ns);
        let theta = self.x[0] - self.shape.phi_c;
        let (f, df) = self.shape.eval(theta);
        let yhat = self.shape.coef[0] + self.x[2] + self.x[3] * f;
        let h = RowVector4::new(self.x[3] * df, 0.0, 1.0, f);
        let r = self.shape.noise * self.shape.noise;
        let nu = y - yhat;
        let s = (h * self.p * h.transpose())[(0, 0)] + r;
        if !(s > 0.0 && s.is_finite() && nu.is_finite()) {
            self.diverged = true;
            return;
        }
        let z2 = nu * nu / s;
        // Huber on the normalised innovation: inflate S beyond the gate.
        let s_eff = if z2 > INNOVATION_GATE * INNOVATION_GATE {
            s * z2.sqrt() / INNOVATION_GATE
        } else {
            s
        };
        let k = self.p * h.transpose() / s_eff;
        let ikh = Matrix4::identity() - k * h;
        self.x += k * nu;
        self.p = ikh * self.p * ikh.transpose() + k * (r * (s_eff / s)) * k.transpose();
        // Average over about one period.
        let alpha = 1.0 - (-dt / self.shape.tau()).exp();
        self.nis += alpha * (z2 - self.nis);
        let wm = self.shape.omega_mean;
        if !(self.x[1] > 0.5 * wm && self.x[1] < 2.0 * wm && self.x[3] > 0.2 && self.x[3] < 5.0) {
            self.diverged = true;
        }
    }

    /// The phase law from the last observation on, for prediction.
    pub(super) fn phase_model(&self) -> PhaseModel {
        let v = FREQUENCY_SPREAD * self.shape.variability * self.shape.omega_mean;
        PhaseModel {
            t0_ns: self.t_ns,
            psi0: self.x[0],
            omega: self.x[1],
            omega_mean: self.shape.omega_mean,
            tau_c: self.shape.tau(),
            sigma_omega2: v * v,
            cov: [
                [self.p[(0, 0)], self.p[(0, 1)]],
                [self.p[(1, 0)], self.p[(1, 1)]],
            ],
            diffusion: 0.0,
        }
    }

    /// Offset correction and amplitude scale.
    pub(super) fn offset_scale(&self) -> (f64, f64) {
        (self.x[2], self.x[3])
    }

    /// Standard deviation of the frequency, rad/s.
    pub(super) fn omega_std(&self) -> f64 {
        self.p[(1, 1)].max(0.0).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::linalg::MAX_M;
    use crate::rt::clock::s_to_ns;

    fn shape(omega: f64) -> TrackerShape {
        let mut coef = [0.0; MAX_M];
        coef[2] = 0.01; // 10 mm sin θ
        TrackerShape {
            terms: 1,
            coef,
            phi_c: 0.0,
            omega_mean: omega,
            noise: 1e-4,
            amplitude: 0.01,
            variability: 0.07,
        }
    }

    #[test]
    fn follows_a_frequency_step() {
        // True motion at 1.1 ω̄ for 20 s: the tracker must end in phase.
        let wm = TAU * 0.25;
        let wt = 1.1 * wm;
        let mut tr = Tracker::new(
            shape(wm),
            0,
            0.0,
            wm,
            [[1e-4, 0.0], [0.0, 1e-4]],
            1e-8,
            1e-4,
        );
        let dt = 1.0 / 15.0;
        for k in 1..300 {
            let t = k as f64 * dt;
            tr.update(s_to_ns(t), 0.01 * (wt * t).sin());
        }
        let t_end = 299.0 * dt;
        let err = (tr.phase_model().psi0 - (wt * t_end).rem_euclid(TAU) + TAU / 2.0)
            .rem_euclid(TAU)
            - TAU / 2.0;
        assert!(err.abs() < 0.05, "phase error {err}");
        assert!(!tr.diverged());
        assert!(tr.nis() < 3.0);
    }
}
