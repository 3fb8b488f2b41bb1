//! The robot-state EKF.
//!
//! State `[px, py, θ, v, a, ω, b_g, b_ax, b_ay]`: world position, yaw, forward speed,
//! forward acceleration, yaw rate, gyro z bias, accelerometer x and y biases. A unicycle state builds the non-holonomic
//! constraint in (velocity only along the heading, no sideways drift). Measurements, each a
//! scalar update in Joseph form (covariance stays symmetric positive definite):
//! - gyro z = ω + b_g; accelerometer x = a + b_ax; accelerometer y = v·ω + b_ay
//!   (centripetal);
//! - yaw from the IMU's fused orientation (wrapped innovation);
//! - the applied speed as a pseudo-measurement (the base's output: odometry without
//!   encoders, loose enough for the wheels' lag and slip);
//! - the applied yaw rate as the motion model's control input ([`YawControl`]): the wheels
//!   steer to it through a first-order lag, and the yaw rate changes as that response
//!   does, plus a small random walk (slip, lag mismatch) that also lets it keep a lasting
//!   deviation (a pushed robot). Without it the yaw rate was a random walk needing 3 rad/s²
//!   of noise to follow the base's steps, lagging them, and claiming ±0.2 rad/s 5 ms after
//!   a gyro sample;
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
    /// Applied-speed pseudo-measurement σ (m/s).
    pub command_v_mps: f64,
    /// Process noise: jerk (m/s³); yaw acceleration (rad/s²/√s) with no applied command
    /// known, and beside it while the wheels follow one (slip, lag mismatch); gyro bias
    /// walk (rad/s/√s), accelerometer bias walk (m/s²/√s).
    pub jerk: f64,
    pub yaw_accel: f64,
    pub yaw_accel_following: f64,
    pub bias_walk: f64,
    pub accel_bias_walk: f64,
    /// Floor of the process noise on every state (the paper's Q σ = 0.001).
    pub floor: f64,
    /// Innovations with NIS above this are outliers (χ², 1 dof; 16 ≈ 4σ).
    pub gate: f64,
    /// How uncertain an IMU sample's stamp is (s): a UART read and the driver's wake-up.
    /// While the wheels ramp to a new command, a gyro reading is worth that much less:
    /// its variance grows by (ω̇ σ)².
    pub imu_stamp_sigma_s: f64,
}

impl Default for FilterNoise {
    fn default() -> Self {
        Self {
            accel_mps2: 0.0019 * 9.80665,
            gyro_radps: 0.14f64.to_radians(),
            yaw_rad: 1.0f64.to_radians(),
            command_v_mps: 0.005,
            jerk: 30.0,
            yaw_accel: 3.0,
            yaw_accel_following: 0.05,
            bias_walk: 1e-4,
            accel_bias_walk: 1e-4,
            floor: 0.001,
            gate: 16.0,
            imu_stamp_sigma_s: 0.003,
        }
    }
}

/// The motion model's control input: the yaw rate the base told the wheels to make, the
/// wheels' nominal response to it so far, and their first-order lag (s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YawControl {
    pub target_radps: f64,
    pub nominal_radps: f64,
    pub lag_s: f64,
}

impl YawControl {
    fn keep(&self, dt: f64) -> f64 {
        if self.lag_s > 0.0 { (-dt / self.lag_s).exp() } else { 0.0 }
    }

    /// Over `dt`: the nominal response's change, and its integral beyond `nominal · dt`.
    pub fn ramp(&self, dt: f64) -> (f64, f64) {
        let gap = self.target_radps - self.nominal_radps;
        let done = 1.0 - self.keep(dt);
        (gap * done, gap * (dt - self.lag_s.max(0.0) * done))
    }

    /// How fast the nominal response changes now (rad/s²).
    pub fn rate_of_change(&self) -> f64 {
        if self.lag_s > 0.0 { (self.target_radps - self.nominal_radps) / self.lag_s } else { 0.0 }
    }

    /// The nominal response `dt` later.
    pub fn advanced(self, dt: f64) -> Self {
        Self { nominal_radps: self.nominal_radps + self.ramp(dt).0, ..self }
    }

    /// A new target from now on, the response continuing from where it is.
    pub fn retargeted(self, target_radps: f64) -> Self {
        Self { target_radps, ..self }
    }
}

/// The gated measurement channels, each with its run of consecutive rejections.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    Gyro,
    AccelX,
    AccelY,
    Yaw,
}

/// After this many rejections in a row a channel is not an outlier but a filter that lost
/// it (a model that no longer fits: a pushed robot, a base lagging more than configured):
/// the state it measures is let go, so that the next reading is taken.
pub const REACQUIRE_AFTER: u32 = 10;

#[derive(Debug, Clone)]
pub struct RobotFilter {
    pub x: State,
    pub p: Cov,
    pub noise: FilterNoise,
    /// The applied yaw rate the wheels follow, when known (the estimator sets it).
    pub control: Option<YawControl>,
    /// Innovations rejected by the gate.
    pub outliers: u64,
    /// Times a channel was reacquired after [`REACQUIRE_AFTER`] rejections in a row.
    pub reacquired: u64,
    rejected_in_row: [u32; 4],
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

impl Channel {
    /// The state that a run of rejections on this channel lets go.
    fn state(self) -> usize {
        match self {
            Channel::Gyro => W,
            Channel::AccelX => A,
            Channel::AccelY => BAY,
            Channel::Yaw => TH,
        }
    }
}

impl RobotFilter {
    pub fn new(px: f64, py: f64, yaw: f64, noise: FilterNoise) -> Self {
        let mut x = State::zeros();
        x[PX] = px;
        x[PY] = py;
        x[TH] = yaw;
        let p = Cov::from_diagonal(&SVector::from([1e-4, 1e-4, 1e-3, 1e-4, 1e-2, 1e-2, 1e-4, 1e-3, 1e-3]));
        Self { x, p, noise, control: None, outliers: 0, reacquired: 0, rejected_in_row: [0; 4] }
    }

    /// The motion model over `dt` and its Jacobian. With a control input the yaw rate
    /// changes as the wheels' nominal response does, and the heading takes that ramp's
    /// exact integral (the change is known, so the Jacobian is the free model's).
    pub fn transition(x: &State, dt: f64, control: Option<YawControl>) -> (State, Cov) {
        let (s, c) = x[TH].sin_cos();
        let (dw, turn) = control.map_or((0.0, 0.0), |u| u.ramp(dt));
        let mut n = *x;
        n[PX] += x[V] * c * dt;
        n[PY] += x[V] * s * dt;
        n[TH] = wrap(x[TH] + x[W] * dt + turn);
        n[W] += dw;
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
        let (n, f) = Self::transition(&self.x, dt, self.control);
        let q = &self.noise;
        let fl = q.floor * q.floor * dt;
        let mut qd = SVector::<f64, N>::from_element(fl);
        qd[A] += q.jerk * q.jerk * dt;
        let yaw_accel = if self.control.is_some() { q.yaw_accel_following } else { q.yaw_accel };
        qd[W] += yaw_accel * yaw_accel * dt;
        qd[BG] += q.bias_walk * q.bias_walk * dt;
        qd[BAX] += q.accel_bias_walk * q.accel_bias_walk * dt;
        qd[BAY] += q.accel_bias_walk * q.accel_bias_walk * dt;
        self.x = n;
        self.control = self.control.map(|u| u.advanced(dt));
        self.p = f * self.p * f.transpose() + Cov::from_diagonal(&qd);
        self.symmetrize();
    }

    fn symmetrize(&mut self) {
        self.p = (self.p + self.p.transpose()) * 0.5;
    }

    /// Joseph-form scalar update; false when gated out.
    pub fn update(&mut self, m: Scalar) -> bool {
        self.update_on(None, m)
    }

    /// [`Self::update`] of a measurement from `channel`: after [`REACQUIRE_AFTER`] gated
    /// rejections in a row, the state the channel measures takes the innovation into its
    /// variance, and the reading is used.
    fn update_on(&mut self, channel: Option<Channel>, m: Scalar) -> bool {
        let mut y = m.z - m.h;
        if m.angle {
            y = wrap(y);
        }
        let mut ph = self.p * m.jac;
        let mut s = m.jac.dot(&ph) + m.r;
        if !(s.is_finite() && s > 0.0 && y.is_finite()) {
            return false;
        }
        if m.gated && y * y / s > self.noise.gate {
            let Some(ch) = channel else {
                self.outliers += 1;
                return false;
            };
            let run = &mut self.rejected_in_row[ch as usize];
            if *run < REACQUIRE_AFTER {
                *run += 1;
                self.outliers += 1;
                return false;
            }
            let i = ch.state();
            self.p[(i, i)] += y * y;
            self.reacquired += 1;
            ph = self.p * m.jac;
            s = m.jac.dot(&ph) + m.r;
        }
        if let Some(ch) = channel {
            self.rejected_in_row[ch as usize] = 0;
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
        let ramp = self.control.map_or(0.0, |u| u.rate_of_change());
        let r = self.noise.gyro_radps.powi(2) + (ramp * self.noise.imu_stamp_sigma_s).powi(2);
        self.update_on(
            Some(Channel::Gyro),
            Scalar {
                z: gz,
                h: self.x[W] + self.x[BG],
                jac: Self::unit(W) + Self::unit(BG),
                r,
                angle: false,
                gated: true,
            },
        )
    }

    pub fn update_accel(&mut self, ax: f64, ay: f64) -> (bool, bool) {
        let r = self.noise.accel_mps2.powi(2);
        let jac = Self::unit(A) + Self::unit(BAX);
        let okx = self.update_on(
            Some(Channel::AccelX),
            Scalar { z: ax, h: self.x[A] + self.x[BAX], jac, r, angle: false, gated: true },
        );
        let mut jac = Self::unit(BAY);
        jac[V] = self.x[W];
        jac[W] = self.x[V];
        let h = self.x[V] * self.x[W] + self.x[BAY];
        let oky = self.update_on(Some(Channel::AccelY), Scalar { z: ay, h, jac, r, angle: false, gated: true });
        (okx, oky)
    }

    pub fn update_yaw(&mut self, yaw: f64) -> bool {
        let r = self.noise.yaw_rad.powi(2);
        self.update_on(
            Some(Channel::Yaw),
            Scalar { z: yaw, h: self.x[TH], jac: Self::unit(TH), r, angle: true, gated: true },
        )
    }

    /// The applied speed, seen through the wheels' lag, as a measurement of the speed (the
    /// applied yaw rate is the model's control input instead: [`Self::control`]).
    pub fn update_command_speed(&mut self, v: f64) -> bool {
        let r = self.noise.command_v_mps.powi(2);
        self.update(Scalar { z: v, h: self.x[V], jac: Self::unit(V), r, angle: false, gated: false })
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
        let controls = [
            None,
            Some(YawControl { target_radps: -0.4, nominal_radps: 0.1, lag_s: 0.05 }),
            Some(YawControl { target_radps: 0.2, nominal_radps: 0.0, lag_s: 0.0 }),
        ];
        for control in controls {
            let (_, f) = RobotFilter::transition(&x, dt, control);
            for j in 0..N {
                let mut xp = x;
                let mut xm = x;
                xp[j] += 1e-6;
                xm[j] -= 1e-6;
                let (fp, _) = RobotFilter::transition(&xp, dt, control);
                let (fm, _) = RobotFilter::transition(&xm, dt, control);
                for i in 0..N {
                    let num = (fp[i] - fm[i]) / 2e-6;
                    assert!((num - f[(i, j)]).abs() < 1e-6, "{control:?}: dF[{i},{j}] = {} vs {num}", f[(i, j)]);
                }
            }
        }
    }

    #[test]
    fn straight_drive_on_commands_and_imu_tracks_truth() {
        let mut f = RobotFilter::new(0.0, 0.0, 0.0, FilterNoise::default());
        f.control = Some(YawControl { target_radps: 0.0, nominal_radps: 0.0, lag_s: 0.05 });
        let dt = 0.01;
        for _ in 0..1000 {
            f.predict(dt);
            f.update_gyro(0.0);
            f.update_accel(0.0, 0.0);
            f.update_yaw(0.0);
            f.update_command_speed(0.15);
        }
        assert!((f.x[PX] - 1.5).abs() < 0.05, "{}", f.x[PX]);
        assert!(f.x[PY].abs() < 1e-6 && (f.x[V] - 0.15).abs() < 0.005);
        assert!(f.healthy());
    }

    /// The wheels answer a yaw-rate step through their 50 ms lag; the gyro samples the
    /// ramp at 100 Hz. Between samples (where estimates are published) the commanded
    /// model follows the ramp and knows how well; the random walk lags it while claiming
    /// a σ of a fifth of a rad/s.
    #[test]
    fn the_yaw_rate_follows_a_commanded_step_between_gyro_samples() {
        let lag = 0.05;
        let truth = |t: f64| if t < 1.0 { 0.0 } else { 0.6 * (1.0 - (-(t - 1.0) / lag).exp()) };
        let run = |commanded: bool| {
            let mut f = RobotFilter::new(0.0, 0.0, 0.0, FilterNoise::default());
            f.control = commanded.then_some(YawControl { target_radps: 0.0, nominal_radps: 0.0, lag_s: lag });
            let (mut worst_err, mut worst_sigma) = (0.0f64, 0.0f64);
            for k in 1..=150 {
                let t = k as f64 * 0.01;
                if k == 101 {
                    // The step at 1 s, as the base applies it.
                    f.control = f.control.map(|u| u.retargeted(0.6));
                }
                f.predict(0.01);
                assert!(f.update_gyro(truth(t)), "gyro sample at {t:.2} s rejected");
                // An estimate published 5 ms after the sample.
                let mut ahead = f.clone();
                ahead.predict(0.005);
                if t > 1.0 {
                    worst_err = worst_err.max((ahead.x[W] - truth(t + 0.005)).abs());
                    worst_sigma = worst_sigma.max(ahead.p[(W, W)].sqrt());
                }
            }
            (worst_err, worst_sigma)
        };
        let (err, sigma) = run(true);
        // σ: mostly the gyro bias, not yet told apart from the yaw rate (no rest here).
        assert!(err < 0.01 && sigma < 0.02, "commanded model: error {err:.4}, σ {sigma:.4}");
        let (err_free, sigma_free) = run(false);
        assert!(err_free > 2.0 * err && sigma_free > 0.1, "random walk: error {err_free:.4}, σ {sigma_free:.4}");
    }

    /// Mid-ramp a gyro reading's stamp uncertainty is worth ω̇·σ of yaw rate: the same
    /// innovation moves the estimate less than when the wheels hold their speed.
    #[test]
    fn a_gyro_reading_mid_ramp_weighs_less() {
        let pull = |target: f64| {
            let mut f = RobotFilter::new(0.0, 0.0, 0.0, FilterNoise::default());
            f.control = Some(YawControl { target_radps: 0.0, nominal_radps: 0.0, lag_s: 0.05 });
            for _ in 0..300 {
                f.predict(0.01);
                f.update_gyro(0.0);
            }
            f.control = Some(YawControl { target_radps: target, nominal_radps: 0.0, lag_s: 0.05 });
            let before = f.x[W] + f.x[BG];
            f.update_gyro(before + 0.01);
            f.x[W] + f.x[BG] - before
        };
        let (steady, ramp) = (pull(0.0), pull(0.8));
        assert!(steady > 0.002 && ramp < 0.5 * steady, "steady {steady:.4}, mid-ramp {ramp:.4}");
    }

    /// A robot turning although the base says it should not (pushed, or a base slower than
    /// configured): the gyro's first readings are outliers, then the filter lets go of its
    /// yaw rate and takes them.
    #[test]
    fn a_gyro_that_keeps_disagreeing_is_reacquired() {
        let mut f = RobotFilter::new(0.0, 0.0, 0.0, FilterNoise::default());
        f.control = Some(YawControl { target_radps: 0.0, nominal_radps: 0.0, lag_s: 0.05 });
        for _ in 0..100 {
            f.predict(0.01);
            f.update_gyro(0.0);
        }
        let mut taken_at = None;
        for k in 0..30 {
            f.predict(0.01);
            if f.update_gyro(0.5) && taken_at.is_none() {
                taken_at = Some(k);
            }
        }
        assert_eq!(taken_at, Some(REACQUIRE_AFTER as usize), "outliers first, then reacquired");
        assert_eq!(f.reacquired, 1);
        assert!((f.x[W] + f.x[BG] - 0.5).abs() < 0.01, "ω {} + bias {}", f.x[W], f.x[BG]);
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
