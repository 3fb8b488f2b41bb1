//! # safenav EKF
//!
//! - [`filter`]: the robot-state EKF (unicycle state with gyro bias).
//! - [`tracker`]: obstacle tracks from LiDAR clusters and radar ranges.

pub mod config;
pub mod filter;
pub mod tracker;
