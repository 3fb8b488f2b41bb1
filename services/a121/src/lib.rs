//! # safenav A121 radar driver
//!
//! [`protocol`]: Acconeer's exploration-server protocol, both directions (pure, shared with
//! the emulator). [`detector`]: distance peaks from IQ frames (coherent mean, CA-CFAR,
//! log-parabolic interpolation). [`config`]: the driver's settings and what they imply for
//! the sensor and the link. [`clock`]: frame stamps from the sensor's ticks. `main.rs`: the serial I/O and the service.
//!
//! Health counters of the `safenav-a121` service (`Health::counters`):
//! 0. frames published as `RadarDetections` (with or without peaks);
//! 1. damaged input dropped: malformed or over-long lines, and frames of the wrong size;
//! 2. reconnects (any session that ended in an error);
//! 3. device errors: `{"status":"error"}` from the server.

pub mod clock;
pub mod config;
pub mod detector;
pub mod protocol;
