//! The message definitions. See the crate docs for units, frames and layout rules.

use iceoryx2::prelude::ZeroCopySend;

/// Common first field of every message.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.Header.v1")]
pub struct Header {
    /// Per-publisher counter, +1 for every message; restarts at 1 with a new process.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` when this message was produced (just before it was sent).
    pub stamp_ns: u64,
    /// Acquisition time of the *oldest* sensor sample this message depends on. For a driver
    /// it is the acquisition time of its own data; downstream it is carried through, which
    /// makes sensor-to-actuator latency measurable.
    pub source_stamp_ns: u64,
    /// `stamp_ns` of the input message whose arrival triggered this one (0: none, e.g. a
    /// sensor or a timer). `stamp_ns - trigger_stamp_ns` is the time spent in this hop.
    pub trigger_stamp_ns: u64,
    /// Who produced it: a [`Producer`] code.
    pub producer: u32,
    /// On the control topics (`command`, `safety`): the message's authentication tag, the
    /// low 32 bits (see [`crate::auth`]); 0 elsewhere.
    pub auth_tag: u32,
}

/// Defines a `#[repr(u32)]` code enum with a checked conversion from the raw `u32` that
/// travels in shared memory. Zero is never a valid code, so zeroed memory is rejected.
macro_rules! code_enum {
    ($(#[$m:meta])* $name:ident { $($(#[$vm:meta])* $variant:ident = $value:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name { $($(#[$vm])* $variant = $value),+ }

        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The variant for a raw code, `None` for an unknown one.
            pub const fn from_u32(code: u32) -> Option<Self> {
                match code { $($value => Some($name::$variant),)+ _ => None }
            }

            pub const fn code(self) -> u32 { self as u32 }

            /// Lower-case name, for logs and reports.
            pub const fn as_str(self) -> &'static str {
                match self { $($name::$variant => stringify!($variant),)+ }
            }
        }

        impl core::fmt::Display for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str(self.as_str())
            }
        }
    };
}

code_enum! {
    /// The process that produced a message (`Header::producer`, `Health::service`).
    Producer {
        Imu = 1, Lidar = 2, Radar = 3, Ekf = 4, Nmpc = 5, Watchdog = 6, Base = 7,
        Sim = 8,
        /// `safenav` command-line tool, benchmarks.
        Tool = 9,
        /// Stand-in publishers that exist only under `tests/`.
        Test = 10,
    }
}

/// A planar pose: position in metres and yaw in radians.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.Pose2D.v1")]
pub struct Pose2D {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

// ---------------------------------------------------------------------------------------
// Sensors
// ---------------------------------------------------------------------------------------

/// One IMU reading (BNO055 in NDOF fusion mode), `base` frame, 100 Hz.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.ImuSample.v1")]
pub struct ImuSample {
    pub header: Header,
    /// Specific force as the accelerometer measures it, gravity included (m/s²).
    pub accel_mps2: [f64; 3],
    /// Acceleration with gravity removed by the sensor's fusion (m/s²).
    pub linear_accel_mps2: [f64; 3],
    /// Angular rate (rad/s).
    pub gyro_radps: [f64; 3],
    /// Magnetic field (tesla).
    pub mag_tesla: [f64; 3],
    /// Fused orientation `world ← base`, unit quaternion (w, x, y, z).
    pub orientation_wxyz: [f64; 4],
    /// Die temperature (°C).
    pub temperature_c: f64,
    /// Calibration status 0..=3 of (system, gyroscope, accelerometer, magnetometer).
    pub calibration: [u8; 4],
    pub reserved: [u8; 4],
}

/// Capacity of a [`LidarScan`].
pub const LIDAR_MAX_POINTS: usize = 2048;

/// One LiDAR return.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.LidarPoint.v1")]
pub struct LidarPoint {
    /// Bearing in `base`, counter-clockwise from +x, in [0, 2π).
    pub angle_rad: f32,
    /// Range (m). `+inf` means nothing seen: no return, or blanked by the sector filter.
    pub range_m: f32,
    /// Device quality value (RPLiDAR: 0..=63; 0 for no return).
    pub quality: u8,
    pub reserved: [u8; 3],
}

/// One LiDAR revolution after the driver's sector filter.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.LidarScan.v2")]
pub struct LidarScan {
    /// `source_stamp_ns`: acquisition time of the first point of the revolution.
    pub header: Header,
    /// Time from the first to the last point (s).
    pub scan_duration_s: f64,
    pub range_min_m: f32,
    pub range_max_m: f32,
    /// The blanked sector: bearings in [start, start + width) carry `+inf` (the paper's
    /// emulation of a 270° Hokuyo on a 360° RPLiDAR).
    pub blind_start_rad: f32,
    pub blind_width_rad: f32,
    /// Valid entries at the front of `points`.
    pub count: u32,
    /// How the beam swept the revolution, so that consumers can place each point at its
    /// own time (de-skew): +1 counter-clockwise, −1 clockwise (an RPLiDAR), 0 unknown.
    /// The point at bearing β was taken `((β − start_bearing_rad)·sweep_dir mod 2π) / 2π ·
    /// scan_duration_s` after `source_stamp_ns`.
    pub sweep_dir: i32,
    /// Bearing of the revolution's first sample (rad).
    pub start_bearing_rad: f32,
    pub reserved: u32,
    pub points: [LidarPoint; LIDAR_MAX_POINTS],
}

impl Default for LidarScan {
    fn default() -> Self {
        Self {
            header: Header::default(),
            scan_duration_s: 0.0,
            range_min_m: 0.0,
            range_max_m: 0.0,
            blind_start_rad: 0.0,
            blind_width_rad: 0.0,
            count: 0,
            sweep_dir: 0,
            start_bearing_rad: 0.0,
            reserved: 0,
            points: [LidarPoint::default(); LIDAR_MAX_POINTS],
        }
    }
}

impl LidarScan {
    pub fn points(&self) -> &[LidarPoint] {
        &self.points[..(self.count as usize).min(LIDAR_MAX_POINTS)]
    }

    /// Seconds after `source_stamp_ns` at which the beam pointed at `bearing` (0 when the
    /// sweep is unknown).
    pub fn time_of(&self, bearing: f32) -> f64 {
        if self.sweep_dir == 0 {
            return 0.0;
        }
        let swept = ((bearing - self.start_bearing_rad) as f64 * self.sweep_dir.signum() as f64)
            .rem_euclid(core::f64::consts::TAU);
        swept / core::f64::consts::TAU * self.scan_duration_s
    }
}

/// Capacity of [`RadarDetections`].
pub const RADAR_MAX_PEAKS: usize = 8;

/// One distance peak found in a radar frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.RadarPeak.v1")]
pub struct RadarPeak {
    /// Range from the sensor (m).
    pub distance_m: f64,
    /// Peak amplitude over the detection threshold, linear (≥ 1 for a detection).
    pub strength: f64,
}

/// The peaks of one A121 frame, with the geometry a consumer needs to use range-only data.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.RadarDetections.v1")]
pub struct RadarDetections {
    pub header: Header,
    /// Sensor pose in `base`; its boresight is `mount.yaw`.
    pub mount: Pose2D,
    /// Full opening angle of the cone (rad).
    pub fov_rad: f64,
    pub range_min_m: f64,
    pub range_max_m: f64,
    /// Valid entries at the front of `peaks`, strongest first.
    pub count: u32,
    pub reserved: u32,
    pub peaks: [RadarPeak; RADAR_MAX_PEAKS],
}

impl RadarDetections {
    pub fn peaks(&self) -> &[RadarPeak] {
        &self.peaks[..(self.count as usize).min(RADAR_MAX_PEAKS)]
    }
}

// ---------------------------------------------------------------------------------------
// Estimate
// ---------------------------------------------------------------------------------------

/// Capacity of `StateEstimate::tracks`.
pub const MAX_TRACKS: usize = 64;

code_enum! {
    /// The sensor that last updated a track. `Structure`: not an object but a point of
    /// structure (a wall) the LiDAR saw, remembered while it is in the blanked sector;
    /// static, its radius half the points' spacing. `RadarArc`: a piece of the arc of places
    /// a radar range no track or wall explains could come from (range-only, not yet
    /// localised): static, its disc covering that piece of the arc; `id` names the echo's
    /// hypothesis, shared by all its pieces.
    SensorKind { Lidar = 1, Radar = 2, Structure = 3, RadarArc = 4 }
}

/// One tracked obstacle, `world` frame, constant-velocity model.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.ObstacleTrack.v1")]
pub struct ObstacleTrack {
    pub id: u32,
    /// A [`SensorKind`] code.
    pub last_sensor: u32,
    pub position: [f64; 2],
    pub velocity: [f64; 2],
    /// Radius of the fitted circle (m).
    pub radius_m: f64,
    /// Covariance of (px, py, vx, vy), row-major 4×4.
    pub covariance: [f64; 16],
    /// Since the track was born (s).
    pub age_s: f64,
    /// Since the last measurement that updated it (s).
    pub since_update_s: f64,
    /// Robot centre to the obstacle's surface (m): the paper's d.
    pub range_m: f64,
}

/// Bits of `StateEstimate::stale`.
pub mod stale {
    pub const IMU: u32 = 1 << 0;
    pub const LIDAR: u32 = 1 << 1;
    pub const RADAR: u32 = 1 << 2;
    /// The estimate as a whole must not be used for motion.
    pub const ESTIMATE: u32 = 1 << 3;
}

/// The EKF's robot state and obstacle tracks.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.StateEstimate.v3")]
pub struct StateEstimate {
    pub header: Header,
    /// `world ← base`.
    pub pose: Pose2D,
    /// Velocity in `world` (m/s).
    pub velocity_world: [f64; 2],
    /// Forward speed in `base` (m/s).
    pub speed_mps: f64,
    pub yaw_rate_radps: f64,
    /// Acceleration in `world` (m/s²).
    pub accel_world: [f64; 2],
    /// `world ← base`, unit quaternion (w, x, y, z).
    pub orientation_wxyz: [f64; 4],
    /// Covariance of (x, y, yaw, v, ω), row-major 5×5.
    pub covariance: [f64; 25],
    /// Least fused range from the robot centre to any obstacle surface (m); `+inf` if none.
    pub min_range_m: f64,
    /// Bit set of [`stale`] flags; 0 means every input is fresh.
    pub stale: u32,
    /// Valid entries at the front of `tracks`.
    pub track_count: u32,
    pub tracks: [ObstacleTrack; MAX_TRACKS],
}

impl Default for StateEstimate {
    fn default() -> Self {
        Self {
            header: Header::default(),
            pose: Pose2D::default(),
            velocity_world: [0.0; 2],
            speed_mps: 0.0,
            yaw_rate_radps: 0.0,
            accel_world: [0.0; 2],
            orientation_wxyz: [0.0; 4],
            covariance: [0.0; 25],
            min_range_m: 0.0,
            stale: 0,
            track_count: 0,
            tracks: [ObstacleTrack::default(); MAX_TRACKS],
        }
    }
}

impl StateEstimate {
    pub fn tracks(&self) -> &[ObstacleTrack] {
        &self.tracks[..(self.track_count as usize).min(MAX_TRACKS)]
    }
}

// ---------------------------------------------------------------------------------------
// Control and safety
// ---------------------------------------------------------------------------------------

/// Most predicted states a [`ControlCommand`] carries (horizon N ≤ 40, plus the start).
pub const MAX_PREDICTED: usize = 41;

code_enum! {
    /// Outcome of one NMPC step.
    SolverStatus {
        /// Converged within tolerance.
        Solved = 1,
        /// Iteration or time cap hit with an acceptable, feasible solution.
        Acceptable = 2,
        /// No feasible path exists: the command is a stop, the robot waits.
        Halted = 3,
        /// No acceptable solution in time: the command is a stop.
        Failed = 4,
        /// Inputs unusable (stale or invalid estimate): the command is a stop.
        NoInput = 5,
        /// At the goal: the command is a stop.
        GoalReached = 6,
    }
}

code_enum! {
    /// Why the controller halted (a [`SolverStatus::Halted`] command): what a user needs to
    /// tell "wait for the way to clear" from "the goal cannot be reached".
    HaltReason {
        /// No way keeping d_safe to the goal in what is known.
        NoRoute = 1,
        /// The goal lies within d_safe of an obstacle: stopped at the nearest point reachable.
        GoalOccupied = 2,
        /// A way exists, but no motion within the limits keeps d_safe now.
        Cornered = 3,
    }
}

impl HaltReason {
    /// How logs, reports and scenario expectations name it.
    pub const fn label(self) -> &'static str {
        match self {
            Self::NoRoute => "no route",
            Self::GoalOccupied => "goal occupied",
            Self::Cornered => "cornered",
        }
    }

    pub fn from_label(label: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|r| r.label() == label)
    }
}

/// The NMPC's output: the first control of the optimal sequence, valid for a short time.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.ControlCommand.v2")]
pub struct ControlCommand {
    pub header: Header,
    /// Forward speed (m/s).
    pub v_mps: f64,
    /// Yaw rate (rad/s).
    pub omega_radps: f64,
    /// After this `CLOCK_MONOTONIC` instant the command must not be applied.
    pub valid_until_ns: u64,
    /// Objective value of the solution.
    pub cost: f64,
    pub solve_time_us: u32,
    pub iterations: u32,
    /// A [`SolverStatus`] code.
    pub status: u32,
    /// Valid entries of `predicted`.
    pub predicted_len: u32,
    /// A [`HaltReason`] code when `status` is Halted, else 0.
    pub halt_reason: u32,
    /// The high 32 bits of the command's authentication tag (see [`crate::auth`]).
    pub auth_tag_hi: u32,
    /// Predicted poses (world), `predicted[0]` = the state the solve started from.
    pub predicted: [Pose2D; MAX_PREDICTED],
}

impl Default for ControlCommand {
    fn default() -> Self {
        Self {
            header: Header::default(),
            v_mps: 0.0,
            omega_radps: 0.0,
            valid_until_ns: 0,
            cost: 0.0,
            solve_time_us: 0,
            iterations: 0,
            status: 0,
            predicted_len: 0,
            halt_reason: 0,
            auth_tag_hi: 0,
            predicted: [Pose2D::default(); MAX_PREDICTED],
        }
    }
}

impl ControlCommand {
    pub fn predicted(&self) -> &[Pose2D] {
        &self.predicted[..(self.predicted_len as usize).min(MAX_PREDICTED)]
    }
}

code_enum! {
    /// What the watchdog allows.
    SafetyMode {
        /// Motion allowed.
        Run = 1,
        /// Forced stop; resumes by itself once the cause is gone.
        Stopped = 2,
        /// The controller reports no feasible path; resumes when one appears.
        Halted = 3,
        /// A fault that needs attention (e.g. a failed self-check).
        Fault = 4,
    }
}

code_enum! {
    /// Why the watchdog is not in `Run` (or why it last left it).
    StopReason {
        None = 1,
        /// Start-up: no fresh commands yet.
        Startup = 2,
        /// No command within the deadline.
        CommandDeadline = 3,
        /// A command's `valid_until_ns` has passed.
        CommandExpired = 4,
        /// NaN, out-of-limit or otherwise invalid command.
        CommandInvalid = 5,
        /// The estimate is too old or flagged stale.
        EstimateStale = 6,
        /// A sensor stream the estimate depends on is too old.
        SensorStale = 7,
        /// A watched process died.
        ProcessDied = 8,
        /// The controller reports that no feasible path exists.
        NoFeasiblePath = 9,
        /// The controller failed to find a solution in time.
        SolverFailed = 10,
        /// Shutting down.
        Shutdown = 11,
    }
}

code_enum! {
    /// Index into `SafetyState::input_age_ns`.
    WatchedInput { Command = 1, Estimate = 2, Imu = 3, Lidar = 4, Radar = 5 }
}

/// Slots of `SafetyState::input_age_ns` (index = `WatchedInput` code − 1).
pub const WATCHED_INPUTS: usize = 8;

/// The watchdog's verdict, published on every decision and at least every 20 ms.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.SafetyState.v1")]
pub struct SafetyState {
    pub header: Header,
    /// A [`SafetyMode`] code.
    pub mode: u32,
    /// A [`StopReason`] code.
    pub reason: u32,
    /// When the current mode was entered.
    pub since_ns: u64,
    pub stops_total: u32,
    /// Consecutive fresh, valid commands since the last stop (resume needs N of them).
    pub fresh_commands: u32,
    /// Age of each watched input at decision time (ns); `u64::MAX` = never seen.
    pub input_age_ns: [u64; WATCHED_INPUTS],
}

code_enum! {
    /// Why the base applied what it applied.
    GateReason {
        /// The command was applied.
        Applied = 1,
        NoCommand = 2,
        /// The command's `valid_until_ns` had passed.
        CommandStale = 3,
        CommandInvalid = 4,
        /// The watchdog says stop / halted / fault.
        WatchdogStop = 5,
        /// Nothing heard from the watchdog within its timeout: fail safe.
        WatchdogSilent = 6,
        Shutdown = 7,
    }
}

/// What the base actually sent to the wheels: the one place motion leaves the software.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.AppliedMotion.v2")]
pub struct AppliedMotion {
    /// When a new command is applied for the first time: `trigger_stamp_ns` = its stamp and
    /// `source_stamp_ns` carried from it (sensor-to-wheel latency). Periodic re-sends and
    /// stops carry neither.
    pub header: Header,
    pub v_mps: f64,
    pub omega_radps: f64,
    pub wheel_left_radps: f64,
    pub wheel_right_radps: f64,
    /// `seq` of the command applied (0 if none).
    pub command_seq: u64,
    /// `stamp_ns` of the command applied (0 if none): how old the motion's command is.
    pub command_stamp_ns: u64,
    /// A [`GateReason`] code.
    pub gate: u32,
    pub reserved: u32,
}

// ---------------------------------------------------------------------------------------
// Health
// ---------------------------------------------------------------------------------------

code_enum! {
    HealthState { Starting = 1, Ok = 2, Degraded = 3, Error = 4, Stopping = 5 }
}

/// Bytes of `Health::last_error`.
pub const HEALTH_TEXT_LEN: usize = 96;

/// Every service publishes one of these at 1 Hz and on every state change.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.Health.v1")]
pub struct Health {
    pub header: Header,
    /// A [`Producer`] code (same as `header.producer`).
    pub service: u32,
    /// A [`HealthState`] code.
    pub state: u32,
    pub pid: u32,
    /// Input messages on a control topic that failed authentication (a foreign or forged
    /// publisher), ignored; saturates.
    pub foreign_in: u32,
    pub uptime_s: f64,
    pub loop_count: u64,
    pub messages_in: u64,
    pub messages_out: u64,
    /// Input messages rejected by validation.
    pub rejected_in: u64,
    pub errors: u64,
    /// Service-specific counters, documented by each service (e.g. watchdog: stops, resumes).
    pub counters: [u64; 4],
    /// UTF-8, NUL-padded: the last error in words.
    pub last_error: [u8; HEALTH_TEXT_LEN],
}

impl Default for Health {
    fn default() -> Self {
        Self {
            header: Header::default(),
            service: 0,
            state: 0,
            pid: 0,
            foreign_in: 0,
            uptime_s: 0.0,
            loop_count: 0,
            messages_in: 0,
            messages_out: 0,
            rejected_in: 0,
            errors: 0,
            counters: [0; 4],
            last_error: [0; HEALTH_TEXT_LEN],
        }
    }
}

impl Health {
    /// Stores `text` truncated at a character boundary to fit.
    pub fn set_last_error(&mut self, text: &str) {
        self.last_error = [0; HEALTH_TEXT_LEN];
        let mut end = text.len().min(HEALTH_TEXT_LEN);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        self.last_error[..end].copy_from_slice(&text.as_bytes()[..end]);
    }

    /// The stored text; invalid UTF-8 is cut at the first bad byte.
    pub fn last_error(&self) -> &str {
        let len = self.last_error.iter().position(|&b| b == 0).unwrap_or(HEALTH_TEXT_LEN);
        match core::str::from_utf8(&self.last_error[..len]) {
            Ok(s) => s,
            Err(e) => core::str::from_utf8(&self.last_error[..e.valid_up_to()]).unwrap_or(""),
        }
    }
}

// ---------------------------------------------------------------------------------------
// Simulator ground truth (evaluation only: nothing in the control path may subscribe)
// ---------------------------------------------------------------------------------------

/// Capacity of `GroundTruth::obstacles`.
pub const MAX_TRUTH_OBSTACLES: usize = 32;

code_enum! {
    ShapeKind { Circle = 1, Box = 2 }
}

/// One obstacle as the simulator knows it.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.TruthObstacle.v1")]
pub struct TruthObstacle {
    pub id: u32,
    /// A [`ShapeKind`] code.
    pub shape: u32,
    pub position: [f64; 2],
    pub velocity: [f64; 2],
    /// Circle: `[radius, 0]`; box: half-extents along its own axes.
    pub size: [f64; 2],
    pub yaw: f64,
    /// 1 while the obstacle is in the world (moving obstacles appear and leave).
    pub active: u32,
    pub reserved: u32,
}

/// The simulator's ground truth, for evaluation.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("safenav.GroundTruth.v2")]
pub struct GroundTruth {
    pub header: Header,
    pub sim_time_s: f64,
    pub pose: Pose2D,
    pub velocity_world: [f64; 2],
    pub speed_mps: f64,
    pub yaw_rate_radps: f64,
    /// Robot centre to the nearest obstacle surface (m): the true d.
    pub min_range_m: f64,
    /// Bearing of that nearest point in `base` (rad).
    pub min_range_bearing_rad: f64,
    pub obstacle_count: u32,
    pub reserved: u32,
    /// `command_stamp_ns` of the applied motion behind the last non-zero wheel target the
    /// simulated motor controller drove since the previous truth (0: the wheels were told
    /// zero throughout). With [`Self::drive_until_ns`], stale motion is measured at the
    /// wheels, not only in the base's messages (v2).
    pub drive_command_stamp_ns: u64,
    /// Until when (ns, the stamps' clock) that target was in force.
    pub drive_until_ns: u64,
    pub obstacles: [TruthObstacle; MAX_TRUTH_OBSTACLES],
}

impl Default for GroundTruth {
    fn default() -> Self {
        Self {
            header: Header::default(),
            sim_time_s: 0.0,
            pose: Pose2D::default(),
            velocity_world: [0.0; 2],
            speed_mps: 0.0,
            yaw_rate_radps: 0.0,
            min_range_m: f64::INFINITY,
            min_range_bearing_rad: 0.0,
            obstacle_count: 0,
            reserved: 0,
            drive_command_stamp_ns: 0,
            drive_until_ns: 0,
            obstacles: [TruthObstacle::default(); MAX_TRUTH_OBSTACLES],
        }
    }
}

impl GroundTruth {
    pub fn obstacles(&self) -> &[TruthObstacle] {
        &self.obstacles[..(self.obstacle_count as usize).min(MAX_TRUTH_OBSTACLES)]
    }
}

// Layout is an interface: a size or alignment change must be a deliberate, versioned one.
macro_rules! assert_layout {
    ($($t:ty => $size:expr),+ $(,)?) => {
        $(const _: () = {
            assert!(core::mem::size_of::<$t>() == $size);
            assert!(core::mem::align_of::<$t>() == 8 || core::mem::align_of::<$t>() == 4);
            assert!(core::mem::size_of::<$t>() % core::mem::align_of::<$t>() == 0);
        };)+
    };
}

assert_layout! {
    Header => 40,
    Pose2D => 24,
    ImuSample => 40 + 16 * 8 + 8 + 8,
    LidarPoint => 12,
    LidarScan => 40 + 8 + 4 * 4 + 16 + 12 * LIDAR_MAX_POINTS,
    RadarPeak => 16,
    RadarDetections => 40 + 24 + 24 + 8 + 16 * RADAR_MAX_PEAKS,
    ObstacleTrack => 8 + 16 + 16 + 8 + 128 + 24,
    StateEstimate => 40 + 24 + 16 + 16 + 16 + 32 + 200 + 8 + 8 + 200 * MAX_TRACKS,
    ControlCommand => 40 + 32 + 16 + 8 + 24 * MAX_PREDICTED,
    SafetyState => 40 + 8 + 8 + 8 + 8 * WATCHED_INPUTS,
    AppliedMotion => 40 + 32 + 8 + 8 + 8,
    Health => 40 + 16 + 8 + 40 + 32 + HEALTH_TEXT_LEN,
    TruthObstacle => 8 + 16 + 16 + 16 + 8 + 8,
    GroundTruth => 40 + 8 + 24 + 16 + 8 + 8 + 8 + 8 + 8 + 16 + 72 * MAX_TRUTH_OBSTACLES,
}
