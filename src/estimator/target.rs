//! The target point and its dominant direction, in metres.
//!
//! Owns the tissue point p(t) = T(t) + R(t)·r (T, R: the marker pose, r:
//! `estimator.target_offset_m`) and the direction along which it moves most over the window:
//! the principal eigenvector of the covariance of p's samples. Metres are only ever compared
//! with metres. The dominant channel the fit and the tracker follow is p's projection on that
//! direction, linearised in the rotation angles (d·p ≈ d·T + (r × d)·(roll, pitch, yaw) +
//! d·r, exact when r = 0). No allocation.

use super::config::DominantMethod;
use super::window::SampleWindow;
use nalgebra::{Matrix3, Rotation3, SymmetricEigen, Vector3};

/// The direction and the channel weights derived from it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct TargetChannel {
    /// Unit vector (x, y, z) along which p moves most.
    pub(super) direction: [f64; 3],
    /// Channel weights over (x, y, z, roll, pitch, yaw): (d, r × d).
    pub(super) weights: [f64; 6],
    /// d·r: added to the channel value to give d·p.
    pub(super) shift: f64,
}

/// p = T + R(roll, pitch, yaw)·r for one pose (rotation order z–y–x, as `kinematics::Pose`).
pub(super) fn target_point(pose: &[f64; 6], r: &[f64; 3]) -> [f64; 3] {
    let t = Vector3::new(pose[0], pose[1], pose[2]);
    let p = if r.iter().all(|&c| c == 0.0) {
        t
    } else {
        t + Rotation3::from_euler_angles(pose[3], pose[4], pose[5]) * Vector3::from(*r)
    };
    [p[0], p[1], p[2]]
}

/// The dominant direction of p over the window. `translations[a]`: axis a was fitted (its
/// samples count); the rotations enter p only when `r ≠ 0` and all three are fitted.
/// `None` when no translation is observed or p does not move.
pub(super) fn dominant_channel(
    win: &SampleWindow,
    r: &[f64; 3],
    observed: [bool; 6],
    method: DominantMethod,
) -> Option<TargetChannel> {
    let use_rot = r.iter().any(|&c| c != 0.0) && observed[3..].iter().all(|&o| o);
    let mut need = 0u8;
    for a in 0..3 {
        if observed[a] {
            need |= 1 << a;
        }
    }
    if need == 0 {
        return None;
    }
    if use_rot {
        need |= 0b11_1000;
    }
    // Covariance of p about the first sample (shifted sums keep the cancellation small).
    let (mut n, mut s, mut ss) = (0.0f64, Vector3::zeros(), Matrix3::zeros());
    let mut origin: Option<Vector3<f64>> = None;
    for i in 0..win.len() {
        let (_, y, valid) = win.get(i);
        if valid & need != need {
            continue;
        }
        let mut pose = *y;
        for a in 0..6 {
            if need & (1 << a) == 0 {
                pose[a] = 0.0;
            }
        }
        let p = Vector3::from(target_point(&pose, if use_rot { r } else { &[0.0; 3] }));
        let o = *origin.get_or_insert(p);
        let d = p - o;
        n += 1.0;
        s += d;
        ss += d * d.transpose();
    }
    if n < 2.0 {
        return None;
    }
    let mean = s / n;
    let cov = ss / n - mean * mean.transpose();
    let v: Vector3<f64> = match method {
        DominantMethod::PrincipalDirection => {
            let eig = SymmetricEigen::new(cov);
            eig.eigenvectors.column(eig.eigenvalues.imax()).into_owned()
        }
        DominantMethod::LargestAmplitude => {
            let mut e = Vector3::zeros();
            e[cov.diagonal().imax()] = 1.0;
            e
        }
    };
    if !(cov.trace() > 0.0) || !v.iter().all(|c| c.is_finite()) {
        return None;
    }
    // Unobserved axes carry no motion; the largest component is positive.
    let mut d = [0.0; 3];
    for a in 0..3 {
        if observed[a] && v[a].abs() > 1e-9 {
            d[a] = v[a];
        }
    }
    let big = (0..3)
        .max_by(|&a, &b| d[a].abs().total_cmp(&d[b].abs()))
        .unwrap_or(0);
    let norm = d.iter().map(|c| c * c).sum::<f64>().sqrt();
    if !(norm > 0.0) {
        return None;
    }
    let sign = if d[big] < 0.0 { -1.0 } else { 1.0 };
    let d = d.map(|c| sign * c / norm);
    let dv = Vector3::from(d);
    let rv = Vector3::from(*r);
    let rot = if use_rot {
        rv.cross(&dv)
    } else {
        Vector3::zeros()
    };
    Some(TargetChannel {
        direction: d,
        weights: [d[0], d[1], d[2], rot[0], rot[1], rot[2]],
        shift: dv.dot(&rv),
    })
}

/// `a` and `b` point within `tol` rad of each other (and both have a direction).
pub(super) fn same_direction(a: &TargetChannel, b: &TargetChannel, tol: f64) -> bool {
    let dot: f64 = (0..3).map(|i| a.direction[i] * b.direction[i]).sum();
    dot >= tol.cos() && a.direction != [0.0; 3]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn window(f: &dyn Fn(f64) -> [f64; 6]) -> SampleWindow {
        let mut w = SampleWindow::new(400);
        for k in 0..400u64 {
            let t = k as f64 * 0.05;
            w.push(k * 50_000_000, f(t), 0x3f);
        }
        w
    }

    #[test]
    fn metres_beat_radians_and_the_offset_turns_rotation_into_motion() {
        // 2 mm along y, 50 mrad of roll: the marker translates along y only.
        let f = |t: f64| [0.0, 0.002 * t.sin(), 0.0, 0.05 * t.sin(), 0.0, 0.0];
        let all = [true; 6];
        let pd = DominantMethod::PrincipalDirection;
        let c = dominant_channel(&window(&f), &[0.0; 3], all, pd).unwrap();
        assert!((c.direction[1] - 1.0).abs() < 1e-9, "{c:?}");
        assert_eq!(c.weights[3..], [0.0; 3]);
        // A target 10 cm along z: roll swings it along y by 0.1·0.05 = 5 mm, in phase with the
        // translation, so it still moves along y (mostly), and the channel weights roll.
        let r = [0.0, 0.0, 0.1];
        let c = dominant_channel(&window(&f), &r, all, pd).unwrap();
        assert!(c.direction[1] > 0.99, "{c:?}");
        // (r × d)_roll = r_y d_z − r_z d_y = −0.1·d_y.
        assert!((c.weights[3] + 0.1 * c.direction[1]).abs() < 1e-9, "{c:?}");
        // The projection is linear in roll to first order: d·p − d·r vs the channel weights.
        let pose = [0.0, 0.001, 0.0, 0.02, 0.0, 0.0];
        let p = target_point(&pose, &r);
        let exact: f64 = (0..3).map(|a| c.direction[a] * p[a]).sum::<f64>() - c.shift;
        let lin: f64 = (0..6).map(|a| c.weights[a] * pose[a]).sum();
        assert!((exact - lin).abs() < 1e-5, "{exact} vs {lin}");
        // Nothing translates: no direction.
        let still = |t: f64| [0.0, 0.0, 0.0, 0.05 * t.sin(), 0.0, 0.0];
        assert!(dominant_channel(&window(&still), &[0.0; 3], all, pd).is_none());
        // Largest amplitude: an axis, never a mixture.
        let xy = |t: f64| [0.002 * t.sin(), 0.003 * t.sin(), 0.0, 0.0, 0.0, 0.0];
        let c = dominant_channel(
            &window(&xy),
            &[0.0; 3],
            all,
            DominantMethod::LargestAmplitude,
        );
        assert_eq!(c.unwrap().direction, [0.0, 1.0, 0.0]);
    }
}
