//! A scenario's `[expect]` section against a run's report: one verdict per expectation,
//! with what was wanted and what the run gave (pure: the report in, verdicts out).

use safenav_sim::scenario::ExpectSection;
use serde::Serialize;
use serde_json::Value;

/// One expectation checked.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    /// The `[expect]` key.
    pub key: &'static str,
    pub want: String,
    pub got: String,
    pub pass: bool,
}

fn verdict(
    key: &'static str,
    want: String,
    got: Option<f64>,
    show: fn(f64) -> String,
    ok: impl Fn(f64) -> bool,
) -> Verdict {
    // A figure the report lacks (no estimate at all, no floor) fails: it cannot be shown
    // to hold.
    match got {
        Some(g) if g.is_finite() => Verdict { key, want, got: show(g), pass: ok(g) },
        _ => Verdict { key, want, got: "not measured".into(), pass: false },
    }
}

/// Every expectation of `e` judged on `report` (build_report's JSON), in the order of the
/// section's keys.
pub fn check(e: &ExpectSection, report: &Value) -> Vec<Verdict> {
    let mut out = Vec::new();
    let reached = report["reached_goal"].as_bool().unwrap_or(false);
    if let Some(want) = e.reach_goal {
        let got = if reached { "reached" } else { "not reached" };
        out.push(Verdict {
            key: "reach_goal",
            want: if want { "reached" } else { "not reached" }.into(),
            got: got.into(),
            pass: reached == want,
        });
    }
    if let Some(want) = &e.halt_reason {
        // Ends halted: the last halt episode has no end.
        let last = report["halt_episodes"].as_array().and_then(|e| e.last());
        let ongoing = last.filter(|ep| ep["end_s"].is_null()).and_then(|ep| ep["reason"].as_str());
        out.push(Verdict {
            key: "halt_reason",
            want: format!("ends halted: {want}"),
            got: ongoing.map_or_else(|| "not halted at the end".to_owned(), |r| format!("ends halted: {r}")),
            pass: ongoing == Some(want.as_str()),
        });
    }
    let metres = |v: f64| format!("{v:.3} m");
    let count = |v: f64| format!("{v:.0}");
    if let Some(max) = e.max_collisions {
        let got = report["collisions"].as_f64();
        out.push(verdict("max_collisions", format!("≤ {max}"), got, count, |g| g <= f64::from(max)));
    }
    if let Some(min) = e.min_clearance_m {
        // No obstacle in the whole run: the clearance is infinite (JSON null), which holds.
        let got = report["min_clearance_m"].as_f64().or(Some(f64::MAX));
        let mut v = verdict("min_clearance_m", format!("≥ {min} m"), got, metres, |g| g >= min);
        if got == Some(f64::MAX) {
            v.got = "no obstacle in the run".into();
        }
        out.push(v);
    }
    if let Some(max) = e.max_path_error_ratio {
        let rmse = report["path_error_m"]["rmse"].as_f64();
        let floor = report["path_error_floor_m"]["rmse"].as_f64().filter(|f| *f > 0.0);
        let got = rmse.zip(floor).map(|(r, f)| r / f);
        out.push(verdict(
            "max_path_error_ratio",
            format!("≤ {max:.2}× the floor"),
            got,
            |v| format!("{v:.3}×"),
            |g| g <= max,
        ));
    }
    if let Some(max) = e.max_halts {
        let got = report["halts"].as_f64();
        out.push(verdict("max_halts", format!("≤ {max}"), got, count, |g| g <= f64::from(max)));
    }
    if let Some(max) = e.max_time_s {
        let got = if reached { report["time_to_goal_s"].as_f64() } else { None };
        let mut v =
            verdict("max_time_s", format!("goal within {max:.1} s"), got, |v| format!("{v:.1} s"), |g| g <= max);
        if !reached {
            v.got = "goal not reached".into();
        }
        out.push(v);
    }
    if let Some(max) = e.max_position_error_m {
        let got = report["estimation"]["position_error_m"]["mean"].as_f64();
        out.push(verdict("max_position_error_m", format!("≤ {max} m"), got, metres, |g| g <= max));
    }
    out
}

/// The expectations of a report (`report["expectations"]`) that did not pass, each as
/// `key (wanted W, got G)`.
pub fn failures(report: &Value) -> Vec<String> {
    let verdicts = report["expectations"].as_array().map(Vec::as_slice).unwrap_or_default();
    verdicts
        .iter()
        .filter(|v| v["pass"] != true)
        .map(|v| format!("{} (wanted {}, got {})", v["key"].as_str().unwrap_or("?"), v["want"], v["got"]))
        .collect()
}

/// The expectations of a report (`report["expectations"]`, [`Verdict`]s) as report.md
/// shows them; nothing when there are none.
pub fn markdown(verdicts: &Value) -> String {
    let Some(verdicts) = verdicts.as_array().filter(|v| !v.is_empty()) else { return String::new() };
    let failed = verdicts.iter().filter(|v| v["pass"] != true).count();
    let mut s = format!(
        "## Expectations: {}\n\n| expectation | wanted | got | |\n| --- | --- | --- | --- |\n",
        if failed == 0 { "all pass".to_owned() } else { format!("{failed} of {} fail", verdicts.len()) }
    );
    let text = |v: &Value| v.as_str().unwrap_or("?").to_owned();
    for v in verdicts {
        let verdict = if v["pass"] == true { "pass" } else { "**FAIL**" };
        s += &format!("| {} | {} | {} | {verdict} |\n", text(&v["key"]), text(&v["want"]), text(&v["got"]));
    }
    s + "\n"
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn report() -> Value {
        json!({
            "reached_goal": true, "time_to_goal_s": 40.0, "collisions": 0, "min_clearance_m": 0.49,
            "path_error_m": {"rmse": 0.44}, "path_error_floor_m": {"rmse": 0.40}, "halts": 1,
            "halt_episodes": [{"start_s": 10.0, "end_s": 12.0, "reason": "no route"}],
            "estimation": {"position_error_m": {"mean": 0.02}},
        })
    }

    #[test]
    fn each_expectation_passes_or_fails_on_its_figure() {
        let e = ExpectSection {
            reach_goal: Some(true),
            max_collisions: Some(0),
            min_clearance_m: Some(0.48),
            max_path_error_ratio: Some(1.05),
            max_halts: Some(0),
            max_time_s: Some(45.0),
            max_position_error_m: Some(0.1),
            ..Default::default()
        };
        let v = check(&e, &report());
        let got: Vec<(&str, bool)> = v.iter().map(|v| (v.key, v.pass)).collect();
        assert_eq!(
            got,
            [
                ("reach_goal", true),
                ("max_collisions", true),
                ("min_clearance_m", true),
                ("max_path_error_ratio", false),
                ("max_halts", false),
                ("max_time_s", true),
                ("max_position_error_m", true),
            ]
        );
        assert_eq!(v[3].got, "1.100×");
        let md = markdown(&serde_json::to_value(&v).unwrap());
        assert!(md.contains("2 of 7 fail") && md.contains("| max_halts | ≤ 0 | 1 | **FAIL** |"), "{md}");
    }

    #[test]
    fn a_halt_must_be_the_one_the_run_ends_in() {
        let mut r = report();
        let e = ExpectSection { halt_reason: Some("no route".into()), ..Default::default() };
        assert!(!check(&e, &r)[0].pass, "the halt ended at 12 s");
        r["halt_episodes"][0]["end_s"] = Value::Null;
        assert!(check(&e, &r)[0].pass);
        let other = ExpectSection { halt_reason: Some("goal occupied".into()), ..Default::default() };
        assert_eq!(check(&other, &r)[0].got, "ends halted: no route");
    }

    #[test]
    fn a_figure_the_run_did_not_measure_fails() {
        let mut r = report();
        r["path_error_floor_m"]["rmse"] = json!(0.0);
        r["estimation"]["position_error_m"] = Value::Null;
        let e = ExpectSection {
            max_path_error_ratio: Some(2.0),
            max_position_error_m: Some(0.1),
            max_time_s: Some(100.0),
            ..Default::default()
        };
        r["reached_goal"] = json!(false);
        let v = check(&e, &r);
        assert!(v.iter().all(|v| !v.pass), "{v:?}");
        assert_eq!(v[1].got, "goal not reached");
    }
}
