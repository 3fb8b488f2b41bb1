//! The run's figures, computed from what was recorded (pure functions, unit-tested):
//! path error against the reference and its geometric floor, clearance and collisions,
//! estimation errors against the ground truth, latency and solve-time distributions.

use safenav_runtime::summary::Summary;
use serde::Serialize;

/// Mean / SD / max / RMSE of a set of errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorStats {
    pub mean: f64,
    pub sd: f64,
    pub max: f64,
    pub rmse: f64,
    pub count: usize,
}

pub fn error_stats(v: &[f64]) -> Option<ErrorStats> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    let rmse = (v.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
    Some(ErrorStats { mean, sd, max: v.iter().copied().fold(f64::MIN, f64::max), rmse, count: v.len() })
}

/// p50 / p99 / max of a distribution.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    pub count: usize,
}

pub fn percentiles(v: &[f64]) -> Option<Percentiles> {
    let mut v = v.to_vec();
    Summary::of(&mut v).map(|s| Percentiles { p50: s.p50, p99: s.p99, max: s.max, count: s.count })
}

/// Distance from `p` to the polyline `path`.
pub fn distance_to_path(p: [f64; 2], path: &[[f64; 2]]) -> f64 {
    if path.len() == 1 {
        return (p[0] - path[0][0]).hypot(p[1] - path[0][1]);
    }
    path.windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let ab = [b[0] - a[0], b[1] - a[1]];
            let len2 = (ab[0] * ab[0] + ab[1] * ab[1]).max(1e-12);
            let t = (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0);
            (p[0] - a[0] - t * ab[0]).hypot(p[1] - a[1] - t * ab[1])
        })
        .fold(f64::INFINITY, f64::min)
}

/// Path error sampled uniformly along the reference (the paper's Table 1 measure): at each
/// of `n` stations along the path, the lateral distance of the driven trajectory from the
/// reference there (where the trajectory crosses the station's normal; the least one if it
/// crosses more than once). Uniform sampling keeps a robot that lingers somewhere from
/// weighting that place more. A station the trajectory never reached gets its distance to
/// the trajectory's nearest point. This is the measure [`path_error_floor`] bounds: each
/// crossing lies in the free set of its station.
pub fn path_error(reference: &[[f64; 2]], driven: &[[f64; 2]], n: usize) -> Vec<f64> {
    if driven.len() < 2 || n < 2 {
        return Vec::new();
    }
    let total: f64 = reference.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum();
    // Station and lateral distance of every driven point, following its progress (a window
    // keeps a path that passes a place twice on the right lap).
    let mut along = Vec::with_capacity(driven.len());
    let mut s_prev = 0.0;
    for q in driven {
        let (s, e) = project(reference, *q, s_prev - 0.5, s_prev + 0.5)
            .unwrap_or_else(|| (s_prev, distance_to_path(*q, reference)));
        s_prev = s;
        along.push((s, e));
    }
    stations(reference, n)
        .into_iter()
        .enumerate()
        .map(|(k, (p, _))| {
            let s = total * k as f64 / (n - 1) as f64;
            along
                .windows(2)
                .filter_map(|w| {
                    let ((s0, e0), (s1, e1)) = (w[0], w[1]);
                    let (lo, hi) = (s0.min(s1), s0.max(s1));
                    if s < lo || s > hi {
                        return None;
                    }
                    Some(if hi - lo > 1e-12 { e0 + (e1 - e0) * (s - s0) / (s1 - s0) } else { e0.min(e1) })
                })
                .reduce(f64::min)
                .unwrap_or_else(|| distance_to_path(p, driven))
        })
        .collect()
}

/// The station (arclength along `path`) of the point of `path` nearest to `p`, looking only
/// at stations in `[lo, hi]`, and the distance to it. A window keeps the projection on the
/// right lap of a path that passes a place more than once.
pub fn project(path: &[[f64; 2]], p: [f64; 2], lo: f64, hi: f64) -> Option<(f64, f64)> {
    let mut best: Option<(f64, f64)> = None;
    let mut s0 = 0.0;
    for w in path.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        if len > 0.0 && s0 + len >= lo && s0 <= hi {
            let t = (((p[0] - a[0]) * (b[0] - a[0]) + (p[1] - a[1]) * (b[1] - a[1])) / (len * len)).clamp(0.0, 1.0);
            let t = t.clamp(((lo - s0) / len).clamp(0.0, 1.0), ((hi - s0) / len).clamp(0.0, 1.0));
            let q = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
            let d = (p[0] - q[0]).hypot(p[1] - q[1]);
            if best.is_none_or(|(_, bd)| d < bd) {
                best = Some((s0 + t * len, d));
            }
        }
        s0 += len;
    }
    best
}

/// `n` points evenly spaced along a polyline, with the unit normal (left) at each.
fn stations(path: &[[f64; 2]], n: usize) -> Vec<([f64; 2], [f64; 2])> {
    let lens: Vec<f64> = path.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).collect();
    let total: f64 = lens.iter().sum();
    if total <= 0.0 || n < 2 {
        return Vec::new();
    }
    (0..n)
        .map(|k| {
            let mut s = total * k as f64 / (n - 1) as f64;
            for (i, &l) in lens.iter().enumerate() {
                if s <= l || i == lens.len() - 1 {
                    let (a, b) = (path[i], path[i + 1]);
                    let u = [(b[0] - a[0]) / l, (b[1] - a[1]) / l];
                    let t = (s / l).min(1.0);
                    return ([a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t], [-u[1], u[0]]);
                }
                s -= l;
            }
            unreachable!("the loop returns on its last segment")
        })
        .collect()
}

/// The least path error any path keeping `d_safe` from these circles (centre, radius)
/// must have, per station (as `path_error`): at each station the lateral offsets inside an
/// inflated circle (radius + d_safe) are blocked, and the floor is the least |offset| left
/// free, on the better side at that station. A pointwise bound, so a true lower bound for
/// every path: it ignores that a path must be continuous, and it leaves open offsets
/// between obstacles (a corridor's walls block nothing in the middle). Obstacles that do
/// not cover the reference at a station cost nothing there.
pub fn path_error_floor(reference: &[[f64; 2]], circles: &[([f64; 2], f64)], d_safe: f64, n: usize) -> Vec<f64> {
    stations(reference, n)
        .iter()
        .map(|(p, normal)| {
            let mut blocked: Vec<(f64, f64)> = Vec::new();
            for &(c, r) in circles {
                let big = r + d_safe;
                let d = [c[0] - p[0], c[1] - p[1]];
                // Along-track and lateral position of the obstacle relative to the station.
                let lat = d[0] * normal[0] + d[1] * normal[1];
                let along = (d[0] * d[0] + d[1] * d[1] - lat * lat).max(0.0).sqrt();
                if along < big {
                    let half = (big * big - along * along).sqrt();
                    blocked.push((lat - half, lat + half));
                }
            }
            blocked.sort_by(|a, b| a.0.total_cmp(&b.0));
            // Merge overlapping intervals; the one holding offset 0 (if any) sets the floor.
            let mut merged: Vec<(f64, f64)> = Vec::new();
            for (lo, hi) in blocked {
                match merged.last_mut() {
                    Some(last) if lo <= last.1 => last.1 = last.1.max(hi),
                    _ => merged.push((lo, hi)),
                }
            }
            merged.iter().find(|(lo, hi)| *lo < 0.0 && *hi > 0.0).map_or(0.0, |(lo, hi)| (-lo).min(*hi))
        })
        .collect()
}

/// Normalised estimation error squared, `eᵀ P⁻¹ e`, of an error and its covariance
/// (row-major n×n); `None` when `P` is not positive definite.
pub fn nees<const N: usize>(err: [f64; N], cov: &[f64]) -> Option<f64> {
    if cov.len() != N * N {
        return None;
    }
    let p = nalgebra::SMatrix::<f64, N, N>::from_row_slice(cov);
    let e = nalgebra::SVector::<f64, N>::from(err);
    let y = p.cholesky()?.solve(&e);
    Some(e.dot(&y))
}

/// One estimate's NEES against the ground truth at its stamp: of the pose (x, y, yaw; 3
/// dof), of the whole published state (x, y, yaw, v, ω; 5 dof), and of each component.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateNees {
    pub pose: f64,
    pub state: f64,
    pub component: [f64; 5],
}

/// [`StateNees`] of `est` against `truth`; `None` when its covariance is not positive
/// definite.
pub fn state_nees(est: &ipc_types::StateEstimate, truth: &ipc_types::GroundTruth) -> Option<StateNees> {
    let e = [
        est.pose.x - truth.pose.x,
        est.pose.y - truth.pose.y,
        safenav_ekf::filter::wrap(est.pose.yaw - truth.pose.yaw),
        est.speed_mps - truth.speed_mps,
        est.yaw_rate_radps - truth.yaw_rate_radps,
    ];
    let c = &est.covariance;
    let pose_cov = [c[0], c[1], c[2], c[5], c[6], c[7], c[10], c[11], c[12]];
    Some(StateNees {
        pose: nees([e[0], e[1], e[2]], &pose_cov)?,
        state: nees(e, c)?,
        component: std::array::from_fn(|i| e[i] * e[i] / c[i * 6]),
    })
}

/// The χ² distribution's quantile for `k` degrees of freedom at probability `p`.
pub fn chi2_quantile(k: f64, p: f64) -> f64 {
    use statrs::distribution::{ChiSquared, ContinuousCDF};
    ChiSquared::new(k).map_or(f64::NAN, |d| d.inverse_cdf(p))
}

/// The two-sided 95 % band of the mean of `m` independent NEES values of `dof` each.
pub fn mean_nees_band(dof: f64, m: usize) -> [f64; 2] {
    let k = dof * m as f64;
    [chi2_quantile(k, 0.025) / m as f64, chi2_quantile(k, 0.975) / m as f64]
}

/// Times the footprint touched an obstacle: entries into `clearance < robot_radius`.
pub fn collisions(clearance: &[f64], robot_radius: f64) -> usize {
    let mut inside = false;
    let mut n = 0;
    for &c in clearance {
        let now = c < robot_radius;
        if now && !inside {
            n += 1;
        }
        inside = now;
    }
    n
}

/// The blind sector's coverage is judged on obstacles this near (m): surface within 2 m.
pub const BLIND_WITHIN_M: f64 = 2.0;
/// A step is covered when the represented range is within this of the truth (m).
pub const BLIND_HIT_M: f64 = 0.10;
/// One judgement per this much simulated time (s): the NMPC's period.
pub const BLIND_STEP_S: f64 = 0.1;

/// One step of the blind-sector evaluation: the true nearest surface in the sector (an
/// obstacle within [`BLIND_WITHIN_M`], or a wall nearer than it) and the nearest one the
/// estimate holds there (tracks, radar arcs, structure, seen from the estimated pose;
/// [`BLIND_WITHIN_M`] when it holds none, or the estimate is not usable).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlindStep {
    pub t_s: f64,
    pub truth_m: f64,
    pub represented_m: f64,
}

impl BlindStep {
    pub fn error_m(&self) -> f64 {
        (self.represented_m - self.truth_m).abs()
    }

    pub fn covered(&self) -> bool {
        self.error_m() <= BLIND_HIT_M
    }
}

/// Every [`BLIND_STEP_S`] of `truth` in which an obstacle surface lies inside the sector
/// (`in_sector`: a `base` bearing in `[0, 2π)`) within [`BLIND_WITHIN_M`], with what the
/// latest estimate at that moment represented there. Steps without a representation count
/// (as [`BLIND_WITHIN_M`]): nothing is skipped. `states` in stamp order.
pub fn blind_sector_steps(
    truth: &[ipc_types::GroundTruth],
    states: &[ipc_types::StateEstimate],
    walls: &[([f64; 2], [f64; 2])],
    in_sector: impl Fn(f64) -> bool + Copy,
    secs: impl Fn(u64) -> f64,
) -> Vec<BlindStep> {
    use safenav_sim::truth::{nearest_in_sector, placed};
    let mut out = Vec::new();
    let mut next = f64::NEG_INFINITY;
    let mut shapes = Vec::new();
    for t in truth {
        let t_s = secs(t.header.stamp_ns);
        if t_s < next {
            continue;
        }
        next = (t_s / BLIND_STEP_S).floor() * BLIND_STEP_S + BLIND_STEP_S - 1e-9;
        shapes.clear();
        shapes.extend(t.obstacles().iter().filter(|o| o.active != 0).map(placed));
        let origin = [t.pose.x, t.pose.y];
        let Some(obstacle) = nearest_in_sector(&shapes, &[], origin, t.pose.yaw, in_sector) else {
            continue;
        };
        if obstacle > BLIND_WITHIN_M {
            continue;
        }
        let truth_m = nearest_in_sector(&shapes, walls, origin, t.pose.yaw, in_sector).unwrap_or(obstacle);
        let latest = states.partition_point(|s| s.header.stamp_ns <= t.header.stamp_ns);
        let represented_m = latest
            .checked_sub(1)
            .map(|i| &states[i])
            .filter(|s| s.stale & ipc_types::stale::ESTIMATE == 0)
            .and_then(|s| {
                shapes.clear();
                shapes.extend(s.tracks().iter().map(|e| safenav_sim::world::Placed {
                    id: e.id,
                    shape: safenav_sim::world::Shape::Circle { radius: e.radius_m.max(0.0) },
                    center: e.position,
                    velocity: e.velocity,
                }));
                nearest_in_sector(&shapes, &[], [s.pose.x, s.pose.y], s.pose.yaw, in_sector)
            })
            .map_or(BLIND_WITHIN_M, |d| d.min(BLIND_WITHIN_M));
        out.push(BlindStep { t_s, truth_m, represented_m });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blind_sector_steps_count_unrepresented_obstacles_as_misses() {
        use ipc_types::{GroundTruth, ObstacleTrack, ShapeKind, StateEstimate, TruthObstacle};
        let front_left = |b: f64| b < std::f64::consts::FRAC_PI_2;
        let post = TruthObstacle {
            id: 1,
            shape: ShapeKind::Circle.code(),
            position: [1.0, 0.5],
            size: [0.2, 0.0],
            active: 1,
            ..TruthObstacle::default()
        };
        // 1 s of truth at 100 Hz, the post ahead-left; nothing represented for the first
        // half second, the post as a track after that.
        let truth: Vec<GroundTruth> = (0..100)
            .map(|k| {
                let mut g = GroundTruth { obstacle_count: 1, ..GroundTruth::default() };
                g.header.stamp_ns = k * 10_000_000;
                g.obstacles[0] = post;
                g
            })
            .collect();
        let states: Vec<StateEstimate> = (0..10)
            .map(|k| {
                let mut s = StateEstimate::default();
                s.header.stamp_ns = k * 100_000_000;
                if k >= 5 {
                    s.track_count = 1;
                    s.tracks[0] = ObstacleTrack { position: [1.02, 0.5], radius_m: 0.2, ..ObstacleTrack::default() };
                }
                s
            })
            .collect();
        let steps = blind_sector_steps(&truth, &states, &[], front_left, |ns| ns as f64 * 1e-9);
        assert_eq!(steps.len(), 10, "{steps:?}");
        let d = 1.25f64.sqrt() - 0.2;
        assert!(steps.iter().all(|s| (s.truth_m - d).abs() < 1e-6));
        assert_eq!(steps.iter().filter(|s| s.covered()).count(), 5);
        assert!(steps[..5].iter().all(|s| s.represented_m == BLIND_WITHIN_M));
        // The same post behind the robot is not in the sector: no step at all.
        let behind: Vec<GroundTruth> = truth
            .iter()
            .map(|g| {
                let mut g = *g;
                g.obstacles[0].position = [-1.0, -0.5];
                g
            })
            .collect();
        assert!(blind_sector_steps(&behind, &states, &[], front_left, |ns| ns as f64 * 1e-9).is_empty());
    }

    #[test]
    fn the_papers_floor_for_three_obstacles_on_the_line() {
        let reference = [[0.0, 0.0], [4.0, 0.0]];
        let three = [([1.0, 0.0], 0.1), ([2.0, 0.0], 0.1), ([3.0, 0.0], 0.1)];
        let f = error_stats(&path_error_floor(&reference, &three, 0.5, 4001)).unwrap();
        // The figures: RMSE ≥ 0.46 m and mean ≥ 0.40 m with three, 0.38 m with two.
        assert!((f.rmse - 0.46).abs() < 0.01, "rmse {:.3}", f.rmse);
        assert!((f.mean - 0.40).abs() < 0.015, "mean {:.3}", f.mean);
        let two = error_stats(&path_error_floor(&reference, &three[..2], 0.5, 4001)).unwrap();
        assert!((two.rmse - 0.38).abs() < 0.01, "rmse {:.3}", two.rmse);
    }

    #[test]
    fn the_floor_of_a_corridor_and_of_people_beside_the_path() {
        let reference = [[0.0, 0.0], [4.0, 0.0]];
        // Walls 0.85 m either side: the middle stays free.
        let walls: Vec<([f64; 2], f64)> =
            (0..=40).flat_map(|k| [([k as f64 * 0.1, 0.85], 0.1), ([k as f64 * 0.1, -0.85], 0.1)]).collect();
        assert!(path_error_floor(&reference, &walls, 0.5, 401).iter().all(|&f| f == 0.0));
        // People 1.5 m beside the line block nothing on it.
        let beside = [([2.0, 1.5], 0.2), ([3.0, -2.0], 0.2)];
        assert!(path_error_floor(&reference, &beside, 0.5, 401).iter().all(|&f| f == 0.0));
        // One post on the line: 0.6 m at its station, either side.
        let post = path_error_floor(&reference, &[([2.0, 0.0], 0.1)], 0.5, 401);
        assert!((post[200] - 0.6).abs() < 1e-9, "{}", post[200]);
    }

    #[test]
    fn path_error_of_a_detour() {
        let reference = [[0.0, 0.0], [4.0, 0.0]];
        let driven: Vec<[f64; 2]> = (0..=400).map(|k| [k as f64 / 100.0, 0.2]).collect();
        let e = error_stats(&path_error(&reference, &driven, 101)).unwrap();
        assert!((e.mean - 0.2).abs() < 1e-9 && (e.rmse - 0.2).abs() < 1e-9);
        assert!(path_error(&reference, &driven[..1], 10).is_empty());
    }

    #[test]
    fn path_error_is_lateral_not_the_nearest_point() {
        // A tent: up to (2, 1) and back down. At x = 1 the path is 0.5 m off the line, but
        // its nearest point to (1, 0) is only 0.5/√1.25 ≈ 0.447 m away: the measure is the
        // lateral one, the one the floor bounds (the integral of the tent's e² is 1/3).
        let reference = [[0.0, 0.0], [4.0, 0.0]];
        let driven: Vec<[f64; 2]> =
            (0..=400).map(|k| k as f64 / 100.0).map(|x| [x, 1.0 - (x - 2.0).abs() / 2.0]).collect();
        let e = path_error(&reference, &driven, 401);
        assert!((e[100] - 0.5).abs() < 1e-9, "{}", e[100]);
        let stats = error_stats(&e).unwrap();
        assert!((stats.rmse - (1.0f64 / 3.0).sqrt()).abs() < 5e-3, "{}", stats.rmse);
        // A robot that stopped at x = 1 leaves the stations after it at their distance to it.
        let short = path_error(&reference, &driven[..=100], 5);
        assert!((short[4] - (9.0f64 + 0.25).sqrt()).abs() < 1e-9, "{}", short[4]);
    }

    #[test]
    fn nees_of_a_known_covariance() {
        // Diagonal P = diag(4, 1): e = (2, 1) is one σ on each axis, NEES 2.
        assert!((nees([2.0, 1.0], &[4.0, 0.0, 0.0, 1.0]).unwrap() - 2.0).abs() < 1e-12);
        // Correlated: P = [[2, 1], [1, 2]], e = (1, 1): P⁻¹ e = (1/3, 1/3), NEES 2/3.
        assert!((nees([1.0, 1.0], &[2.0, 1.0, 1.0, 2.0]).unwrap() - 2.0 / 3.0).abs() < 1e-12);
        assert!(nees([1.0, 1.0], &[1.0, 2.0, 2.0, 1.0]).is_none(), "indefinite");
        assert!(nees([1.0, 1.0], &[1.0]).is_none(), "wrong size");
    }

    #[test]
    fn chi_square_quantiles_match_the_tables() {
        // Tabulated: χ²(5) 2.5 % = 0.831, 97.5 % = 12.833; χ²(100) = 74.22 / 129.56.
        assert!((chi2_quantile(5.0, 0.025) - 0.831).abs() < 1e-3);
        assert!((chi2_quantile(5.0, 0.975) - 12.833).abs() < 1e-3);
        assert!((chi2_quantile(100.0, 0.025) - 74.22).abs() < 0.01);
        assert!((chi2_quantile(100.0, 0.975) - 129.56).abs() < 0.01);
        let [lo, hi] = mean_nees_band(5.0, 20);
        assert!(lo < 5.0 && hi > 5.0 && hi - lo < 3.0);
    }

    #[test]
    fn projection_stays_in_its_window() {
        // Out along x and back: the point (1, 0.1) is at station 1 on the way out, 7 back.
        let path = [[0.0, 0.0], [4.0, 0.0], [4.0, 0.2], [0.0, 0.2]];
        let (s, d) = project(&path, [1.0, 0.1], 0.0, 2.0).unwrap();
        assert!((s - 1.0).abs() < 1e-9 && (d - 0.1).abs() < 1e-9);
        let (s, _) = project(&path, [1.0, 0.1], 5.0, 8.4).unwrap();
        assert!((s - 7.2).abs() < 1e-9, "{s}");
        assert!(project(&path, [1.0, 0.1], 20.0, 30.0).is_none());
    }

    #[test]
    fn collisions_count_entries() {
        assert_eq!(collisions(&[1.0, 0.1, 0.05, 1.0, 0.1, 1.0], 0.2), 2);
        assert_eq!(collisions(&[], 0.2), 0);
    }
}
