//! Issue #8, bad config at the binaries: every service started with a broken config file
//! (wrong type, unknown key, impossible value, missing file), the simulator and
//! `safenav run --fast` with a broken or empty scenario. Each must exit with the config code
//! (78), say on stderr which file and which key, and start nothing: no iceoryx2 file of the
//! test's domain appears, no run folder is written.
//!
//! The parser's side (every config type fuzzed) is `config.rs`.

use safenav_runtime::exit;
use safenav_tests::broken::{
    documented, first_number_key, never_values, numeric_leaves, set_leaf, shipped, with_value,
};
use safenav_tests::harness::{TestDomain, bin, ipc_files, wait_until};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Long enough for a loaded CI machine; a config error takes milliseconds. A hang fails.
const WITHIN: Duration = Duration::from_secs(20);

/// The services that take `--config`, with the arguments each needs besides it.
const SERVICES: &[(&str, &[&str])] = &[
    ("rplidar", &["--device", "/nonexistent/safenav-rplidar"]),
    ("bno055", &["--device", "/nonexistent/safenav-bno055"]),
    ("a121", &["--device", "/nonexistent/safenav-a121"]),
    ("ekf", &[]),
    ("nmpc", &[]),
    ("watchdog", &[]),
    ("base", &[]),
];

/// One broken start: the binary exits 78 within [`WITHIN`], stderr names `file` and `key`,
/// and the domain holds no iceoryx2 file.
fn expect_refused(d: &TestDomain, binary: &str, args: &[&str], file: &Path, key: &str) {
    let (status, _, stderr) = d.run(&bin(binary), args, WITHIN);
    let what = format!("{binary} {args:?}");
    assert_eq!(status.code(), Some(exit::CONFIG), "{what}: exit {status:?}, stderr:\n{stderr}");
    assert!(stderr.contains(&file.display().to_string()), "{what}: stderr does not name the file:\n{stderr}");
    assert!(stderr.contains(key), "{what}: stderr does not name `{key}`:\n{stderr}");
    let left = ipc_files(d.name());
    assert!(left.is_empty(), "{what}: a refused start created iceoryx2 files: {left:?}");
}

fn fifo(d: &TestDomain, name: &str) -> PathBuf {
    let path = d.dir().join(name);
    let c = std::ffi::CString::new(path.to_str().unwrap()).unwrap();
    // SAFETY: mkfifo(3) on a path in the test's own directory.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0, "mkfifo {}", path.display());
    path
}

fn write(d: &TestDomain, name: &str, text: &str) -> PathBuf {
    let path = d.dir().join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn every_service_refuses_a_broken_config() {
    let d = TestDomain::new();
    for &(svc, extra) in SERVICES {
        let binary = format!("safenav-{svc}");
        let text = shipped(&format!("{svc}.toml"));
        let key = first_number_key(&text);
        let broken = [
            (write(&d, &format!("{svc}-type.toml"), &with_value(&text, &key, "\"oops\"")), key.clone()),
            (write(&d, &format!("{svc}-unknown.toml"), &format!("{text}\nbogus_key = 1\n")), "bogus_key".to_owned()),
            (d.dir().join(format!("{svc}-missing.toml")), "cannot read".to_owned()),
            // Issue 19: a FIFO blocked the start until a writer came, /dev/zero read until
            // memory ran out, a 100 MB file took 8.7 GB.
            (fifo(&d, &format!("{svc}-fifo.toml")), "not a regular file".to_owned()),
            (PathBuf::from("/dev/zero"), "not a regular file".to_owned()),
            (write(&d, &format!("{svc}-huge.toml"), &"# padding\n".repeat(120_000)), "limit".to_owned()),
        ];
        for (file, key) in broken {
            let mut args = vec!["--config", file.to_str().unwrap()];
            args.extend(extra);
            expect_refused(&d, &binary, &args, &file, &key);
        }
    }
}

/// Issue 19, at the binaries: every numeric key of every service's shipped file set to NaN
/// and to 1e300 (an integer to the largest i64), one at a time. Each start is refused with
/// exit 78, the file and the key named, nothing started (about 290 starts; the parser's
/// side, with every value of `never_values`, is `hostile_values.rs`).
#[test]
fn every_service_refuses_nan_and_absurd_numbers_in_every_key() {
    let d = TestDomain::new();
    let mut cases = 0;
    for &(svc, extra) in SERVICES {
        let name = format!("{svc}.toml");
        let root: toml::Value = toml::from_str(&shipped(&name)).unwrap();
        let binary = format!("safenav-{svc}");
        for leaf in numeric_leaves(&root) {
            for (shown, value) in never_values(leaf.integer) {
                if !matches!(shown, "nan" | "1e300" | "i64::MAX") || documented(&name, &leaf.name(), shown) {
                    continue;
                }
                let file = write(&d, &format!("{svc}-{}-{shown}.toml", leaf.name()), &set_leaf(&root, &leaf, value));
                let mut args = vec!["--config", file.to_str().unwrap()];
                args.extend(extra);
                expect_refused(&d, &binary, &args, &file, &leaf.name());
                cases += 1;
            }
        }
    }
    assert!(cases > 200, "only {cases} cases: the sweep lost its keys");
}

#[test]
fn nmpc_refuses_impossible_values() {
    let d = TestDomain::new();
    let text = shipped("nmpc.toml");
    for (key, value) in [("constraints.d_safe_m", "-0.1"), ("constraints.v_max_mps", "0.0")] {
        let file = write(&d, "nmpc.toml", &with_value(&text, key, value));
        expect_refused(&d, "safenav-nmpc", &["--config", file.to_str().unwrap()], &file, key);
    }
}

/// Broken scenarios: a wrong type, an empty one, and values that parsed but make no world
/// (issue 19: each of the last ones ran, aborted on allocation or reported −1e300).
fn broken_scenarios(d: &TestDomain) -> Vec<(PathBuf, String)> {
    let text = shipped("scenarios/straight.toml");
    let key = first_number_key(&text);
    let post = |center: &str, radius: &str| {
        format!("{text}\n[[obstacles]]\nshape = \"circle\"\ncenter = {center}\nradius_m = {radius}\n")
    };
    let person = |extra: &str| format!("{text}\n[[people]]\npath = [[2.0, 1.0], [2.0, -1.0]]\n{extra}\n");
    vec![
        (write(d, "BROKEN.toml", &with_value(&text, &key, "\"oops\"")), key),
        (write(d, "EMPTY.toml", ""), "goal.waypoints".to_owned()),
        (write(d, "LONG.toml", &with_value(&text, "duration_s", "1e9")), "duration_s".to_owned()),
        (write(d, "HUGE-POST.toml", &post("[2.0, 0.0]", "1e300")), "obstacles[0].radius_m".to_owned()),
        (write(d, "POST-OUTSIDE.toml", &post("[50.0, 0.0]", "0.2")), "obstacles[0].center".to_owned()),
        (write(d, "START-IN-POST.toml", &post("[0.1, 0.0]", "0.2")), "robot.start".to_owned()),
        (write(d, "NAN-APPEAR.toml", &person("appear_s = nan")), "people[0].appear_s".to_owned()),
        (write(d, "HUGE-ARENA.toml", &with_value(&text, "arena.max", "[1e12, 1.5]")), "arena.max[0]".to_owned()),
    ]
}

/// The same sweep over a scenario, at the simulator: every number of the paper's
/// experiment set to NaN and to 1e300, each refused naming the file and the key.
#[test]
fn the_simulator_refuses_nan_and_absurd_numbers_in_every_scenario_key() {
    let d = TestDomain::new();
    let links = d.dir().join("links");
    let name = "scenarios/experiment.toml";
    let root: toml::Value = toml::from_str(&shipped(name)).unwrap();
    let mut cases = 0;
    for leaf in numeric_leaves(&root) {
        for (shown, value) in never_values(leaf.integer) {
            if !matches!(shown, "nan" | "1e300") || documented(name, &leaf.name(), shown) {
                continue;
            }
            let file = write(&d, &format!("experiment-{}-{shown}.toml", leaf.name()), &set_leaf(&root, &leaf, value));
            let args = ["--scenario", file.to_str().unwrap(), "--links", links.to_str().unwrap()];
            expect_refused(&d, "safenav-sim", &args, &file, &leaf.name());
            assert!(!links.exists(), "the simulator made its device links despite {}", leaf.name());
            cases += 1;
        }
    }
    assert!(cases > 30, "only {cases} cases: the sweep lost its keys");
}

#[test]
fn the_simulator_refuses_a_broken_scenario() {
    let d = TestDomain::new();
    let links = d.dir().join("links");
    for (file, key) in broken_scenarios(&d) {
        let args = ["--scenario", file.to_str().unwrap(), "--links", links.to_str().unwrap()];
        expect_refused(&d, "safenav-sim", &args, &file, &key);
        assert!(!links.exists(), "the simulator made its device links despite the bad scenario");
    }
}

#[test]
fn a_fast_run_refuses_a_broken_scenario() {
    let d = TestDomain::new();
    let out = d.dir().join("run");
    for (file, key) in broken_scenarios(&d) {
        let args = ["run", "--fast", "--scenario", file.to_str().unwrap(), "--out", out.to_str().unwrap()];
        expect_refused(&d, "safenav", &args, &file, &key);
        assert!(!out.exists(), "a run folder was written for a bad scenario");
    }
}

/// `--timeout inf` (or NaN, 0, negative) would run and record for ever: refused as usage
/// (exit 2) with the reason, before any run folder exists.
#[test]
fn a_run_refuses_a_timeout_that_never_ends() {
    let d = TestDomain::new();
    let out = d.dir().join("run");
    for t in ["inf", "NaN", "0", "-5", "1e300"] {
        let arg = format!("--timeout={t}");
        let args = ["run", "--fast", "--scenario", "straight", &arg, "--out", out.to_str().unwrap()];
        let (status, _, stderr) = d.run(&bin("safenav"), &args, Duration::from_secs(30));
        assert_eq!(status.code(), Some(2), "--timeout {t}: {stderr}");
        assert!(stderr.contains("--timeout") && stderr.contains("86400"), "--timeout {t}: {stderr}");
        assert!(!out.exists(), "a run folder was written for --timeout {t}");
    }
}

#[test]
fn an_output_folder_that_cannot_be_made_is_named_with_exit_73() {
    let d = TestDomain::new();
    let file = d.dir().join("a-file");
    std::fs::write(&file, "not a folder").unwrap();
    let out = file.join("run");
    let runs: [&[&str]; 3] = [
        &["run", "--fast", "--scenario", "straight", "--timeout", "5"],
        &["faults", "--fault", "kill:ekf", "--headless"],
        &["consistency", "--runs", "2", "--headless"],
    ];
    for args in runs {
        let mut args = args.to_vec();
        args.extend(["--out", out.to_str().unwrap()]);
        let (status, _, stderr) = d.run(&bin("safenav"), &args, Duration::from_secs(60));
        assert_eq!(status.code(), Some(exit::CANTCREAT), "{args:?}: {stderr}");
        assert!(stderr.contains(out.to_str().unwrap()), "{args:?} does not name the path: {stderr}");
    }
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "not a folder");
}

/// The check above can fail: the same service with its shipped config starts, and its
/// iceoryx2 files appear under the domain's prefix.
#[test]
fn a_good_config_does_create_iceoryx2_files() {
    let d = TestDomain::new();
    let file = write(&d, "ekf.toml", &shipped("ekf.toml"));
    let mut c = d.spawn(&bin("safenav-ekf"), &["--config", file.to_str().unwrap()]);
    let appeared = wait_until(WITHIN, || !ipc_files(d.name()).is_empty());
    let running = c.is_running();
    c.kill();
    assert!(appeared && running, "ekf with its shipped config did not start; stderr:\n{}", c.stderr());
}

/// `safenav coverage` on the shipped driver configurations names the two uncovered wedges
/// and warns of the one ahead; a broken driver configuration is refused like a service's.
#[test]
fn coverage_reads_the_shipped_driver_configs_and_refuses_a_broken_one() {
    let d = TestDomain::new();
    let rplidar = write(&d, "rplidar.toml", &shipped("rplidar.toml"));
    let a121 = write(&d, "a121.toml", &shipped("a121.toml"));
    let args = ["coverage", "--json", "--rplidar", rplidar.to_str().unwrap(), "--a121", a121.to_str().unwrap()];
    let (status, stdout, stderr) = d.run(&bin("safenav"), &args, WITHIN);
    assert_eq!(status.code(), Some(exit::OK), "stderr:\n{stderr}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    assert_eq!(v["uncovered_deg"], serde_json::json!([[0.0, 12.5], [77.5, 90.0]]), "{v}");
    assert!(v["warning"].as_str().is_some_and(|w| w.contains("0.0–12.5°")), "{v}");
    let text = shipped("a121.toml");
    let key = first_number_key(&text);
    let broken = write(&d, "a121-broken.toml", &with_value(&text, &key, "\"oops\""));
    expect_refused(&d, "safenav", &["coverage", "--a121", broken.to_str().unwrap()], &broken, &key);
}

/// `safenav nmpc solve` prints its answer either way and exits 1 when the trajectory may
/// not be applied (issue 19: "failed" exited 0).
#[test]
fn nmpc_solve_says_no_usable_trajectory_by_its_exit_code() {
    let d = TestDomain::new();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let good = root.join("data/nmpc-small.json");
    let mut instance: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&good).unwrap()).unwrap();
    let (status, out, _) =
        d.run(&bin("safenav"), &["nmpc", "solve", "--instance", good.to_str().unwrap(), "--json"], WITHIN);
    assert_eq!(status.code(), Some(0), "{out}");
    // A post 0.1 m ahead of the start, inside d_safe, with hard constraints.
    instance["obstacles"] = serde_json::json!([{"c": [0.6, 0.05], "v": [0.0, 0.0], "r": 0.2}]);
    let bad = write(&d, "inside.json", &instance.to_string());
    let (status, out, err) =
        d.run(&bin("safenav"), &["nmpc", "solve", "--instance", bad.to_str().unwrap(), "--json"], WITHIN);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(!matches!(v["status"].as_str(), Some("solved" | "acceptable")), "{v}");
    assert_eq!(status.code(), Some(1), "{out}\n{err}");
    assert!(err.contains("no usable trajectory") && err.contains("inside.json"), "{err}");
}
