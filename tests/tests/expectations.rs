//! A scenario's `[expect]` section at the binary (issue 21): `safenav run --fast` judges
//! every expectation after the run, writes each with its figure into report.json and
//! report.md, and exits 0 only if all pass; 1 naming the ones that failed.

use safenav_tests::broken::{shipped, with_value};
use safenav_tests::harness::{TestDomain, bin};
use std::time::Duration;

/// A debug build drives the straight scenario (about 30 simulated seconds) in a few.
const WITHIN: Duration = Duration::from_secs(180);

fn run(d: &TestDomain, name: &str, text: &str) -> (Option<i32>, String, serde_json::Value, String) {
    let file = d.dir().join(format!("{name}.toml"));
    std::fs::write(&file, text).unwrap();
    let out = d.dir().join(name);
    let args = ["run", "--fast", "--headless", "--scenario", file.to_str().unwrap(), "--out", out.to_str().unwrap()];
    let (status, _, stderr) = d.run(&bin("safenav"), &args, WITHIN);
    let report = std::fs::read_to_string(out.join("report.json")).unwrap_or_else(|e| panic!("{e}: {stderr}"));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    (status.code(), stderr, serde_json::from_str(&report).unwrap(), md)
}

#[test]
fn a_run_passes_only_when_every_expectation_holds() {
    let d = TestDomain::new();
    let text = shipped("scenarios/straight.toml");
    let (code, stderr, report, md) = run(&d, "kept", &text);
    assert_eq!(code, Some(0), "{stderr}");
    let verdicts = report["expectations"].as_array().expect("expectations");
    assert!(verdicts.len() >= 4 && verdicts.iter().all(|v| v["pass"] == true), "{verdicts:?}");
    assert!(md.contains("## Expectations: all pass"), "{md}");

    // The same run held to what it cannot achieve: an estimate within 0.1 mm of the truth,
    // and the goal 4 m away within 1 s.
    let strict = with_value(&text, "expect.max_position_error_m", "0.0001") + "max_time_s = 1.0\n";
    let (code, stderr, report, md) = run(&d, "strict", &strict);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(stderr.contains("2 of 5 expectations failed") && stderr.contains("max_position_error_m"), "{stderr}");
    let failed: Vec<&str> = report["expectations"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|v| v["pass"] == false)
        .filter_map(|v| v["key"].as_str())
        .collect();
    assert_eq!(failed, ["max_time_s", "max_position_error_m"], "{report}");
    assert!(md.contains("2 of 5 fail") && md.contains("| max_position_error_m | ≤ 0.0001 m |"), "{md}");
}

#[test]
fn an_expectation_that_names_no_halt_reason_is_refused() {
    let d = TestDomain::new();
    let text =
        shipped("scenarios/straight.toml").replace("reach_goal = true", "reach_goal = false\nhalt_reason = \"tired\"");
    let file = d.dir().join("tired.toml");
    std::fs::write(&file, text).unwrap();
    let out = d.dir().join("o");
    let args = ["run", "--fast", "--scenario", file.to_str().unwrap(), "--out", out.to_str().unwrap()];
    let (status, _, stderr) = d.run(&bin("safenav"), &args, WITHIN);
    assert_eq!(status.code(), Some(safenav_runtime::exit::CONFIG), "{stderr}");
    assert!(stderr.contains("expect.halt_reason") && stderr.contains("\"goal occupied\""), "{stderr}");
}

/// `safenav check` over a folder: one scenario that holds, one held to what it cannot do,
/// then a broken file, which is named before anything runs.
#[test]
fn check_runs_a_suite_and_passes_only_if_every_scenario_does() {
    let d = TestDomain::new();
    let suite = d.dir().join("suite");
    std::fs::create_dir(&suite).unwrap();
    let text = shipped("scenarios/straight.toml");
    std::fs::write(suite.join("a-straight.toml"), &text).unwrap();
    let strict = with_value(&text, "name", "\"too-strict\"") + "max_time_s = 1.0\n";
    std::fs::write(suite.join("b-strict.toml"), strict).unwrap();
    let out = d.dir().join("check");
    let args = ["check", "--headless", "--json", "--out", out.to_str().unwrap(), suite.to_str().unwrap()];
    let (status, stdout, stderr) = d.run(&bin("safenav"), &args, WITHIN);
    assert_eq!(status.code(), Some(1), "{stderr}");
    let v: serde_json::Value = serde_json::from_str(&stdout).expect("check.json on stdout");
    assert_eq!((v["passed"].as_u64(), v["failed"].as_u64()), (Some(1), Some(1)), "{v}");
    assert_eq!(v["scenarios"][0]["scenario"], "straight");
    assert_eq!(v["scenarios"][1]["pass"], false);
    let md = std::fs::read_to_string(out.join("check.md")).unwrap();
    assert!(md.contains("1 of 2 scenarios pass") && md.contains("| too-strict | max_time_s |"), "{md}");

    std::fs::write(suite.join("c-broken.toml"), "duration_s = \"long\"\n").unwrap();
    let out2 = d.dir().join("check2");
    let args = ["check", "--headless", "--out", out2.to_str().unwrap(), suite.to_str().unwrap()];
    let (status, _, stderr) = d.run(&bin("safenav"), &args, WITHIN);
    assert_eq!(status.code(), Some(safenav_runtime::exit::CONFIG), "{stderr}");
    assert!(stderr.contains("c-broken.toml") && stderr.contains("duration_s"), "{stderr}");
    assert!(!out2.exists(), "a refused suite wrote its folder");
}

/// A fast run keeps its cores' logs (issue 21; issue 16: "in fast mode the reason for a
/// halt is nowhere"): goal-occupied ends halted, passes its expectations (the halt it
/// expects among them), and logs/nmpc.log says why, at its simulated time.
#[test]
fn a_fast_run_logs_why_it_halted() {
    let d = TestDomain::new();
    let (code, stderr, report, _) = run(&d, "goal-occupied", &shipped("scenarios/goal-occupied.toml"));
    assert_eq!(code, Some(0), "{stderr}");
    let halt = report["expectations"].as_array().unwrap().iter().find(|v| v["key"] == "halt_reason").cloned();
    assert_eq!(halt.map(|v| v["pass"].clone()), Some(serde_json::json!(true)), "{report}");
    let log = std::fs::read_to_string(d.dir().join("goal-occupied/logs/nmpc.log")).unwrap();
    let line = log.lines().find(|l| l.contains("goal occupied")).unwrap_or_else(|| panic!("no halt line:\n{log}"));
    assert!(line.contains("WARN") && line.contains("sim{t=") && line.contains("stop at ("), "{line}");
    assert!(!stderr.contains("goal occupied"), "the cores' lines belong in logs/, not on the terminal:\n{stderr}");
}
