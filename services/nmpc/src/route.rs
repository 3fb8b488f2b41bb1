//! The route planner: a grid search over what the robot knows, for when bending the path
//! around obstacles ([`crate::planner`]) finds no passable side.
//!
//! The lateral replanner considers passing each obstacle group on either side of the path;
//! it cannot find a route that winds between groups (right of one post, then left of the
//! next, then back) or leaves the path's corridor altogether. This module can: an
//! 8-connected grid over the workspace (every `resolution_m`) in which a cell is free when
//! its centre keeps `clearance + margin` from every obstacle's surface, searched by A*
//! (the `pathfinding` crate) from the robot to the target, the path shortened by line of
//! sight (segments checked against the obstacles themselves, not the grid), and handed to
//! the lateral replanner as the path it bends along.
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
}

impl Default for RouteSettings {
    fn default() -> Self {
        Self { resolution_m: 0.05, replan_period_s: 0.5, switch_gain: 0.2, max_cells: 160_000 }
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
}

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
    /// infinite ones are limited to the obstacles' surroundings). The target is occupied
    /// when it lies within `goal_need` (d_safe) of an obstacle, as the replanner says.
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
                    .filter(|&c| self.free(c))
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
        let points = self.shorten(from, &cells, end, obstacles, need + LINE_MARGIN_M);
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
        self.at(c) >= self.need
    }

    /// The moves from `c` with their costs (10 straight, 14 diagonal): into free cells, or,
    /// from a cell that is not free, into cells no nearer an obstacle. (An iterator, not a
    /// collection: the search expands thousands of cells per call.)
    fn moves(&self, c: Cell) -> impl Iterator<Item = (Cell, u32)> + '_ {
        const STEPS: [(i64, i64); 8] = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)];
        let here = self.at(c);
        let inside = here < self.need;
        STEPS.iter().filter_map(move |&(di, dj)| {
            let (a, b) = (c.0 as i64 + di, c.1 as i64 + dj);
            if a < 0 || b < 0 || a >= self.nx as i64 || b >= self.ny as i64 {
                return None;
            }
            let n = (a as u32, b as u32);
            let d = self.at(n);
            let goal = self.goal.is_some_and(|(g, need)| g == n && d >= need);
            (d >= self.need || (inside && d >= here) || goal).then_some((n, if di != 0 && dj != 0 { 14 } else { 10 }))
        })
    }

    fn surface(&self, p: [f64; 2], obstacles: &[Obstacle]) -> f64 {
        obstacles.iter().map(|o| dist(p, o.center) - o.radius).fold(f64::INFINITY, f64::min)
    }

    fn inside(&self, p: [f64; 2], b: &Bounds) -> bool {
        p[0] >= b.x_min && p[0] <= b.x_max && p[1] >= b.y_min && p[1] <= b.y_max
    }

    /// The cell path as points from `from` to `end`: the cells still inside the inflated
    /// zone as they are, then the longest segments that keep `need` (line of sight).
    fn shorten(
        &self,
        from: [f64; 2],
        cells: &[Cell],
        end: [f64; 2],
        obstacles: &[Obstacle],
        need: f64,
    ) -> Vec<[f64; 2]> {
        let first_free = cells.iter().position(|&c| self.free(c)).unwrap_or(cells.len());
        // cells[0] is the robot's own cell: the route starts at the robot itself.
        let mut pts: Vec<[f64; 2]> = vec![from];
        pts.extend(cells.iter().take(first_free).skip(1).map(|&c| self.centre(c)));
        let mut rest: Vec<[f64; 2]> = cells[first_free..].iter().map(|&c| self.centre(c)).collect();
        match rest.last_mut() {
            Some(last) => *last = end,
            None => {
                pts.push(end);
                return pts;
            }
        }
        let sees =
            |a: [f64; 2], b: [f64; 2]| obstacles.iter().all(|o| segment_distance(a, b, o.center) - o.radius >= need);
        let mut anchor = from;
        let mut k = 0;
        while k < rest.len() {
            // The furthest cell in sight of the anchor; the next one when none is (a grid
            // corner: it is a free cell beside the anchor all the same).
            let mut j = k;
            while j + 1 < rest.len() && sees(anchor, rest[j + 1]) {
                j += 1;
            }
            anchor = rest[j];
            pts.push(anchor);
            k = j + 1;
        }
        // Then every corner whose neighbours see each other goes (the greedy pass leaves
        // short steps where the route grazes an inflated disc).
        let keep_from = first_free.max(1);
        let mut i = keep_from;
        while i + 1 < pts.len() {
            if sees(pts[i - 1], pts[i + 1]) {
                pts.remove(i);
            } else {
                i += 1;
            }
        }
        pts
    }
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
        // The nearest free point is about (0.69 - 0.2) m from the goal, on the far side of the
        // post from the goal's direction... within a cell of the exact optimum.
        let exact = (0.17 + 0.52) - 0.2;
        assert!(d_goal <= exact + 0.05, "ends {d_goal:.3} m from the goal: {end:?}");
        assert!(dist(end, post.center) - post.radius >= 0.52 - 1e-9);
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
