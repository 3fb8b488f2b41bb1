//! Scenario files (`config/scenarios/*.toml`): the world, the robot, its goal, the sensors'
//! mounting, blind sector and noise, and the run's duration. Every key except an
//! obstacle's shape and size and a person's `path` has a default: below, every key with its
//! default value unless its comment says otherwise; but `goal.waypoints` needs at least one
//! point (the goal), so an empty scenario is an error. Unknown keys are errors, and every
//! error names the file, line and key. World frame per REP 103 (x forward at the start, y
//! left), metres, seconds, degrees.
//!
//! ```toml
//! name = "experiment"            # default "unnamed"; the report's and run folder's name
//! description = ""
//! duration_s = 120.0             # the run ends here if the goal is not reached
//! seed = 1                       # of every noise source (physics, each sensor); any u64
//! [robot]
//! start = [0.0, 0.0, 0.0]        # x (m), y (m), yaw (deg)
//! radius_m = 0.2                 # footprint; clearance is measured from the centre
//! wheel_base_m = 0.30
//! wheel_radius_m = 0.05
//! actuator_lag_s = 0.05          # first-order wheel-speed lag
//! slip_sigma = 0.01              # relative wheel-slip noise
//! [goal]
//! waypoints = [[4.0, 0.0]]       # required, ≥ 1 point; the reference path runs
//!                                # start → waypoints, the last one is the goal
//! reference_speed_mps = 0.15
//! tolerance_m = 0.1              # reached: this close, and slower than 0.02 m/s
//! [arena]                        # the room's walls, and the NMPC's workspace
//! min = [-3.0, -3.0]             #   (less the robot's radius + 0.1 m)
//! max = [3.0, 3.0]
//! [[obstacles]]                  # static; any number (with the people: at most 32)
//! shape = "circle"               # required: "circle" (radius_m) or "box" (size, yaw_deg)
//! center = [1.0, 0.0]            # required
//! radius_m = 0.1                 # circle: required (> 0)
//! size = [0.5, 0.5]              # box: required, width along its own x and depth (m)
//! yaw_deg = 0.0                  # box
//! [[people]]                     # circles walking their path at constant speed
//! path = [[3.0, 1.5], [3.0, 0.3]]   # required, ≥ 1 point (one point: standing)
//! radius_m = 0.2
//! speed_mps = 0.3
//! appear_s = 0.0                 # present from appear_s until leave_s
//! leave_s = 1e9                  # after appear_s; inf: never leaves
//! patrol = false                 # true: back and forth along the path forever;
//!                                # false: they stop at its last point
//! [sensors.lidar]                # the 360° RPLiDAR and the driver's sector filter
//! sigma_m = 0.030                # range noise σ (paper: Hokuyo 0.030 m)
//! blind_start_deg = 0.0          # blanked sector [start, start + width), bearings
//! blind_width_deg = 90.0         #   counter-clockwise from the robot's +x: front-left
//! [sensors.radar]                # the A121, meant to look into the blind sector
//! mount = [0.0, 0.0, 45.0]       # x (m), y (m), boresight yaw (deg) in the robot frame
//! fov_deg = 65.0                 # full cone angle
//! sigma_m = 0.00505              # distance noise σ per frame (paper)
//! [sensors.imu]                  # the BNO055
//! accel_sigma_mps2 = 0.018633    # 0.0019 g (paper)
//! gyro_sigma_dps = 0.14          # (paper)
//! gyro_bias_dps = 0.0            # constant yaw-rate bias: an uncalibrated gyro
//! [expect]                       # what a run must achieve; every key optional, none by
//!                                #   default. Checked after the run, pass / fail with the
//!                                #   figure in the report; with any, the exit code is 0
//!                                #   only if all pass (and the run was safe)
//! reach_goal = true              # or false: must not reach it
//! halt_reason = "goal occupied"  # ends halted for this reason ("no route", "cornered")
//! max_collisions = 0
//! min_clearance_m = 0.47         # true clearance, robot centre to surface (m, ±10)
//! max_path_error_ratio = 1.15    # path RMSE / the d_safe floor's (1–100)
//! max_halts = 0
//! max_time_s = 60.0              # goal reached within (s, ≤ duration_s)
//! max_position_error_m = 0.10    # mean estimate error against the truth (m)
//! ```
//!
//! `[sensors]` reaches both the simulated devices and their drivers: in a live run
//! (`safenav run`) the rplidar driver gets the blind sector and the a121 driver the
//! mounting and cone in per-run config files ([`Scenario::driver_configs`]); fast mode
//! builds the same configurations ([`Scenario::lidar_driver`], [`Scenario::radar_driver`]).
//! The EKF learns both from the messages (`LidarScan`'s blanked sector, `RadarDetections`'
//! mount pose and cone), so nothing else needs to be told.

use crate::radar::RadarModel;
use crate::robot::RobotParams;
use crate::sensors::{ImuModel, LidarModel};
use crate::world::{Motion, Obstacle, Shape, Walker, World};
use ipc_types::Pose2D;
use safenav_a121::config::A121Config;
use safenav_rplidar::scan::RplidarConfig;
use safenav_runtime::config::{Config, Invalid, in_range, non_negative};
use serde::Deserialize;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotSection {
    /// x (m), y (m), yaw (degrees).
    pub start: [f64; 3],
    pub radius_m: f64,
    pub wheel_base_m: f64,
    pub wheel_radius_m: f64,
    pub actuator_lag_s: f64,
    pub slip_sigma: f64,
}

impl Default for RobotSection {
    fn default() -> Self {
        let p = RobotParams::default();
        Self {
            start: [0.0; 3],
            radius_m: p.radius_m,
            wheel_base_m: p.wheel_base_m,
            wheel_radius_m: p.wheel_radius_m,
            actuator_lag_s: p.actuator_lag_s,
            slip_sigma: p.slip_sigma,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GoalSection {
    pub waypoints: Vec<[f64; 2]>,
    pub reference_speed_mps: f64,
    /// The goal counts as reached within this distance (m).
    pub tolerance_m: f64,
}

impl Default for GoalSection {
    fn default() -> Self {
        Self { waypoints: Vec::new(), reference_speed_mps: 0.15, tolerance_m: 0.1 }
    }
}

/// `[expect]`: what a run of the scenario must achieve, each checked after the run (every
/// key optional; none: nothing is expected, and the exit code says only goal and safety).
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExpectSection {
    /// true: the goal is reached; false: it is not.
    pub reach_goal: Option<bool>,
    /// The run ends halted for this reason ("no route", "goal occupied", "cornered").
    pub halt_reason: Option<String>,
    /// At most this many collisions (robot footprint touching an obstacle).
    pub max_collisions: Option<u32>,
    /// At least this true clearance (m, robot centre to the nearest surface).
    pub min_clearance_m: Option<f64>,
    /// At most this path RMSE over the geometric floor's RMSE (d_safe's detour around the
    /// obstacles on the reference).
    pub max_path_error_ratio: Option<f64>,
    /// At most this many halts.
    pub max_halts: Option<u32>,
    /// The goal reached within this time (s).
    pub max_time_s: Option<f64>,
    /// At most this mean position error of the estimate against the truth (m).
    pub max_position_error_m: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArenaSection {
    pub min: [f64; 2],
    pub max: [f64; 2],
}

impl Default for ArenaSection {
    fn default() -> Self {
        Self { min: [-3.0, -3.0], max: [3.0, 3.0] }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ShapeKind {
    Circle,
    Box,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSection {
    pub shape: ShapeKind,
    pub center: [f64; 2],
    #[serde(default)]
    pub radius_m: f64,
    /// Box width (along its x) and depth (m).
    #[serde(default)]
    pub size: [f64; 2],
    #[serde(default)]
    pub yaw_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersonSection {
    pub path: Vec<[f64; 2]>,
    #[serde(default = "person_radius")]
    pub radius_m: f64,
    #[serde(default = "person_speed")]
    pub speed_mps: f64,
    #[serde(default)]
    pub appear_s: f64,
    #[serde(default = "forever")]
    pub leave_s: f64,
    #[serde(default)]
    pub patrol: bool,
}

fn person_radius() -> f64 {
    0.2
}
fn person_speed() -> f64 {
    0.3
}
fn forever() -> f64 {
    1e9
}

/// `[sensors.lidar]`: the simulated LiDAR's range noise and the driver's sector filter.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarSection {
    /// Range noise σ (m).
    pub sigma_m: f64,
    /// The blanked sector, `base` bearings counter-clockwise from +x (degrees): returns in
    /// [start, start + width) read +inf.
    pub blind_start_deg: f64,
    pub blind_width_deg: f64,
}

impl Default for LidarSection {
    fn default() -> Self {
        let driver = RplidarConfig::default();
        Self {
            sigma_m: LidarModel::default().sigma_m,
            blind_start_deg: driver.blind_start_deg,
            blind_width_deg: driver.blind_width_deg,
        }
    }
}

/// `[sensors.radar]`: where the A121 sits and looks, its cone and its distance noise.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RadarSection {
    /// x (m), y (m), boresight yaw (deg) in `base`.
    pub mount: [f64; 3],
    /// Full opening angle of the cone (deg).
    pub fov_deg: f64,
    /// Distance noise σ per frame (m).
    pub sigma_m: f64,
}

impl Default for RadarSection {
    fn default() -> Self {
        let driver = A121Config::default();
        Self {
            mount: [driver.mount_x_m, driver.mount_y_m, driver.mount_yaw_deg],
            fov_deg: driver.fov_deg,
            sigma_m: RadarModel::default().sigma_m,
        }
    }
}

/// `[sensors.imu]`: the BNO055 model's noise and gyro bias.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImuSection {
    /// Accelerometer noise σ per axis (m/s²).
    pub accel_sigma_mps2: f64,
    /// Gyroscope noise σ per axis (deg/s).
    pub gyro_sigma_dps: f64,
    /// Constant yaw-rate bias (deg/s), an uncalibrated gyro.
    pub gyro_bias_dps: f64,
}

impl Default for ImuSection {
    fn default() -> Self {
        let m = ImuModel::default();
        Self {
            accel_sigma_mps2: m.sigma_accel_mps2,
            gyro_sigma_dps: m.sigma_gyro_radps.to_degrees(),
            gyro_bias_dps: m.gyro_bias_radps[2].to_degrees(),
        }
    }
}

/// `[sensors]`: mounting, blind sector and noise. Every key defaults to what the simulator,
/// the drivers and the EKF use without a scenario.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorsSection {
    pub lidar: LidarSection,
    pub radar: RadarSection,
    pub imu: ImuSection,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    pub duration_s: f64,
    pub seed: u64,
    pub robot: RobotSection,
    pub goal: GoalSection,
    pub arena: ArenaSection,
    pub obstacles: Vec<ObstacleSection>,
    pub people: Vec<PersonSection>,
    pub sensors: SensorsSection,
    pub expect: ExpectSection,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            name: "unnamed".into(),
            description: String::new(),
            duration_s: 120.0,
            seed: 1,
            robot: RobotSection::default(),
            goal: GoalSection::default(),
            arena: ArenaSection::default(),
            obstacles: Vec::new(),
            people: Vec::new(),
            sensors: SensorsSection::default(),
            expect: ExpectSection::default(),
        }
    }
}

/// The longest scenario (s): a day, as `safenav run --timeout`.
pub const MAX_DURATION_S: f64 = 86_400.0;
/// How far an arena may reach from the origin along x and y (m).
pub const MAX_ARENA_M: f64 = 100.0;

impl Config for Scenario {
    fn validate(&self) -> Result<(), Invalid> {
        // Ranges: a scenario is a room a small robot drives through for at most a day.
        // Beyond them the simulator's grids and recordings would not fit in memory (a 1e12 m
        // box, duration_s = 1e9) or the run would prove nothing (a 1e300 m post).
        let upto = |key: &str, v: f64, max: f64| {
            if v.is_finite() && v > 0.0 && v <= max {
                Ok(())
            } else {
                Err(Invalid::new(key, format!("must be in (0, {max}], got {}", safenav_runtime::config::show(v))))
            }
        };
        upto("duration_s", self.duration_s, MAX_DURATION_S)?;
        upto("robot.radius_m", self.robot.radius_m, 2.0)?;
        upto("robot.wheel_base_m", self.robot.wheel_base_m, 2.0)?;
        upto("robot.wheel_radius_m", self.robot.wheel_radius_m, 0.5)?;
        in_range("robot.actuator_lag_s", self.robot.actuator_lag_s, 0.0, 1.0)?;
        in_range("robot.slip_sigma", self.robot.slip_sigma, 0.0, 0.5)?;
        in_range("robot.start[2]", self.robot.start[2], -360.0, 360.0)?;
        upto("goal.reference_speed_mps", self.goal.reference_speed_mps, safenav_runtime::config::SPEED_CEILING_MPS)?;
        upto("goal.tolerance_m", self.goal.tolerance_m, 2.0)?;
        let a = &self.arena;
        for k in 0..2 {
            in_range(&format!("arena.min[{k}]"), a.min[k], -MAX_ARENA_M, MAX_ARENA_M)?;
            in_range(&format!("arena.max[{k}]"), a.max[k], -MAX_ARENA_M, MAX_ARENA_M)?;
        }
        if !(a.min[0] < a.max[0] && a.min[1] < a.max[1]) {
            return Err(Invalid::new("arena", "min must be below max in x and y"));
        }
        let inside = |p: [f64; 2]| p[0] > a.min[0] && p[0] < a.max[0] && p[1] > a.min[1] && p[1] < a.max[1];
        if !inside([self.robot.start[0], self.robot.start[1]]) {
            return Err(Invalid::new("robot.start", "lies outside the arena"));
        }
        for (i, w) in self.goal.waypoints.iter().enumerate() {
            if !inside(*w) {
                return Err(Invalid::new(format!("goal.waypoints[{i}]"), "lies outside the arena"));
            }
        }
        let span = (a.max[0] - a.min[0]).max(a.max[1] - a.min[1]);
        for (i, o) in self.obstacles.iter().enumerate() {
            if !inside(o.center) {
                return Err(Invalid::new(format!("obstacles[{i}].center"), "lies outside the arena"));
            }
            match o.shape {
                ShapeKind::Circle => upto(&format!("obstacles[{i}].radius_m"), o.radius_m, span)?,
                ShapeKind::Box => {
                    upto(&format!("obstacles[{i}].size[0]"), o.size[0], span)?;
                    upto(&format!("obstacles[{i}].size[1]"), o.size[1], span)?;
                    in_range(&format!("obstacles[{i}].yaw_deg"), o.yaw_deg, -360.0, 360.0)?;
                }
            }
        }
        for (i, p) in self.people.iter().enumerate() {
            if p.path.is_empty() {
                return Err(Invalid::new(format!("people[{i}].path"), "needs at least one point"));
            }
            if let Some(k) = p.path.iter().position(|q| !inside(*q)) {
                return Err(Invalid::new(format!("people[{i}].path[{k}]"), "lies outside the arena"));
            }
            upto(&format!("people[{i}].radius_m"), p.radius_m, 2.0)?;
            in_range(&format!("people[{i}].speed_mps"), p.speed_mps, 0.0, 5.0)?;
            in_range(&format!("people[{i}].appear_s"), p.appear_s, 0.0, MAX_DURATION_S)?;
            // leave_s may be +inf (never leaves), not NaN.
            if p.leave_s.is_nan() || p.leave_s <= p.appear_s {
                return Err(Invalid::new(format!("people[{i}].leave_s"), "must be after appear_s"));
            }
        }
        // The robot must start free: a start inside an obstacle or a person there at t = 0
        // is a collision before anything ran.
        let start = [self.robot.start[0], self.robot.start[1]];
        let placed = self.world().placed(0.0);
        if let Some((d, k)) = World::nearest(&placed, start)
            && d < self.robot.radius_m
        {
            return Err(Invalid::new(
                "robot.start",
                format!(
                    "the robot (radius {} m) overlaps obstacle {} there: {d:.3} m to its surface",
                    self.robot.radius_m, placed[k].id
                ),
            ));
        }
        self.validate_sensors()?;
        if self.obstacles.len() + self.people.len() > ipc_types::MAX_TRUTH_OBSTACLES {
            return Err(Invalid::new(
                "obstacles",
                format!("at most {} obstacles and people in all", ipc_types::MAX_TRUTH_OBSTACLES),
            ));
        }
        self.validate_expect()?;
        // An empty scenario (an empty file, or one without a goal) would run the whole stack
        // for duration_s with the goal at the start: a run that proves nothing.
        if self.goal.waypoints.is_empty() {
            return Err(Invalid::new("goal.waypoints", "needs at least one point: the last one is the goal"));
        }
        Ok(())
    }
}

impl Scenario {
    fn validate_expect(&self) -> Result<(), Invalid> {
        let e = &self.expect;
        if let Some(r) = &e.halt_reason {
            if ipc_types::HaltReason::from_label(r).is_none() {
                let known: Vec<_> = ipc_types::HaltReason::ALL.iter().map(|r| format!("{:?}", r.label())).collect();
                return Err(Invalid::new("expect.halt_reason", format!("{r:?} is none of {}", known.join(", "))));
            }
            if e.reach_goal == Some(true) {
                return Err(Invalid::new("expect.halt_reason", "a run that reaches its goal does not end halted"));
            }
        }
        if let Some(v) = e.min_clearance_m {
            in_range("expect.min_clearance_m", v, -10.0, 10.0)?;
        }
        if let Some(v) = e.max_path_error_ratio {
            in_range("expect.max_path_error_ratio", v, 1.0, 100.0)?;
        }
        if let Some(v) = e.max_time_s {
            in_range("expect.max_time_s", v, 0.0, self.duration_s)?;
        }
        if let Some(v) = e.max_position_error_m {
            in_range("expect.max_position_error_m", v, 0.0, 100.0)?;
        }
        Ok(())
    }

    pub fn world(&self) -> World {
        let mut w = World::with_arena(self.arena.min, self.arena.max);
        let mut id = 1;
        for o in &self.obstacles {
            let shape = match o.shape {
                ShapeKind::Circle => Shape::Circle { radius: o.radius_m },
                ShapeKind::Box => Shape::Box { half: [o.size[0] / 2.0, o.size[1] / 2.0], yaw: o.yaw_deg.to_radians() },
            };
            w.obstacles.push(Obstacle { id, shape, center: o.center, motion: Motion::Static });
            id += 1;
        }
        for p in &self.people {
            w.obstacles.push(Obstacle {
                id,
                shape: Shape::Circle { radius: p.radius_m },
                center: p.path[0],
                motion: Motion::Walking(Walker {
                    radius: p.radius_m,
                    waypoints: p.path.clone(),
                    speed_mps: p.speed_mps,
                    appear_s: p.appear_s,
                    leave_s: p.leave_s,
                    patrol: p.patrol,
                }),
            });
            id += 1;
        }
        w
    }

    pub fn start_pose(&self) -> Pose2D {
        Pose2D { x: self.robot.start[0], y: self.robot.start[1], yaw: self.robot.start[2].to_radians() }
    }

    pub fn robot_params(&self) -> RobotParams {
        RobotParams {
            wheel_base_m: self.robot.wheel_base_m,
            wheel_radius_m: self.robot.wheel_radius_m,
            radius_m: self.robot.radius_m,
            actuator_lag_s: self.robot.actuator_lag_s,
            slip_sigma: self.robot.slip_sigma,
            ..RobotParams::default()
        }
    }

    fn validate_sensors(&self) -> Result<(), Invalid> {
        let (l, r, i) = (&self.sensors.lidar, &self.sensors.radar, &self.sensors.imu);
        non_negative("sensors.lidar.sigma_m", l.sigma_m)?;
        in_range("sensors.lidar.blind_start_deg", l.blind_start_deg, -360.0, 360.0)?;
        in_range("sensors.lidar.blind_width_deg", l.blind_width_deg, 0.0, 360.0)?;
        in_range("sensors.radar.mount[0]", r.mount[0], -10.0, 10.0)?;
        in_range("sensors.radar.mount[1]", r.mount[1], -10.0, 10.0)?;
        in_range("sensors.radar.mount[2]", r.mount[2], -360.0, 360.0)?;
        in_range("sensors.radar.fov_deg", r.fov_deg, 1.0, 180.0)?;
        non_negative("sensors.radar.sigma_m", r.sigma_m)?;
        non_negative("sensors.imu.accel_sigma_mps2", i.accel_sigma_mps2)?;
        non_negative("sensors.imu.gyro_sigma_dps", i.gyro_sigma_dps)?;
        in_range("sensors.imu.gyro_bias_dps", i.gyro_bias_dps, -100.0, 100.0)?;
        // What the drivers will be given must be what they accept.
        self.lidar_driver().validate().map_err(|e| Invalid::new(format!("sensors.lidar ({})", e.key), e.reason))?;
        self.radar_driver().validate().map_err(|e| Invalid::new(format!("sensors.radar ({})", e.key), e.reason))
    }

    /// The simulated LiDAR (its noise from `[sensors.lidar]`).
    pub fn lidar_model(&self) -> LidarModel {
        LidarModel { sigma_m: self.sensors.lidar.sigma_m, ..LidarModel::default() }
    }

    /// The rplidar driver's configuration: its defaults with the scenario's blind sector.
    pub fn lidar_driver(&self) -> RplidarConfig {
        let l = &self.sensors.lidar;
        RplidarConfig {
            blind_start_deg: l.blind_start_deg,
            blind_width_deg: l.blind_width_deg,
            ..RplidarConfig::default()
        }
    }

    /// The simulated A121: mounting, cone and noise from `[sensors.radar]`.
    pub fn radar_model(&self) -> RadarModel {
        let r = &self.sensors.radar;
        RadarModel {
            mount: Pose2D { x: r.mount[0], y: r.mount[1], yaw: r.mount[2].to_radians() },
            fov_rad: r.fov_deg.to_radians(),
            sigma_m: r.sigma_m,
            ..RadarModel::default()
        }
    }

    /// The a121 driver's configuration: its defaults with the scenario's mounting and cone,
    /// which it publishes with every frame (the EKF takes them from there).
    pub fn radar_driver(&self) -> A121Config {
        let r = &self.sensors.radar;
        A121Config {
            mount_x_m: r.mount[0],
            mount_y_m: r.mount[1],
            mount_yaw_deg: r.mount[2],
            fov_deg: r.fov_deg,
            ..A121Config::default()
        }
    }

    /// The simulated BNO055 with the noise and bias of `[sensors.imu]`.
    pub fn imu_model(&self) -> ImuModel {
        let i = &self.sensors.imu;
        let mut m = ImuModel::default();
        m.sigma_accel_mps2 = i.accel_sigma_mps2;
        m.sigma_gyro_radps = i.gyro_sigma_dps.to_radians();
        m.gyro_bias_radps[2] = i.gyro_bias_dps.to_radians();
        m
    }

    /// The per-run configuration files of the two drivers a live run starts (the keys
    /// this scenario sets; every other key keeps the driver's default):
    /// (`rplidar.toml`, `a121.toml`).
    pub fn driver_configs(&self) -> (String, String) {
        let (l, r) = (&self.sensors.lidar, &self.sensors.radar);
        (
            format!("blind_start_deg = {:?}\nblind_width_deg = {:?}\n", l.blind_start_deg, l.blind_width_deg),
            format!(
                "mount_x_m = {:?}\nmount_y_m = {:?}\nmount_yaw_deg = {:?}\nfov_deg = {:?}\n",
                r.mount[0], r.mount[1], r.mount[2], r.fov_deg
            ),
        )
    }

    /// Is a `base` bearing (rad) inside the LiDAR's blanked sector?
    pub fn in_blind_sector(&self, bearing_rad: f64) -> bool {
        self.lidar_driver().blind(bearing_rad.rem_euclid(std::f64::consts::TAU))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn parse(t: &str) -> Result<Scenario, String> {
        safenav_runtime::config::parse::<Scenario>(t, Path::new("s.toml")).map_err(|e| e.to_string())
    }

    #[test]
    fn a_scenario_builds_its_world() {
        let s = parse(
            "name = \"t\"\n[goal]\nwaypoints = [[2.5, 0.0]]\n[robot]\nstart = [0.0, 0.0, 90.0]\n[[obstacles]]\nshape = \"circle\"\ncenter = [1.0, 0.0]\nradius_m = 0.1\n\
             [[obstacles]]\nshape = \"box\"\ncenter = [2.0, 0.0]\nsize = [0.5, 0.5]\n[[people]]\npath = [[1.0, 1.0], [1.0, -1.0]]\nappear_s = 5.0\n",
        )
        .unwrap();
        let w = s.world();
        assert_eq!(w.obstacles.len(), 3);
        assert_eq!(w.placed(0.0).len(), 2, "the person appears at 5 s");
        assert_eq!(w.placed(6.0).len(), 3);
        assert!((s.start_pose().yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn errors_name_line_and_key() {
        let e = parse("[robot]\nstart = [0.0, 0.0]\n").unwrap_err();
        assert!(e.contains("s.toml:2:") && e.contains("robot.start"), "{e}");
        let e = parse("[[obstacles]]\nshape = \"triangle\"\ncenter = [1.0, 0.0]\n").unwrap_err();
        assert!(e.contains("shape"), "{e}");
        let e = parse("[[obstacles]]\nshape = \"circle\"\ncenter = [1.0, 0.0]\n").unwrap_err();
        assert!(e.contains("obstacles[0].radius_m"), "{e}");
        let e = parse("[goal]\nwaypoints = [[40.0, 0.0]]\n").unwrap_err();
        assert!(e.contains("goal.waypoints[0]"), "{e}");
        let e = parse("[[people]]\npath = []\n").unwrap_err();
        assert!(e.contains("people[0].path"), "{e}");
        let e = parse("duration_s = -1.0\n").unwrap_err();
        assert!(e.contains("duration_s"), "{e}");
        for empty in ["", "name = \"nothing\"\n", "[goal]\nwaypoints = []\n"] {
            let e = parse(empty).unwrap_err();
            assert_eq!(e, "s.toml: key `goal.waypoints`: needs at least one point: the last one is the goal");
        }
    }
}

#[cfg(test)]
mod sensors {
    use super::*;
    use std::path::Path;

    /// `t` with a goal (a scenario needs one) after it, so that line numbers stay.
    fn parse(t: &str) -> Result<Scenario, String> {
        let text = format!("{t}\n[goal]\nwaypoints = [[1.0, 0.0]]\n");
        safenav_runtime::config::parse::<Scenario>(&text, Path::new("s.toml")).map_err(|e| e.to_string())
    }

    #[test]
    fn without_a_sensors_section_everything_is_as_before() {
        let s = parse("").unwrap();
        let (l, d) = (s.lidar_model(), LidarModel::default());
        assert_eq!(
            (l.mount, l.sigma_m, l.range_min_m, l.range_max_m),
            (d.mount, d.sigma_m, d.range_min_m, d.range_max_m)
        );
        assert_eq!(s.lidar_driver(), RplidarConfig::default());
        assert_eq!(s.radar_model(), RadarModel::default());
        assert_eq!(s.radar_driver(), A121Config::default());
        let (i, d) = (s.imu_model(), ImuModel::default());
        assert_eq!(
            (i.sigma_accel_mps2, i.sigma_gyro_radps, i.gyro_bias_radps),
            (d.sigma_accel_mps2, d.sigma_gyro_radps, d.gyro_bias_radps)
        );
        assert!(s.in_blind_sector(45f64.to_radians()) && !s.in_blind_sector(-45f64.to_radians()));
    }

    #[test]
    fn the_sensors_section_reaches_models_and_drivers() {
        let s = parse(
            "[sensors.lidar]\nsigma_m = 0.01\nblind_start_deg = 135.0\nblind_width_deg = 90.0\n\
             [sensors.radar]\nmount = [-0.1, 0.0, 180.0]\nfov_deg = 80.0\nsigma_m = 0.002\n\
             [sensors.imu]\naccel_sigma_mps2 = 0.05\ngyro_sigma_dps = 0.5\ngyro_bias_dps = 0.2\n",
        )
        .unwrap();
        assert_eq!(s.lidar_model().sigma_m, 0.01);
        let l = s.lidar_driver();
        assert_eq!((l.blind_start_deg, l.blind_width_deg), (135.0, 90.0));
        assert_eq!(l.range_max_m, RplidarConfig::default().range_max_m, "the rest stays the default");
        // Behind the robot is blind now, front-left is not.
        assert!(s.in_blind_sector(std::f64::consts::PI) && !s.in_blind_sector(45f64.to_radians()));
        assert!(s.in_blind_sector(0.1 - std::f64::consts::PI), "bearings wrap");
        let (m, d) = (s.radar_model(), s.radar_driver());
        assert_eq!((m.sigma_m, m.fov_rad), (0.002, 80f64.to_radians()));
        // The simulated sensor sits where the driver says it does (and the EKF reads).
        assert_eq!((m.mount.x, m.mount.y), (d.mount().x, d.mount().y));
        assert!((m.mount.yaw - d.mount().yaw).abs() < 1e-12 && (d.fov_deg - 80.0).abs() < 1e-12);
        let i = s.imu_model();
        assert_eq!(i.sigma_accel_mps2, 0.05);
        assert!((i.sigma_gyro_radps - 0.5f64.to_radians()).abs() < 1e-15);
        assert!((i.gyro_bias_radps[2] - 0.2f64.to_radians()).abs() < 1e-15 && i.gyro_bias_radps[0] == 0.0);
    }

    #[test]
    fn the_drivers_per_run_files_give_them_the_scenarios_settings() {
        let s = parse("[sensors.lidar]\nblind_start_deg = 135.0\nblind_width_deg = 60.0\n[sensors.radar]\nmount = [0.05, -0.02, 170.0]\nfov_deg = 60.0\n").unwrap();
        let (rplidar, a121) = s.driver_configs();
        let l: RplidarConfig = safenav_runtime::config::parse(&rplidar, Path::new("rplidar.toml")).unwrap();
        let a: A121Config = safenav_runtime::config::parse(&a121, Path::new("a121.toml")).unwrap();
        assert_eq!(l, s.lidar_driver());
        assert_eq!(a, s.radar_driver());
        // And without a section, the files say what the drivers' defaults are.
        let (rplidar, a121) = parse("").unwrap().driver_configs();
        assert_eq!(
            safenav_runtime::config::parse::<RplidarConfig>(&rplidar, Path::new("r")).unwrap(),
            RplidarConfig::default()
        );
        assert_eq!(safenav_runtime::config::parse::<A121Config>(&a121, Path::new("a")).unwrap(), A121Config::default());
    }

    #[test]
    fn sensor_errors_name_line_and_key() {
        let e = parse("name = \"t\"\n[sensors.lidar]\nsigma = 0.01\n").unwrap_err();
        assert!(e.contains("s.toml:3:") && e.contains("sensors.lidar") && e.contains("sigma"), "{e}");
        let e = parse("[sensors]\nlidarr = {}\n").unwrap_err();
        assert!(e.contains("s.toml:2:") && e.contains("lidarr"), "{e}");
        let e = parse("[sensors.radar]\nmount = [0.0, 45.0]\n").unwrap_err();
        assert!(e.contains("s.toml:2:") && e.contains("sensors.radar.mount"), "{e}");
        let e = parse("[sensors.imu]\ngyro_sigma_dps = \"high\"\n").unwrap_err();
        assert!(e.contains("sensors.imu.gyro_sigma_dps"), "{e}");
        for (text, key) in [
            ("[sensors.lidar]\nsigma_m = -0.01\n", "sensors.lidar.sigma_m"),
            ("[sensors.lidar]\nblind_width_deg = 400.0\n", "sensors.lidar.blind_width_deg"),
            ("[sensors.lidar]\nblind_start_deg = -720.0\n", "sensors.lidar.blind_start_deg"),
            ("[sensors.radar]\nfov_deg = 0.0\n", "sensors.radar.fov_deg"),
            ("[sensors.radar]\nmount = [0.0, 20.0, 45.0]\n", "sensors.radar.mount[1]"),
            ("[sensors.radar]\nsigma_m = -1.0\n", "sensors.radar.sigma_m"),
            ("[sensors.imu]\naccel_sigma_mps2 = -1.0\n", "sensors.imu.accel_sigma_mps2"),
            ("[sensors.imu]\ngyro_bias_dps = 1e9\n", "sensors.imu.gyro_bias_dps"),
        ] {
            let e = parse(text).unwrap_err();
            assert!(e.contains(&format!("key `{key}`")), "{text:?}: {e}");
        }
    }
}

#[cfg(test)]
mod shipped {
    #[test]
    fn every_shipped_scenario_parses() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                let s: super::Scenario = safenav_runtime::config::load(Some(&path)).unwrap_or_else(|e| panic!("{e}"));
                assert!(!s.world().walls.is_empty());
                n += 1;
            }
        }
        assert!(n >= 2);
    }
}
