//! `safenav-ekf`: fuses `imu`, `lidar`, `radar` and the base's `applied` motion into a
//! `StateEstimate` on `safenav/estimate/state`, on every LiDAR scan and at least every
//! `publish_period_ms`.
//!
//! Robot state: see `filter.rs`. Obstacles: see `tracker.rs`. An input older than its
//! maximum age is flagged in `stale` (the watchdog stops the robot on it); without the IMU
//! the estimate as a whole is stale. A filter whose covariance stops being positive
//! definite is reset and flagged, never published as good.
//!
//! Health counters: [estimates, outliers gated, tracks, filter resets].
//! Exit codes: 0 on SIGTERM/SIGINT, 69 when iceoryx2 is unavailable, 78 on a bad config.

use clap::Parser;
use iceoryx2::prelude::*;
use ipc_types::{
    AppliedMotion, ImuSample, LidarScan, MAX_TRACKS, ObstacleTrack, Pose2D, Producer, RadarDetections, StateEstimate,
    now_ns, stale,
};
use safenav_ekf::config::EkfConfig;
use safenav_ekf::filter::{A, BG, PX, PY, RobotFilter, TH, V, W};
use safenav_ekf::tracker::{Coverage, Tracker, detect};
use safenav_runtime::config;
use safenav_runtime::exit;
use safenav_runtime::ipc::{IpcError, Publisher};
use safenav_runtime::service::{CommonArgs, Exit, Runtime, Stats};
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "safenav-ekf",
    version,
    about = "Robot state and obstacle tracks from IMU, LiDAR, radar and applied motion"
)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let cfg = match config::load::<EkfConfig>(args.common.config.as_deref()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("safenav-ekf: {e}");
            return ExitCode::from(exit::CONFIG as u8);
        }
    };
    let mut rt = match Runtime::start(Producer::Ekf, &args.common) {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("safenav-ekf: {e}");
            return ExitCode::from(e.exit_code() as u8);
        }
    };
    let result = run(&mut rt, cfg);
    ExitCode::from(rt.finish(result) as u8)
}

fn attach(e: impl std::fmt::Debug) -> IpcError {
    IpcError { what: "attaching to the WaitSet".into(), cause: format!("{e:?}") }
}

/// Yaw of a (w, x, y, z) quaternion.
fn yaw_of(q: &[f64; 4]) -> f64 {
    let [w, x, y, z] = *q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// What the estimator knows besides the filters.
struct Inputs {
    last_imu: Option<ImuSample>,
    imu_ns: u64,
    lidar_ns: u64,
    radar_ns: u64,
    lidar_coverage: Coverage,
    /// Offset from the IMU's heading reference to the world frame, set at the first sample.
    yaw_offset: Option<f64>,
    /// Since when the applied command has been zero.
    zero_since_ns: Option<u64>,
}

struct Estimator {
    cfg: EkfConfig,
    filter: RobotFilter,
    tracker: Tracker,
    inputs: Inputs,
    epoch_ns: u64,
    resets: u64,
}

impl Estimator {
    fn new(cfg: EkfConfig) -> Self {
        let [x, y, yaw] = cfg.start;
        Self {
            filter: RobotFilter::new(x, y, yaw.to_radians(), cfg.filter.clone()),
            tracker: Tracker::new(cfg.tracker.clone()),
            inputs: Inputs {
                last_imu: None,
                imu_ns: 0,
                lidar_ns: 0,
                radar_ns: 0,
                lidar_coverage: Coverage { blind_start: 0.0, blind_width: 0.0, lidar_max_m: 12.0 },
                yaw_offset: None,
                zero_since_ns: None,
            },
            epoch_ns: now_ns(),
            resets: 0,
            cfg,
        }
    }

    fn secs(&self, ns: u64) -> f64 {
        ns.saturating_sub(self.epoch_ns) as f64 / 1e9
    }

    fn pose(&self) -> Pose2D {
        Pose2D { x: self.filter.x[PX], y: self.filter.x[PY], yaw: self.filter.x[TH] }
    }

    fn on_imu(&mut self, s: &ImuSample) {
        let t = s.header.source_stamp_ns;
        if let Some(prev) = &self.inputs.last_imu {
            let dt = t.saturating_sub(prev.header.source_stamp_ns) as f64 / 1e9;
            self.filter.predict(dt);
        }
        self.filter.update_gyro(s.gyro_radps[2]);
        self.filter.update_accel(s.linear_accel_mps2[0], s.linear_accel_mps2[1]);
        let heading = yaw_of(&s.orientation_wxyz);
        let offset = *self.inputs.yaw_offset.get_or_insert(self.cfg.start[2].to_radians() - heading);
        self.filter.update_yaw(heading + offset);
        if let Some(since) = self.inputs.zero_since_ns
            && t.saturating_sub(since) as f64 / 1e9 > self.cfg.zupt_after_s
        {
            self.filter.zero_velocity();
        }
        self.inputs.last_imu = Some(*s);
        self.inputs.imu_ns = t;
        if !self.filter.healthy() {
            tracing::error!("robot filter lost positive definiteness: reset");
            let pose = self.pose();
            self.filter = RobotFilter::new(pose.x, pose.y, pose.yaw, self.cfg.filter.clone());
            self.resets += 1;
        }
    }

    fn on_applied(&mut self, a: &AppliedMotion) {
        self.filter.update_command(a.v_mps, a.omega_radps);
        if a.v_mps == 0.0 && a.omega_radps == 0.0 {
            self.inputs.zero_since_ns.get_or_insert(a.header.stamp_ns);
        } else {
            self.inputs.zero_since_ns = None;
        }
    }

    fn on_lidar(&mut self, scan: &LidarScan) {
        let t = scan.header.source_stamp_ns;
        self.tracker.predict(self.secs(t));
        let pose = self.pose();
        let detections = detect(scan, &pose, &self.tracker.cfg);
        self.tracker.update_lidar(&detections, &pose);
        self.inputs.lidar_coverage = Coverage {
            blind_start: scan.blind_start_rad as f64,
            blind_width: scan.blind_width_rad as f64,
            lidar_max_m: scan.range_max_m as f64,
        };
        self.tracker.prune(&pose, &self.inputs.lidar_coverage);
        self.inputs.lidar_ns = t;
    }

    fn on_radar(&mut self, r: &RadarDetections) {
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
        self.tracker.update_radar(&ranges, &sensor, r.fov_rad);
        self.inputs.radar_ns = t;
    }

    fn stale_flags(&self, now: u64) -> u32 {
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

    fn fill(&self, m: &mut StateEstimate, now: u64) {
        let x = &self.filter.x;
        let (s, c) = x[TH].sin_cos();
        m.pose = self.pose();
        m.velocity_world = [x[V] * c, x[V] * s];
        m.speed_mps = x[V];
        m.yaw_rate_radps = x[W];
        m.accel_world = [x[A] * c, x[A] * s];
        m.orientation_wxyz = [(x[TH] / 2.0).cos(), 0.0, 0.0, (x[TH] / 2.0).sin()];
        let idx = [PX, PY, TH, V, W];
        for (i, &a) in idx.iter().enumerate() {
            for (j, &b) in idx.iter().enumerate() {
                m.covariance[i * 5 + j] = self.filter.p[(a, b)];
            }
        }
        let _ = BG;
        m.stale = self.stale_flags(now);
        let robot = self.pose();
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
                    velocity: [t.x[2], t.x[3]],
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
        m.min_range_m = tracks.first().map_or(f64::INFINITY, |t| t.range_m);
        m.track_count = tracks.len() as u32;
        m.tracks[..tracks.len()].copy_from_slice(&tracks);
        // The oldest sensor sample this estimate rests on.
        let sources = [self.inputs.imu_ns, self.inputs.lidar_ns, self.inputs.radar_ns];
        m.header.source_stamp_ns = sources.iter().copied().filter(|&t| t != 0).min().unwrap_or(0);
    }
}

fn run(rt: &mut Runtime, cfg: EkfConfig) -> Result<Exit, IpcError> {
    let period = Duration::from_millis(cfg.publish_period_ms);
    let imu = rt.ipc().subscriber::<ImuSample>()?;
    let lidar = rt.ipc().subscriber::<LidarScan>()?;
    let radar = rt.ipc().subscriber::<RadarDetections>()?;
    let applied = rt.ipc().subscriber::<AppliedMotion>()?;
    let mut out = rt.ipc().publisher::<StateEstimate>(Producer::Ekf)?;
    let ws = rt.ipc().waitset()?;
    let imu_g = ws.attach_notification(imu.listener()).map_err(attach)?;
    let lidar_g = ws.attach_notification(lidar.listener()).map_err(attach)?;
    let radar_g = ws.attach_notification(radar.listener()).map_err(attach)?;
    let applied_g = ws.attach_notification(applied.listener()).map_err(attach)?;
    let tick = ws.attach_interval(period).map_err(attach)?;
    let mut est = Estimator::new(cfg);
    rt.ready();
    rt.run(&ws, None, |wake, stats| {
        let mut publish_for: Option<u64> = None;
        if wake.has_event_from(&imu_g) {
            let r = imu.receive_each(|s| est.on_imu(s));
            account(stats, r);
        }
        if wake.has_event_from(&applied_g) {
            let r = applied.receive_each(|a| est.on_applied(a));
            account(stats, r);
        }
        if wake.has_event_from(&radar_g) {
            let r = radar.receive_each(|d| est.on_radar(d));
            account(stats, r);
        }
        if wake.has_event_from(&lidar_g) {
            let r = lidar.receive_each(|s| {
                est.on_lidar(s);
                publish_for = Some(s.header.stamp_ns);
            });
            account(stats, r);
        }
        if wake.has_event_from(&tick) && publish_for.is_none() {
            publish_for = Some(0);
        }
        if let Some(trigger) = publish_for {
            publish(&mut out, &est, trigger, stats);
        }
        stats.counters = [out.sent(), est.filter.outliers, est.tracker.tracks.len() as u64, est.resets];
        CallbackProgression::Continue
    })
}

fn account(stats: &mut Stats, r: Result<safenav_runtime::ipc::Received, IpcError>) {
    match r {
        Ok(r) => stats.count(&r),
        Err(e) => stats.error(e.to_string()),
    }
}

fn publish(out: &mut Publisher<StateEstimate>, est: &Estimator, trigger: u64, stats: &mut Stats) {
    let now = now_ns();
    let result = out.publish_with(|m| {
        est.fill(m, now);
        m.header.trigger_stamp_ns = trigger;
    });
    match result {
        Ok(_) => stats.messages_out += 1,
        Err(e) => stats.error(e.to_string()),
    }
}
