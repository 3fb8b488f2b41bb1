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
    /// Forward speed, its rate of change, and the yaw rate of the robot.
    pub v_mps: f64,
    pub accel_mps2: f64,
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

/// Standard gravity (m/s²).
pub const G: f64 = 9.80665;

/// A BNO055-like IMU on a flat floor: accelerometer (gravity included), gyroscope,
/// magnetometer and the NDOF fusion's orientation, with the paper's noise (σa = 0.0019 g,
/// σω = 0.14 °/s, σmag = 6 µT) and optional gyro bias and random-walk drift.
#[derive(Debug, Clone)]
pub struct ImuModel {
    pub sigma_accel_mps2: f64,
    pub sigma_gyro_radps: f64,
    pub sigma_mag_tesla: f64,
    /// Constant gyro bias (rad/s), e.g. an uncalibrated sensor.
    pub gyro_bias_radps: [f64; 3],
    /// Constant accelerometer bias (m/s²) in x and y: what calibration leaves of the
    /// BNO055's zero-g offset (±80 mg before it) and of the fusion's gravity removal. The
    /// default, about 1 mg, is what makes the paper's IMU-only integration drift by metres
    /// within a minute; an unbiased simulated IMU would hide the baseline's weakness.
    pub accel_bias_mps2: [f64; 2],
    /// Gyro bias random walk (rad/s per √s); 0 = none.
    pub gyro_walk: f64,
    /// Earth's field in the world frame (T): north along world +x, pointing down.
    pub earth_field_tesla: [f64; 3],
    /// Heading noise of the fused (NDOF) orientation (rad).
    pub sigma_yaw_rad: f64,
    walk: [f64; 3],
    /// Sim time, forward speed and yaw at the previous reading, and the forward
    /// acceleration and yaw rate then reported: see `averaged`.
    last_motion: Option<(f64, f64, f64)>,
    last_averages: (f64, f64),
}

impl Default for ImuModel {
    fn default() -> Self {
        Self {
            sigma_accel_mps2: 0.0019 * G,
            sigma_gyro_radps: 0.14f64.to_radians(),
            sigma_mag_tesla: 6e-6,
            gyro_bias_radps: [0.0; 3],
            accel_bias_mps2: [0.008, -0.006],
            gyro_walk: 0.0,
            earth_field_tesla: [20e-6, 0.0, -40e-6],
            sigma_yaw_rad: 1.0f64.to_radians(),
            walk: [0.0; 3],
            last_motion: None,
            last_averages: (0.0, 0.0),
        }
    }
}

/// One IMU reading in SI units, `base` frame (x forward, y left, z up).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuReading {
    pub accel_mps2: [f64; 3],
    pub linear_accel_mps2: [f64; 3],
    pub gravity_mps2: [f64; 3],
    pub gyro_radps: [f64; 3],
    pub mag_tesla: [f64; 3],
    /// world ← base, (w, x, y, z).
    pub quaternion: [f64; 4],
    /// Compass heading (clockwise from north), roll, pitch (rad), as the BNO055 reports.
    pub euler_rad: [f64; 3],
    pub temperature_c: f64,
}

fn gauss(rng: &mut impl Rng, sigma: f64) -> f64 {
    Normal::new(0.0, sigma.max(0.0)).map(|n| n.sample(rng)).unwrap_or(0.0)
}

impl ImuModel {
    /// The forward acceleration and the yaw rate averaged since the previous reading, as
    /// the sensor's low-pass filters deliver them (the BNO055's accelerometer bandwidth is
    /// 62.5 Hz, its gyroscope's 32 Hz, at 100 Hz output). The physics step's own
    /// derivatives carry the wheel-slip noise of one 5 ms step; sampling them every other
    /// step aliases that noise into motion whose integral is not the robot's.
    fn averaged(&mut self, snap: &Snapshot) -> (f64, f64) {
        match self.last_motion {
            Some((t, v, yaw)) if snap.t > t => {
                let dt = snap.t - t;
                let dyaw = (snap.robot.yaw - yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                    - std::f64::consts::PI;
                self.last_averages = ((snap.v_mps - v) / dt, dyaw / dt);
                self.last_motion = Some((snap.t, snap.v_mps, snap.robot.yaw));
            }
            Some(_) => {} // the same instant read again: the same reading
            None => {
                self.last_averages = (snap.accel_mps2, snap.omega_radps);
                self.last_motion = Some((snap.t, snap.v_mps, snap.robot.yaw));
            }
        }
        self.last_averages
    }

    /// A reading at `snap`, `dt_s` after the previous one (for the bias random walk).
    pub fn measure(&mut self, snap: &Snapshot, dt_s: f64, rng: &mut impl Rng) -> ImuReading {
        if self.gyro_walk > 0.0 {
            for w in &mut self.walk {
                *w += gauss(rng, self.gyro_walk * dt_s.max(0.0).sqrt());
            }
        }
        // Specific force on a flat floor: forward acceleration, centripetal v·ω to the
        // left, and the floor's push against gravity.
        let (forward, omega) = self.averaged(snap);
        let lin = [forward, snap.v_mps * omega, 0.0];
        let mut accel = [lin[0] + self.accel_bias_mps2[0], lin[1] + self.accel_bias_mps2[1], G];
        for a in &mut accel {
            *a += gauss(rng, self.sigma_accel_mps2);
        }
        let mut gyro = [0.0, 0.0, omega];
        for k in 0..3 {
            gyro[k] += self.gyro_bias_radps[k] + self.walk[k] + gauss(rng, self.sigma_gyro_radps);
        }
        let (s, c) = snap.robot.yaw.sin_cos();
        let b = self.earth_field_tesla;
        let mut mag = [c * b[0] + s * b[1], -s * b[0] + c * b[1], b[2]];
        for m in &mut mag {
            *m += gauss(rng, self.sigma_mag_tesla);
        }
        let yaw = snap.robot.yaw + gauss(rng, self.sigma_yaw_rad);
        let half = yaw / 2.0;
        ImuReading {
            accel_mps2: accel,
            linear_accel_mps2: [accel[0], accel[1], accel[2] - G],
            gravity_mps2: [0.0, 0.0, G],
            gyro_radps: gyro,
            mag_tesla: mag,
            quaternion: [half.cos(), 0.0, 0.0, half.sin()],
            euler_rad: [(-yaw).rem_euclid(std::f64::consts::TAU), 0.0, 0.0],
            temperature_c: 25.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn a_robot_at_rest_feels_gravity_and_earths_field() {
        let mut m = ImuModel::default();
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let snap =
            Snapshot { robot: Pose2D { yaw: std::f64::consts::FRAC_PI_2, ..Default::default() }, ..Default::default() };
        let n = 2000;
        let mut sum = [0.0; 3];
        let mut sq = 0.0;
        for _ in 0..n {
            let r = m.measure(&snap, 0.01, &mut rng);
            for k in 0..3 {
                sum[k] += r.accel_mps2[k];
            }
            sq += (r.gyro_radps[2]).powi(2);
            // Facing +y (yaw 90°), north (world +x) is on the robot's right: -y in base.
            assert!(r.mag_tesla[1] < 0.0);
        }
        assert!((sum[2] / n as f64 - G).abs() < 0.002);
        let sd = (sq / n as f64).sqrt();
        assert!((sd - 0.14f64.to_radians()).abs() < 0.0003, "gyro noise sd {sd}");
    }

    #[test]
    fn turning_shows_as_yaw_rate_and_centripetal_force() {
        let mut m = ImuModel {
            sigma_accel_mps2: 0.0,
            sigma_gyro_radps: 0.0,
            sigma_mag_tesla: 0.0,
            accel_bias_mps2: [0.0; 2],
            ..Default::default()
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let snap = Snapshot { v_mps: 0.15, omega_radps: 0.5, ..Default::default() };
        let r = m.measure(&snap, 0.01, &mut rng);
        assert_eq!(r.gyro_radps[2], 0.5);
        assert!((r.accel_mps2[1] - 0.075).abs() < 1e-12);
    }

    #[test]
    fn the_reported_acceleration_integrates_to_the_speed_change() {
        // A robot whose speed jitters every 5 ms physics step (wheel slip), read every
        // 10 ms: the readings must add up to the speed change, not to the aliased sum of
        // every other step's derivative.
        let mut m = ImuModel { sigma_accel_mps2: 0.0, accel_bias_mps2: [0.0; 2], ..Default::default() };
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut snap = Snapshot::default();
        let (mut integral, mut v) = (0.0, 0.0);
        m.measure(&snap, 0.01, &mut rng);
        for step in 1..=400 {
            let v_new = 0.15 * (step as f64 / 400.0) + if step % 2 == 0 { 0.002 } else { -0.002 };
            snap.t = step as f64 * 0.005;
            snap.accel_mps2 = (v_new - v) / 0.005;
            snap.v_mps = v_new;
            v = v_new;
            if step % 2 == 0 {
                integral += m.measure(&snap, 0.01, &mut rng).linear_accel_mps2[0] * 0.01;
            }
        }
        assert!((integral - v).abs() < 1e-9, "integral {integral} vs speed {v}");
    }
}
