//! # safenav RPLiDAR driver
//!
//! [`protocol`]: the device's serial protocol, both directions (pure, shared with the
//! emulator). [`scan`]: assembling one revolution into a `LidarScan` in REP 103 terms,
//! with the paper's sector filter. `main.rs`: the serial I/O and the service.

pub mod protocol;
pub mod scan;
