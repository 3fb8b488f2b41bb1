//! Distance detection on one IQ frame, pure: frame in, peaks out.
//!
//! 1. Per range point, the coherent mean over the frame's sweeps; its magnitude is the
//!    envelope. (Coherent: a static target adds up in phase, noise does not.)
//! 2. Threshold per point: cell-averaging CFAR, `factor ×` the mean envelope of `window`
//!    points on each side beyond `guard` points, but never below `factor ×` the frame's
//!    noise floor (the median envelope, scaled to the Rayleigh mean). The floor keeps a
//!    quiet stretch from lowering the threshold into the noise; the CFAR part keeps a strong
//!    target's flanks from being reported as targets of their own.
//! 3. Peaks: local maxima above the threshold, excluding the first and last point (a rising
//!    edge there is a target outside the measured range, not a peak).
//! 4. Sub-point position: a parabola through the *logarithm* of the three envelope samples
//!    around the maximum. A pulse envelope is close to a Gaussian, for which this is exact;
//!    a parabola through the linear amplitude is biased by up to 3 mm at the coarse step the
//!    UART's bandwidth forces (60 mm at profile 3).
//! 5. `distance = (start_point + index · step_length) × 2.5 mm`, `strength = interpolated
//!    amplitude / threshold` (≥ 1), strongest first, at most [`MAX_PEAKS`].

use crate::protocol::{BASE_STEP_M, Iq, Subsweep};
use std::fmt;

/// Peaks reported per frame (the capacity of `RadarDetections`).
pub const MAX_PEAKS: usize = ipc_types::RADAR_MAX_PEAKS;

/// Median of a Rayleigh distribution → its mean: √(π/2) / √(2 ln 2).
const RAYLEIGH_MEAN_PER_MEDIAN: f64 = 1.064_467;

/// Below this the noise estimate is quantisation, not the receiver (LSB).
const MIN_NOISE_LSB: f64 = 0.5;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorConfig {
    /// Points on each side of the cell under test left out of the noise estimate.
    pub guard_points: usize,
    /// Points on each side averaged for the noise estimate.
    pub window_points: usize,
    /// Threshold over the estimated mean noise amplitude.
    pub threshold_factor: f64,
    pub max_peaks: usize,
}

impl DetectorConfig {
    /// The threshold factor that a point of pure noise (Rayleigh envelope, known mean)
    /// exceeds with probability `p`: `P(A > k·mean) = exp(−π k² / 4)`.
    pub fn factor_for_false_alarm(p: f64) -> f64 {
        (-4.0 * p.clamp(1e-300, 1.0).ln() / std::f64::consts::PI).sqrt()
    }
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            guard_points: 3,
            window_points: 5,
            threshold_factor: Self::factor_for_false_alarm(1e-5),
            max_peaks: MAX_PEAKS,
        }
    }
}

/// Where a frame's points lie: one subsweep, `sweeps` sweeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    pub start_point: i32,
    pub step_length: u32,
    pub num_points: usize,
    pub sweeps: usize,
}

impl Grid {
    pub fn new(subsweep: &Subsweep, sweeps_per_frame: u32) -> Self {
        Self {
            start_point: subsweep.start_point,
            step_length: subsweep.step_length,
            num_points: subsweep.num_points as usize,
            sweeps: sweeps_per_frame as usize,
        }
    }

    /// Distance of a (fractional) point index (m).
    pub fn distance_m(&self, index: f64) -> f64 {
        (self.start_point as f64 + index * self.step_length as f64) * BASE_STEP_M
    }

    pub fn samples(&self) -> usize {
        self.num_points * self.sweeps
    }
}

/// One detected reflector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    pub distance_m: f64,
    /// Interpolated amplitude over the threshold at the peak (≥ 1).
    pub strength: f64,
    /// Interpolated envelope amplitude (LSB).
    pub amplitude: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DetectError {
    /// A frame of another size than the grid says.
    Length { want: usize, got: usize },
}

impl fmt::Display for DetectError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Length { want, got } => write!(f, "frame of {got} samples, the configuration gives {want}"),
        }
    }
}

impl std::error::Error for DetectError {}

#[derive(Debug, Clone)]
pub struct Detector {
    pub cfg: DetectorConfig,
    pub grid: Grid,
}

impl Detector {
    pub fn new(cfg: DetectorConfig, grid: Grid) -> Self {
        Self { cfg, grid }
    }

    /// The peaks of one frame, strongest first.
    pub fn detect(&self, frame: &[Iq]) -> Result<Vec<Peak>, DetectError> {
        if frame.len() != self.grid.samples() {
            return Err(DetectError::Length { want: self.grid.samples(), got: frame.len() });
        }
        let env = envelope(frame, self.grid.num_points, self.grid.sweeps);
        let threshold = threshold(&env, &self.cfg, noise_floor(&env));
        let mut peaks: Vec<Peak> = local_maxima(&env, &threshold)
            .into_iter()
            .map(|i| {
                let (delta, amplitude) = interpolate(&env, i);
                Peak {
                    distance_m: self.grid.distance_m(i as f64 + delta),
                    strength: amplitude / threshold[i],
                    amplitude,
                }
            })
            .collect();
        peaks.sort_by(|a, b| b.strength.total_cmp(&a.strength));
        peaks.truncate(self.cfg.max_peaks);
        Ok(peaks)
    }
}

/// |coherent mean over sweeps| per point; `frame` is sweep-major.
fn envelope(frame: &[Iq], points: usize, sweeps: usize) -> Vec<f64> {
    (0..points)
        .map(|p| {
            let (re, im) = (0..sweeps)
                .map(|s| frame[s * points + p])
                .fold((0.0, 0.0), |(re, im), (r, i)| (re + r as f64, im + i as f64));
            (re * re + im * im).sqrt() / sweeps.max(1) as f64
        })
        .collect()
}

/// Mean noise amplitude of a mostly empty frame: the median envelope, as Rayleigh mean.
fn noise_floor(env: &[f64]) -> f64 {
    if env.is_empty() {
        return MIN_NOISE_LSB;
    }
    let mut sorted = env.to_vec();
    sorted.sort_by(f64::total_cmp);
    let mid = sorted.len() / 2;
    let median = if sorted.len() % 2 == 1 { sorted[mid] } else { 0.5 * (sorted[mid - 1] + sorted[mid]) };
    (median * RAYLEIGH_MEAN_PER_MEDIAN).max(MIN_NOISE_LSB)
}

/// CA-CFAR threshold per point, floored at `factor × floor`. At the ends of the range only
/// the side that exists is averaged.
fn threshold(env: &[f64], cfg: &DetectorConfig, floor: f64) -> Vec<f64> {
    let n = env.len();
    let reach = cfg.guard_points + cfg.window_points;
    (0..n)
        .map(|i| {
            let left = i.saturating_sub(reach)..i.saturating_sub(cfg.guard_points);
            let right = (i + cfg.guard_points + 1).min(n)..(i + reach + 1).min(n);
            let (l, r) = (&env[left], &env[right]);
            let count = l.len() + r.len();
            let sum: f64 = l.iter().chain(r).sum();
            let local = if count == 0 { 0.0 } else { sum / count as f64 };
            cfg.threshold_factor * local.max(floor)
        })
        .collect()
}

/// Indices of interior local maxima above their threshold (a plateau counts once, at its
/// first point).
fn local_maxima(env: &[f64], threshold: &[f64]) -> Vec<usize> {
    (1..env.len().saturating_sub(1))
        .filter(|&i| env[i] > threshold[i] && env[i] >= env[i - 1] && env[i] > env[i + 1])
        .collect()
}

/// Offset in points (−0.5..=0.5) and amplitude of the vertex of the parabola through the
/// log-envelope at `i − 1, i, i + 1`. Falls back to the sample itself when a neighbour is 0.
fn interpolate(env: &[f64], i: usize) -> (f64, f64) {
    let (a, b, c) = (env[i - 1], env[i], env[i + 1]);
    if a <= 0.0 || c <= 0.0 {
        return (0.0, b);
    }
    let (la, lb, lc) = (a.ln(), b.ln(), c.ln());
    let curvature = la - 2.0 * lb + lc;
    if curvature >= 0.0 {
        return (0.0, b);
    }
    let delta = (0.5 * (la - lc) / curvature).clamp(-0.5, 0.5);
    (delta, (lb - 0.25 * (la - lc) * delta).exp())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    /// Profile 3: FWHM 135 mm → Gaussian σ.
    const SIGMA_M: f64 = 0.135 / 2.354_82;

    fn grid() -> Grid {
        // The driver's default: 0.1 m to 3.04 m in 60 mm steps, one sweep.
        Grid { start_point: 40, step_length: 24, num_points: 50, sweeps: 1 }
    }

    /// A frame with Gaussian pulse envelopes at `targets` (distance m, amplitude LSB) and
    /// complex receiver noise of σ per component.
    fn frame(g: &Grid, targets: &[(f64, f64)], sigma: f64, rng: &mut rand::rngs::StdRng) -> Vec<Iq> {
        let noise = Normal::new(0.0, sigma.max(1e-12)).unwrap();
        (0..g.sweeps)
            .flat_map(|_| (0..g.num_points).map(|p| g.distance_m(p as f64)).collect::<Vec<_>>())
            .map(|r| {
                let (mut re, mut im) = (0.0, 0.0);
                for &(d, a) in targets {
                    let env = a * (-0.5 * ((r - d) / SIGMA_M).powi(2)).exp();
                    let phase = 4.0 * std::f64::consts::PI * d / crate::protocol::WAVELENGTH_M;
                    re += env * phase.cos();
                    im += env * phase.sin();
                }
                let n = if sigma > 0.0 { (noise.sample(rng), noise.sample(rng)) } else { (0.0, 0.0) };
                ((re + n.0).round() as i16, (im + n.1).round() as i16)
            })
            .collect()
    }

    fn rng() -> rand::rngs::StdRng {
        rand::rngs::StdRng::seed_from_u64(0xA121)
    }

    #[test]
    fn two_targets_in_noise_are_found_within_5_mm() {
        let d = Detector::new(DetectorConfig::default(), grid());
        let mut rng = rng();
        let mut worst: f64 = 0.0;
        for k in 0..200 {
            // Sweep the targets across the grid so every sub-point offset is exercised.
            let (a, b) = (0.853 + 0.0003 * k as f64, 2.171 - 0.0002 * k as f64);
            let peaks = d.detect(&frame(&grid(), &[(a, 2500.0), (b, 600.0)], 10.0, &mut rng)).unwrap();
            assert_eq!(peaks.len(), 2, "frame {k}: {peaks:?}");
            assert!(peaks[0].strength >= peaks[1].strength && peaks[1].strength >= 1.0);
            let near = |want: f64| peaks.iter().map(|p| (p.distance_m - want).abs()).fold(f64::INFINITY, f64::min);
            worst = worst.max(near(a)).max(near(b));
        }
        assert!(worst < 0.005, "worst error {:.2} mm", worst * 1e3);
        println!("two targets, 200 noisy frames: worst distance error {:.2} mm", worst * 1e3);
    }

    #[test]
    fn noise_alone_gives_no_peak() {
        let d = Detector::new(DetectorConfig::default(), grid());
        let mut rng = rng();
        let false_alarms: usize = (0..500).map(|_| d.detect(&frame(&grid(), &[], 10.0, &mut rng)).unwrap().len()).sum();
        // 25 000 points at a design probability of 1e-5: a handful at most.
        assert!(false_alarms <= 3, "{false_alarms} false alarms in 500 frames");
        println!("noise only: {false_alarms} false alarms in 500 frames of 50 points");
        let silent = vec![(0i16, 0i16); grid().samples()];
        assert!(d.detect(&silent).unwrap().is_empty(), "an all-zero frame has no peak");
    }

    #[test]
    fn the_interpolation_is_exact_on_a_clean_pulse() {
        let d = Detector::new(DetectorConfig::default(), grid());
        let mut rng = rng();
        for k in 0..60 {
            let want = 1.0 + 0.001 * k as f64;
            let peaks = d.detect(&frame(&grid(), &[(want, 20_000.0)], 0.0, &mut rng)).unwrap();
            assert_eq!(peaks.len(), 1);
            // Only i16 rounding remains.
            assert!((peaks[0].distance_m - want).abs() < 2e-4, "{want}: {:?}", peaks[0]);
            assert!((peaks[0].amplitude - 20_000.0).abs() < 20.0);
        }
    }

    #[test]
    fn sweeps_are_averaged_coherently() {
        let g = Grid { sweeps: 4, ..grid() };
        let mut rng = rng();
        let one = noise_floor(&envelope(&frame(&grid(), &[], 40.0, &mut rng), g.num_points, 1));
        let four = noise_floor(&envelope(&frame(&g, &[], 40.0, &mut rng), g.num_points, 4));
        assert!((one / four - 2.0).abs() < 0.6, "noise 1 sweep {one:.1}, 4 sweeps {four:.1}");
        // A weak target mostly lost in one sweep, found after averaging four.
        let mut found = |g: Grid| {
            let d = Detector::new(DetectorConfig::default(), g);
            (0..50).filter(|_| !d.detect(&frame(&g, &[(1.5, 160.0)], 40.0, &mut rng)).unwrap().is_empty()).count()
        };
        let (with_one, with_four) = (found(grid()), found(g));
        assert!(with_one <= 25 && with_four >= 48, "found in {with_one} of 50 with 1 sweep, {with_four} with 4");
    }

    #[test]
    fn at_most_eight_strongest_first_and_edges_excluded() {
        let g = Grid { num_points: 120, ..grid() };
        let d = Detector::new(DetectorConfig { guard_points: 2, window_points: 2, ..DetectorConfig::default() }, g);
        let targets: Vec<(f64, f64)> = (0..12).map(|k| (0.4 + 0.55 * k as f64, 1000.0 + 300.0 * k as f64)).collect();
        let peaks = d.detect(&frame(&g, &targets, 5.0, &mut rng())).unwrap();
        assert_eq!(peaks.len(), MAX_PEAKS);
        assert!(peaks.windows(2).all(|w| w[0].strength >= w[1].strength));
        // A target just beyond the last point shows as a rising edge, not a peak.
        let d = Detector::new(DetectorConfig::default(), grid());
        let beyond = frame(&grid(), &[(grid().distance_m(49.0) + 0.03, 5000.0)], 5.0, &mut rng());
        assert!(d.detect(&beyond).unwrap().is_empty());
        let before = frame(&grid(), &[(grid().distance_m(0.0) - 0.03, 5000.0)], 5.0, &mut rng());
        assert!(d.detect(&before).unwrap().is_empty());
    }

    #[test]
    fn a_frame_of_the_wrong_size_is_an_error() {
        let d = Detector::new(DetectorConfig::default(), grid());
        assert_eq!(d.detect(&[(0, 0); 7]), Err(DetectError::Length { want: 50, got: 7 }));
    }

    #[test]
    fn false_alarm_factor() {
        // exp(−π k²/4) = 1e-5 ⇔ k = 3.83.
        assert!((DetectorConfig::factor_for_false_alarm(1e-5) - 3.828).abs() < 1e-3);
        assert!(DetectorConfig::factor_for_false_alarm(0.1) < DetectorConfig::factor_for_false_alarm(1e-9));
    }
}
