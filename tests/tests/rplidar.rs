//! The RPLiDAR driver against its emulator over a real pty: revolution rate and size, the
//! blind sector exactly blank, ranges matching the simulated world within the noise, and
//! recovery from an unplugged cable, a corrupted stream and a device error state.

use ipc_types::LidarScan;
use safenav_runtime::summary::Summary;
use safenav_sim::world::World;
use safenav_tests::harness::{TestDomain, bin};
use safenav_tests::rig::Rig;
use std::time::Duration;

fn rig(emulator_args: &[&str], driver_config: Option<&str>) -> Rig {
    Rig::start("rplidar", "safenav-rplidar", emulator_args, driver_config)
}

fn collect(r: &Rig, secs: f64) -> Vec<(std::time::Instant, Box<LidarScan>)> {
    r.collect::<LidarScan>(secs)
}

fn logs(r: &Rig) -> String {
    r.logs()
}

/// Ranges the default world gives along `bearing` from the origin, ignoring the walker.
fn static_truth(world: &World, bearing: f64) -> Option<f64> {
    let placed: Vec<_> = world.placed(0.0).into_iter().filter(|p| p.id != 2).collect();
    World::raycast(&placed, &world.walls, [0.0, 0.0], bearing)
}

#[test]
fn standard_scan_rate_blind_sector_and_ranges() {
    let r = rig(&[], None);
    let scans = collect(&r, 4.0);
    assert!(scans.len() >= 15, "{} scans in 4 s\n{}", scans.len(), logs(&r));
    let scans = &scans[2..]; // after start-up
    let stamps: Vec<f64> = scans.iter().map(|(_, s)| s.header.source_stamp_ns as f64 / 1e9).collect();
    let rate = (stamps.len() - 1) as f64 / (stamps.last().unwrap() - stamps[0]);
    assert!((rate - 5.5).abs() < 0.3, "revolutions per second {rate:.2}");
    let world = safenav_sim::default_world();
    let mut errors = Vec::new();
    for (_, s) in scans {
        assert!((350..=380).contains(&s.count), "{} samples per revolution", s.count);
        for p in s.points() {
            let deg = (p.angle_rad as f64).to_degrees();
            if deg < 90.0 {
                assert!(p.range_m.is_infinite(), "{deg:.2}° lies in the blind sector but has {}", p.range_m);
                continue;
            }
            // The walker paces between bearings of about -20° and 60°: compare elsewhere.
            if deg > 95.0 && deg < 330.0 {
                let truth = static_truth(&world, p.angle_rad as f64).expect("a wall in every direction");
                errors.push(p.range_m as f64 - truth);
            }
        }
    }
    let mut abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    let sd = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / errors.len() as f64).sqrt();
    let s = Summary::of(&mut abs).unwrap();
    // σ = 0.030 m in the model, plus angle quantisation (1/64°) and sample timing.
    assert!(mean.abs() < 0.01 && sd < 0.045 && s.p99 < 0.15, "range error mean {mean:.4} sd {sd:.4} p99 {:.4}", s.p99);
    println!("standard scan: {rate:.2} Hz, {} points compared, error mean {mean:.4} m, sd {sd:.4} m", errors.len());
}

#[test]
fn express_scan_at_ten_hertz() {
    let r = rig(&[], Some("scan_mode = \"express\"\n"));
    let scans = collect(&r, 3.0);
    assert!(scans.len() >= 20, "{} scans in 3 s\n{}", scans.len(), logs(&r));
    let scans = &scans[2..];
    let t: Vec<f64> = scans.iter().map(|(_, s)| s.header.source_stamp_ns as f64 / 1e9).collect();
    let rate = (t.len() - 1) as f64 / (t.last().unwrap() - t[0]);
    assert!((rate - 10.0).abs() < 0.5, "express revolutions per second {rate:.2}");
    for (_, s) in scans {
        assert!((390..=410).contains(&s.count), "{} samples", s.count);
        let blind_ok =
            s.points().iter().filter(|p| (p.angle_rad as f64).to_degrees() < 90.0).all(|p| p.range_m.is_infinite());
        assert!(blind_ok);
    }
}

#[test]
fn unplug_and_replug_recovers() {
    let r = rig(&["--fault", "unplug@2+1"], None);
    let scans = collect(&r, 6.0);
    let t: Vec<f64> = scans.iter().map(|(at, _)| at.elapsed().as_secs_f64()).collect();
    let gap = t.windows(2).map(|w| w[0] - w[1]).fold(0.0, f64::max);
    assert!(gap >= 0.8, "no outage seen (largest gap {gap:.2} s)\n{}", logs(&r));
    let after = scans.iter().filter(|(at, _)| at.elapsed().as_secs_f64() < 1.5).count();
    assert!(after >= 4, "scans did not resume after the replug\n{}", logs(&r));
    assert!(r.driver.stderr().contains("reconnecting"), "{}", logs(&r));
}

#[test]
fn corrupted_stream_keeps_scanning_and_counts_resyncs() {
    let r = rig(&["--fault", "corrupt@1+3"], None);
    let scans = collect(&r, 4.5);
    // During the corruption (1 s to 4 s) revolutions still come, each missing only a few
    // damaged samples.
    let during: Vec<_> = scans.iter().filter(|(at, _)| (0.5..3.5).contains(&at.elapsed().as_secs_f64())).collect();
    assert!(during.len() >= 12, "{} scans during corruption\n{}", during.len(), logs(&r));
    assert!(during.iter().all(|(_, s)| s.count >= 300), "revolutions lost too many samples");
    let mut d = r.driver;
    assert!(d.is_running(), "the driver died on corrupt bytes");
    let (status, out, _) = r.d.run(
        &bin("safenav"),
        &["echo", "health", "--count", "3", "--json", "--timeout", "5"],
        Duration::from_secs(10),
    );
    assert!(status.success());
    let skipped = safenav_tests::harness::json_lines(&out)
        .iter()
        .filter(|h| h["service"] == "Lidar")
        .filter_map(|h| h["counters"][1].as_u64())
        .max()
        .unwrap_or(0);
    assert!(skipped > 0, "resyncs not counted in health");
}

#[test]
fn a_device_error_is_reported_and_scanning_resumes() {
    let r = rig(&["--fault", "error@1.5+2"], None);
    let scans = collect(&r, 6.0);
    assert!(r.driver.stderr().contains("device health is Error"), "{}", logs(&r));
    let late = scans.iter().filter(|(at, _)| at.elapsed().as_secs_f64() < 1.0).count();
    assert!(late >= 3, "no scans after the error cleared\n{}", logs(&r));
}

#[test]
fn a_bad_config_is_refused() {
    let d = TestDomain::new();
    let cfg = d.dir().join("rplidar.toml");
    std::fs::write(&cfg, "blind_width_deg = 720.0\n").unwrap();
    let (status, _, err) = d.run(
        &bin("safenav-rplidar"),
        &["--device", "/nonexistent", "--config", cfg.to_str().unwrap()],
        Duration::from_secs(10),
    );
    assert_eq!(status.code(), Some(78));
    assert!(err.contains("blind_width_deg"), "{err}");
}
