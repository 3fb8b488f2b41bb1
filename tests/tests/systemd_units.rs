//! The shipped systemd units: `systemd-analyze verify` says nothing at all about them, and
//! each one's offline security exposure is at most 2.0.

use safenav_tests::harness::bin;
use std::path::PathBuf;
use std::process::Command;

fn units() -> (tempfile::TempDir, Vec<PathBuf>) {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../systemd");
    let bindir = bin("safenav").parent().unwrap().to_owned();
    let dir = tempfile::tempdir().unwrap();
    let mut out = Vec::new();
    for e in std::fs::read_dir(&src).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if name.ends_with(".service") || name.ends_with(".target") {
            let text = std::fs::read_to_string(&p).unwrap().replace("@BINDIR@", &bindir.to_string_lossy());
            let dst = dir.path().join(&name);
            std::fs::write(&dst, text).unwrap();
            out.push(dst);
        }
    }
    out.sort();
    assert_eq!(out.iter().filter(|p| p.extension().is_some_and(|e| e == "service")).count(), 7);
    (dir, out)
}

/// Whether `systemd-analyze` runs here. A machine without systemd (a container) lacks it:
/// those tests print SKIP naming the package and pass; `.ci/run` installs it, so CI runs them.
fn analyze_available(test: &str) -> bool {
    let ok = Command::new("systemd-analyze").arg("--version").output().is_ok_and(|o| o.status.success());
    if !ok {
        println!("SKIP {test}: systemd-analyze not found (Debian/Ubuntu package: systemd; .ci/run installs it)");
    }
    ok
}

#[test]
fn every_unit_verifies_without_a_word() {
    if !analyze_available("every_unit_verifies_without_a_word") {
        return;
    }
    let (_dir, units) = units();
    let out = Command::new("systemd-analyze").arg("verify").args(&units).output().expect("systemd-analyze runs");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success() && text.trim().is_empty(), "systemd-analyze verify:\n{text}");
}

#[test]
fn every_service_is_hardened_to_exposure_two_or_less() {
    if !analyze_available("every_service_is_hardened_to_exposure_two_or_less") {
        return;
    }
    let (_dir, units) = units();
    for u in units.iter().filter(|p| p.extension().is_some_and(|e| e == "service")) {
        let out = Command::new("systemd-analyze").args(["security", "--offline=yes"]).arg(u).output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        let line = text.lines().find(|l| l.contains("Overall exposure level")).unwrap_or_else(|| panic!("{text}"));
        let level: f64 = line.split(':').nth(1).and_then(|v| v.split_whitespace().next()).unwrap().parse().unwrap();
        assert!(level <= 2.0, "{}: exposure {level}", u.display());
        println!("{}: exposure {level}", u.file_name().unwrap().to_string_lossy());
    }
}

/// The units give the safety chain the SCHED_FIFO priorities the launchers give it
/// (`safenav_runtime::realtime`, defined once there), and no other unit asks for real time.
#[test]
fn the_units_schedule_the_safety_chain_as_the_launchers_do() {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../systemd");
    for e in std::fs::read_dir(&src).unwrap() {
        let p = e.unwrap().path();
        let Some(name) = p.file_name().and_then(|n| n.to_str()).and_then(|n| n.strip_suffix(".service")) else {
            continue;
        };
        let text = std::fs::read_to_string(&p).unwrap();
        let value = |key: &str| text.lines().find_map(|l| l.strip_prefix(key)).map(|v| v.trim().to_owned());
        match safenav_runtime::realtime::priority_of(name) {
            Some(prio) => {
                assert_eq!(value("CPUSchedulingPolicy=").as_deref(), Some("fifo"), "{name}");
                assert_eq!(value("CPUSchedulingPriority=").and_then(|v| v.parse().ok()), Some(prio), "{name}");
            }
            None => assert_eq!(value("CPUSchedulingPolicy="), None, "{name} asks for real time"),
        }
    }
}

/// A driver's device access names a device class, never a path: a `DeviceAllow=` path is
/// resolved when the unit starts, so a device that arrives later or re-enumerates would stay
/// denied (issue 19).
#[test]
fn drivers_allow_their_device_class_so_a_late_device_is_not_denied() {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../systemd");
    for (unit, class) in [("rplidar", "char-ttyUSB"), ("a121", "char-ttyUSB"), ("bno055", "char-ttyAMA")] {
        let text = std::fs::read_to_string(src.join(format!("safenav-{unit}.service"))).unwrap();
        let allows: Vec<&str> = text.lines().filter_map(|l| l.strip_prefix("DeviceAllow=")).collect();
        assert_eq!(allows, [format!("{class} rw")], "safenav-{unit}.service");
        assert!(text.lines().any(|l| l == "DevicePolicy=closed"), "safenav-{unit}.service");
    }
}
