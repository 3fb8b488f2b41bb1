//! How fast a fault becomes zero motion, with the real watchdog and base (release builds)
//! and stand-ins for the rest:
//!
//! - **deadline passed → zero applied**: the NMPC hangs (SIGSTOP); the deadline is its last
//!   command's stamp + 100 ms. Goal: p99 ≤ 5 ms.
//! - **kill → zero applied**: the NMPC is SIGKILLed; the watchdog's pidfd sees the exit.
//!
//! Needs the release binaries: `cargo build --release --workspace --bins`, then
//! `cargo bench -p safenav-tests --bench stop_latency [-- --trials N]`.

use ipc_types::now_ns;
use safenav_runtime::summary::Summary;
use safenav_tests::stack::{Stack, is_moving, stop_after};
use std::time::Duration;

const MS: u64 = 1_000_000;
const UP: Duration = Duration::from_secs(20);

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let trials = args
        .iter()
        .position(|a| a == "--trials")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(100usize);
    let stack = Stack::start();
    let mut o = stack.observer();

    let mut past_deadline = Vec::new();
    let nmpc = stack.nmpc(&[]);
    for t in 0..trials {
        assert!(o.until_moving(UP), "not moving\n{}", stack.logs());
        std::thread::sleep(Duration::from_millis(120 + (t as u64 * 37) % 90));
        let fault = now_ns();
        nmpc.signal(libc::SIGSTOP);
        assert!(o.until(UP, |o| o.applied_log.iter().any(|a| a.header.stamp_ns > fault && !is_moving(a))));
        o.poll();
        let (last_cmd, zero) = stop_after(&o, fault);
        past_deadline.push((zero as f64 - (last_cmd + 100 * MS) as f64) / 1e6);
        nmpc.signal(libc::SIGCONT);
        o.clear();
    }
    drop(nmpc);

    let mut since_kill = Vec::new();
    for t in 0..trials / 2 {
        let mut nmpc = stack.nmpc(&[]);
        assert!(o.until_moving(UP), "not moving\n{}", stack.logs());
        std::thread::sleep(Duration::from_millis(120 + (t as u64 * 37) % 90));
        let fault = now_ns();
        nmpc.signal(libc::SIGKILL);
        let _ = nmpc.wait_timeout(UP);
        assert!(o.until(UP, |o| o.applied_log.iter().any(|a| a.header.stamp_ns > fault && !is_moving(a))));
        let (_, zero) = stop_after(&o, fault);
        since_kill.push(zero.saturating_sub(fault) as f64 / 1e6);
        o.clear();
    }

    println!("stop latency over {trials} hangs and {} kills of the NMPC (ms)", trials / 2);
    row("deadline passed → zero applied (SIGSTOP)", &mut past_deadline);
    row("kill → zero applied (SIGKILL)", &mut since_kill);
    let s = Summary::of(&mut past_deadline).unwrap();
    println!("goal p99 ≤ 5 ms past the deadline: {}", if s.p99 <= 5.0 { "met" } else { "NOT met" });
}

fn row(name: &str, v: &mut Vec<f64>) {
    let s = Summary::of(v).unwrap();
    println!("{name:<44} p50 {:>7.2}  p99 {:>7.2}  max {:>7.2}  (n = {})", s.p50, s.p99, s.max, s.count);
}
