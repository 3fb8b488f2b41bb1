//! # safenav EKF
//!
//! - [`filter`]: the robot-state EKF (unicycle state with gyro bias).
//! - [`tracker`]: obstacle tracks from LiDAR clusters and radar ranges.
//! - [`range_only`]: radar echoes no track explains, as arcs that the robot's motion shrinks.
//! - [`estimator`]: both, fed message by message: the service's core, and fast mode's.
//! - [`baseline`]: the paper's IMU-only dead reckoning, the baseline to beat.

pub mod baseline;
pub mod config;
pub mod estimator;
pub mod filter;
pub mod range_only;
pub mod resume;
pub mod tracker;
