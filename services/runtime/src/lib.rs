//! # safenav-runtime
//!
//! What every safenav service process shares, so that each `main.rs` is only wiring:
//!
//! - [`ipc`]: typed iceoryx2 ports. A [`ipc::Publisher`] stamps the header, sends and
//!   notifies; a [`ipc::Subscriber`] validates every sample (content and sequence) before the
//!   service sees it and logs what it rejects. [`ipc::Domain`] isolates parallel stacks
//!   (tests) by giving each its own iceoryx2 prefix.
//! - [`service::Runtime`]: start-up (logging, signals, node with dead-node cleanup, health
//!   publisher), an event loop on an iceoryx2 WaitSet (no sleep-polling), 1 Hz health,
//!   systemd `READY`/`WATCHDOG`/`STATUS`, clean exit on SIGTERM/SIGINT.
//! - [`config`]: TOML into typed structs with defaults; errors name the file, line and key.
//! - [`shutdown`]: the one signal mechanism (signal-hook), visible to the WaitSet.
//! - [`realtime`]: `SCHED_FIFO` for the safety chain where a launcher may give it.
//! - [`exit`]: exit codes that mean something.

pub mod auth;
pub mod config;
pub mod ipc;
pub mod logging;
pub mod realtime;
pub mod service;
pub mod shutdown;
pub mod summary;
pub mod systemd;

pub use iceoryx2;
pub use ipc_types;

/// Process exit codes (sysexits.h where one fits), the same for every safenav binary.
pub mod exit {
    /// Clean shutdown (including on SIGTERM / SIGINT).
    pub const OK: i32 = 0;
    /// A runtime failure not covered below.
    pub const FAILURE: i32 = 1;
    /// Bad command line (clap's own code).
    pub const USAGE: i32 = 2;
    /// `safenav run`: the run was unsafe (a collision, motion on a stale command or after a
    /// stop verdict, a service dead at the end), whether or not it reached its goal.
    pub const UNSAFE: i32 = 3;
    /// Input data (a recording, an instance file) malformed.
    pub const DATA: i32 = 65;
    /// A required service or device is unavailable (IPC could not be set up, device gone).
    pub const UNAVAILABLE: i32 = 69;
    /// An output file or folder could not be made (named on stderr).
    pub const CANTCREAT: i32 = 73;
    /// An internal error: a bug.
    pub const SOFTWARE: i32 = 70;
    /// Configuration file missing, malformed or invalid.
    pub const CONFIG: i32 = 78;
}
