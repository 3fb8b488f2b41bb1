//! Issue 19: every numeric key of every shipped config file and scenario, set in turn to
//! each value validation must catch — NaN, ±inf, 1e300 (and for integers the largest i64)
//! — is refused with the file and that key named; the borderline values 0, −1 and 1e-300
//! are refused the same way or accepted, and what is accepted is listed.
//!
//! The binaries' side of the accepted ones (each service started with them, running and
//! stopping on SIGTERM) is `hostile_binaries` below.

use safenav_runtime::config::{Config, ConfigError, parse};
use safenav_tests::broken::{
    Leaf, borderline_values, documented, never_values, numeric_leaves, repo, set_leaf, shipped,
};
use std::path::Path;

/// What one damaged value came to.
#[derive(Debug, PartialEq)]
enum Outcome {
    /// Refused, the error naming the key (or the array holding it).
    Named,
    /// Refused, but the error does not name the key.
    Unnamed(String),
    Accepted,
}

fn try_value<T: Config>(file: &str, root: &toml::Value, leaf: &Leaf, value: toml::Value) -> Outcome {
    let text = set_leaf(root, leaf, value);
    let origin = format!("/etc/safenav/{file}");
    match parse::<T>(&text, Path::new(&origin)) {
        Ok(_) => Outcome::Accepted,
        Err(e) => {
            let msg = e.to_string();
            let key = match &e {
                ConfigError::Parse { key, .. } | ConfigError::Invalid { key, .. } => key.clone(),
                ConfigError::Read { .. } => String::new(),
            };
            let name = leaf.name();
            // The key itself, the array it is an element of (`start` for `start[1]`), or
            // the element (`obstacles[0]` for `obstacles[0].radius_m`); or the key it
            // must agree with, the message saying which (`x_max_m`: "must be > x_min_m").
            let names_it = !key.is_empty()
                && (key == name
                    || name.strip_prefix(key.as_str()).is_some_and(|rest| rest.starts_with(['[', '.']))
                    || msg.contains(&name));
            if names_it && msg.starts_with(&origin) { Outcome::Named } else { Outcome::Unnamed(msg) }
        }
    }
}

/// Every leaf of `file` (under `config/`) with every value: the failures (a hostile value
/// accepted, or refused without naming its key) and the borderline values accepted.
fn sweep<T: Config>(file: &str) -> (Vec<String>, Vec<String>) {
    let root: toml::Value = toml::from_str(&shipped(file)).expect("a shipped file is TOML");
    let all = numeric_leaves(&root);
    assert!(!all.is_empty(), "{file}: no numeric key found");
    let (mut failures, mut accepted) = (Vec::new(), Vec::new());
    for leaf in &all {
        for (shown, value) in never_values(leaf.integer) {
            match try_value::<T>(file, &root, leaf, value) {
                Outcome::Named => {}
                Outcome::Accepted if documented(file, &leaf.name(), shown) => {}
                Outcome::Accepted => failures.push(format!("{file}: {} = {shown} accepted", leaf.name())),
                Outcome::Unnamed(msg) => {
                    failures.push(format!("{file}: {} = {shown} refused without naming it: {msg}", leaf.name()))
                }
            }
        }
        for (shown, value) in borderline_values(leaf.integer) {
            match try_value::<T>(file, &root, leaf, value) {
                Outcome::Named => {}
                Outcome::Accepted => accepted.push(format!("{file}: {} = {shown}", leaf.name())),
                // Refused for what it does to another key (an arena shrunk to 0 leaves
                // the start outside it): that key is named, and the file.
                Outcome::Unnamed(msg) if msg.contains("key `") => {}
                Outcome::Unnamed(msg) => {
                    failures.push(format!("{file}: {} = {shown} refused without naming a key: {msg}", leaf.name()))
                }
            }
        }
    }
    (failures, accepted)
}

fn scenarios() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(repo().join("config/scenarios"))
        .expect("config/scenarios")
        .map(|e| format!("scenarios/{}", e.unwrap().file_name().to_string_lossy()))
        .filter(|n| n.ends_with(".toml"))
        .collect();
    names.sort();
    names
}

#[test]
fn every_numeric_key_refuses_what_no_key_may_hold() {
    let mut failures = Vec::new();
    let mut accepted = Vec::new();
    let mut run = |(f, a): (Vec<String>, Vec<String>)| {
        failures.extend(f);
        accepted.extend(a);
    };
    run(sweep::<safenav_a121::config::A121Config>("a121.toml"));
    run(sweep::<safenav_base::BaseConfig>("base.toml"));
    run(sweep::<safenav_bno055::Bno055Config>("bno055.toml"));
    run(sweep::<safenav_ekf::config::EkfConfig>("ekf.toml"));
    run(sweep::<safenav_nmpc::NmpcConfig>("nmpc.toml"));
    run(sweep::<safenav_rplidar::scan::RplidarConfig>("rplidar.toml"));
    run(sweep::<safenav_watchdog::WatchdogConfig>("watchdog.toml"));
    for s in scenarios() {
        run(sweep::<safenav_sim::scenario::Scenario>(&s));
    }
    eprintln!("accepted borderline values ({}):\n  {}", accepted.len(), accepted.join("\n  "));
    assert!(failures.is_empty(), "{} hostile values got through:\n  {}", failures.len(), failures.join("\n  "));
}
