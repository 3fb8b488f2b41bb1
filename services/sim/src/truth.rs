//! Ground truth as the evaluation sees it: the same fill for the live simulator and for
//! fast mode, so both report the same d (robot centre to the nearest obstacle surface).

use crate::robot::{Drive, Robot};
use crate::world::{Placed, Shape, V2, World};
use ipc_types::{GroundTruth, ShapeKind, TruthObstacle};

/// Writes the truth at simulated time `t` into `g` (not the header), with what the wheels
/// were driven to since the previous truth.
pub fn fill(g: &mut GroundTruth, t: f64, robot: &Robot, drive: Drive, placed: &[Placed]) {
    g.drive_command_stamp_ns = drive.command_stamp_ns;
    g.drive_until_ns = drive.until_ns;
    let p = [robot.pose.x, robot.pose.y];
    let nearest = World::nearest(placed, p);
    g.sim_time_s = t;
    g.pose = robot.pose;
    g.velocity_world = [robot.v_mps * robot.pose.yaw.cos(), robot.v_mps * robot.pose.yaw.sin()];
    g.speed_mps = robot.v_mps;
    g.yaw_rate_radps = robot.omega_radps;
    g.min_range_m = nearest.map_or(f64::INFINITY, |(d, _)| d);
    g.min_range_bearing_rad = nearest.map_or(0.0, |(_, i)| {
        let c = placed[i].center;
        ((c[1] - p[1]).atan2(c[0] - p[0]) - robot.pose.yaw).rem_euclid(std::f64::consts::TAU)
    });
    let n = placed.len().min(ipc_types::MAX_TRUTH_OBSTACLES);
    g.obstacle_count = n as u32;
    for (slot, o) in g.obstacles.iter_mut().zip(placed) {
        let (shape, size, yaw) = match o.shape {
            Shape::Circle { radius } => (ShapeKind::Circle, [radius, 0.0], 0.0),
            Shape::Box { half, yaw } => (ShapeKind::Box, half, yaw),
        };
        *slot = TruthObstacle {
            id: o.id,
            shape: shape.code(),
            position: o.center,
            velocity: o.velocity,
            size,
            yaw,
            active: 1,
            reserved: 0,
        };
    }
}

/// An obstacle of the truth record as the simulator placed it.
pub fn placed(o: &TruthObstacle) -> Placed {
    let shape = if o.shape == ShapeKind::Box.code() {
        Shape::Box { half: o.size, yaw: o.yaw }
    } else {
        Shape::Circle { radius: o.size[0] }
    };
    Placed { id: o.id, shape, center: o.position, velocity: o.velocity }
}

/// Bearing resolution of [`nearest_in_sector`] (rad): 0.25°.
pub const SECTOR_STEP_RAD: f64 = std::f64::consts::PI / 720.0;

/// Nearest surface of `shapes` and `walls` from `origin` whose bearing, relative to `yaw`,
/// is one `in_sector` accepts (rad, `[0, 2π)`): rays every [`SECTOR_STEP_RAD`], plus each
/// circle's nearest point where that lies in the sector (so a zero-radius point counts).
/// `None` when nothing is in the sector. An origin inside a shape gives 0.
pub fn nearest_in_sector(
    shapes: &[Placed],
    walls: &[(V2, V2)],
    origin: V2,
    yaw: f64,
    in_sector: impl Fn(f64) -> bool,
) -> Option<f64> {
    use std::f64::consts::TAU;
    let mut best: Option<f64> = None;
    let mut keep = |d: f64| best = Some(best.map_or(d, |b: f64| b.min(d)));
    for s in shapes {
        let to = [s.center[0] - origin[0], s.center[1] - origin[1]];
        if s.surface_distance(origin) <= 0.0 {
            let bearing = (to[1].atan2(to[0]) - yaw).rem_euclid(TAU);
            if in_sector(bearing) {
                keep(0.0);
            }
            continue;
        }
        if let Shape::Circle { .. } = s.shape {
            let bearing = (to[1].atan2(to[0]) - yaw).rem_euclid(TAU);
            if in_sector(bearing) {
                keep(s.surface_distance(origin));
            }
        }
    }
    let steps = (TAU / SECTOR_STEP_RAD).round() as usize;
    for k in 0..steps {
        let bearing = k as f64 * SECTOR_STEP_RAD;
        if !in_sector(bearing) {
            continue;
        }
        if let Some(d) = World::raycast(shapes, walls, origin, yaw + bearing) {
            keep(d);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn circle(c: V2, r: f64) -> Placed {
        Placed { id: 1, shape: Shape::Circle { radius: r }, center: c, velocity: [0.0; 2] }
    }

    #[test]
    fn the_nearest_surface_in_a_sector_counts_only_what_lies_in_it() {
        let front_left = |b: f64| b <= FRAC_PI_2;
        let whole = nearest_in_sector(&[circle([1.0, 0.5], 0.2)], &[], [0.0; 2], 0.0, front_left).unwrap();
        assert!((whole - (1.25f64.sqrt() - 0.2)).abs() < 1e-9, "{whole}");
        assert_eq!(nearest_in_sector(&[circle([-1.0, -0.5], 0.2)], &[], [0.0; 2], 0.0, front_left), None);
        // A post whose nearest point is just right of the sector: only the part left of
        // bearing 0 counts, first hit along the ray at 0.
        let edge = nearest_in_sector(&[circle([1.0, -0.05], 0.2)], &[], [0.0; 2], 0.0, front_left).unwrap();
        assert!((edge - (1.0 - (0.04f64 - 0.0025).sqrt())).abs() < 1e-6, "{edge}");
        // The sector turns with the robot.
        let turned = nearest_in_sector(&[circle([1.0, 0.5], 0.2)], &[], [0.0; 2], std::f64::consts::PI, front_left);
        assert_eq!(turned, None);
        let b =
            Placed { id: 2, shape: Shape::Box { half: [0.2, 0.2], yaw: 0.0 }, center: [0.0, 1.0], velocity: [0.0; 2] };
        let boxed = nearest_in_sector(&[b], &[], [0.0; 2], 0.0, front_left).unwrap();
        assert!((boxed - 0.8).abs() < 1e-6, "{boxed}");
        let wall = [([0.5, -1.0], [0.5, 1.0])];
        let walled = nearest_in_sector(&[circle([1.0, 0.5], 0.2)], &wall, [0.0; 2], 0.0, front_left).unwrap();
        assert!((walled - 0.5).abs() < 1e-6, "{walled}");
    }
}
