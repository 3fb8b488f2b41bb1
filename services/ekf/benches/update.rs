//! EKF update cost on this machine: one IMU sample (predict + gyro, accelerometer, heading
//! updates), one 720-point scan with five obstacles (clustering, circle fits, joint
//! association, pruning, clearing range-only arcs the scan shows free) and one radar frame
//! of three peaks that no track explains, as the robot drives (joint association and the
//! range-only arcs), beside the same frame with the arcs off (the baseline: association
//! only). Goals (issue 15): IMU ≤ 10 µs p50, scan ≤ 200 µs p99, radar frame ≤ 100 µs p99
//! (paper: < 26 ms per cycle on a Pi).
//!
//! `cargo bench -p safenav-ekf --bench update`

use ipc_types::{LidarPoint, LidarScan, Pose2D};
use safenav_ekf::filter::{FilterNoise, RobotFilter};
use safenav_ekf::range_only::RangeOnlyConfig;
use safenav_ekf::tracker::{Coverage, Tracker, TrackerConfig, detect};
use safenav_runtime::summary::Summary;
use std::hint::black_box;
use std::time::Instant;

fn scan(obstacles: &[([f64; 2], f64)]) -> Box<LidarScan> {
    let mut s = Box::new(LidarScan { count: 720, range_max_m: 12.0, ..LidarScan::default() });
    for k in 0..720 {
        let a = k as f64 * std::f64::consts::TAU / 720.0;
        let (dx, dy) = (a.cos(), a.sin());
        // A 6 m room around the robot, and the obstacles in front of it.
        let mut r = (3.0 / dx.abs().max(1e-9)).min(3.0 / dy.abs().max(1e-9));
        for &(c, rad) in obstacles {
            let b = -(c[0] * dx + c[1] * dy);
            let disc = b * b - (c[0] * c[0] + c[1] * c[1] - rad * rad);
            if disc >= 0.0 && -b - disc.sqrt() > 0.0 {
                r = r.min(-b - disc.sqrt());
            }
        }
        s.points[k] = LidarPoint { angle_rad: a as f32, range_m: r as f32, quality: 40, reserved: [0; 3] };
    }
    s
}

fn main() {
    let mut f = RobotFilter::new(0.0, 0.0, 0.0, FilterNoise::default());
    let mut imu = Vec::new();
    for k in 0..20_000 {
        let t0 = Instant::now();
        f.predict(0.01);
        f.update_gyro(black_box(0.001 * (k % 7) as f64));
        f.update_accel(black_box(0.01), black_box(0.0));
        f.update_yaw(black_box(0.0));
        imu.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    let obstacles =
        [([1.0, 0.2], 0.1), ([2.0, -0.5], 0.1), ([-1.0, 1.0], 0.2), ([0.5, -1.5], 0.25), ([-2.0, -1.0], 0.15)];
    let s = scan(&obstacles);
    let mut tr = Tracker::new(TrackerConfig::default());
    let robot = Pose2D::default();
    let cov = Coverage { blind_start: 0.0, blind_width: std::f64::consts::FRAC_PI_2, lidar_max_m: 12.0 };
    let mut lidar = Vec::new();
    for k in 0..2000 {
        let t0 = Instant::now();
        tr.predict(k as f64 * 0.1);
        let d = detect(&s, &robot, &tr.cfg);
        tr.update_lidar(&d, &robot);
        tr.clear_seen_free(&s, &robot);
        tr.prune(&robot, &cov);
        lidar.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    let radar_on = radar_frames(RangeOnlyConfig::default());
    let radar_off = radar_frames(RangeOnlyConfig { enabled: false, ..RangeOnlyConfig::default() });
    let a = Summary::of(&mut imu).unwrap();
    let b = Summary::of(&mut lidar).unwrap();
    let (mut on, hypotheses) = radar_on;
    let (mut off, _) = radar_off;
    let c = Summary::of(&mut on).unwrap();
    let o = Summary::of(&mut off).unwrap();
    println!("EKF update cost (µs): p50 / p99 / max");
    println!(
        "per IMU sample       {:>7.2} {:>7.2} {:>7.2}   goal ≤ 10 µs p50: {}",
        a.p50,
        a.p99,
        a.max,
        if a.p50 <= 10.0 { "met" } else { "NOT met" }
    );
    println!(
        "per 720-point scan   {:>7.2} {:>7.2} {:>7.2}   goal ≤ 200 µs p99: {} ({} tracks)",
        b.p50,
        b.p99,
        b.max,
        if b.p99 <= 200.0 { "met" } else { "NOT met" },
        tr.tracks.len()
    );
    println!(
        "per radar frame      {:>7.2} {:>7.2} {:>7.2}   goal ≤ 100 µs p99: {} ({hypotheses} arcs held at the end)",
        c.p50,
        c.p99,
        c.max,
        if c.p99 <= 100.0 { "met" } else { "NOT met" }
    );
    println!(
        "  baseline, arcs off {:>7.2} {:>7.2} {:>7.2}   arcs cost {:.1}x the association alone (p50)",
        o.p50,
        o.p99,
        o.max,
        c.p50 / o.p50.max(1e-9)
    );
}

/// A radar frame at 20 Hz of three peaks no track explains (two posts and a walker in the
/// cone, never seen by the LiDAR), the robot driving past at 0.15 m/s; after every 200
/// frames the tracker starts again, so fresh full arcs are timed as often as shrunk ones.
/// Returns the per-frame costs and the arcs held at the end.
fn radar_frames(range_only: RangeOnlyConfig) -> (Vec<f64>, usize) {
    let cfg = TrackerConfig { range_only, ..TrackerConfig::default() };
    let mut tr = Tracker::new(cfg.clone());
    let posts = [([1.2, 0.9], 0.1), ([0.7, 1.4], 0.15)];
    let fov = 65f64.to_radians();
    let mut out = Vec::new();
    for k in 0..4000 {
        if k % 200 == 0 {
            tr = Tracker::new(cfg.clone());
        }
        let t = (k % 200) as f64 * 0.05;
        let sensor = Pose2D { x: 0.15 * t, y: 0.0, yaw: std::f64::consts::FRAC_PI_4 };
        let walker = [1.5 - 0.1 * t, 1.6];
        let mut ranges: Vec<f64> = posts
            .iter()
            .map(|&(c, r)| (c[0] - sensor.x).hypot(c[1] - sensor.y) - r)
            .chain([(walker[0] - sensor.x).hypot(walker[1] - sensor.y) - 0.2])
            .collect();
        ranges.sort_by(f64::total_cmp);
        let t0 = Instant::now();
        tr.predict(k as f64 * 0.05);
        tr.update_radar(black_box(&ranges), &sensor, fov, (0.1, 3.0));
        out.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    (out, tr.range_only.hypotheses().len())
}
