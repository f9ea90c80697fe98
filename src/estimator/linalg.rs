//! Small dense symmetric solves on fixed-size arrays (no allocation): the per-axis normal
//! equations of the batch fit are at most 11 × 11.
//!
//! Owns a Cholesky factorisation that reports a non-positive pivot instead of producing NaN.

/// Largest system size (1 offset + 2 × (1 + `MAX_HARMONICS`) coefficients).
pub(super) const MAX_M: usize = 1 + 2 * (1 + super::config::MAX_HARMONICS);

pub(super) type Mat = [[f64; MAX_M]; MAX_M];
pub(super) type Vector = [f64; MAX_M];

/// Lower-triangular Cholesky factor of the leading `m × m` block.
#[derive(Debug, Clone, Copy)]
pub(super) struct Cholesky {
    l: Mat,
    m: usize,
}

impl Cholesky {
    /// Factor the leading `m × m` block of symmetric `a` (only the lower triangle is read).
    /// `None` when the matrix is not numerically positive definite.
    pub(super) fn new(a: &Mat, m: usize) -> Option<Self> {
        let mut l = [[0.0; MAX_M]; MAX_M];
        let scale = (0..m).map(|i| a[i][i].abs()).fold(0.0, f64::max);
        if !(scale.is_finite() && scale > 0.0) {
            return None;
        }
        for j in 0..m {
            let mut d = a[j][j];
            for k in 0..j {
                d -= l[j][k] * l[j][k];
            }
            if !(d > scale * 1e-14) {
                return None;
            }
            let d = d.sqrt();
            l[j][j] = d;
            for i in j + 1..m {
                let mut s = a[i][j];
                for k in 0..j {
                    s -= l[i][k] * l[j][k];
                }
                l[i][j] = s / d;
            }
        }
        Some(Cholesky { l, m })
    }

    /// Solve `A x = b`.
    pub(super) fn solve(&self, b: &Vector) -> Vector {
        let (l, m) = (&self.l, self.m);
        let mut x = *b;
        for i in 0..m {
            let mut s = x[i];
            for k in 0..i {
                s -= l[i][k] * x[k];
            }
            x[i] = s / l[i][i];
        }
        for i in (0..m).rev() {
            let mut s = x[i];
            for k in i + 1..m {
                s -= l[k][i] * x[k];
            }
            x[i] = s / l[i][i];
        }
        x
    }

    /// `A⁻¹` (leading block; the rest is zero).
    pub(super) fn inverse(&self) -> Mat {
        let mut inv = [[0.0; MAX_M]; MAX_M];
        for j in 0..self.m {
            let mut e = [0.0; MAX_M];
            e[j] = 1.0;
            let col = self.solve(&e);
            for i in 0..self.m {
                inv[i][j] = col[i];
            }
        }
        inv
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_and_inverts_a_spd_system() {
        let mut a = [[0.0; MAX_M]; MAX_M];
        let rows = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]];
        for i in 0..3 {
            a[i][..3].copy_from_slice(&rows[i]);
        }
        let c = Cholesky::new(&a, 3).unwrap();
        let mut b = [0.0; MAX_M];
        b[..3].copy_from_slice(&[1.0, 2.0, 3.0]);
        let x = c.solve(&b);
        for i in 0..3 {
            let r: f64 = (0..3).map(|j| rows[i][j] * x[j]).sum();
            assert!((r - b[i]).abs() < 1e-12);
        }
        let inv = c.inverse();
        for i in 0..3 {
            for j in 0..3 {
                let p: f64 = (0..3).map(|k| rows[i][k] * inv[k][j]).sum();
                assert!((p - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn rejects_singular_and_nan() {
        let mut a = [[0.0; MAX_M]; MAX_M];
        a[0][0] = 1.0;
        a[1][0] = 1.0;
        a[1][1] = 1.0;
        assert!(Cholesky::new(&a, 2).is_none());
        a[1][1] = f64::NAN;
        assert!(Cholesky::new(&a, 2).is_none());
    }
}
