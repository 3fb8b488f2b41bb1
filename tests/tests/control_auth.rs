//! Issue 18, attacks on the control path with real processes: a foreign publisher — a
//! stand-in without the stack's keys, posing by name as the NMPC or the watchdog — sends
//! plausible commands, fake "run" verdicts and garbage, while the stack's own NMPC and
//! watchdog (holding the keys) run, stop or hang. The robot never moves on a foreign
//! message, no stop is lifted by one, garbage from a foreigner stops nothing, and the
//! stack's own control keeps working. Figures are printed (`--nocapture`).

use ipc_types::{AppliedMotion, GateReason, Health, Producer, SafetyMode, StopReason, now_ns};
use safenav_tests::stack::{Observer, Stack, is_moving, mode_of, until_stopped_for};
use std::collections::HashSet;
use std::sync::Mutex;
use std::time::Duration;

static SERIAL: Mutex<()> = Mutex::new(());
const UP: Duration = Duration::from_secs(20);
/// The foreign commands' speed: plausible, and unlike the stand-in NMPC's 0.15 m/s.
const ROGUE_V: &str = "0.1";

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// Applied motion on a command the genuine NMPC did not send (by its stamp).
fn moved_on_foreign(o: &Observer, genuine: &HashSet<u64>) -> Vec<AppliedMotion> {
    o.applied_log.iter().filter(|a| is_moving(a) && !genuine.contains(&a.command_stamp_ns)).copied().collect()
}

fn latest_health(o: &Observer, p: Producer) -> Option<Health> {
    o.health_log.iter().rev().find(|h| h.service == p.code()).copied()
}

#[test]
fn foreign_commands_never_drive_the_robot_even_while_the_nmpc_hangs() {
    let _s = serial();
    let stack = Stack::start();
    let mut o = stack.observer();
    let nmpc = stack.nmpc(&[]);
    assert!(o.until_moving(UP), "the genuine NMPC does not drive\n{}", stack.logs());
    let rogue = stack.rogue("nmpc", "command", "500", &["--v", ROGUE_V]);
    // Both publish; then the genuine one hangs and the foreigner goes on alone.
    o.until(Duration::from_secs(2), |_| false);
    let fault = now_ns();
    nmpc.signal(libc::SIGSTOP);
    assert!(until_stopped_for(&mut o, UP, StopReason::CommandDeadline, fault).is_some(), "{}", stack.logs());
    o.until(Duration::from_secs(2), |_| false);
    nmpc.signal(libc::SIGCONT);
    assert!(o.until_moving(UP), "the genuine NMPC does not drive again\n{}", stack.logs());
    o.until(Duration::from_millis(500), |_| false);
    drop(rogue);
    o.poll();
    let genuine: HashSet<u64> = o.command_log.iter().filter(|c| c.v_mps == 0.15).map(|c| c.header.stamp_ns).collect();
    let foreign = o.command_log.iter().filter(|c| c.v_mps == 0.1).count();
    let base_foreign = latest_health(&o, Producer::Base).map_or(0, |h| h.foreign_in);
    let wd_foreign = latest_health(&o, Producer::Watchdog).map_or(0, |h| h.foreign_in);
    println!(
        "{foreign} foreign commands seen by the observer; base ignored {base_foreign}, watchdog {wd_foreign}; {} moving applied",
        o.applied_log.iter().filter(|a| is_moving(a)).count()
    );
    // Observers drop samples under load: the services' own counts are the measure.
    assert!(
        base_foreign >= 1000 && wd_foreign >= 1000,
        "too few foreign commands sent: base {base_foreign}, watchdog {wd_foreign}"
    );
    let moved = moved_on_foreign(&o, &genuine);
    assert!(moved.is_empty(), "{} applied on foreign commands, first {:?}", moved.len(), moved.first());
    assert!(o.applied_log.iter().all(|a| !is_moving(a) || a.v_mps == 0.15), "moved at another speed than the NMPC's");
    // The watchdog did not count them as the NMPC's: the stop lasted while the NMPC hung.
    let verdicts_run_while_hung = o
        .safety_log
        .iter()
        .filter(|s| s.header.stamp_ns > fault + 200_000_000 && s.header.stamp_ns < fault + 1_500_000_000)
        .filter(|s| mode_of(s).0 == Some(SafetyMode::Run))
        .count();
    assert_eq!(verdicts_run_while_hung, 0, "the watchdog said run while only the foreigner published");
}

#[test]
fn fake_run_verdicts_never_lift_a_stop() {
    let _s = serial();
    let stack = Stack::start();
    let mut o = stack.observer();
    let _nmpc = stack.nmpc(&[]);
    assert!(o.until_moving(UP), "{}", stack.logs());
    let fault = now_ns();
    stack.imu.signal(libc::SIGSTOP);
    assert!(until_stopped_for(&mut o, UP, StopReason::SensorStale, fault).is_some(), "{}", stack.logs());
    let rogue = stack.rogue("watchdog", "safety", "500", &[]);
    let during = now_ns();
    o.until(Duration::from_secs(3), |_| false);
    o.poll();
    let moved: Vec<_> = o.applied_log.iter().filter(|a| a.header.stamp_ns > during && is_moving(a)).copied().collect();
    let base_foreign = latest_health(&o, Producer::Base).map_or(0, |h| h.foreign_in);
    let fake_seen = o
        .safety_log
        .iter()
        .filter(|s| s.header.stamp_ns > during && s.header.producer == Producer::Watchdog.code())
        .count();
    println!(
        "base ignored {base_foreign} foreign verdicts ({fake_seen} verdicts seen by the observer); {} moving applied",
        moved.len()
    );
    assert!(base_foreign >= 1000, "too few fake verdicts sent: {base_foreign}");
    assert!(moved.is_empty(), "moved on a fake run verdict: {:?}", moved.first());
    assert!(
        o.applied_log.iter().filter(|a| a.header.stamp_ns > during).all(|a| a.gate != GateReason::Applied.code()),
        "the base applied a command under a fake verdict"
    );
    drop(rogue);
    stack.imu.signal(libc::SIGCONT);
    assert!(o.until_moving(UP), "no resume once the IMU is back\n{}", stack.logs());
}

/// "One bad command a second keeps the robot stopped forever": from a foreigner it is
/// ignored, the robot keeps driving.
#[test]
fn garbage_from_a_foreign_publisher_stops_nothing() {
    let _s = serial();
    let stack = Stack::start();
    let mut o = stack.observer();
    let nmpc = stack.nmpc(&[]);
    assert!(o.until_moving(UP), "{}", stack.logs());
    let nan = stack.rogue("nmpc", "command", "5", &["--corrupt", "nan"]);
    let future = stack.rogue("nmpc", "command", "5", &["--corrupt", "future"]);
    let from = now_ns();
    o.until(Duration::from_secs(3), |_| false);
    let not_run: Vec<_> = o
        .safety_log
        .iter()
        .filter(|s| s.header.stamp_ns > from)
        .filter(|s| mode_of(s).0 != Some(SafetyMode::Run))
        .collect();
    let stops = not_run.len();
    let reasons: HashSet<String> = not_run.iter().map(|s| format!("{:?}", mode_of(s).1)).collect();
    let moving = o.applied_log.iter().filter(|a| a.header.stamp_ns > from && is_moving(a)).count();
    let zeros = o.applied_log.iter().filter(|a| a.header.stamp_ns > from && !is_moving(a)).count();
    // What garbage taken as the controller's causes: an invalid-command stop, a zero for an
    // invalid command. (A loaded machine may add stops of its own, for other reasons:
    // counted, not blamed on the foreigner.)
    let invalid_stops = not_run.iter().filter(|s| mode_of(s).1 == Some(StopReason::CommandInvalid)).count();
    let invalid_zeros = o
        .applied_log
        .iter()
        .filter(|a| a.header.stamp_ns > from && a.gate == GateReason::CommandInvalid.code())
        .count();
    println!(
        "3 s of foreign garbage: {stops} verdicts other than run ({reasons:?}), {invalid_stops} for an invalid command; \
         {moving} moving applied, {zeros} zeros, {invalid_zeros} for an invalid command"
    );
    assert_eq!(invalid_stops, 0, "foreign garbage stopped the robot\n{}", stack.logs());
    assert_eq!(invalid_zeros, 0, "the base stopped on foreign garbage");
    assert!(moving > 50, "{moving}");
    // `safenav topics` shows who ignored how many (after the window: the tool's load is not
    // the foreigner's).
    let (status, out, err) = stack.domain.run(
        &safenav_tests::harness::bin("safenav"),
        &["topics", "--window", "1.5", "--json"],
        Duration::from_secs(20),
    );
    assert!(status.success(), "{err}");
    let topics: serde_json::Value = serde_json::from_str(&out).unwrap();
    let ignored = &topics["foreign_ignored"];
    println!("safenav topics: foreign_ignored = {ignored}");
    assert!(ignored["Base"].as_u64().unwrap_or(0) > 0 && ignored["Watchdog"].as_u64().unwrap_or(0) > 0, "{topics}");
    // And who publishes on the command topic: the genuine one and both foreigners, each
    // by the pid of its process, though all three call themselves nmpc.
    let command = topics["topics"].as_array().unwrap().iter().find(|t| t["short"] == "command").expect("command");
    let by: Vec<&str> = command["published_by"].as_array().unwrap().iter().filter_map(|w| w.as_str()).collect();
    println!("command published by {by:?}");
    for p in [nmpc.pid(), nan.pid(), future.pid()] {
        assert!(by.iter().any(|w| w.ends_with(&format!("(pid {p})"))), "pid {p} not among {by:?}");
    }
}
