//! What a run observed, one entry per message, in arrival order: the input of the report,
//! the plots and the comparison of runs. The multi-process run fills it from the topics,
//! fast mode from the in-process pipeline; both with the messages' own stamps
//! (CLOCK_MONOTONIC in a live run, simulated time in fast mode).

use ipc_types::{
    AppliedMotion, ControlCommand, GroundTruth, Health, ImuSample, LidarScan, RadarDetections, SafetyState,
    StateEstimate,
};

/// The nearest return of one (sector-filtered) LiDAR revolution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarMin {
    /// Acquisition time of the revolution (its `source_stamp_ns`).
    pub stamp_ns: u64,
    /// Least finite range of the revolution (m), +inf if none: from the LiDAR's centre to
    /// any surface, walls included.
    pub range_m: f64,
}

#[derive(Debug, Default, Clone)]
pub struct Record {
    /// The simulator's ground truth (50 Hz live, every physics step in fast mode thinned
    /// to the same rate).
    pub truth: Vec<GroundTruth>,
    pub states: Vec<StateEstimate>,
    pub commands: Vec<ControlCommand>,
    pub safety: Vec<SafetyState>,
    pub applied: Vec<AppliedMotion>,
    pub lidar_min: Vec<LidarMin>,
    pub health: Vec<Health>,
    /// Every IMU sample: the paper's IMU-only baseline is integrated from them.
    pub imu: Vec<ImuSample>,
    /// Every LiDAR revolution and radar frame: a fast run's recording is written from
    /// them (a live run records as it goes).
    pub scans: Vec<LidarScan>,
    pub radar: Vec<RadarDetections>,
}

impl Record {
    pub fn push_scan(&mut self, scan: &LidarScan) {
        let range_m = scan.points().iter().map(|p| p.range_m as f64).fold(f64::INFINITY, f64::min);
        self.lidar_min.push(LidarMin { stamp_ns: scan.header.source_stamp_ns, range_m });
        self.scans.push(*scan);
    }

    /// Simulated seconds of a stamp, with the first ground truth as the origin.
    pub fn secs(&self, stamp_ns: u64) -> f64 {
        let t0 = self.truth.first().map_or(0, |t| t.header.stamp_ns);
        (stamp_ns as f64 - t0 as f64) / 1e9
    }

    /// The robot's true state at `stamp_ns`, linear between the two ground-truth samples
    /// around it (yaw along the shorter arc); `None` outside the recorded span or across
    /// a gap over 100 ms. Estimates are compared with this, not with the nearest sample,
    /// which is up to 10 ms off and at 0.8 rad/s turns that alone would be 8 mrad of error.
    pub fn truth_interp(&self, stamp_ns: u64) -> Option<GroundTruth> {
        let i = self.truth.partition_point(|t| t.header.stamp_ns < stamp_ns);
        let b = self.truth.get(i)?;
        if b.header.stamp_ns == stamp_ns {
            return Some(*b);
        }
        let a = self.truth.get(i.checked_sub(1)?)?;
        let span = b.header.stamp_ns - a.header.stamp_ns;
        if span == 0 || span > 100_000_000 {
            return None;
        }
        let f = (stamp_ns - a.header.stamp_ns) as f64 / span as f64;
        let mix = |x: f64, y: f64| x + f * (y - x);
        let mut t = if f < 0.5 { *a } else { *b };
        t.pose.x = mix(a.pose.x, b.pose.x);
        t.pose.y = mix(a.pose.y, b.pose.y);
        let dyaw = safenav_ekf::filter::wrap(b.pose.yaw - a.pose.yaw);
        t.pose.yaw = a.pose.yaw + f * dyaw;
        t.speed_mps = mix(a.speed_mps, b.speed_mps);
        t.yaw_rate_radps = mix(a.yaw_rate_radps, b.yaw_rate_radps);
        t.velocity_world =
            [mix(a.velocity_world[0], b.velocity_world[0]), mix(a.velocity_world[1], b.velocity_world[1])];
        Some(t)
    }

    /// The ground truth nearest in time to `stamp_ns`, if one is within 20 ms.
    pub fn truth_at(&self, stamp_ns: u64) -> Option<&GroundTruth> {
        let i = self.truth.partition_point(|t| t.header.stamp_ns < stamp_ns);
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|i| self.truth.get(i))
            .min_by_key(|t| t.header.stamp_ns.abs_diff(stamp_ns))
            .filter(|t| t.header.stamp_ns.abs_diff(stamp_ns) < 20_000_000)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truth_is_interpolated_between_samples() {
        let at = |ns: u64, x: f64, yaw: f64| {
            let mut g = GroundTruth::default();
            g.header.stamp_ns = ns;
            g.pose.x = x;
            g.pose.yaw = yaw;
            g
        };
        let pi = std::f64::consts::PI;
        let rec = Record { truth: vec![at(100, 0.0, pi - 0.1), at(200, 1.0, -pi + 0.1)], ..Record::default() };
        let t = rec.truth_interp(150).unwrap();
        assert!((t.pose.x - 0.5).abs() < 1e-12);
        // Across ±π the short way: through π, not through 0.
        assert!((t.pose.yaw.abs() - pi).abs() < 1e-9, "{}", t.pose.yaw);
        assert_eq!(rec.truth_interp(200).unwrap().pose.x, 1.0);
        assert!(rec.truth_interp(99).is_none() && rec.truth_interp(201).is_none());
    }
}
