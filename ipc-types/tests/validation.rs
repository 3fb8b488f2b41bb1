//! Validation rejects what it must and accepts what is plausible.

use ipc_types::topics::{self, Message};
use ipc_types::*;

fn header() -> Header {
    Header {
        seq: 1,
        stamp_ns: 2_000,
        source_stamp_ns: 1_000,
        trigger_stamp_ns: 0,
        producer: Producer::Test.code(),
        auth_tag: 0,
    }
}

fn imu() -> ImuSample {
    ImuSample {
        header: header(),
        accel_mps2: [0.0, 0.0, 9.81],
        orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
        mag_tesla: [20e-6, 0.0, -40e-6],
        temperature_c: 25.0,
        calibration: [3, 3, 3, 3],
        ..Default::default()
    }
}

#[test]
fn plausible_imu_passes_and_nan_is_named() {
    assert_eq!(imu().validate(), Ok(()));
    let mut bad = imu();
    bad.gyro_radps[2] = f64::NAN;
    assert_eq!(bad.validate(), Err(ValidationError::NonFinite { field: "gyro_radps" }));
    let mut bad = imu();
    bad.orientation_wxyz = [0.5, 0.0, 0.0, 0.0];
    assert!(matches!(bad.validate(), Err(ValidationError::NotUnit { .. })));
    let mut bad = imu();
    bad.calibration[1] = 7;
    assert!(matches!(bad.validate(), Err(ValidationError::OutOfRange { field: "calibration", .. })));
}

#[test]
fn header_stamps_and_producer_are_checked() {
    let mut h = header();
    h.source_stamp_ns = h.stamp_ns + 1;
    assert_eq!(h.validate(), Err(ValidationError::StampOrder));
    let mut h = header();
    h.producer = 999;
    assert_eq!(h.validate(), Err(ValidationError::UnknownCode { field: "header.producer", code: 999 }));
    let h = header();
    assert!(matches!(h.check_age(1_000, 10_000, 0), Err(ValidationError::FromFuture { .. })));
    assert!(matches!(h.check_age(100_000, 10_000, 0), Err(ValidationError::TooOld { .. })));
    assert_eq!(h.check_age(5_000, 10_000, 0), Ok(()));
}

#[test]
fn lidar_accepts_inf_but_not_nan_or_overfull() {
    let mut scan = LidarScan { header: header(), range_max_m: 12.0, count: 3, ..Default::default() };
    scan.points[0] = LidarPoint { angle_rad: 0.1, range_m: f32::INFINITY, quality: 0, reserved: [0; 3] };
    scan.points[1] = LidarPoint { angle_rad: 0.2, range_m: 1.5, quality: 40, reserved: [0; 3] };
    assert_eq!(scan.validate(), Ok(()));
    scan.points[2].range_m = f32::NAN;
    assert!(matches!(scan.validate(), Err(ValidationError::NonFinite { field: "points.range_m" })));
    scan.points[2].range_m = 1.0;
    scan.count = LIDAR_MAX_POINTS as u32 + 1;
    assert!(matches!(scan.validate(), Err(ValidationError::Capacity { .. })));
}

#[test]
fn command_codes_limits_and_validity_window() {
    let mut cmd = ControlCommand {
        header: header(),
        v_mps: 0.1,
        valid_until_ns: 100_002_000,
        status: SolverStatus::Solved.code(),
        ..Default::default()
    };
    assert_eq!(cmd.validate(), Ok(()));
    cmd.status = 0;
    assert!(matches!(cmd.validate(), Err(ValidationError::UnknownCode { field: "status", .. })));
    cmd.status = SolverStatus::Solved.code();
    cmd.v_mps = 1e9;
    assert!(matches!(cmd.validate(), Err(ValidationError::OutOfRange { field: "v_mps", .. })));
    cmd.v_mps = 0.1;
    cmd.valid_until_ns = 1;
    assert_eq!(cmd.validate(), Err(ValidationError::StampOrder));
}

#[test]
fn zeroed_messages_are_rejected() {
    // Zeroed shared memory must never look like a valid message.
    assert!(ImuSample::default().validate().is_err());
    assert!(ControlCommand::default().validate().is_err());
    assert!(SafetyState::default().validate().is_err());
    assert!(AppliedMotion::default().validate().is_err());
    assert!(StateEstimate::default().validate().is_err());
}

#[test]
fn sequence_check_per_publisher() {
    let mut s = SequenceCheck::<u32>::default();
    assert!(s.check(1, 1).is_ok());
    assert!(s.check(1, 2).is_ok());
    assert_eq!(s.check(1, 2), Err(ValidationError::SequenceNotIncreasing { last: 2, got: 2 }));
    assert!(s.check(2, 1).is_ok(), "a new publisher starts afresh");
    assert!(s.check(1, 3).is_ok(), "the old one still continues from its last");
}

#[test]
fn topics_are_unique_and_findable() {
    for (i, a) in topics::ALL.iter().enumerate() {
        for b in &topics::ALL[i + 1..] {
            assert_ne!(a.name, b.name);
            assert_ne!(a.short, b.short);
        }
        assert_eq!(topics::find(a.short), Some(a));
        assert_eq!(topics::find(a.name), Some(a));
    }
    assert_eq!(ImuSample::TOPIC, "safenav/sensors/imu");
    assert!(topics::find("nope").is_none());
}

#[test]
fn code_enums_round_trip() {
    for &m in SafetyMode::ALL {
        assert_eq!(SafetyMode::from_u32(m.code()), Some(m));
    }
    assert_eq!(StopReason::from_u32(0), None);
}

#[test]
fn health_text_is_truncated_on_char_boundary() {
    let mut h = Health::default();
    let long = "é".repeat(100);
    h.set_last_error(&long);
    assert!(h.last_error().len() <= HEALTH_TEXT_LEN);
    assert!(h.last_error().chars().all(|c| c == 'é'));
    h.last_error[0] = 0xff;
    assert_eq!(h.last_error(), "");
}

#[test]
fn with_topic_covers_every_topic() {
    for t in topics::ALL {
        let size = ipc_types::with_topic!(t.short, M => (core::mem::size_of::<M>(), <M as Message>::TOPIC));
        assert_eq!(size, Some((t.size, t.name)), "{}", t.short);
    }
}
