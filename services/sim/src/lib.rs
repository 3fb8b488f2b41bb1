//! # safenav simulator
//!
//! - [`world`]: arena walls, static circles and boxes, walking people, ray casting.
//! - [`sensors`]: what each sensor would measure, with the paper's noise.
//! - [`emulator`]: the devices themselves on pseudo-terminals, speaking their real wire
//!   protocols, so that the same driver binaries run here as on the robot.

pub mod emulator;
pub mod radar;
pub mod robot;
pub mod scenario;
pub mod sensors;
pub mod truth;
pub mod world;

use world::{Motion, Obstacle, Shape, Walker, World};

/// The world `safenav emulate` serves without a scenario: a 6 m × 6 m room, the robot
/// standing at its centre facing +x, a box on its left-rear, and a person pacing back and
/// forth across the front-left (the LiDAR's blanked sector, where the radar looks).
pub fn default_world() -> World {
    let mut w = World::with_arena([-3.0, -3.0], [3.0, 3.0]);
    w.obstacles.push(Obstacle {
        id: 1,
        shape: Shape::Box { half: [0.25, 0.25], yaw: 0.3 },
        center: [-1.5, 1.2],
        motion: Motion::Static,
    });
    w.obstacles.push(Obstacle {
        id: 2,
        shape: Shape::Circle { radius: 0.2 },
        center: [0.0, 0.0],
        motion: Motion::Walking(Walker {
            radius: 0.2,
            waypoints: vec![[1.2, -0.4], [0.9, 1.6]],
            speed_mps: 0.4,
            appear_s: 0.0,
            leave_s: f64::INFINITY,
            patrol: true,
        }),
    });
    w
}
