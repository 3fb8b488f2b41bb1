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

/// Path error sampled uniformly along the reference (the paper's Table 1 measure): for each
/// of `n` stations along the path, the distance from the reference point to the nearest
/// point of the driven trajectory. Uniform sampling keeps a robot that lingers somewhere
/// from weighting that place more.
pub fn path_error(reference: &[[f64; 2]], driven: &[[f64; 2]], n: usize) -> Vec<f64> {
    if driven.len() < 2 {
        return Vec::new();
    }
    stations(reference, n).into_iter().map(|(p, _)| distance_to_path(p, driven)).collect()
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
/// must have: at each station, the lateral offset out of the inflated circles on one side,
/// the better of the two sides. Returned per station (as `path_error`).
pub fn path_error_floor(reference: &[[f64; 2]], circles: &[([f64; 2], f64)], d_safe: f64, n: usize) -> Vec<f64> {
    let st = stations(reference, n);
    let side = |sign: f64| -> Vec<f64> {
        st.iter()
            .map(|(p, normal)| {
                let mut need: f64 = 0.0;
                for &(c, r) in circles {
                    let big = r + d_safe;
                    let d = [c[0] - p[0], c[1] - p[1]];
                    // Along-track and lateral position of the obstacle relative to the station.
                    let lat = d[0] * normal[0] + d[1] * normal[1];
                    let along = (d[0] * d[0] + d[1] * d[1] - lat * lat).max(0.0).sqrt();
                    if along < big {
                        let half = (big * big - along * along).sqrt();
                        // Pass on the `sign` side: the offset must clear lat ± half.
                        let offset = if sign > 0.0 { lat + half } else { -(lat - half) };
                        need = need.max(offset.max(0.0));
                    }
                }
                need
            })
            .collect()
    };
    let (left, right) = (side(1.0), side(-1.0));
    let rms = |v: &Vec<f64>| v.iter().map(|x| x * x).sum::<f64>();
    if rms(&left) <= rms(&right) { left } else { right }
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

#[cfg(test)]
mod tests {
    use super::*;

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
    fn path_error_of_a_detour() {
        let reference = [[0.0, 0.0], [4.0, 0.0]];
        let driven: Vec<[f64; 2]> = (0..=400).map(|k| [k as f64 / 100.0, 0.2]).collect();
        let e = error_stats(&path_error(&reference, &driven, 101)).unwrap();
        assert!((e.mean - 0.2).abs() < 1e-9 && (e.rmse - 0.2).abs() < 1e-9);
        assert!(path_error(&reference, &driven[..1], 10).is_empty());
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
    fn collisions_count_entries() {
        assert_eq!(collisions(&[1.0, 0.1, 0.05, 1.0, 0.1, 1.0], 0.2), 2);
        assert_eq!(collisions(&[], 0.2), 0);
    }
}
