//! Sensor models fed by the world: what each device would measure, with the paper's noise.

use crate::world::{Placed, V2, World};
use ipc_types::Pose2D;
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// The world at one instant, as every sensor model sees it.
#[derive(Debug, Clone, Default)]
pub struct Snapshot {
    /// Simulated time (s).
    pub t: f64,
    /// Robot pose in the world.
    pub robot: Pose2D,
    /// Forward speed and yaw rate of the robot.
    pub v_mps: f64,
    pub omega_radps: f64,
    pub placed: Vec<Placed>,
    pub walls: Vec<(V2, V2)>,
}

/// A 2-D LiDAR spinning clockwise (as an RPLiDAR does), mounted at `mount` in `base`.
#[derive(Debug, Clone)]
pub struct LidarModel {
    pub mount: Pose2D,
    /// Range noise σ (m): the paper's 0.030.
    pub sigma_m: f64,
    pub range_min_m: f64,
    pub range_max_m: f64,
}

impl Default for LidarModel {
    fn default() -> Self {
        Self { mount: Pose2D::default(), sigma_m: 0.030, range_min_m: 0.15, range_max_m: 12.0 }
    }
}

impl LidarModel {
    /// The range the device reports at its own angle `device_deg` (clockwise from its 0°),
    /// or `None` for no return.
    pub fn measure(&self, snap: &Snapshot, device_deg: f64, rng: &mut impl Rng) -> Option<f64> {
        let (s, c) = snap.robot.yaw.sin_cos();
        let origin =
            [snap.robot.x + c * self.mount.x - s * self.mount.y, snap.robot.y + s * self.mount.x + c * self.mount.y];
        let angle = snap.robot.yaw + self.mount.yaw - device_deg.to_radians();
        let r = World::raycast(&snap.placed, &snap.walls, origin, angle)?;
        let noisy = r + Normal::new(0.0, self.sigma_m).map(|n| n.sample(rng)).unwrap_or(0.0);
        (self.range_min_m..=self.range_max_m).contains(&noisy).then_some(noisy)
    }
}
