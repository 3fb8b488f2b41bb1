//! The route planner: a grid search over what the robot knows, for when bending the path
//! around obstacles ([`crate::planner`]) finds no passable side.
//!
//! The lateral replanner considers passing each obstacle group on either side of the path;
//! it cannot find a route that winds between groups (right of one post, then left of the
//! next, then back) or leaves the path's corridor altogether. This module can: an
//! 8-connected grid over the workspace (every `resolution_m`) searched by A* (the
//! `pathfinding` crate) from the robot to the target, the path moved to the middle of the
//! gaps it passes, shortened by line of sight (segments checked against the obstacles
//! themselves, not the grid), and handed to the lateral replanner as the path it bends
//! along.
//!
//! - Two clearances: the one wanted (`need`: d_safe + the planner's margin) and the least
//!   allowed (`floor`: d_safe, the NMPC's constraint). Cells keeping `need` cost their
//!   length; cells between the two cost up to [`SQUEEZE_COST`] times more, so a gap that
//!   keeps only d_safe is taken when nothing wider is near, not refused. The grid's cells
//!   are `resolution_m` apart and a gap that keeps d_safe by a centimetre may have no cell
//!   centre in it: a cell counts when its centre is within half a cell of keeping `floor`,
//!   the path through such cells is then pushed to the gaps' middle against the obstacles
//!   themselves, and a route that still does not keep `floor` there is no route.
//!
//! - The robot may start inside the inflated zone (pushed there, or an obstacle came
//!   closer): from a cell that is not free, only moves that get no closer to the nearest
//!   surface are allowed, so the route leads out, never deeper in.
//! - A target within `clearance` of an obstacle (the goal occupied) is replaced by the free
//!   cell reachable from the robot that lies nearest to it ([`Route::substitute`]), unless
//!   none is nearer to it than the robot already is.
//! - A free target out of reach is [`RouteError::NoRoute`]: the robot waits where it is
//!   (a person blocking a corridor leaves; driving to the nearest reachable point would
//!   lead into dead ends).

use crate::problem::{Bounds, Obstacle};
use pathfinding::prelude::{astar, bfs_reach};

/// The route planner's settings: the `[route]` section of the NMPC's config.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RouteSettings {
    /// Grid cell size (m).
    pub resolution_m: f64,
    /// While a route is followed, it is searched again this often (s), and replaced when the
    /// new one is `switch_gain` (relative) shorter or the old one is no longer clear.
    pub replan_period_s: f64,
    pub switch_gain: f64,
    /// Grid cells beyond which the resolution is coarsened (bounds the search's cost).
    pub max_cells: usize,
    /// Static obstacles no longer in the estimate are searched around for this long (s)
    /// after last seen ([`crate::memory`]).
    pub memory_s: f64,
    /// Whether a route may pass between settled obstacles at d_safe (the floor) where
    /// `need` cannot be kept; off, every cell must keep `need`. Off by default: see
    /// ARCHITECTURE.md for what it costs today.
    pub squeeze: bool,
}

impl Default for RouteSettings {
    fn default() -> Self {
        Self {
            resolution_m: 0.05,
            replan_period_s: 0.5,
            switch_gain: 0.2,
            max_cells: 160_000,
            memory_s: 30.0,
            squeeze: false,
        }
    }
}

/// A route found by [`Router::route`].
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// From the robot's position to the target (or its substitute).
    pub points: Vec<[f64; 2]>,
    /// Its length (m).
    pub length_m: f64,
    /// The target was occupied: the route ends at the nearest free point reachable instead.
    pub substitute: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RouteError {
    /// No free cell reachable from the robot lies nearer the target than the robot does;
    /// `goal_occupied` when the target itself is not free.
    NoRoute { goal_occupied: bool },
    /// (Inside the search only: the route found passes a gap narrower than the grid let it
    /// seem; [`Router::route`] searches again without such gaps.)
    Narrower,
}

/// A step through a cell that keeps only `floor` costs this many times its length (one that
/// keeps `need` costs its length; linear between).
pub const SQUEEZE_COST: f64 = 4.0;
/// Tolerance (m) of the exact checks against `floor` (between points `resolution_m` apart a
/// segment bulges into a disc by at most h²/8r: 0.3 mm for a 5 cm grid and r = 1 m).
const FLOOR_TOLERANCE_M: f64 = 0.001;

/// Extra clearance (m) of the line-of-sight checks, so that the shortened route passes
/// outside the lateral replanner's inflated discs rather than on their boundary.
const LINE_MARGIN_M: f64 = 0.005;
/// Distance a substitute target must gain on the robot's own distance to the target (m).
const LEAST_GAIN_M: f64 = 0.02;

/// The grid and the search's buffers (reused between calls).
#[derive(Debug, Default)]
pub struct Router {
    pub settings: RouteSettings,
    lo: [f64; 2],
    h: f64,
    nx: usize,
    ny: usize,
    /// Distance of each cell's centre to the nearest obstacle surface (∞ where none is near).
    dist: Vec<f64>,
    need: f64,
    /// The least clearance a route keeps, and the cell-centre clearance a cell needs to count
    /// (half a cell less).
    floor: f64,
    passable: f64,
    /// The target's cell and the clearance it is entered at.
    goal: Option<(Cell, f64)>,
}

type Cell = (u32, u32);

impl Router {
    pub fn new(settings: RouteSettings) -> Self {
        Self { settings, ..Self::default() }
    }

    /// A route from `from` to `target` that keeps `need` (d_safe + the planner's margin)
    /// from every obstacle (current positions) inside `bounds` (robot-centre bounds;
    /// infinite ones are limited to the obstacles' surroundings) where it can, and at least
    /// `goal_need` (d_safe) everywhere. The target is occupied when it lies within
    /// `goal_need` of an obstacle, as the replanner says.
    pub fn route(
        &mut self,
        from: [f64; 2],
        target: [f64; 2],
        obstacles: &[Obstacle],
        need: f64,
        goal_need: f64,
        bounds: &Bounds,
    ) -> Result<Route, RouteError> {
        self.grid(from, target, obstacles, need, bounds);
        self.floor = if self.settings.squeeze { goal_need.min(need) } else { need };
        self.passable = self.floor - 0.5 * self.h;
        match self.search(from, target, obstacles, need, goal_need, bounds) {
            // Through a gap the grid let seem wider than it is: searched again, counting only
            // the cells that keep `floor` themselves.
            Err(RouteError::Narrower) => {
                self.passable = self.floor;
                self.search(from, target, obstacles, need, goal_need, bounds).map_err(|e| match e {
                    RouteError::Narrower => RouteError::NoRoute {
                        goal_occupied: self.surface(target, obstacles) < goal_need || !self.inside(target, bounds),
                    },
                    e => e,
                })
            }
            r => r,
        }
    }

    fn search(
        &mut self,
        from: [f64; 2],
        target: [f64; 2],
        obstacles: &[Obstacle],
        need: f64,
        goal_need: f64,
        bounds: &Bounds,
    ) -> Result<Route, RouteError> {
        let start = self.cell(from);
        let goal_cell = self.cell(target);
        let target_free = self.surface(target, obstacles) >= goal_need && self.inside(target, bounds);
        // The target's own cell is entered at the target's clearance.
        self.goal = target_free.then_some((goal_cell, goal_need));
        let heur = |c: &Cell, g: Cell| {
            let (dx, dy) = (c.0.abs_diff(g.0), c.1.abs_diff(g.1));
            10 * dx.max(dy) + 4 * dx.min(dy)
        };
        let mut found = None;
        if target_free {
            found = astar(&start, |&c| self.moves(c), |c| heur(c, goal_cell), |&c| c == goal_cell);
        }
        let (cells, substitute) = match found {
            Some((cells, _)) => (cells, false),
            // Free but out of reach: no route (the robot waits where it is).
            None if target_free => return Err(RouteError::NoRoute { goal_occupied: false }),
            None => {
                // The nearest reachable free cell to the target, if nearer than the robot.
                let d0 = dist(from, target);
                let best = bfs_reach(start, |&c| self.moves(c).map(|m| m.0))
                    .filter(|&c| self.at(c) >= self.floor)
                    .map(|c| (dist(self.centre(c), target), c))
                    .min_by(|a, b| a.0.total_cmp(&b.0));
                match best {
                    Some((d, c)) if d < d0 - LEAST_GAIN_M && c != start => {
                        let (cells, _) = astar(&start, |&n| self.moves(n), |n| heur(n, c), |&n| n == c)
                            .ok_or(RouteError::NoRoute { goal_occupied: !target_free })?;
                        (cells, true)
                    }
                    _ => return Err(RouteError::NoRoute { goal_occupied: !target_free }),
                }
            }
        };
        let end = if substitute { self.centre(*cells.last().unwrap_or(&start)) } else { target };
        let mut points = Vec::with_capacity(cells.len() + 1);
        let first_free = self.centred(from, &cells, end, obstacles, &mut points);
        // Pushed to the middle, every point past the way out keeps `floor`, or the gap is
        // narrower than the grid let it seem.
        if points[first_free..].iter().any(|&p| self.surface(p, obstacles) < self.floor - FLOOR_TOLERANCE_M) {
            return Err(RouteError::Narrower);
        }
        let points = self.shorten(&points, first_free, obstacles, need + LINE_MARGIN_M);
        let length_m = points.windows(2).map(|w| dist(w[0], w[1])).sum();
        Ok(Route { points, length_m, substitute })
    }

    /// Whether every segment of `points` keeps `need` from every obstacle (the first
    /// `skip` metres excepted: the robot may be leaving the inflated zone there).
    pub fn clear(points: &[[f64; 2]], obstacles: &[Obstacle], need: f64, skip: f64) -> bool {
        let mut s = 0.0;
        for w in points.windows(2) {
            let len = dist(w[0], w[1]);
            if s + len > skip {
                // Only the part past `skip` counts.
                let f = ((skip - s) / len).clamp(0.0, 1.0);
                let a = [w[0][0] + (w[1][0] - w[0][0]) * f, w[0][1] + (w[1][1] - w[0][1]) * f];
                if obstacles.iter().any(|o| segment_distance(a, w[1], o.center) - o.radius < need) {
                    return false;
                }
            }
            s += len;
        }
        true
    }

    fn grid(&mut self, from: [f64; 2], target: [f64; 2], obstacles: &[Obstacle], need: f64, b: &Bounds) {
        // Extent: the bounds, limited to the robot, the target and the obstacles with room
        // to go round them.
        let pad = need + 1.0;
        let mut lo = [from[0].min(target[0]), from[1].min(target[1])];
        let mut hi = [from[0].max(target[0]), from[1].max(target[1])];
        for o in obstacles {
            for k in 0..2 {
                lo[k] = lo[k].min(o.center[k] - o.radius);
                hi[k] = hi[k].max(o.center[k] + o.radius);
            }
        }
        let lo = [(lo[0] - pad).max(b.x_min), (lo[1] - pad).max(b.y_min)];
        let hi = [(hi[0] + pad).min(b.x_max), (hi[1] + pad).min(b.y_max)];
        let mut h = self.settings.resolution_m;
        let count =
            |h: f64| (((hi[0] - lo[0]) / h).floor() as usize + 1) * (((hi[1] - lo[1]) / h).floor() as usize + 1);
        while count(h) > self.settings.max_cells {
            h *= 1.5;
        }
        self.lo = lo;
        self.h = h;
        self.nx = ((hi[0] - lo[0]) / h).floor() as usize + 1;
        self.ny = ((hi[1] - lo[1]) / h).floor() as usize + 1;
        self.need = need;
        self.dist.clear();
        self.dist.resize(self.nx * self.ny, f64::INFINITY);
        // Each obstacle stamps the cells within reach of its inflated disc.
        let reach = need + 2.0 * h;
        for o in obstacles {
            let r = o.radius + reach;
            let i0 = ((o.center[0] - r - lo[0]) / h).floor().max(0.0) as usize;
            let j0 = ((o.center[1] - r - lo[1]) / h).floor().max(0.0) as usize;
            let i1 = (((o.center[0] + r - lo[0]) / h).ceil().max(0.0) as usize).min(self.nx - 1);
            let j1 = (((o.center[1] + r - lo[1]) / h).ceil().max(0.0) as usize).min(self.ny - 1);
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let c = [lo[0] + i as f64 * h, lo[1] + j as f64 * h];
                    let d = dist(c, o.center) - o.radius;
                    let cell = &mut self.dist[j * self.nx + i];
                    if d < *cell {
                        *cell = d;
                    }
                }
            }
        }
    }

    fn cell(&self, p: [f64; 2]) -> Cell {
        let i = ((p[0] - self.lo[0]) / self.h).round().clamp(0.0, (self.nx - 1) as f64);
        let j = ((p[1] - self.lo[1]) / self.h).round().clamp(0.0, (self.ny - 1) as f64);
        (i as u32, j as u32)
    }

    fn centre(&self, c: Cell) -> [f64; 2] {
        [self.lo[0] + c.0 as f64 * self.h, self.lo[1] + c.1 as f64 * self.h]
    }

    fn at(&self, c: Cell) -> f64 {
        self.dist[c.1 as usize * self.nx + c.0 as usize]
    }

    fn free(&self, c: Cell) -> bool {
        self.at(c) >= self.passable
    }

    /// What a step of `base` (10 straight, 14 diagonal) into a cell of clearance `d` costs:
    /// its length where `need` is kept, up to [`SQUEEZE_COST`] times it at `floor`.
    fn step_cost(&self, d: f64, base: u32) -> u32 {
        if d >= self.need {
            return base;
        }
        let band = (self.need - self.passable).max(1e-9);
        let squeeze = ((self.need - d) / band).clamp(0.0, 1.0);
        base + (base as f64 * (SQUEEZE_COST - 1.0) * squeeze).round() as u32
    }

    /// The moves from `c` with their costs: into passable cells, or, from a cell that is
    /// not, into cells no nearer an obstacle. (An iterator, not a collection: the search
    /// expands thousands of cells per call.)
    fn moves(&self, c: Cell) -> impl Iterator<Item = (Cell, u32)> + '_ {
        const STEPS: [(i64, i64); 8] = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)];
        let here = self.at(c);
        let inside = here < self.passable;
        STEPS.iter().filter_map(move |&(di, dj)| {
            let (a, b) = (c.0 as i64 + di, c.1 as i64 + dj);
            if a < 0 || b < 0 || a >= self.nx as i64 || b >= self.ny as i64 {
                return None;
            }
            let n = (a as u32, b as u32);
            let d = self.at(n);
            let goal = self.goal.is_some_and(|(g, need)| g == n && d >= need);
            let base = if di != 0 && dj != 0 { 14 } else { 10 };
            (d >= self.passable || (inside && d >= here) || goal).then_some((n, self.step_cost(d, base)))
        })
    }

    fn surface(&self, p: [f64; 2], obstacles: &[Obstacle]) -> f64 {
        obstacles.iter().map(|o| dist(p, o.center) - o.radius).fold(f64::INFINITY, f64::min)
    }

    fn inside(&self, p: [f64; 2], b: &Bounds) -> bool {
        p[0] >= b.x_min && p[0] <= b.x_max && p[1] >= b.y_min && p[1] <= b.y_max
    }

    /// The cell path as points from `from` to `end` into `out`: the cells still inside the
    /// zone as they are (the way out, its length returned), then the others pushed away
    /// from their nearest surface until `need` is kept or the obstacles on either side
    /// balance (the gap's middle), by at most a cell.
    fn centred(
        &self,
        from: [f64; 2],
        cells: &[Cell],
        end: [f64; 2],
        obstacles: &[Obstacle],
        out: &mut Vec<[f64; 2]>,
    ) -> usize {
        let first_free = cells.iter().position(|&c| self.free(c)).unwrap_or(cells.len()).max(1);
        // cells[0] is the robot's own cell: the route starts at the robot itself.
        out.clear();
        out.push(from);
        out.extend(cells.iter().take(first_free).skip(1).map(|&c| self.centre(c)));
        let way_out = out.len();
        let last = cells.len().saturating_sub(1);
        for (k, &c) in cells.iter().enumerate().skip(first_free) {
            if k == last {
                break;
            }
            let mut p = self.centre(c);
            let origin = p;
            let mut step = 0.25 * self.h;
            for _ in 0..6 {
                let Some((d, away)) = nearest(p, obstacles) else { break };
                if d >= self.need {
                    break;
                }
                let q = [p[0] + away[0] * step.min(self.need - d), p[1] + away[1] * step.min(self.need - d)];
                if dist(q, origin) <= self.h && self.surface(q, obstacles) > d {
                    p = q;
                }
                step *= 0.5;
            }
            out.push(p);
        }
        out.push(end);
        way_out.min(out.len() - 1)
    }

    /// `points` (the way out, `keep` of them, as it is) shortened by line of sight: a
    /// segment replaces the points it skips when it keeps `need`, or, where they keep less,
    /// as much as the least of them (never below `floor`).
    fn shorten(&self, points: &[[f64; 2]], keep: usize, obstacles: &[Obstacle], need: f64) -> Vec<[f64; 2]> {
        let clear = |a: [f64; 2], b: [f64; 2]| {
            obstacles.iter().map(|o| segment_distance(a, b, o.center) - o.radius).fold(f64::INFINITY, f64::min)
        };
        let floor = self.floor - FLOOR_TOLERANCE_M;
        let mut pts: Vec<[f64; 2]> = points[..keep.max(1)].to_vec();
        let rest = &points[keep.max(1)..];
        if rest.is_empty() {
            return pts;
        }
        let mut anchor = *pts.last().unwrap_or(&rest[0]);
        let mut k = 0;
        while k < rest.len() {
            // The furthest point in sight of the anchor at the level of the points between;
            // the next one when none is (a grid corner: a passable cell beside the anchor).
            let mut level = need.min(self.surface(rest[k], obstacles));
            let mut j = k;
            while j + 1 < rest.len() {
                let l = level.min(self.surface(rest[j + 1], obstacles));
                if clear(anchor, rest[j + 1]) < l.max(floor) - FLOOR_TOLERANCE_M {
                    break;
                }
                level = l;
                j += 1;
            }
            anchor = rest[j];
            pts.push(anchor);
            k = j + 1;
        }
        // Then every corner whose neighbours see each other at the level of the two
        // segments it joins goes (the greedy pass leaves short steps where the route grazes
        // an inflated disc).
        let mut i = keep.max(1);
        while i + 1 < pts.len() {
            let level = need.min(clear(pts[i - 1], pts[i])).min(clear(pts[i], pts[i + 1]));
            if clear(pts[i - 1], pts[i + 1]) >= level.max(floor) {
                pts.remove(i);
            } else {
                i += 1;
            }
        }
        pts
    }
}

/// The clearance of `p` to its nearest obstacle's surface and the unit direction away from
/// that obstacle.
fn nearest(p: [f64; 2], obstacles: &[Obstacle]) -> Option<(f64, [f64; 2])> {
    let o =
        obstacles.iter().min_by(|a, b| (dist(p, a.center) - a.radius).total_cmp(&(dist(p, b.center) - b.radius)))?;
    let r = dist(p, o.center);
    (r > 1e-9).then(|| (r - o.radius, [(p[0] - o.center[0]) / r, (p[1] - o.center[1]) / r]))
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Distance from `p` to the segment `a`–`b`.
pub fn segment_distance(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 { (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
    dist(p, [a[0] + t * dx, a[1] + t * dy])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bounds() -> Bounds {
        Bounds { x_min: -0.7, x_max: 4.7, y_min: -1.7, y_max: 1.7, ..Bounds::default() }
    }

    fn least(points: &[[f64; 2]], obstacles: &[Obstacle]) -> f64 {
        points
            .windows(2)
            .flat_map(|w| obstacles.iter().map(|o| segment_distance(w[0], w[1], o.center) - o.radius))
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn a_clear_line_is_one_segment() {
        let mut r = Router::new(RouteSettings::default());
        let route = r.route([0.0, 0.0], [4.0, 0.0], &[Obstacle::fixed(2.0, 1.5, 0.2)], 0.52, 0.5, &bounds()).unwrap();
        assert_eq!(route.points, vec![[0.0, 0.0], [4.0, 0.0]]);
        assert!((route.length_m - 4.0).abs() < 1e-9);
        assert!(!route.substitute);
    }

    #[test]
    fn it_winds_between_posts_keeping_the_clearance() {
        // The walls (y = ±1.2) close the left of the first post and the right of the second:
        // right of one, then left of the next, is the only way.
        let obstacles = [Obstacle::fixed(1.4, 0.5, 0.3), Obstacle::fixed(3.0, -0.5, 0.3)];
        let b = Bounds { y_min: -1.2, y_max: 1.2, ..bounds() };
        let mut r = Router::new(RouteSettings::default());
        let route = r.route([0.0, 0.0], [4.0, 0.0], &obstacles, 0.52, 0.5, &b).unwrap();
        assert!(least(&route.points, &obstacles) >= 0.52, "{:?}", route.points);
        assert_eq!(route.points[0], [0.0, 0.0]);
        assert_eq!(*route.points.last().unwrap(), [4.0, 0.0]);
        let y_at = |x: f64| {
            let w = route.points.windows(2).find(|w| w[0][0] <= x && w[1][0] >= x).unwrap();
            w[0][1] + (w[1][1] - w[0][1]) * (x - w[0][0]) / (w[1][0] - w[0][0])
        };
        assert!(y_at(1.4) < 0.5 - 0.82 && y_at(3.0) > -0.5 + 0.82, "{:?}", route.points);
        assert!(route.points.iter().all(|p| p[1].abs() <= 1.2));
        assert!(Router::clear(&route.points, &obstacles, 0.52, 0.0));
        // Shortened: a handful of segments, not a staircase of cells.
        assert!(route.points.len() <= 10, "{:?}", route.points);
    }

    /// A wall of posts across the workspace with one gap, off the grid's cells: one that
    /// keeps d_safe by 1 cm (less than the planner's margin, and no cell centre keeps it)
    /// is found, its route keeping d_safe; one 1 cm short of d_safe is not.
    #[test]
    fn a_gap_that_keeps_d_safe_is_found_however_narrow_and_one_that_does_not_is_not() {
        let wall = |half: f64| {
            let c = 0.013;
            let mut posts = Vec::new();
            for k in 0..6 {
                posts.push(Obstacle::fixed(2.0 + 0.007, c + half + 0.5 * k as f64, 0.3));
                posts.push(Obstacle::fixed(2.0 + 0.007, c - half - 0.5 * k as f64, 0.3));
            }
            posts
        };
        let open = wall(0.3 + 0.51);
        // Without squeezing, every cell keeps `need`: the 0.51 m gap is no route.
        let mut r = Router::new(RouteSettings::default());
        assert!(r.route([0.0, 0.0], [4.0, 0.0], &open, 0.52, 0.5, &bounds()).is_err());
        let mut r = Router::new(RouteSettings { squeeze: true, ..RouteSettings::default() });
        let route = r.route([0.0, 0.0], [4.0, 0.0], &open, 0.52, 0.5, &bounds()).expect("the 0.51 m gap");
        assert!(least(&route.points, &open) >= 0.5 - FLOOR_TOLERANCE_M, "{:?}", route.points);
        assert!(!route.substitute);
        let shut = wall(0.3 + 0.49);
        assert_eq!(
            r.route([0.0, 0.0], [4.0, 0.0], &shut, 0.52, 0.5, &bounds()).unwrap_err(),
            RouteError::NoRoute { goal_occupied: false }
        );
    }

    #[test]
    fn a_wall_across_the_workspace_has_no_route() {
        let wall: Vec<_> = (0..8).map(|k| Obstacle::fixed(2.0, -1.75 + 0.5 * k as f64, 0.3)).collect();
        let mut r = Router::new(RouteSettings::default());
        let e = r.route([0.0, 0.0], [4.0, 0.0], &wall, 0.52, 0.5, &bounds()).unwrap_err();
        assert_eq!(e, RouteError::NoRoute { goal_occupied: false });
    }

    #[test]
    fn an_occupied_goal_gives_the_nearest_reachable_free_point() {
        let post = Obstacle::fixed(4.0, 0.2, 0.17);
        let mut r = Router::new(RouteSettings::default());
        let route = r.route([0.0, 0.0], [4.0, 0.0], &[post], 0.52, 0.5, &bounds()).unwrap();
        assert!(route.substitute);
        let end = *route.points.last().unwrap();
        let d_goal = dist(end, [4.0, 0.0]);
        // The nearest point keeping d_safe is (0.17 + 0.5 - 0.2) m from the goal, on the
        // robot's side of the post: found within a cell of it.
        let exact = (0.17 + 0.5) - 0.2;
        assert!(d_goal <= exact + 0.05, "ends {d_goal:.3} m from the goal: {end:?}");
        assert!(dist(end, post.center) - post.radius >= 0.5 - 1e-9);
    }

    #[test]
    fn from_inside_the_zone_it_leads_out() {
        let post = Obstacle::fixed(1.0, 0.0, 0.2);
        let mut r = Router::new(RouteSettings::default());
        // 0.3 m from the surface: inside the 0.52 zone.
        let route = r.route([0.5, 0.0], [1.0, 2.0], &[post], 0.52, 0.5, &Bounds { y_max: 3.0, ..bounds() }).unwrap();
        let mut last = 0.0;
        for p in &route.points {
            let d = dist(*p, post.center) - post.radius;
            assert!(d >= last - 1e-9, "{:?}", route.points);
            last = d;
            if d >= 0.52 {
                break;
            }
        }
        assert!(least(&route.points[1..], &[post]) > 0.29);
    }

    #[test]
    fn infinite_bounds_are_limited_to_the_surroundings() {
        let b = Bounds {
            x_min: f64::NEG_INFINITY,
            x_max: f64::INFINITY,
            y_min: f64::NEG_INFINITY,
            y_max: f64::INFINITY,
            ..Bounds::default()
        };
        let mut r = Router::new(RouteSettings::default());
        let route = r.route([0.0, 0.0], [4.0, 0.0], &[Obstacle::fixed(2.0, 0.0, 0.3)], 0.52, 0.5, &b).unwrap();
        assert!(least(&route.points, &[Obstacle::fixed(2.0, 0.0, 0.3)]) >= 0.52);
        assert!(r.nx * r.ny <= RouteSettings::default().max_cells);
    }
}
