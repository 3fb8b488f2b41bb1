//! The A121 radar as the simulator sees it: range-only reflectors inside a cone.
//!
//! An obstacle is seen when the bearing of its centre from the sensor lies inside the cone;
//! its distance is that from the sensor to the obstacle's surface (the nearest echo). A wall
//! is seen at its nearest point inside the cone. Echo amplitude falls off as 1/r² (a
//! point-like reflector's two-way spreading, in amplitude); walls, large and flat, echo
//! `wall_gain` times stronger. Occlusion is not modelled: a radar pulse partly passes and
//! diffracts around a person, and the paper's scenes keep obstacles apart.

use crate::sensors::Snapshot;
use crate::world::{V2, World};
use ipc_types::Pose2D;
use rand::Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::PI;

/// One reflector the radar sees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadarTarget {
    /// Sensor to the reflecting surface (m).
    pub distance_m: f64,
    /// Echo amplitude at the receiver (LSB of the sensor's IQ output).
    pub amplitude: f64,
    /// The obstacle's id; `None` for a wall.
    pub id: Option<u32>,
}

/// An A121 mounted at `mount` in `base`.
#[derive(Debug, Clone, PartialEq)]
pub struct RadarModel {
    pub mount: Pose2D,
    /// Full opening angle of the cone (rad).
    pub fov_rad: f64,
    pub range_min_m: f64,
    pub range_max_m: f64,
    /// Distance noise σ per frame (m): the paper's 0.00505.
    pub sigma_m: f64,
    /// Echo amplitude of an obstacle 1 m away (LSB).
    pub amplitude_at_1m: f64,
    /// How much stronger a wall echoes than an obstacle at the same distance.
    pub wall_gain: f64,
}

impl Default for RadarModel {
    /// The driver's default mounting: at the robot's centre, looking 45° to the left into
    /// the LiDAR's blind sector, 65° cone, 0.1 m to 3 m.
    fn default() -> Self {
        Self {
            mount: Pose2D { x: 0.0, y: 0.0, yaw: 45f64.to_radians() },
            fov_rad: 65f64.to_radians(),
            range_min_m: 0.1,
            range_max_m: 3.0,
            sigma_m: 0.00505,
            amplitude_at_1m: 2000.0,
            wall_gain: 2.0,
        }
    }
}

fn sub(a: V2, b: V2) -> V2 {
    [a[0] - b[0], a[1] - b[1]]
}

fn dist(a: V2, b: V2) -> f64 {
    let d = sub(a, b);
    d[0].hypot(d[1])
}

/// Angle wrapped into (−π, π].
fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(2.0 * PI);
    if w > PI { w - 2.0 * PI } else { w }
}

impl RadarModel {
    /// The sensor's pose in the world: position and boresight.
    pub fn sensor_pose(&self, robot: &Pose2D) -> Pose2D {
        let (s, c) = robot.yaw.sin_cos();
        Pose2D {
            x: robot.x + c * self.mount.x - s * self.mount.y,
            y: robot.y + s * self.mount.x + c * self.mount.y,
            yaw: robot.yaw + self.mount.yaw,
        }
    }

    /// Does the bearing from `sensor` to `p` lie inside the cone?
    pub fn in_cone(&self, sensor: &Pose2D, p: V2) -> bool {
        let bearing = (p[1] - sensor.y).atan2(p[0] - sensor.x);
        wrap(bearing - sensor.yaw).abs() <= self.fov_rad / 2.0 + 1e-12
    }

    fn in_range(&self, d: f64) -> bool {
        (self.range_min_m..=self.range_max_m).contains(&d)
    }

    /// Echo amplitude at distance `d` (floored at 5 cm: no infinite echoes).
    pub fn amplitude(&self, d: f64) -> f64 {
        self.amplitude_at_1m / d.max(0.05).powi(2)
    }

    /// What is in the cone and in range, noise-free, nearest first.
    pub fn targets(&self, snap: &Snapshot) -> Vec<RadarTarget> {
        let sensor = self.sensor_pose(&snap.robot);
        let origin = [sensor.x, sensor.y];
        let obstacles = snap.placed.iter().filter(|p| self.in_cone(&sensor, p.center)).map(|p| {
            let d = p.surface_distance(origin);
            RadarTarget { distance_m: d, amplitude: self.amplitude(d), id: Some(p.id) }
        });
        let walls = snap.walls.iter().filter_map(|&(a, b)| self.wall_distance(&sensor, a, b)).map(|d| RadarTarget {
            distance_m: d,
            amplitude: self.wall_gain * self.amplitude(d),
            id: None,
        });
        let mut all: Vec<RadarTarget> = obstacles.chain(walls).filter(|t| self.in_range(t.distance_m)).collect();
        all.sort_by(|a, b| a.distance_m.total_cmp(&b.distance_m));
        all
    }

    /// [`targets`](Self::targets) with the paper's distance noise, drawn per call (frame).
    pub fn measure(&self, snap: &Snapshot, rng: &mut impl Rng) -> Vec<RadarTarget> {
        let noise = Normal::new(0.0, self.sigma_m.max(0.0)).ok();
        let mut out = self.targets(snap);
        for t in &mut out {
            t.distance_m += noise.map_or(0.0, |n| n.sample(rng));
        }
        out
    }

    /// The nearest point of wall `a`–`b` inside the cone. Distance along a segment is
    /// convex, so it is the foot of the perpendicular if that is inside, or else an end of
    /// the part inside: a segment end or where a cone edge crosses the wall.
    fn wall_distance(&self, sensor: &Pose2D, a: V2, b: V2) -> Option<f64> {
        let origin = [sensor.x, sensor.y];
        let ab = sub(b, a);
        let len2 = ab[0] * ab[0] + ab[1] * ab[1];
        let t = if len2 > 0.0 {
            let ao = sub(origin, a);
            ((ao[0] * ab[0] + ao[1] * ab[1]) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let foot = [a[0] + t * ab[0], a[1] + t * ab[1]];
        let points = [foot, a, b].into_iter().filter(|&p| self.in_cone(sensor, p)).map(|p| dist(origin, p));
        let edges = [-1.0, 1.0]
            .into_iter()
            .filter_map(|side| World::raycast(&[], &[(a, b)], origin, sensor.yaw + side * self.fov_rad / 2.0));
        points.chain(edges).reduce(f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{Placed, Shape};
    use rand::SeedableRng;

    fn circle(id: u32, center: V2, radius: f64) -> Placed {
        Placed { id, shape: Shape::Circle { radius }, center, velocity: [0.0, 0.0] }
    }

    fn ahead() -> RadarModel {
        RadarModel { mount: Pose2D::default(), ..RadarModel::default() }
    }

    #[test]
    fn an_obstacle_on_the_boresight_is_seen_at_its_surface() {
        let snap = Snapshot { placed: vec![circle(7, [1.5, 0.0], 0.2)], ..Snapshot::default() };
        let t = ahead().targets(&snap);
        assert_eq!(t.len(), 1);
        assert!((t[0].distance_m - 1.3).abs() < 1e-12);
        assert_eq!(t[0].id, Some(7));
        assert!((t[0].amplitude - 2000.0 / 1.69).abs() < 1e-9, "1/r² fall-off");
    }

    #[test]
    fn outside_the_cone_or_the_range_is_not_seen() {
        let m = ahead();
        // 40° off the boresight of a 65° cone; beyond 3 m; closer than 0.1 m.
        let off = [2.0 * 40f64.to_radians().cos(), 2.0 * 40f64.to_radians().sin()];
        let placed = vec![circle(1, off, 0.1), circle(2, [3.5, 0.0], 0.2), circle(3, [0.1, 0.0], 0.05)];
        assert!(m.targets(&Snapshot { placed, ..Snapshot::default() }).is_empty());
        let edge = [2.0 * 32f64.to_radians().cos(), 2.0 * 32f64.to_radians().sin()];
        assert_eq!(m.targets(&Snapshot { placed: vec![circle(4, edge, 0.1)], ..Snapshot::default() }).len(), 1);
    }

    #[test]
    fn robot_pose_and_mount_compose() {
        // Robot at (1, 1) facing +y; the sensor 0.1 m ahead of it, looking 45° left: it
        // sits at (1, 1.1) and looks along 135°.
        let m = RadarModel { mount: Pose2D { x: 0.1, y: 0.0, yaw: 45f64.to_radians() }, ..RadarModel::default() };
        let robot = Pose2D { x: 1.0, y: 1.0, yaw: 90f64.to_radians() };
        let s = m.sensor_pose(&robot);
        assert!((s.x - 1.0).abs() < 1e-12 && (s.y - 1.1).abs() < 1e-12);
        let d = 1.0 / 2f64.sqrt();
        let snap = Snapshot { robot, placed: vec![circle(1, [1.0 - d, 1.1 + d], 0.25)], ..Snapshot::default() };
        let t = m.targets(&snap);
        assert_eq!(t.len(), 1);
        assert!((t[0].distance_m - 0.75).abs() < 1e-12);
    }

    #[test]
    fn walls_are_seen_at_their_nearest_point_in_the_cone() {
        let m = RadarModel { range_max_m: 5.0, ..ahead() };
        let w = World::with_arena([-1.0, -1.0], [2.0, 1.0]);
        let t = m.targets(&Snapshot { walls: w.walls.clone(), ..Snapshot::default() });
        // The end wall square on at 2 m; the side walls where the cone edges meet them.
        let side = 1.0 / (32.5f64.to_radians()).sin();
        let got: Vec<f64> = t.iter().map(|t| t.distance_m).collect();
        assert_eq!(got.len(), 3, "{got:?}");
        assert!((got[0] - side).abs() < 1e-9 && (got[1] - side).abs() < 1e-9 && (got[2] - 2.0).abs() < 1e-9);
        assert!(t.iter().all(|t| t.id.is_none()));
        assert!((t[2].amplitude - 2.0 * m.amplitude(2.0)).abs() < 1e-9, "walls echo stronger");
        // Beyond range, walls are gone.
        let near = RadarModel { range_max_m: 1.5, ..ahead() };
        assert!(near.targets(&Snapshot { walls: w.walls, ..Snapshot::default() }).is_empty());
    }

    #[test]
    fn the_default_world_shows_the_person_in_the_blind_sector() {
        let world = crate::default_world();
        let m = RadarModel::default();
        let mut seen = 0;
        for k in 0..200 {
            let t = k as f64 * 0.05;
            let snap = Snapshot { t, placed: world.placed(t), walls: world.walls.clone(), ..Snapshot::default() };
            let targets = m.targets(&snap);
            // The room's walls are beyond 3 m inside the cone, the box is behind: only the
            // person, when it is inside the cone.
            assert!(targets.iter().all(|x| x.id == Some(2)), "t = {t}: {targets:?}");
            let person = snap.placed.iter().find(|p| p.id == 2).unwrap();
            let bearing = person.center[1].atan2(person.center[0]).to_degrees();
            assert_eq!(targets.len(), usize::from((12.5..=77.5).contains(&bearing)), "t = {t}, bearing {bearing}");
            if let Some(x) = targets.first() {
                assert!((x.distance_m - (person.center[0].hypot(person.center[1]) - 0.2)).abs() < 1e-12);
                seen += 1;
            }
        }
        assert!(seen > 50, "the person crosses the cone: seen in {seen} of 200");
    }

    #[test]
    fn measured_distances_carry_the_papers_noise() {
        let m = ahead();
        let snap = Snapshot { placed: vec![circle(1, [1.2, 0.0], 0.2)], ..Snapshot::default() };
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let d: Vec<f64> = (0..4000).map(|_| m.measure(&snap, &mut rng)[0].distance_m - 1.0).collect();
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        let sd = (d.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / d.len() as f64).sqrt();
        assert!(mean.abs() < 3e-4 && (sd - 0.00505).abs() < 3e-4, "mean {mean}, sd {sd}");
    }
}
