//! The driver's configuration (`config/a121.toml`): serial link, measurement range and
//! sensor settings, detector, mounting in `base`, timeouts.
//!
//! The defaults fit the UART: at 115200 baud the link carries 11.5 kB/s, and a frame costs
//! its result header (≤ 165 B) plus 4 B per sample. 50 points × 1 sweep at 20 Hz is
//! 20 × (165 + 200) = 7.3 kB/s, 63 % of the link. More sweeps per frame buy little here
//! (the sensor already averages `hwaas` pulses per sample) and 2 sweeps would need 11.3 kB/s,
//! so one sweep it is.

use crate::detector::{DetectorConfig, Grid, MAX_PEAKS, Peak};
use crate::protocol::{BASE_STEP_M, Prf, Response, ResultInfo, SensorConfig, Subsweep, valid_step_length};
use ipc_types::{Pose2D, RadarDetections, RadarPeak};
use safenav_runtime::config::{Config, Invalid, count_in, in_range, show};
use serde::Deserialize;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct A121Config {
    pub baud: u32,
    /// RTS/CTS, if wired (exptool turns it on; a pty ignores it).
    pub hardware_flow_control: bool,
    /// Measured range (m): the first point lies at `range_start_m`, the last at or just
    /// beyond `range_end_m`.
    pub range_start_m: f64,
    pub range_end_m: f64,
    /// Pulse profile 1..=5: longer pulses carry more energy but blur the range (FWHM about
    /// 40, 75, 135, 190, 330 mm).
    pub profile: u8,
    /// Hardware averages per sample, 1..=511.
    pub hwaas: u32,
    /// Range step in 2.5 mm points: a divisor or a multiple of 24.
    pub step_length: u32,
    pub sweeps_per_frame: u32,
    pub prf: Prf,
    pub receiver_gain: u32,
    pub frame_rate_hz: f64,
    /// Sensor pose in `base`; yaw is the boresight.
    pub mount_x_m: f64,
    pub mount_y_m: f64,
    pub mount_yaw_deg: f64,
    /// Full opening angle of the detection cone.
    pub fov_deg: f64,
    /// 0..1: higher finds weaker reflectors and gives more false alarms. It sets the design
    /// false-alarm probability per range point and frame, `10^(−10·(1 − sensitivity))`.
    pub sensitivity: f64,
    /// CFAR guard and averaging window on each side of a point (m): guard 0 up to the
    /// measured span (range_end_m − range_start_m), window one step up to the span.
    pub cfar_guard_m: f64,
    pub cfar_window_m: f64,
    /// After opening the port and sending a break: how long to wait before talking.
    pub connect_settle_ms: u64,
    /// No bytes for this long: the device is gone or hung; reconnect.
    pub stall_timeout_ms: u64,
    pub reconnect_period_ms: u64,
}

impl Default for A121Config {
    fn default() -> Self {
        Self {
            baud: 115_200,
            hardware_flow_control: false,
            range_start_m: 0.1,
            range_end_m: 3.0,
            profile: 3,
            hwaas: 16,
            step_length: 24,
            sweeps_per_frame: 1,
            prf: Prf::Mhz15_6,
            receiver_gain: 16,
            frame_rate_hz: 20.0,
            mount_x_m: 0.0,
            mount_y_m: 0.0,
            // Into the LiDAR's blind sector (bearings 0°..90°, front-left).
            mount_yaw_deg: 45.0,
            fov_deg: 65.0,
            sensitivity: 0.5,
            cfar_guard_m: 0.15,
            cfar_window_m: 0.30,
            connect_settle_ms: 1000,
            stall_timeout_ms: 500,
            reconnect_period_ms: 500,
        }
    }
}

impl Config for A121Config {
    fn validate(&self) -> Result<(), Invalid> {
        if self.baud == 0 {
            return Err(Invalid::new("baud", "must be > 0"));
        }
        // The rate first: the sensor's own rules would name its `frame_rate`, which is no
        // key of this file. The link's check needs a valid sensor (its frame size).
        in_range("frame_rate_hz", self.frame_rate_hz, 0.1, 100.0)?;
        self.validate_sensor()?;
        self.validate_link()?;
        in_range("mount_x_m", self.mount_x_m, -10.0, 10.0)?;
        in_range("mount_y_m", self.mount_y_m, -10.0, 10.0)?;
        in_range("mount_yaw_deg", self.mount_yaw_deg, -360.0, 360.0)?;
        in_range("fov_deg", self.fov_deg, 1.0, 180.0)?;
        if !(self.sensitivity > 0.0 && self.sensitivity < 1.0) {
            return Err(Invalid::new("sensitivity", format!("must be in (0, 1), got {}", show(self.sensitivity))));
        }
        // Both within the measured span: a guard or window longer than the sweep has no
        // point to average (1e300 overflowed the detector's slice index).
        let span = self.range_end_m - self.range_start_m;
        in_range("cfar_guard_m", self.cfar_guard_m, 0.0, span)?;
        in_range("cfar_window_m", self.cfar_window_m, self.step_m(), span)?;
        let three_frames = (3000.0 / self.frame_rate_hz).ceil() as u64;
        if self.stall_timeout_ms < 100.max(three_frames) {
            return Err(Invalid::new(
                "stall_timeout_ms",
                format!("must be ≥ 100 ms and ≥ 3 frames ({three_frames} ms)"),
            ));
        }
        // Past a minute is a typo (i64::MAX overflowed the deadline's Instant); a reconnect
        // period of 0 retried a missing device in a busy loop.
        count_in("stall_timeout_ms", self.stall_timeout_ms, 100, 60_000)?;
        count_in("connect_settle_ms", self.connect_settle_ms, 0, 10_000)?;
        count_in("reconnect_period_ms", self.reconnect_period_ms, 10, 60_000)?;
        Ok(())
    }
}

impl A121Config {
    fn validate_sensor(&self) -> Result<(), Invalid> {
        in_range("range_start_m", self.range_start_m, 0.0, 20.0)?;
        in_range("range_end_m", self.range_end_m, self.range_start_m + self.step_m(), 20.0)?;
        if !(1..=5).contains(&self.profile) {
            return Err(Invalid::new("profile", format!("must be 1..=5, got {}", self.profile)));
        }
        if !(1..=511).contains(&self.hwaas) {
            return Err(Invalid::new("hwaas", format!("must be 1..=511, got {}", self.hwaas)));
        }
        if !valid_step_length(self.step_length) {
            return Err(Invalid::new("step_length", "must be a divisor or a multiple of 24"));
        }
        if self.sweeps_per_frame == 0 {
            return Err(Invalid::new("sweeps_per_frame", "must be ≥ 1"));
        }
        if self.range_end_m >= self.prf.max_range_m() {
            let max = self.prf.max_range_m();
            return Err(Invalid::new("range_end_m", format!("beyond the unambiguous range {max:.2} m of prf")));
        }
        // What is left (buffer size, gain) the sensor's own rules name.
        self.sensor_config().validate().map_err(|e| {
            let key = if e.key.ends_with("receiver_gain") { "receiver_gain".to_owned() } else { e.key };
            Invalid::new(key, e.reason)
        })
    }

    fn validate_link(&self) -> Result<(), Invalid> {
        in_range("frame_rate_hz", self.frame_rate_hz, 0.1, 100.0)?;
        let (need, have) = (self.bytes_per_second(), self.link_bytes_per_second());
        if need > 0.9 * have {
            return Err(Invalid::new(
                "frame_rate_hz",
                format!(
                    "frames need {need:.0} B/s but {} baud carries {have:.0} B/s (keep below 90%): \
                     lower frame_rate_hz, sweeps_per_frame or the number of points",
                    self.baud
                ),
            ));
        }
        Ok(())
    }

    fn step_m(&self) -> f64 {
        self.step_length as f64 * BASE_STEP_M
    }

    /// The one subsweep covering `range_start_m..=range_end_m`.
    pub fn subsweep(&self) -> Subsweep {
        let start_point = (self.range_start_m / BASE_STEP_M).round() as i32;
        let span = self.range_end_m - start_point as f64 * BASE_STEP_M;
        // Enough points that the last one reaches range_end_m (1e-9: float noise).
        let num_points = ((span / self.step_m()) - 1e-9).ceil().max(0.0) as u32 + 1;
        Subsweep {
            start_point,
            num_points,
            step_length: self.step_length,
            profile: self.profile,
            hwaas: self.hwaas,
            receiver_gain: self.receiver_gain,
            prf: self.prf,
            ..Subsweep::default()
        }
    }

    pub fn sensor_config(&self) -> SensorConfig {
        SensorConfig {
            frame_rate: self.frame_rate_hz,
            sweeps_per_frame: self.sweeps_per_frame,
            subsweeps: vec![self.subsweep()],
            ..SensorConfig::default()
        }
    }

    pub fn grid(&self) -> Grid {
        Grid::new(&self.subsweep(), self.sweeps_per_frame)
    }

    pub fn detector(&self) -> DetectorConfig {
        let step = self.step_m();
        DetectorConfig {
            guard_points: (self.cfar_guard_m / step - 1e-9).ceil().max(0.0) as usize,
            window_points: ((self.cfar_window_m / step).round() as usize).max(1),
            threshold_factor: DetectorConfig::factor_for_false_alarm(10f64.powf(-10.0 * (1.0 - self.sensitivity))),
            max_peaks: MAX_PEAKS,
        }
    }

    pub fn mount(&self) -> Pose2D {
        Pose2D { x: self.mount_x_m, y: self.mount_y_m, yaw: self.mount_yaw_deg.to_radians() }
    }

    /// The message for one frame acquired at `stamp`: geometry from the config, the peaks
    /// (strongest first) inside the configured range.
    pub fn detections(&self, peaks: &[Peak], stamp: u64) -> RadarDetections {
        let mut d = RadarDetections {
            mount: self.mount(),
            fov_rad: self.fov_deg.to_radians(),
            range_min_m: self.range_start_m,
            range_max_m: self.range_end_m,
            ..RadarDetections::default()
        };
        d.header.source_stamp_ns = stamp;
        let inside = peaks.iter().filter(|p| (self.range_start_m..=self.range_end_m).contains(&p.distance_m));
        for (slot, p) in d.peaks.iter_mut().zip(inside) {
            *slot = RadarPeak { distance_m: p.distance_m, strength: p.strength };
            d.count += 1;
        }
        d
    }

    /// Bytes one frame costs on the link: the longest result header, then the IQ data.
    pub fn frame_bytes(&self) -> usize {
        let worst = ResultInfo {
            tick: u32::MAX,
            data_saturated: false,
            frame_delayed: false,
            calibration_needed: false,
            temperature: -40,
        };
        let header = Response::Result { info: vec![vec![worst]], payload: Vec::new() }.encode().len();
        // payload_size grows by up to 5 digits over the empty payload's "0".
        header + 4 + 4 * self.sensor_config().frame_data_length() as usize
    }

    pub fn bytes_per_second(&self) -> f64 {
        self.frame_bytes() as f64 * self.frame_rate_hz
    }

    /// What the UART carries (8N1: 10 bits a byte).
    pub fn link_bytes_per_second(&self) -> f64 {
        self.baud as f64 / 10.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn parse(text: &str) -> Result<A121Config, safenav_runtime::config::ConfigError> {
        safenav_runtime::config::parse::<A121Config>(text, Path::new("a121.toml"))
    }

    #[test]
    fn cfar_lengths_beyond_the_sweep_are_refused() {
        for (key, v) in
            [("cfar_window_m", "1e300"), ("cfar_guard_m", "1e300"), ("cfar_window_m", "nan"), ("cfar_guard_m", "-0.1")]
        {
            let text = format!("{key} = {v}\n");
            let e = safenav_runtime::config::parse::<A121Config>(&text, std::path::Path::new("a.toml"));
            assert!(e.expect_err(&text).to_string().contains(key), "{text}");
        }
    }

    #[test]
    fn defaults_are_valid_and_fit_the_uart() {
        let c = A121Config::default();
        assert_eq!(c.validate(), Ok(()));
        let s = c.subsweep();
        assert_eq!((s.start_point, s.num_points, s.step_length), (40, 50, 24));
        assert!((s.distance_m(0.0) - 0.1).abs() < 1e-12);
        assert!(s.distance_m(49.0) >= 3.0 && s.distance_m(48.0) < 3.0);
        let rate = c.bytes_per_second();
        assert_eq!(rate, 7300.0, "365 B per frame at 20 Hz: 63 % of the 11 520 B/s link");
        let d = c.detector();
        assert_eq!((d.guard_points, d.window_points), (3, 5));
        assert!((d.threshold_factor - 3.828).abs() < 1e-3);
    }

    #[test]
    fn config_errors_name_the_key() {
        for (text, key) in [
            ("fov_deg = 400.0", "fov_deg"),
            ("range_end_m = 0.05", "range_end_m"),
            ("range_end_m = 12.0", "range_end_m"),
            ("profile = 7", "profile"),
            ("step_length = 5", "step_length"),
            ("sweeps_per_frame = 2", "frame_rate_hz"),
            ("sweeps_per_frame = 90\nframe_rate_hz = 0.5", "sweeps_per_frame"),
            ("sensitivity = 1.0", "sensitivity"),
            ("stall_timeout_ms = 50", "stall_timeout_ms"),
            ("receiver_gain = 99", "receiver_gain"),
            ("prf = \"7_MHz\"", "prf"),
            ("mount_pitch_deg = 3.0", "mount_pitch_deg"),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(&format!("`{key}`")), "{text}: {e}");
        }
    }

    #[test]
    fn a_finer_grid_changes_points_not_metres() {
        let c = parse("step_length = 12\nframe_rate_hz = 10.0").unwrap();
        assert_eq!(c.subsweep().num_points, 98);
        assert_eq!((c.detector().guard_points, c.detector().window_points), (5, 10));
    }
}

#[cfg(test)]
mod shipped_config {
    #[test]
    fn the_shipped_file_parses_to_the_defaults() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/a121.toml");
        let cfg: super::A121Config = safenav_runtime::config::load(Some(&path)).unwrap();
        assert_eq!(cfg, super::A121Config::default());
    }
}
