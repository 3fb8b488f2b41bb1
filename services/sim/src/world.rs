//! The 2-D world: arena walls, static circles and boxes, people walking along waypoints,
//! and ray casting against all of it. World frame per REP 103 (x forward at start, y left).

/// A point or vector in the plane (m).
pub type V2 = [f64; 2];

fn sub(a: V2, b: V2) -> V2 {
    [a[0] - b[0], a[1] - b[1]]
}

fn dot(a: V2, b: V2) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

fn norm(a: V2) -> f64 {
    dot(a, a).sqrt()
}

/// An obstacle's outline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Circle {
        radius: f64,
    },
    /// A rectangle with half-extents along its own axes, rotated by `yaw`.
    Box {
        half: V2,
        yaw: f64,
    },
}

/// A person: a circle walking along waypoints, present between `appear_s` and `leave_s`.
#[derive(Debug, Clone, PartialEq)]
pub struct Walker {
    pub radius: f64,
    pub waypoints: Vec<V2>,
    pub speed_mps: f64,
    pub appear_s: f64,
    pub leave_s: f64,
    /// Back and forth along the waypoints instead of stopping at the last one.
    pub patrol: bool,
}

impl Walker {
    /// Position and velocity at time `t`, or `None` while absent.
    pub fn state(&self, t: f64) -> Option<(V2, V2)> {
        if t < self.appear_s || t >= self.leave_s || self.waypoints.is_empty() {
            return None;
        }
        if self.waypoints.len() == 1 || self.speed_mps <= 0.0 {
            return Some((self.waypoints[0], [0.0, 0.0]));
        }
        let legs: Vec<(V2, V2, f64)> = self.waypoints.windows(2).map(|w| (w[0], w[1], norm(sub(w[1], w[0])))).collect();
        let total: f64 = legs.iter().map(|l| l.2).sum();
        let mut s = (t - self.appear_s) * self.speed_mps;
        let mut backwards = false;
        if self.patrol && total > 0.0 {
            s %= 2.0 * total;
            if s > total {
                s = 2.0 * total - s;
                backwards = true;
            }
        } else if s >= total {
            return Some((*self.waypoints.last().expect("non-empty"), [0.0, 0.0]));
        }
        for (a, b, len) in legs {
            if s <= len && len > 0.0 {
                let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
                let sign = if backwards { -1.0 } else { 1.0 };
                return Some((
                    [a[0] + u[0] * s, a[1] + u[1] * s],
                    [sign * u[0] * self.speed_mps, sign * u[1] * self.speed_mps],
                ));
            }
            s -= len;
        }
        Some((*self.waypoints.last().expect("non-empty"), [0.0, 0.0]))
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    Static,
    Walking(Walker),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    pub id: u32,
    pub shape: Shape,
    /// Centre (static obstacles; walkers take theirs from the path).
    pub center: V2,
    pub motion: Motion,
}

/// An obstacle where it is at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placed {
    pub id: u32,
    pub shape: Shape,
    pub center: V2,
    pub velocity: V2,
}

impl Placed {
    /// Distance from `p` to the surface (negative inside).
    pub fn surface_distance(&self, p: V2) -> f64 {
        match self.shape {
            Shape::Circle { radius } => norm(sub(p, self.center)) - radius,
            Shape::Box { half, yaw } => {
                let d = sub(p, self.center);
                let (s, c) = yaw.sin_cos();
                let local = [c * d[0] + s * d[1], -s * d[0] + c * d[1]];
                let q = [local[0].abs() - half[0], local[1].abs() - half[1]];
                let outside = norm([q[0].max(0.0), q[1].max(0.0)]);
                outside + q[0].max(q[1]).min(0.0)
            }
        }
    }

    /// Distance along the ray `origin + t·dir` (`dir` unit) to the first hit, if any.
    pub fn raycast(&self, origin: V2, dir: V2) -> Option<f64> {
        match self.shape {
            Shape::Circle { radius } => ray_circle(origin, dir, self.center, radius),
            Shape::Box { half, yaw } => {
                let (s, c) = yaw.sin_cos();
                let ax = [c, s];
                let ay = [-s, c];
                let corners = [
                    [
                        self.center[0] + ax[0] * half[0] + ay[0] * half[1],
                        self.center[1] + ax[1] * half[0] + ay[1] * half[1],
                    ],
                    [
                        self.center[0] - ax[0] * half[0] + ay[0] * half[1],
                        self.center[1] - ax[1] * half[0] + ay[1] * half[1],
                    ],
                    [
                        self.center[0] - ax[0] * half[0] - ay[0] * half[1],
                        self.center[1] - ax[1] * half[0] - ay[1] * half[1],
                    ],
                    [
                        self.center[0] + ax[0] * half[0] - ay[0] * half[1],
                        self.center[1] + ax[1] * half[0] - ay[1] * half[1],
                    ],
                ];
                (0..4).filter_map(|i| ray_segment(origin, dir, corners[i], corners[(i + 1) % 4])).reduce(f64::min)
            }
        }
    }
}

fn ray_circle(o: V2, d: V2, c: V2, r: f64) -> Option<f64> {
    let oc = sub(o, c);
    let b = dot(oc, d);
    let disc = b * b - (dot(oc, oc) - r * r);
    if disc < 0.0 {
        return None;
    }
    let sq = disc.sqrt();
    [-b - sq, -b + sq].into_iter().find(|&t| t > 1e-9)
}

fn ray_segment(o: V2, d: V2, a: V2, b: V2) -> Option<f64> {
    let e = sub(b, a);
    let denom = d[0] * e[1] - d[1] * e[0];
    if denom.abs() < 1e-12 {
        return None;
    }
    let ao = sub(a, o);
    let t = (ao[0] * e[1] - ao[1] * e[0]) / denom;
    let u = (ao[0] * d[1] - ao[1] * d[0]) / denom;
    (t > 1e-9 && (0.0..=1.0).contains(&u)).then_some(t)
}

/// Everything static and moving, and the arena's walls.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct World {
    /// Wall segments.
    pub walls: Vec<(V2, V2)>,
    pub obstacles: Vec<Obstacle>,
}

impl World {
    /// A rectangular arena of walls from `min` to `max`.
    pub fn with_arena(min: V2, max: V2) -> Self {
        let c = [min, [max[0], min[1]], max, [min[0], max[1]]];
        Self { walls: (0..4).map(|i| (c[i], c[(i + 1) % 4])).collect(), obstacles: Vec::new() }
    }

    /// The obstacles present at time `t`, where they are.
    pub fn placed(&self, t: f64) -> Vec<Placed> {
        self.obstacles
            .iter()
            .filter_map(|o| match &o.motion {
                Motion::Static => Some(Placed { id: o.id, shape: o.shape, center: o.center, velocity: [0.0, 0.0] }),
                Motion::Walking(w) => {
                    w.state(t).map(|(p, v)| Placed { id: o.id, shape: o.shape, center: p, velocity: v })
                }
            })
            .collect()
    }

    /// First hit along a ray from `origin` at world angle `angle`, obstacles and walls.
    pub fn raycast(placed: &[Placed], walls: &[(V2, V2)], origin: V2, angle: f64) -> Option<f64> {
        let dir = [angle.cos(), angle.sin()];
        let obstacles = placed.iter().filter_map(|p| p.raycast(origin, dir));
        let walls = walls.iter().filter_map(|&(a, b)| ray_segment(origin, dir, a, b));
        obstacles.chain(walls).reduce(f64::min)
    }

    /// Nearest obstacle surface from `p` (walls excluded: they are the arena, not
    /// obstacles): (distance, index into `placed`).
    pub fn nearest(placed: &[Placed], p: V2) -> Option<(f64, usize)> {
        placed.iter().enumerate().map(|(i, o)| (o.surface_distance(p), i)).min_by(|a, b| a.0.total_cmp(&b.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rays_hit_circles_boxes_and_walls() {
        let c = Placed { id: 1, shape: Shape::Circle { radius: 0.5 }, center: [2.0, 0.0], velocity: [0.0, 0.0] };
        assert!((c.raycast([0.0, 0.0], [1.0, 0.0]).unwrap() - 1.5).abs() < 1e-12);
        assert!(c.raycast([0.0, 0.0], [-1.0, 0.0]).is_none());
        let b = Placed {
            id: 2,
            shape: Shape::Box { half: [0.25, 0.25], yaw: 0.0 },
            center: [0.0, 3.0],
            velocity: [0.0, 0.0],
        };
        assert!((b.raycast([0.0, 0.0], [0.0, 1.0]).unwrap() - 2.75).abs() < 1e-12);
        assert!((b.surface_distance([0.0, 0.0]) - 2.75).abs() < 1e-12);
        assert!((b.surface_distance([1.25, 3.0]) - 1.0).abs() < 1e-12);
        let w = World::with_arena([-1.0, -1.0], [4.0, 1.0]);
        let hit = World::raycast(&[], &w.walls, [0.0, 0.0], 0.0).unwrap();
        assert!((hit - 4.0).abs() < 1e-12);
        let hit = World::raycast(&[c], &w.walls, [0.0, 0.0], 0.0).unwrap();
        assert!((hit - 1.5).abs() < 1e-12, "the obstacle shadows the wall");
    }

    #[test]
    fn walkers_follow_their_path_and_appear_on_time() {
        let w = Walker {
            radius: 0.2,
            waypoints: vec![[0.0, 0.0], [2.0, 0.0]],
            speed_mps: 0.5,
            appear_s: 1.0,
            leave_s: 20.0,
            patrol: true,
        };
        assert!(w.state(0.5).is_none());
        let (p, v) = w.state(2.0).unwrap();
        assert!((p[0] - 0.5).abs() < 1e-12 && (v[0] - 0.5).abs() < 1e-12);
        let (p, v) = w.state(1.0 + 5.0).unwrap(); // 2.5 m along: back at 1.5 m, walking back
        assert!((p[0] - 1.5).abs() < 1e-12 && v[0] < 0.0);
        assert!(w.state(20.0).is_none());
    }
}
