//! `config/ekf.toml`.

use crate::filter::FilterNoise;
use crate::tracker::TrackerConfig;
use safenav_runtime::config::{Config, Invalid, count_in, in_range, positive, positive_at_most};
use serde::Deserialize;

/// Where the published position and velocity come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotStateSource {
    /// The filter: IMU, applied command, zero-velocity updates, biases.
    #[default]
    Fused,
    /// The paper's baseline: the IMU's linear acceleration integrated twice, rotated by its
    /// fused heading. For measuring it on the robot, never for driving one.
    ImuOnly,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EkfConfig {
    pub robot_state: RobotStateSource,
    /// The robot's start pose in the world frame: x (m), y (m), yaw (deg).
    pub start: [f64; 3],
    /// How well the start position is known (m, σ): where the robot was put down.
    pub start_sigma_m: f64,
    /// Where the pose is saved for a restarted EKF to pick up ("" = not saved), and how
    /// old a saved pose may be to be used (s). See `resume.rs`.
    pub resume_file: String,
    pub resume_max_age_s: f64,
    /// An estimate goes out on every LiDAR scan and at least this often (ms).
    pub publish_period_ms: u64,
    /// Inputs older than this are stale (flagged in the estimate; 0 = not expected).
    pub imu_max_age_ms: u64,
    pub lidar_max_age_ms: u64,
    pub radar_max_age_ms: u64,
    /// Zero-velocity updates once the applied command has been zero this long (s).
    pub zupt_after_s: f64,
    /// Time constant of the base's wheel-speed response (s): the applied command reaches
    /// the wheels through this first-order lag, so the filter compares its speed with the
    /// lagged command, not with the step (0 = immediate).
    pub actuator_lag_s: f64,
    /// How long ago the IMU's rates (gyro, accelerometer) describe the robot, at most (ms):
    /// they are means over the sample period (the emulated BNO055's 10 ms) or low-pass
    /// filtered (a real one's 32 Hz gyro filter), so they lag the heading, which is
    /// instantaneous. The rates update the filter at their sample's stamp minus this, or
    /// half the time since the previous sample if that is less.
    pub imu_rate_delay_ms: f64,
    pub filter: FilterNoise,
    pub tracker: TrackerConfig,
}

impl Default for EkfConfig {
    fn default() -> Self {
        Self {
            robot_state: RobotStateSource::Fused,
            start: [0.0; 3],
            start_sigma_m: 0.01,
            resume_file: String::new(),
            resume_max_age_s: 30.0,
            publish_period_ms: 50,
            imu_max_age_ms: 100,
            lidar_max_age_ms: 400,
            radar_max_age_ms: 500,
            zupt_after_s: 0.3,
            actuator_lag_s: 0.05,
            imu_rate_delay_ms: 5.0,
            filter: FilterNoise::default(),
            tracker: TrackerConfig::default(),
        }
    }
}

impl Config for EkfConfig {
    fn validate(&self) -> Result<(), Invalid> {
        if self.publish_period_ms == 0 || self.publish_period_ms > 100 {
            return Err(Invalid::new("publish_period_ms", "must be 1..=100 (at least 10 Hz)"));
        }
        // Every number below finite and bounded: 1e300 noise squared is inf, and the first
        // update turns the covariance into NaN.
        positive_at_most("resume_max_age_s", self.resume_max_age_s, 86_400.0)?;
        in_range("start_sigma_m", self.start_sigma_m, 1e-6, 100.0)?;
        for (key, v) in [
            ("imu_max_age_ms", self.imu_max_age_ms),
            ("lidar_max_age_ms", self.lidar_max_age_ms),
            ("radar_max_age_ms", self.radar_max_age_ms),
        ] {
            count_in(key, v, 0, 60_000)?;
        }
        if !(self.actuator_lag_s >= 0.0 && self.actuator_lag_s < 2.0) {
            return Err(Invalid::new("actuator_lag_s", "must be 0..2 s"));
        }
        if !(self.imu_rate_delay_ms >= 0.0 && self.imu_rate_delay_ms <= 50.0) {
            return Err(Invalid::new("imu_rate_delay_ms", "must be 0..=50 ms"));
        }
        let f = &self.filter;
        in_range("filter.accel_mps2", f.accel_mps2, 1e-6, 100.0)?;
        in_range("filter.gyro_radps", f.gyro_radps, 1e-7, 10.0)?;
        in_range("filter.yaw_rad", f.yaw_rad, 1e-6, std::f64::consts::PI)?;
        in_range("filter.command_v_mps", f.command_v_mps, 1e-6, 10.0)?;
        in_range("filter.yaw_accel", f.yaw_accel, 1e-6, 1e3)?;
        in_range("filter.yaw_accel_following", f.yaw_accel_following, 1e-6, 1e3)?;
        in_range("filter.accel_bias_walk", f.accel_bias_walk, 1e-9, 10.0)?;
        // A χ² gate below 1 (one σ in one dimension) rejects most good readings.
        in_range("filter.gate", f.gate, 1.0, 1e3)?;
        if !(self.filter.imu_stamp_sigma_s >= 0.0 && self.filter.imu_stamp_sigma_s <= 0.05) {
            return Err(Invalid::new("filter.imu_stamp_sigma_s", "must be 0..=0.05 s"));
        }
        in_range("tracker.lidar_sigma_m", self.tracker.lidar_sigma_m, 1e-4, 10.0)?;
        in_range("tracker.radar_sigma_m", self.tracker.radar_sigma_m, 1e-4, 10.0)?;
        positive("tracker.coast_s", self.tracker.coast_s)?;
        positive_at_most("tracker.hidden_velocity_tau_s", self.tracker.hidden_velocity_tau_s, 600.0)?;
        // Wall points are kept this far apart: 1e-300 would keep every return, 1e300 one.
        in_range("tracker.structure_spacing_m", self.tracker.structure_spacing_m, 0.01, 10.0)?;
        positive("tracker.birth_range_m", self.tracker.birth_range_m)?;
        count_in(
            "tracker.min_cluster_points",
            self.tracker.min_cluster_points as u64,
            1,
            ipc_types::LIDAR_MAX_POINTS as u64,
        )?;
        // Every other number, finite and in a range that means something (a NaN width
        // crash-looped a live EKF; a NaN start published NaN states with health "Ok").
        in_range("start[0]", self.start[0], -1e4, 1e4)?;
        in_range("start[1]", self.start[1], -1e4, 1e4)?;
        in_range("start[2]", self.start[2], -360.0, 360.0)?;
        in_range("zupt_after_s", self.zupt_after_s, 0.0, 60.0)?;
        in_range("filter.jerk", self.filter.jerk, 0.0, 1e3)?;
        in_range("filter.bias_walk", self.filter.bias_walk, 0.0, 1.0)?;
        in_range("filter.floor", self.filter.floor, 0.0, 1.0)?;
        let t = &self.tracker;
        in_range("tracker.cluster_gap_m", t.cluster_gap_m, 0.01, 2.0)?;
        in_range("tracker.max_obstacle_width_m", t.max_obstacle_width_m, 0.05, 10.0)?;
        in_range("tracker.accel_noise", t.accel_noise, 0.0, 100.0)?;
        in_range("tracker.gate_2d", t.gate_2d, 0.1, 1e3)?;
        in_range("tracker.gate_1d", t.gate_1d, 0.1, 1e3)?;
        in_range("tracker.tentative_s", t.tentative_s, 0.0, 60.0)?;
        in_range("tracker.blind_coast_s", t.blind_coast_s, 0.0, 600.0)?;
        in_range("tracker.coast_s", t.coast_s, 0.0, 600.0)?;
        in_range("tracker.structure_range_m", t.structure_range_m, 0.0, 100.0)?;
        in_range("tracker.structure_memory_s", t.structure_memory_s, 0.0, 3600.0)?;
        in_range("tracker.birth_range_m", t.birth_range_m, 0.0, 100.0)?;
        let r = &t.range_only;
        in_range("tracker.range_only.bearing_step_deg", r.bearing_step_deg, 0.1, 30.0)?;
        in_range("tracker.range_only.gate_m", r.gate_m, 1e-3, 1.0)?;
        in_range("tracker.range_only.sigma_m", r.sigma_m, 1e-4, 1.0)?;
        in_range("tracker.range_only.chi2_margin", r.chi2_margin, 0.1, 1e4)?;
        in_range("tracker.range_only.forget", r.forget, 0.0, 1.0)?;
        in_range("tracker.range_only.collapse_m", r.collapse_m, 1e-3, 1.0)?;
        in_range("tracker.range_only.collapse_baseline_m", r.collapse_baseline_m, 0.0, 10.0)?;
        in_range("tracker.range_only.collapse_inside_deg", r.collapse_inside_deg, 0.0, 90.0)?;
        in_range("tracker.range_only.collapse_range_m", r.collapse_range_m, 0.0, 100.0)?;
        in_range("tracker.range_only.memory_s", r.memory_s, 0.0, 600.0)?;
        in_range("tracker.range_only.publish_spacing_m", r.publish_spacing_m, 0.01, 1.0)?;
        in_range("tracker.range_only.publish_range_m", r.publish_range_m, 0.0, 100.0)?;
        if r.misses_to_drop == 0 {
            return Err(Invalid::new("tracker.range_only.misses_to_drop", "must be at least 1"));
        }
        if !(1..=100_000).contains(&r.max_particles) {
            return Err(Invalid::new("tracker.range_only.max_particles", "must be 1..=100000"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_shipped_file_parses_to_the_defaults() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/ekf.toml");
        let cfg: super::EkfConfig = safenav_runtime::config::load(Some(&path)).unwrap();
        let d = super::EkfConfig::default();
        assert_eq!(cfg.tracker, d.tracker);
        assert!((cfg.filter.accel_mps2 - d.filter.accel_mps2).abs() < 1e-9);
        assert!((cfg.filter.gyro_radps - d.filter.gyro_radps).abs() < 1e-12);
        assert_eq!(
            (cfg.start, cfg.publish_period_ms, cfg.zupt_after_s),
            (d.start, d.publish_period_ms, d.zupt_after_s)
        );
    }

    #[test]
    fn nan_and_absurd_numbers_are_refused_by_key() {
        for (text, key) in [
            ("[tracker]\nmax_obstacle_width_m = nan\n", "tracker.max_obstacle_width_m"),
            ("start = [nan, 0.0, 0.0]\n", "start[0]"),
            ("[tracker]\ngate_2d = inf\n", "tracker.gate_2d"),
            ("[tracker.range_only]\nforget = 2.0\n", "tracker.range_only.forget"),
            ("zupt_after_s = -1.0\n", "zupt_after_s"),
        ] {
            let e = safenav_runtime::config::parse::<super::EkfConfig>(text, std::path::Path::new("e.toml"));
            let msg = e.expect_err(text).to_string();
            assert!(msg.contains(key), "{text}: {msg}");
        }
    }

    #[test]
    fn bad_values_name_the_key() {
        let e = safenav_runtime::config::parse::<super::EkfConfig>(
            "[filter]\ngate = -1.0\n",
            std::path::Path::new("e.toml"),
        );
        assert!(e.unwrap_err().to_string().contains("filter.gate"));
    }
}
