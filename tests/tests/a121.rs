//! The A121 driver against its emulator over a real pty: frame rate, detections matching
//! the simulated person's distance, and recovery from an unplugged cable, a corrupted
//! stream, a stalled link and a sensor error; a bad configuration refused by key.

use ipc_types::{Pose2D, RadarDetections, now_ns};
use safenav_runtime::ipc::{Domain, Ipc};
use safenav_sim::radar::RadarModel;
use safenav_sim::world::World;
use safenav_tests::harness::{Child, TestDomain, bin, json_lines, wait_until};
use std::time::{Duration, Instant};

struct Rig {
    d: TestDomain,
    emulator: Child,
    driver: Child,
    /// `CLOCK_MONOTONIC` just before the emulator started: its clock's zero, give or take
    /// its start-up.
    t0_ns: u64,
}

fn rig(emulator_args: &[&str]) -> Rig {
    let d = TestDomain::new();
    let link = d.dir().join("a121");
    let link_s = link.to_str().unwrap().to_owned();
    let mut args = vec!["emulate", "a121", "--link", &link_s];
    args.extend_from_slice(emulator_args);
    let t0_ns = now_ns();
    let emulator = d.spawn(&bin("safenav"), &args);
    assert!(wait_until(Duration::from_secs(10), || link.exists()), "no pty link");
    let driver = d.spawn(&bin("safenav-a121"), &["--device", &link_s]);
    Rig { d, emulator, driver, t0_ns }
}

/// Detections for `secs` seconds: (receive time, message), and how many were rejected.
fn collect(ipc_domain: &str, secs: f64) -> (Vec<(Instant, RadarDetections)>, u64) {
    let ipc = Ipc::open("test-radar", &Domain::new(ipc_domain).unwrap()).unwrap();
    let sub = ipc.subscriber::<RadarDetections>().unwrap();
    let start = Instant::now();
    let mut out = Vec::new();
    while start.elapsed().as_secs_f64() < secs {
        let _ = sub.receive_each(|s| out.push((Instant::now(), *s)));
        std::thread::sleep(Duration::from_millis(5));
    }
    (out, sub.rejected_total())
}

fn logs(r: &Rig) -> String {
    format!("--- driver\n{}\n--- emulator\n{}", r.driver.stderr(), r.emulator.stderr())
}

/// Frames received in the last `secs` seconds.
fn recent(frames: &[(Instant, RadarDetections)], secs: f64) -> usize {
    frames.iter().filter(|(at, _)| at.elapsed().as_secs_f64() < secs).count()
}

/// The longest pause between frames (s).
fn largest_gap(frames: &[(Instant, RadarDetections)]) -> f64 {
    frames.windows(2).map(|w| (w[1].0 - w[0].0).as_secs_f64()).fold(0.0, f64::max)
}

/// Where the person is for the radar at emulator time `t`: (distance from the sensor to its
/// surface, bearing off the boresight in rad), with the geometry the driver publishes.
fn person(world: &World, model: &RadarModel, t: f64) -> (f64, f64) {
    let placed = world.placed(t);
    let p = placed.iter().find(|p| p.id == 2).expect("the walker never leaves");
    // The robot stands at the origin facing +x.
    let s = model.sensor_pose(&Pose2D::default());
    let bearing = (p.center[1] - s.y).atan2(p.center[0] - s.x);
    let off = ipc_types::wrap(bearing - s.yaw);
    (p.surface_distance([s.x, s.y]), off)
}

struct Fit {
    offset_s: f64,
    errors: Vec<f64>,
    /// Errors while the person's range changes slower than 0.1 m/s: there a frame's
    /// varying time on the wire (emulator and driver scheduling) hardly matters.
    slow_errors: Vec<f64>,
    inside: usize,
    hits: usize,
    outside: usize,
    quiet: usize,
}

/// Compares every frame with the truth at its emulator time, for a clock offset `offset_s`
/// (emulator start-up plus the frame's time on the wire). Frames within 3° of the cone's
/// edge are left out: there the person is half in, half out.
fn compare(world: &World, model: &RadarModel, t0_ns: u64, frames: &[RadarDetections], offset_s: f64) -> Fit {
    let margin = 3f64.to_radians();
    let mut fit =
        Fit { offset_s, errors: Vec::new(), slow_errors: Vec::new(), inside: 0, hits: 0, outside: 0, quiet: 0 };
    for f in frames {
        let t = (f.header.source_stamp_ns.saturating_sub(t0_ns)) as f64 / 1e9 - offset_s;
        let (truth, off) = person(world, model, t);
        if off.abs() < model.fov_rad / 2.0 - margin {
            fit.inside += 1;
            let nearest = f.peaks().iter().map(|p| p.distance_m - truth).min_by(|a, b| a.abs().total_cmp(&b.abs()));
            if let Some(e) = nearest.filter(|e| e.abs() < 0.05) {
                fit.hits += 1;
                fit.errors.push(e);
                let range_rate = (person(world, model, t + 0.01).0 - person(world, model, t - 0.01).0) / 0.02;
                if range_rate.abs() < 0.1 {
                    fit.slow_errors.push(e);
                }
            }
        } else if off.abs() > model.fov_rad / 2.0 + margin {
            fit.outside += 1;
            fit.quiet += usize::from(f.count == 0);
        }
    }
    fit
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
    let var = v.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / v.len().max(1) as f64;
    (mean, var.sqrt())
}

#[test]
fn frame_rate_and_the_persons_distance() {
    let mut r = rig(&[]);
    let (frames, rejected) = collect(r.d.name(), 12.0);
    assert!(frames.len() >= 150, "{} frames in 12 s\n{}", frames.len(), logs(&r));
    assert_eq!(rejected, 0, "invalid detections published");
    let msgs: Vec<RadarDetections> = frames[2..].iter().map(|(_, m)| *m).collect();
    // From the sequence numbers: frames this test was too slow to take count too.
    let (first, last) = (msgs[0].header, msgs[msgs.len() - 1].header);
    assert!(last.seq - first.seq >= 180, "{} frames published in 12 s\n{}", last.seq - first.seq + 1, logs(&r));
    let rate = (last.seq - first.seq) as f64 / ((last.source_stamp_ns - first.source_stamp_ns) as f64 / 1e9);
    let missed = (last.seq - first.seq + 1) as usize - msgs.len();
    assert!((rate - 20.0).abs() < 0.5, "frame rate {rate:.2} Hz ({missed} frames missed by the test)");
    let m = msgs[0];
    assert!((m.mount.yaw.to_degrees() - 45.0).abs() < 1e-9 && (m.fov_rad.to_degrees() - 65.0).abs() < 1e-9);
    assert_eq!((m.range_min_m, m.range_max_m), (0.1, 3.0));
    for m in &msgs {
        assert!(m.peaks().iter().all(|p| p.strength >= 1.0 && (0.1..=3.0).contains(&p.distance_m)), "{m:?}");
    }
    let world = safenav_sim::default_world();
    let model =
        RadarModel { mount: m.mount, fov_rad: m.fov_rad, range_min_m: 0.1, range_max_m: 3.0, ..RadarModel::default() };
    // The one free parameter: when the emulator's clock started. Take the offset that
    // explains the most frames within 5 cm, then the smallest error.
    let best = (0..=400)
        .map(|k| compare(&world, &model, r.t0_ns, &msgs, k as f64 * 0.002))
        .max_by(|a, b| {
            let score = |f: &Fit| (f.hits, -(mean_sd(&f.errors).1 * 1e6) as i64);
            score(a).cmp(&score(b))
        })
        .unwrap();
    let (mean, sd) = mean_sd(&best.errors);
    let (slow_mean, slow_sd) = mean_sd(&best.slow_errors);
    println!(
        "a121: {rate:.2} Hz; clock offset {:.3} s; person in the cone in {} frames, detected within 5 cm in {} \
         (error mean {mean:.4} m, sd {sd:.4} m; {} slow frames: mean {slow_mean:.4} m, sd {slow_sd:.4} m); \
         out of the cone in {} frames, {} without a peak",
        best.offset_s,
        best.inside,
        best.hits,
        best.slow_errors.len(),
        best.outside,
        best.quiet
    );
    assert!(best.offset_s < 0.5, "the emulator's clock started {:.3} s late?", best.offset_s);
    assert!(
        best.inside >= 40 && best.outside >= 10,
        "the person should cross the cone: {} in, {} out",
        best.inside,
        best.outside
    );
    assert!(best.hits as f64 >= 0.95 * best.inside as f64, "detected in {} of {} frames", best.hits, best.inside);
    assert!(
        best.quiet as f64 >= 0.95 * best.outside as f64,
        "{} of {} frames without a person were quiet",
        best.quiet,
        best.outside
    );
    // σ = 5.05 mm in the model, plus the person's motion (up to 0.35 m/s in range) during
    // a frame's time on the wire, which varies with the load on the machine.
    assert!(mean.abs() < 0.01 && sd < 0.02, "distance error mean {mean:.4} m, sd {sd:.4} m");
    assert!(best.slow_errors.len() >= 10, "only {} frames with the person slow in range", best.slow_errors.len());
    assert!(slow_mean.abs() < 0.005 && slow_sd < 0.008, "slow frames: error mean {slow_mean:.4} m, sd {slow_sd:.4} m");
    r.driver.signal(libc::SIGTERM);
    let status = r.driver.wait_timeout(Duration::from_secs(5)).expect("the driver stops on SIGTERM");
    assert_eq!(status.code(), Some(0), "{}", logs(&r));
}

#[test]
fn unplug_and_replug_recovers() {
    let r = rig(&["--fault", "unplug@4+1"]);
    let (frames, _) = collect(r.d.name(), 10.0);
    let gap = largest_gap(&frames);
    assert!(gap >= 0.8, "no outage seen (largest gap {gap:.2} s)\n{}", logs(&r));
    assert!(recent(&frames, 2.0) >= 30, "frames did not resume after the replug\n{}", logs(&r));
    assert!(r.driver.stderr().contains("reconnecting"), "{}", logs(&r));
}

#[test]
fn a_corrupted_stream_costs_frames_not_the_driver() {
    let mut r = rig(&["--fault", "corrupt@3+3"]);
    let (frames, rejected) = collect(r.d.name(), 9.0);
    assert!(r.driver.is_running(), "the driver died on corrupt bytes");
    assert_eq!(rejected, 0, "invalid detections published");
    let during = frames.iter().filter(|(at, _)| (3.5..6.0).contains(&at.elapsed().as_secs_f64())).count();
    let after = recent(&frames, 2.0);
    assert!(after >= 30, "frames did not resume after the corruption ({during} during it)\n{}", logs(&r));
    let (status, out, _) = r.d.run(
        &bin("safenav"),
        &["echo", "health", "--count", "3", "--json", "--timeout", "5"],
        Duration::from_secs(10),
    );
    assert!(status.success());
    let damaged =
        json_lines(&out).iter().filter(|h| h["service"] == "Radar").filter_map(|h| h["counters"][1].as_u64()).max();
    assert!(damaged.unwrap_or(0) > 0, "damaged input not counted in health: {out}");
    assert!(r.driver.stderr().contains("dropped damaged input"), "{}", logs(&r));
    println!("a121 corrupted: {during} frames during 2.5 s of corruption, {after} in the last 2 s after it");
}

#[test]
fn a_stalled_link_is_reopened() {
    let r = rig(&["--fault", "stall@4+1"]);
    let (frames, _) = collect(r.d.name(), 9.0);
    assert!(r.driver.stderr().contains("device silent"), "{}", logs(&r));
    assert!(recent(&frames, 2.0) >= 30, "frames did not resume after the stall\n{}", logs(&r));
}

#[test]
fn a_sensor_error_is_reported_and_streaming_resumes() {
    let r = rig(&["--fault", "error@4+1.5"]);
    let (frames, _) = collect(r.d.name(), 10.0);
    assert!(r.driver.stderr().contains("server error: sensor error"), "{}", logs(&r));
    assert!(r.driver.stderr().contains("A121 server: sensor 1: measurement failed"), "the server's log is logged");
    assert!(largest_gap(&frames) >= 1.0, "no outage seen\n{}", logs(&r));
    assert!(recent(&frames, 2.0) >= 30, "frames did not resume after the error cleared\n{}", logs(&r));
}

#[test]
fn a_bad_config_is_refused_naming_the_key() {
    let d = TestDomain::new();
    for (text, key) in [("fov_deg = 400.0\n", "fov_deg"), ("frame_rate_hz = 60.0\n", "frame_rate_hz")] {
        let cfg = d.dir().join("a121.toml");
        std::fs::write(&cfg, text).unwrap();
        let (status, _, err) = d.run(
            &bin("safenav-a121"),
            &["--device", "/nonexistent", "--config", cfg.to_str().unwrap()],
            Duration::from_secs(10),
        );
        assert_eq!(status.code(), Some(78), "{text}: {err}");
        assert!(err.contains(key), "{text}: {err}");
    }
}
