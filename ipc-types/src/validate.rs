//! Checks every consumer runs before it uses a message: finite numbers, physical ranges,
//! capacities, codes, stamps and sequence.

use crate::messages::*;
use core::fmt;

/// What was wrong with a message, naming the field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ValidationError {
    /// NaN or infinite where a finite number is required.
    NonFinite { field: &'static str },
    /// A finite value outside its physical range.
    OutOfRange { field: &'static str, value: f64, min: f64, max: f64 },
    /// A count larger than the fixed capacity.
    Capacity { field: &'static str, count: u32, max: usize },
    /// An unknown code for a code field.
    UnknownCode { field: &'static str, code: u32 },
    /// A time stamp later than now.
    FromFuture { field: &'static str, ahead_ns: u64 },
    /// A time stamp older than the consumer accepts.
    TooOld { field: &'static str, age_ns: u64, max_ns: u64 },
    /// `source_stamp_ns` after `stamp_ns`, or a zero stamp.
    StampOrder,
    /// Sequence number not increasing for the same publisher.
    SequenceNotIncreasing { last: u64, got: u64 },
    /// A quaternion that is not of unit length.
    NotUnit { field: &'static str, norm: f64 },
}

impl fmt::Display for ValidationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use ValidationError::*;
        match *self {
            NonFinite { field } => write!(f, "`{field}` is not finite"),
            OutOfRange { field, value, min, max } => {
                write!(f, "`{field}` = {value} is outside [{min}, {max}]")
            }
            Capacity { field, count, max } => {
                write!(f, "`{field}` = {count} exceeds the capacity {max}")
            }
            UnknownCode { field, code } => write!(f, "`{field}` has unknown code {code}"),
            FromFuture { field, ahead_ns } => {
                write!(f, "`{field}` is {:.3} ms in the future", ahead_ns as f64 / 1e6)
            }
            TooOld { field, age_ns, max_ns } => {
                write!(f, "`{field}` is {:.1} ms old (max {:.1} ms)", age_ns as f64 / 1e6, max_ns as f64 / 1e6)
            }
            StampOrder => write!(f, "stamps out of order (zero stamp or source after stamp)"),
            SequenceNotIncreasing { last, got } => {
                write!(f, "sequence went from {last} to {got}")
            }
            NotUnit { field, norm } => write!(f, "`{field}` has norm {norm}, expected 1"),
        }
    }
}

impl std::error::Error for ValidationError {}

/// Physical plausibility of a message's content (not the stamps' age: see
/// [`Header::check_age`]).
pub trait Validate {
    fn validate(&self) -> Result<(), ValidationError>;
}

type R = Result<(), ValidationError>;

fn finite(field: &'static str, v: f64) -> R {
    if v.is_finite() { Ok(()) } else { Err(ValidationError::NonFinite { field }) }
}

fn all_finite(field: &'static str, vs: &[f64]) -> R {
    vs.iter().try_for_each(|&v| finite(field, v))
}

fn range(field: &'static str, v: f64, min: f64, max: f64) -> R {
    finite(field, v)?;
    if (min..=max).contains(&v) { Ok(()) } else { Err(ValidationError::OutOfRange { field, value: v, min, max }) }
}

fn all_range(field: &'static str, vs: &[f64], min: f64, max: f64) -> R {
    vs.iter().try_for_each(|&v| range(field, v, min, max))
}

fn capacity(field: &'static str, count: u32, max: usize) -> R {
    if count as usize <= max { Ok(()) } else { Err(ValidationError::Capacity { field, count, max }) }
}

fn code<T>(field: &'static str, code: u32, parse: fn(u32) -> Option<T>) -> R {
    parse(code).map(|_| ()).ok_or(ValidationError::UnknownCode { field, code })
}

fn unit_quaternion(field: &'static str, q: &[f64; 4]) -> R {
    all_finite(field, q)?;
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if (norm - 1.0).abs() <= 1e-3 { Ok(()) } else { Err(ValidationError::NotUnit { field, norm }) }
}

/// Plausibility bounds. Generous on purpose: they reject garbage, not bad driving (the
/// watchdog applies the configured motion limits).
pub mod limits {
    /// Beyond any robot safenav drives (m/s).
    pub const SPEED_MPS: f64 = 5.0;
    pub const YAW_RATE_RADPS: f64 = 20.0;
    /// The BNO055's ±16 g range (m/s²).
    pub const ACCEL_MPS2: f64 = 16.0 * 9.80665;
    /// The BNO055's ±2000 °/s range (rad/s).
    pub const GYRO_RADPS: f64 = 2000.0 * core::f64::consts::PI / 180.0;
    /// Earth's field is ~50 µT; the BNO055 saturates near 2.5 mT (T).
    pub const MAG_TESLA: f64 = 2.5e-3;
    /// Any position in a workspace (m).
    pub const POSITION_M: f64 = 1.0e4;
    pub const RANGE_M: f64 = 100.0;
}

use limits::*;
const TAU: f64 = core::f64::consts::TAU;

impl Header {
    /// Stamps are set and ordered: `0 < source_stamp_ns <= stamp_ns`, and the producer is
    /// known.
    pub fn validate(&self) -> R {
        if self.stamp_ns == 0 || self.source_stamp_ns == 0 || self.source_stamp_ns > self.stamp_ns {
            return Err(ValidationError::StampOrder);
        }
        code("header.producer", self.producer, Producer::from_u32)
    }

    /// `stamp_ns` is not in the future (beyond `tolerance_ns`) and not older than `max_age_ns`.
    pub fn check_age(&self, now_ns: u64, max_age_ns: u64, tolerance_ns: u64) -> R {
        if self.stamp_ns > now_ns.saturating_add(tolerance_ns) {
            return Err(ValidationError::FromFuture { field: "header.stamp_ns", ahead_ns: self.stamp_ns - now_ns });
        }
        let age_ns = now_ns.saturating_sub(self.stamp_ns);
        if age_ns > max_age_ns {
            return Err(ValidationError::TooOld { field: "header.stamp_ns", age_ns, max_ns: max_age_ns });
        }
        Ok(())
    }
}

fn pose(field: &'static str, p: &Pose2D) -> R {
    all_range(field, &[p.x, p.y], -POSITION_M, POSITION_M)?;
    range(field, p.yaw, -2.0 * TAU, 2.0 * TAU)
}

impl Validate for ImuSample {
    fn validate(&self) -> R {
        self.header.validate()?;
        all_range("accel_mps2", &self.accel_mps2, -ACCEL_MPS2, ACCEL_MPS2)?;
        all_range("linear_accel_mps2", &self.linear_accel_mps2, -ACCEL_MPS2, ACCEL_MPS2)?;
        all_range("gyro_radps", &self.gyro_radps, -GYRO_RADPS, GYRO_RADPS)?;
        all_range("mag_tesla", &self.mag_tesla, -MAG_TESLA, MAG_TESLA)?;
        unit_quaternion("orientation_wxyz", &self.orientation_wxyz)?;
        range("temperature_c", self.temperature_c, -60.0, 150.0)?;
        for &c in &self.calibration {
            range("calibration", c as f64, 0.0, 3.0)?;
        }
        Ok(())
    }
}

impl Validate for LidarScan {
    fn validate(&self) -> R {
        self.header.validate()?;
        capacity("count", self.count, LIDAR_MAX_POINTS)?;
        range("scan_duration_s", self.scan_duration_s, 0.0, 2.0)?;
        range("range_min_m", self.range_min_m as f64, 0.0, RANGE_M)?;
        range("range_max_m", self.range_max_m as f64, self.range_min_m as f64, RANGE_M)?;
        range("blind_start_rad", self.blind_start_rad as f64, -TAU, TAU)?;
        range("blind_width_rad", self.blind_width_rad as f64, 0.0, TAU)?;
        range("sweep_dir", self.sweep_dir as f64, -1.0, 1.0)?;
        range("start_bearing_rad", self.start_bearing_rad as f64, -TAU, TAU)?;
        for p in self.points() {
            range("points.angle_rad", p.angle_rad as f64, -TAU, TAU)?;
            // +inf is the documented "nothing seen"; NaN and negatives are garbage.
            if p.range_m != f32::INFINITY {
                range("points.range_m", p.range_m as f64, 0.0, RANGE_M)?;
            }
        }
        Ok(())
    }
}

impl Validate for RadarDetections {
    fn validate(&self) -> R {
        self.header.validate()?;
        capacity("count", self.count, RADAR_MAX_PEAKS)?;
        pose("mount", &self.mount)?;
        range("fov_rad", self.fov_rad, 0.0, TAU)?;
        range("range_min_m", self.range_min_m, 0.0, RANGE_M)?;
        range("range_max_m", self.range_max_m, self.range_min_m, RANGE_M)?;
        for p in self.peaks() {
            range("peaks.distance_m", p.distance_m, 0.0, RANGE_M)?;
            range("peaks.strength", p.strength, 0.0, f64::MAX)?;
        }
        Ok(())
    }
}

impl Validate for ObstacleTrack {
    fn validate(&self) -> R {
        code("tracks.last_sensor", self.last_sensor, SensorKind::from_u32)?;
        all_range("tracks.position", &self.position, -POSITION_M, POSITION_M)?;
        all_range("tracks.velocity", &self.velocity, -SPEED_MPS, SPEED_MPS)?;
        range("tracks.radius_m", self.radius_m, 0.0, 10.0)?;
        all_finite("tracks.covariance", &self.covariance)?;
        range("tracks.age_s", self.age_s, 0.0, f64::MAX)?;
        range("tracks.since_update_s", self.since_update_s, 0.0, f64::MAX)?;
        range("tracks.range_m", self.range_m, -RANGE_M, RANGE_M * 10.0)
    }
}

impl Validate for StateEstimate {
    fn validate(&self) -> R {
        self.header.validate()?;
        pose("pose", &self.pose)?;
        all_range("velocity_world", &self.velocity_world, -SPEED_MPS, SPEED_MPS)?;
        range("speed_mps", self.speed_mps, -SPEED_MPS, SPEED_MPS)?;
        range("yaw_rate_radps", self.yaw_rate_radps, -YAW_RATE_RADPS, YAW_RATE_RADPS)?;
        all_range("accel_world", &self.accel_world, -ACCEL_MPS2, ACCEL_MPS2)?;
        unit_quaternion("orientation_wxyz", &self.orientation_wxyz)?;
        all_finite("covariance", &self.covariance)?;
        for i in 0..5 {
            range("covariance (diagonal)", self.covariance[i * 6], 0.0, f64::MAX)?;
        }
        if self.min_range_m != f64::INFINITY {
            range("min_range_m", self.min_range_m, -RANGE_M, RANGE_M * 10.0)?;
        }
        capacity("track_count", self.track_count, MAX_TRACKS)?;
        self.tracks().iter().try_for_each(Validate::validate)
    }
}

impl Validate for ControlCommand {
    fn validate(&self) -> R {
        self.header.validate()?;
        range("v_mps", self.v_mps, -SPEED_MPS, SPEED_MPS)?;
        range("omega_radps", self.omega_radps, -YAW_RATE_RADPS, YAW_RATE_RADPS)?;
        if self.valid_until_ns < self.header.stamp_ns {
            return Err(ValidationError::StampOrder);
        }
        finite("cost", self.cost)?;
        code("status", self.status, SolverStatus::from_u32)?;
        capacity("predicted_len", self.predicted_len, MAX_PREDICTED)?;
        self.predicted().iter().try_for_each(|p| pose("predicted", p))
    }
}

impl Validate for SafetyState {
    fn validate(&self) -> R {
        self.header.validate()?;
        code("mode", self.mode, SafetyMode::from_u32)?;
        code("reason", self.reason, StopReason::from_u32)
    }
}

impl Validate for AppliedMotion {
    fn validate(&self) -> R {
        self.header.validate()?;
        range("v_mps", self.v_mps, -SPEED_MPS, SPEED_MPS)?;
        range("omega_radps", self.omega_radps, -YAW_RATE_RADPS, YAW_RATE_RADPS)?;
        all_range("wheel_radps", &[self.wheel_left_radps, self.wheel_right_radps], -1.0e3, 1.0e3)?;
        code("gate", self.gate, GateReason::from_u32)
    }
}

impl Validate for Health {
    fn validate(&self) -> R {
        self.header.validate()?;
        code("service", self.service, Producer::from_u32)?;
        code("state", self.state, HealthState::from_u32)?;
        range("uptime_s", self.uptime_s, 0.0, f64::MAX)
    }
}

impl Validate for GroundTruth {
    fn validate(&self) -> R {
        self.header.validate()?;
        range("sim_time_s", self.sim_time_s, 0.0, f64::MAX)?;
        pose("pose", &self.pose)?;
        capacity("obstacle_count", self.obstacle_count, MAX_TRUTH_OBSTACLES)?;
        for o in self.obstacles() {
            code("obstacles.shape", o.shape, ShapeKind::from_u32)?;
            all_range("obstacles.position", &o.position, -POSITION_M, POSITION_M)?;
            all_finite("obstacles.velocity", &o.velocity)?;
            all_range("obstacles.size", &o.size, 0.0, 100.0)?;
        }
        Ok(())
    }
}

/// Rejects sequence numbers that do not increase, per publisher. A new publisher key (e.g.
/// a restarted process: iceoryx2 gives it a new publisher id) starts afresh.
#[derive(Debug)]
pub struct SequenceCheck<K> {
    last: Vec<(K, u64)>,
}

impl<K: PartialEq + Copy> Default for SequenceCheck<K> {
    fn default() -> Self {
        Self { last: Vec::with_capacity(Self::CAPACITY) }
    }
}

impl<K: PartialEq + Copy> SequenceCheck<K> {
    /// Publishers remembered at once; the longest-unheard is forgotten first.
    const CAPACITY: usize = 32;

    pub fn check(&mut self, key: K, seq: u64) -> R {
        if let Some(i) = self.last.iter().position(|(k, _)| *k == key) {
            let (_, last) = self.last.remove(i);
            if seq <= last {
                self.last.push((key, last));
                return Err(ValidationError::SequenceNotIncreasing { last, got: seq });
            }
        } else if self.last.len() == Self::CAPACITY {
            self.last.remove(0);
        }
        self.last.push((key, seq));
        Ok(())
    }
}
