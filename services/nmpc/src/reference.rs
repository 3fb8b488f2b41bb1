//! Paths and references: a polyline with arc length, and time-indexed references sampled
//! along it at the reference speed.

use crate::model::angle_diff;
use crate::problem::{Bounds, Control, Obstacle, State};

/// A polyline with cumulative arc length. Consecutive duplicate points are dropped.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Polyline {
    pts: Vec<[f64; 2]>,
    cum: Vec<f64>,
}

impl Polyline {
    pub fn new(points: &[[f64; 2]]) -> Result<Self, String> {
        let mut p = Self::default();
        for (i, q) in points.iter().enumerate() {
            if !(q[0].is_finite() && q[1].is_finite()) {
                return Err(format!("path point {i} is not finite"));
            }
            p.push(*q);
        }
        if p.pts.is_empty() {
            return Err("a path needs at least one point".into());
        }
        Ok(p)
    }

    pub fn clear(&mut self) {
        self.pts.clear();
        self.cum.clear();
    }

    pub fn push(&mut self, q: [f64; 2]) {
        match self.pts.last() {
            None => {
                self.pts.push(q);
                self.cum.push(0.0);
            }
            Some(last) => {
                let d = (q[0] - last[0]).hypot(q[1] - last[1]);
                if d > 1e-9 {
                    let s = self.cum[self.cum.len() - 1] + d;
                    self.pts.push(q);
                    self.cum.push(s);
                }
            }
        }
    }

    pub fn points(&self) -> &[[f64; 2]] {
        &self.pts
    }

    pub fn length(&self) -> f64 {
        self.cum.last().copied().unwrap_or(0.0)
    }

    pub fn end(&self) -> [f64; 2] {
        self.pts.last().copied().unwrap_or([0.0, 0.0])
    }

    /// Arc length at vertex `i`.
    pub fn vertex_s(&self, i: usize) -> f64 {
        self.cum[i]
    }

    /// Point and unit tangent at arc length `s` (clamped to the line). A single point has
    /// the tangent `fallback`.
    pub fn at(&self, s: f64, fallback: [f64; 2]) -> ([f64; 2], [f64; 2]) {
        if self.pts.len() < 2 {
            return (self.end(), fallback);
        }
        let s = s.clamp(0.0, self.length());
        let seg = (self.cum.partition_point(|&c| c <= s).max(1) - 1).min(self.pts.len() - 2);
        let (a, b) = (self.pts[seg], self.pts[seg + 1]);
        let len = self.cum[seg + 1] - self.cum[seg];
        let t = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let f = s - self.cum[seg];
        ([a[0] + t[0] * f, a[1] + t[1] * f], t)
    }

    /// Arc length of the point nearest to `p` among arc lengths in `[s_lo, s_hi]`.
    pub fn project(&self, p: [f64; 2], s_lo: f64, s_hi: f64) -> f64 {
        if self.pts.len() < 2 {
            return 0.0;
        }
        let (s_lo, s_hi) = (s_lo.max(0.0), s_hi.min(self.length()));
        let mut best = (f64::INFINITY, s_lo.clamp(0.0, self.length()));
        for seg in 0..self.pts.len() - 1 {
            let (c0, c1) = (self.cum[seg], self.cum[seg + 1]);
            if c1 < s_lo || c0 > s_hi {
                continue;
            }
            let (a, b) = (self.pts[seg], self.pts[seg + 1]);
            let len = c1 - c0;
            let t = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
            let f = ((p[0] - a[0]) * t[0] + (p[1] - a[1]) * t[1]).clamp((s_lo - c0).max(0.0), (s_hi - c0).min(len));
            let q = [a[0] + t[0] * f, a[1] + t[1] * f];
            let d = (p[0] - q[0]).hypot(p[1] - q[1]);
            if d < best.0 {
                best = (d, c0 + f);
            }
        }
        best.1
    }
}

/// Fills `x_ref` (N + 1) and `u_ref` (N) by moving along `line` from arc length `start` at
/// `speed`, stopping at its end. Headings follow the line (the end takes `goal_heading`),
/// unwrapped to stay continuous from `heading_now`; `v^r` is the speed along the line,
/// `ω^r` the heading change per step, both clamped to the bounds.
#[allow(clippy::too_many_arguments)]
pub fn fill_reference(
    line: &Polyline,
    start: f64,
    speed: f64,
    dt: f64,
    n: usize,
    heading_now: f64,
    goal_heading: f64,
    bounds: &Bounds,
    x_ref: &mut Vec<State>,
    u_ref: &mut Vec<Control>,
) {
    x_ref.clear();
    u_ref.clear();
    let fallback = [goal_heading.cos(), goal_heading.sin()];
    let len = line.length();
    let mut prev_theta = heading_now;
    let mut prev_s = start.min(len);
    for k in 0..=n {
        let s = (start + speed * dt * k as f64).min(len);
        let (p, t) = line.at(s, fallback);
        let raw = if s >= len - 1e-9 { goal_heading } else { t[1].atan2(t[0]) };
        let theta = prev_theta + angle_diff(raw, prev_theta);
        if k > 0 {
            let v = ((s - prev_s) / dt).clamp(-bounds.v_max, bounds.v_max);
            let w = ((theta - prev_theta) / dt).clamp(-bounds.omega_max, bounds.omega_max);
            u_ref.push(Control::new(v, w));
        }
        x_ref.push(State::new(p[0], p[1], theta));
        prev_theta = theta;
        prev_s = s;
    }
}

/// A pure-pursuit path follower rolled out along `line` from `x0` with the model itself:
/// `u_ref` (N) and the headings of `x_ref` (N + 1, `x_ref[0] = x0`) are what the robot
/// needs to drive along the line, turning included (so the control weight B does not make
/// the NMPC lazy to turn); the positions of `x_ref[1..]` are the line's points where the
/// follower is (its projections), so that the reference never cuts a corner of the line
/// into an obstacle's margin. Each step aims at the point `lookahead` beyond the nearest
/// point of the line; `ω = 2 v_ref sin α / distance` (clamped), `v = v_ref cos α` (0 when
/// the target is behind: it turns in place), slowing down over the last `lookahead` to the
/// end, and standing still within `stop` of the end.
#[allow(clippy::too_many_arguments)]
pub fn follow_line(
    line: &Polyline,
    x0: State,
    speed: f64,
    lookahead: f64,
    stop: f64,
    dt: f64,
    n: usize,
    bounds: &Bounds,
    keep: Option<Keep<'_>>,
    x_ref: &mut Vec<State>,
    u_ref: &mut Vec<Control>,
) {
    x_ref.clear();
    u_ref.clear();
    x_ref.push(x0);
    let len = line.length();
    let end = line.end();
    let fallback = [x0.theta.cos(), x0.theta.sin()];
    let mut s = x0;
    let mut sigma = line.project(s.position(), 0.0, lookahead.max(0.5));
    for k in 0..n {
        sigma = line.project(s.position(), sigma - 0.05, sigma + 0.1 + speed * dt);
        let (target, _) = line.at((sigma + lookahead).min(len), fallback);
        let (dx, dy) = (target[0] - s.x, target[1] - s.y);
        let dist = dx.hypot(dy);
        let to_end = (end[0] - s.x).hypot(end[1] - s.y);
        let slow = (to_end / lookahead.max(1e-3)).min(1.0);
        let mut u = if to_end <= stop || dist < 1e-9 {
            Control::ZERO
        } else {
            let alpha = angle_diff(dy.atan2(dx), s.theta);
            let v = speed * alpha.cos().max(0.0) * slow;
            let w = 2.0 * speed * alpha.sin() / dist.max(1e-3);
            bounds.clamp_control(Control::new(v, w))
        };
        if let Some(keep) = &keep
            && let Some(dir) = keep.slide(s, u, k, dt, [dx, dy])
        {
            // About to enter an obstacle's margin: turn along it (in place while the
            // heading is far off), as the NMPC's constraints would make the robot do.
            let alpha = angle_diff(dir, s.theta);
            let v = speed * alpha.cos().max(0.0).powi(2) * slow;
            u = bounds.clamp_control(Control::new(v, alpha / dt));
        }
        s = crate::model::step(s, u, dt);
        u_ref.push(u);
        let on = line.project(s.position(), sigma - 0.05, sigma + 0.1 + speed * dt);
        let (q, _) = line.at(on, fallback);
        x_ref.push(State::new(q[0], q[1], s.theta));
    }
}

/// What [`follow_line`] keeps clear of: the obstacles (positions now, constant velocity)
/// and the distance to keep from their surfaces (`d_safe` + robot radius + margin).
#[derive(Debug, Clone, Copy)]
pub struct Keep<'a> {
    pub obstacles: &'a [Obstacle],
    pub distance: f64,
}

impl Keep<'_> {
    /// When the step `u` from `s` (step `k`) would bring the robot closer to an obstacle
    /// and inside the kept distance: the heading along that obstacle's boundary on the side
    /// of `towards`.
    fn slide(&self, s: State, u: Control, k: usize, dt: f64, towards: [f64; 2]) -> Option<f64> {
        let next = crate::model::step(s, u, dt);
        let t = (k + 1) as f64 * dt;
        let mut worst: Option<(f64, [f64; 2])> = None;
        for o in self.obstacles {
            let c = o.at_time(t);
            let d_next = (next.x - c[0]).hypot(next.y - c[1]) - o.radius;
            let d_now = (s.x - c[0]).hypot(s.y - c[1]) - o.radius;
            if d_next < self.distance && d_next < d_now && worst.is_none_or(|(d, _)| d_next < d) {
                worst = Some((d_next, c));
            }
        }
        let (_, c) = worst?;
        let (nx, ny) = (s.x - c[0], s.y - c[1]);
        let r = nx.hypot(ny).max(1e-9);
        let (nx, ny) = (nx / r, ny / r);
        let along = if -ny * towards[0] + nx * towards[1] >= 0.0 { [-ny, nx] } else { [ny, -nx] };
        Some(along[1].atan2(along[0]))
    }
}

/// The reference of a run: from the start pose along the waypoints to the goal at `speed`,
/// sampled every `dt` from time 0 (N + 1 states, N controls).
pub fn reference_from_waypoints(
    start: State,
    waypoints: &[[f64; 2]],
    goal: State,
    speed: f64,
    dt: f64,
    n: usize,
    bounds: &Bounds,
) -> Result<(Vec<State>, Vec<Control>), String> {
    let mut pts = vec![start.position()];
    pts.extend_from_slice(waypoints);
    pts.push(goal.position());
    let line = Polyline::new(&pts)?;
    let (mut x, mut u) = (Vec::new(), Vec::new());
    fill_reference(&line, 0.0, speed, dt, n, start.theta, goal.theta, bounds, &mut x, &mut u);
    Ok((x, u))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_moves_at_speed_and_stops_at_the_goal() {
        let (x, u) = reference_from_waypoints(
            State::default(),
            &[[0.3, 0.0], [0.3, 0.3]],
            State::new(0.0, 0.3, std::f64::consts::PI),
            0.15,
            0.1,
            70,
            &Bounds::default(),
        )
        .unwrap();
        assert_eq!((x.len(), u.len()), (71, 70));
        assert!((x[10].x - 0.15).abs() < 1e-12 && x[10].y == 0.0 && x[10].theta == 0.0);
        // After the corner at 0.3 m it goes up (+y), heading π/2.
        assert!((x[30].x - 0.3).abs() < 1e-12 && (x[30].y - 0.15).abs() < 1e-12);
        assert!((x[30].theta - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // Total length 0.9 m: at 6 s it has arrived and stays; v^r = 0 from then on.
        let last = x[70];
        assert!(last.x.abs() < 1e-12 && (last.y - 0.3).abs() < 1e-12 && last.theta == std::f64::consts::PI);
        assert!(u[59].v > 0.1 && u[60].v == 0.0 && u[69].v == 0.0);
        assert!(u.iter().all(|c| c.v.abs() <= 0.15 + 1e-12 && c.omega.abs() <= 0.8 + 1e-12));
    }

    #[test]
    fn follower_converges_onto_the_line_and_stops_at_its_end() {
        let line = Polyline::new(&[[0.0, 0.3], [1.0, 0.3]]).unwrap();
        let (mut x, mut u) = (Vec::new(), Vec::new());
        let b = Bounds::default();
        follow_line(&line, State::default(), 0.15, 0.1, 0.02, 0.1, 120, &b, None, &mut x, &mut u);
        assert_eq!((x.len(), u.len()), (121, 120));
        // Headings are the model's roll-out; positions lie on the line.
        let mut s = x[0];
        for k in 0..120 {
            s = crate::model::step(s, u[k], 0.1);
            assert_eq!(s.theta, x[k + 1].theta);
            assert!(line.project(x[k + 1].position(), 0.0, 1.0) >= 0.0 && (x[k + 1].y - 0.3).abs() < 1e-12);
        }
        assert!(u.iter().all(|c| c.v.abs() <= 0.15 && c.omega.abs() <= 0.8));
        let mid = x.iter().find(|s| s.x > 0.6).unwrap();
        assert!(mid.theta.abs() < 0.05, "aligned with the line by x = 0.6: {mid:?}");
        let last = x[120];
        assert!((last.x - 1.0).hypot(last.y - 0.3) < 0.03, "stopped at the end: {last:?}");
        assert!(u[119].v.abs() < 1e-3);
    }

    #[test]
    fn projection_stays_in_its_window() {
        let line = Polyline::new(&[[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]).unwrap();
        assert!((line.project([1.0, 0.3], 0.0, 6.0) - 1.0).abs() < 1e-12);
        // (1.9, 1.9) is nearest to s = 3.9, but the window stops at s = 3.
        assert!((line.project([1.9, 1.9], 0.0, 6.0) - 3.9).abs() < 1e-12);
        assert!((line.project([1.9, 1.9], 0.0, 3.0) - 3.0).abs() < 1e-12);
        let (p, t) = line.at(3.0, [1.0, 0.0]);
        assert_eq!((p, t), ([2.0, 1.0], [0.0, 1.0]));
        assert!(Polyline::new(&[[f64::NAN, 0.0]]).is_err());
    }
}
