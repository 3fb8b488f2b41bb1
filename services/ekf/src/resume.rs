//! Where a restarted EKF picks up: the robot's pose, its covariance and the sensor biases,
//! saved to a small file at every estimate (10 Hz at most, on tmpfs: `/run/safenav`) and
//! read at start. A killed EKF comes back 0.3–0.5 s later under systemd while the watchdog
//! holds the robot still, so the saved pose is where the robot stands, give or take its
//! braking distance; without it the estimator would restart at the configured start pose
//! and the controller would drive from a place the robot is not.
//!
//! The file is JSON, written to a temporary name and renamed (never half a file). A file
//! that is missing, unreadable, from another boot or older than the configured age is not
//! used, and the reason is logged.

use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// CLOCK_MONOTONIC ns when saved (same boot: compare with `ipc_types::now_ns`).
    pub stamp_ns: u64,
    /// This boot's id (`/proc/sys/kernel/random/boot_id`): a monotonic stamp from another
    /// boot means nothing.
    pub boot_id: String,
    /// x (m), y (m), yaw (rad).
    pub pose: [f64; 3],
    /// Covariance of (x, y, yaw), row-major.
    pub pose_covariance: [f64; 9],
    /// Gyro z bias (rad/s), accelerometer x and y biases (m/s²).
    pub gyro_bias: f64,
    pub accel_bias: [f64; 2],
}

pub fn boot_id() -> String {
    std::fs::read_to_string("/proc/sys/kernel/random/boot_id").map(|s| s.trim().to_string()).unwrap_or_default()
}

pub fn save(path: &Path, s: &Snapshot) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    let text = serde_json::to_string(s).map_err(std::io::Error::other)?;
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

/// The snapshot at `path` if it is usable at `now_ns`, else why not.
pub fn load(path: &Path, now_ns: u64, max_age_s: f64, boot: &str) -> Result<Snapshot, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let s: Snapshot =
        serde_json::from_str(&text).map_err(|e| format!("{}: not a pose snapshot: {e}", path.display()))?;
    if s.boot_id != boot {
        return Err(format!("{}: saved in another boot", path.display()));
    }
    let age_s = now_ns.saturating_sub(s.stamp_ns) as f64 / 1e9;
    if s.stamp_ns > now_ns || age_s > max_age_s {
        return Err(format!("{}: {age_s:.1} s old, over {max_age_s} s", path.display()));
    }
    let finite = s.pose.iter().chain(&s.pose_covariance).chain(&s.accel_bias).all(|v| v.is_finite());
    if !finite || !s.gyro_bias.is_finite() || s.pose_covariance[0] < 0.0 || s.pose_covariance[4] < 0.0 {
        return Err(format!("{}: holds a non-finite or negative value", path.display()));
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn snap(stamp_ns: u64) -> Snapshot {
        Snapshot {
            stamp_ns,
            boot_id: "b".into(),
            pose: [1.0, 2.0, 0.5],
            pose_covariance: [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-5],
            gyro_bias: 0.001,
            accel_bias: [0.01, -0.02],
        }
    }

    #[test]
    fn a_saved_pose_loads_back_and_stale_or_broken_ones_do_not() {
        let dir = std::env::temp_dir().join(format!("safenav-resume-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("pose.json");
        save(&path, &snap(10_000_000_000)).unwrap();
        assert_eq!(load(&path, 12_000_000_000, 30.0, "b").unwrap(), snap(10_000_000_000));
        assert!(load(&path, 50_000_000_000, 30.0, "b").unwrap_err().contains("old"));
        assert!(load(&path, 12_000_000_000, 30.0, "other").unwrap_err().contains("another boot"));
        assert!(load(&path, 1, 30.0, "b").is_err(), "from the future");
        std::fs::write(&path, "{\"stamp_ns\": 1").unwrap();
        assert!(load(&path, 2, 30.0, "b").unwrap_err().contains("not a pose snapshot"));
        let mut bad = snap(10);
        bad.pose[0] = f64::NAN;
        std::fs::write(&path, serde_json::to_string(&bad).unwrap().replace("NaN", "null")).unwrap();
        assert!(load(&path, 20, 30.0, "b").is_err());
        assert!(load(&dir.join("none.json"), 20, 30.0, "b").is_err());
        std::fs::remove_dir_all(&dir).ok();
    }
}
