//! Which `base` bearings the sensors see: the LiDAR everywhere except its blanked sector
//! ([`LidarScan`](crate::LidarScan)`::blind_*`), the radar inside its cone
//! ([`RadarDetections`](crate::RadarDetections)`::mount`, `fov_rad`). What neither sees is
//! where an obstacle can stand unobserved: the coverage line of a run's report,
//! `safenav coverage`, and the EKF's reason to keep range-only obstacles there.
//!
//! Bearings are taken from each sensor's own origin, which is exact for sensors at the
//! robot's centre (the shipped mounting) and, for an offset radar, the bearings it sees at
//! ranges large against the offset.

use core::f64::consts::TAU;

/// A closed interval of bearings, counter-clockwise from `start_rad` to `end_rad`, both in
/// [0, 2π); `end_rad < start_rad` means it wraps through bearing 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BearingInterval {
    pub start_rad: f64,
    pub end_rad: f64,
}

impl BearingInterval {
    /// Its width (rad).
    pub fn width_rad(&self) -> f64 {
        (self.end_rad - self.start_rad).rem_euclid(TAU)
    }

    /// Whether `bearing` (rad, any turn) lies in it.
    pub fn contains(&self, bearing: f64) -> bool {
        (bearing - self.start_rad).rem_euclid(TAU) <= self.width_rad()
    }

    /// The least angle from `bearing` to any bearing of the interval (0 inside it).
    pub fn angle_to(&self, bearing: f64) -> f64 {
        if self.contains(bearing) {
            return 0.0;
        }
        let d = |a: f64| crate::wrap(a - bearing).abs();
        d(self.start_rad).min(d(self.end_rad))
    }
}

/// Where the sensors look, in `base`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorLayout {
    /// The LiDAR's blanked sector: [start, start + width) (rad).
    pub blind_start_rad: f64,
    pub blind_width_rad: f64,
    /// The radar's boresight (rad) and full cone (rad); a cone of 0 means no radar.
    pub radar_yaw_rad: f64,
    pub radar_fov_rad: f64,
}

/// Resolution of the interval arithmetic: coverage is computed on bearings this far apart
/// (rad), 0.01° — far below any sensor's own edge.
const STEP_RAD: f64 = TAU / 36_000.0;

impl SensorLayout {
    /// Whether the LiDAR sees `bearing`.
    pub fn lidar_sees(&self, bearing: f64) -> bool {
        self.blind_width_rad <= 0.0 || (bearing - self.blind_start_rad).rem_euclid(TAU) >= self.blind_width_rad
    }

    /// Whether the radar's cone holds `bearing`.
    pub fn radar_sees(&self, bearing: f64) -> bool {
        self.radar_fov_rad > 0.0 && crate::wrap(bearing - self.radar_yaw_rad).abs() <= self.radar_fov_rad / 2.0
    }

    /// The bearings no sensor sees, as maximal intervals ordered by start; empty when every
    /// bearing is covered.
    pub fn uncovered(&self) -> Vec<BearingInterval> {
        let n = (TAU / STEP_RAD).round() as usize;
        let seen = |k: usize| {
            let b = k as f64 * STEP_RAD;
            self.lidar_sees(b) || self.radar_sees(b)
        };
        if (0..n).all(seen) {
            return Vec::new();
        }
        // Start the sweep on a seen bearing so that no interval is cut at 0.
        let Some(first_seen) = (0..n).find(|&k| seen(k)) else {
            return vec![BearingInterval { start_rad: 0.0, end_rad: TAU - STEP_RAD }];
        };
        let mut out = Vec::new();
        let mut open: Option<usize> = None;
        for i in 1..=n {
            let k = (first_seen + i) % n;
            match (seen(k), open) {
                (false, None) => open = Some(k),
                (true, Some(s)) => {
                    let e = (k + n - 1) % n;
                    out.push(BearingInterval { start_rad: s as f64 * STEP_RAD, end_rad: e as f64 * STEP_RAD });
                    open = None;
                }
                _ => {}
            }
        }
        out.sort_by(|a, b| a.start_rad.total_cmp(&b.start_rad));
        out
    }

    /// The uncovered intervals within `within_rad` of the direction of travel (bearing 0):
    /// the ones the robot drives into.
    pub fn uncovered_ahead(&self, within_rad: f64) -> Vec<BearingInterval> {
        self.uncovered().into_iter().filter(|i| i.angle_to(0.0) <= within_rad).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn deg(d: f64) -> f64 {
        d.to_radians()
    }

    fn shipped() -> SensorLayout {
        SensorLayout {
            blind_start_rad: 0.0,
            blind_width_rad: deg(90.0),
            radar_yaw_rad: deg(45.0),
            radar_fov_rad: deg(65.0),
        }
    }

    #[test]
    fn the_shipped_mounting_leaves_two_wedges() {
        let u = shipped().uncovered();
        assert_eq!(u.len(), 2, "{u:?}");
        let close = |a: f64, b: f64| (a - b).abs() < deg(0.02);
        assert!(close(u[0].start_rad, 0.0) && close(u[0].end_rad, deg(12.5)), "{:?}", u[0]);
        assert!(close(u[1].start_rad, deg(77.5)) && close(u[1].end_rad, deg(90.0)), "{:?}", u[1]);
        // The first wedge starts on the direction of travel.
        assert_eq!(shipped().uncovered_ahead(deg(5.0)).len(), 1);
    }

    #[test]
    fn a_cone_over_the_whole_sector_covers_everything() {
        let l = SensorLayout { radar_fov_rad: deg(100.0), ..shipped() };
        assert!(l.uncovered().is_empty());
        assert!(SensorLayout { blind_width_rad: 0.0, radar_fov_rad: 0.0, ..shipped() }.uncovered().is_empty());
    }

    #[test]
    fn without_a_radar_the_whole_sector_is_uncovered_even_across_zero() {
        // A sector from 350° over 0° to 30°.
        let l =
            SensorLayout { blind_start_rad: deg(350.0), blind_width_rad: deg(40.0), radar_fov_rad: 0.0, ..shipped() };
        let u = l.uncovered();
        assert_eq!(u.len(), 1, "{u:?}");
        assert!((u[0].width_rad() - deg(40.0)).abs() < deg(0.02), "{:?}", u[0]);
        assert!(u[0].contains(0.0) && u[0].contains(deg(-9.0)) && !u[0].contains(deg(31.0)));
        assert_eq!(u[0].angle_to(deg(45.0)), u[0].angle_to(deg(45.0)).min(deg(15.1)));
    }

    #[test]
    fn everything_blind_is_one_interval() {
        let l = SensorLayout { blind_start_rad: 0.0, blind_width_rad: TAU, radar_fov_rad: 0.0, ..shipped() };
        let u = l.uncovered();
        assert_eq!(u.len(), 1);
        assert!(u[0].width_rad() > deg(359.9));
    }
}
