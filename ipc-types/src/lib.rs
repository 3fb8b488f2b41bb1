//! # safenav IPC types
//!
//! Every message that safenav's processes exchange over iceoryx2, in one place, so that
//! drivers, estimator, controller, watchdog and base agree on one definition.
//!
//! ## Conventions (stated once, valid for every message)
//! - **Units**: SI. Metres, seconds, radians, m/s, rad/s, m/s², tesla. Time stamps are
//!   nanoseconds of `CLOCK_MONOTONIC` ([`now_ns`]) of the machine that runs the stack.
//! - **Frames** (ROS REP 103): `base` is the robot frame, x forward, y left, z up, centred on
//!   the driving axis; `world` is the fixed odometry frame the robot starts in. Angles are
//!   counter-clockwise positive; yaw 0 points along world +x. Sensor angles are in `base`.
//! - **Layout**: `#[repr(C)]`, fixed capacity, no pointers, no `Option`, no `bool` and no Rust
//!   `enum` in a payload. A rogue or corrupted publisher can put any bit pattern into shared
//!   memory; an invalid `bool` or `enum` discriminant would be undefined behaviour on read,
//!   while an invalid `u8`/`u32` is just a value that [`Validate`] rejects.
//! - **Versioning**: each type carries `#[type_name("safenav.<Name>.v<N>")]`. Change the
//!   layout, bump `N`: old and new processes then refuse to connect instead of misreading.
//! - **Header**: every message starts with [`Header`]; `source_stamp_ns` makes end-to-end
//!   latency measurable from the outside (`safenav latency`).
//!
//! Consumers call [`Validate::validate`] (and a [`SequenceCheck`]) before using a message.

pub mod auth;
pub mod coverage;
mod messages;
pub mod topics;
mod validate;

pub use messages::*;
pub use validate::*;

/// An angle wrapped into [-π, π).
pub fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// Yaw (counter-clockwise about z, rad) of a (w, x, y, z) quaternion, the convention of
/// every `orientation_wxyz` field.
pub fn yaw_of(q: &[f64; 4]) -> f64 {
    let [w, x, y, z] = *q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Nanoseconds of `CLOCK_MONOTONIC`, the one clock every stamp in safenav uses.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    debug_assert_eq!(rc, 0);
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
