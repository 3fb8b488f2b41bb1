//! SIGINT / SIGTERM end every long-running command of the tool (issue 19: the first signal
//! was ignored by `run --fast`, `consistency`, `nmpc solve` and `replay`, which installed a
//! handler and never looked at it). Batch commands keep the default disposition and end at
//! once; `run --fast` stops its loop and writes what it ran, marked interrupted.

use safenav_tests::harness::{TestDomain, bin};
use std::time::{Duration, Instant};

/// A debug build writing a short run's plots and recording takes a few seconds; a command
/// that ignored the signal would run for minutes.
const WITHIN: Duration = Duration::from_secs(20);

fn ends_on(sig: i32, args: &[&str]) -> (std::process::ExitStatus, Duration) {
    let d = TestDomain::new();
    let mut c = d.spawn(&bin("safenav"), args);
    std::thread::sleep(Duration::from_millis(1500));
    let sent = Instant::now();
    c.signal(sig);
    let status = c.wait_timeout(WITHIN).unwrap_or_else(|| {
        c.kill();
        panic!("safenav {args:?} still running {WITHIN:?} after signal {sig}; stderr:\n{}", c.stderr())
    });
    (status, sent.elapsed())
}

#[test]
fn consistency_ends_on_the_first_sigterm() {
    let out = tempfile::tempdir().unwrap();
    let o = out.path().join("c");
    let (status, took) = ends_on(libc::SIGTERM, &["consistency", "--runs", "50", "--out", o.to_str().unwrap()]);
    println!("consistency: {status:?} {took:?} after SIGTERM");
    assert!(took < Duration::from_secs(2), "{took:?}");
}

#[test]
fn a_fast_run_ends_on_the_first_sigint_and_writes_what_it_ran() {
    let out = tempfile::tempdir().unwrap();
    let o = out.path().join("r");
    let args =
        ["run", "--fast", "--headless", "--scenario", "experiment", "--timeout", "3000", "--out", o.to_str().unwrap()];
    let (status, took) = ends_on(libc::SIGINT, &args);
    println!("run --fast: {status:?} {took:?} after SIGINT");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(o.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["interrupted"], true, "{report}");
    assert!(report["duration_s"].as_f64().unwrap() < 60.0, "ran on: {}", report["duration_s"]);
}

/// Every driver streaming from its emulator ends on SIGTERM within 2 s, and its last lines
/// say it stopped by signal, not that the link failed: the signal interrupts a blocking read
/// (EINTR), which used to be logged as a link failure and counted in health (issue 19).
#[test]
fn a_streaming_driver_stops_on_sigterm_without_a_link_failure() {
    for (device, driver, streaming) in [
        ("rplidar", "safenav-rplidar", "RPLiDAR connected"),
        ("bno055", "safenav-bno055", "NDOF mode"),
        ("a121", "safenav-a121", "A121 streaming"),
    ] {
        let mut r = safenav_tests::rig::Rig::start(device, driver, &[], None);
        assert!(r.driver.wait_stderr(WITHIN, |e| e.contains(streaming)), "{driver} never streamed:\n{}", r.logs());
        // Mid-stream, where the driver spends its time in a read.
        std::thread::sleep(Duration::from_millis(700));
        let sent = Instant::now();
        r.driver.signal(libc::SIGTERM);
        let status = r.driver.wait_timeout(Duration::from_secs(2));
        let took = sent.elapsed();
        let log = r.driver.stderr();
        assert!(status.is_some(), "{driver} still running 2 s after SIGTERM:\n{log}");
        let after: String = log.lines().skip_while(|l| !l.contains(streaming)).collect::<Vec<_>>().join("\n");
        assert!(!after.contains("reconnecting"), "{driver} logged a link failure at shutdown ({took:?}):\n{after}");
        assert!(after.contains("stopped by signal"), "{driver}:\n{log}");
    }
}
