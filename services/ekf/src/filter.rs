//! The robot-state EKF.
//!
//! State `[px, py, θ, v, a, ω, b_g, b_ax, b_ay]`: world position, yaw, forward speed,
//! forward acceleration, yaw rate, gyro z bias, accelerometer x and y biases. A unicycle state builds the non-holonomic
//! constraint in (velocity only along the heading, no sideways drift). Measurements, each a
//! scalar update in Joseph form (covariance stays symmetric positive definite):
//! - gyro z = ω + b_g; accelerometer x = a + b_ax; accelerometer y = v·ω + b_ay
//!   (centripetal);
//! - yaw from the IMU's fused orientation (wrapped innovation);
//! - the applied (v, ω) as a pseudo-measurement (the base's output: odometry without
//!   encoders, loose enough for the wheels' lag and slip);
//! - zero-velocity updates while the applied command has been zero for a while, which also
//!   makes the gyro and accelerometer biases observable (the command keeps the mean
//!   acceleration honest while driving).
//!
//! Innovations beyond a χ² gate are rejected as outliers and counted.

pub use ipc_types::{wrap, yaw_of};
use nalgebra::{SMatrix, SVector};

pub const N: usize = 9;
pub type State = SVector<f64, N>;
pub type Cov = SMatrix<f64, N, N>;

pub const PX: usize = 0;
pub const PY: usize = 1;
pub const TH: usize = 2;
pub const V: usize = 3;
pub const A: usize = 4;
pub const W: usize = 5;
pub const BG: usize = 6;
pub const BAX: usize = 7;
pub const BAY: usize = 8;

/// How many noise σ an IMU reading at rest may stray (see [`RobotFilter::imu_at_rest`]).
pub const REST_SIGMAS: f64 = 5.0;

/// Noise and gates. Defaults: the paper's sensor values.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FilterNoise {
    /// Accelerometer σ (m/s²): the paper's 0.0019 g.
    pub accel_mps2: f64,
    /// Gyroscope σ (rad/s): the paper's 0.14 °/s.
    pub gyro_radps: f64,
    /// Yaw of the fused orientation σ (rad).
    pub yaw_rad: f64,
    /// Applied-motion pseudo-measurement σ: speed (m/s) and yaw rate (rad/s).
    pub command_v_mps: f64,
    pub command_w_radps: f64,
    /// Process noise: jerk (m/s³), yaw acceleration (rad/s²), gyro bias walk (rad/s/√s),
    /// accelerometer bias walk (m/s²/√s).
    pub jerk: f64,
    pub yaw_accel: f64,
    pub bias_walk: f64,
    pub accel_bias_walk: f64,
    /// Floor of the process noise on every state (the paper's Q σ = 0.001).
    pub floor: f64,
    /// Innovations with NIS above this are outliers (χ², 1 dof; 16 ≈ 4σ).
    pub gate: f64,
}

impl Default for FilterNoise {
    fn default() -> Self {
        Self {
            accel_mps2: 0.0019 * 9.80665,
            gyro_radps: 0.14f64.to_radians(),
            yaw_rad: 1.0f64.to_radians(),
            command_v_mps: 0.005,
            command_w_radps: 0.05,
            jerk: 30.0,
            yaw_accel: 3.0,
            bias_walk: 1e-4,
            accel_bias_walk: 1e-4,
            floor: 0.001,
            gate: 16.0,
        }
    }
}

#[derive(Debug, Clone)]
pub struct RobotFilter {
    pub x: State,
    pub p: Cov,
    pub noise: FilterNoise,
    /// Innovations rejected by the gate.
    pub outliers: u64,
}

/// One scalar measurement: value, model, Jacobian, variance, and whether it is an angle.
pub struct Scalar {
    pub z: f64,
    pub h: f64,
    pub jac: SVector<f64, N>,
    pub r: f64,
    pub angle: bool,
    /// Subject to the outlier gate (sensor data); the applied motion is our own output and
    /// legitimately jumps when a command starts, so it is not gated.
    pub gated: bool,
}

impl RobotFilter {
    pub fn new(px: f64, py: f64, yaw: f64, noise: FilterNoise) -> Self {
        let mut x = State::zeros();
        x[PX] = px;
        x[PY] = py;
        x[TH] = yaw;
        let p = Cov::from_diagonal(&SVector::from([1e-4, 1e-4, 1e-3, 1e-4, 1e-2, 1e-2, 1e-4, 1e-3, 1e-3]));
        Self { x, p, noise, outliers: 0 }
    }

    /// The motion model over `dt` and its Jacobian.
    pub fn transition(x: &State, dt: f64) -> (State, Cov) {
        let (s, c) = x[TH].sin_cos();
        let mut n = *x;
        n[PX] += x[V] * c * dt;
        n[PY] += x[V] * s * dt;
        n[TH] = wrap(x[TH] + x[W] * dt);
        n[V] += x[A] * dt;
        let mut f = Cov::identity();
        f[(PX, TH)] = -x[V] * s * dt;
        f[(PX, V)] = c * dt;
        f[(PY, TH)] = x[V] * c * dt;
        f[(PY, V)] = s * dt;
        f[(TH, W)] = dt;
        f[(V, A)] = dt;
        (n, f)
    }

    pub fn predict(&mut self, dt: f64) {
        if !(dt > 0.0 && dt < 1.0) {
            return;
        }
        let (n, f) = Self::transition(&self.x, dt);
        let q = &self.noise;
        let fl = q.floor * q.floor * dt;
        let mut qd = SVector::<f64, N>::from_element(fl);
        qd[A] += q.jerk * q.jerk * dt;
        qd[W] += q.yaw_accel * q.yaw_accel * dt;
        qd[BG] += q.bias_walk * q.bias_walk * dt;
        qd[BAX] += q.accel_bias_walk * q.accel_bias_walk * dt;
        qd[BAY] += q.accel_bias_walk * q.accel_bias_walk * dt;
        self.x = n;
        self.p = f * self.p * f.transpose() + Cov::from_diagonal(&qd);
        self.symmetrize();
    }

    fn symmetrize(&mut self) {
        self.p = (self.p + self.p.transpose()) * 0.5;
    }

    /// Joseph-form scalar update; false when gated out.
    pub fn update(&mut self, m: Scalar) -> bool {
        let mut y = m.z - m.h;
        if m.angle {
            y = wrap(y);
        }
        let ph = self.p * m.jac;
        let s = m.jac.dot(&ph) + m.r;
        if !(s.is_finite() && s > 0.0 && y.is_finite()) {
            return false;
        }
        if m.gated && y * y / s > self.noise.gate {
            self.outliers += 1;
            return false;
        }
        let k = ph / s;
        self.x += k * y;
        self.x[TH] = wrap(self.x[TH]);
        let ikh = Cov::identity() - k * m.jac.transpose();
        self.p = ikh * self.p * ikh.transpose() + k * k.transpose() * m.r;
        self.symmetrize();
        true
    }

    fn unit(i: usize) -> SVector<f64, N> {
        let mut e = SVector::zeros();
        e[i] = 1.0;
        e
    }

    pub fn update_gyro(&mut self, gz: f64) -> bool {
        let r = self.noise.gyro_radps.powi(2);
        self.update(Scalar {
            z: gz,
            h: self.x[W] + self.x[BG],
            jac: Self::unit(W) + Self::unit(BG),
            r,
            angle: false,
            gated: true,
        })
    }

    pub fn update_accel(&mut self, ax: f64, ay: f64) -> (bool, bool) {
        let r = self.noise.accel_mps2.powi(2);
        let jac = Self::unit(A) + Self::unit(BAX);
        let okx = self.update(Scalar { z: ax, h: self.x[A] + self.x[BAX], jac, r, angle: false, gated: true });
        let mut jac = Self::unit(BAY);
        jac[V] = self.x[W];
        jac[W] = self.x[V];
        let h = self.x[V] * self.x[W] + self.x[BAY];
        let oky = self.update(Scalar { z: ay, h, jac, r, angle: false, gated: true });
        (okx, oky)
    }

    pub fn update_yaw(&mut self, yaw: f64) -> bool {
        let r = self.noise.yaw_rad.powi(2);
        self.update(Scalar { z: yaw, h: self.x[TH], jac: Self::unit(TH), r, angle: true, gated: true })
    }

    pub fn update_command(&mut self, v: f64, w: f64) -> (bool, bool) {
        let (rv, rw) = (self.noise.command_v_mps.powi(2), self.noise.command_w_radps.powi(2));
        let a = self.update(Scalar { z: v, h: self.x[V], jac: Self::unit(V), r: rv, angle: false, gated: false });
        let b = self.update(Scalar { z: w, h: self.x[W], jac: Self::unit(W), r: rw, angle: false, gated: false });
        (a, b)
    }

    /// Whether an IMU sample agrees that the robot stands: bias-corrected accelerations and
    /// yaw rate within [`REST_SIGMAS`] of their noise. The applied command says the wheels
    /// were told to stop; this says they have (and not yet started again: the sample that
    /// sees a start can arrive before the command that caused it).
    pub fn imu_at_rest(&self, gz: f64, ax: f64, ay: f64) -> bool {
        let (sa, sg) = (REST_SIGMAS * self.noise.accel_mps2, REST_SIGMAS * self.noise.gyro_radps);
        (ax - self.x[BAX]).abs() < sa && (ay - self.x[BAY]).abs() < sa && (gz - self.x[BG]).abs() < sg
    }

    /// The robot stands still: speed, acceleration and yaw rate are zero.
    pub fn zero_velocity(&mut self) {
        for i in [V, A, W] {
            let h = self.x[i];
            self.update(Scalar { z: 0.0, h, jac: Self::unit(i), r: 1e-8, angle: false, gated: false });
        }
    }

    /// All variances positive and the matrix symmetric (a cheap SPD sanity check).
    pub fn healthy(&self) -> bool {
        self.x.iter().all(|v| v.is_finite())
            && (0..N).all(|i| self.p[(i, i)] > 0.0 && self.p[(i, i)].is_finite())
            && (self.p - self.p.transpose()).abs().max() < 1e-9
            && self.p.cholesky().is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transition_jacobian_matches_finite_differences() {
        let x = State::from([1.0, -0.5, 0.7, 0.12, 0.05, 0.3, 0.01, 0.02, -0.01]);
        let dt = 0.01;
        let (_, f) = RobotFilter::transition(&x, dt);
        for j in 0..N {
            let mut xp = x;
            let mut xm = x;
            xp[j] += 1e-6;
            xm[j] -= 1e-6;
            let (fp, _) = RobotFilter::transition(&xp, dt);
            let (fm, _) = RobotFilter::transition(&xm, dt);
            for i in 0..N {
                let num = (fp[i] - fm[i]) / 2e-6;
                assert!((num - f[(i, j)]).abs() < 1e-6, "dF[{i},{j}] = {} vs {num}", f[(i, j)]);
            }
        }
    }

    #[test]
    fn straight_drive_on_commands_and_imu_tracks_truth() {
        let mut f = RobotFilter::new(0.0, 0.0, 0.0, FilterNoise::default());
        let dt = 0.01;
        for _ in 0..1000 {
            f.predict(dt);
            f.update_gyro(0.0);
            f.update_accel(0.0, 0.0);
            f.update_yaw(0.0);
            f.update_command(0.15, 0.0);
        }
        assert!((f.x[PX] - 1.5).abs() < 0.05, "{}", f.x[PX]);
        assert!(f.x[PY].abs() < 1e-6 && (f.x[V] - 0.15).abs() < 0.005);
        assert!(f.healthy());
    }

    #[test]
    fn zero_velocity_updates_reveal_the_gyro_bias() {
        let mut f = RobotFilter::new(0.0, 0.0, 0.0, FilterNoise::default());
        for _ in 0..500 {
            f.predict(0.01);
            f.zero_velocity();
            f.update_gyro(0.02); // a biased gyro on a robot at rest
        }
        assert!((f.x[BG] - 0.02).abs() < 0.002, "bias {}", f.x[BG]);
        assert!(f.x[W].abs() < 0.002);
        assert!(f.healthy());
    }

    #[test]
    fn zero_velocity_updates_reveal_the_accelerometer_biases() {
        let mut f = RobotFilter::new(0.0, 0.0, 0.0, FilterNoise::default());
        for _ in 0..500 {
            f.predict(0.01);
            f.zero_velocity();
            f.update_accel(0.03, -0.02); // a biased accelerometer on a robot at rest
        }
        assert!((f.x[BAX] - 0.03).abs() < 0.002 && (f.x[BAY] + 0.02).abs() < 0.002, "{:?}", f.x);
        assert!(f.x[A].abs() < 0.002 && f.x[V].abs() < 1e-3);
        assert!(f.healthy());
    }

    #[test]
    fn outliers_are_gated() {
        let mut f = RobotFilter::new(0.0, 0.0, 0.0, FilterNoise::default());
        for _ in 0..100 {
            f.predict(0.01);
            f.update_gyro(0.0);
        }
        assert!(!f.update_gyro(5.0), "a 5 rad/s spike on a calm robot is an outlier");
        assert_eq!(f.outliers, 1);
        assert!(!f.update(Scalar {
            z: f64::NAN,
            h: 0.0,
            jac: RobotFilter::unit(V),
            r: 1.0,
            angle: false,
            gated: true
        }));
    }

    #[test]
    fn yaw_wraps_around_pi() {
        let mut f = RobotFilter::new(0.0, 0.0, 3.1, FilterNoise::default());
        assert!(f.update_yaw(-3.1), "−3.1 rad is 0.08 rad away from 3.1, not 6.2");
        assert!(f.x[TH].abs() > 3.0);
    }
}
