//! The estimator as a pure state machine: feed it the messages in arrival order, ask for a
//! `StateEstimate` when one is due. The service (`main.rs`) wires it to iceoryx2; fast mode
//! and replay drive it on simulated or recorded time. No clock is read here: every time
//! comes from the messages or from the caller.

use crate::baseline::ImuDeadReckoning;
use crate::config::{EkfConfig, RobotStateSource};
use crate::filter::{A, BAX, BAY, BG, PX, PY, RobotFilter, TH, V, W, YawControl, wrap, yaw_of};
use crate::resume::Snapshot;
use crate::tracker::{Coverage, Surfaces, Tracker, detect_moving};
use ipc_types::{
    AppliedMotion, ImuSample, LidarScan, MAX_TRACKS, ObstacleTrack, Pose2D, RadarDetections, SensorKind, StateEstimate,
    stale,
};
use std::collections::VecDeque;

/// What the estimator knows besides the filters.
struct Inputs {
    imu_ns: u64,
    lidar_ns: u64,
    radar_ns: u64,
    lidar_coverage: Coverage,
    /// Offset from the IMU's heading reference to the world frame: the circular mean, as
    /// the sum of (sin, cos), of the offsets seen before the robot first moved. One heading
    /// sample carries the sensor's heading noise (≈1°); a second of them averages it down.
    offset_sum: [f64; 2],
    /// How many headings went into `offset_sum`: its error (σ_yaw / √n) is common to
    /// every later heading, so the filter cannot see it and the estimate adds it.
    offset_count: u32,
    /// The robot has been commanded to move.
    moved: bool,
    /// Since when the applied command has been zero.
    zero_since_ns: Option<u64>,
    /// The applied command as the wheels follow it (first-order lag).
    command: Option<LaggedCommand>,
    /// Applied motion (stamp, v, ω) the filter has not reached yet.
    pending: VecDeque<(u64, [f64; 2])>,
    /// The latest applied motion's stamp taken in time.
    applied_ns: u64,
    /// The robot's recent poses (IMU rate), to place each LiDAR return at its own time.
    poses: VecDeque<(u64, Pose2D)>,
    /// The time the robot filter describes (0: no input yet). Every IMU sample and every
    /// applied command moves it forward, so the position keeps integrating the speed when
    /// the IMU pauses (a resynchronising link) while the base still reports its motion.
    filter_ns: u64,
}

/// The applied (v, ω) seen through the base's first-order wheel-speed lag.
#[derive(Debug, Clone, Copy)]
struct LaggedCommand {
    target: [f64; 2],
    value: [f64; 2],
    at_ns: u64,
}

/// The longest step of one prediction, and the longest gap predicted across: beyond it no
/// input at all arrived (the base stops its own wheels soon after its last command),
/// and extrapolating the last speed would move the estimate where the robot is not.
const PREDICT_STEP_NS: u64 = 20_000_000;
const PREDICT_MAX_NS: u64 = 1_000_000_000;

/// The applied yaw rate is the motion model's control input for this long after the base
/// last reported it (it reports every 20 ms); past it the yaw rate is a free random walk.
const CONTROL_MAX_AGE_NS: u64 = 200_000_000;

/// `f` predicted `dt_ns` ahead in steps of at most [`PREDICT_STEP_NS`].
fn predicted(f: &RobotFilter, dt_ns: u64) -> RobotFilter {
    let mut f = f.clone();
    let mut left = dt_ns.min(PREDICT_MAX_NS);
    while left > 0 {
        let step = left.min(PREDICT_STEP_NS);
        f.predict(step as f64 / 1e9);
        left -= step;
    }
    f
}

/// How long an applied motion waits for the filter to reach its stamp before it moves the
/// filter there itself (two IMU periods: the position keeps integrating the applied speed
/// when the IMU pauses, a resynchronising link, while the base still reports its motion).
const APPLIED_HOLD_NS: u64 = 20_000_000;

/// Applied motion is held at most this many deep (two IMU periods hold about two).
const PENDING_MAX: usize = 16;

/// `f`, at `*at`, brought forward to `t`: predicted up to each pending applied motion
/// reached on the way, which is then taken, and on to `t`.
fn advance(
    f: &mut RobotFilter,
    at: &mut u64,
    command: &mut Option<LaggedCommand>,
    pending: &mut VecDeque<(u64, [f64; 2])>,
    lag_s: f64,
    t: u64,
) {
    while let Some(&(stamp, applied)) = pending.front()
        && stamp <= t
    {
        pending.pop_front();
        predict_to(f, at, command.as_ref(), stamp);
        take_applied(f, command, lag_s, stamp.max(*at), applied);
    }
    predict_to(f, at, command.as_ref(), t);
}

/// `f` predicted from `*at` to `t`; the applied yaw rate is its control input while fresh.
fn predict_to(f: &mut RobotFilter, at: &mut u64, command: Option<&LaggedCommand>, t: u64) {
    let from = *at;
    *at = t.max(from);
    if from == 0 || t <= from {
        return;
    }
    if command.is_none_or(|c| t.saturating_sub(c.at_ns) > CONTROL_MAX_AGE_NS) {
        f.control = None;
    }
    *f = predicted(f, t - from);
}

/// The applied (v, ω) at `t`: the speed the wheels have reached so far is a measurement of
/// the speed, and the wheels now steer to the new yaw rate, from where their response is
/// (from the estimate when the base had been quiet: nothing else says where they are).
fn take_applied(f: &mut RobotFilter, command: &mut Option<LaggedCommand>, lag_s: f64, t: u64, applied: [f64; 2]) {
    let c = command.get_or_insert(LaggedCommand { target: applied, value: applied, at_ns: t });
    let dt = t.saturating_sub(c.at_ns) as f64 / 1e9;
    let follow = if lag_s > 0.0 { 1.0 - (-dt / lag_s).exp() } else { 1.0 };
    for k in 0..2 {
        c.value[k] += follow * (c.target[k] - c.value[k]);
    }
    c.at_ns = t;
    c.target = applied;
    f.update_command_speed(c.value[0]);
    let nominal = f.x[W];
    let u = f.control.unwrap_or(YawControl { target_radps: applied[1], nominal_radps: nominal, lag_s });
    f.control = Some(u.retargeted(applied[1]));
}

/// How far back the pose history reaches: more than one LiDAR revolution.
const POSE_HISTORY_NS: u64 = 600_000_000;

fn lerp_pose(a: &(u64, Pose2D), b: &(u64, Pose2D), t: u64) -> Pose2D {
    if b.0 <= a.0 {
        return b.1;
    }
    let f = (t.clamp(a.0, b.0) - a.0) as f64 / (b.0 - a.0) as f64;
    let dyaw = wrap(b.1.yaw - a.1.yaw);
    Pose2D { x: a.1.x + f * (b.1.x - a.1.x), y: a.1.y + f * (b.1.y - a.1.y), yaw: a.1.yaw + f * dyaw }
}

pub struct Estimator {
    pub cfg: EkfConfig,
    pub filter: RobotFilter,
    pub tracker: Tracker,
    inputs: Inputs,
    epoch_ns: u64,
    /// Times the robot filter was reset for losing positive definiteness.
    pub resets: u64,
    /// Applied motion taken as of the filter's time: stamped far beyond every other input.
    pub applied_out_of_time: u64,
    /// The paper's IMU-only integration, run when `robot_state = "imu_only"`.
    pub baseline: ImuDeadReckoning,
    /// Reused buffer for a scan's surfaces.
    surfaces_scratch: Surfaces,
}

impl Estimator {
    /// `epoch_ns`: the time origin of the tracker's clock (any stamp before the first input).
    pub fn new(cfg: EkfConfig, epoch_ns: u64) -> Self {
        let [x, y, yaw] = cfg.start;
        let mut filter = RobotFilter::new(x, y, yaw.to_radians(), cfg.filter.clone());
        filter.p[(PX, PX)] = cfg.start_sigma_m.powi(2);
        filter.p[(PY, PY)] = cfg.start_sigma_m.powi(2);
        Self {
            filter,
            tracker: Tracker::new(cfg.tracker.clone()),
            inputs: Inputs {
                imu_ns: 0,
                lidar_ns: 0,
                radar_ns: 0,
                lidar_coverage: Coverage { blind_start: 0.0, blind_width: 0.0, lidar_max_m: 12.0 },
                offset_sum: [0.0; 2],
                offset_count: 0,
                moved: false,
                zero_since_ns: None,
                command: None,
                pending: VecDeque::new(),
                applied_ns: 0,
                poses: VecDeque::new(),
                filter_ns: 0,
            },
            epoch_ns,
            resets: 0,
            applied_out_of_time: 0,
            baseline: ImuDeadReckoning::new([x, y]),
            surfaces_scratch: Surfaces::default(),
            cfg,
        }
    }

    /// What a restarted estimator needs to pick up from here.
    pub fn snapshot(&self, now: u64, boot_id: &str) -> Snapshot {
        let p = &self.filter.p;
        let idx = [PX, PY, TH];
        let mut cov = [0.0; 9];
        for (i, &a) in idx.iter().enumerate() {
            for (j, &b) in idx.iter().enumerate() {
                cov[i * 3 + j] = p[(a, b)];
            }
        }
        let pose = self.pose();
        let x = &self.filter.x;
        Snapshot {
            stamp_ns: now,
            boot_id: boot_id.to_string(),
            pose: [pose.x, pose.y, pose.yaw],
            pose_covariance: cov,
            gyro_bias: x[BG],
            accel_bias: [x[BAX], x[BAY]],
        }
    }

    /// An estimator that picks up from `s` (see `resume.rs`): the saved pose becomes the
    /// start (the IMU's heading reference is aligned with it again while the robot stands),
    /// with the saved biases and covariance, plus what the robot may have moved while no
    /// estimator ran: `drift_m`.
    pub fn resumed(mut cfg: EkfConfig, epoch_ns: u64, s: &Snapshot, drift_m: f64) -> Self {
        cfg.start = [s.pose[0], s.pose[1], s.pose[2].to_degrees()];
        let mut est = Self::new(cfg, epoch_ns);
        let f = &mut est.filter;
        f.x[BG] = s.gyro_bias;
        f.x[BAX] = s.accel_bias[0];
        f.x[BAY] = s.accel_bias[1];
        for (i, a) in [PX, PY, TH].into_iter().enumerate() {
            for (j, b) in [PX, PY, TH].into_iter().enumerate() {
                f.p[(a, b)] = s.pose_covariance[i * 3 + j];
            }
        }
        f.p[(PX, PX)] += drift_m * drift_m;
        f.p[(PY, PY)] += drift_m * drift_m;
        est
    }

    fn secs(&self, ns: u64) -> f64 {
        ns.saturating_sub(self.epoch_ns) as f64 / 1e9
    }

    pub fn pose(&self) -> Pose2D {
        Pose2D { x: self.filter.x[PX], y: self.filter.x[PY], yaw: self.filter.x[TH] }
    }

    pub fn on_imu(&mut self, s: &ImuSample) {
        let t = s.header.source_stamp_ns;
        // The paper's baseline only when it is what goes out: the report integrates its
        // own from the recorded samples.
        if self.cfg.robot_state == RobotStateSource::ImuOnly {
            self.baseline.push(s, self.cfg.start[2].to_radians());
        }
        // The rates describe the robot a little before the stamp (see imu_rate_delay_ms).
        let delay = (self.cfg.imu_rate_delay_ms * 1e6) as u64;
        let half_period = if self.inputs.imu_ns > 0 { t.saturating_sub(self.inputs.imu_ns) / 2 } else { 0 };
        self.propagate_to(t.saturating_sub(delay.min(half_period)));
        let at_rest = self.filter.imu_at_rest(s.gyro_radps[2], s.linear_accel_mps2[0], s.linear_accel_mps2[1]);
        self.filter.update_gyro(s.gyro_radps[2]);
        self.filter.update_accel(s.linear_accel_mps2[0], s.linear_accel_mps2[1]);
        self.propagate_to(t);
        let heading = yaw_of(&s.orientation_wxyz);
        if !self.inputs.moved {
            let o = self.cfg.start[2].to_radians() - heading;
            self.inputs.offset_sum[0] += o.sin();
            self.inputs.offset_sum[1] += o.cos();
            self.inputs.offset_count += 1;
        }
        let offset = self.inputs.offset_sum[0].atan2(self.inputs.offset_sum[1]);
        self.filter.update_yaw(heading + offset);
        if let Some(since) = self.inputs.zero_since_ns
            && t.saturating_sub(since) as f64 / 1e9 > self.cfg.zupt_after_s
            && at_rest
        {
            self.filter.zero_velocity();
        }
        self.inputs.imu_ns = t;
        self.remember_pose(t);
        if !self.filter.healthy() {
            tracing::error!("robot filter lost positive definiteness: reset");
            let pose = self.pose();
            self.filter = RobotFilter::new(pose.x, pose.y, pose.yaw, self.cfg.filter.clone());
            self.resets += 1;
        }
    }

    /// Brings the robot filter forward to `t`, through the applied motion reached on the
    /// way (inputs a little older than the filter's time are taken as of now: one IMU
    /// period at most, between two processes' clocks).
    fn propagate_to(&mut self, t: u64) {
        let i = &mut self.inputs;
        advance(&mut self.filter, &mut i.filter_ns, &mut i.command, &mut i.pending, self.cfg.actuator_lag_s, t);
    }

    fn remember_pose(&mut self, t: u64) {
        let pose = self.pose();
        if self.inputs.poses.back().is_some_and(|(at, _)| *at >= t) {
            return;
        }
        self.inputs.poses.push_back((t, pose));
        while self.inputs.poses.front().is_some_and(|(at, _)| t.saturating_sub(*at) > POSE_HISTORY_NS) {
            self.inputs.poses.pop_front();
        }
    }

    /// The base's applied motion: held until the filter reaches its stamp (at most
    /// [`APPLIED_HOLD_NS`]), so that an IMU sample stamped a little earlier but handled
    /// later is still fused before the wheels are told to change.
    pub fn on_applied(&mut self, a: &AppliedMotion) {
        let t = a.header.stamp_ns;
        let applied = [a.v_mps, a.omega_radps];
        // Stamped beyond every other input by more than the longest prediction: a clock
        // gone wrong. Taken as of the filter's time, not followed into the future (the
        // filter would sit there, every later input taken as of then and the position
        // frozen), and not held (it would hold back every later one).
        let latest = self.inputs.imu_ns.max(self.inputs.applied_ns);
        if latest > 0 && t > latest + PREDICT_MAX_NS {
            self.take_applied_now(applied);
            self.applied_out_of_time += 1;
            if self.applied_out_of_time.is_power_of_two() {
                tracing::warn!(
                    stamp_ns = t,
                    latest_ns = latest,
                    count = self.applied_out_of_time,
                    "applied motion stamped {:.1} s beyond every other input: taken as of now",
                    (t - latest) as f64 / 1e9
                );
            }
            return;
        }
        self.inputs.applied_ns = self.inputs.applied_ns.max(t);
        self.inputs.pending.push_back((t, applied));
        // A backstop: the stamps come in order, 20 ms apart.
        while self.inputs.pending.len() > PENDING_MAX {
            let Some((_, early)) = self.inputs.pending.pop_front() else { break };
            self.take_applied_now(early);
        }
        self.propagate_to(t.saturating_sub(APPLIED_HOLD_NS));
        self.remember_pose(self.inputs.filter_ns);
        if a.v_mps == 0.0 && a.omega_radps == 0.0 {
            self.inputs.zero_since_ns.get_or_insert(a.header.stamp_ns);
        } else {
            self.inputs.zero_since_ns = None;
            self.inputs.moved = true;
        }
    }

    /// An applied motion taken at the filter's time, whatever its stamp.
    fn take_applied_now(&mut self, applied: [f64; 2]) {
        let i = &mut self.inputs;
        take_applied(&mut self.filter, &mut i.command, self.cfg.actuator_lag_s, i.filter_ns, applied);
    }

    /// The robot's pose at `t_ns`, from the history (the latest beyond its ends).
    pub fn pose_at(&self, t_ns: u64) -> Pose2D {
        let h = &self.inputs.poses;
        let i = h.partition_point(|(at, _)| *at < t_ns);
        match (i.checked_sub(1).and_then(|j| h.get(j)), h.get(i)) {
            (Some(a), Some(b)) => lerp_pose(a, b, t_ns),
            (Some(a), None) => a.1,
            (None, Some(b)) => b.1,
            (None, None) => self.pose(),
        }
    }

    pub fn on_lidar(&mut self, scan: &LidarScan) {
        let t = scan.header.source_stamp_ns;
        let mid = t + (scan.scan_duration_s.max(0.0) * 0.5e9) as u64;
        self.tracker.predict(self.secs(mid));
        let pose = self.pose_at(mid);
        let mut surfaces = std::mem::take(&mut self.surfaces_scratch);
        surfaces.clear();
        let detections =
            detect_moving(scan, |dt| self.pose_at(t + (dt * 1e9) as u64), &self.tracker.cfg, &mut surfaces);
        self.tracker.update_lidar(&detections, &pose);
        self.tracker.update_structure(&surfaces);
        self.tracker.clear_seen_free(scan, &pose);
        self.surfaces_scratch = surfaces;
        self.inputs.lidar_coverage = Coverage {
            blind_start: scan.blind_start_rad as f64,
            blind_width: scan.blind_width_rad as f64,
            lidar_max_m: scan.range_max_m as f64,
        };
        self.tracker.prune(&pose, &self.inputs.lidar_coverage);
        self.inputs.lidar_ns = t;
    }

    pub fn on_radar(&mut self, r: &RadarDetections) {
        let t = r.header.source_stamp_ns;
        self.tracker.predict(self.secs(t));
        let pose = self.pose();
        let (s, c) = pose.yaw.sin_cos();
        let sensor = Pose2D {
            x: pose.x + c * r.mount.x - s * r.mount.y,
            y: pose.y + s * r.mount.x + c * r.mount.y,
            yaw: pose.yaw + r.mount.yaw,
        };
        let ranges: Vec<f64> = r.peaks().iter().map(|p| p.distance_m).collect();
        self.tracker.update_radar(&ranges, &sensor, r.fov_rad, (r.range_min_m, r.range_max_m));
        self.inputs.radar_ns = t;
    }

    pub fn stale_flags(&self, now: u64) -> u32 {
        let old = |at: u64, max_ms: u64| max_ms > 0 && (at == 0 || now.saturating_sub(at) > max_ms * 1_000_000);
        let mut flags = 0;
        if old(self.inputs.imu_ns, self.cfg.imu_max_age_ms) {
            flags |= stale::IMU | stale::ESTIMATE;
        }
        if old(self.inputs.lidar_ns, self.cfg.lidar_max_age_ms) {
            flags |= stale::LIDAR;
        }
        if old(self.inputs.radar_ns, self.cfg.radar_max_age_ms) {
            flags |= stale::RADAR;
        }
        flags
    }

    /// The robot filter predicted from its last input to `now`, so that an estimate
    /// describes the robot at its own stamp.
    fn filter_at(&self, now: u64) -> RobotFilter {
        let (mut f, mut at, mut command, mut pending) =
            (self.filter.clone(), self.inputs.filter_ns, self.inputs.command, self.inputs.pending.clone());
        advance(&mut f, &mut at, &mut command, &mut pending, self.cfg.actuator_lag_s, now);
        f
    }

    pub fn fill(&self, m: &mut StateEstimate, now: u64) {
        let f = self.filter_at(now);
        let x = &f.x;
        let (s, c) = x[TH].sin_cos();
        let robot = Pose2D { x: x[PX], y: x[PY], yaw: x[TH] };
        m.pose = robot;
        m.velocity_world = [x[V] * c, x[V] * s];
        m.speed_mps = x[V];
        m.yaw_rate_radps = x[W];
        m.accel_world = [x[A] * c, x[A] * s];
        m.orientation_wxyz = [(x[TH] / 2.0).cos(), 0.0, 0.0, (x[TH] / 2.0).sin()];
        let idx = [PX, PY, TH, V, W];
        for (i, &a) in idx.iter().enumerate() {
            for (j, &b) in idx.iter().enumerate() {
                m.covariance[i * 5 + j] = f.p[(a, b)];
            }
        }
        // The heading offset's error δ (σ_yaw² / n, common to every later heading: the filter
        // cannot see it) turns the whole estimated track about the start, so the pose is off
        // by δ·(−(y − y0), x − x0, 1), not only in yaw.
        let offset_var = self.cfg.filter.yaw_rad.powi(2) / self.inputs.offset_count.max(1) as f64;
        let turn = [-(x[PY] - self.cfg.start[1]), x[PX] - self.cfg.start[0], 1.0];
        for a in 0..3 {
            for b in 0..3 {
                m.covariance[a * 5 + b] += offset_var * turn[a] * turn[b];
            }
        }
        if self.cfg.robot_state == RobotStateSource::ImuOnly {
            let b = &self.baseline;
            m.pose.x = b.position[0];
            m.pose.y = b.position[1];
            m.velocity_world = b.velocity;
            m.speed_mps = b.velocity[0] * c + b.velocity[1] * s;
        }
        m.stale = self.stale_flags(now);
        let t_now = self.secs(now);
        let mut tracks: Vec<ObstacleTrack> = self
            .tracker
            .tracks
            .iter()
            .filter(|t| t.confirmed())
            .map(|t| {
                let mut cov = [0.0; 16];
                for i in 0..4 {
                    for j in 0..4 {
                        cov[i * 4 + j] = t.p[(i, j)];
                    }
                }
                ObstacleTrack {
                    id: t.id,
                    last_sensor: t.last_sensor.code(),
                    position: t.center(),
                    velocity: significant_velocity(t, t_now),
                    radius_m: t.radius,
                    covariance: cov,
                    age_s: (t_now - t.born_s).max(0.0),
                    since_update_s: (t_now - t.updated_s).max(0.0),
                    range_m: (t.x[0] - robot.x).hypot(t.x[1] - robot.y) - t.radius,
                }
            })
            .collect();
        tracks.sort_by(|a, b| a.range_m.total_cmp(&b.range_m));
        tracks.truncate(MAX_TRACKS);
        // Then the nearest points of structure (walls) and pieces of range-only arcs, in the
        // room that is left: the controller keeps d_safe from them as from any obstacle.
        let radius = 0.5 * self.tracker.cfg.structure_spacing_m;
        let first_structure = tracks.len();
        tracks.extend(self.tracker.structure.iter().map(|s| ObstacleTrack {
            id: 0,
            last_sensor: SensorKind::Structure.code(),
            position: s.p,
            radius_m: radius,
            age_s: 0.0,
            since_update_s: (t_now - s.seen_s).max(0.0),
            range_m: (s.p[0] - robot.x).hypot(s.p[1] - robot.y) - radius,
            ..ObstacleTrack::default()
        }));
        let mut pieces = Vec::new();
        self.tracker.range_only.pieces(&mut pieces);
        let publish_range = self.tracker.cfg.range_only.publish_range_m;
        tracks.extend(
            pieces
                .iter()
                .map(|a| ObstacleTrack {
                    id: a.hypothesis,
                    last_sensor: SensorKind::RadarArc.code(),
                    position: a.center,
                    radius_m: a.radius,
                    age_s: (t_now - a.born_s).max(0.0),
                    since_update_s: (t_now - a.supported_s).max(0.0),
                    range_m: (a.center[0] - robot.x).hypot(a.center[1] - robot.y) - a.radius,
                    ..ObstacleTrack::default()
                })
                .filter(|a| a.range_m <= publish_range),
        );
        tracks[first_structure..].sort_by(|a, b| a.range_m.total_cmp(&b.range_m));
        tracks.truncate(MAX_TRACKS);
        // The fused d: to the nearest obstacle the estimate holds, an arc's nearest piece
        // included (it may be there), walls not (the paper's d is to obstacles).
        m.min_range_m = tracks
            .iter()
            .filter(|t| t.last_sensor != SensorKind::Structure.code())
            .map(|t| t.range_m)
            .fold(f64::INFINITY, f64::min);
        m.track_count = tracks.len() as u32;
        m.tracks[..tracks.len()].copy_from_slice(&tracks);
        // The oldest sensor sample this estimate rests on.
        let sources = [self.inputs.imu_ns, self.inputs.lidar_ns, self.inputs.radar_ns];
        m.header.source_stamp_ns = sources.iter().copied().filter(|&t| t != 0).min().unwrap_or(0);
    }
}

/// Below this (m/s), a displacement fit does not count as motion.
const LEAST_MOVING_MPS: f64 = 0.1;

/// A track's velocity if it is distinguishable from standing still, else zero: noise on a
/// post's fitted centre must not make the controller dodge a motion that is not there.
/// Moving is: the fit to its measured centres over 1.5 s ([`Track::displacement_velocity`])
/// is at least 0.1 m/s and 3 σ (that fit's velocity is published), or the filter's own
/// velocity passes χ² (2 dof, 95 %) against its covariance (published). The covariance is
/// published as is.
///
/// [`Track::displacement_velocity`]: crate::tracker::Track::displacement_velocity
fn significant_velocity(t: &crate::tracker::Track, now_s: f64) -> [f64; 2] {
    if let Some((v, sigma)) = t.displacement_velocity(now_s) {
        let speed = v[0].hypot(v[1]);
        if speed >= LEAST_MOVING_MPS && speed >= 3.0 * sigma {
            return v;
        }
    }
    let v = nalgebra::Vector2::new(t.x[2], t.x[3]);
    let pv = t.p.fixed_view::<2, 2>(2, 2).into_owned();
    match pv.try_inverse() {
        Some(inv) if (v.transpose() * inv * v)[0] > 5.99 => [v[0], v[1]],
        _ => [0.0, 0.0],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RobotStateSource;
    use ipc_types::AppliedMotion;

    const MS: u64 = 1_000_000;
    const EPOCH: u64 = 1_000_000_000;

    /// A robot standing for 1 s, then commanded straight along +x at 0.15 m/s, with an IMU
    /// whose accelerometer is biased by `bias` (m/s²) forward; truth at the end: x.
    /// `corrupt` may change sample k, or drop it (false).
    fn drive(
        cfg: EkfConfig,
        bias: f64,
        seconds: u64,
        mut corrupt: impl FnMut(u64, &mut ImuSample) -> bool,
    ) -> (Estimator, f64) {
        let mut est = Estimator::new(cfg, EPOCH);
        let (mut x, mut v) = (0.0, 0.0);
        for k in 0..seconds * 100 {
            let t = EPOCH + k * 10 * MS;
            let command = if k >= 100 { 0.15 } else { 0.0 };
            // The wheels follow the command through the base's 50 ms lag.
            let v_new = v + (command - v) * (1.0 - (-0.01f64 / 0.05).exp());
            let a = (v_new - v) / 0.01;
            x += (v + v_new) / 2.0 * 0.01;
            v = v_new;
            let mut s = ImuSample { orientation_wxyz: [1.0, 0.0, 0.0, 0.0], ..ImuSample::default() };
            s.header.source_stamp_ns = t;
            s.linear_accel_mps2 = [a + bias, 0.0, 0.0];
            if corrupt(k, &mut s) {
                est.on_imu(&s);
            }
            if k % 2 == 0 {
                let mut m = AppliedMotion { v_mps: command, ..AppliedMotion::default() };
                m.header.stamp_ns = t;
                est.on_applied(&m);
            }
        }
        (est, x)
    }

    /// A robot standing for 1 s, then told to turn at 0.5 rad/s (its wheels follow through
    /// the 50 ms lag), with the base reporting every 20 ms, each report handled just before
    /// the IMU sample of the same stamp (whose gyro reads the mean over the 10 ms before
    /// it). The gyro is fused at its own time, the base's report waiting for it: no
    /// reading is an outlier and the published yaw rate follows the ramp. (Taking each
    /// report at once moved the filter 5 ms past the next gyro reading: mid-ramp the
    /// readings were 6 σ off and gated.)
    #[test]
    fn the_yaw_rate_follows_a_commanded_turn_whatever_arrives_first() {
        let mut est = Estimator::new(EkfConfig::default(), EPOCH);
        let (tau, target) = (0.05, 0.5);
        let heading = |t: f64| if t <= 1.0 { 0.0 } else { target * (t - 1.0 - tau * (1.0 - (-(t - 1.0) / tau).exp())) };
        let rate = |t: f64| if t <= 1.0 { 0.0 } else { target * (1.0 - (-(t - 1.0) / tau).exp()) };
        let mut worst = 0.0f64;
        for k in 0..200u64 {
            let t = k as f64 * 0.01;
            let stamp = EPOCH + k * 10 * MS;
            if k % 2 == 0 {
                let mut m =
                    AppliedMotion { omega_radps: if t >= 1.0 { target } else { 0.0 }, ..AppliedMotion::default() };
                m.header.stamp_ns = stamp;
                est.on_applied(&m);
            }
            let mut s = ImuSample::default();
            s.header.source_stamp_ns = stamp;
            s.gyro_radps[2] = if k == 0 { 0.0 } else { (heading(t) - heading(t - 0.01)) / 0.01 };
            let half = heading(t) / 2.0;
            s.orientation_wxyz = [half.cos(), 0.0, 0.0, half.sin()];
            est.on_imu(&s);
            if t > 1.0 {
                worst = worst.max((estimate(&est, stamp).yaw_rate_radps - rate(t)).abs());
            }
        }
        assert_eq!(est.filter.outliers, 0, "gyro readings gated");
        assert!(worst < 0.01, "yaw rate off the ramp by {worst:.4} rad/s");
    }

    /// An applied motion stamped 10 s ahead (a base with a broken clock) neither takes the
    /// filter there nor holds back the ones after it: the position keeps integrating, and
    /// it is counted. (Followed, it had frozen the position for the rest of the run.)
    #[test]
    fn an_applied_motion_from_the_future_holds_nothing_back() {
        let mut est = Estimator::new(EkfConfig::default(), EPOCH);
        let mut v = 0.0;
        for k in 0..300u64 {
            let stamp = EPOCH + k * 10 * MS;
            let command = if k >= 100 { 0.15 } else { 0.0 };
            if k % 2 == 0 {
                let mut m = AppliedMotion { v_mps: command, ..AppliedMotion::default() };
                m.header.stamp_ns = if k == 120 { stamp + 10_000 * MS } else { stamp };
                est.on_applied(&m);
            }
            // The wheels follow the command through the base's 50 ms lag.
            let v_new = v + (command - v) * (1.0 - (-0.01f64 / 0.05).exp());
            let mut s = ImuSample { orientation_wxyz: [1.0, 0.0, 0.0, 0.0], ..ImuSample::default() };
            s.header.source_stamp_ns = stamp;
            s.linear_accel_mps2 = [(v_new - v) / 0.01, 0.0, 0.0];
            v = v_new;
            est.on_imu(&s);
            assert!(est.inputs.pending.len() <= PENDING_MAX);
        }
        assert!(est.applied_out_of_time >= 1);
        let m = estimate(&est, EPOCH + 3000 * MS);
        // 0.15 m/s from 1 s on, through the 50 ms lag: 0.29 m at 2.99 s.
        assert!(
            (m.speed_mps - 0.15).abs() < 0.01 && (m.pose.x - 0.29).abs() < 0.02,
            "speed {} at x {}",
            m.speed_mps,
            m.pose.x
        );
    }

    fn estimate(est: &Estimator, now: u64) -> StateEstimate {
        let mut m = StateEstimate::default();
        est.fill(&mut m, now);
        m
    }

    #[test]
    fn the_filter_beats_the_papers_imu_only_integration_on_a_biased_imu() {
        let end = EPOCH + 3000 * 10 * MS;
        let (fused, x) = drive(EkfConfig::default(), 0.01, 30, |_, _| true);
        let m = estimate(&fused, end);
        assert!(
            (m.pose.x - x).abs() < 0.05 && m.pose.y.abs() < 0.01,
            "fused {:?} vs x {x}, state {:?}",
            m.pose,
            fused.filter.x
        );
        assert!((m.speed_mps - 0.15).abs() < 0.005, "speed {}", m.speed_mps);
        let imu_only = EkfConfig { robot_state: RobotStateSource::ImuOnly, ..EkfConfig::default() };
        let (baseline, _) = drive(imu_only, 0.01, 30, |_, _| true);
        let b = estimate(&baseline, end);
        // ½ · 0.01 m/s² · (30 s)² = 4.5 m of drift.
        assert!((b.pose.x - x).abs() > 3.0, "imu only {:?} vs x {x}", b.pose);
    }

    /// The heading offset is fixed while the robot stands; its error turns everything driven
    /// since about the start: 3 m along x make it 3 m × δ sideways, correlated with yaw.
    #[test]
    fn the_heading_offset_error_is_in_the_position_covariance() {
        let (est, x) = drive(EkfConfig::default(), 0.0, 20, |_, _| true);
        let n = est.inputs.offset_count;
        assert!(n > 0 && x > 2.0, "{n} headings, {x} m");
        let var = EkfConfig::default().filter.yaw_rad.powi(2) / n as f64;
        let end = EPOCH + 2000 * 10 * MS;
        let f = est.filter_at(end);
        let m = estimate(&est, end);
        let (dx, dy) = (f.x[PX], f.x[PY]);
        assert!((m.covariance[6] - f.p[(PY, PY)] - var * dx * dx).abs() < 1e-12, "yy");
        assert!((m.covariance[7] - f.p[(PY, TH)] - var * dx).abs() < 1e-12, "y-yaw");
        assert!((m.covariance[0] - f.p[(PX, PX)] - var * dy * dy).abs() < 1e-12, "xx");
        assert!((m.covariance[12] - f.p[(TH, TH)] - var).abs() < 1e-12, "yaw");
    }

    #[test]
    fn a_resumed_estimator_carries_on_from_the_saved_pose() {
        let (est, x) = drive(EkfConfig::default(), 0.01, 10, |_, _| true);
        let snap = est.snapshot(EPOCH + 1000 * 10 * MS, "boot");
        assert!((snap.pose[0] - x).abs() < 0.05 && (snap.accel_bias[0] - 0.01).abs() < 0.003, "{snap:?}");
        let again = Estimator::resumed(EkfConfig::default(), EPOCH, &snap, 0.02);
        let m = estimate(&again, EPOCH);
        assert_eq!((m.pose.x, m.pose.y), (snap.pose[0], snap.pose[1]));
        assert!((again.filter.x[BAX] - snap.accel_bias[0]).abs() < 1e-12);
        assert!(m.covariance[0] >= 0.02f64.powi(2), "the downtime's drift is in the covariance");
    }

    #[test]
    fn a_quiet_imu_makes_the_estimate_stale() {
        let (est, _) = drive(EkfConfig::default(), 0.0, 2, |_, _| true);
        let last = EPOCH + 199 * 10 * MS;
        assert_eq!(estimate(&est, last + 50 * MS).stale & stale::ESTIMATE, 0);
        assert_ne!(estimate(&est, last + 150 * MS).stale & stale::ESTIMATE, 0, "100 ms without the IMU");
    }

    #[test]
    fn non_finite_readings_leave_the_estimate_finite() {
        let (est, x) = drive(EkfConfig::default(), 0.0, 5, |k, s| {
            if k % 7 == 0 {
                s.linear_accel_mps2[0] = f64::NAN;
                s.gyro_radps[2] = f64::INFINITY;
                s.orientation_wxyz = [f64::NAN; 4];
            }
            true
        });
        let m = estimate(&est, EPOCH + 500 * 10 * MS);
        assert!(m.pose.x.is_finite() && m.speed_mps.is_finite() && m.covariance.iter().all(|c| c.is_finite()));
        assert!((m.pose.x - x).abs() < 0.05, "{} vs {x}", m.pose.x);
    }

    /// The IMU link resynchronises for 2 s while the robot drives: the applied motion keeps
    /// the position integrating (it had stood still for the gap's length before).
    #[test]
    fn the_position_integrates_the_applied_speed_through_an_imu_gap() {
        let (est, x) = drive(EkfConfig::default(), 0.0, 8, |k, _| !(300..500).contains(&k));
        let m = estimate(&est, EPOCH + 799 * 10 * MS);
        assert!((m.pose.x - x).abs() < 0.01, "{} vs {x} after 2 s without the IMU", m.pose.x);
    }

    /// The IMU sample that sees the wheels start is handled before the command that
    /// started them: it must not be taken for a standing robot's accelerometer bias (a zero
    /// velocity update on it had cost 4.5 cm of position at every start).
    #[test]
    fn a_start_costs_no_position() {
        let (est, x) = drive(EkfConfig::default(), 0.0, 3, |_, _| true);
        let m = estimate(&est, EPOCH + 299 * 10 * MS);
        assert!((m.pose.x - x).abs() < 0.005, "{} vs {x}", m.pose.x);
        assert!(est.filter.x[BAX].abs() < 0.002, "accelerometer bias {}", est.filter.x[BAX]);
    }
}
