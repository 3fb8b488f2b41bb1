//! # safenav simulator
//!
//! - [`world`]: arena walls, static circles and boxes, walking people, ray casting.
//! - [`sensors`]: what each sensor would measure, with the paper's noise.
//! - [`emulator`]: the devices themselves on pseudo-terminals, speaking their real wire
//!   protocols, so that the same driver binaries run here as on the robot.

pub mod emulator;
pub mod sensors;
pub mod world;
