//! The BNO055 driver against its emulator over a real pty: 100 Hz, values matching the
//! IMU model within the paper's noise, BUS_OVER_RUN retried without losing the rate, and
//! recovery from an unplug, a reboot, a corrupted stream and a device error.

use ipc_types::ImuSample;
use safenav_tests::harness::{TestDomain, bin};
use safenav_tests::rig::{Rig, rate_and_gap};
use std::time::Duration;

fn rig(emulator_args: &[&str]) -> Rig {
    Rig::start("bno055", "safenav-bno055", emulator_args, None)
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (m, (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt())
}

#[test]
fn a_hundred_hertz_of_plausible_readings() {
    let r = rig(&[]);
    // Init includes the datasheet's 650 ms reset: give it time, then measure.
    let all = r.collect::<ImuSample>(4.0);
    assert!(all.len() > 150, "{} samples\n{}", all.len(), r.logs());
    let s = &all[50..];
    let (rate, gap) = rate_and_gap(s);
    assert!((rate - 100.0).abs() < 3.0, "rate {rate:.1} Hz");
    assert!(gap < 0.05, "largest gap {gap:.3} s: BUS_OVER_RUN retries must not cost cycles");
    let az: Vec<f64> = s.iter().map(|(_, m)| m.accel_mps2[2]).collect();
    let gz: Vec<f64> = s.iter().map(|(_, m)| m.gyro_radps[2]).collect();
    let mx: Vec<f64> = s.iter().map(|(_, m)| m.mag_tesla[0]).collect();
    let (az_m, az_sd) = mean_sd(&az);
    let (gz_m, gz_sd) = mean_sd(&gz);
    let (mx_m, mx_sd) = mean_sd(&mx);
    // σa = 0.0019 g = 0.0186 m/s² (LSB 0.01), σω = 0.14 °/s = 0.00244 rad/s (LSB 1/900), σmag = 6 µT.
    assert!((az_m - 9.80665).abs() < 0.01 && (az_sd - 0.0186).abs() < 0.006, "accel z {az_m:.4} ± {az_sd:.4}");
    assert!(gz_m.abs() < 0.001 && (gz_sd - 0.00244).abs() < 0.0008, "gyro z {gz_m:.5} ± {gz_sd:.5}");
    assert!((mx_m - 20e-6).abs() < 2e-6 && (mx_sd - 6e-6).abs() < 1.5e-6, "mag x {mx_m:e} ± {mx_sd:e}");
    for (_, m) in s {
        assert_eq!(m.calibration, [3, 3, 3, 3]);
        assert!((m.orientation_wxyz[0] - 1.0).abs() < 1e-3, "heading noise of 1° keeps w within 1e-3 of 1");
    }
    let counters = r.health_counters("Imu").expect("driver health");
    assert!(counters[1] > 0, "the emulator's ~1 % BUS_OVER_RUN answers were retried: {counters:?}");
    println!(
        "bno055: {rate:.1} Hz, accel z {az_m:.4} ± {az_sd:.4} m/s², gyro z ± {gz_sd:.5} rad/s, retries {}",
        counters[1]
    );
}

fn recovers(fault: &str, secs: f64, log_needle: &str) {
    let r = rig(&["--fault", fault]);
    let all = r.collect::<ImuSample>(secs);
    let (_, gap) = rate_and_gap(&all[50.min(all.len())..]);
    let last = all.last().map_or(f64::INFINITY, |(at, _)| at.elapsed().as_secs_f64());
    assert!(gap > 0.3 || last > 0.3, "{fault}: no outage seen (largest gap {gap:.2} s)\n{}", r.logs());
    let recent = all.iter().filter(|(at, _)| at.elapsed().as_secs_f64() < 1.0).count();
    assert!(recent > 50, "{fault}: samples did not resume ({recent} in the last second)\n{}", r.logs());
    assert!(r.driver.stderr().contains(log_needle), "{fault}: log lacks {log_needle:?}\n{}", r.logs());
}

#[test]
fn unplug_and_replug_recovers() {
    recovers("unplug@3+1", 8.0, "reconnecting");
}

#[test]
fn a_reboot_mid_stream_recovers() {
    recovers("reboot@3", 7.0, "reconnecting");
}

#[test]
fn a_device_error_is_reported_and_recovered() {
    recovers("error@3+1", 8.0, "READ_FAIL");
}

#[test]
fn a_corrupted_stream_does_not_stop_the_driver() {
    let r = rig(&["--fault", "corrupt@2+2"]);
    let all = r.collect::<ImuSample>(5.0);
    let during = all.iter().filter(|(at, _)| (1.2..2.8).contains(&at.elapsed().as_secs_f64())).count();
    assert!(during > 50, "{during} samples during 1.6 s of corruption\n{}", r.logs());
    let mut driver = r.driver;
    assert!(driver.is_running());
    for (_, m) in &all {
        assert!(m.accel_mps2.iter().all(|a| a.is_finite()));
    }
}

#[test]
fn a_bad_config_is_refused() {
    let d = TestDomain::new();
    let cfg = d.dir().join("bno055.toml");
    std::fs::write(&cfg, "rate_hz = 400.0\n").unwrap();
    let (status, _, err) = d.run(
        &bin("safenav-bno055"),
        &["--device", "/nonexistent", "--config", cfg.to_str().unwrap()],
        Duration::from_secs(10),
    );
    assert_eq!(status.code(), Some(78));
    assert!(err.contains("rate_hz"), "{err}");
}
