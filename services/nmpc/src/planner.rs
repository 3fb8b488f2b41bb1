//! The reference replanner: bends the path around the tracked obstacles, on the side that
//! deviates least, and says when no side is passable (a blocked corridor).
//!
//! Along the path, from the robot's progress over `lookahead_m`, every `resolution_m`, it
//! works with lateral offsets `e` (left of the path positive). Each obstacle, inflated to
//! `r + robot_radius + d_safe + margin`, covers an interval of offsets at the samples beside
//! it; overlapping inflated discs form groups. A group that covers the path itself must be
//! passed on the left (`e ≥` its upper edge) or the right (`e ≤` its lower edge); a group
//! beside the path is passed on the path's side. Every assignment of sides to the blocking
//! groups (up to [`MAX_ENUMERATED`], beyond that each group alone) is checked against the
//! workspace and scored by `∫ e² ds`, the quantity the path-RMSE measures; the offsets are
//! the least ones allowed, with their slope limited to `slope` so that the unicycle can
//! follow them. Keeping a group's previous side costs nothing, changing it needs a gain of
//! `hysteresis`; a group the robot is already beside keeps its side. No feasible assignment,
//! or an occupied goal, is [`Plan::Blocked`].
//!
//! This considers passing each group on either side of the path, not paths that wind
//! around groups; the NMPC's constraints, not the planner, keep the robot safe.

use crate::problem::{Bounds, Obstacle};
use crate::reference::Polyline;

/// Side assignments are enumerated exhaustively up to this many blocking groups.
pub const MAX_ENUMERATED: usize = 8;

/// The replanner's settings: the `[planner]` section of the NMPC's config.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlannerSettings {
    /// Planned clearance beyond `d_safe`: inflation of the planned offsets (m).
    pub margin_m: f64,
    /// Largest lateral slope `|de/ds|` of the planned offsets.
    pub slope: f64,
    pub resolution_m: f64,
    pub lookahead_m: f64,
    /// Relative gain needed to pass a group on the other side than before.
    pub hysteresis: f64,
    /// Least radius (m) of the planned path's bends into valleys (between obstacles, where a
    /// detour starts and ends): a ball of this radius rolled along the offsets fills what
    /// the robot could only take by turning on the spot.
    pub bend_radius_m: f64,
    /// The side preferred when both are about equally good, as with obstacles on the path's
    /// line: a convention (keep right, as in shared aisles), so that what is met later is
    /// expected on the side already taken, instead of the side that a centimetre of
    /// tracking noise favoured when the first obstacle was seen.
    pub preferred_side: Side,
    /// Relative gain needed to pass a group on the other side than `preferred_side`.
    pub preference: f64,
}

impl Default for PlannerSettings {
    fn default() -> Self {
        Self {
            margin_m: 0.02,
            slope: 1.0,
            resolution_m: 0.02,
            lookahead_m: 4.0,
            hysteresis: 0.25,
            bend_radius_m: 0.25,
            preferred_side: Side::Right,
            preference: 0.15,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Left,
    Right,
}

/// What [`Planner::plan`] decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Plan {
    /// The reference ([`Planner::detour`]) is ready; `groups` obstacle groups are passed,
    /// `changed` when a group's side differs from the previous plan (the previous trajectory
    /// is on the wrong side: do not warm-start from it).
    Ready { groups: usize, changed: bool, cost: f64 },
    /// No side of some group is passable within the workspace (at arc length `s`), or the
    /// goal lies within `d_safe` of an obstacle.
    Blocked { s: f64, goal_occupied: bool },
}

#[derive(Debug, Clone, Copy)]
/// A group of overlapping inflated discs; its offsets per sample `j` are `up[g·J + j]` and
/// `lo[g·J + j]` (empty where it is not beside the sample).
struct Group {
    /// It covers the path itself somewhere in the window.
    blocking: bool,
    s_min: f64,
    s_max: f64,
    side: Side,
    locked: Option<Side>,
    remembered: Option<Side>,
}

/// The replanner with its buffers (reused: no allocation once warm).
#[derive(Debug, Default)]
pub struct Planner {
    pub settings: PlannerSettings,
    s: Vec<f64>,
    base: Vec<[f64; 2]>,
    normal: Vec<[f64; 2]>,
    w_lo: Vec<f64>,
    w_hi: Vec<f64>,
    up: Vec<f64>,
    lo: Vec<f64>,
    need_lo: Vec<f64>,
    need_hi: Vec<f64>,
    lim_lo: Vec<f64>,
    lim_hi: Vec<f64>,
    e: Vec<f64>,
    scratch: Vec<f64>,
    ball: Vec<f64>,
    blocking: Vec<usize>,
    radius: Vec<f64>,
    beside: Vec<bool>,
    parent: Vec<usize>,
    group_of: Vec<usize>,
    groups: Vec<Group>,
    memory: Vec<(f64, f64, Side)>,
    detour: Polyline,
}

impl Planner {
    pub fn new(settings: PlannerSettings) -> Self {
        Self { settings, ..Self::default() }
    }

    /// Forgets previous side choices.
    pub fn reset(&mut self) {
        self.memory.clear();
    }

    /// The planned reference line, from the robot's progress onwards.
    pub fn detour(&self) -> &Polyline {
        &self.detour
    }

    /// Plans along `path` from arc length `s0` (the robot's progress; the robot is at
    /// `robot`) around `obstacles` (their current positions) with `clearance` = `d_safe +
    /// robot_radius`, inside `bounds`.
    pub fn plan(
        &mut self,
        path: &Polyline,
        s0: f64,
        robot: [f64; 2],
        obstacles: &[Obstacle],
        clearance: f64,
        bounds: &Bounds,
    ) -> Plan {
        let st = self.settings;
        let len = path.length();
        let s0 = s0.clamp(0.0, len);
        let s_end = (s0 + st.lookahead_m).min(len);
        let j_count = (((s_end - s0) / st.resolution_m).ceil() as usize + 1).max(2);
        let h = (s_end - s0) / (j_count - 1) as f64;
        let goal = path.end();
        for o in obstacles {
            if (goal[0] - o.center[0]).hypot(goal[1] - o.center[1]) - o.radius < clearance {
                self.detour.clear();
                self.detour.push(robot);
                return Plan::Blocked { s: len, goal_occupied: true };
            }
        }

        // Samples: base point, normal, workspace interval of offsets.
        self.s.clear();
        self.base.clear();
        self.normal.clear();
        self.w_lo.clear();
        self.w_hi.clear();
        for j in 0..j_count {
            let s = s0 + h * j as f64;
            let (p, t) = path.at(s, [1.0, 0.0]);
            let n = [-t[1], t[0]];
            let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
            for (pc, nc, min, max) in
                [(p[0], n[0], bounds.x_min, bounds.x_max), (p[1], n[1], bounds.y_min, bounds.y_max)]
            {
                if nc.abs() > 1e-12 {
                    let (a, b) = ((min - pc) / nc, (max - pc) / nc);
                    lo = lo.max(a.min(b));
                    hi = hi.min(a.max(b));
                } else if pc < min || pc > max {
                    (lo, hi) = (f64::INFINITY, f64::NEG_INFINITY);
                }
            }
            self.s.push(s);
            self.base.push(p);
            self.normal.push(n);
            self.w_lo.push(lo);
            self.w_hi.push(hi);
        }
        let e_robot = {
            let (p, n) = (self.base[0], self.normal[0]);
            (robot[0] - p[0]) * n[0] + (robot[1] - p[1]) * n[1]
        };

        // Group the inflated discs that lie beside the window.
        self.radius.clear();
        self.parent.clear();
        for (i, o) in obstacles.iter().enumerate() {
            self.radius.push(o.radius + clearance + st.margin_m);
            self.parent.push(i);
        }
        // Only discs beside the window join groups: a wall behind the robot must not tie the
        // walls on its left and right into one obstacle to be passed on one side.
        self.beside.clear();
        for (i, o) in obstacles.iter().enumerate() {
            let r = self.radius[i];
            self.beside.push((0..j_count).any(|j| {
                let (p, n) = (self.base[j], self.normal[j]);
                let (dx, dy) = (o.center[0] - p[0], o.center[1] - p[1]);
                (dx * n[1] - dy * n[0]).abs() < r
            }));
        }
        for i in 0..obstacles.len() {
            for k in i + 1..obstacles.len() {
                if !(self.beside[i] && self.beside[k]) {
                    continue;
                }
                let (a, b) = (obstacles[i].center, obstacles[k].center);
                if (a[0] - b[0]).hypot(a[1] - b[1]) < self.radius[i] + self.radius[k] {
                    let (ri, rk) = (find(&mut self.parent, i), find(&mut self.parent, k));
                    self.parent[ri.max(rk)] = ri.min(rk);
                }
            }
        }
        self.groups.clear();
        self.group_of.clear();
        self.group_of.resize(obstacles.len(), usize::MAX);
        self.up.clear();
        self.lo.clear();
        for i in 0..obstacles.len() {
            let root = find(&mut self.parent, i);
            let g = if self.group_of[root] != usize::MAX {
                self.group_of[root]
            } else {
                self.groups.push(Group {
                    blocking: false,
                    s_min: f64::INFINITY,
                    s_max: f64::NEG_INFINITY,
                    side: Side::Left,
                    locked: None,
                    remembered: None,
                });
                self.up.extend(std::iter::repeat_n(f64::NEG_INFINITY, j_count));
                self.lo.extend(std::iter::repeat_n(f64::INFINITY, j_count));
                self.group_of[root] = self.groups.len() - 1;
                self.groups.len() - 1
            };
            self.group_of[i] = g;
            let (c, r) = (obstacles[i].center, self.radius[i]);
            for j in 0..j_count {
                let (p, n) = (self.base[j], self.normal[j]);
                let t = [n[1], -n[0]];
                let (dx, dy) = (c[0] - p[0], c[1] - p[1]);
                let a = dx * t[0] + dy * t[1];
                if a.abs() >= r {
                    continue;
                }
                let l = dx * n[0] + dy * n[1];
                let half = (r * r - a * a).sqrt();
                let idx = g * j_count + j;
                self.up[idx] = self.up[idx].max(l + half);
                self.lo[idx] = self.lo[idx].min(l - half);
                let gr = &mut self.groups[g];
                gr.s_min = gr.s_min.min(self.s[j]);
                gr.s_max = gr.s_max.max(self.s[j]);
            }
        }
        for (g, gr) in self.groups.iter_mut().enumerate() {
            let (up, lo) = (&self.up[g * j_count..(g + 1) * j_count], &self.lo[g * j_count..(g + 1) * j_count]);
            gr.blocking = (0..j_count).any(|j| lo[j] < 0.0 && up[j] > 0.0);
            // Beside the path: pass it on the path's side.
            if !gr.blocking {
                let below = (0..j_count).all(|j| up[j] <= 0.0);
                gr.side = if below { Side::Left } else { Side::Right };
            }
            // The robot beside the group keeps its side.
            if gr.blocking && lo[0] <= up[0] {
                let tol = 0.02;
                if e_robot >= up[0] - tol {
                    gr.locked = Some(Side::Left);
                } else if e_robot <= lo[0] + tol {
                    gr.locked = Some(Side::Right);
                }
            }
            gr.remembered = self
                .memory
                .iter()
                .find(|(a, b, _)| *a <= gr.s_max + st.resolution_m && *b >= gr.s_min - st.resolution_m)
                .map(|m| m.2);
        }

        // Choose the sides of the blocking groups.
        self.blocking.clear();
        self.blocking.extend((0..self.groups.len()).filter(|&g| self.groups[g].blocking));
        let nb = self.blocking.len();
        let mut best: Option<(f64, u64)> = None;
        let mut first_blocked_s = s0;
        if nb <= MAX_ENUMERATED {
            for mask in 0..(1u64 << nb) {
                match self.evaluate(mask, j_count, h) {
                    Ok(Some(c)) if best.is_none_or(|(bc, _)| c < bc) => best = Some((c, mask)),
                    Ok(_) => {}
                    Err(s) => first_blocked_s = s,
                }
            }
        } else {
            // Each group on its own better side given the sides chosen before it.
            let mut mask = 0u64;
            for b in 0..nb {
                let left = self.evaluate(mask & !(1 << b), j_count, h).ok().flatten();
                let right = self.evaluate(mask | (1 << b), j_count, h).ok().flatten();
                if right.unwrap_or(f64::INFINITY) < left.unwrap_or(f64::INFINITY) {
                    mask |= 1 << b;
                }
            }
            match self.evaluate(mask, j_count, h) {
                Ok(Some(c)) => best = Some((c, mask)),
                Ok(None) => {}
                Err(s) => first_blocked_s = s,
            }
        }
        let Some((cost, mask)) = best else {
            self.detour.clear();
            self.detour.push(robot);
            return Plan::Blocked { s: first_blocked_s, goal_occupied: false };
        };
        // Re-evaluate the winner (the buffers hold the last candidate) and publish it.
        self.assign(mask);
        if self.profile(j_count, h, true).is_err() {
            return Plan::Blocked { s: first_blocked_s, goal_occupied: false };
        }
        let mut changed = false;
        self.memory.clear();
        for &g in &self.blocking {
            let gr = self.groups[g];
            changed |= gr.remembered != Some(gr.side);
            self.memory.push((gr.s_min, gr.s_max, gr.side));
        }
        self.detour.clear();
        for j in 0..j_count {
            let (p, n, e) = (self.base[j], self.normal[j], self.e[j]);
            self.detour.push([p[0] + e * n[0], p[1] + e * n[1]]);
        }
        for i in 0..path.points().len() {
            if path.vertex_s(i) > s_end + 1e-9 {
                self.detour.push(path.points()[i]);
            }
        }
        Plan::Ready { groups: nb, changed, cost }
    }

    /// The path itself from arc length `s0` as the reference, not bent: for a route the
    /// route planner laid out around the obstacles already, where the bending's model (one
    /// side per group, slope and bend limits along the path's normal) finds no passable
    /// side although the route keeps `d_safe` (it winds closer between groups than a single
    /// offset profile can).
    pub fn follow(&mut self, path: &Polyline, s0: f64, robot: [f64; 2]) {
        self.memory.clear();
        self.detour.clear();
        self.detour.push(robot);
        let s0 = s0.clamp(0.0, path.length());
        self.detour.push(path.at(s0, [1.0, 0.0]).0);
        for i in 0..path.points().len() {
            if path.vertex_s(i) > s0 + 1e-9 {
                self.detour.push(path.points()[i]);
            }
        }
    }

    fn assign(&mut self, mask: u64) {
        for (b, &g) in self.blocking.iter().enumerate() {
            self.groups[g].side = if mask >> b & 1 == 0 { Side::Left } else { Side::Right };
        }
    }

    /// Cost of a side assignment (`None`: it contradicts a locked side), `Err(s)` when it is
    /// infeasible at arc length `s`.
    fn evaluate(&mut self, mask: u64, j_count: usize, h: f64) -> Result<Option<f64>, f64> {
        self.assign(mask);
        let cost = self.profile(j_count, h, false)?;
        let mut factor = 1.0;
        for &g in &self.blocking {
            let gr = self.groups[g];
            if gr.locked.is_some_and(|l| l != gr.side) {
                return Ok(None);
            }
            if gr.remembered.is_some_and(|r| r != gr.side) {
                factor *= 1.0 + self.settings.hysteresis;
            }
            if gr.side != self.settings.preferred_side {
                factor *= 1.0 + self.settings.preference;
            }
        }
        Ok(Some(cost * factor + 1e-12 * (factor - 1.0)))
    }

    /// Builds the offsets `e` for the current side assignment (valleys rounded when `round`:
    /// only for the one chosen, the choice itself compares the unrounded ones); `Err(s)`
    /// when infeasible at arc length `s`, else the cost `∫ e² ds`.
    fn profile(&mut self, j_count: usize, h: f64, round: bool) -> Result<f64, f64> {
        self.need_lo.clear();
        self.need_hi.clear();
        self.need_lo.extend_from_slice(&self.w_lo);
        self.need_hi.extend_from_slice(&self.w_hi);
        self.lim_lo.clear();
        self.lim_lo.resize(j_count, f64::NEG_INFINITY);
        self.lim_hi.clear();
        self.lim_hi.resize(j_count, f64::INFINITY);
        for (g, gr) in self.groups.iter().enumerate() {
            let (up, lo) = (&self.up[g * j_count..(g + 1) * j_count], &self.lo[g * j_count..(g + 1) * j_count]);
            for j in 0..j_count {
                if lo[j] > up[j] {
                    continue;
                }
                // A group beside the path (not across it anywhere) is passed on the path's
                // side wherever it is: a large one (a wall round a corner) can lie below the
                // path at one place and above it at another.
                let side = if gr.blocking {
                    gr.side
                } else if up[j] <= 0.0 {
                    Side::Left
                } else {
                    Side::Right
                };
                match side {
                    Side::Left => self.lim_lo[j] = self.lim_lo[j].max(up[j]),
                    Side::Right => self.lim_hi[j] = self.lim_hi[j].min(lo[j]),
                }
            }
        }
        for j in 0..j_count {
            let (a, b) = (self.lim_lo[j], self.lim_hi[j]);
            if a > b || a > self.need_hi[j] || b < self.need_lo[j] {
                return Err(self.s[j]);
            }
        }
        // Slope-limited envelopes: the least k-Lipschitz majorant of the lower limits and the
        // greatest minorant of the upper ones.
        let k = self.settings.slope * h;
        self.need_lo.clear();
        self.need_lo.extend_from_slice(&self.lim_lo);
        self.need_hi.clear();
        self.need_hi.extend_from_slice(&self.lim_hi);
        for j in 1..j_count {
            self.need_lo[j] = self.need_lo[j].max(self.need_lo[j - 1] - k);
            self.need_hi[j] = self.need_hi[j].min(self.need_hi[j - 1] + k);
        }
        for j in (0..j_count - 1).rev() {
            self.need_lo[j] = self.need_lo[j].max(self.need_lo[j + 1] - k);
            self.need_hi[j] = self.need_hi[j].min(self.need_hi[j + 1] + k);
        }
        self.e.clear();
        for j in 0..j_count {
            let (lo, hi) = if self.need_lo[j] <= self.need_hi[j] {
                (self.need_lo[j], self.need_hi[j])
            } else {
                (self.lim_lo[j], self.lim_hi[j])
            };
            self.e.push(0.0f64.clamp(lo, hi));
        }
        // Round the valleys: close the left and the right part of the offsets with a ball.
        let rho = self.settings.bend_radius_m;
        if round && rho > 0.0 {
            self.need_lo.clear();
            self.need_lo.extend(self.e.iter().map(|e| e.max(0.0)));
            self.need_hi.clear();
            self.need_hi.extend(self.e.iter().map(|e| (-e).max(0.0)));
            close(&mut self.need_lo, &mut self.scratch, &mut self.ball, rho, h);
            close(&mut self.need_hi, &mut self.scratch, &mut self.ball, rho, h);
            for j in 0..j_count {
                self.e[j] = (self.need_lo[j] - self.need_hi[j]).clamp(self.lim_lo[j], self.lim_hi[j]);
            }
        }
        let mut cost = 0.0;
        for j in 0..j_count {
            let e = self.e[j].clamp(self.w_lo[j], self.w_hi[j].max(self.w_lo[j]));
            self.e[j] = e;
            cost += e * e * if j == 0 || j == j_count - 1 { 0.5 * h } else { h };
        }
        Ok(cost)
    }
}

/// Morphological closing of `f ≥ 0` (samples `h` apart) from above with a ball of radius
/// `rho`: the least function ≥ f whose graph a ball of that radius can touch from above
/// everywhere. `tmp` and `ball` are buffers.
fn close(f: &mut [f64], tmp: &mut Vec<f64>, ball: &mut Vec<f64>, rho: f64, h: f64) {
    let n = f.len();
    // Where f = 0 more than two ball widths from its support, the closing is 0 too.
    let (Some(first), Some(last)) = (f.iter().position(|v| *v > 0.0), f.iter().rposition(|v| *v > 0.0)) else {
        return;
    };
    let w = ((rho / h).floor() as usize).min(n.saturating_sub(1));
    let (lo, hi) = (first.saturating_sub(2 * w), (last + 2 * w).min(n - 1));
    ball.clear();
    ball.extend((0..=w).map(|i| (rho * rho - (i as f64 * h).powi(2)).max(0.0).sqrt()));
    // Heights of the lowest ball centres above each sample (dilation) …
    tmp.clear();
    tmp.resize(n, 0.0);
    for j in lo..=hi {
        let (a, b) = (j.saturating_sub(w), (j + w).min(n - 1));
        tmp[j] = (a..=b).map(|i| f[i] + ball[i.abs_diff(j)]).fold(f64::NEG_INFINITY, f64::max);
    }
    // … and the lower envelope of those balls (erosion).
    for j in lo..=hi {
        let (a, b) = (j.saturating_sub(w).max(lo), (j + w).min(hi));
        f[j] = (a..=b).map(|i| tmp[i] - ball[i.abs_diff(j)]).fold(f64::INFINITY, f64::min);
    }
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line() -> Polyline {
        Polyline::new(&[[0.0, 0.0], [4.0, 0.0]]).unwrap()
    }

    fn plan(pl: &mut Planner, robot: [f64; 2], obstacles: &[Obstacle], bounds: &Bounds) -> Plan {
        let s = robot[0].clamp(0.0, 4.0);
        pl.plan(&line(), s, robot, obstacles, 0.5, bounds)
    }

    /// Lateral offset of the detour at x.
    fn offset_at(pl: &Planner, x: f64) -> f64 {
        let pts = pl.detour().points();
        let i = pts.iter().position(|p| p[0] >= x).unwrap();
        pts[i][1]
    }

    #[test]
    fn the_detour_keeps_the_margin_and_ends_at_the_goal() {
        let obstacles =
            [Obstacle::fixed(1.0, 0.0, 0.1), Obstacle::fixed(2.0, 0.0, 0.1), Obstacle::fixed(3.0, 0.0, 0.1)];
        let mut pl = Planner::new(PlannerSettings::default());
        let r = plan(&mut pl, [0.0, 0.0], &obstacles, &Bounds::default());
        assert!(matches!(r, Plan::Ready { groups: 1, .. }), "{r:?}");
        let need = 0.1 + 0.5 + pl.settings.margin_m - 1e-9;
        for p in pl.detour().points() {
            for o in &obstacles {
                assert!((p[0] - o.center[0]).hypot(p[1] - o.center[1]) >= need, "{p:?} too close to {o:?}");
            }
        }
        assert_eq!(pl.detour().end(), [4.0, 0.0]);
        assert_eq!(pl.detour().points()[0], [0.0, 0.0]);
    }

    #[test]
    fn it_passes_on_the_side_that_deviates_less() {
        let mut pl = Planner::new(PlannerSettings::default());
        let r = plan(&mut pl, [0.0, 0.0], &[Obstacle::fixed(2.0, 0.2, 0.1)], &Bounds::default());
        assert!(matches!(r, Plan::Ready { groups: 1, .. }));
        assert!(offset_at(&pl, 2.0) < -0.4, "below: {}", offset_at(&pl, 2.0));
        pl.reset();
        plan(&mut pl, [0.0, 0.0], &[Obstacle::fixed(2.0, -0.2, 0.1)], &Bounds::default());
        assert!(offset_at(&pl, 2.0) > 0.4, "above: {}", offset_at(&pl, 2.0));
        // A wall nearby makes the otherwise better side impassable.
        pl.reset();
        let narrow = Bounds { y_min: -0.3, ..Bounds::default() };
        plan(&mut pl, [0.0, 0.0], &[Obstacle::fixed(2.0, 0.2, 0.1)], &narrow);
        assert!(offset_at(&pl, 2.0) > 0.8, "above, the wall is below: {}", offset_at(&pl, 2.0));
    }

    #[test]
    fn a_blocked_corridor_or_an_occupied_goal_is_blocked() {
        let mut pl = Planner::new(PlannerSettings::default());
        let corridor = Bounds { y_min: -0.8, y_max: 0.8, ..Bounds::default() };
        let wall = [Obstacle::fixed(2.0, 0.45, 0.1), Obstacle::fixed(2.0, -0.45, 0.1)];
        let r = plan(&mut pl, [0.0, 0.0], &wall, &corridor);
        assert!(matches!(r, Plan::Blocked { goal_occupied: false, s } if (1.0..2.0).contains(&s)), "{r:?}");
        // One of them steps aside: passable again.
        assert!(matches!(plan(&mut pl, [0.0, 0.0], &wall[..1], &corridor), Plan::Ready { .. }));
        let r = plan(&mut pl, [0.0, 0.0], &[Obstacle::fixed(3.8, 0.1, 0.1)], &Bounds::default());
        assert!(matches!(r, Plan::Blocked { goal_occupied: true, .. }), "{r:?}");
    }

    #[test]
    fn a_side_is_kept_until_the_other_is_clearly_better() {
        let mut pl = Planner::new(PlannerSettings::default());
        let r = plan(&mut pl, [0.0, 0.0], &[Obstacle::fixed(2.0, -0.05, 0.1)], &Bounds::default());
        assert!(matches!(r, Plan::Ready { changed: true, .. }), "a new group");
        assert!(offset_at(&pl, 2.0) > 0.0);
        // Now slightly below is better, but not by the hysteresis: it stays above.
        let r = plan(&mut pl, [0.0, 0.0], &[Obstacle::fixed(2.0, 0.01, 0.1)], &Bounds::default());
        assert!(matches!(r, Plan::Ready { changed: false, .. }), "{r:?}");
        assert!(offset_at(&pl, 2.0) > 0.0);
        // Clearly better below: it switches, and says so.
        let r = plan(&mut pl, [0.0, 0.0], &[Obstacle::fixed(2.0, 0.3, 0.1)], &Bounds::default());
        assert!(matches!(r, Plan::Ready { changed: true, .. }), "{r:?}");
        assert!(offset_at(&pl, 2.0) < 0.0);
    }

    #[test]
    fn beside_an_obstacle_the_robot_keeps_its_side() {
        // The obstacle sits a little above the line (below would be cheaper), but the robot
        // is already passing it above.
        let o = [Obstacle::fixed(1.0, 0.1, 0.1)];
        let mut pl = Planner::new(PlannerSettings::default());
        plan(&mut pl, [0.9, 0.75], &o, &Bounds::default());
        assert!(offset_at(&pl, 1.0) > 0.7, "{}", offset_at(&pl, 1.0));
        pl.reset();
        plan(&mut pl, [0.2, 0.0], &o, &Bounds::default());
        assert!(offset_at(&pl, 1.0) < -0.4, "free to choose: below");
    }
}
