//! The paper's IMU-only estimate, kept as the baseline to beat: position and velocity by
//! integrating the sensor's linear acceleration, rotated into the world by its fused
//! heading (the paper's "direct integration of the IMU measurements").

use ipc_types::ImuSample;

#[derive(Debug, Clone, Default)]
pub struct ImuDeadReckoning {
    pub position: [f64; 2],
    pub velocity: [f64; 2],
    last_ns: Option<u64>,
    yaw_offset: Option<f64>,
}

impl ImuDeadReckoning {
    pub fn new(start: [f64; 2]) -> Self {
        Self { position: start, ..Self::default() }
    }

    /// One sample; `start_yaw` aligns the sensor's heading reference with the world.
    pub fn push(&mut self, s: &ImuSample, start_yaw: f64) {
        let heading = crate::filter::yaw_of(&s.orientation_wxyz);
        let yaw = heading + *self.yaw_offset.get_or_insert(start_yaw - heading);
        let t = s.header.source_stamp_ns;
        if let Some(last) = self.last_ns.replace(t) {
            let dt = t.saturating_sub(last) as f64 / 1e9;
            let (sy, cy) = yaw.sin_cos();
            let [ax, ay, _] = s.linear_accel_mps2;
            let a = [cy * ax - sy * ay, sy * ax + cy * ay];
            for k in 0..2 {
                self.position[k] += self.velocity[k] * dt + 0.5 * a[k] * dt * dt;
                self.velocity[k] += a[k] * dt;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integrates_a_constant_acceleration() {
        let mut d = ImuDeadReckoning::new([0.0, 0.0]);
        for k in 0..=100 {
            let mut s = ImuSample {
                linear_accel_mps2: [0.1, 0.0, 0.0],
                orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            };
            s.header.source_stamp_ns = k * 10_000_000;
            d.push(&s, std::f64::consts::FRAC_PI_2); // facing world +y
        }
        // 1 s at 0.1 m/s² along the robot's x, which points along world +y.
        assert!((d.position[1] - 0.05).abs() < 1e-9 && d.position[0].abs() < 1e-9, "{:?}", d.position);
        assert!((d.velocity[1] - 0.1).abs() < 1e-9);
    }
}
