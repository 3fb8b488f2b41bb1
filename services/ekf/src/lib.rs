//! # safenav EKF
//!
//! - [`filter`]: the robot-state EKF (unicycle state with gyro bias).
//! - [`tracker`]: obstacle tracks from LiDAR clusters and radar ranges.
//! - [`baseline`]: the paper's IMU-only dead reckoning, the baseline to beat.

pub mod baseline;
pub mod config;
pub mod filter;
pub mod tracker;
