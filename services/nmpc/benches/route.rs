//! `cargo bench -p safenav-nmpc --bench route`: the cost of one replan.
//!
//! Issue 16 asks a replan to cost at most 5 ms p99 on this machine for a 6 × 6 m area at
//! 5 cm resolution. Measured here on seeded worlds in such an area (robot and goal at
//! opposite corners; 8, 16, 32 and 64 obstacles of radius 0.075–0.3 m, drawn so that some
//! route exists for most seeds), side by side in one run:
//!
//! - the route planner ([`Router::route`]: the grid, A*, shortening), the new cost;
//! - the lateral replanner ([`Planner::plan`]) on the same worlds along the straight line,
//!   the baseline that runs every control step anyway;
//!
//! p50 / p99 / max per call (µs) and the ratio route / bending of the p99s. Infeasible
//! worlds are timed as well (an exhausted search is the slow case).

use safenav_nmpc::planner::{Planner, PlannerSettings};
use safenav_nmpc::problem::{Bounds, Obstacle};
use safenav_nmpc::reference::Polyline;
use safenav_nmpc::route::{RouteSettings, Router};
use safenav_runtime::summary::Summary;
use std::time::Instant;

/// A small deterministic generator (SplitMix64), so that the worlds are the same each run.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        (z ^ (z >> 31)) as f64 / u64::MAX as f64
    }
}

fn world(seed: u64, n: usize) -> Vec<Obstacle> {
    let mut rng = Rng(seed);
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let (x, y, r) = (0.5 + 5.0 * rng.next(), 0.5 + 5.0 * rng.next(), 0.075 + 0.225 * rng.next());
        // Off the start (0.3, 0.3) and the goal (5.7, 5.7).
        if (x - 0.3).hypot(y - 0.3) > 0.9 && (x - 5.7).hypot(y - 5.7) > 0.9 {
            out.push(Obstacle::fixed(x, y, r));
        }
    }
    out
}

fn us(v: &mut Vec<f64>) -> Summary {
    Summary::of(v).expect("samples")
}

fn main() {
    let bounds = Bounds { x_min: 0.0, x_max: 6.0, y_min: 0.0, y_max: 6.0, ..Bounds::default() };
    let (from, to) = ([0.3, 0.3], [5.7, 5.7]);
    let line = Polyline::new(&[from, to]).unwrap();
    let seeds: u64 = std::env::var("SAFENAV_BENCH_SEEDS").ok().and_then(|v| v.parse().ok()).unwrap_or(200);
    println!("replan cost, 6 x 6 m at 0.05 m ({} cells), {seeds} seeded worlds per row, µs per call", 121 * 121);
    println!(
        "{:>9}  {:>28}  {:>28}  {:>8}  {:>6}",
        "obstacles", "route p50 / p99 / max", "bending p50 / p99 / max", "p99 x", "routes"
    );
    for n in [8, 16, 32, 64] {
        let mut router = Router::new(RouteSettings::default());
        let mut bending = Planner::new(PlannerSettings { lookahead_m: 8.0, ..PlannerSettings::default() });
        let (mut tr, mut tb) = (Vec::new(), Vec::new());
        let mut found = 0;
        for seed in 0..seeds {
            let obs = world(seed * 7919 + n as u64, n);
            // Warm once (buffers), then time.
            for k in 0..3 {
                let t = Instant::now();
                let r = router.route(from, to, &obs, 0.52, 0.5, &bounds);
                let d = t.elapsed().as_secs_f64() * 1e6;
                let t = Instant::now();
                let _ = bending.plan(&line, 0.0, from, &obs, 0.5, &bounds);
                let e = t.elapsed().as_secs_f64() * 1e6;
                if k > 0 {
                    tr.push(d);
                    tb.push(e);
                    found += usize::from(r.is_ok() && k == 1);
                }
            }
        }
        let (r, b) = (us(&mut tr), us(&mut tb));
        println!(
            "{n:>9}  {:>8.0} / {:>7.0} / {:>7.0}  {:>8.0} / {:>7.0} / {:>7.0}  {:>8.2}  {:>3}/{seeds}",
            r.p50,
            r.p99,
            r.max,
            b.p50,
            b.p99,
            b.max,
            r.p99 / b.p99,
            found
        );
    }
}
