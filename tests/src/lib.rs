//! Test support: locating the workspace's binaries, isolated iceoryx2 domains, child
//! processes that never outlive a test, and synthetic messages.

pub mod broken;
pub mod harness;
pub mod rig;
pub mod stack;
pub mod synth;
