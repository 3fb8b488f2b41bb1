//! The objective: the paper's potential `φ`, obstacle distances, and evaluation of the
//! literal and of the deployed objective of any `(X, U)`.

use crate::problem::{Control, Potential, Problem, State};

/// Below this the literal `φ` (pole at `d = −0.1`) is undefined: its value is +∞.
pub const PHI_POLE: f64 = -0.1;

/// The paper's avoidance function (eq. 24): `φ(d) = (1/(d + 0.1))² + 10 e^(−d)`, and its
/// first two derivatives. For `d ≤ −0.1` the value is +∞ (and the slopes those at the
/// guard distance, so that a model built there still pushes outwards).
#[inline]
pub fn phi(d: f64) -> (f64, f64, f64) {
    let guard = PHI_POLE + 0.05;
    let dd = d.max(guard);
    let a = 1.0 / (dd + 0.1);
    let e = 10.0 * (-dd).exp();
    let value = if d <= PHI_POLE { f64::INFINITY } else { a * a + e };
    (value, -2.0 * a * a * a - e, 6.0 * a * a * a * a + e)
}

/// `φ` continued below its guard distance (`d < −0.05`) by its tangent: finite everywhere,
/// so that a robot found inside an obstacle gets a solvable (and infeasible) problem.
#[inline]
fn phi_finite(d: f64) -> (f64, f64, f64) {
    let guard = PHI_POLE + 0.05;
    if d >= guard {
        return phi(d);
    }
    let (f, g, h) = phi(guard);
    (f + g * (d - guard), g, h)
}

/// `φ` as the problem's [`Potential`] shapes it: value, slope, curvature (the curvature is
/// that of the underlying `φ`, a convex function of `d`, used by the Gauss–Newton model).
#[inline]
pub fn potential(p: Potential, d: f64) -> (f64, f64, f64) {
    match p {
        Potential::Literal => phi(d),
        Potential::None => (0.0, 0.0, 0.0),
        Potential::Cutoff { distance_m: dc } => {
            if d >= dc {
                return (0.0, 0.0, 0.0);
            }
            let (f, g, h) = phi_finite(d);
            let (fc, gc, _) = phi_finite(dc);
            (f - fc - gc * (d - dc), g - gc, h)
        }
    }
}

/// Distance from `(px, py)` to the surface of obstacle `i` at step `k`, and its gradient
/// with respect to the position (a unit vector; `(1, 0)` at the centre itself).
#[inline]
pub fn distance(p: &Problem, i: usize, k: usize, px: f64, py: f64) -> (f64, [f64; 2]) {
    let o = &p.obstacles[i];
    let c = o.at_time(k as f64 * p.dt);
    let (dx, dy) = (px - c[0], py - c[1]);
    let r = dx.hypot(dy);
    let n = if r > 1e-12 { [dx / r, dy / r] } else { [1.0, 0.0] };
    (r - o.radius - p.robot_radius, n)
}

/// The distance obstacle `i` must be kept at: `d_safe`, or with [`Problem::escape`] and the
/// robot already closer, its present distance.
pub fn required(p: &Problem, i: usize) -> f64 {
    if p.escape { p.d_safe.min(distance(p, i, 0, p.x0.x, p.x0.y).0) } else { p.d_safe }
}

/// Which terms to sum; see [`objective_with`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Terms {
    pub potential: Potential,
}

/// `Σ_{k=1..N} ‖x_k − x^r_k‖²_A + Σ_{k=0..N−1} ‖u_k − u^r_k‖²_B + λ Σ_{k=1..N} Σ_i φ(d_{i,k})`
/// with the given potential. `x` has N + 1 rows (row 0 is not in the cost), `u` N rows.
/// Angles are subtracted as given (no wrapping), as in the paper.
pub fn objective_with(p: &Problem, potential: Potential, x: &[State], u: &[Control]) -> f64 {
    let n = p.horizon();
    if x.len() != n + 1 || u.len() != n {
        return f64::NAN;
    }
    let a = p.weights.state;
    let b = p.weights.control;
    let mut j = 0.0;
    for k in 1..=n {
        let (s, r) = (x[k], p.x_ref[k]);
        j += a[0] * (s.x - r.x).powi(2) + a[1] * (s.y - r.y).powi(2) + a[2] * (s.theta - r.theta).powi(2);
        if p.weights.lambda != 0.0 && potential != Potential::None {
            for i in 0..p.obstacles.len() {
                let (d, _) = distance(p, i, k, s.x, s.y);
                j += p.weights.lambda * potential_value(potential, d);
            }
        }
    }
    for k in 0..n {
        let (c, r) = (u[k], p.u_ref[k]);
        j += b[0] * (c.v - r.v).powi(2) + b[1] * (c.omega - r.omega).powi(2);
    }
    j
}

#[inline]
fn potential_value(shape: Potential, d: f64) -> f64 {
    potential(shape, d).0
}

/// The paper's objective exactly as written (literal φ, every obstacle at every distance).
pub fn literal_objective(p: &Problem, x: &[State], u: &[Control]) -> f64 {
    objective_with(p, Potential::Literal, x, u)
}

/// The objective with the problem's own potential (what the solver minimises).
pub fn objective(p: &Problem, x: &[State], u: &[Control]) -> f64 {
    objective_with(p, p.potential, x, u)
}

/// Gradient of [`objective`] with respect to `x[1..=N]` (`gx[k−1]`) and `u` (`gu[k]`), the
/// states taken as independent variables. This is the linear term of every QP.
pub fn objective_gradient(p: &Problem, x: &[State], u: &[Control], gx: &mut Vec<[f64; 3]>, gu: &mut Vec<[f64; 2]>) {
    let n = p.horizon();
    let a = p.weights.state;
    let b = p.weights.control;
    gx.clear();
    gu.clear();
    for k in 1..=n {
        let (s, r) = (x[k], p.x_ref[k]);
        let mut g = [2.0 * a[0] * (s.x - r.x), 2.0 * a[1] * (s.y - r.y), 2.0 * a[2] * (s.theta - r.theta)];
        for i in 0..p.obstacles.len() {
            let (d, nrm) = distance(p, i, k, s.x, s.y);
            let (_, dphi, _) = potential(p.potential, d);
            g[0] += p.weights.lambda * dphi * nrm[0];
            g[1] += p.weights.lambda * dphi * nrm[1];
        }
        gx.push(g);
    }
    for k in 0..n {
        gu.push([2.0 * b[0] * (u[k].v - p.u_ref[k].v), 2.0 * b[1] * (u[k].omega - p.u_ref[k].omega)]);
    }
}

/// Largest violation of `d ≥ d_safe` or of a position bound over k = 1..N (m, 0 if none),
/// and the least obstacle distance (+∞ without obstacles).
pub fn violation(p: &Problem, x: &[State]) -> (f64, f64) {
    let mut worst: f64 = 0.0;
    let mut least = f64::INFINITY;
    for (k, s) in x.iter().enumerate().skip(1) {
        worst = worst.max(p.bounds.position_violation(s.x, s.y));
        for i in 0..p.obstacles.len() {
            let (d, _) = distance(p, i, k, s.x, s.y);
            least = least.min(d);
            worst = worst.max(required(p, i) - d);
        }
    }
    (worst, least)
}

/// Per-stage violation summed over k (the L1 merit term): at each stage the largest of the
/// obstacle and bound violations, as one slack per stage measures it.
pub fn stage_violation_sum(p: &Problem, x: &[State]) -> f64 {
    let mut sum = 0.0;
    for (k, s) in x.iter().enumerate().skip(1) {
        let mut w = p.bounds.position_violation(s.x, s.y);
        for i in 0..p.obstacles.len() {
            let (d, _) = distance(p, i, k, s.x, s.y);
            w = w.max(required(p, i) - d);
        }
        sum += w.max(0.0);
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::rollout;
    use crate::problem::Obstacle;

    fn fd(f: impl Fn(f64) -> f64, x: f64) -> f64 {
        let h = 1e-6;
        (f(x + h) - f(x - h)) / (2.0 * h)
    }

    #[test]
    fn phi_derivatives_match_finite_differences() {
        for d in [-0.04, 0.0, 0.3, 0.5, 0.9, 2.0] {
            let (_, g, h) = phi(d);
            let g_fd = fd(|d| phi(d).0, d);
            let h_fd = fd(|d| phi(d).1, d);
            assert!((g - g_fd).abs() < 1e-5 * (1.0 + g.abs()), "φ′({d}) = {g} vs {g_fd}");
            assert!((h - h_fd).abs() < 1e-5 * (1.0 + h.abs()), "φ″({d}) = {h} vs {h_fd}");
        }
        // The paper's magnitudes that make the literal cost park the robot.
        assert!((60.0 * phi(0.9).1.abs() - 364.0).abs() < 1.0);
        assert_eq!(phi(-0.2).0, f64::INFINITY);
    }

    #[test]
    fn cutoff_is_c1_and_zero_beyond() {
        let p = Potential::Cutoff { distance_m: 0.8 };
        let (v, g, _) = potential(p, 0.8 - 1e-9);
        assert!(v.abs() < 1e-8 && g.abs() < 1e-7, "{v} {g}");
        assert_eq!(potential(p, 0.81), (0.0, 0.0, 0.0));
        // Inside an obstacle it stays finite (and keeps pushing out).
        let (v, g, _) = potential(p, -0.5);
        assert!(v.is_finite() && v > potential(p, -0.05).0 && g < 0.0);
        for d in [0.2, 0.5, 0.79] {
            let g_fd = fd(|d| potential(p, d).0, d);
            assert!((potential(p, d).1 - g_fd).abs() < 1e-5 * (1.0 + g_fd.abs()));
            assert!(potential(p, d).0 > 0.0, "positive below the cutoff");
        }
    }

    #[test]
    fn distance_gradient_matches_finite_differences() {
        let mut p = Problem::paper(State::default(), 5);
        p.robot_radius = 0.05;
        p.obstacles.push(Obstacle { center: [1.0, 0.2], velocity: [0.1, -0.05], radius: 0.1 });
        let (px, py) = (0.4, 0.5);
        let (d, n) = distance(&p, 0, 3, px, py);
        let c = p.obstacles[0].at_time(0.3);
        assert!((d - ((px - c[0]).hypot(py - c[1]) - 0.15)).abs() < 1e-12);
        let gx = fd(|x| distance(&p, 0, 3, x, py).0, px);
        let gy = fd(|y| distance(&p, 0, 3, px, y).0, py);
        assert!((gx - n[0]).abs() < 1e-7 && (gy - n[1]).abs() < 1e-7);
    }

    #[test]
    fn objective_gradient_matches_finite_differences() {
        let n = 6;
        let mut p = Problem::paper(State::new(0.1, -0.1, 0.2), n);
        for k in 0..=n {
            p.x_ref[k] = State::new(0.05 * k as f64, 0.02, 0.1);
        }
        for k in 0..n {
            p.u_ref[k] = Control::new(0.15, 0.05);
        }
        p.obstacles.push(Obstacle { center: [0.9, 0.1], velocity: [-0.1, 0.0], radius: 0.1 });
        p.obstacles.push(Obstacle::fixed(0.3, 0.9, 0.2));
        for potential in [Potential::Literal, Potential::Cutoff { distance_m: 1.0 }] {
            p.potential = potential;
            let u: Vec<Control> = (0..n).map(|k| Control::new(0.1 + 0.01 * k as f64, 0.3 - 0.1 * k as f64)).collect();
            let mut x = Vec::new();
            rollout(p.x0, &u, p.dt, &mut x);
            let (mut gx, mut gu) = (Vec::new(), Vec::new());
            objective_gradient(&p, &x, &u, &mut gx, &mut gu);
            let h = 1e-6;
            for k in 1..=n {
                for j in 0..3 {
                    let mut xp = x.clone();
                    let mut xm = x.clone();
                    let (a, b) = match j {
                        0 => (&mut xp[k].x, &mut xm[k].x),
                        1 => (&mut xp[k].y, &mut xm[k].y),
                        _ => (&mut xp[k].theta, &mut xm[k].theta),
                    };
                    *a += h;
                    *b -= h;
                    let g = (objective(&p, &xp, &u) - objective(&p, &xm, &u)) / (2.0 * h);
                    assert!(
                        (g - gx[k - 1][j]).abs() < 1e-4 * (1.0 + g.abs()),
                        "{potential:?} x[{k}][{j}]: {g} vs {}",
                        gx[k - 1][j]
                    );
                }
            }
            for k in 0..n {
                for j in 0..2 {
                    let mut up = u.clone();
                    let mut um = u.clone();
                    if j == 0 {
                        up[k].v += h;
                        um[k].v -= h;
                    } else {
                        up[k].omega += h;
                        um[k].omega -= h;
                    }
                    let g = (objective(&p, &x, &up) - objective(&p, &x, &um)) / (2.0 * h);
                    assert!((g - gu[k][j]).abs() < 1e-5 * (1.0 + g.abs()));
                }
            }
        }
    }

    #[test]
    fn literal_objective_of_standing_still_beats_driving_through() {
        // The paper's cost taken literally: staying at the start is cheaper than moving along
        // a reference that runs past the obstacles (the "parks forever" fact).
        let n = 20;
        let mut p = Problem::paper(State::default(), n);
        for k in 0..=n {
            p.x_ref[k] = State::new(0.015 * k as f64, 0.0, 0.0);
        }
        p.u_ref = vec![Control::new(0.15, 0.0); n];
        p.obstacles = vec![Obstacle::fixed(1.0, 0.0, 0.1), Obstacle::fixed(2.0, 0.0, 0.1)];
        let mut still = Vec::new();
        rollout(p.x0, &vec![Control::ZERO; n], p.dt, &mut still);
        let mut moving = Vec::new();
        rollout(p.x0, &p.u_ref.clone(), p.dt, &mut moving);
        let j_still = literal_objective(&p, &still, &vec![Control::ZERO; n]);
        let j_move = literal_objective(&p, &moving, &p.u_ref.clone());
        assert!(j_move > j_still, "moving {j_move} vs still {j_still}");
    }
}
