//! Ground truth as the evaluation sees it: the same fill for the live simulator and for
//! fast mode, so both report the same d (robot centre to the nearest obstacle surface).

use crate::robot::Robot;
use crate::world::{Placed, Shape, World};
use ipc_types::{GroundTruth, ShapeKind, TruthObstacle};

/// Writes the truth at simulated time `t` into `g` (not the header).
pub fn fill(g: &mut GroundTruth, t: f64, robot: &Robot, placed: &[Placed]) {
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
