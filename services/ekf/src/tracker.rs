//! Obstacle tracks: LiDAR clusters fitted with circles, a constant-velocity Kalman filter
//! per track, Mahalanobis gating, and range-only radar updates for the tracks inside the
//! radar's cone, which is how a person who walks into the LiDAR's blanked sector stays
//! tracked.
//!
//! Birth: an unmatched cluster starts a tentative track; two hits confirm it. Death: a
//! tentative track not seen for `tentative_s`, a confirmed one not updated for `coast_s`,
//! or `blind_coast_s` while it sits where the LiDAR cannot see (its blanked sector).

use crate::range_only::{Collapsed, Frame, RangeOnly, RangeOnlyConfig, dist};
use ipc_types::{LidarScan, Pose2D, SensorKind};
use nalgebra::{Matrix2, Matrix4, SMatrix, Vector2, Vector4};

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    /// LiDAR range σ (m): the paper's 0.030.
    pub lidar_sigma_m: f64,
    /// Radar range σ (m): the paper's 0.00505.
    pub radar_sigma_m: f64,
    /// Neighbouring returns further apart than this (plus 3 % of range) split clusters.
    pub cluster_gap_m: f64,
    /// Clusters wider than this are structure (walls), not obstacles.
    pub max_obstacle_width_m: f64,
    pub min_cluster_points: usize,
    /// Acceleration noise of the constant-velocity model (m/s²).
    pub accel_noise: f64,
    /// χ² gate for 2-D association (99 %: 9.21) and for 1-D radar ranges (99 %: 6.63).
    pub gate_2d: f64,
    pub gate_1d: f64,
    pub tentative_s: f64,
    pub coast_s: f64,
    pub blind_coast_s: f64,
    /// A track the LiDAR has not placed for 0.5 s (hidden in its blanked sector, where the
    /// radar gives only ranges) has its velocity decay with this time constant (s): with
    /// ranges alone a constant-velocity track slides along the range circle, and a person
    /// out of sight is more likely to stop than to keep walking.
    pub hidden_velocity_tau_s: f64,
    /// Structure (a cluster wider than `max_obstacle_width_m`, or a straight one cut by the
    /// blanked sector: a wall) is kept as points this far apart (m) ...
    pub structure_spacing_m: f64,
    /// ... within this distance of the robot (m) ...
    pub structure_range_m: f64,
    /// ... for this long after it was last seen while in the blanked sector (s), and for
    /// `coast_s` while in view (a wall that is not seen where it could be has gone).
    pub structure_memory_s: f64,
    /// Angular obstacles (boxes: a face's ends or a corner beyond the arc's radius) go out
    /// as surface points like walls, not as tracked discs (false: a disc over every return).
    pub angular_as_structure: bool,
    /// New tracks only within this range (m; tracks go on beyond it). Far off, beam
    /// spacing breaks a wall seen at a grazing angle into post-sized pieces, and a track
    /// born on one was later held for minutes by the radar's echo off another wall.
    pub birth_range_m: f64,
    /// Radar echoes that no track and no mapped wall explains: obstacles from their first
    /// frame, as arcs that the robot's motion shrinks ([`crate::range_only`]).
    pub range_only: RangeOnlyConfig,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            lidar_sigma_m: 0.030,
            radar_sigma_m: 0.00505,
            cluster_gap_m: 0.12,
            max_obstacle_width_m: 1.0,
            min_cluster_points: 3,
            accel_noise: 0.5,
            gate_2d: 9.21,
            gate_1d: 6.63,
            tentative_s: 0.6,
            coast_s: 1.5,
            blind_coast_s: 8.0,
            hidden_velocity_tau_s: 1.0,
            structure_spacing_m: 0.15,
            structure_range_m: 3.0,
            structure_memory_s: 20.0,
            angular_as_structure: true,
            birth_range_m: 3.5,
            range_only: RangeOnlyConfig::default(),
        }
    }
}

/// A partly hidden cluster up to this wide is taken for a post or a leg, half seen.
const PARTIAL_POST_WIDTH_M: f64 = 0.3;

/// A circle fitted to one cluster, in the world frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    pub center: [f64; 2],
    pub radius: f64,
    /// Set when the cluster borders returns the LiDAR did not see (its blanked sector): part
    /// of the object is hidden, so the circle is biased towards the visible part and its
    /// width is too small (a post straight ahead, on the sector's edge, jumped 6 cm
    /// sideways between scans). Only the nearest return's range is trusted then.
    pub partial: Option<PartialView>,
}

/// The returns of a partly hidden cluster, for a fit with the track's own radius.
/// Clusters at least this wide (m) have their radius from a circle fit ([`fit_circle`]).
const FIT_CIRCLE_WIDTH_M: f64 = 0.3;

/// Centre and radius of the circle through `points` (geometric least squares, Gauss–Newton
/// from `start`), and the RMS distance of the points from it; `None` when they do not fix
/// it (fewer than 8, or no settling).
fn fit_circle(points: &[[f64; 2]], start: [f64; 2], r0: f64) -> Option<([f64; 2], f64, f64)> {
    if points.len() < 8 {
        return None;
    }
    let mut x = nalgebra::Vector3::new(start[0], start[1], r0);
    for _ in 0..12 {
        let mut jtj = nalgebra::Matrix3::zeros();
        let mut jtr = nalgebra::Vector3::zeros();
        for p in points {
            let (dx, dy) = (p[0] - x[0], p[1] - x[1]);
            let n = dx.hypot(dy).max(1e-9);
            let j = nalgebra::Vector3::new(-dx / n, -dy / n, -1.0);
            jtj += j * j.transpose();
            jtr += j * (n - x[2]);
        }
        let step = jtj.try_inverse()? * jtr;
        x -= step;
        if step.norm() < 1e-6 {
            break;
        }
    }
    let rms = (points.iter().map(|p| ((p[0] - x[0]).hypot(p[1] - x[1]) - x[2]).powi(2)).sum::<f64>()
        / points.len() as f64)
        .sqrt();
    (x.iter().all(|v| v.is_finite()) && x[2] > 0.0).then_some(([x[0], x[1]], x[2], rms))
}

#[derive(Debug, Clone, PartialEq)]
pub struct PartialView {
    pub points: Vec<[f64; 2]>,
}

/// The centre of a circle of radius `r` through `points` (least squares, Gauss–Newton from
/// `start`) and its covariance for returns with range noise `sigma`; `None` when the
/// points do not fix it (too few, or the fit does not settle).
fn fit_fixed_radius(points: &[[f64; 2]], r: f64, start: [f64; 2], sigma: f64) -> Option<([f64; 2], Matrix2<f64>)> {
    if points.len() < 3 {
        return None;
    }
    let mut c = Vector2::new(start[0], start[1]);
    let mut jtj = Matrix2::zeros();
    for _ in 0..8 {
        jtj = Matrix2::zeros();
        let mut jtr = Vector2::zeros();
        for p in points {
            let d = Vector2::new(p[0] - c[0], p[1] - c[1]);
            let n = d.norm().max(1e-9);
            let j = -d / n;
            jtj += j * j.transpose();
            jtr += j * (n - r);
        }
        let step = jtj.try_inverse()? * jtr;
        c -= step;
        if step.norm() < 1e-5 {
            break;
        }
    }
    let cov = jtj.try_inverse()? * (sigma * sigma);
    (c.iter().all(|v| v.is_finite()) && cov.iter().all(|v| v.is_finite())).then_some(([c[0], c[1]], cov))
}

#[derive(Debug, Clone)]
pub struct Track {
    pub id: u32,
    /// (px, py, vx, vy), world.
    pub x: Vector4<f64>,
    pub p: Matrix4<f64>,
    pub radius: f64,
    pub last_sensor: SensorKind,
    pub born_s: f64,
    pub updated_s: f64,
    /// Last LiDAR update of its position (s): the radar's ranges, or the LiDAR's when part
    /// of the object is hidden, do not place a track.
    pub lidar_s: f64,
    pub hits: u32,
    /// The centres the LiDAR measured for it (whole clusters only), over the last
    /// [`VELOCITY_WINDOW_S`]: [`Track::displacement_velocity`].
    pub history: std::collections::VecDeque<(f64, [f64; 2])>,
}

/// Span of measured centres (s) that [`Track::displacement_velocity`] fits.
pub const VELOCITY_WINDOW_S: f64 = 1.5;
/// σ (m) of one measured centre in that fit: the LiDAR's σ and 2 cm for the cluster's fit.
const CENTRE_SIGMA_M: f64 = 0.036;

/// How long after the LiDAR last placed a track it counts as hidden (s): its velocity
/// then decays, and the radar may update it a little outside its cone.
const HIDDEN_AFTER_S: f64 = 0.5;

impl Track {
    pub fn confirmed(&self) -> bool {
        self.hits >= 2
    }

    /// Whether the LiDAR has not placed it for [`HIDDEN_AFTER_S`] at `now_s`.
    pub fn hidden(&self, now_s: f64) -> bool {
        now_s - self.lidar_s > HIDDEN_AFTER_S
    }

    pub fn center(&self) -> [f64; 2] {
        [self.x[0], self.x[1]]
    }

    /// The velocity of a straight-line fit to the measured centres of the last
    /// [`VELOCITY_WINDOW_S`] (least squares per axis) and the σ of each component, when at
    /// least 4 centres over 0.5 s are there. The filter's own velocity is uncertain by
    /// ±0.24 m/s at the shipped acceleration noise (its steady state), so a person walking
    /// at 0.3 m/s is not distinguishable from standing still by it; over 1.5 s of centres
    /// the fit's σ is about 0.03 m/s. `None` too once the LiDAR has not measured it for
    /// [`HIDDEN_AFTER_S`] at `now_s` (hidden, its velocity decays instead).
    pub fn displacement_velocity(&self, now_s: f64) -> Option<([f64; 2], f64)> {
        let n = self.history.len();
        let (t0, t1) = (self.history.front()?.0, self.history.back()?.0);
        if n < 4 || t1 - t0 < 0.5 || now_s - t1 > HIDDEN_AFTER_S {
            return None;
        }
        let tm = self.history.iter().map(|h| h.0).sum::<f64>() / n as f64;
        let xm = self.history.iter().map(|h| h.1[0]).sum::<f64>() / n as f64;
        let ym = self.history.iter().map(|h| h.1[1]).sum::<f64>() / n as f64;
        let stt: f64 = self.history.iter().map(|h| (h.0 - tm).powi(2)).sum();
        let stx: f64 = self.history.iter().map(|h| (h.0 - tm) * (h.1[0] - xm)).sum();
        let sty: f64 = self.history.iter().map(|h| (h.0 - tm) * (h.1[1] - ym)).sum();
        (stt > 0.0).then(|| ([stx / stt, sty / stt], CENTRE_SIGMA_M / stt.sqrt()))
    }

    fn remember(&mut self, now: f64, center: [f64; 2]) {
        self.history.push_back((now, center));
        while self.history.front().is_some_and(|h| now - h.0 > VELOCITY_WINDOW_S) {
            self.history.pop_front();
        }
    }
}

/// Where the sensors look, in the robot frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coverage {
    /// LiDAR blanked sector: [start, start + width) bearings (rad).
    pub blind_start: f64,
    pub blind_width: f64,
    pub lidar_max_m: f64,
}

pub(crate) fn in_sector(bearing: f64, start: f64, width: f64) -> bool {
    (bearing - start).rem_euclid(std::f64::consts::TAU) < width
}

/// Splits a scan (sorted by bearing) into clusters and fits a circle to each small one,
/// the whole scan seen from one pose (a robot standing still).
pub fn detect(scan: &LidarScan, robot: &Pose2D, cfg: &TrackerConfig) -> Vec<Detection> {
    detect_moving(scan, |_| *robot, cfg, &mut Surfaces::default())
}

/// What a scan shows besides its obstacles: surface points (walls, boxes), and where a
/// straight wall runs on into the blanked sector.
#[derive(Debug, Default, Clone)]
pub struct Surfaces {
    pub points: Vec<[f64; 2]>,
    pub into_sector: Vec<WallRun>,
}

impl Surfaces {
    pub fn clear(&mut self) {
        self.points.clear();
        self.into_sector.clear();
    }
}

/// A wall's last visible return before the blanked sector, and the wall's direction on
/// into it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallRun {
    pub from: [f64; 2],
    pub dir: [f64; 2],
}

/// How far a wall is assumed to run on into the blanked sector (m).
const WALL_RUN_M: f64 = 3.0;

/// Structure points up to this far apart (m; twice their spacing) are one wall between.
const WALL_GAP_M: f64 = 0.35;

/// The nearest point to `sensor` of segment `a`–`b` inside its cone of `fov` (infinite if
/// none): the foot of the perpendicular if inside, else an end inside or where a cone edge
/// crosses the segment (distance along a segment is convex).
fn segment_range_in_cone(a: [f64; 2], b: [f64; 2], sensor: &Pose2D, fov: f64) -> f64 {
    let o = [sensor.x, sensor.y];
    let ab = [b[0] - a[0], b[1] - a[1]];
    let len2 = ab[0] * ab[0] + ab[1] * ab[1];
    let t = if len2 > 0.0 { (((o[0] - a[0]) * ab[0] + (o[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0) } else { 0.0 };
    let foot = [a[0] + t * ab[0], a[1] + t * ab[1]];
    let mut best = [foot, a, b]
        .into_iter()
        .filter(|p| in_cone(*p, sensor, fov, 0.0))
        .map(|p| dist(p, o))
        .fold(f64::INFINITY, f64::min);
    for side in [-1.0, 1.0] {
        let ang = sensor.yaw + side * fov / 2.0;
        let d = [ang.cos(), ang.sin()];
        // o + s·d = a + u·ab
        let den = d[0] * ab[1] - d[1] * ab[0];
        if den.abs() < 1e-12 {
            continue;
        }
        let ao = [a[0] - o[0], a[1] - o[1]];
        let s_ray = (ao[0] * ab[1] - ao[1] * ab[0]) / den;
        let u = (ao[0] * d[1] - ao[1] * d[0]) / den;
        if s_ray > 0.0 && (0.0..=1.0).contains(&u) {
            best = best.min(s_ray);
        }
    }
    best
}

/// One return, placed in the world with the robot's pose when it was taken.
#[derive(Debug, Clone, Copy)]
struct Placed {
    world: [f64; 2],
    /// Where the sensor was (line of sight for the circle fit).
    origin: [f64; 2],
    range: f64,
}

/// Principal axis fit of points: (centroid, unit direction, extent along it, RMS distance
/// across it).
fn line_fit(pts: &[[f64; 2]]) -> ([f64; 2], [f64; 2], f64, f64) {
    let n = pts.len().max(1) as f64;
    let m = [pts.iter().map(|p| p[0]).sum::<f64>() / n, pts.iter().map(|p| p[1]).sum::<f64>() / n];
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in pts {
        let (dx, dy) = (p[0] - m[0], p[1] - m[1]);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let d = [angle.cos(), angle.sin()];
    let (mut lo, mut hi, mut across) = (f64::INFINITY, f64::NEG_INFINITY, 0.0);
    for p in pts {
        let (dx, dy) = (p[0] - m[0], p[1] - m[1]);
        let along = dx * d[0] + dy * d[1];
        lo = lo.min(along);
        hi = hi.max(along);
        across += (dx * d[1] - dy * d[0]).powi(2);
    }
    (m, d, (hi - lo).max(0.0), (across / n).sqrt())
}

/// A cluster of returns and whether its ends border returns the LiDAR did not see (blanked
/// sector, out of range): there the object may go on.
struct Cluster {
    pts: Vec<Placed>,
    /// The blanked sector hides what lies before the first / after the last return.
    open_start: bool,
    open_end: bool,
    /// A nearer return next to the first / last one hides what lies beyond it.
    occluded_start: bool,
    occluded_end: bool,
}

/// [`detect`] for a robot that moved during the revolution: `pose_at(t)` is the robot's
/// pose `t` seconds after the scan's first sample, and every return is placed with the
/// pose of its own time (de-skew: at 0.8 rad/s a 180 ms revolution turns by 8°, 11 cm at
/// 0.8 m).
///
/// Walls are not obstacles here (the workspace bounds keep the robot off them): a cluster
/// wider than `max_obstacle_width_m` is structure, and so is a straight one cut short by
/// unseen returns, a piece of wall whose rest lies in the blanked sector. A cluster keeps
/// growing across a gap where the returns continue its straight line (a wall seen at a
/// grazing angle, its returns far apart), so a wall does not fall apart into small pieces.
///
/// The structure's returns, `structure_spacing_m` apart, go to `structure` (world frame).
pub fn detect_moving(
    scan: &LidarScan,
    pose_at: impl Fn(f64) -> Pose2D,
    cfg: &TrackerConfig,
    surfaces: &mut Surfaces,
) -> Vec<Detection> {
    let mut clusters: Vec<Cluster> = Vec::new();
    // Whether the previous point (cyclically: the scan's last for its first) was blanked,
    // and whether it was a return.
    let mut after_gap = false;
    let mut after_return = false;
    let blanked = |bearing: f32| {
        scan.blind_width_rad > 0.0
            && in_sector(bearing as f64, scan.blind_start_rad as f64, scan.blind_width_rad as f64)
    };
    for p in scan.points() {
        if !p.range_m.is_finite() {
            // Only the blanked sector hides a continuation; no return elsewhere means
            // nothing within range (and ends what a blanked stretch before it hid).
            after_gap = blanked(p.angle_rad);
            if after_gap
                && after_return
                && let Some(c) = clusters.last_mut()
            {
                c.open_end = true;
            }
            after_return = false;
            continue;
        }
        after_return = true;
        let pose = pose_at(scan.time_of(p.angle_rad));
        let (a, r) = (pose.yaw + p.angle_rad as f64, p.range_m as f64);
        let q = Placed { world: [pose.x + r * a.cos(), pose.y + r * a.sin()], origin: [pose.x, pose.y], range: r };
        let join = clusters.last().and_then(|c| c.pts.last().map(|l| (c, l))).is_some_and(|(c, last)| {
            let gap = dist(q.world, last.world);
            if gap <= cfg.cluster_gap_m + 0.03 * r {
                return true;
            }
            // A straight run continuing across a wider gap.
            let tail: Vec<[f64; 2]> = c.pts.iter().rev().take(10).map(|p| p.world).collect();
            if tail.len() < 4 || gap > 0.8 {
                return false;
            }
            let (m, d, _, across) = line_fit(&tail);
            let off = ((q.world[0] - m[0]) * d[1] - (q.world[1] - m[1]) * d[0]).abs();
            across < 1.5 * cfg.lidar_sigma_m && off < 2.0 * cfg.lidar_sigma_m
        });
        if join {
            clusters.last_mut().expect("joined").pts.push(q);
        } else {
            let mut occluded_start = false;
            if let Some(c) = clusters.last_mut()
                && !after_gap
            {
                // Ended by a farther return: the object's own edge. By a nearer one: that
                // one stands in front of whatever continues.
                c.open_end = false;
                let last = c.pts.last().expect("non-empty").range;
                c.occluded_end = q.range < last;
                occluded_start = last < q.range;
            }
            clusters.push(Cluster {
                pts: vec![q],
                open_start: after_gap,
                open_end: false,
                occluded_start,
                occluded_end: false,
            });
        }
        after_gap = false;
    }
    // Cyclically, the scan's last return precedes its first: a blanked one at either end
    // hides what the clusters at both ends may continue into (a post straight ahead, on
    // the edge of a sector that starts at 0°, is seen only at the scan's end).
    let (first, last) = (scan.points().first(), scan.points().last());
    let unseen = |p: Option<&ipc_types::LidarPoint>| p.is_some_and(|p| !p.range_m.is_finite() && blanked(p.angle_rad));
    let seen = |p: Option<&ipc_types::LidarPoint>| p.is_some_and(|p| p.range_m.is_finite());
    if unseen(last)
        && seen(first)
        && let Some(c) = clusters.first_mut()
    {
        c.open_start = true;
    }
    if unseen(first)
        && seen(last)
        && let Some(c) = clusters.last_mut()
    {
        c.open_end = true;
    }
    // The scan wraps at 2π: the last cluster may continue the first.
    if clusters.len() > 1 {
        let (first, last) = (clusters[0].pts[0], *clusters.last().unwrap().pts.last().unwrap());
        let adjacent = !clusters[0].open_start && !clusters.last().unwrap().open_end;
        if adjacent && dist(first.world, last.world) <= cfg.cluster_gap_m + 0.03 * first.range {
            let tail = clusters.pop().unwrap();
            clusters[0].pts.splice(0..0, tail.pts);
            clusters[0].open_start = tail.open_start;
            clusters[0].occluded_start = tail.occluded_start;
        } else if adjacent && seen(scan.points().first()) && seen(scan.points().last()) {
            clusters[0].occluded_start = last.range < first.range;
            clusters.last_mut().unwrap().occluded_end = first.range < last.range;
        }
    }
    clusters
        .iter()
        .filter(|cl| cl.pts.len() >= cfg.min_cluster_points)
        .filter_map(|cl| {
            let world: Vec<[f64; 2]> = cl.pts.iter().map(|p| p.world).collect();
            let (mean, _, length, across) = line_fit(&world);
            let width = dist(world[0], *world.last().unwrap()).max(length);
            let straight = across < 1.2 * cfg.lidar_sigma_m && length >= 0.35;
            // Hidden at both ends (by the sector or a nearer object), a small piece has no
            // edge of its own to size or place a disc by: it is a glimpse of something
            // behind, mostly a wall beside a person at the sector's edge. Kept as surface
            // points: a track over it slid along the wall with the sector's edge, and the
            // radar's echo off the wall then held it in the sector for minutes.
            let glimpse = (cl.open_start || cl.occluded_start) && (cl.open_end || cl.occluded_end);
            if width > cfg.max_obstacle_width_m
                || (straight && (cl.open_start || cl.open_end))
                || (glimpse && width <= PARTIAL_POST_WIDTH_M)
            {
                surface_points(&world, cfg.structure_spacing_m, &mut surfaces.points);
                // Where it runs into the sector, a wall (wider than any obstacle: not a
                // box's face) goes on as straight as its last half metre (of a room's
                // corner, only that side is straight).
                let wall = width > cfg.max_obstacle_width_m;
                for (open, from_end) in [(wall && cl.open_end, true), (wall && cl.open_start, false)] {
                    let from = if from_end { *world.last().expect("non-empty") } else { world[0] };
                    let tail: Vec<[f64; 2]> = world.iter().copied().filter(|p| dist(*p, from) <= 0.6).collect();
                    let (m, d, length, across) = line_fit(&tail);
                    if !open || tail.len() < 4 || length < 0.3 || across > 1.5 * cfg.lidar_sigma_m {
                        continue;
                    }
                    // The fitted direction, pointing from the tail's middle out past `from`.
                    let sign = if (from[0] - m[0]) * d[0] + (from[1] - m[1]) * d[1] >= 0.0 { 1.0 } else { -1.0 };
                    surfaces.into_sector.push(WallRun { from, dir: [sign * d[0], sign * d[1]] });
                }
                return None;
            }
            // The outermost returns lie on average half a beam step inside the edges.
            let range = cl.pts.iter().map(|p| p.range).sum::<f64>() / cl.pts.len() as f64;
            let step = std::f64::consts::TAU / scan.count.max(1) as f64;
            // The visible arc is the near half of the circle: push the mean point back
            // along the line of sight by the radius.
            let radius = ((width + range * step) / 2.0).clamp(0.05, cfg.max_obstacle_width_m / 2.0);
            let open = cl.open_start || cl.open_end;
            if open && width <= PARTIAL_POST_WIDTH_M {
                // Part of a small object is hidden: the mean is biased towards the visible
                // part, but the nearest return is near the surface point facing the sensor
                // (the hidden part lies beyond the sector's edge, the visible one before
                // it), so the centre is behind that return along its line of sight.
                let near = cl.pts.iter().min_by(|a, b| a.range.total_cmp(&b.range)).expect("non-empty");
                let (dx, dy) = (near.world[0] - near.origin[0], near.world[1] - near.origin[1]);
                let d = dx.hypot(dy).max(1e-6);
                // Half hidden, its visible width is one radius; more visible, up to two:
                // take the larger (safe) one.
                let radius = width.clamp(0.05, cfg.max_obstacle_width_m / 2.0);
                let center = [near.world[0] + radius * dx / d, near.world[1] + radius * dy / d];
                let partial = Some(PartialView { points: world });
                return Some(Detection { center, radius, partial });
            }
            // A larger one (a piece of a box, a wall's corner) is kept as the circle over its
            // visible part, which covers what is seen.
            let o = cl.pts[cl.pts.len() / 2].origin;
            let (dx, dy) = (mean[0] - o[0], mean[1] - o[1]);
            let d = dx.hypot(dy).max(1e-6);
            let center = [mean[0] + radius * dx / d, mean[1] + radius * dy / d];
            // An angular one's disc covers every return: a box seen face on (a straight
            // cluster) has its corners w/√2 from the centre, not w/2 (they stuck out 0.1 m
            // and were passed inside d_safe); one seen across a corner has the corner nearer
            // than the arc's mean. Round ones (posts, people) keep the arc's radius: their
            // returns lie on it, and the noise of the farthest would only inflate it.
            // Told apart by the returns' distances from the centre: a round one's ends (the
            // tangent points) lie on its radius, a box face's ends (its corners) 0.1 m beyond;
            // a corner seen end on lies 0.18 m beyond. (Measured on people of radius 0.2 m:
            // ends at most 0.072 m beyond, the nearest returns up to 0.13 m, as the centre
            // is pushed back from the arc's mean by a full radius.)
            let covering = world.iter().map(|p| dist(*p, center)).fold(radius, f64::max);
            let ends = dist(world[0], center).max(dist(*world.last().expect("non-empty"), center));
            let sigma = cfg.lidar_sigma_m;
            let angular =
                width > PARTIAL_POST_WIDTH_M && (ends > radius + 3.0 * sigma || covering > radius + 5.0 * sigma);
            if angular && cfg.angular_as_structure {
                // Its faces as surface points: the controller then keeps d_safe from the
                // faces, not from a disc over the corners that closed the way beside a box.
                surface_points(&world, cfg.structure_spacing_m, &mut surfaces.points);
                return None;
            }
            let radius = if angular { covering.min(cfg.max_obstacle_width_m / 2.0) } else { radius };
            // A round one seen whole: the chord between its outermost returns is shorter than
            // its diameter (the returns near the tangent points, at grazing incidence, are
            // few), which made a 0.30 m post 0.25 m. A circle fitted to the returns gives
            // its radius when it fits them (RMS within the LiDAR's σ) and says it is larger
            // (a smaller one is never taken: the chord's covers what is seen).
            // Only wide ones: on small posts the fit's noise split one object into two tracks.
            let fits = !(angular || open) && width >= FIT_CIRCLE_WIDTH_M;
            let (center, radius) = match (!fits, if fits { fit_circle(&world, center, radius) } else { None }) {
                (false, Some((c, r, rms)))
                    if rms <= 1.5 * sigma && r > radius && r <= 1.5 * radius && r <= cfg.max_obstacle_width_m / 2.0 =>
                {
                    (c, r)
                }
                _ => (center, radius),
            };
            let partial = open.then(|| PartialView { points: world.clone() });
            Some(Detection { center, radius, partial })
        })
        .collect()
}

/// `world`'s returns thinned to about `spacing` apart (both ends kept), onto `out`.
fn surface_points(world: &[[f64; 2]], spacing: f64, out: &mut Vec<[f64; 2]>) {
    let mut last: Option<[f64; 2]> = None;
    for (i, p) in world.iter().enumerate() {
        let end = i + 1 == world.len();
        if last.is_none_or(|l| dist(l, *p) >= spacing || (end && dist(l, *p) > 0.3 * spacing)) {
            out.push(*p);
            last = Some(*p);
        }
    }
}

/// Whether `p` lies in a radar's cone of `fov` (rad) from `sensor`, widened by `slack` (rad)
/// on both sides.
fn in_cone(p: [f64; 2], sensor: &Pose2D, fov: f64, slack: f64) -> bool {
    let (dx, dy) = (p[0] - sensor.x, p[1] - sensor.y);
    in_sector(dy.atan2(dx) - sensor.yaw + fov / 2.0 + slack, 0.0, fov + 2.0 * slack)
}

/// Whether the LiDAR cannot see `p` from `robot`: in the blanked sector widened by `margin`
/// (rad) on both sides, or beyond its range.
fn out_of_view(p: [f64; 2], robot: &Pose2D, coverage: &Coverage, margin: f64) -> bool {
    let (dx, dy) = (p[0] - robot.x, p[1] - robot.y);
    in_sector(dy.atan2(dx) - robot.yaw, coverage.blind_start - margin, coverage.blind_width + 2.0 * margin)
        || dx.hypot(dy) > coverage.lidar_max_m
}

/// A point of structure (a wall) the LiDAR saw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StructurePoint {
    pub p: [f64; 2],
    pub seen_s: f64,
}

/// Most structure points remembered; the oldest go first.
const MAX_STRUCTURE_POINTS: usize = 2000;

/// Kalman update of a track with a range `rho` (variance `r`) from `origin` to its surface.
fn range_correction(t: &mut Track, origin: [f64; 2], rho: f64, r: f64) {
    let (dx, dy) = (t.x[0] - origin[0], t.x[1] - origin[1]);
    let dist = (dx * dx + dy * dy).sqrt().max(1e-6);
    let h = Vector4::new(dx / dist, dy / dist, 0.0, 0.0);
    let s = (h.transpose() * t.p * h)[0] + r;
    let k = t.p * h / s;
    t.x += k * (rho - (dist - t.radius));
    let ikh = Matrix4::identity() - k * h.transpose();
    t.p = ikh * t.p * ikh.transpose() + k * k.transpose() * r;
    t.p = (t.p + t.p.transpose()) * 0.5;
}

#[derive(Debug, Clone)]
pub struct Tracker {
    pub cfg: TrackerConfig,
    pub tracks: Vec<Track>,
    /// Points of structure (walls) near the robot.
    pub structure: Vec<StructurePoint>,
    /// Where the last scan's straight walls run on into the blanked sector, and when.
    wall_runs: Vec<WallRun>,
    wall_runs_s: f64,
    /// The radar's echoes that nothing else explains, as shrinking arcs.
    pub range_only: RangeOnly,
    next_id: u32,
    now_s: f64,
}

/// A range-only obstacle that localised is assumed this round (m) when it becomes a
/// track: the echo gives its near surface, not its size.
const RADAR_BORN_RADIUS_M: f64 = 0.1;

/// An echo this close (m) to a confirmed track's surface, in the cone, is that track's
/// even outside its gate ...
const NEAR_TRACK_M: f64 = 0.25;
/// ... unless it is more than this (m) nearer than that surface: the radar ranges the
/// nearest thing in its cone, so an echo well short of a known obstacle is something else,
/// in front of it. (A post in the blanked sector 0.2 m nearer than a post the LiDAR tracked
/// had its echoes taken for the far one's, and the robot drove to 0.37 m of it unseen.) A
/// track whose radius is a little small, or a post seen partly, stays within it.
const NEARER_THAN_TRACK_M: f64 = 0.10;

/// A particle this close to a confirmed track's surface or to a wall point (m) is what
/// that track or wall already represents.
const EXPLAINED_WITHIN_M: f64 = 0.1;

impl Tracker {
    pub fn new(cfg: TrackerConfig) -> Self {
        Self {
            range_only: RangeOnly::new(cfg.range_only.clone()),
            cfg,
            tracks: Vec::new(),
            structure: Vec::new(),
            wall_runs: Vec::new(),
            wall_runs_s: f64::NEG_INFINITY,
            next_id: 1,
            now_s: 0.0,
        }
    }

    /// Constant-velocity prediction to `t` (s).
    pub fn predict(&mut self, t: f64) {
        let dt = t - self.now_s;
        self.now_s = t;
        if dt <= 0.0 {
            return;
        }
        let mut f = Matrix4::identity();
        f[(0, 2)] = dt;
        f[(1, 3)] = dt;
        let q = self.cfg.accel_noise.powi(2);
        let (dt2, dt3, dt4) = (dt * dt, dt * dt * dt, dt * dt * dt * dt);
        let mut qm = Matrix4::zeros();
        for (i, j) in [(0, 2), (1, 3)] {
            qm[(i, i)] = dt4 / 4.0 * q;
            qm[(i, j)] = dt3 / 2.0 * q;
            qm[(j, i)] = dt3 / 2.0 * q;
            qm[(j, j)] = dt2 * q;
        }
        let tau = self.cfg.hidden_velocity_tau_s;
        let decay = (-dt / tau.max(1e-3)).exp();
        let mut f_hidden = Matrix4::identity();
        f_hidden[(0, 2)] = tau * (1.0 - decay);
        f_hidden[(1, 3)] = tau * (1.0 - decay);
        f_hidden[(2, 2)] = decay;
        f_hidden[(3, 3)] = decay;
        let now = self.now_s;
        for t in &mut self.tracks {
            let f = if tau > 0.0 && t.hidden(now) { &f_hidden } else { &f };
            t.x = f * t.x;
            t.p = f * t.p * f.transpose() + qm;
        }
    }

    /// LiDAR detections at time `t` (already predicted to `t`).
    pub fn update_lidar(&mut self, detections: &[Detection], robot: &Pose2D) {
        let sigma = self.cfg.lidar_sigma_m;
        let mut used = vec![false; detections.len()];
        // Greedy nearest-neighbour in Mahalanobis distance, confirmed tracks first.
        let mut order: Vec<usize> = (0..self.tracks.len()).collect();
        order.sort_by_key(|&i| std::cmp::Reverse(self.tracks[i].hits));
        for ti in order {
            let t = &self.tracks[ti];
            let s = t.p.fixed_view::<2, 2>(0, 0) + Matrix2::identity() * (sigma * sigma + 0.02f64.powi(2));
            let Some(s_inv) = s.try_inverse() else { continue };
            let best = detections
                .iter()
                .enumerate()
                .filter(|(j, _)| !used[*j])
                .map(|(j, d)| match &d.partial {
                    // A partly hidden cluster's centre is a guess; whether its returns lie on
                    // the track's circle says if it is the same object (RMS distance to the
                    // circle, in units of 5 cm: gated at 15 cm).
                    Some(view) if t.confirmed() && 2.0 * t.radius <= PARTIAL_POST_WIDTH_M => {
                        let ms = view.points.iter().map(|p| (dist(*p, t.center()) - t.radius).powi(2)).sum::<f64>()
                            / view.points.len().max(1) as f64;
                        (j, ms / 0.05f64.powi(2))
                    }
                    _ => {
                        let y = Vector2::new(d.center[0] - t.x[0], d.center[1] - t.x[1]);
                        (j, (y.transpose() * s_inv * y)[0])
                    }
                })
                .filter(|(_, m)| *m < self.cfg.gate_2d)
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((j, _)) = best {
                used[j] = true;
                let d = &detections[j];
                let t = &self.tracks[ti];
                let r_fit = Matrix2::identity() * (sigma * sigma + 0.02f64.powi(2));
                match &d.partial {
                    // Part hidden: the returns fitted with the track's radius, their
                    // covariance saying how little a short arc fixes; the width says
                    // nothing of the radius then.
                    Some(view) if t.confirmed() && t.radius <= PARTIAL_POST_WIDTH_M => {
                        if let Some((c, cov)) = fit_fixed_radius(&view.points, t.radius, t.center(), sigma) {
                            self.correct_center(ti, c, cov + r_fit, None);
                        }
                    }
                    _ => {
                        self.correct_center(ti, d.center, r_fit, Some(d.radius));
                        let now = self.now_s;
                        self.tracks[ti].remember(now, d.center);
                    }
                }
            }
        }
        for (j, d) in detections.iter().enumerate() {
            let range = (d.center[0] - robot.x).hypot(d.center[1] - robot.y) - d.radius;
            if !used[j] && range <= self.cfg.birth_range_m {
                self.birth(d);
            }
        }
    }

    /// A LiDAR measurement of the centre with covariance `r` (and of the radius).
    fn correct_center(&mut self, ti: usize, center: [f64; 2], r: Matrix2<f64>, radius: Option<f64>) {
        let now = self.now_s;
        let t = &mut self.tracks[ti];
        let h = SMatrix::<f64, 2, 4>::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
        let s = h * t.p * h.transpose() + r;
        let Some(s_inv) = s.try_inverse() else { return };
        let k = t.p * h.transpose() * s_inv;
        let y = Vector2::new(center[0] - t.x[0], center[1] - t.x[1]);
        t.x += k * y;
        let ikh = Matrix4::identity() - k * h;
        t.p = ikh * t.p * ikh.transpose() + k * r * k.transpose();
        t.p = (t.p + t.p.transpose()) * 0.5;
        if let Some(radius) = radius {
            t.radius = 0.8 * t.radius + 0.2 * radius;
        }
        t.last_sensor = SensorKind::Lidar;
        t.updated_s = now;
        t.lidar_s = now;
        t.hits = t.hits.saturating_add(1);
    }

    fn birth(&mut self, d: &Detection) {
        let mut p = Matrix4::zeros();
        p[(0, 0)] = 0.05f64.powi(2);
        p[(1, 1)] = 0.05f64.powi(2);
        p[(2, 2)] = 0.5f64.powi(2);
        p[(3, 3)] = 0.5f64.powi(2);
        self.tracks.push(Track {
            id: self.next_id,
            x: Vector4::new(d.center[0], d.center[1], 0.0, 0.0),
            p,
            radius: d.radius,
            last_sensor: SensorKind::Lidar,
            born_s: self.now_s,
            updated_s: self.now_s,
            lidar_s: self.now_s,
            history: std::collections::VecDeque::from([(self.now_s, d.center)]),
            hits: 1,
        });
        self.next_id += 1;
    }

    /// Range-only radar peaks from a sensor at `sensor` (world pose) with cone `fov` and
    /// measured span `range` (m): each peak updates the best-gated confirmed track inside the
    /// cone; the peaks that neither a track nor a mapped wall explains feed the range-only
    /// arcs, and an arc that localised becomes a track. Returns the tracks updated.
    pub fn update_radar(&mut self, ranges: &[f64], sensor: &Pose2D, fov: f64, range: (f64, f64)) -> usize {
        let mut unexplained = Vec::with_capacity(ranges.len());
        let updated = self.assign_radar(ranges, sensor, fov, &mut unexplained);
        self.update_range_only(&unexplained, sensor, fov, range);
        updated
    }

    fn update_range_only(&mut self, unexplained: &[f64], sensor: &Pose2D, fov: f64, range: (f64, f64)) {
        let origin = [sensor.x, sensor.y];
        let reach = range.1 + 0.5;
        // What tracks and walls near the cone already represent.
        let discs: Vec<([f64; 2], f64)> = self
            .tracks
            .iter()
            .filter(|t| t.confirmed() && dist(t.center(), origin) < reach + t.radius)
            .map(|t| (t.center(), t.radius + EXPLAINED_WITHIN_M))
            .chain(
                self.structure
                    .iter()
                    .filter(|p| dist(p.p, origin) < reach && in_cone(p.p, sensor, fov, 0.2))
                    .map(|p| (p.p, EXPLAINED_WITHIN_M)),
            )
            .collect();
        let explained = |p: [f64; 2]| discs.iter().any(|(c, r)| dist(p, *c) < *r);
        let frame =
            Frame { sensor: *sensor, fov_rad: fov, range_min_m: range.0, range_max_m: range.1, ranges: unexplained };
        let localised = self.range_only.update(self.now_s, &frame, &explained);
        for c in localised {
            self.birth_from_radar(&c);
        }
    }

    /// A track for a range-only obstacle that localised: its centre one assumed radius
    /// beyond the surface point, seen from where the sensor was.
    fn birth_from_radar(&mut self, c: &Collapsed) {
        let (dx, dy) = (c.surface[0] - c.sensor[0], c.surface[1] - c.sensor[1]);
        let n = dx.hypot(dy).max(1e-6);
        let r = RADAR_BORN_RADIUS_M;
        let center = [c.surface[0] + dx / n * r, c.surface[1] + dy / n * r];
        let mut p = Matrix4::zeros();
        let s = c.spread_m.max(0.03);
        p[(0, 0)] = s * s;
        p[(1, 1)] = s * s;
        p[(2, 2)] = 0.3f64.powi(2);
        p[(3, 3)] = 0.3f64.powi(2);
        self.tracks.push(Track {
            id: self.next_id,
            x: Vector4::new(center[0], center[1], 0.0, 0.0),
            p,
            radius: r,
            last_sensor: SensorKind::Radar,
            born_s: self.now_s,
            updated_s: self.now_s,
            // Never placed by the LiDAR: hidden from the start.
            lidar_s: f64::NEG_INFINITY,
            hits: 2,
            history: std::collections::VecDeque::new(),
        });
        self.next_id += 1;
    }

    /// Removes the range-only particles that `scan` (taken from `robot`) shows free: a
    /// return, or no return within range, at least 0.15 m beyond them, outside the blanked
    /// sector (widened 2°).
    pub fn clear_seen_free(&mut self, scan: &LidarScan, robot: &Pose2D) {
        let pts = scan.points();
        if pts.is_empty() || self.range_only.particle_count() == 0 {
            return;
        }
        let tol = 1f64.to_radians();
        let margin = 2f64.to_radians();
        let (start, width) = (scan.blind_start_rad as f64, scan.blind_width_rad as f64);
        let max = scan.range_max_m as f64;
        self.range_only.clear(|p| {
            let (dx, dy) = (p[0] - robot.x, p[1] - robot.y);
            let d = dx.hypot(dy);
            if !(0.2..max).contains(&d) {
                return false;
            }
            let b = (dy.atan2(dx) - robot.yaw).rem_euclid(std::f64::consts::TAU);
            if width > 0.0 && in_sector(b, start - margin, width + 2.0 * margin) {
                return false;
            }
            let lo = pts.partition_point(|q| (q.angle_rad as f64) < b - tol);
            let mut seen = false;
            let mut nearest = f64::INFINITY;
            for q in pts[lo..].iter().take_while(|q| (q.angle_rad as f64) <= b + tol) {
                seen = true;
                if q.range_m.is_finite() {
                    nearest = nearest.min(q.range_m as f64);
                }
            }
            seen && nearest > d + 0.15
        });
    }

    /// Assigns the peaks to tracks (see [`update_radar`](Self::update_radar)); the ones
    /// left that no wall explains go to `unexplained`.
    fn assign_radar(&mut self, ranges: &[f64], sensor: &Pose2D, fov: f64, unexplained: &mut Vec<f64>) -> usize {
        let sigma = self.cfg.radar_sigma_m;
        let mut updated = 0;
        let mut taken = vec![false; self.tracks.len()];
        // A range that a wall the LiDAR mapped explains (its nearest point in the cone) is
        // the wall, not a person: it must not drag a track there.
        let wall = self.structure_range(sensor, fov).min(self.wall_run_range(sensor, fov));
        for &rho in ranges {
            if !rho.is_finite() || (rho - wall).abs() < 0.1 {
                continue;
            }
            let mut best: Option<(usize, f64)> = None;
            for (i, t) in self.tracks.iter().enumerate() {
                if taken[i] || !t.confirmed() {
                    continue;
                }
                // A track the LiDAR no longer places may lag outside the cone the person
                // walked into (its velocity decays): look a little wider for it.
                let hidden = t.hidden(self.now_s);
                if !in_cone(t.center(), sensor, fov, if hidden { 0.45 } else { 0.1 }) {
                    continue;
                }
                let (dx, dy) = (t.x[0] - sensor.x, t.x[1] - sensor.y);
                let dist = (dx * dx + dy * dy).sqrt().max(1e-6);
                let h = Vector4::new(dx / dist, dy / dist, 0.0, 0.0);
                let s = (h.transpose() * t.p * h)[0] + sigma * sigma + 0.01f64.powi(2);
                let y = rho - (dist - t.radius);
                let m = y * y / s;
                // Within the χ² gate, or for a hidden track within 0.3 m: its velocity
                // decays (hidden_velocity_tau_s), so one that walks on falls behind its
                // ranges. Not for one the LiDAR places: a wall's echo 0.27 m short of a
                // person just outside the cone took their track into the sector for good.
                if (m < self.cfg.gate_1d || (hidden && y.abs() < 0.3)) && best.is_none_or(|b| m < b.1) {
                    best = Some((i, m));
                }
            }
            if let Some((i, _)) = best {
                taken[i] = true;
                self.correct_range(i, rho, sensor, fov, sigma);
                updated += 1;
            } else if !self.near_a_track(rho, sensor, fov) {
                unexplained.push(rho);
            }
        }
        updated
    }

    /// Whether a confirmed track in the cone has its surface within
    /// [`NEAR_TRACK_M`] of range `rho`: an echo the gate refused (a track whose radius or
    /// place is a little off, a post seen partly) that is still most likely that object. It
    /// updates nothing, and it starts no range-only arc beside a known obstacle.
    fn near_a_track(&self, rho: f64, sensor: &Pose2D, fov: f64) -> bool {
        self.tracks.iter().filter(|t| t.confirmed()).any(|t| {
            let d = dist(t.center(), [sensor.x, sensor.y]);
            let half = (t.radius / d.max(1e-6)).min(1.0).asin();
            let off = rho - (d - t.radius);
            in_cone(t.center(), sensor, fov, half + 0.1) && off > -NEARER_THAN_TRACK_M && off < NEAR_TRACK_M
        })
    }

    fn correct_range(&mut self, i: usize, rho: f64, sensor: &Pose2D, fov: f64, sigma: f64) {
        let now = self.now_s;
        let t = &mut self.tracks[i];
        // The surface point hit is uncertain with the radius: add that to the range noise.
        range_correction(t, [sensor.x, sensor.y], rho, sigma * sigma + 0.01f64.powi(2));
        // The echo came from inside the cone: a track outside it is pulled to its edge (a
        // bearing pseudo-measurement, σ 0.08 rad), where the person must at least be.
        let (dx, dy) = (t.x[0] - sensor.x, t.x[1] - sensor.y);
        let r2 = (dx * dx + dy * dy).max(1e-6);
        let bearing = crate::filter::wrap(dy.atan2(dx) - sensor.yaw);
        let edge = fov / 2.0 - 0.03;
        if bearing.abs() > edge {
            let h = Vector4::new(-dy / r2, dx / r2, 0.0, 0.0);
            let r = 0.08f64.powi(2);
            let s = (h.transpose() * t.p * h)[0] + r;
            let k = t.p * h / s;
            t.x += k * (edge.copysign(bearing) - bearing);
            let ikh = Matrix4::identity() - k * h.transpose();
            t.p = ikh * t.p * ikh.transpose() + k * k.transpose() * r;
            t.p = (t.p + t.p.transpose()) * 0.5;
        }
        t.last_sensor = SensorKind::Radar;
        t.updated_s = now;
    }

    /// Structure seen in a scan (points `structure_spacing_m` apart): a point near a
    /// remembered one refreshes it, the others are added.
    pub fn update_structure(&mut self, surfaces: &Surfaces) {
        let now = self.now_s;
        self.wall_runs.clone_from(&surfaces.into_sector);
        self.wall_runs_s = now;
        let near = 0.6 * self.cfg.structure_spacing_m;
        for p in &surfaces.points {
            match self.structure.iter_mut().find(|s| dist(s.p, *p) < near) {
                Some(s) => s.seen_s = now,
                None => self.structure.push(StructurePoint { p: *p, seen_s: now }),
            }
        }
        if self.structure.len() > MAX_STRUCTURE_POINTS {
            self.structure.sort_by(|a, b| b.seen_s.total_cmp(&a.seen_s));
            self.structure.truncate(MAX_STRUCTURE_POINTS);
        }
    }

    /// The nearest point in the radar's cone of the mapped structure: of its points, and of
    /// the wall between neighbouring ones (at most [`WALL_GAP_M`] apart), which a wall's
    /// echo at the cone's edge comes from when no point lies exactly there. Infinite when
    /// no structure is in the cone.
    fn structure_range(&self, sensor: &Pose2D, fov: f64) -> f64 {
        let origin = [sensor.x, sensor.y];
        let slack = 0.35;
        let mut near: Vec<(f64, [f64; 2])> = self
            .structure
            .iter()
            .filter(|p| in_cone(p.p, sensor, fov, slack))
            .map(|p| (crate::filter::wrap((p.p[1] - origin[1]).atan2(p.p[0] - origin[0]) - sensor.yaw), p.p))
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut nearest = near
            .iter()
            .filter(|(b, _)| b.abs() <= fov / 2.0)
            .map(|(_, p)| dist(*p, origin))
            .fold(f64::INFINITY, f64::min);
        for w in near.windows(2) {
            let (a, b) = (w[0].1, w[1].1);
            if dist(a, b) <= WALL_GAP_M {
                nearest = nearest.min(segment_range_in_cone(a, b, sensor, fov));
            }
        }
        nearest
    }

    /// The nearest point in the radar's cone of the walls the last scan saw run into the
    /// blanked sector, continued straight for [`WALL_RUN_M`] (the radar sees them in the
    /// sector, where the LiDAR never mapped them: their echo had held a person's track
    /// there for minutes). Infinite without a recent scan.
    fn wall_run_range(&self, sensor: &Pose2D, fov: f64) -> f64 {
        if self.now_s - self.wall_runs_s > 1.0 {
            return f64::INFINITY;
        }
        let step = 0.05;
        let mut nearest = f64::INFINITY;
        for w in &self.wall_runs {
            for k in 0..=(WALL_RUN_M / step) as usize {
                let p = [w.from[0] + w.dir[0] * step * k as f64, w.from[1] + w.dir[1] * step * k as f64];
                if in_cone(p, sensor, fov, 0.0) {
                    nearest = nearest.min(dist(p, [sensor.x, sensor.y]));
                }
            }
        }
        nearest
    }

    /// Drops tracks by the death rules; `robot` and `coverage` say what the LiDAR can see.
    pub fn prune(&mut self, robot: &Pose2D, coverage: &Coverage) {
        let now = self.now_s;
        let cfg = self.cfg.clone();
        self.tracks.retain(|t| {
            let age = now - t.updated_s;
            if !t.confirmed() {
                return age <= cfg.tentative_s;
            }
            // Not seeing it is evidence of absence only if all of it would be in view: its
            // disc, grown by 2σ of its position, clear of the blanked sector's edges.
            let d = dist(t.center(), [robot.x, robot.y]);
            let sigma = t.p[(0, 0)].max(t.p[(1, 1)]).max(0.0).sqrt();
            let margin = ((t.radius + 2.0 * sigma) / d.max(1e-6)).min(1.0).asin();
            let hidden = out_of_view(t.center(), robot, coverage, margin);
            age <= if hidden { cfg.blind_coast_s } else { cfg.coast_s }
        });
        let margin = 5f64.to_radians();
        self.structure.retain(|s| {
            if dist(s.p, [robot.x, robot.y]) > cfg.structure_range_m {
                return false;
            }
            let hidden = out_of_view(s.p, robot, coverage, margin);
            now - s.seen_s <= if hidden { cfg.structure_memory_s } else { cfg.coast_s }
        });
    }

    /// Robot centre to the nearest confirmed track's surface.
    pub fn min_range(&self, robot: &Pose2D) -> f64 {
        self.tracks
            .iter()
            .filter(|t| t.confirmed())
            .map(|t| ((t.x[0] - robot.x).powi(2) + (t.x[1] - robot.y).powi(2)).sqrt() - t.radius)
            .fold(f64::INFINITY, f64::min)
    }

    pub fn now_s(&self) -> f64 {
        self.now_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::LidarPoint;

    /// Gaussian-ish noise from a seed (sum of uniforms), σ = `sigma`.
    fn noise(seed: &mut u64, sigma: f64) -> f64 {
        let mut sum = 0.0;
        for _ in 0..12 {
            *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            sum += (*seed >> 11) as f64 / (1u64 << 53) as f64;
        }
        (sum - 6.0) * sigma
    }

    /// A person walking at 0.3 m/s is moving by the fit to 1.5 s of measured centres
    /// (the filter's own velocity σ, 0.24 m/s, could not tell); a post whose centres
    /// jitter by the LiDAR's noise is not; and a track the LiDAR no longer measures has
    /// no fitted velocity.
    #[test]
    fn the_fit_to_measured_centres_tells_a_walker_from_a_post() {
        let mut seed = 7;
        let mut walker = Track {
            id: 1,
            x: Vector4::zeros(),
            p: Matrix4::identity(),
            radius: 0.2,
            last_sensor: SensorKind::Lidar,
            born_s: 0.0,
            updated_s: 0.0,
            lidar_s: 0.0,
            hits: 9,
            history: std::collections::VecDeque::new(),
        };
        let mut post = walker.clone();
        for k in 0..30 {
            let t = k as f64 * 0.18;
            walker.remember(t, [3.0 - 0.3 * t + noise(&mut seed, 0.036), -0.25 + noise(&mut seed, 0.036)]);
            post.remember(t, [2.0 + noise(&mut seed, 0.036), 0.5 + noise(&mut seed, 0.036)]);
        }
        let now = 29.0 * 0.18;
        let (v, sigma) = walker.displacement_velocity(now).unwrap();
        assert!((v[0] + 0.3).abs() < 3.0 * sigma && v[1].abs() < 3.0 * sigma, "{v:?} ± {sigma}");
        assert!(sigma < 0.05, "{sigma}");
        let (v, sigma) = post.displacement_velocity(now).unwrap();
        assert!(v[0].hypot(v[1]) < 0.1, "a post moving at {v:?} ± {sigma}");
        assert!(walker.displacement_velocity(now + 1.0).is_none(), "hidden for 1 s");
    }

    /// A whole post of radius 0.3 m seen from 1 m: its returns span less than its diameter,
    /// the circle fit gives its radius.
    #[test]
    fn a_circle_fit_recovers_a_wide_posts_radius() {
        let mut seed = 3;
        let (c, r) = ([1.3, 0.0], 0.3);
        let pts: Vec<[f64; 2]> = (-60..=60)
            .step_by(4)
            .map(|deg| {
                let a = std::f64::consts::PI + (deg as f64).to_radians();
                let rr = r + noise(&mut seed, 0.01);
                [c[0] + rr * a.cos(), c[1] + rr * a.sin()]
            })
            .collect();
        let chord = (pts[0][0] - pts[pts.len() - 1][0]).hypot(pts[0][1] - pts[pts.len() - 1][1]) / 2.0;
        assert!(chord < 0.27, "{chord}");
        let (fc, fr, rms) = fit_circle(&pts, [1.25, 0.0], chord).unwrap();
        assert!((fr - r).abs() < 0.02 && (fc[0] - c[0]).abs() < 0.02 && fc[1].abs() < 0.02, "{fc:?} {fr}");
        assert!(rms < 0.02);
    }

    /// A synthetic 720-point scan of circles seen from `robot`, blanked in [0, 90°).
    pub fn scan_of(circles: &[([f64; 2], f64)], robot: &Pose2D, blind: bool) -> Box<LidarScan> {
        let mut s = Box::new(LidarScan { count: 720, range_max_m: 12.0, ..LidarScan::default() });
        for k in 0..720 {
            let a = k as f64 * std::f64::consts::TAU / 720.0;
            let wa = robot.yaw + a;
            let (dx, dy) = (wa.cos(), wa.sin());
            let mut best = f64::INFINITY;
            for &(c, r) in circles {
                let oc = [robot.x - c[0], robot.y - c[1]];
                let b = oc[0] * dx + oc[1] * dy;
                let disc = b * b - (oc[0] * oc[0] + oc[1] * oc[1] - r * r);
                if disc >= 0.0 {
                    let t = -b - disc.sqrt();
                    if t > 0.0 {
                        best = best.min(t);
                    }
                }
            }
            let blanked = blind && a < std::f64::consts::FRAC_PI_2;
            s.points[k] = LidarPoint {
                angle_rad: a as f32,
                range_m: if blanked { f32::INFINITY } else { best as f32 },
                quality: 40,
                reserved: [0; 3],
            };
        }
        s
    }

    #[test]
    fn clusters_become_circles_where_the_obstacles_are() {
        let robot = Pose2D { x: 0.0, y: 0.0, yaw: 0.3 };
        let scan = scan_of(&[([2.0, -1.0], 0.15), ([-1.5, 0.5], 0.25)], &robot, false);
        let d = detect(&scan, &robot, &TrackerConfig::default());
        assert_eq!(d.len(), 2, "{d:?}");
        for (c, r) in [([2.0, -1.0], 0.15), ([-1.5, 0.5], 0.25)] {
            let m = d.iter().find(|d| (d.center[0] - c[0]).hypot(d.center[1] - c[1]) < 0.1);
            let m = m.unwrap_or_else(|| panic!("no detection near {c:?}: {d:?}"));
            assert!((m.radius - r).abs() < 0.08, "radius {} for {r}", m.radius);
        }
    }

    #[test]
    fn a_walker_into_the_blind_spot_stays_tracked_by_radar() {
        let mut tr = Tracker::new(TrackerConfig::default());
        let robot = Pose2D::default();
        let cov = Coverage { blind_start: 0.0, blind_width: std::f64::consts::FRAC_PI_2, lidar_max_m: 12.0 };
        // Radar at the robot centre looking at 45° with a 65° cone.
        let radar = Pose2D { x: 0.0, y: 0.0, yaw: std::f64::consts::FRAC_PI_4 };
        let fov = 65f64.to_radians();
        // The person walks from (1.5, -0.8) up to (1.5, 1.0) at 0.3 m/s: visible first
        // (bearing < 0), then inside the blanked quadrant.
        let r = 0.2;
        let mut errs = Vec::new();
        for k in 0..60 {
            let t = k as f64 * 0.1;
            let p = [1.5, -0.8 + 0.3 * t];
            tr.predict(t);
            if k % 2 == 0 {
                let scan = scan_of(&[(p, r)], &robot, true);
                tr.update_lidar(&detect(&scan, &robot, &tr.cfg.clone()), &robot);
            }
            let range = ((p[0] - radar.x).hypot(p[1] - radar.y)) - r;
            let bearing = (p[1] - radar.y).atan2(p[0] - radar.x) - radar.yaw;
            if bearing.abs() < fov / 2.0 {
                tr.update_radar(&[range], &radar, fov, (0.1, 3.0));
            }
            tr.prune(&robot, &cov);
            let truth = p[0].hypot(p[1]) - r;
            if t > 3.0 {
                errs.push((tr.min_range(&robot) - truth).abs());
            }
        }
        assert_eq!(tr.tracks.iter().filter(|t| t.confirmed()).count(), 1, "{:?}", tr.tracks);
        let t = &tr.tracks[0];
        assert_eq!(t.last_sensor, SensorKind::Radar);
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        assert!(mean < 0.05, "blind-spot range error {mean:.3} m");
        // Ranges alone do not say whether a hidden walker walks on or stops; the velocity
        // decays towards standing (hidden_velocity_tau_s) and stays on the walk's side.
        assert!((0.0..=0.45).contains(&t.x[3]) && t.x[2].abs() < 0.15, "v ({}, {}) for a 0.3 m/s walk", t.x[2], t.x[3]);
    }

    /// A 720-point scan of the segment y = 1, x ∈ [x0, x1] seen from the origin, blanked in
    /// [0, 90°) if `blind`.
    fn wall_scan(x0: f64, x1: f64, blind: bool) -> Box<LidarScan> {
        let mut s = Box::new(LidarScan { count: 720, range_max_m: 12.0, ..LidarScan::default() });
        if blind {
            s.blind_width_rad = std::f32::consts::FRAC_PI_2;
        }
        for k in 0..720 {
            let a = k as f64 * std::f64::consts::TAU / 720.0;
            let hit = (a.sin() > 1e-9).then(|| 1.0 / a.sin()).filter(|r| (x0..=x1).contains(&(r * a.cos())));
            let blanked = blind && a < std::f64::consts::FRAC_PI_2;
            s.points[k] = LidarPoint {
                angle_rad: a as f32,
                range_m: if blanked { f32::INFINITY } else { hit.map_or(f32::INFINITY, |r| r as f32) },
                quality: 40,
                reserved: [0; 3],
            };
        }
        s
    }

    #[test]
    fn a_wall_cut_by_the_blind_sector_is_not_an_obstacle() {
        let robot = Pose2D::default();
        let cfg = TrackerConfig::default();
        // 0.8 m of flat face, seen whole: a box side, an obstacle, sent as surface points
        // from one end of the face to the other.
        let mut surfaces = Surfaces::default();
        let d = detect_moving(&wall_scan(-0.5, 0.3, false), |_| robot, &cfg, &mut surfaces);
        assert!(d.is_empty(), "{d:?}");
        let surface = &surfaces.points;
        let xs = surface.iter().map(|p| p[0]);
        let (lo, hi) = (xs.clone().fold(f64::INFINITY, f64::min), xs.fold(f64::NEG_INFINITY, f64::max));
        assert!(lo < -0.48 && hi > 0.28 && surface.iter().all(|p| (p[1] - 1.0).abs() < 0.01), "{surface:?}");
        // Tracked as a disc instead, a 0.5 m cube's face: the disc covers the face's ends
        // (its corners, 0.35 m from the centre), not only its middle.
        let discs = TrackerConfig { angular_as_structure: false, ..TrackerConfig::default() };
        let d = detect(&wall_scan(-0.25, 0.25, false), &robot, &discs);
        assert_eq!(d.len(), 1, "{d:?}");
        for end in [[-0.25, 1.0], [0.25, 1.0]] {
            assert!(dist(d[0].center, end) <= d[0].radius + 0.02, "{end:?} outside {:?}", d[0]);
        }
        // The same face running into the blanked sector: its visible 0.5 m is a lower
        // bound of a straight thing, a piece of wall, not a 0.25 m-radius post.
        let d = detect(&wall_scan(-0.5, 0.3, true), &robot, &cfg);
        assert!(d.is_empty(), "{d:?}");
    }

    /// A person just right of straight ahead, a wall 3 m away behind them, the sector
    /// blanked from straight ahead leftwards: the few degrees of wall between the person
    /// and the sector are hidden at both ends and become wall points, not an obstacle
    /// track (one slid along the wall with the sector's edge in the long run).
    #[test]
    fn a_glimpse_of_wall_between_a_person_and_the_sector_is_not_an_obstacle() {
        let robot = Pose2D::default();
        let (person, wall) = (([1.0, -0.25], 0.2), ([5.0, 0.0], 2.0));
        let mut surfaces = Surfaces::default();
        let mut scan = scan_of(&[person, wall], &robot, true);
        scan.blind_width_rad = std::f32::consts::FRAC_PI_2;
        let d = detect_moving(&scan, |_| robot, &TrackerConfig::default(), &mut surfaces);
        let surface = &surfaces.points;
        assert!(d.iter().any(|d| dist(d.center, person.0) < 0.1), "the person: {d:?} surface {surface:?}");
        // The glimpse spans bearings from about -3° to 0° on the wall at x ≈ 3.
        let near_glimpse = |p: [f64; 2]| p[0] > 2.5 && (-0.25..=0.05).contains(&p[1]);
        assert!(!d.iter().any(|d| near_glimpse(d.center) || dist(d.center, [3.0, -0.08]) < 0.5), "{d:?}");
        assert!(surface.iter().any(|p| near_glimpse(*p)), "no wall points in the glimpse: {surface:?}");
    }

    /// A confirmed track of a person standing at `at`, last placed by the LiDAR at t = 1 s.
    fn tracker_with_person(at: [f64; 2]) -> Tracker {
        let mut tr = Tracker::new(TrackerConfig::default());
        let robot = Pose2D::default();
        for k in 0..=10 {
            tr.predict(k as f64 * 0.1);
            tr.update_lidar(&[Detection { center: at, radius: 0.2, partial: None }], &robot);
        }
        assert!(tr.tracks.len() == 1 && tr.tracks[0].confirmed());
        tr
    }

    /// The radar's echo off a wall, 0.27 m short of a person the LiDAR places, leaves the
    /// person where the LiDAR put them (it had dragged their track into the sector); the
    /// same echo moves a person hidden for a while, whose velocity has decayed.
    #[test]
    fn a_wall_echo_does_not_take_a_visible_track() {
        let radar = Pose2D { x: 0.0, y: 0.0, yaw: 0.0 };
        let fov = 65f64.to_radians();
        let at: [f64; 2] = [3.15, 0.3];
        let rho = at[0].hypot(at[1]) - 0.2 - 0.27;
        let mut visible = tracker_with_person(at);
        visible.predict(1.2);
        assert_eq!(visible.update_radar(&[rho], &radar, fov, (0.1, 3.0)), 0);
        assert!(dist(visible.tracks[0].center(), at) < 0.01);
        let mut hidden = tracker_with_person(at);
        hidden.predict(2.0);
        assert_eq!(hidden.update_radar(&[rho], &radar, fov, (0.1, 3.0)), 1, "a hidden track takes ranges within 0.3 m");
    }

    /// An echo 0.2 m short of a tracked person's surface, in the cone, is something in front
    /// of them: it starts a range-only obstacle instead of being taken for the person's (the
    /// robot drove to 0.37 m of a post in the blanked sector whose echoes went to a post
    /// behind it). One 5 cm short is the person's.
    #[test]
    fn an_echo_well_short_of_a_track_is_an_obstacle_in_front_of_it() {
        let radar = Pose2D { x: 0.0, y: 0.0, yaw: 0.3 };
        let fov = 65f64.to_radians();
        let at: [f64; 2] = [1.5, 0.5];
        let surface = at[0].hypot(at[1]) - 0.2;
        for (short, arc) in [(0.2, true), (0.05, false)] {
            let mut tr = tracker_with_person(at);
            tr.predict(1.2);
            tr.update_radar(&[surface - short], &radar, fov, (0.1, 3.0));
            assert_eq!(!tr.range_only.hypotheses().is_empty(), arc, "{short} m short of the track");
            assert!(dist(tr.tracks[0].center(), at) < 0.06, "the track stays where the LiDAR put it");
        }
    }

    /// A wall seen up to the sector's edge runs on into it: the radar's echo off that
    /// stretch (where the LiDAR never mapped it) is the wall, not the hidden person.
    #[test]
    fn a_wall_running_into_the_sector_explains_its_radar_echo() {
        let radar = Pose2D { x: 0.0, y: 0.0, yaw: std::f64::consts::FRAC_PI_4 };
        let fov = 65f64.to_radians();
        // A person hidden at 1.6 m, 45° left; a wall x = 2 seen from y = -1 up to y = 0
        // (bearing 0, the sector's edge), running on north. Its nearest point in the cone
        // (at 12.5°) is 2.05 m away.
        let mut tr = tracker_with_person([1.13, 1.13]);
        tr.predict(2.0);
        let wall_echo = 2.0 / 12.5f64.to_radians().cos();
        let surfaces =
            Surfaces { points: Vec::new(), into_sector: vec![WallRun { from: [2.0, 0.0], dir: [0.0, 1.0] }] };
        tr.update_structure(&surfaces);
        assert_eq!(tr.update_radar(&[wall_echo], &radar, fov, (0.1, 3.0)), 0, "the wall's echo");
        let person = 1.13f64.hypot(1.13) - 0.2;
        assert_eq!(tr.update_radar(&[person + 0.02], &radar, fov, (0.1, 3.0)), 1, "the person's echo");
        // Without the wall's run the same echo would have been taken for the person.
        let mut unexplained = tracker_with_person([1.13, 1.13]);
        unexplained.predict(2.0);
        let before = unexplained.tracks[0].center();
        assert_eq!(unexplained.update_radar(&[person + 0.25], &radar, fov, (0.1, 3.0)), 1);
        assert!(dist(unexplained.tracks[0].center(), before) > 0.05);
    }

    /// A mapped wall whose nearest point in the cone lies on the cone's edge, between two
    /// of its structure points: its echo is the wall, and starts no range-only arc.
    #[test]
    fn a_mapped_wall_explains_its_echo_at_the_cone_edge() {
        let radar = Pose2D { x: 0.0, y: 0.0, yaw: std::f64::consts::FRAC_PI_4 };
        let fov = 65f64.to_radians();
        // The wall y = 2, mapped every 0.15 m from x = -1 to 3; the cone's left edge
        // (77.5°) meets it at x = 0.443, 2.05 m away, between two points.
        let mut tr = Tracker::new(TrackerConfig::default());
        let points: Vec<[f64; 2]> = (0..27).map(|k| [-1.0 + 0.15 * k as f64 + 0.07, 2.0]).collect();
        tr.update_structure(&Surfaces { points, into_sector: Vec::new() });
        let echo = 2.0 / 77.5f64.to_radians().sin();
        assert_eq!(tr.update_radar(&[echo], &radar, fov, (0.1, 3.0)), 0);
        assert_eq!(tr.range_only.particle_count(), 0, "the wall's echo started an arc");
        // Something else at 1.2 m is not the wall.
        tr.update_radar(&[1.2], &radar, fov, (0.1, 3.0));
        assert!(tr.range_only.particle_count() > 0);
    }

    #[test]
    fn a_turning_robot_sees_a_post_where_it_stands() {
        // The robot turns at 0.8 rad/s during a 180 ms revolution that sweeps clockwise
        // from bearing 0: each return was taken with its own heading.
        let post = ([0.95, 0.35], 0.1); // seen late in the sweep, after most of the turn
        let (w, dur) = (0.8, 0.18);
        let pose_at = |t: f64| Pose2D { x: 0.0, y: 0.0, yaw: w * t };
        let mut scan = scan_of(&[], &Pose2D::default(), false);
        scan.scan_duration_s = dur;
        scan.sweep_dir = -1;
        scan.start_bearing_rad = 0.0;
        for p in scan.points[..720].iter_mut() {
            // The bearing at which the post's ray was seen, given the heading at that time.
            let t = dur * ((-(p.angle_rad as f64)).rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU);
            let one = scan_of(&[post], &pose_at(t), false);
            p.range_m = one.points.iter().find(|q| q.angle_rad == p.angle_rad).unwrap().range_m;
        }
        let cfg = TrackerConfig::default();
        let moving = detect_moving(&scan, pose_at, &cfg, &mut Surfaces::default());
        assert_eq!(moving.len(), 1, "{moving:?}");
        let err = dist(moving[0].center, post.0);
        let naive = detect(&scan, &Pose2D::default(), &cfg);
        let naive_err = dist(naive[0].center, post.0);
        assert!(err < 0.03, "de-skewed centre {:.3} m off", err);
        assert!(naive_err > 3.0 * err, "without de-skew {naive_err:.3} m, with {err:.3} m");
    }

    #[test]
    fn unseen_tracks_die() {
        let mut tr = Tracker::new(TrackerConfig::default());
        let robot = Pose2D::default();
        let cov = Coverage { blind_start: 0.0, blind_width: 0.0, lidar_max_m: 12.0 };
        let scan = scan_of(&[([-2.0, 0.0], 0.2)], &robot, false);
        for k in 0..3 {
            tr.predict(k as f64 * 0.1);
            tr.update_lidar(&detect(&scan, &robot, &tr.cfg.clone()), &robot);
        }
        assert_eq!(tr.tracks.len(), 1);
        tr.predict(2.5);
        tr.prune(&robot, &cov);
        assert!(tr.tracks.is_empty(), "gone after the coast time");
    }
}
