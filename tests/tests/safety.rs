//! The watchdog and the motion gate, with real processes, real signals and real shared
//! memory: every fault ends in zero motion within its budget, and motion comes back only
//! when the cause is gone and the controller has delivered fresh commands again.
//!
//! The NMPC, EKF and sensors are stand-ins (`standin`); the watchdog and base are the real
//! services. Figures are printed (run with `--nocapture`) and asserted with the budgets of
//! the safety requirements.

use ipc_types::{GateReason, SafetyMode, StopReason, now_ns};
use safenav_runtime::summary::Summary;
use safenav_tests::harness::Child;
use safenav_tests::stack::{Stack, is_moving, mode_of, stale_motion, stop_after, until_stopped_for};
use std::sync::Mutex;
use std::time::Duration;

/// One stack at a time: the timing budgets hold on two cores, not with two stacks racing.
static SERIAL: Mutex<()> = Mutex::new(());

const MS: u64 = 1_000_000;
const UP: Duration = Duration::from_secs(20);
/// Deadline + 5 ms: the budget from the last valid command to zero applied.
const STOP_BUDGET_NS: u64 = 105 * MS;

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn sigkill_of_the_nmpc_stops_within_the_deadline_50_times() {
    let _s = serial();
    let stack = Stack::start();
    let mut o = stack.observer();
    let mut latencies = Vec::new();
    let mut since_kill = Vec::new();
    for round in 0..50 {
        let mut nmpc = stack.nmpc(&[]);
        assert!(o.until_moving(UP), "round {round}: never moved\n{}", stack.logs());
        // Kill at a random point of the control cycle.
        std::thread::sleep(Duration::from_millis(37 * round as u64 % 97 + 120));
        let fault = now_ns();
        nmpc.signal(libc::SIGKILL);
        nmpc.wait_timeout(UP).expect("killed");
        assert!(o.until(UP, |o| o.applied_log.iter().any(|a| a.header.stamp_ns > fault && !is_moving(a))));
        std::thread::sleep(Duration::from_millis(20));
        o.poll();
        let (last_cmd, zero) = stop_after(&o, fault);
        let latency = zero - last_cmd;
        assert!(
            latency <= STOP_BUDGET_NS,
            "round {round}: zero {:.1} ms after the last command\n{}",
            latency as f64 / 1e6,
            stack.logs()
        );
        assert!(stale_motion(&o, 100 * MS).is_empty(), "round {round}: motion on a stale command");
        latencies.push(latency as f64 / 1e6);
        since_kill.push(zero.saturating_sub(fault) as f64 / 1e6);
        o.clear();
    }
    let s = Summary::of(&mut latencies).unwrap();
    let k = Summary::of(&mut since_kill).unwrap();
    println!(
        "SIGKILL nmpc x{}: last command → zero applied p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
        s.count, s.p50, s.p99, s.max
    );
    println!(
        "SIGKILL nmpc x{}: kill → zero applied p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        k.count, k.p50, k.p99, k.max
    );
}

#[test]
fn sigstop_of_the_nmpc_stops_and_sigcont_resumes_after_fresh_commands() {
    let _s = serial();
    let stack = Stack::start();
    let mut o = stack.observer();
    let nmpc = stack.nmpc(&[]);
    for round in 0..5 {
        assert!(o.until_moving(UP), "round {round}: not moving\n{}", stack.logs());
        std::thread::sleep(Duration::from_millis(150 + 23 * round));
        let fault = now_ns();
        nmpc.signal(libc::SIGSTOP);
        assert!(o.until(UP, |o| o.applied_log.iter().any(|a| a.header.stamp_ns > fault && !is_moving(a))));
        std::thread::sleep(Duration::from_millis(300));
        o.poll();
        let (last_cmd, zero) = stop_after(&o, fault);
        assert!(
            zero - last_cmd <= STOP_BUDGET_NS,
            "zero {:.1} ms after the last command",
            (zero - last_cmd) as f64 / 1e6
        );
        assert!(!o.applied_log.iter().any(|a| a.header.stamp_ns > zero && is_moving(a)), "moved while the NMPC hung");
        let (mode, reason) = mode_of(o.last_safety().unwrap());
        assert_eq!(mode, Some(SafetyMode::Stopped));
        assert_eq!(reason, Some(StopReason::CommandDeadline));

        let cont = now_ns();
        nmpc.signal(libc::SIGCONT);
        assert!(o.until_moving(UP), "did not resume after SIGCONT\n{}", stack.logs());
        // Counted by the commands' seq: the base names the command it first applied, and the
        // observer need not have seen every command in between (its buffer holds 4, and on a
        // loaded machine it can go unscheduled that long: CI beside two fast-mode batteries
        // counted 2).
        let first_motion = *o.applied_log.iter().find(|a| a.header.stamp_ns > cont && is_moving(a)).unwrap();
        let before = o.command_log.iter().filter(|c| c.header.stamp_ns <= cont).map(|c| c.header.seq).max().unwrap();
        let fresh = first_motion.command_seq.saturating_sub(before);
        assert!(fresh >= 3, "resumed after {fresh} fresh commands, needs 3");
        println!(
            "SIGSTOP round {round}: zero {:.1} ms after the last command; resumed after {fresh} fresh commands",
            (zero - last_cmd) as f64 / 1e6
        );
        o.clear();
    }
}

/// A pipe nobody reads, filled to the brim: every further write to it blocks (the reader is
/// kept, so writes block rather than fail).
fn stuck_pipe() -> (std::io::PipeReader, std::io::PipeWriter) {
    use std::io::Write;
    use std::os::fd::AsRawFd;
    let (reader, mut writer) = std::io::pipe().unwrap();
    let fd = writer.as_raw_fd();
    // SAFETY: fcntl on a pipe end this function owns.
    let flags = unsafe { libc::fcntl(fd, libc::F_GETFL) };
    assert!(unsafe { libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) } == 0);
    let chunk = [b'#'; 4096];
    let mut filled = 0;
    loop {
        match writer.write(&chunk) {
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
            Err(e) => panic!("filling the pipe: {e}"),
        }
    }
    assert!(filled > 0 && unsafe { libc::fcntl(fd, libc::F_SETFL, flags) } == 0);
    (reader, writer)
}

#[test]
fn a_base_whose_log_output_is_stuck_still_drives_and_stops_in_time() {
    let _s = serial();
    // Its stderr a full pipe, as when the journal or a log's disk falls behind: a base that
    // wrote its own log lines would block in the first one (before it is ready) and, later,
    // in the one it writes as it stops the wheels.
    let (_reader, writer) = stuck_pipe();
    let stack = Stack::start_with_base_stderr(Some(writer.into()));
    let mut o = stack.observer();
    let nmpc = stack.nmpc(&[]);
    for round in 0..3 {
        assert!(o.until_moving(UP), "round {round}: the base never applied a command");
        std::thread::sleep(Duration::from_millis(150));
        let fault = now_ns();
        nmpc.signal(libc::SIGSTOP);
        assert!(o.until(UP, |o| o.applied_log.iter().any(|a| a.header.stamp_ns > fault && !is_moving(a))));
        nmpc.signal(libc::SIGCONT);
        let (last_cmd, zero) = stop_after(&o, fault);
        println!("round {round}: zero {:.1} ms after the last command", (zero - last_cmd) as f64 / 1e6);
        assert!(
            zero - last_cmd <= STOP_BUDGET_NS,
            "zero {:.1} ms after the last command",
            (zero - last_cmd) as f64 / 1e6
        );
        o.clear();
    }
}

#[test]
fn a_late_nmpc_stops_the_robot() {
    let _s = serial();
    let stack = Stack::start();
    let mut o = stack.observer();
    // On time for 10 commands, then a 150 ms period.
    let _nmpc = stack.nmpc(&["--slow-after", "10", "--slow-rate", "6.667"]);
    assert!(o.until_moving(UP), "{}", stack.logs());
    assert!(
        o.until(UP, |o| o.last_safety().is_some_and(|s| mode_of(s).1 == Some(StopReason::CommandDeadline))),
        "{}",
        stack.logs()
    );
    let stopped = now_ns();
    std::thread::sleep(Duration::from_millis(1500));
    o.poll();
    assert!(
        !o.applied_log.iter().any(|a| a.header.stamp_ns > stopped + 5 * MS && is_moving(a)),
        "moved with a late controller"
    );
    let counters = o.watchdog_counters().expect("watchdog health");
    assert!(counters[2] >= 5, "deadline misses counted: {counters:?}");
}

/// A controller a few ms late every period (105 ms, the scheduling delay of a loaded
/// machine) is not a missed deadline: the base zeroes the wheels at each command's
/// `valid_until` by itself and takes the late one at once, and the watchdog does not latch
/// a stop that would cost `resume_after` commands.
#[test]
fn a_controller_a_few_ms_late_is_jitter_not_a_stop() {
    let _s = serial();
    let stack = Stack::start();
    let mut o = stack.observer();
    let _nmpc = stack.nmpc(&["--slow-after", "10", "--slow-rate", "9.524"]);
    assert!(o.until_moving(UP), "{}", stack.logs());
    // Past the first 10 commands, 2 s of 105 ms gaps.
    o.until(Duration::from_millis(1200), |_| false);
    let from = now_ns();
    o.until(Duration::from_millis(2000), |_| false);
    let stops: Vec<_> =
        o.safety_log.iter().filter(|s| s.header.stamp_ns > from && mode_of(s).0 != Some(SafetyMode::Run)).collect();
    let gaps: Vec<u64> = o
        .command_log
        .windows(2)
        .filter(|w| w[0].header.stamp_ns > from)
        .map(|w| w[1].header.stamp_ns - w[0].header.stamp_ns)
        .collect();
    let late = gaps.iter().filter(|&&g| g > 100 * MS).count();
    println!(
        "{} gaps after {from}, {late} over 100 ms, max {:.1} ms",
        gaps.len(),
        gaps.iter().max().copied().unwrap_or(0) as f64 / 1e6
    );
    assert!(late >= 10, "the controller was not late: {gaps:?}");
    assert!(
        stops.is_empty(),
        "the watchdog stopped on jitter: {} verdicts, the first {:?}",
        stops.len(),
        stops.first().map(|s| mode_of(s))
    );
    assert!(stale_motion(&o, 105 * MS).is_empty(), "motion on an expired command");
}

/// A live but hung input process (SIGSTOP: no exit to detect): the watchdog must stop the
/// robot on the age of what it publishes within `budget_ns`, and let it move once it is
/// fresh again.
fn hung_input_stops(pick: fn(&Stack) -> &Child, reason: StopReason, budget_ns: u64, what: &str) {
    let stack = Stack::start();
    let mut o = stack.observer();
    let _nmpc = stack.nmpc(&[]);
    assert!(o.until_moving(UP), "{}", stack.logs());
    let fault = now_ns();
    pick(&stack).signal(libc::SIGSTOP);
    let zero = until_stopped_for(&mut o, UP, reason, fault)
        .unwrap_or_else(|| panic!("no stop for {reason} after {what} hung\n{}", stack.logs()));
    assert!(zero - fault <= budget_ns, "stopped {:.1} ms after {what} hung", (zero - fault) as f64 / 1e6);
    pick(&stack).signal(libc::SIGCONT);
    assert!(o.until_moving(UP), "no resume once {what} is fresh again");
}

/// The watchdog stops the robot over and over while the NMPC's commands keep coming (the
/// IMU hung and let go 15 times): whatever wakes the base, a stop verdict published before
/// it decides is obeyed. Checked from outside on the recorded topics.
#[test]
fn no_motion_is_applied_after_a_stop_verdict() {
    let _s = serial();
    let stack = Stack::start();
    let mut o = stack.observer();
    let _nmpc = stack.nmpc(&[]);
    let mut stops = 0;
    for round in 0..15 {
        assert!(o.until_moving(UP), "round {round}: not moving\n{}", stack.logs());
        // Polling all along: the observer's buffers hold 4 samples of each topic.
        o.until(Duration::from_millis(40 + 13 * round), |_| false);
        let fault = now_ns();
        stack.imu.signal(libc::SIGSTOP);
        let stopped = until_stopped_for(&mut o, UP, StopReason::SensorStale, fault);
        stack.imu.signal(libc::SIGCONT);
        stopped.unwrap_or_else(|| panic!("round {round}: no stop\n{}", stack.logs()));
        stops += 1;
    }
    assert!(o.until_moving(UP), "not moving at the end\n{}", stack.logs());
    o.poll();
    let window = safenav_base::VERDICT_READ_WINDOW_NS;
    let m = safenav_base::motion_after_stop(&o.applied_log, &o.safety_log, window);
    println!(
        "{stops} stops, {} moving applied checked: {} after a stop verdict, {} unchecked (verdicts the observer missed)",
        m.moving, m.after_stop, m.unchecked
    );
    assert!(m.moving > 100, "too little motion to check: {m:?}");
    assert_eq!(m.after_stop, 0, "moving after a stop verdict (worst {:?} ms after it)", m.max_lag_ms);
}

#[test]
fn a_stale_estimate_stops_the_robot() {
    let _s = serial();
    // Max age 250 ms from the last estimate (≤ 100 ms before the fault), plus the 20 ms tick.
    hung_input_stops(|s| &s.ekf, StopReason::EstimateStale, 300 * MS, "the EKF");
}

#[test]
fn a_silent_sensor_stops_the_robot() {
    let _s = serial();
    hung_input_stops(|s| &s.imu, StopReason::SensorStale, 150 * MS, "the IMU");
}

fn watchdog_fault(sig: i32) {
    let stack = Stack::start();
    let mut o = stack.observer();
    let _nmpc = stack.nmpc(&[]);
    assert!(o.until_moving(UP), "{}", stack.logs());
    std::thread::sleep(Duration::from_millis(100));
    o.poll();
    let fault = now_ns();
    stack.watchdog.signal(sig);
    assert!(o.until(UP, |o| {
        o.applied_log.iter().any(|a| a.header.stamp_ns > fault && a.gate == GateReason::WatchdogSilent.code())
    }));
    let last_verdict = o.safety_log.iter().map(|s| s.header.stamp_ns).filter(|&t| t <= fault).max().unwrap();
    let zero = *o.applied_log.iter().find(|a| a.header.stamp_ns > fault && !is_moving(a)).unwrap();
    assert_eq!(zero.gate, GateReason::WatchdogSilent.code());
    let after = zero.header.stamp_ns - last_verdict;
    // The base's timeout is 60 ms after the last verdict; 5 ms for waking up.
    assert!(after <= 65 * MS, "base stopped {:.1} ms after the last verdict", after as f64 / 1e6);
    std::thread::sleep(Duration::from_millis(300));
    o.poll();
    assert!(
        !o.applied_log.iter().any(|a| a.header.stamp_ns > zero.header.stamp_ns && is_moving(a)),
        "moved without a watchdog"
    );
    println!("watchdog signal {sig}: base zero {:.1} ms after the last verdict", after as f64 / 1e6);
}

#[test]
fn sigkill_of_the_watchdog_makes_the_base_stop_on_its_own() {
    let _s = serial();
    watchdog_fault(libc::SIGKILL);
}

#[test]
fn sigstop_of_the_watchdog_makes_the_base_stop_on_its_own() {
    let _s = serial();
    watchdog_fault(libc::SIGSTOP);
}

fn rogue_commands(args: &[&str], want: StopReason) {
    let stack = Stack::start();
    let mut o = stack.observer();
    let _nmpc = stack.nmpc(&[]);
    assert!(o.until_moving(UP), "{}", stack.logs());
    // A broken controller, holding the stack's key (a publisher without it is foreign and
    // ignored: tests/tests/control_auth.rs).
    let keys = stack.keys.to_str().unwrap().to_owned();
    let mut rogue_args = vec!["--keys", &keys, "publish", "--topic", "command", "--rate", "20"];
    rogue_args.extend_from_slice(args);
    let fault = now_ns();
    let _rogue = stack.domain.spawn(&safenav_tests::harness::bin("standin"), &rogue_args);
    let zero = until_stopped_for(&mut o, UP, want, fault)
        .unwrap_or_else(|| panic!("watchdog did not report {want} and the base did not stop\n{}", stack.logs()));
    std::thread::sleep(Duration::from_millis(500));
    o.poll();
    assert!(!o.applied_log.iter().any(|a| a.header.stamp_ns > zero && is_moving(a)), "moved while bad commands flowed");
    for a in &o.applied_log {
        assert!(a.v_mps.is_finite() && a.v_mps.abs() <= 0.15 && a.omega_radps.abs() <= 0.8, "applied {a:?}");
    }
    assert!(stack.watchdog.stderr().contains("STOP (CommandInvalid)"), "{}", stack.logs());
}

#[test]
fn nan_commands_are_rejected_and_stop_the_robot() {
    let _s = serial();
    rogue_commands(&["--corrupt", "nan"], StopReason::CommandInvalid);
}

#[test]
fn out_of_limit_commands_are_rejected_and_stop_the_robot() {
    let _s = serial();
    rogue_commands(&["--v", "0.5"], StopReason::CommandInvalid);
}

#[test]
fn a_broken_config_is_refused_with_the_key_named() {
    let d = safenav_tests::harness::TestDomain::new();
    let cfg = d.dir().join("watchdog.toml");
    std::fs::write(&cfg, "[command]\ndeadline_ms = 0\n").unwrap();
    let (status, _, err) =
        d.run(&safenav_tests::harness::bin("safenav-watchdog"), &["--config", cfg.to_str().unwrap()], UP);
    assert_eq!(status.code(), Some(78), "{err}");
    assert!(err.contains("command.deadline_ms"), "{err}");
    std::fs::write(&cfg, "v_max_mps = \"fast\"\n").unwrap();
    let (status, _, err) =
        d.run(&safenav_tests::harness::bin("safenav-base"), &["--config", cfg.to_str().unwrap()], UP);
    assert_eq!(status.code(), Some(78), "{err}");
    assert!(err.contains("v_max_mps") && err.contains(":1:"), "{err}");
}
