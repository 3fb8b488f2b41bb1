//! The robot's body: a differential drive (wheelbase 0.30 m, wheel radius 0.05 m, the
//! paper's) whose wheels follow their commanded speeds through a first-order actuator lag,
//! with wheel slip noise, integrated exactly along arcs.

use ipc_types::Pose2D;
use rand::Rng;
use rand_distr::{Distribution, Normal};

#[derive(Debug, Clone, PartialEq)]
pub struct RobotParams {
    pub wheel_base_m: f64,
    pub wheel_radius_m: f64,
    /// Footprint radius (m): the robot's extent for collision checks.
    pub radius_m: f64,
    /// Time constant of the wheel speed response (s); 0 = instantaneous.
    pub actuator_lag_s: f64,
    /// Relative wheel speed noise σ (slip), e.g. 0.01 = 1 %.
    pub slip_sigma: f64,
    /// Correlation time of the slip (s): a wheel slips for a while on a patch of floor,
    /// not independently every physics step (which would be 200 Hz white noise on the
    /// robot's speed, faster than any sensor's bandwidth).
    pub slip_correlation_s: f64,
    /// A motor controller stops on its own when commands stop coming for this long (s).
    pub command_timeout_s: f64,
}

impl Default for RobotParams {
    fn default() -> Self {
        Self {
            wheel_base_m: 0.30,
            wheel_radius_m: 0.05,
            radius_m: 0.2,
            actuator_lag_s: 0.05,
            slip_sigma: 0.01,
            slip_correlation_s: 0.2,
            command_timeout_s: 0.1,
        }
    }
}

/// What the motor controller drove the wheels to since the last ground truth: the command
/// behind the last non-zero target and until when that target was in force. Stale motion
/// is measured from this, at the wheels, not from what the base said it applied.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Drive {
    /// `command_stamp_ns` of the applied motion behind the target (0: none non-zero).
    pub command_stamp_ns: u64,
    /// The end of the last interval with a non-zero target (ns).
    pub until_ns: u64,
}

impl Drive {
    /// The wheels were driven to `target` on behalf of `command_stamp_ns` up to `until_ns`.
    pub fn held(&mut self, target: [f64; 2], command_stamp_ns: u64, until_ns: u64) {
        if target != [0.0; 2] {
            *self = Self { command_stamp_ns, until_ns };
        }
    }

    /// What was driven since the last call (for the truth message), and forget it.
    pub fn take(&mut self) -> Self {
        std::mem::take(self)
    }
}

/// The robot's state.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Robot {
    pub pose: Pose2D,
    /// Actual wheel speeds (rad/s), left and right.
    pub wheels: [f64; 2],
    /// Forward speed, its rate of change, yaw rate.
    pub v_mps: f64,
    pub accel_mps2: f64,
    pub omega_radps: f64,
    /// Each wheel's current relative slip (Gauss–Markov, σ `slip_sigma`).
    pub slip: [f64; 2],
}

impl Robot {
    pub fn at(pose: Pose2D) -> Self {
        Self { pose, ..Self::default() }
    }

    /// Advances by `dt` with the wheels commanded to `target` (rad/s).
    pub fn step(&mut self, p: &RobotParams, target: [f64; 2], dt: f64, rng: &mut impl Rng) {
        if dt <= 0.0 {
            return;
        }
        // The wheels relax to their targets exponentially over the step: the pose moves on
        // the step's mean speeds (what a gyro or an odometer averages over it), and the
        // speeds reported are those at its end. (Integrating on the end speeds made the
        // robot's heading lead the continuous ramp by half a step: a gyro sample straddling
        // a command step read 13 of its σ away from the ramp the base really makes.)
        let (keep, mean_keep) = if p.actuator_lag_s > 0.0 {
            let keep = (-dt / p.actuator_lag_s).exp();
            (keep, p.actuator_lag_s / dt * (1.0 - keep))
        } else {
            (0.0, 0.0)
        };
        let mut mean_wheels = [0.0; 2];
        for k in 0..2 {
            mean_wheels[k] = target[k] + (self.wheels[k] - target[k]) * mean_keep;
            self.wheels[k] = target[k] + (self.wheels[k] - target[k]) * keep;
        }
        // First-order Gauss–Markov slip: stationary σ = slip_sigma, correlation time τ.
        let tau = p.slip_correlation_s;
        let keep = if tau > 0.0 { (-dt / tau).exp() } else { 0.0 };
        let drive = p.slip_sigma.max(0.0) * (1.0 - keep * keep).sqrt();
        for k in 0..2 {
            let n = Normal::new(0.0, drive).map(|d| d.sample(rng)).unwrap_or(0.0);
            self.slip[k] = keep * self.slip[k] + n;
        }
        let body = |wheels: [f64; 2]| {
            let l = wheels[0] * (1.0 + self.slip[0]) * p.wheel_radius_m;
            let r = wheels[1] * (1.0 + self.slip[1]) * p.wheel_radius_m;
            ((l + r) / 2.0, (r - l) / p.wheel_base_m)
        };
        let (v, w) = body(mean_wheels);
        let (v_end, w_end) = body(self.wheels);
        self.accel_mps2 = (v_end - self.v_mps) / dt;
        self.v_mps = v_end;
        self.omega_radps = w_end;
        let yaw = self.pose.yaw;
        if w.abs() < 1e-9 {
            self.pose.x += v * dt * yaw.cos();
            self.pose.y += v * dt * yaw.sin();
        } else {
            // Exact integration along the arc of radius v / ω.
            let new_yaw = yaw + w * dt;
            self.pose.x += v / w * (new_yaw.sin() - yaw.sin());
            self.pose.y -= v / w * (new_yaw.cos() - yaw.cos());
            self.pose.yaw = new_yaw;
        }
        self.pose.yaw = ipc_types::wrap(self.pose.yaw);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn exact() -> RobotParams {
        RobotParams { actuator_lag_s: 0.0, slip_sigma: 0.0, ..RobotParams::default() }
    }

    /// A turn commanded from rest: the wheels' yaw rate relaxes to ω through the lag τ, so
    /// the heading after T is ω·(T − τ(1 − e^(−T/τ))), in steps of any size.
    #[test]
    fn the_heading_integrates_the_wheels_ramp_exactly() {
        let p = RobotParams { slip_sigma: 0.0, ..RobotParams::default() };
        let (w, tau) = (0.8, p.actuator_lag_s);
        let half = p.wheel_base_m / 2.0 * w / p.wheel_radius_m;
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        for steps in [1, 10, 20] {
            let mut robot = Robot::default();
            for _ in 0..steps {
                robot.step(&p, [-half, half], 0.1 / steps as f64, &mut rng);
            }
            let exact = w * (0.1 - tau * (1.0 - (-0.1 / tau).exp()));
            assert!((robot.pose.yaw - exact).abs() < 1e-9, "{steps} steps: {} vs {exact}", robot.pose.yaw);
            let end = w * (1.0 - (-0.1 / tau).exp());
            assert!((robot.omega_radps - end).abs() < 1e-9, "the yaw rate at the end of the step");
        }
    }

    #[test]
    fn straight_and_circle() {
        let p = exact();
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mut r = Robot::default();
        for _ in 0..100 {
            r.step(&p, [3.0, 3.0], 0.01, &mut rng); // 0.15 m/s for 1 s
        }
        assert!((r.pose.x - 0.15).abs() < 1e-12 && r.pose.y.abs() < 1e-12);
        // ω = 1 rad/s at v = 0.15: right wheel faster; a full circle in 2π s.
        let mut r = Robot::default();
        let (v, w) = (0.15, 1.0);
        let target = [(v - w * 0.15) / 0.05, (v + w * 0.15) / 0.05];
        for _ in 0..6283 {
            r.step(&p, target, 0.001, &mut rng);
        }
        assert!(r.pose.x.abs() < 1e-3 && r.pose.y.abs() < 1e-3, "back at the start: {:?}", r.pose);
        assert!((r.omega_radps - 1.0).abs() < 1e-9);
    }

    #[test]
    fn the_lag_slows_the_response() {
        let p = RobotParams { slip_sigma: 0.0, ..RobotParams::default() };
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mut r = Robot::default();
        r.step(&p, [3.0, 3.0], 0.05, &mut rng);
        assert!((r.v_mps - 0.15 * (1.0 - (-1.0f64).exp())).abs() < 1e-9, "one time constant: 63 %");
    }
}
