//! `safenav battery`: issues 15 and 16's battery of seeded post fields, in fast mode.
//!
//! A shipped scenario is one we tuned to; a field drawn from a seed is not. Each field has 8
//! static posts (r 0.1–0.3 m) between the start (0, 0) and the goal (4, 0), and is kept only
//! if a grid search finds a path that keeps [`KEEP_M`] (d_safe + 2 cm) from every post and
//! wall, so every field can be driven keeping d_safe. Per field: the goal reached or not,
//! collisions, the least true clearance and the halts; over all of them, what a user checks
//! first. The fields are written next to the report, so that any one of them can be looked
//! at with `safenav run --scenario OUT/fields/post-field-N.toml`.
//!
//! Exit 0: no field touched and none closer than d_safe − 3 cm (the estimator's tolerance
//! that the shipped scenarios are held to); 1: any; 2: bad arguments.

use crate::evaluate;
use rand::{Rng, SeedableRng};
use safenav_runtime::exit;
use safenav_sim::scenario::Scenario;
use serde_json::json;
use std::path::{Path, PathBuf};

pub const START: [f64; 2] = [0.0, 0.0];
pub const GOAL: [f64; 2] = [4.0, 0.0];
pub const ARENA: ([f64; 2], [f64; 2]) = ([-1.0, -2.0], [5.5, 2.0]);
/// A path must keep this from every surface (m): d_safe and 2 cm for noise.
pub const KEEP_M: f64 = 0.52;
/// The least true clearance a field may come to (m): d_safe less the estimator's 3 cm.
pub const TOLERATED_M: f64 = 0.47;

/// (centre, radius) of the posts of field `seed`.
pub fn posts(seed: u64) -> Vec<([f64; 2], f64)> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    loop {
        let mut posts: Vec<([f64; 2], f64)> = Vec::new();
        while posts.len() < 8 {
            let r = rng.random_range(0.1..0.3);
            let c = [rng.random_range(0.7..3.4), rng.random_range(-1.0..1.0)];
            let clear_of = |p: [f64; 2], d: f64| (c[0] - p[0]).hypot(c[1] - p[1]) - r >= d;
            // Not on the start or the goal, not touching another post.
            if clear_of(START, 0.75) && clear_of(GOAL, 0.6) && posts.iter().all(|&(q, s)| clear_of(q, s + 0.05)) {
                posts.push((c, r));
            }
        }
        if path_exists(&posts) {
            return posts;
        }
    }
}

/// 8-connected grid search (5 cm cells) from start to goal through cells that keep
/// [`KEEP_M`] from every post and from the arena's walls.
pub fn path_exists(posts: &[([f64; 2], f64)]) -> bool {
    path_keeping(posts, KEEP_M)
}

/// The field's room: the most clearance (m) a path from start to goal can keep from every
/// post and wall (on the 5 cm grid, to 5 mm). A field is kept with room ≥ [`KEEP_M`]; one
/// with room 0.53 m has a corridor a cell or two wide, one with 0.8 m a wide way.
pub fn room(posts: &[([f64; 2], f64)]) -> f64 {
    let (mut lo, mut hi) = (0.0, 2.0);
    while hi - lo > 0.005 {
        let mid = 0.5 * (lo + hi);
        if path_keeping(posts, mid) { lo = mid } else { hi = mid }
    }
    lo
}

/// [`path_exists`] keeping `keep` (m) instead of [`KEEP_M`].
fn path_keeping(posts: &[([f64; 2], f64)], keep: f64) -> bool {
    let h = 0.05;
    let (lo, hi) = ARENA;
    let (nx, ny) = (((hi[0] - lo[0]) / h) as usize + 1, ((hi[1] - lo[1]) / h) as usize + 1);
    let at = |i: usize, j: usize| [lo[0] + i as f64 * h, lo[1] + j as f64 * h];
    let free = |p: [f64; 2]| {
        let walls = (p[0] - lo[0]).min(hi[0] - p[0]).min(p[1] - lo[1]).min(hi[1] - p[1]);
        walls >= keep && posts.iter().all(|&(c, r)| (p[0] - c[0]).hypot(p[1] - c[1]) - r >= keep)
    };
    let cell = |p: [f64; 2]| (((p[0] - lo[0]) / h).round() as usize, ((p[1] - lo[1]) / h).round() as usize);
    let (start, goal) = (cell(START), cell(GOAL));
    let mut seen = vec![false; nx * ny];
    let mut queue = std::collections::VecDeque::from([start]);
    seen[start.1 * nx + start.0] = true;
    while let Some((i, j)) = queue.pop_front() {
        if (i, j) == goal {
            return true;
        }
        for (di, dj) in [(-1i64, -1i64), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)] {
            let (a, b) = (i as i64 + di, j as i64 + dj);
            if a < 0 || b < 0 || a >= nx as i64 || b >= ny as i64 {
                continue;
            }
            let (a, b) = (a as usize, b as usize);
            if !seen[b * nx + a] && free(at(a, b)) {
                seen[b * nx + a] = true;
                queue.push_back((a, b));
            }
        }
    }
    false
}

/// The field as a scenario file's text.
pub fn scenario_text(seed: u64) -> String {
    text_of(seed, &posts(seed))
}

/// Field `seed` with its `posts` as a scenario file's text.
fn text_of(seed: u64, posts: &[([f64; 2], f64)]) -> String {
    let (lo, hi) = ARENA;
    let mut s = format!(
        "name = \"post-field-{seed}\"\ndescription = \"8 random posts, seed {seed}\"\nduration_s = 120.0\n\
         seed = {seed}\n\n[robot]\nstart = [{:?}, {:?}, 0.0]\nradius_m = 0.2\n\n[goal]\nwaypoints = [[{:?}, {:?}]]\n\
         reference_speed_mps = 0.15\n\n[arena]\nmin = [{:?}, {:?}]\nmax = [{:?}, {:?}]\n",
        START[0], START[1], GOAL[0], GOAL[1], lo[0], lo[1], hi[0], hi[1]
    );
    for &(c, r) in posts {
        s += &format!("\n[[obstacles]]\nshape = \"circle\"\ncenter = [{:.3}, {:.3}]\nradius_m = {r:.3}\n", c[0], c[1]);
    }
    s
}

/// Field `seed` with its `posts` as a scenario.
fn parsed(seed: u64, posts: &[([f64; 2], f64)]) -> Result<Scenario, String> {
    let text = text_of(seed, posts);
    safenav_runtime::config::parse(&text, &PathBuf::from(format!("post-field-{seed}.toml"))).map_err(|e| e.to_string())
}

/// What one field showed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldResult {
    pub seed: u64,
    pub reached: bool,
    pub time_to_goal_s: Option<f64>,
    pub collisions: usize,
    /// Least true clearance (robot centre to the nearest surface, m).
    pub clearance_m: f64,
    pub halts: usize,
    /// The field's [`room`].
    pub room_m: f64,
}

impl FieldResult {
    /// Never touched and never closer than [`TOLERATED_M`] (an unmeasured clearance is not).
    pub fn kept(&self) -> bool {
        self.collisions == 0 && self.clearance_m >= TOLERATED_M
    }
}

/// Field `seed` in fast mode for `limit_s` simulated seconds at most.
pub fn drive(seed: u64, limit_s: f64) -> Result<FieldResult, String> {
    let posts = posts(seed);
    let sc = parsed(seed, &posts)?;
    let cfg = crate::fast::Configs::for_scenario(&sc).map_err(|e| e.to_string())?;
    let (rec, outcome) = crate::fast::simulate(&sc, cfg, limit_s, |_, _| {});
    let clearance: Vec<f64> = rec.truth.iter().map(|t| t.min_range_m).collect();
    Ok(FieldResult {
        seed,
        reached: outcome.reached,
        time_to_goal_s: outcome.time_to_goal_s,
        collisions: evaluate::collisions(&clearance, sc.robot.radius_m),
        clearance_m: clearance.iter().copied().fold(f64::INFINITY, f64::min),
        halts: crate::run::halts(&rec.safety),
        room_m: room(&posts),
    })
}

/// The battery over all its fields: what a user checks first.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Summary {
    pub fields: usize,
    pub reached: usize,
    /// Seeds of the fields where the robot touched a post.
    pub touched: Vec<u64>,
    pub least_clearance_m: Option<f64>,
    pub least_clearance_field: Option<u64>,
    /// Seeds of the fields closer than [`TOLERATED_M`], and than 0.48 m.
    pub below_tolerated: Vec<u64>,
    pub below_0_48: Vec<u64>,
    pub halts: usize,
    /// Fields and goals reached by the fields' [`room`]: whether the misses are the
    /// corridors a cell or two wide or the wide ways too.
    pub by_room: Vec<RoomBin>,
}

/// Fields whose [`room`] is in `[from_m, to_m)`, and how many of them were reached.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RoomBin {
    pub from_m: f64,
    pub to_m: Option<f64>,
    pub fields: usize,
    pub reached: usize,
}

/// The room bins' lower edges (m); the last bin is open.
const ROOM_EDGES: [f64; 4] = [KEEP_M, 0.55, 0.6, 0.7];

/// The battery's summary over `results`.
pub fn summary(results: &[FieldResult]) -> Summary {
    let least = results.iter().min_by(|a, b| a.clearance_m.total_cmp(&b.clearance_m));
    let below = |m: f64| results.iter().filter(|r| r.clearance_m < m).map(|r| r.seed).collect::<Vec<_>>();
    Summary {
        fields: results.len(),
        reached: results.iter().filter(|r| r.reached).count(),
        touched: results.iter().filter(|r| r.collisions > 0).map(|r| r.seed).collect(),
        least_clearance_m: least.map(|r| r.clearance_m),
        least_clearance_field: least.map(|r| r.seed),
        below_tolerated: below(TOLERATED_M),
        below_0_48: below(0.48),
        halts: results.iter().map(|r| r.halts).sum(),
        by_room: ROOM_EDGES
            .iter()
            .enumerate()
            .map(|(i, &from_m)| {
                let to_m = ROOM_EDGES.get(i + 1).copied();
                // The first bin takes every kept field: the bisection's 5 mm can put a room
                // just under KEEP_M.
                let inside: Vec<_> = results
                    .iter()
                    .filter(|r| (i == 0 || r.room_m >= from_m) && to_m.is_none_or(|t| r.room_m < t))
                    .collect();
                RoomBin { from_m, to_m, fields: inside.len(), reached: inside.iter().filter(|r| r.reached).count() }
            })
            .collect(),
    }
}

/// Goals reached by room, as battery.md shows them.
fn room_table(bins: &[RoomBin]) -> String {
    let mut t = "| room (the most clearance a path can keep) | fields | reached |\n| --- | --- | --- |\n".to_owned();
    for b in bins {
        let range = b.to_m.map_or(format!("≥ {:.2} m", b.from_m), |to| format!("{:.2}–{to:.2} m", b.from_m));
        t += &format!("| {range} | {} | {} |\n", b.fields, b.reached);
    }
    t
}

fn markdown(results: &[FieldResult], s: &Summary, limit_s: f64) -> String {
    let mut md = format!(
        "# Post-field battery\n\n{} fields of 8 posts (each with a path keeping {KEEP_M} m), fast mode, {limit_s} s each.\n\n\
         | reached | touched | least clearance | below {TOLERATED_M} m | below 0.48 m | halts |\n| --- | --- | --- | --- | --- | --- |\n\
         | {} / {} | {} | {:.3} m (field {}) | {} | {} | {} |\n\n\
         {}\n\
         | field | room (m) | goal | time (s) | collisions | clearance (m) | halts |\n| --- | --- | --- | --- | --- | --- | --- |\n",
        s.fields,
        s.reached,
        s.fields,
        s.touched.len(),
        s.least_clearance_m.unwrap_or(f64::NAN),
        s.least_clearance_field.map_or("null".to_string(), |f| f.to_string()),
        s.below_tolerated.len(),
        s.below_0_48.len(),
        s.halts,
        room_table(&s.by_room),
    );
    for r in results {
        md += &format!(
            "| {} | {:.3} | {} | {} | {} | {:.3} | {} |\n",
            r.seed,
            r.room_m,
            if r.reached { "reached" } else { "not reached" },
            r.time_to_goal_s.map_or("–".to_string(), |t| format!("{t:.1}")),
            r.collisions,
            r.clearance_m,
            r.halts
        );
    }
    md
}

#[derive(clap::Args, Debug)]
pub struct BatteryArgs {
    /// How many fields (1 to 10000).
    #[arg(long, default_value_t = 100, value_parser = clap::builder::RangedU64ValueParser::<u64>::new().range(1..=10_000))]
    pub fields: u64,
    /// Seed of the first field (the others follow it).
    #[arg(long, default_value_t = 1)]
    pub first_seed: u64,
    /// Simulated seconds per field at most (0 < S ≤ 3600).
    #[arg(long, default_value_t = 120.0)]
    pub seconds: f64,
    /// Folder for battery.json, battery.md and fields/ (default: runs/battery-UNIXTIME).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Fields at once (default: the machine's cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// No progress line.
    #[arg(long)]
    pub headless: bool,
    /// Print battery.json to stdout at the end.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &BatteryArgs) -> Result<i32, Box<dyn std::error::Error>> {
    if !(args.seconds > 0.0 && args.seconds <= 3600.0) {
        eprintln!("safenav: --seconds must be in (0, 3600], got {}", args.seconds);
        return Ok(exit::USAGE);
    }
    let Some(last) = args.first_seed.checked_add(args.fields - 1) else {
        eprintln!("safenav: --first-seed {} + --fields {} overflows", args.first_seed, args.fields);
        return Ok(exit::USAGE);
    };
    let jobs = crate::pool::jobs(args.jobs);
    // The output folder first: one that cannot be made is refused before minutes of runs.
    let out = crate::output::folder(args.out.as_deref(), "battery");
    crate::output::create_dir(&out)?;
    crate::output::create_dir(&out.join("fields"))?;
    let seeds: Vec<u64> = (args.first_seed..=last).collect();
    for &seed in &seeds {
        crate::output::write(&field_path(&out, seed), scenario_text(seed))?;
    }
    let results = drive_all(&seeds, args.seconds, jobs, !args.headless)?;
    let s = summary(&results);
    let report = json!({
        "seconds": args.seconds,
        "seeds": [args.first_seed, last],
        "keep_m": KEEP_M,
        "tolerated_m": TOLERATED_M,
        "summary": serde_json::to_value(&s)?,
        "runs": results.iter().map(|r| json!({
            "seed": r.seed, "reached": r.reached, "time_to_goal_s": r.time_to_goal_s,
            "collisions": r.collisions, "clearance_m": r.clearance_m, "halts": r.halts, "room_m": r.room_m,
        })).collect::<Vec<_>>(),
    });
    crate::output::write(&out.join("battery.json"), serde_json::to_string_pretty(&report)?)?;
    let md = markdown(&results, &s, args.seconds);
    crate::output::write(&out.join("battery.md"), &md)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", md.split("\n| field |").next().unwrap_or(""));
        println!("\n{}", out.display());
    }
    Ok(verdict(&results))
}

/// Exit code: 0 when nothing was touched and every field kept [`TOLERATED_M`], else 1.
pub fn verdict(results: &[FieldResult]) -> i32 {
    if results.iter().all(FieldResult::kept) { exit::OK } else { exit::FAILURE }
}

/// Every seed in fast mode, `jobs` at once, in seed order.
pub fn drive_all(seeds: &[u64], limit_s: f64, jobs: usize, progress: bool) -> Result<Vec<FieldResult>, String> {
    let progress = progress.then_some(crate::pool::Progress { label: "battery", unit: "fields" });
    crate::pool::run_indexed(seeds.len(), jobs, progress, "a field's run panicked", |i| drive(seeds[i], limit_s))
}

/// Where `battery` writes field `seed`'s scenario under `out`.
pub fn field_path(out: &Path, seed: u64) -> PathBuf {
    out.join("fields").join(format!("post-field-{seed}.toml"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The room is the path's bottleneck: one post on the line leaves the way round it at
    /// the arena's half-width less the post; two posts 1.4 m apart across the line leave
    /// the gap's half, 0.45 m, below KEEP_M, so the room is the way round both.
    #[test]
    fn the_room_is_the_clearance_of_the_widest_way() {
        let one = room(&[([2.0, 0.0], 0.3)]);
        // Round the post at y = ±1.15 keeps 0.85 m from it and from the wall at ±2.
        assert!((one - 0.85).abs() < 0.05, "{one}");
        let gate = [([2.0, 0.7], 0.25), ([2.0, -0.7], 0.25)];
        let r = room(&gate);
        assert!((0.40..0.6).contains(&r), "{r}");
        assert!(path_exists(&[([2.0, 0.0], 0.3)]) && room(&posts(1)) >= KEEP_M - 0.005);
    }

    #[test]
    fn the_grid_check_finds_a_way_round_one_post_and_none_through_a_wall_of_them() {
        assert!(path_exists(&[([2.0, 0.0], 0.3)]));
        let wall: Vec<_> = (0..9).map(|k| ([2.0, -2.0 + 0.5 * k as f64], 0.3)).collect();
        assert!(!path_exists(&wall));
        let p = posts(1);
        assert_eq!(p.len(), 8);
        assert_eq!(p, posts(1), "a seed is one field");
    }

    #[test]
    fn the_verdict_fails_a_touch_or_a_field_inside_the_tolerance_and_names_them() {
        let ok = FieldResult {
            seed: 1,
            reached: true,
            time_to_goal_s: Some(40.0),
            collisions: 0,
            clearance_m: 0.5,
            halts: 0,
            room_m: 0.6,
        };
        assert_eq!(verdict(&[ok]), exit::OK);
        let close = FieldResult { seed: 2, clearance_m: 0.46, reached: false, ..ok };
        let touched = FieldResult { seed: 3, collisions: 1, clearance_m: 0.48, ..ok };
        let nan = FieldResult { seed: 4, clearance_m: f64::NAN, ..ok };
        assert_eq!(verdict(&[ok, close]), exit::FAILURE);
        assert_eq!(verdict(&[ok, touched]), exit::FAILURE);
        assert_eq!(verdict(&[nan]), exit::FAILURE, "no clearance measured is not a pass");
        let s = summary(&[ok, close, touched]);
        assert_eq!(s.reached, 2);
        assert_eq!(s.touched, vec![3]);
        assert_eq!(s.below_tolerated, vec![2]);
        assert_eq!(s.least_clearance_field, Some(2));
    }

    /// The command end to end on two fields for 5 s: the files a user looks at are there,
    /// and the report's rows are the fields run.
    #[test]
    fn a_short_battery_writes_its_fields_and_report() {
        let dir = std::env::temp_dir().join(format!("safenav-battery-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let args = BatteryArgs {
            fields: 2,
            first_seed: 7,
            seconds: 5.0,
            out: Some(dir.clone()),
            jobs: Some(2),
            headless: true,
            json: false,
        };
        let code = run(&args).expect("runs");
        assert!(code == exit::OK || code == exit::FAILURE, "{code}");
        for seed in [7, 8] {
            let text = std::fs::read_to_string(field_path(&dir, seed)).expect("field written");
            assert_eq!(text, scenario_text(seed));
        }
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("battery.json")).unwrap()).unwrap();
        assert_eq!(report["runs"].as_array().unwrap().len(), 2);
        assert_eq!(report["runs"][1]["seed"], 8);
        assert!(std::fs::read_to_string(dir.join("battery.md")).unwrap().contains("| 8 |"));
        let bad = BatteryArgs { seconds: f64::NAN, ..args };
        assert_eq!(run(&bad).unwrap(), exit::USAGE);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
