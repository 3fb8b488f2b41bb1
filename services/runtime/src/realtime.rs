//! Real-time scheduling of the safety chain, wherever the launching process may give it.
//!
//! The systemd units run the base, the watchdog and the NMPC under `SCHED_FIFO` (base above
//! watchdog above NMPC: the last word on the wheels must never wait for the controller).
//! A launcher that starts them itself (`safenav run`, `safenav faults`, the tests' stacks)
//! gives them the same: [`apply`] makes the child switch to its policy between fork and
//! exec, and [`granted`] tells afterwards whether it took. Without root, CAP_SYS_NICE or an
//! RLIMIT_RTPRIO allowance the switch fails and the child runs as before, time-shared; the
//! launcher says so once, and its report carries it.
//!
//! The priorities are defined here once; `tests/tests/systemd_units.rs` checks the units
//! say the same.

use std::os::unix::process::CommandExt;
use std::process::Command;

/// `CPUSchedulingPriority` of `safenav-base.service`.
pub const BASE_PRIORITY: i32 = 70;
/// `CPUSchedulingPriority` of `safenav-watchdog.service`.
pub const WATCHDOG_PRIORITY: i32 = 60;
/// `CPUSchedulingPriority` of `safenav-nmpc.service`.
pub const NMPC_PRIORITY: i32 = 50;

// Checked when compiled: base above watchdog above NMPC.
const _: () = assert!(BASE_PRIORITY > WATCHDOG_PRIORITY && WATCHDOG_PRIORITY > NMPC_PRIORITY);

/// The `SCHED_FIFO` priority of a service by its binary's name (`safenav-base`, ...), if it
/// runs under one.
pub fn priority_of(program: &str) -> Option<i32> {
    match program.rsplit('/').next().unwrap_or(program) {
        "safenav-base" => Some(BASE_PRIORITY),
        "safenav-watchdog" => Some(WATCHDOG_PRIORITY),
        "safenav-nmpc" => Some(NMPC_PRIORITY),
        _ => None,
    }
}

/// Makes the child started by `cmd` switch itself to `SCHED_FIFO` at `priority` before it
/// execs. A refusal (not permitted) leaves it time-shared; [`granted`] tells which.
pub fn apply(cmd: &mut Command, priority: i32) {
    // SAFETY: the hook runs in the child between fork and exec, where only async-signal-safe
    // calls are allowed; sched_setscheduler is a plain system call, and the hook touches no
    // memory of the parent's but the copied `priority`.
    unsafe {
        cmd.pre_exec(move || {
            let param = libc::sched_param { sched_priority: priority };
            // A refusal is not an error of the child's start: it runs time-shared.
            let _ = libc::sched_setscheduler(0, libc::SCHED_FIFO, &param);
            Ok(())
        });
    }
}

/// Whether process `pid` runs under `SCHED_FIFO` now.
pub fn granted(pid: u32) -> bool {
    // SAFETY: sched_getscheduler only reads the scheduling policy of a process by id.
    let policy = unsafe { libc::sched_getscheduler(pid as libc::pid_t) };
    policy == libc::SCHED_FIFO
}

/// Whether this process could give `SCHED_FIFO` to a child: tried on a short-lived thread of
/// its own (the policy is per thread), so the caller's scheduling is left alone.
pub fn permitted() -> bool {
    std::thread::spawn(|| {
        let param = libc::sched_param { sched_priority: NMPC_PRIORITY };
        // SAFETY: changes only the calling thread's (this short-lived thread's) policy.
        unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0 }
    })
    .join()
    .unwrap_or(false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_safety_chain_is_ordered_base_watchdog_nmpc() {
        assert_eq!(priority_of("/usr/bin/safenav-base"), Some(BASE_PRIORITY));
        assert_eq!(priority_of("safenav-nmpc"), Some(NMPC_PRIORITY));
        assert_eq!(priority_of("safenav-ekf"), None);
    }

    #[test]
    fn a_child_gets_fifo_exactly_when_this_process_may_give_it() {
        let mut cmd = Command::new("sleep");
        cmd.arg("2");
        apply(&mut cmd, NMPC_PRIORITY);
        let mut child = cmd.spawn().expect("sleep starts");
        let got = granted(child.id());
        let _ = child.kill();
        let _ = child.wait();
        assert_eq!(got, permitted(), "pre_exec switch and the permission probe disagree");
    }
}
