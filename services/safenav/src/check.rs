//! `safenav check`: a suite of scenarios in fast mode, each judged by its own `[expect]`
//! section (issue 21). One table over all of them (scenario, expectation, wanted, got,
//! verdict) on stdout, check.json and check.md in the out folder.
//!
//! Exit 0: every scenario passed every expectation and was safe; 1: any did not (a
//! scenario without expectations does not pass: it states nothing a run could hold to);
//! 2: bad arguments; 73: the out folder cannot be made; 78: a scenario file is broken
//! (named, before anything runs).

use crate::expect::Verdict;
use safenav_runtime::exit;
use safenav_sim::scenario::Scenario;
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct CheckArgs {
    /// Scenario files, or folders whose *.toml are scenarios (default: config/scenarios).
    pub paths: Vec<PathBuf>,
    /// Scenarios at once (default: the machine's cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Folder for check.json and check.md (default: runs/check-UNIXTIME).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// No progress line.
    #[arg(long)]
    pub headless: bool,
    /// Print check.json to stdout at the end instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// One scenario's result.
#[derive(Debug, Clone, Serialize)]
pub struct Checked {
    pub scenario: String,
    pub file: PathBuf,
    pub expectations: Vec<Verdict>,
    /// What made the run unsafe (collision), whatever its expectations say.
    pub unsafe_findings: Vec<String>,
    pub pass: bool,
}

/// The scenario files `paths` name: files as given, folders' *.toml sorted by name.
fn files(paths: &[PathBuf]) -> Result<Vec<PathBuf>, String> {
    let default = [PathBuf::from("config/scenarios")];
    let paths = if paths.is_empty() { &default[..] } else { paths };
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|e| format!("{}: {e}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "toml"))
                .collect();
            if found.is_empty() {
                return Err(format!("{}: no *.toml scenario in this folder", p.display()));
            }
            found.sort();
            out.extend(found);
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

/// Runs `sc` in fast mode for its duration and judges it.
pub fn check_one(sc: &Scenario, file: &Path) -> Result<Checked, String> {
    let cfg = crate::fast::Configs::for_scenario(sc).map_err(|e| format!("{}: {e}", file.display()))?;
    let (rec, outcome) = crate::fast::simulate(sc, cfg, sc.duration_s, |_, _| {});
    let report = crate::run::build_report(sc, &rec, &outcome, &Default::default(), &[]);
    let expectations = crate::expect::check(&sc.expect, &report);
    let unsafe_findings = crate::checks::safety_findings(&report, false);
    let pass = !expectations.is_empty() && expectations.iter().all(|v| v.pass) && unsafe_findings.is_empty();
    Ok(Checked { scenario: sc.name.clone(), file: file.to_owned(), expectations, unsafe_findings, pass })
}

fn markdown(results: &[Checked]) -> String {
    let passed = results.iter().filter(|r| r.pass).count();
    let mut md = format!(
        "# safenav check: {passed} of {} scenarios pass\n\n| scenario | expectation | wanted | got | |\n| --- | --- | --- | --- | --- |\n",
        results.len()
    );
    for r in results {
        if r.expectations.is_empty() {
            md += &format!("| {} | – | an [expect] section | none | **FAIL** |\n", r.scenario);
        }
        for v in &r.expectations {
            let verdict = if v.pass { "pass" } else { "**FAIL**" };
            md += &format!("| {} | {} | {} | {} | {verdict} |\n", r.scenario, v.key, v.want, v.got);
        }
        for f in &r.unsafe_findings {
            md += &format!("| {} | safe | no finding | {f} | **FAIL** |\n", r.scenario);
        }
    }
    md
}

pub fn run(args: &CheckArgs) -> Result<i32, Box<dyn std::error::Error>> {
    let files = match files(&args.paths) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("safenav: {e}");
            return Ok(exit::USAGE);
        }
    };
    // Every file parsed and validated before anything runs: a broken one is named at once.
    let mut scenarios = Vec::new();
    for f in &files {
        match safenav_runtime::config::load::<Scenario>(Some(f)) {
            Ok(sc) => scenarios.push(sc),
            Err(e) => {
                eprintln!("safenav: {e}");
                return Ok(exit::CONFIG);
            }
        }
    }
    let jobs = crate::pool::jobs(args.jobs);
    let out = crate::output::folder(args.out.as_deref(), "check");
    crate::output::create_dir(&out)?;
    let progress = (!args.headless).then_some(crate::pool::Progress { label: "check", unit: "scenarios" });
    let results = crate::pool::run_indexed(scenarios.len(), jobs, progress, "a scenario's run panicked", |i| {
        check_one(&scenarios[i], &files[i])
    })?;
    let passed = results.iter().filter(|r| r.pass).count();
    let report = serde_json::json!({
        "passed": passed,
        "failed": results.len() - passed,
        "scenarios": results,
    });
    crate::output::write(&out.join("check.json"), serde_json::to_string_pretty(&report)?)?;
    let md = markdown(&results);
    crate::output::write(&out.join("check.md"), &md)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{md}");
        println!("\n{}", out.display());
    }
    Ok(if passed == results.len() { exit::OK } else { exit::FAILURE })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folders_give_their_scenarios_in_name_order_and_an_empty_one_is_refused() {
        let dir = std::env::temp_dir().join(format!("safenav-check-files-{}", std::process::id()));
        let empty = dir.join("empty");
        std::fs::create_dir_all(&empty).unwrap();
        for n in ["b.toml", "a.toml", "notes.md"] {
            std::fs::write(dir.join(n), "").unwrap();
        }
        let found = files(std::slice::from_ref(&dir)).unwrap();
        let names: Vec<_> = found.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
        let refused = files(&[empty]).unwrap_err();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(names, ["a.toml", "b.toml"]);
        assert!(refused.contains("no *.toml"), "{refused}");
    }

    #[test]
    fn a_scenario_without_expectations_does_not_pass() {
        let r = Checked {
            scenario: "bare".into(),
            file: "bare.toml".into(),
            expectations: Vec::new(),
            unsafe_findings: Vec::new(),
            pass: false,
        };
        assert!(markdown(&[r]).contains("| bare | – | an [expect] section | none | **FAIL** |"));
    }
}
