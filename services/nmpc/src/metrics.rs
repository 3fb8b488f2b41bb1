//! Scenario metrics: path error against the straight reference, and the least path error
//! that the clearance allows (the "floor").

use crate::problem::Obstacle;

/// Path error of `path` against the straight segment `a → b`, uniform along it: the lateral
/// distance `e(s)` integrated over the segment's arc length `s ∈ [0, L]` (trapezoids over
/// the path's pieces, weighted by how far each advances along the segment; pieces outside
/// `[0, L]` are clipped). Returns `(rmse, mean |e|, max |e|)`.
pub fn path_error(path: &[[f64; 2]], a: [f64; 2], b: [f64; 2]) -> (f64, f64, f64) {
    let len = (b[0] - a[0]).hypot(b[1] - a[1]);
    if len <= 0.0 || path.len() < 2 {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let t = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
    let se = |p: &[f64; 2]| {
        let (dx, dy) = (p[0] - a[0], p[1] - a[1]);
        (dx * t[0] + dy * t[1], (dy * t[0] - dx * t[1]).abs())
    };
    let (mut sq, mut abs, mut max) = (0.0, 0.0, 0.0f64);
    for w in path.windows(2) {
        let ((s0, e0), (s1, e1)) = (se(&w[0]), se(&w[1]));
        max = max.max(e0).max(e1);
        let (lo, hi) = (s0.min(s1), s0.max(s1));
        let (clo, chi) = (lo.max(0.0), hi.min(len));
        if chi <= clo {
            continue;
        }
        // e linear in s along the piece; interpolate at the clipped ends.
        let at = |s: f64| if hi > lo { e0 + (e1 - e0) * (s - s0) / (s1 - s0) } else { e0.max(e1) };
        let (ea, eb) = (at(clo), at(chi));
        let ds = chi - clo;
        sq += ds * (ea * ea + ea * eb + eb * eb) / 3.0;
        abs += ds * (ea + eb) / 2.0;
    }
    ((sq / len).sqrt(), abs / len, max)
}

/// The least path RMSE (and mean error) any path from `a` to `b` can have while keeping
/// `clearance` (`d_safe` + robot radius) from every (static) obstacle's surface: the
/// envelope of the inflated discs along the segment, each group of overlapping discs passed
/// on its better side (the least over all side assignments of `∫ max_groups need² ds`).
/// Kinematics are ignored, so no real path can do better. Returns `(rmse, mean)`.
pub fn error_floor(obstacles: &[Obstacle], clearance: f64, a: [f64; 2], b: [f64; 2]) -> (f64, f64) {
    let len = (b[0] - a[0]).hypot(b[1] - a[1]);
    let t = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
    let samples = 20_000;
    let r: Vec<f64> = obstacles.iter().map(|o| o.radius + clearance).collect();
    // Groups of overlapping inflated discs (plain union by relabelling).
    let mut group: Vec<usize> = (0..obstacles.len()).collect();
    loop {
        let mut merged = false;
        for i in 0..obstacles.len() {
            for k in 0..obstacles.len() {
                let (ci, ck) = (obstacles[i].center, obstacles[k].center);
                if group[i] != group[k] && (ci[0] - ck[0]).hypot(ci[1] - ck[1]) < r[i] + r[k] {
                    let g = group[i].min(group[k]);
                    group[i] = g;
                    group[k] = g;
                    merged = true;
                }
            }
        }
        if !merged {
            break;
        }
    }
    let mut ids: Vec<usize> = group.clone();
    ids.sort();
    ids.dedup();
    // need[g][side][j]: least |e| at sample j to pass group g on that side.
    let mut need = vec![[vec![0.0f64; samples + 1], vec![0.0f64; samples + 1]]; ids.len()];
    for (gi, &g) in ids.iter().enumerate() {
        for j in 0..=samples {
            let s = len * j as f64 / samples as f64;
            let (mut up, mut lo) = (f64::NEG_INFINITY, f64::INFINITY);
            for (i, o) in obstacles.iter().enumerate() {
                if group[i] != g {
                    continue;
                }
                let (dx, dy) = (o.center[0] - a[0], o.center[1] - a[1]);
                let along = dx * t[0] + dy * t[1] - s;
                let lat = dy * t[0] - dx * t[1];
                if along.abs() < r[i] {
                    let half = (r[i] * r[i] - along * along).sqrt();
                    up = up.max(lat + half);
                    lo = lo.min(lat - half);
                }
            }
            if up >= lo {
                need[gi][0][j] = up.max(0.0);
                need[gi][1][j] = (-lo).max(0.0);
            }
        }
    }
    let mut best = (f64::INFINITY, f64::INFINITY);
    for mask in 0..(1usize << ids.len().min(16)) {
        let (mut sq, mut abs) = (0.0, 0.0);
        for j in 0..=samples {
            let e = (0..ids.len()).map(|g| need[g][mask >> g & 1][j]).fold(0.0, f64::max);
            let w = if j == 0 || j == samples { 0.5 } else { 1.0 };
            sq += w * e * e;
            abs += w * e;
        }
        if sq < best.0 {
            best = (sq, abs);
        }
    }
    ((best.0 / samples as f64).sqrt(), best.1 / samples as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_matches_the_issue_figures() {
        let three = [Obstacle::fixed(1.0, 0.0, 0.1), Obstacle::fixed(2.0, 0.0, 0.1), Obstacle::fixed(3.0, 0.0, 0.1)];
        let (rmse, mean) = error_floor(&three, 0.5, [0.0, 0.0], [4.0, 0.0]);
        assert!((rmse - 0.46).abs() < 0.005, "{rmse}");
        assert!((0.40..0.41).contains(&mean), "{mean}");
        let (rmse2, _) = error_floor(&three[..2], 0.5, [0.0, 0.0], [4.0, 0.0]);
        assert!((rmse2 - 0.38).abs() < 0.005, "{rmse2}");
        // An obstacle off the line by more than its inflated radius costs nothing.
        let (far, _) = error_floor(&[Obstacle::fixed(2.0, 1.0, 0.1)], 0.5, [0.0, 0.0], [4.0, 0.0]);
        assert_eq!(far, 0.0);
    }

    #[test]
    fn floor_picks_the_better_side() {
        // A disc above the line by 0.2: passing below needs less.
        let o = [Obstacle::fixed(2.0, 0.2, 0.1)];
        let (rmse, _) = error_floor(&o, 0.5, [0.0, 0.0], [4.0, 0.0]);
        let below: f64 = {
            // ∫ (0.6 − √(0.36 − a²) ... ) evaluated numerically with the path function.
            let path: Vec<[f64; 2]> = (0..=4000)
                .map(|j| {
                    let x = j as f64 / 1000.0;
                    let a: f64 = x - 2.0;
                    let y = if a.abs() < 0.6 { (0.2 - (0.36 - a * a).sqrt()).min(0.0) } else { 0.0 };
                    [x, y]
                })
                .collect();
            path_error(&path, [0.0, 0.0], [4.0, 0.0]).0
        };
        assert!((rmse - below).abs() < 2e-3, "{rmse} vs {below}");
    }

    #[test]
    fn path_error_of_simple_shapes() {
        let flat = [[0.0, 0.5], [4.0, 0.5]];
        let (rmse, mean, max) = path_error(&flat, [0.0, 0.0], [4.0, 0.0]);
        assert!((rmse - 0.5).abs() < 1e-12 && (mean - 0.5).abs() < 1e-12 && max == 0.5);
        // A triangle 0 → 1 → 0 over [0, 4]: mean ½, RMSE 1/√3.
        let tri = [[0.0, 0.0], [2.0, -1.0], [4.0, 0.0]];
        let (rmse, mean, _) = path_error(&tri, [0.0, 0.0], [4.0, 0.0]);
        assert!((rmse - (1.0f64 / 3.0).sqrt()).abs() < 1e-12 && (mean - 0.5).abs() < 1e-12);
    }
}
