//! # safenav BNO055 driver
//!
//! [`protocol`]: the UART register protocol, both directions (pure, shared with the
//! emulator). [`Bno055Config`]: the driver's settings. `main.rs`: initialisation, the 100 Hz
//! burst reads, retries and reconnects.

pub mod protocol;

use safenav_runtime::config::{Config, Invalid, count_in, in_range};
use serde::Deserialize;

/// `config/bno055.toml`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Bno055Config {
    pub baud: u32,
    /// Samples read per second, 1 to 100 (the chip fuses at 100 Hz).
    pub rate_hz: f64,
    /// How long to wait for an answer to one frame (ms).
    pub response_timeout_ms: u64,
    /// Resends of one frame after a transient status or a timeout.
    pub retries: u32,
    /// Consecutive failed cycles before reinitialising the device.
    pub max_failed_cycles: u32,
    pub reconnect_period_ms: u64,
}

impl Default for Bno055Config {
    fn default() -> Self {
        Self {
            baud: 115_200,
            rate_hz: 100.0,
            response_timeout_ms: 30,
            retries: 5,
            max_failed_cycles: 10,
            reconnect_period_ms: 500,
        }
    }
}

impl Config for Bno055Config {
    fn validate(&self) -> Result<(), Invalid> {
        // At least 1 Hz: slower is no IMU for a 10 Hz loop (and 1e-300 overflowed the
        // period's Duration); at most the 100 Hz the BNO055 fuses at.
        in_range("rate_hz", self.rate_hz, 1.0, 100.0)?;
        if self.baud == 0 {
            return Err(Invalid::new("baud", "must be > 0"));
        }
        // A timeout or a pause past a minute is a typo (i64::MAX overflowed the deadline's
        // Instant); a reconnect period of 0 retried a missing device in a busy loop.
        count_in("response_timeout_ms", self.response_timeout_ms, 1, 60_000)?;
        count_in("retries", u64::from(self.retries), 0, 100)?;
        count_in("max_failed_cycles", u64::from(self.max_failed_cycles), 1, 10_000)?;
        count_in("reconnect_period_ms", self.reconnect_period_ms, 10, 60_000)?;
        Ok(())
    }
}

#[cfg(test)]
mod shipped_config {
    #[test]
    fn the_shipped_file_parses_to_the_defaults() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/bno055.toml");
        let cfg: super::Bno055Config = safenav_runtime::config::load(Some(&path)).unwrap();
        assert_eq!(cfg, super::Bno055Config::default());
    }

    #[test]
    fn a_rate_that_is_no_imu_is_refused() {
        for v in ["1e-300", "0.5", "nan", "1e300"] {
            let text = format!("rate_hz = {v}\n");
            let e = safenav_runtime::config::parse::<super::Bno055Config>(&text, std::path::Path::new("b.toml"));
            assert!(e.expect_err(v).to_string().contains("rate_hz"), "{v}");
        }
    }
}
