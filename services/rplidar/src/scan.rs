//! One revolution of samples into a `LidarScan`: device angles (clockwise) to REP 103
//! bearings in `base`, no-return and out-of-range samples as `+inf`, and the paper's sector
//! filter, which blanks a configurable sector (default: the front-left 90° from bearing 0)
//! to emulate a 270° Hokuyo on a 360° RPLiDAR.

use crate::protocol::Node;
use ipc_types::{LIDAR_MAX_POINTS, LidarPoint, LidarScan};
use safenav_runtime::config::{Config, Invalid, count_in, in_range, positive_at_most};
use serde::Deserialize;
use std::f64::consts::TAU;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScanMode {
    /// SCAN: 5-byte nodes (A1: 2 kHz, ~5.5 Hz at 1°).
    Standard,
    /// Legacy EXPRESS_SCAN: 84-byte capsules (A1: 4 kHz, 10 Hz at 0.9°).
    Express,
}

/// The driver's configuration (`config/rplidar.toml`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RplidarConfig {
    pub scan_mode: ScanMode,
    pub baud: u32,
    /// Bearing in `base` of the device's 0° direction.
    pub mount_yaw_deg: f64,
    /// The device counts angles clockwise (every RPLiDAR does, seen from above).
    pub clockwise: bool,
    /// The blanked sector, in `base` bearings (counter-clockwise from +x).
    pub blind_start_deg: f64,
    pub blind_width_deg: f64,
    pub range_min_m: f64,
    pub range_max_m: f64,
    /// A revolution with fewer samples is partial (start-up, resync) and is not published.
    pub min_points: usize,
    /// No bytes for this long: the device is gone or hung; reconnect.
    pub stall_timeout_ms: u64,
    pub reconnect_period_ms: u64,
}

impl Default for RplidarConfig {
    fn default() -> Self {
        Self {
            scan_mode: ScanMode::Standard,
            baud: 115_200,
            mount_yaw_deg: 0.0,
            clockwise: true,
            blind_start_deg: 0.0,
            blind_width_deg: 90.0,
            range_min_m: 0.15,
            range_max_m: 12.0,
            min_points: 100,
            stall_timeout_ms: 600,
            reconnect_period_ms: 500,
        }
    }
}

impl Config for RplidarConfig {
    fn validate(&self) -> Result<(), Invalid> {
        in_range("mount_yaw_deg", self.mount_yaw_deg, -360.0, 360.0)?;
        in_range("blind_start_deg", self.blind_start_deg, -360.0, 360.0)?;
        in_range("blind_width_deg", self.blind_width_deg, 0.0, 360.0)?;
        // RPLiDARs reach 12–40 m; 1e300 is a typo, not a sensor.
        positive_at_most("range_max_m", self.range_max_m, 100.0)?;
        in_range("range_min_m", self.range_min_m, 0.0, self.range_max_m)?;
        if self.baud == 0 {
            return Err(Invalid::new("baud", "must be > 0"));
        }
        if self.min_points == 0 || self.min_points > LIDAR_MAX_POINTS {
            return Err(Invalid::new("min_points", format!("must be 1..={LIDAR_MAX_POINTS}")));
        }
        // Past a minute is a typo (i64::MAX overflowed the deadline's Instant); a reconnect
        // period of 0 retried a missing device in a busy loop.
        count_in("stall_timeout_ms", self.stall_timeout_ms, 100, 60_000)?;
        count_in("reconnect_period_ms", self.reconnect_period_ms, 10, 60_000)?;
        Ok(())
    }
}

impl RplidarConfig {
    /// REP 103 bearing in [0, 2π) of a device angle.
    pub fn bearing(&self, device_deg: f64) -> f64 {
        let dev = if self.clockwise { -device_deg } else { device_deg };
        (self.mount_yaw_deg + dev).to_radians().rem_euclid(TAU)
    }

    /// In the blanked sector?
    pub fn blind(&self, bearing: f64) -> bool {
        let width = self.blind_width_deg.to_radians();
        (bearing - self.blind_start_deg.to_radians()).rem_euclid(TAU) < width
    }
}

/// Collects nodes until a revolution completes.
#[derive(Debug)]
pub struct Assembler {
    cfg: RplidarConfig,
    points: Vec<LidarPoint>,
    first_ns: u64,
    last_ns: u64,
    /// Samples dropped because a revolution had more than `LIDAR_MAX_POINTS`.
    pub overflow: u64,
    /// Revolutions dropped as partial.
    pub partial: u64,
    /// Samples dropped because their angle jumped: bytes damaged in a way the check bits
    /// cannot see.
    pub implausible: u64,
    last_deg: Option<f64>,
    rejected_in_a_row: u32,
}

impl Assembler {
    pub fn new(cfg: RplidarConfig) -> Self {
        Self {
            cfg,
            points: Vec::with_capacity(LIDAR_MAX_POINTS),
            first_ns: 0,
            last_ns: 0,
            overflow: 0,
            partial: 0,
            implausible: 0,
            last_deg: None,
            rejected_in_a_row: 0,
        }
    }

    /// Forget the revolution in progress (after a reconnect).
    pub fn reset(&mut self) {
        self.points.clear();
        self.last_deg = None;
    }

    /// Samples come in small angular steps; a corrupted angle (or a start flag far from 0°)
    /// does not. Three such samples in a row mean the reference itself was bad: re-anchor.
    fn plausible(&mut self, node: &Node) -> bool {
        let deg = node.angle_deg();
        let ok = match self.last_deg {
            None => true,
            Some(last) => {
                let step = (deg - last).rem_euclid(360.0);
                let near_zero = !(10.0..=350.0).contains(&deg);
                step < 30.0 && (!node.start || near_zero)
            }
        };
        if ok || self.rejected_in_a_row >= 3 {
            self.last_deg = Some(deg);
            self.rejected_in_a_row = 0;
            true
        } else {
            self.rejected_in_a_row += 1;
            self.implausible += 1;
            false
        }
    }

    /// Adds a sample received at `stamp_ns`; returns the previous revolution when `node`
    /// starts a new one.
    pub fn push(&mut self, node: &Node, stamp_ns: u64) -> Option<LidarScan> {
        if !self.plausible(node) {
            return None;
        }
        let done = if node.start { self.finish() } else { None };
        if self.points.is_empty() {
            self.first_ns = stamp_ns;
        }
        self.last_ns = stamp_ns;
        if self.points.len() == LIDAR_MAX_POINTS {
            self.overflow += 1;
            return done;
        }
        let bearing = self.cfg.bearing(node.angle_deg());
        let r = node.distance_m();
        let seen = node.distance_q2 != 0 && r >= self.cfg.range_min_m && r <= self.cfg.range_max_m;
        let blanked = self.cfg.blind(bearing);
        self.points.push(LidarPoint {
            angle_rad: bearing as f32,
            range_m: if seen && !blanked { r as f32 } else { f32::INFINITY },
            quality: if seen && !blanked { node.quality } else { 0 },
            reserved: [0; 3],
        });
        done
    }

    fn finish(&mut self) -> Option<LidarScan> {
        if self.points.len() < self.cfg.min_points {
            if !self.points.is_empty() {
                self.partial += 1;
            }
            self.points.clear();
            return None;
        }
        // Sorted by bearing: consumers (clustering) walk the scan counter-clockwise.
        self.points.sort_by(|a, b| a.angle_rad.total_cmp(&b.angle_rad));
        let mut scan = LidarScan {
            scan_duration_s: self.last_ns.saturating_sub(self.first_ns) as f64 / 1e9,
            range_min_m: self.cfg.range_min_m as f32,
            range_max_m: self.cfg.range_max_m as f32,
            blind_start_rad: self.cfg.blind_start_deg.to_radians().rem_euclid(TAU) as f32,
            blind_width_rad: self.cfg.blind_width_deg.to_radians() as f32,
            count: self.points.len() as u32,
            sweep_dir: if self.cfg.clockwise { -1 } else { 1 },
            start_bearing_rad: self.cfg.bearing(0.0) as f32,
            ..LidarScan::default()
        };
        scan.header.source_stamp_ns = self.first_ns;
        scan.points[..self.points.len()].copy_from_slice(&self.points);
        self.points.clear();
        Some(scan)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::Validate;

    fn node(start: bool, deg: f64, m: f64) -> Node {
        Node { start, quality: 40, angle_q6: (deg * 64.0) as u16, distance_q2: (m * 4000.0) as u16 }
    }

    #[test]
    fn a_revolution_becomes_a_scan_with_the_front_left_quadrant_blank() {
        let mut a = Assembler::new(RplidarConfig::default());
        let mut out = None;
        for rev in 0..2 {
            for k in 0..360 {
                let r = a.push(&node(k == 0, k as f64, 2.0), 1_000 + (rev * 360 + k) as u64);
                out = out.or(r);
            }
        }
        let mut scan = out.expect("one complete revolution");
        scan.header.stamp_ns = 5_000;
        scan.header.producer = ipc_types::Producer::Lidar.code();
        scan.header.seq = 1;
        assert_eq!(scan.validate(), Ok(()));
        assert_eq!(scan.count, 360);
        assert_eq!(scan.header.source_stamp_ns, 1_000);
        for p in scan.points() {
            let deg = (p.angle_rad as f64).to_degrees();
            // Device clockwise 0..360 → bearings 0, 359, 358…; blank in [0°, 90°).
            if deg < 89.99 {
                assert_eq!(p.range_m, f32::INFINITY, "{deg}° must be blank");
            } else if deg > 90.01 {
                assert!((p.range_m - 2.0).abs() < 1e-3, "{deg}°: {}", p.range_m);
            }
        }
        assert!(scan.points().windows(2).all(|w| w[0].angle_rad <= w[1].angle_rad));
    }

    #[test]
    fn no_return_and_out_of_range_are_inf() {
        let cfg = RplidarConfig { blind_width_deg: 0.0, min_points: 3, ..RplidarConfig::default() };
        let mut a = Assembler::new(cfg);
        for (k, m) in [0.0, 0.05, 20.0, 1.0].iter().enumerate() {
            a.push(&node(k == 0, 355.0 + k as f64, *m), k as u64);
        }
        let scan = a.push(&node(true, 0.0, 1.0), 10).unwrap();
        let ranges: Vec<f32> = scan.points().iter().map(|p| p.range_m).collect();
        assert_eq!(ranges.iter().filter(|r| r.is_infinite()).count(), 3);
        assert!(ranges.contains(&1.0));
    }

    #[test]
    fn corrupted_angles_and_false_starts_are_dropped() {
        let mut a = Assembler::new(RplidarConfig { min_points: 3, ..RplidarConfig::default() });
        for k in 0..10 {
            a.push(&node(k == 0, 100.0 + k as f64, 1.0), k);
        }
        assert!(a.push(&node(false, 250.0, 1.0), 10).is_none(), "a 140° jump is corruption");
        assert!(a.push(&node(true, 111.0, 1.0), 11).is_none(), "a start far from 0° is corruption");
        assert_eq!(a.implausible, 2);
        for k in 0..250 {
            assert!(a.push(&node(false, 110.0 + k as f64, 1.0), 12 + k).is_none());
        }
        let scan = a.push(&node(true, 0.5, 1.0), 300).expect("the wrap from 359° to 0.5° ends the revolution");
        assert_eq!(scan.count, 260);
        assert_eq!(a.implausible, 2);
        // A stream that really moved on (three in a row) re-anchors.
        for k in 0..4 {
            a.push(&node(false, 200.0 + k as f64, 1.0), 400 + k);
        }
        assert_eq!(a.implausible, 5);
    }

    #[test]
    fn partial_revolutions_are_dropped() {
        let mut a = Assembler::new(RplidarConfig::default());
        for k in 0..50 {
            a.push(&node(false, 300.0 + k as f64, 1.0), k);
        }
        assert!(a.push(&node(true, 0.0, 1.0), 99).is_none());
        assert_eq!(a.partial, 1);
    }

    #[test]
    fn sector_and_bearing_conventions() {
        let c = RplidarConfig::default();
        assert!((c.bearing(90.0) - 270f64.to_radians()).abs() < 1e-12, "clockwise 90° is the right side");
        assert!(c.blind(10f64.to_radians()) && c.blind(89f64.to_radians()));
        assert!(!c.blind(91f64.to_radians()) && !c.blind(359f64.to_radians()));
        let c = RplidarConfig { blind_start_deg: 315.0, ..c };
        assert!(c.blind(0.0) && c.blind(350f64.to_radians()) && !c.blind(50f64.to_radians()));
    }

    #[test]
    fn config_errors_name_the_key() {
        let e =
            safenav_runtime::config::parse::<RplidarConfig>("blind_width_deg = 400.0", std::path::Path::new("r.toml"));
        assert!(e.unwrap_err().to_string().contains("blind_width_deg"));
        let e =
            safenav_runtime::config::parse::<RplidarConfig>("scan_mode = \"turbo\"", std::path::Path::new("r.toml"));
        assert!(e.unwrap_err().to_string().contains("scan_mode"));
    }
}

#[cfg(test)]
mod shipped_config {
    #[test]
    fn the_shipped_file_parses_to_the_defaults() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/rplidar.toml");
        let cfg: super::RplidarConfig = safenav_runtime::config::load(Some(&path)).unwrap();
        assert_eq!(cfg, super::RplidarConfig::default());
    }
}
