//! Property tests: burst round trips, and garbage never panics a parser.

use proptest::prelude::*;
use safenav_bno055::protocol::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn bursts_round_trip_within_one_lsb(acc in -100.0f64..100.0, gyr in -30.0f64..30.0, q in -1.0f64..1.0, unit_sel: u8) {
        let b = Burst { accel_mps2: [acc, -acc, acc / 2.0], gyro_radps: [gyr, 0.0, -gyr], quaternion: [q, 0.0, 0.0, q], ..Burst::default() };
        let u = Units::from_unit_sel(unit_sel);
        let d = Burst::decode_units(&b.encode_units(u), u).unwrap();
        prop_assert!((d.accel_mps2[0] - acc).abs() <= 1.0 / u.accel_per_mps2);
        prop_assert!((d.gyro_radps[2] + gyr).abs() <= 1.0 / u.gyro_per_radps);
        prop_assert!((d.quaternion[3] - q).abs() <= 1.0 / 16384.0);
    }

    #[test]
    fn garbage_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..512), expect in proptest::option::of(1u8..129)) {
        let mut p = FrameParser::default();
        for &b in &bytes {
            if let Some(Ok(Frame::Write { data, .. })) = p.push(b) {
                prop_assert!(!data.is_empty() && data.len() <= MAX_LEN);
            }
        }
        let mut at = 0;
        while at < bytes.len() {
            match parse_response(&bytes[at..], expect) {
                Ok(Some((_, used))) => at += used,
                Ok(None) => break,
                Err(_) => at += 1,
            }
        }
        let _ = Burst::decode(&bytes[..bytes.len().min(BURST_LEN as usize)]);
    }
}
