//! What a run observed, one entry per message, in arrival order: the input of the report,
//! the plots and the comparison of runs. The multi-process run fills it from the topics,
//! fast mode from the in-process pipeline; both with the messages' own stamps
//! (CLOCK_MONOTONIC in a live run, simulated time in fast mode).

use ipc_types::{AppliedMotion, ControlCommand, GroundTruth, Health, LidarScan, SafetyState, StateEstimate};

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
}

impl Record {
    pub fn push_scan(&mut self, scan: &LidarScan) {
        let range_m = scan.points().iter().map(|p| p.range_m as f64).fold(f64::INFINITY, f64::min);
        self.lidar_min.push(LidarMin { stamp_ns: scan.header.source_stamp_ns, range_m });
    }

    /// Simulated seconds of a stamp, with the first ground truth as the origin.
    pub fn secs(&self, stamp_ns: u64) -> f64 {
        let t0 = self.truth.first().map_or(0, |t| t.header.stamp_ns);
        (stamp_ns as f64 - t0 as f64) / 1e9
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
