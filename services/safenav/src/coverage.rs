//! `safenav coverage`: which bearings around the robot no sensor sees, for the drivers'
//! configurations (or a scenario's `[sensors]`), and the same line in every run's report.
//!
//! The geometry is [`ipc_types::coverage`]: the LiDAR sees everything but its blanked
//! sector, the radar its cone. An uncovered wedge that reaches within
//! [`AHEAD_DEG`] of the direction of travel is a warning: the robot drives into it, and an
//! obstacle standing there is seen by nothing until it leaves the wedge.

use clap::Args;
use ipc_types::coverage::{BearingInterval, SensorLayout};
use safenav_a121::config::A121Config;
use safenav_rplidar::scan::RplidarConfig;
use safenav_runtime::exit;
use serde_json::{Value, json};
use std::path::PathBuf;

/// An uncovered wedge this close to bearing 0 (deg) faces the direction of travel: a
/// robot's width (0.3 m) at 1 m subtends ±8.5°, d_safe either side more.
pub const AHEAD_DEG: f64 = 15.0;

#[derive(Args, Debug)]
pub struct CoverageArgs {
    /// The rplidar driver's configuration (blind_start_deg, blind_width_deg); default: the
    /// driver's defaults, which are config/rplidar.toml's.
    #[arg(long, conflicts_with = "scenario")]
    pub rplidar: Option<PathBuf>,
    /// The a121 driver's configuration (mount_yaw_deg, fov_deg); default: the driver's
    /// defaults, which are config/a121.toml's.
    #[arg(long, conflicts_with = "scenario")]
    pub a121: Option<PathBuf>,
    /// Take both from a scenario's `[sensors]` instead.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Print JSON: {"uncovered_deg": [[start, end], ...], "uncovered_total_deg", "ahead_deg",
    /// "warning"} instead of a line.
    #[arg(long)]
    pub json: bool,
}

/// The layout the two drivers publish (the LiDAR's blanked sector, the radar's mount and
/// cone), which is also what the EKF takes from their messages.
pub fn layout(lidar: &RplidarConfig, radar: &A121Config) -> SensorLayout {
    SensorLayout {
        blind_start_rad: lidar.blind_start_deg.to_radians(),
        blind_width_rad: lidar.blind_width_deg.to_radians(),
        radar_yaw_rad: radar.mount_yaw_deg.to_radians(),
        radar_fov_rad: radar.fov_deg.to_radians(),
    }
}

fn deg(i: &BearingInterval) -> [f64; 2] {
    let r = |x: f64| (x.to_degrees() * 10.0).round() / 10.0;
    [r(i.start_rad), r(i.start_rad + i.width_rad())]
}

/// The report's coverage object.
pub fn to_json(l: &SensorLayout) -> Value {
    let uncovered = l.uncovered();
    let ahead = l.uncovered_ahead(AHEAD_DEG.to_radians());
    let total: f64 = uncovered.iter().map(|i| i.width_rad().to_degrees()).sum();
    json!({
        "uncovered_deg": uncovered.iter().map(deg).collect::<Vec<_>>(),
        "uncovered_total_deg": (total * 10.0).round() / 10.0,
        "ahead_deg": ahead.iter().map(deg).collect::<Vec<_>>(),
        "warning": warning_of(&ahead),
    })
}

/// The warning for a layout whose uncovered bearings face the direction of travel.
pub fn warning(l: &SensorLayout) -> Option<String> {
    warning_of(&l.uncovered_ahead(AHEAD_DEG.to_radians()))
}

fn warning_of(ahead: &[BearingInterval]) -> Option<String> {
    if ahead.is_empty() {
        return None;
    }
    let list: Vec<String> = ahead.iter().map(|i| fmt_interval(&deg(i))).collect();
    Some(format!(
        "bearings {} face the direction of travel (within ±{AHEAD_DEG}°) and no sensor sees them: an obstacle \
         there is represented only once the radar or the LiDAR ranges it",
        list.join(", ")
    ))
}

fn fmt_interval(i: &[f64; 2]) -> String {
    format!("{:.1}–{:.1}°", i[0], i[1])
}

/// One line: "uncovered bearings 0.0–12.5°, 77.5–90.0° (25.0° of 360°)".
pub fn line(l: &SensorLayout) -> String {
    let u = l.uncovered();
    if u.is_empty() {
        return "every bearing is seen by the LiDAR or the radar".into();
    }
    let list: Vec<String> = u.iter().map(|i| fmt_interval(&deg(i))).collect();
    let total: f64 = u.iter().map(|i| i.width_rad().to_degrees()).sum();
    format!("uncovered bearings {} ({total:.1}° of 360°)", list.join(", "))
}

/// `safenav coverage`. Exit 0: printed (a warning does not fail: it is the shipped layout's
/// known property); 78: a configuration could not be read.
pub fn run(args: &CoverageArgs) -> i32 {
    let loaded = match &args.scenario {
        Some(path) => safenav_runtime::config::load::<safenav_sim::scenario::Scenario>(Some(path))
            .map(|sc| (sc.lidar_driver(), sc.radar_driver())),
        None => safenav_runtime::config::load::<RplidarConfig>(args.rplidar.as_deref())
            .and_then(|l| Ok((l, safenav_runtime::config::load::<A121Config>(args.a121.as_deref())?))),
    };
    let (lidar, radar) = match loaded {
        Ok(v) => v,
        Err(e) => {
            eprintln!("safenav coverage: {e}");
            return exit::CONFIG;
        }
    };
    let l = layout(&lidar, &radar);
    if args.json {
        println!("{}", to_json(&l));
    } else {
        println!("{}", line(&l));
        if let Some(w) = warning(&l) {
            println!("warning: {w}");
        }
    }
    exit::OK
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_drivers_leave_two_wedges_one_ahead() {
        let l = layout(&RplidarConfig::default(), &A121Config::default());
        let j = to_json(&l);
        assert_eq!(j["uncovered_deg"], json!([[0.0, 12.5], [77.5, 90.0]]), "{j}");
        assert_eq!(j["uncovered_total_deg"], json!(25.0));
        assert_eq!(j["ahead_deg"], json!([[0.0, 12.5]]));
        assert!(j["warning"].as_str().unwrap().contains("0.0–12.5°"), "{j}");
        assert_eq!(line(&l), "uncovered bearings 0.0–12.5°, 77.5–90.0° (25.0° of 360°)");
    }

    #[test]
    fn a_wide_cone_leaves_nothing_to_warn_of() {
        let radar = A121Config { fov_deg: 100.0, ..A121Config::default() };
        let l = layout(&RplidarConfig::default(), &radar);
        assert_eq!(to_json(&l)["warning"], Value::Null);
        assert_eq!(line(&l), "every bearing is seen by the LiDAR or the radar");
    }
}
