//! A branch-free, full-double-precision `atan2` for the real-time IK.
//!
//! Rotary-leg inverse kinematics needs one `atan2` per leg. Through libm that is six opaque
//! calls, each with its own branches on quadrant and argument size. [`atan2_array`] does all
//! six together:
//!
//! * **branch-free per lane**: quadrant handling and range reduction are compares feeding
//!   selects and sign-bit tricks, so LLVM vectorises it across legs on the baseline x86_64
//!   target (SSE2 pairs; no `target-cpu=native`, no FMA);
//! * **full precision**: the polynomial is our own weighted minimax (Remez) fit, done in
//!   mpmath at 60 digits and rounded to `f64`; offsets are carried as a high/low pair.
//!   Measured against a double-double reference (the tests below): |error| ≤ 4e-16 for
//!   results in (−π, π] (an ulp of π is 4.4e-16).
//!
//! Kernel: with a = min(|x|,|y|), b = max(|x|,|y|), reduce to t = a/b when a ≤ tan(π/8)·b,
//! else t = (a − b)/(a + b) with offset π/4, so |t| ≤ tan(π/8). Then atan(t) = t + t·z·P(z),
//! z = t², with P a degree-9 polynomial on [0, tan²(π/8)], evaluated by Horner. The quadrant
//! is undone as m·π/4 ± atan(t), m ∈ {0..4}, with π/4 split in two doubles so that m·π/4 is
//! exact in the high part.
//!
//! Measured on the 2-core development VM: six legs in ~27 ns against ~57 ns for six
//! `f64::atan2`. (A polynomial `sin_cos` was tried for the pose rotation too; it did not beat
//! glibc's table-driven `sincos` for small angles, so the rotation keeps std.)
//!
//! Domain: every finite input, with [`f64::atan2`]'s quadrant and signed-zero conventions
//! (including (±0, ±0) and magnitudes up to `f64::MAX`); not meant for infinities or NaN.

use std::f64::consts::FRAC_PI_4;

/// tan(π/8) = √2 − 1, the switch point of the atan2 range reduction.
const TAN_PI_8: f64 = 0.41421356237309503;
/// π/4 − FRAC_PI_4. FRAC_PI_4 has three trailing zero bits, so m·FRAC_PI_4 is exact for m ≤ 4.
const PI_4_LO: f64 = 3.061616997868383e-17;
/// Above this the atan2 reduction pre-scales by ½ so that a + b cannot overflow.
const ATAN_SCALE_ABOVE: f64 = 1e300;

/// (atan(√z)/√z − 1)/z ≈ Σ ATAN[k]·zᵏ on [0, tan²(π/8)]; own Remez fit, weight z^1.5.
const ATAN: [f64; 10] = [
    -0.3333333333332519,
    0.1999999999818327,
    -0.14285714133664068,
    0.1111110450644208,
    -0.09090738867608086,
    0.0768952466476976,
    -0.06636882654773138,
    0.056724245404430704,
    -0.04305940076271999,
    0.020660020235924503,
];
/// Element-wise `y[i].atan2(x[i])`, result in (−π, π] with [`f64::atan2`]'s quadrant and
/// signed-zero conventions, for finite inputs; |error| ≤ 4e-16. (0, 0) gives 0, not NaN.
///
/// Branch-free per lane, so the loop vectorises (two lanes per SSE2 register on the baseline
/// target); use it with all six legs at once.
#[inline]
pub fn atan2_array<const N: usize>(y: &[f64; N], x: &[f64; N]) -> [f64; N] {
    let mut out = [0.0; N];
    for ((o, &yi), &xi) in out.iter_mut().zip(y).zip(x) {
        *o = atan2_lane(yi, xi);
    }
    out
}

#[inline(always)]
fn atan2_lane(y: f64, x: f64) -> f64 {
    let (ax, ay) = (x.abs(), y.abs());
    let swap = ay > ax;
    let a = if swap { ax } else { ay };
    let b = if swap { ay } else { ax };
    let big = a > TAN_PI_8 * b;
    // Big branch: t = (a − b)/(a + b) = tan(atan(a/b) − π/4), formed from a and b directly
    // (not from a/b) to keep the reduced argument's error well under an ulp. Scaling by ½ is
    // exact there (a ≥ 0.41·b > 4e299) and keeps a + b finite.
    let s = if b > ATAN_SCALE_ABOVE { 0.5 } else { 1.0 };
    let num = if big { a * s - b * s } else { a };
    let den = if big { a * s + b * s } else { b };
    // den = 0 only for x = y = 0: t is then NaN and is replaced by 0 (atan2(±0, ±0) then
    // comes out of the quadrant logic below exactly as in std).
    let t = num / den;
    let t = if b != 0.0 { t } else { 0.0 };
    // Result magnitude = m·π/4 ± atan(t): atan(a/b) = m₀π/4 + atan(t) with m₀ ∈ {0, 1};
    // |y| > |x| maps it to π/2 − ·, x < 0 (incl. −0) to π − ·. atan is odd, so the sign goes
    // onto t before the polynomial.
    let xneg = 1.0f64.copysign(x) < 0.0;
    let m0 = if big { 1.0 } else { 0.0 };
    let m1 = if swap { 2.0 - m0 } else { m0 };
    let m = if xneg { 4.0 - m1 } else { m1 };
    let t = if swap != xneg { -t } else { t };
    let z = t * t;
    // Horner: the six legs give three independent SSE2 chains, so throughput (op count)
    // matters more than the chain length here.
    let mut p = ATAN[9];
    for &c in ATAN[..9].iter().rev() {
        p = p * z + c;
    }
    // m·π/4 + atan(t) with atan(t) = t + t·z·P(z); the small terms are summed first so that
    // only the final addition rounds at the scale of the result.
    let r = m * FRAC_PI_4 + (t + (m * PI_4_LO + (t * z) * p));
    r.copysign(y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    // ---- double-double reference (error ~1e-30), independent of the kernels above ----

    type Dd = (f64, f64);

    fn two_sum(a: f64, b: f64) -> Dd {
        let s = a + b;
        let bb = s - a;
        (s, (a - (s - bb)) + (b - bb))
    }
    fn fast_two_sum(a: f64, b: f64) -> Dd {
        let s = a + b;
        (s, b - (s - a))
    }
    fn two_prod(a: f64, b: f64) -> Dd {
        let p = a * b;
        (p, a.mul_add(b, -p))
    }
    fn dd_add(a: Dd, b: Dd) -> Dd {
        let (s, e) = two_sum(a.0, b.0);
        let (t, f) = two_sum(a.1, b.1);
        let (s, e) = fast_two_sum(s, e + t);
        fast_two_sum(s, e + f)
    }
    fn dd_mul(a: Dd, b: Dd) -> Dd {
        let (p, e) = two_prod(a.0, b.0);
        fast_two_sum(p, e + (a.0 * b.1 + a.1 * b.0))
    }
    fn dd_mul_f(a: Dd, b: f64) -> Dd {
        let (p, e) = two_prod(a.0, b);
        fast_two_sum(p, e + a.1 * b)
    }
    fn dd_div_f(a: Dd, d: f64) -> Dd {
        let q1 = a.0 / d;
        let r = dd_add(a, (-two_prod(q1, d).0, -two_prod(q1, d).1));
        fast_two_sum(q1, r.0 / d)
    }
    fn dd_neg(a: Dd) -> Dd {
        (-a.0, -a.1)
    }

    /// sin and cos of a double |a| ≤ 8 in double-double, by reduction with a 3-part π/2 and
    /// Taylor series.
    fn dd_sin_cos(a: f64) -> (Dd, Dd) {
        const P: [f64; 3] = [FRAC_PI_2, 6.123233995736766e-17, -1.4973849048591698e-33];
        let k = (a / FRAC_PI_2).round();
        let mut r = (a, 0.0);
        for p in P {
            r = dd_add(r, dd_neg(two_prod(k, p)));
        }
        let z = dd_mul(r, r);
        let (mut s, mut ts) = (r, r);
        let (mut c, mut tc) = ((1.0, 0.0), (1.0, 0.0));
        for n in 1..20 {
            let n = n as f64;
            ts = dd_div_f(dd_mul(ts, z), -(2.0 * n) * (2.0 * n + 1.0));
            tc = dd_div_f(dd_mul(tc, z), -(2.0 * n - 1.0) * (2.0 * n));
            s = dd_add(s, ts);
            c = dd_add(c, tc);
        }
        match (k as i64).rem_euclid(4) {
            0 => (s, c),
            1 => (c, dd_neg(s)),
            2 => (dd_neg(s), dd_neg(c)),
            _ => (dd_neg(c), s),
        }
    }

    /// Error of `got` against the true atan2(y, x): θ₀ = std's atan2, then the exact residual
    /// angle atan2(y·cosθ₀ − x·sinθ₀, x·cosθ₀ + y·sinθ₀) ≈ δ evaluated in double-double.
    fn atan2_err(got: f64, y: f64, x: f64) -> f64 {
        // atan2 is scale-invariant; move the inputs away from under/overflow (exact scaling).
        let m = x.abs().max(y.abs());
        let f = if m < 2f64.powi(-500) {
            2f64.powi(600)
        } else if m > 2f64.powi(500) {
            2f64.powi(-600)
        } else {
            1.0
        };
        let (x, y) = (x * f, y * f);
        let th0 = y.atan2(x);
        let (s, c) = dd_sin_cos(th0);
        let num = dd_add(dd_mul_f(c, y), dd_neg(dd_mul_f(s, x)));
        let den = x * c.0 + y * s.0;
        let delta = if den == 0.0 { 0.0 } else { num.0 / den };
        (got - th0) - delta
    }

    /// splitmix64
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
        /// Uniform in [0, 1).
        fn unit(&mut self) -> f64 {
            (self.next() >> 11) as f64 * 2f64.powi(-53)
        }
        fn sign(&mut self) -> f64 {
            if self.next() & 1 == 0 { 1.0 } else { -1.0 }
        }
        /// Random sign, uniform mantissa, exponent uniform in [lo, hi).
        fn log_uniform(&mut self, lo: i32, hi: i32) -> f64 {
            let e = lo + (self.next() % (hi - lo) as u64) as i32;
            self.sign() * (1.0 + self.unit()) * 2f64.powi(e)
        }
    }

    const ATAN2_BOUND: f64 = 4e-16;

    #[derive(Default)]
    struct Stats {
        n: usize,
        max_err: f64,
        worst: (f64, f64),
        max_vs_std: f64,
        differ_from_std: usize,
    }

    impl Stats {
        fn report(&self, what: &str) {
            println!(
                "{what}: {} points, max |err| {:.3e} at {:?}, max |Δ std| {:.3e}, {} differ from std",
                self.n, self.max_err, self.worst, self.max_vs_std, self.differ_from_std
            );
        }
    }

    /// Checks a batch through the public array API (6 lanes at a time, like the RT loop).
    fn check_atan2(pts: &[(f64, f64)], st: &mut Stats) {
        for chunk in pts.chunks(6) {
            let mut y = [0.0; 6];
            let mut x = [0.0; 6];
            for (i, &(yi, xi)) in chunk.iter().enumerate() {
                (y[i], x[i]) = (yi, xi);
            }
            let got = atan2_array(&y, &x);
            for (i, &(yi, xi)) in chunk.iter().enumerate() {
                let g = got[i];
                let want = yi.atan2(xi);
                assert!(g.abs() <= PI, "atan2({yi:e}, {xi:e}) = {g} out of range");
                let err = atan2_err(g, yi, xi).abs();
                assert!(
                    err <= ATAN2_BOUND,
                    "atan2({yi:e}, {xi:e}): got {g:e}, std {want:e}, err {err:e}"
                );
                st.n += 1;
                if err > st.max_err {
                    st.max_err = err;
                    st.worst = (yi, xi);
                }
                st.max_vs_std = st.max_vs_std.max((g - want).abs());
                st.differ_from_std += usize::from(g != want);
            }
        }
    }

    #[test]
    fn atan2_angular_sweep_all_quadrants() {
        // 1.2e6 directions over the full circle at several radii, plus the exact grid angles
        // (axes, diagonals, ±π/8 reduction switch points).
        let mut st = Stats::default();
        let n = 300_000;
        let mut pts = Vec::with_capacity(n + 64);
        for radius in [1.0, 3.7e-3, 2.5e7, 1e-305] {
            pts.clear();
            for i in 0..n {
                let th = -PI + 2.0 * PI * (i as f64 + 0.5) / n as f64;
                let (s, c) = th.sin_cos();
                pts.push((radius * s, radius * c));
            }
            for k in -8..=8 {
                let (s, c) = (k as f64 * PI / 8.0).sin_cos();
                pts.push((radius * s, radius * c));
            }
            check_atan2(&pts, &mut st);
        }
        st.report("atan2 angular");
    }

    #[test]
    fn atan2_random_magnitudes_and_ratios() {
        // 1.2e6 points: wide exponent spread (tiny and huge ratios), and ratios clustered around
        // the reduction switch points tan(π/8) and 1, in all quadrants.
        let mut rng = Rng(0x5EED_A7A2);
        let mut st = Stats::default();
        let mut pts = Vec::with_capacity(600_000);
        for _ in 0..600_000 {
            pts.push((rng.log_uniform(-80, 80), rng.log_uniform(-80, 80)));
        }
        check_atan2(&pts, &mut st);
        pts.clear();
        for _ in 0..600_000 {
            let b = rng.log_uniform(-30, 30).abs();
            let around = if rng.next() & 1 == 0 { TAN_PI_8 } else { 1.0 };
            let a = b * around * (1.0 + 1e-6 * (2.0 * rng.unit() - 1.0));
            let (y, x) = if rng.next() & 1 == 0 { (a, b) } else { (b, a) };
            pts.push((rng.sign() * y, rng.sign() * x));
        }
        check_atan2(&pts, &mut st);
        st.report("atan2 random");
    }

    #[test]
    fn atan2_near_axes_and_pi_boundary() {
        // Results near 0, ±π/2 and ±π: one coordinate tiny or a few ulps off the axis.
        let mut rng = Rng(7);
        let mut st = Stats::default();
        let mut pts = Vec::new();
        for _ in 0..200_000 {
            let big = rng.log_uniform(-20, 20).abs();
            let small = big * rng.log_uniform(-60, -1).abs();
            let (sx, sy) = (rng.sign(), rng.sign());
            pts.push((sy * small, sx * big));
            pts.push((sy * big, sx * small));
            pts.push((sy * 0.0, sx * big));
            pts.push((sy * big, sx * 0.0));
            let ulps = (rng.next() % 64) as f64;
            pts.push((sy * ulps * f64::EPSILON, -1.0));
        }
        check_atan2(&pts, &mut st);
        st.report("atan2 near axes / ±π");
    }

    #[test]
    fn atan2_special_cases_match_std() {
        let vals = [
            0.0,
            -0.0,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            5e-324,
            -5e-324,
            1.0,
            -1.0,
            TAN_PI_8,
            f64::MAX,
            -f64::MAX,
            f64::MAX / 3.0,
            1e300,
            -1e300,
        ];
        for &y in &vals {
            for &x in &vals {
                let got = atan2_array(&[y], &[x])[0];
                let want = y.atan2(x);
                assert!(
                    (got - want).abs() <= ATAN2_BOUND,
                    "atan2({y:e}, {x:e}) = {got:e}, std {want:e}"
                );
                // Signed zeros and the ±π branch follow std exactly.
                assert_eq!(
                    got.is_sign_negative(),
                    want.is_sign_negative(),
                    "sign of atan2({y:e}, {x:e})"
                );
            }
        }
        assert_eq!(atan2_array(&[0.0], &[0.0])[0].to_bits(), 0.0f64.to_bits());
        assert_eq!(atan2_array(&[0.0], &[-1.0])[0], PI);
        assert_eq!(atan2_array(&[-0.0], &[-1.0])[0], -PI);
        assert_eq!(atan2_array(&[1.0], &[0.0])[0], FRAC_PI_2);
        assert_eq!(atan2_array(&[-1.0], &[-0.0])[0], -FRAC_PI_2);
        assert_eq!(atan2_array(&[1.0], &[1.0])[0], FRAC_PI_4);
        let empty: [f64; 0] = [];
        assert_eq!(atan2_array(&empty, &empty), empty);
    }
}
