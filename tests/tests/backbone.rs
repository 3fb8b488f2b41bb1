//! The backbone between real processes: every message type crosses a process boundary
//! through iceoryx2 shared memory, late joiners get the latest sample, a SIGKILLed
//! publisher is cleaned up and its restart reconnects, invalid messages are rejected with a
//! clear log line, and separate domains never see each other.

use safenav_tests::harness::{TestDomain, bin, json_lines, wait_until};
use std::time::Duration;

const T: Duration = Duration::from_secs(20);

fn seqs(lines: &[serde_json::Value]) -> Vec<u64> {
    lines.iter().map(|v| v["header"]["seq"].as_u64().expect("seq")).collect()
}

#[test]
fn every_message_type_crosses_processes() {
    let d = TestDomain::new();
    let standin = bin("standin");
    let safenav = bin("safenav");
    let publishers: Vec<_> = ipc_types::topics::ALL
        .iter()
        .map(|t| d.spawn(&standin, &["publish", "--topic", t.short, "--rate", "50"]))
        .collect();
    let echoes: Vec<_> = ipc_types::topics::ALL
        .iter()
        .map(|t| (t, d.spawn(&safenav, &["echo", t.short, "--count", "3", "--json", "--timeout", "15"])))
        .collect();
    for (t, mut echo) in echoes {
        let status = echo.wait_timeout(T).expect("echo finished");
        assert!(status.success(), "echo {} failed: {}", t.short, echo.stderr());
        let lines = json_lines(&echo.stdout());
        // The health topic also carries the stand-ins' own health: keep the synthetic ones.
        assert_eq!(lines.len(), 3, "{}: {}", t.short, echo.stdout());
        for v in &lines {
            assert_eq!(v["header"]["producer"], "Test", "{}", t.short);
            assert!(v["header"]["stamp_ns"].as_u64().unwrap() > 0);
        }
        if t.short != "health" {
            let s = seqs(&lines);
            assert!(s.windows(2).all(|w| w[1] > w[0]), "{}: {s:?}", t.short);
        }
    }
    drop(publishers);
}

#[test]
fn late_joiner_receives_the_latest_sample() {
    let d = TestDomain::new();
    let _p = d.spawn(&bin("standin"), &["publish", "--topic", "state", "--rate", "100", "--count", "5"]);
    // Wait until all five are out (the publisher stays alive and keeps its history).
    std::thread::sleep(Duration::from_millis(600));
    let (status, out, err) = d.run(&bin("safenav"), &["echo", "state", "--count", "1", "--json", "--timeout", "5"], T);
    assert!(status.success(), "{err}");
    assert_eq!(seqs(&json_lines(&out)), vec![5], "the late joiner gets the newest sample only");
}

#[test]
fn sigkilled_publisher_is_cleaned_up_and_a_restart_reconnects() {
    let d = TestDomain::new();
    let standin = bin("standin");
    let echo = d.spawn(&bin("safenav"), &["echo", "imu", "--json", "--timeout", "30"]);
    let mut first = d.spawn(&standin, &["publish", "--topic", "imu", "--rate", "100"]);
    assert!(echo.wait_stdout(T, |o| json_lines(o).len() >= 10), "no data before the kill");
    first.signal(libc::SIGKILL);
    first.wait_timeout(T).expect("killed");
    let before_restart = json_lines(&echo.stdout()).len();

    let _second = d.spawn(&standin, &["publish", "--topic", "imu", "--rate", "100"]);
    // The restarted publisher starts again at seq 1 and reaches the old subscriber.
    assert!(
        echo.wait_stdout(T, |o| {
            let s = seqs(&json_lines(o));
            s.len() > before_restart + 5 && s[before_restart..].contains(&1)
        }),
        "the restarted publisher did not reach the running subscriber:\n{}",
        echo.stderr()
    );
    // The dead instance's node was reclaimed: only live publishers remain.
    let (status, out, err) = d.run(&bin("safenav"), &["topics", "--json", "--window", "0.2"], T);
    assert!(status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect(&out);
    assert_eq!(v["nodes"]["dead"].as_array().unwrap().len(), 0, "{out}");
    let imu = v["topics"].as_array().unwrap().iter().find(|t| t["short"] == "imu").expect("imu topic");
    assert_eq!(imu["publishers"], 1, "{out}");
}

#[test]
fn nan_values_are_rejected_with_a_log_line_naming_the_field() {
    let d = TestDomain::new();
    let _p = d.spawn(&bin("standin"), &["publish", "--topic", "imu", "--rate", "100", "--corrupt", "nan"]);
    let (status, out, err) = d.run(&bin("safenav"), &["echo", "imu", "--count", "1", "--json", "--timeout", "1.5"], T);
    assert_eq!(status.code(), Some(1), "nothing valid may be delivered: {out}");
    assert!(out.trim().is_empty(), "{out}");
    assert!(err.contains("rejected imu message: `gyro_radps` is not finite"), "{err}");
}

#[test]
fn sequence_going_backwards_is_rejected() {
    let d = TestDomain::new();
    let _p = d.spawn(&bin("standin"), &["publish", "--topic", "command", "--rate", "100", "--corrupt", "backwards"]);
    let (status, out, err) =
        d.run(&bin("safenav"), &["echo", "command", "--count", "2", "--json", "--timeout", "1.5"], T);
    assert_eq!(status.code(), Some(1), "only the first of a falling sequence is valid");
    assert_eq!(json_lines(&out).len(), 1, "{out}");
    assert!(err.contains("rejected command message: sequence went from"), "{err}");
}

#[test]
fn future_stamps_fail_the_age_check() {
    // Stamp checks need a clock, so they are the consumer's call: here through the header API
    // that the watchdog and EKF use, on a message a rogue publisher sent.
    let d = TestDomain::new();
    let _p = d.spawn(&bin("standin"), &["publish", "--topic", "state", "--rate", "100", "--corrupt", "future"]);
    let (status, out, err) = d.run(&bin("safenav"), &["echo", "state", "--count", "1", "--json", "--timeout", "5"], T);
    assert!(status.success(), "{err}");
    let v = &json_lines(&out)[0];
    let h = ipc_types::Header {
        seq: 1,
        stamp_ns: v["header"]["stamp_ns"].as_u64().unwrap(),
        source_stamp_ns: v["header"]["source_stamp_ns"].as_u64().unwrap(),
        trigger_stamp_ns: 0,
        producer: ipc_types::Producer::Test.code(),
        auth_tag: 0,
    };
    let r = h.check_age(ipc_types::now_ns(), 200_000_000, 1_000_000);
    assert!(matches!(r, Err(ipc_types::ValidationError::FromFuture { .. })), "{r:?}");
}

#[test]
fn separate_domains_do_not_interfere() {
    let a = TestDomain::new();
    let b = TestDomain::new();
    let _pa = a.spawn(&bin("standin"), &["publish", "--topic", "radar", "--rate", "100"]);
    let (sa, out_a, _) = a.run(&bin("safenav"), &["echo", "radar", "--count", "3", "--json", "--timeout", "10"], T);
    let (sb, out_b, _) = b.run(&bin("safenav"), &["echo", "radar", "--count", "1", "--json", "--timeout", "1"], T);
    assert!(sa.success());
    assert_eq!(json_lines(&out_a).len(), 3);
    assert_eq!(sb.code(), Some(1), "domain b must see nothing of domain a: {out_b}");
}

#[test]
fn latency_reports_real_figures_from_a_process_chain() {
    let d = TestDomain::new();
    let standin = bin("standin");
    let _chain = [
        d.spawn(&standin, &["relay", "--from", "imu", "--to", "state"]),
        d.spawn(&standin, &["relay", "--from", "state", "--to", "command"]),
        d.spawn(&standin, &["relay", "--from", "command", "--to", "applied"]),
        d.spawn(&standin, &["publish", "--topic", "imu", "--rate", "100"]),
    ];
    // Let the chain connect before measuring.
    let probe = d.spawn(&bin("safenav"), &["echo", "applied", "--count", "1", "--json", "--timeout", "15"]);
    assert!(probe.wait_stdout(T, |o| !o.trim().is_empty()), "chain did not come up");
    let (status, out, err) = d.run(&bin("safenav"), &["latency", "--duration", "2", "--json"], T);
    assert!(status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect(&out);
    for topic in ["imu", "state", "command", "applied"] {
        let n = v["topics"][topic]["count"].as_u64().unwrap_or(0);
        assert!(n >= 50, "{topic}: {n} messages in 2 s at 100 Hz\n{out}");
    }
    let e2e = &v["end_to_end_us"]["source_to_command"];
    let p50 = e2e["p50"].as_f64().expect("end-to-end p50");
    // Three hops on one machine: more than nothing, far less than a control period.
    assert!(p50 > 0.0 && p50 < 100_000.0, "{e2e}");
    let hop = v["topics"]["command"]["hop_us"]["count"].as_u64().unwrap();
    assert!(hop >= 50, "{out}");
    assert!(v["end_to_end_us"]["source_to_applied"]["p50"].as_f64().unwrap() >= p50);
}

#[test]
fn sigterm_ends_a_service_cleanly_and_leaves_no_ports() {
    let d = TestDomain::new();
    let mut p = d.spawn(&bin("standin"), &["publish", "--topic", "imu", "--rate", "100"]);
    assert!(p.wait_stderr(T, |e| e.contains("ready")), "{}", p.stderr());
    p.signal(libc::SIGTERM);
    let status = p.wait_timeout(T).expect("exits on SIGTERM");
    assert_eq!(status.code(), Some(0), "{}", p.stderr());
    assert!(p.stderr().contains("stopped by signal"), "{}", p.stderr());
    // Everything but iceoryx2's per-prefix management segment is gone.
    let left: Vec<_> = safenav_tests::harness::ipc_files(d.name())
        .into_iter()
        .filter(|f| !f.to_string_lossy().ends_with("global_mgmt"))
        .collect();
    assert!(wait_until(Duration::from_secs(2), || left.is_empty()), "{left:?}");
}

/// Every driver with no device at all: bounded reconnect attempts (its reconnect period
/// apart), a few log lines, not one per attempt, and SIGTERM honoured promptly. The a121
/// driver spun at about 10^5 reconnects a second after SIGTERM and never stopped: its loop
/// only stopped on a session that had ticked, and opening a missing port never does.
#[test]
fn a_driver_without_its_device_retries_calmly_and_stops_on_sigterm() {
    for driver in ["safenav-rplidar", "safenav-bno055", "safenav-a121"] {
        let d = TestDomain::new();
        let mut p = d.spawn(&bin(driver), &["--device", "/nonexistent/safenav-device"]);
        std::thread::sleep(Duration::from_secs(2));
        let t = std::time::Instant::now();
        p.signal(libc::SIGTERM);
        // A loaded CI machine may take a while to schedule it; a spinning loop never ends.
        let status = p.wait_timeout(Duration::from_secs(5));
        let took = t.elapsed();
        let stderr = p.stderr();
        assert!(status.is_some(), "{driver} ignored SIGTERM for 5 s; stderr ends:\n{}", tail(&stderr));
        assert_eq!(status.unwrap().code(), Some(0), "{driver}: {}", tail(&stderr));
        assert!(took < Duration::from_secs(2), "{driver} took {took:?} to stop");
        let attempts = stderr.lines().filter(|l| l.contains("reconnecting")).count();
        assert!((1..=6).contains(&attempts), "{driver}: {attempts} reconnect lines in 2 s:\n{}", tail(&stderr));
    }
}

fn tail(s: &str) -> String {
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(8)..].join("\n")
}

/// A service writes its log lines from a worker thread (never blocking the one that logs):
/// its last lines still reach its log when it exits, and under systemd (`JOURNAL_STREAM`)
/// every line starts with the syslog priority journald reads from it.
#[test]
fn service_logs_reach_the_log_at_exit_with_their_journal_priority() {
    let d = TestDomain::new();
    let mut base = d.spawn_env(&bin("safenav-base"), &[], &[("JOURNAL_STREAM", "8:1234")]);
    assert!(base.wait_stderr(T, |e| e.contains("zero applied")), "{}", base.stderr());
    base.signal(libc::SIGTERM);
    let status = base.wait_timeout(T).expect("the base exits on SIGTERM");
    assert!(status.success(), "{status:?}");
    let log = base.stderr();
    let lines: Vec<&str> = log.lines().collect();
    assert!(lines.iter().all(|l| l.starts_with('<') && l[1..].starts_with(|c: char| c.is_ascii_digit())), "{log}");
    assert!(lines.iter().any(|l| l.starts_with("<6>") && l.contains("base running")), "{log}");
    assert!(lines.last().is_some_and(|l| l.contains("stopped by signal")), "the last line is lost: {log}");
    // No watchdog here: the base's gate says so, as a warning.
    assert!(lines.iter().any(|l| l.starts_with("<4>") && l.contains("zero applied")), "{log}");
    assert!(lines.iter().all(|l| !l.contains(" WARN ") || l.starts_with("<4>")), "{log}");
}
