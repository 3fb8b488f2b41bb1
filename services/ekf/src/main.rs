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
use ipc_types::{AppliedMotion, ImuSample, LidarScan, Producer, RadarDetections, StateEstimate, now_ns};
use safenav_ekf::config::EkfConfig;
use safenav_ekf::estimator::Estimator;
use safenav_runtime::ipc::{IpcError, Publisher};
use safenav_runtime::service::{CommonArgs, Exit, Runtime, Stats, start_service};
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
    let (cfg, mut rt) = match start_service::<EkfConfig>("safenav-ekf", Producer::Ekf, &args.common) {
        Ok(started) => started,
        Err(code) => return code,
    };
    let result = run(&mut rt, cfg);
    ExitCode::from(rt.finish(result) as u8)
}

fn attach(e: impl std::fmt::Debug) -> IpcError {
    IpcError { what: "attaching to the WaitSet".into(), cause: format!("{e:?}") }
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
    let resume_file = (!cfg.resume_file.is_empty()).then(|| std::path::PathBuf::from(&cfg.resume_file));
    let boot = safenav_ekf::resume::boot_id();
    let mut est = match &resume_file {
        Some(path) => match safenav_ekf::resume::load(path, now_ns(), cfg.resume_max_age_s, &boot) {
            Ok(s) => {
                tracing::warn!(pose = ?s.pose, age_ms = now_ns().saturating_sub(s.stamp_ns) / 1_000_000, "resuming from the saved pose");
                // The watchdog stops the robot within ms of the EKF's death: it moved
                // at most its braking distance (0.15 m/s over a 50 ms lag, about 1 cm).
                Estimator::resumed(cfg, now_ns(), &s, 0.02)
            }
            Err(why) => {
                tracing::info!("not resuming: {why}; starting at the configured pose");
                Estimator::new(cfg, now_ns())
            }
        },
        None => Estimator::new(cfg, now_ns()),
    };
    let mut saved_ns = 0u64;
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
            let now = now_ns();
            if let Some(path) = &resume_file
                && now.saturating_sub(saved_ns) >= 100_000_000
            {
                saved_ns = now;
                if let Err(e) = safenav_ekf::resume::save(path, &est.snapshot(now, &boot)) {
                    stats.error(format!("saving the pose to {}: {e}", path.display()));
                }
            }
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
