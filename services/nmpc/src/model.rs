//! The unicycle model, explicit Euler: `x⁺ = x + v cos θ Δt`, `y⁺ = y + v sin θ Δt`,
//! `θ⁺ = θ + ω Δt`, and its Jacobians.

use crate::problem::{Control, State};

/// One Euler step.
#[inline]
pub fn step(s: State, u: Control, dt: f64) -> State {
    let (sin, cos) = s.theta.sin_cos();
    State { x: s.x + u.v * cos * dt, y: s.y + u.v * sin * dt, theta: s.theta + u.omega * dt }
}

/// `∂f/∂x` (3×3, row-major) and `∂f/∂u` (3×2) at `(s, u)`.
#[inline]
pub fn jacobians(s: State, u: Control, dt: f64) -> ([[f64; 3]; 3], [[f64; 2]; 3]) {
    let (sin, cos) = s.theta.sin_cos();
    let a = [[1.0, 0.0, -u.v * sin * dt], [0.0, 1.0, u.v * cos * dt], [0.0, 0.0, 1.0]];
    let b = [[cos * dt, 0.0], [sin * dt, 0.0], [0.0, dt]];
    (a, b)
}

/// Rolls `u` out from `x0` into `x` (cleared first; `x[0] = x0`, `N + 1` entries).
pub fn rollout(x0: State, u: &[Control], dt: f64, x: &mut Vec<State>) {
    x.clear();
    x.push(x0);
    let mut s = x0;
    for &uk in u {
        s = step(s, uk, dt);
        x.push(s);
    }
}

/// The exact motion of a unicycle under constant `u` for `t` seconds (arcs, not Euler): what
/// the in-process closed loops integrate, so the controller meets a small model mismatch.
pub fn exact_motion(s: State, u: Control, t: f64) -> State {
    let dtheta = u.omega * t;
    if dtheta.abs() < 1e-9 {
        let (sin, cos) = s.theta.sin_cos();
        return State { x: s.x + u.v * cos * t, y: s.y + u.v * sin * t, theta: s.theta + dtheta };
    }
    let r = u.v / u.omega;
    let theta = s.theta + dtheta;
    State { x: s.x + r * (theta.sin() - s.theta.sin()), y: s.y - r * (theta.cos() - s.theta.cos()), theta }
}

/// `a − b` wrapped into (−π, π].
pub fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    if d > std::f64::consts::PI { d - std::f64::consts::TAU } else { d }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobians_match_finite_differences() {
        let dt = 0.1;
        let s = State::new(0.3, -0.2, 0.7);
        let u = Control::new(0.12, -0.4);
        let (a, b) = jacobians(s, u, dt);
        let h = 1e-6;
        let f = |s: State, u: Control| {
            let n = step(s, u, dt);
            [n.x, n.y, n.theta]
        };
        for j in 0..3 {
            let mut sp = s;
            let mut sm = s;
            match j {
                0 => (sp.x, sm.x) = (s.x + h, s.x - h),
                1 => (sp.y, sm.y) = (s.y + h, s.y - h),
                _ => (sp.theta, sm.theta) = (s.theta + h, s.theta - h),
            }
            let (fp, fm) = (f(sp, u), f(sm, u));
            for i in 0..3 {
                let fd = (fp[i] - fm[i]) / (2.0 * h);
                assert!((fd - a[i][j]).abs() < 1e-8, "A[{i}][{j}] = {} vs {fd}", a[i][j]);
            }
        }
        for j in 0..2 {
            let mut up = u;
            let mut um = u;
            if j == 0 {
                (up.v, um.v) = (u.v + h, u.v - h);
            } else {
                (up.omega, um.omega) = (u.omega + h, u.omega - h);
            }
            let (fp, fm) = (f(s, up), f(s, um));
            for i in 0..3 {
                let fd = (fp[i] - fm[i]) / (2.0 * h);
                assert!((fd - b[i][j]).abs() < 1e-8, "B[{i}][{j}] = {} vs {fd}", b[i][j]);
            }
        }
    }

    #[test]
    fn exact_motion_agrees_with_fine_euler() {
        let s = State::new(1.0, 2.0, 0.3);
        let u = Control::new(0.15, 0.8);
        let mut e = s;
        for _ in 0..100_000 {
            e = step(e, u, 1e-5);
        }
        let a = exact_motion(s, u, 1.0);
        assert!((a.x - e.x).abs() < 1e-6 && (a.y - e.y).abs() < 1e-6 && (a.theta - e.theta).abs() < 1e-9);
        let straight = exact_motion(s, Control::new(0.1, 0.0), 2.0);
        assert!((straight.x - (1.0 + 0.2 * 0.3f64.cos())).abs() < 1e-12);
    }

    #[test]
    fn angle_diff_wraps() {
        assert!((angle_diff(3.1, -3.1) - (6.2 - std::f64::consts::TAU)).abs() < 1e-12);
        assert!((angle_diff(0.5, 0.2) - 0.3).abs() < 1e-12);
    }
}
