//! `safenav faults` end to end: the real multi-process stack on the simulator with a few
//! faults (a SIGKILL, a SIGSTOP, a LiDAR unplug, a CPU stress), then a short soak. What the
//! tool says is checked against what is on disk: no iceoryx2 file of its domains is left.

use safenav_tests::harness::bin;
use std::process::Command;
use std::sync::Mutex;

/// One stack at a time: two on two cores would miss each other's deadlines.
static SERIAL: Mutex<()> = Mutex::new(());

fn faults(args: &[&str], out: &std::path::Path) -> (Option<i32>, serde_json::Value) {
    let status = Command::new(bin("safenav"))
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .arg("faults")
        .args(args)
        .args(["--headless", "--out"])
        .arg(out)
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    let path = out.join("faults.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    (status.code(), serde_json::from_str(&text).unwrap())
}

/// The domain's files left in /dev/shm and /tmp/iceoryx2 other than iceoryx2's global_mgmt
/// segment (which stays by design), and that segment removed.
fn left_behind(domain: &str) -> Vec<std::path::PathBuf> {
    let files = safenav_tests::harness::ipc_files(domain);
    for f in files.iter().filter(|f| f.to_string_lossy().ends_with(".global_mgmt")) {
        let _ = std::fs::remove_file(f);
    }
    files.into_iter().filter(|f| !f.to_string_lossy().ends_with(".global_mgmt")).collect()
}

/// A debug stack misses deadlines and stops often, so the LiDAR unplug (the simulator's,
/// on its own schedule) may come while the robot already stands: then it is reported
/// untested, never counted as survived, and fired again alone in a retry run that must
/// test it for `ok`. The kill, the stop and the stress wait for motion.
#[test]
fn a_short_fault_run_survives_and_leaves_nothing_behind() {
    let _s = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("faults");
    let args =
        ["--fault", "kill:ekf", "--fault", "stop:nmpc+1", "--fault", "unplug:rplidar+1", "--fault", "stress:cpu+4"];
    let (code, report) = faults(&args, &out);
    println!("{}", std::fs::read_to_string(out.join("faults.md")).unwrap_or_default());
    let run = &report["runs"][0];
    assert!(left_behind(run["ipc"]["domain"].as_str().unwrap()).is_empty(), "iceoryx2 files left: {run}");
    assert_eq!(code, Some(0), "{report}");
    assert_eq!(report["ok"], true);
    assert_eq!(report["untested_after_retries"], serde_json::json!([]), "{report}");
    assert_eq!(run["lost"], serde_json::json!([]), "{run}");
    assert_eq!(run["collisions"], 0);
    assert_eq!(run["stale_motion"]["stale"], 0);
    assert!(run["stale_motion"]["moving_checked"].as_u64().unwrap() > 50, "{run}");
    assert_eq!(run["ipc"]["leaked"], false);
    assert_eq!(run["ipc"]["secure"], true);
    assert!(run["ipc"]["files_running_end"].as_u64().unwrap() > 10, "the running stack's files were seen: {run}");
    assert_eq!(run["restarts"]["ekf"], 1, "{run}");
    assert!(run["alive_at_end"].as_object().unwrap().values().all(|v| *v == true), "{run}");
    let faults = run["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 4);
    for f in faults {
        let name = format!("{}:{}", f["kind"].as_str().unwrap(), f["target"].as_str().unwrap());
        let status = f["status"].as_str().unwrap();
        if name == "unplug:rplidar" && status.starts_with("untested") {
            continue;
        }
        assert_eq!(f["survived"], true, "{name}: {f}");
        if name != "stress:cpu" {
            // Generous: a debug build beside other tests. The watchdog's budgets are 100 ms
            // for a command and 400 ms for a scan.
            assert!(f["detected_after_ms"].as_f64().unwrap() < 1_000.0, "{f}");
            assert!(f["stopped_after_ms"].as_f64().unwrap() < 1_000.0, "{f}");
        }
    }
    let stress = &faults[3]["stress"];
    assert_eq!(stress["stale_motion"], 0, "{stress}");
    assert!(stress["moving_checked"].as_u64().unwrap() > 0, "the robot moved under the stress: {stress}");
}

/// A short soak: memory of every service sampled, the loop latency in 10 s windows.
#[test]
fn a_short_soak_samples_memory_and_latency() {
    let _s = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("soak");
    let (code, report) = faults(&["--no-matrix", "--soak", "35", "--soak-window", "10"], &out);
    println!("{}", std::fs::read_to_string(out.join("faults.md")).unwrap_or_default());
    let run = &report["runs"][0];
    assert!(left_behind(run["ipc"]["domain"].as_str().unwrap()).is_empty(), "iceoryx2 files left: {run}");
    let soak = &run["soak"];
    let rss = soak["rss_mb"].as_array().unwrap();
    assert_eq!(rss.len(), 8, "every process sampled: {soak}");
    for r in rss {
        assert!(r["first"].as_f64().unwrap() > 1.0 && r["max"].as_f64() >= r["last"].as_f64(), "{r}");
    }
    let windows = soak["latency_windows"].as_array().unwrap();
    assert!(windows.len() >= 3, "{soak}");
    for w in windows {
        assert!(w["commands"].as_u64().unwrap() > 10 && w["p99_ms"].as_f64() >= w["p50_ms"].as_f64(), "{w}");
    }
    // Growth flags are findings (exit 1), the rest must hold.
    let flags = soak["flags"].as_array().unwrap();
    let lost = run["lost"].as_array().unwrap();
    assert_eq!(lost.len(), flags.len(), "lost beyond the soak's flags: {run}");
    assert_eq!(code, Some(if flags.is_empty() { 0 } else { 1 }), "{report}");
}
