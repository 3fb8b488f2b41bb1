//! The config parser under fuzzing and the bad-config cases of issue #8, for every service's
//! config type and the scenario: whatever the text, `parse` never panics, and either yields
//! a configuration that passes `validate()` or an error whose text names the file (and, for
//! a parse or value error, the key). Depth: `SAFENAV_FUZZ_CASES` (see `safenav-fuzzkit`).
//!
//! The binaries' side (exit code 78, nothing started) is `bad_config.rs`.

use proptest::prelude::*;
use safenav_fuzzkit::{config, mutated};
use safenav_runtime::config::{Config, ConfigError, load, parse};
use safenav_tests::broken::{first_number_key, shipped, with_value};
use std::path::Path;

/// Cases per property in CI (debug build, a few seconds each).
const CI: u32 = 300;

/// The name every fuzzed text claims to come from.
const FILE: &str = "/etc/safenav/FUZZED-config.toml";

/// The contract: a valid configuration, or an error naming the file and the key.
fn check<T: Config + std::fmt::Debug>(text: &str) -> Result<(), TestCaseError> {
    match parse::<T>(text, Path::new(FILE)) {
        Ok(c) => prop_assert!(c.validate().is_ok(), "parse returned an invalid config: {c:?}"),
        Err(e) => {
            let msg = e.to_string();
            prop_assert!(msg.starts_with(FILE), "the error does not name the file: {msg}");
            match &e {
                ConfigError::Parse { key, .. } | ConfigError::Invalid { key, .. } => {
                    prop_assert!(!key.is_empty() && msg.contains(&format!("key `{key}`")), "no key in: {msg}");
                }
                ConfigError::Read { .. } => prop_assert!(false, "parse cannot fail to read: {msg}"),
            }
        }
    }
    Ok(())
}

/// Values of every TOML type and the numbers validation must catch.
const ODD_VALUES: &[&str] = &[
    "-1",
    "0",
    "0.0",
    "-0.0",
    "1e400",
    "-1e400",
    "nan",
    "inf",
    "-inf",
    "18446744073709551616",
    "-9223372036854775809",
    "\"x\"",
    "\"\"",
    "true",
    "[]",
    "[1, 2]",
    "[[1.0, 2.0]]",
    "{}",
    "{ a = 1 }",
    "1979-05-27T07:32:00Z",
    "0x10",
    "1_000",
    "'''multi\nline'''",
    "[1, \"mixed\"]",
    "1.5",
    "1000000",
    "-1000000",
    "3",
    "\"standard\"",
    "\"circle\"",
];

/// A line-level damage to a TOML text: a value replaced, a line dropped or repeated (a
/// duplicate key), an unknown key added.
#[derive(Debug, Clone)]
enum LineEdit {
    Value { line: usize, value: usize },
    Drop { line: usize },
    Repeat { line: usize },
    Unknown { line: usize },
}

fn line_edits() -> impl Strategy<Value = Vec<LineEdit>> {
    let e = prop_oneof![
        4 => (any::<usize>(), 0..ODD_VALUES.len()).prop_map(|(line, value)| LineEdit::Value { line, value }),
        1 => any::<usize>().prop_map(|line| LineEdit::Drop { line }),
        1 => any::<usize>().prop_map(|line| LineEdit::Repeat { line }),
        1 => any::<usize>().prop_map(|line| LineEdit::Unknown { line }),
    ];
    proptest::collection::vec(e, 1..4)
}

fn apply_lines(text: &str, edits: &[LineEdit]) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    for e in edits {
        let n = lines.len().max(1);
        match *e {
            LineEdit::Value { line, value } => {
                // Among the `key = value` lines.
                let keyed: Vec<usize> = (0..lines.len())
                    .filter(|&i| !lines[i].trim_start().starts_with('#') && lines[i].contains('='))
                    .collect();
                if let Some(&i) = keyed.get(line % keyed.len().max(1)) {
                    let key = lines[i].split('=').next().unwrap_or_default().to_owned();
                    lines[i] = format!("{key}= {}", ODD_VALUES[value]);
                }
            }
            LineEdit::Drop { line } if !lines.is_empty() => {
                lines.remove(line % n);
            }
            LineEdit::Repeat { line } if !lines.is_empty() => {
                let l = lines[line % n].clone();
                lines.insert(line % n, l);
            }
            LineEdit::Unknown { line } => lines.insert(line % (lines.len() + 1), "no_such_key = 1".into()),
            _ => {}
        }
    }
    lines.join("\n")
}

/// Text that looks a little like TOML, or anything at all.
fn toml_ish() -> impl Strategy<Value = String> {
    prop_oneof![
        "([a-z_]{1,12} = [-0-9.e]{1,8}\n|\\[[a-z_.]{1,10}\\]\n|\\[\\[[a-z]{1,8}\\]\\]\n|[a-z_]{1,8} = \"[a-z]{0,6}\"\n|[\\[\\]{}=,\"'.# \n]){0,24}",
        any::<String>(),
    ]
}

macro_rules! fuzz_config {
    ($module:ident, $ty:ty, $file:expr) => {
        mod $module {
            use super::*;

            #[test]
            fn the_shipped_file_is_valid() {
                let text = shipped($file);
                if let Err(e) = parse::<$ty>(&text, Path::new($file)) {
                    panic!("{e}");
                }
            }

            proptest! {
                #![proptest_config(config(CI))]

                #[test]
                fn random_text(text in toml_ish()) {
                    check::<$ty>(&text)?;
                }

                #[test]
                fn damaged_shipped_bytes(bytes in mutated(Just(shipped($file).into_bytes()))) {
                    check::<$ty>(&String::from_utf8_lossy(&bytes))?;
                }

                #[test]
                fn shipped_with_odd_values(text in Just(shipped($file)), edits in line_edits()) {
                    check::<$ty>(&apply_lines(&text, &edits))?;
                }
            }

            /// The cases for this type: wrong type, unknown key, missing file.
            #[test]
            fn bad_files_name_file_and_key() {
                let text = shipped($file);
                let key = first_number_key(&text);
                let e = parse::<$ty>(&with_value(&text, &key, "\"oops\""), Path::new(FILE)).unwrap_err().to_string();
                assert!(e.starts_with(&format!("{FILE}:")) && e.contains(&format!("key `{key}`")), "wrong type: {e}");
                let e = parse::<$ty>(&format!("bogus_key = 1\n{text}"), Path::new(FILE)).unwrap_err().to_string();
                assert!(e.starts_with(&format!("{FILE}:1:")) && e.contains("bogus_key"), "unknown key: {e}");
                let missing = Path::new("/nonexistent/safenav/missing.toml");
                let e = load::<$ty>(Some(missing)).unwrap_err().to_string();
                assert!(e.starts_with("/nonexistent/safenav/missing.toml: cannot read"), "missing file: {e}");
            }
        }
    };
}

fuzz_config!(a121, safenav_a121::config::A121Config, "a121.toml");
fuzz_config!(base, safenav_base::BaseConfig, "base.toml");
fuzz_config!(bno055, safenav_bno055::Bno055Config, "bno055.toml");
fuzz_config!(ekf, safenav_ekf::config::EkfConfig, "ekf.toml");
fuzz_config!(nmpc, safenav_nmpc::NmpcConfig, "nmpc.toml");
fuzz_config!(rplidar, safenav_rplidar::scan::RplidarConfig, "rplidar.toml");
fuzz_config!(watchdog, safenav_watchdog::WatchdogConfig, "watchdog.toml");
fuzz_config!(scenario_experiment, safenav_sim::scenario::Scenario, "scenarios/experiment.toml");
fuzz_config!(scenario_straight, safenav_sim::scenario::Scenario, "scenarios/straight.toml");

fn nmpc_error(key: &str, value: &str) -> String {
    let text = with_value(&shipped("nmpc.toml"), key, value);
    parse::<safenav_nmpc::NmpcConfig>(&text, Path::new(FILE)).unwrap_err().to_string()
}

#[test]
fn negative_d_safe_names_file_and_key() {
    assert_eq!(
        nmpc_error("constraints.d_safe_m", "-0.1"),
        format!("{FILE}: key `constraints.d_safe_m`: must be in [0, 5], got -0.1")
    );
}

#[test]
fn zero_v_max_names_file_and_key() {
    assert_eq!(
        nmpc_error("constraints.v_max_mps", "0.0"),
        format!("{FILE}: key `constraints.v_max_mps`: must be in (0, 1] (the platform's envelope), got 0")
    );
}

#[test]
fn an_empty_scenario_names_file_and_key() {
    let want = format!("{FILE}: key `goal.waypoints`: needs at least one point: the last one is the goal");
    for text in ["", "# nothing here\n", &with_value(&shipped("scenarios/straight.toml"), "goal.waypoints", "[]")] {
        let e = parse::<safenav_sim::scenario::Scenario>(text, Path::new(FILE)).unwrap_err().to_string();
        assert_eq!(e, want, "{text:?}");
    }
}
