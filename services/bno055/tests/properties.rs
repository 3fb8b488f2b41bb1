//! Property tests: burst round trips, and garbage (random, or valid frames damaged by
//! `safenav_fuzzkit::mutated`) in either direction never panics a parser, never leaves it
//! holding more than its cap, and never stalls it. Depth: `SAFENAV_FUZZ_CASES` (see
//! `safenav-fuzzkit`; the default is the short CI count).

use proptest::prelude::*;
use safenav_bno055::protocol::*;
use safenav_fuzzkit::{chunks, config, cuts, mutated};

/// Cases per property in CI (debug build, a few seconds each).
const CI: u32 = 2000;

/// A valid host → device stream: reads and writes of 1..=128 bytes.
fn host_stream() -> impl Strategy<Value = Vec<u8>> {
    let frame = prop_oneof![
        (any::<u8>(), 1u8..=MAX_LEN as u8).prop_map(|(r, n)| encode_read(r, n).to_vec()),
        (any::<u8>(), proptest::collection::vec(any::<u8>(), 1..=MAX_LEN)).prop_map(|(r, d)| encode_write(r, &d)),
    ];
    proptest::collection::vec(frame, 0..8).prop_map(|f| f.concat())
}

fn response() -> impl Strategy<Value = Response> {
    prop_oneof![
        any::<u8>().prop_map(|c| Response::Status(Status::from_code(c))),
        proptest::collection::vec(any::<u8>(), 0..=MAX_LEN).prop_map(Response::Data),
    ]
}

/// A valid device → host stream: data and status (error) responses.
fn device_stream() -> impl Strategy<Value = Vec<u8>> {
    proptest::collection::vec(response(), 0..8).prop_map(|rs| rs.iter().flat_map(Response::encode).collect())
}

/// The device side, byte by byte (with the inter-byte timeout firing at `abandon` bytes):
/// each byte is either held (the buffer grows by one) or completes a frame or an error (the
/// buffer empties); the buffer never exceeds its cap.
fn check_frames(bytes: &[u8], abandon: &[usize]) -> Result<Vec<Frame>, TestCaseError> {
    let mut p = FrameParser::default();
    let mut frames = Vec::new();
    for (i, &b) in bytes.iter().enumerate() {
        if abandon.contains(&i) {
            let had = p.buffered() > 0;
            prop_assert_eq!(p.abandon(), had);
            prop_assert_eq!(p.buffered(), 0);
        }
        let before = p.buffered();
        match p.push(b) {
            None => prop_assert_eq!(p.buffered(), before + 1, "a byte held must grow the buffer by one"),
            Some(r) => {
                prop_assert_eq!(p.buffered(), 0, "a completed frame must empty the buffer");
                if let Ok(f) = r {
                    if let Frame::Write { data, .. } = &f {
                        prop_assert!(!data.is_empty() && data.len() <= MAX_LEN);
                    }
                    frames.push(f);
                }
            }
        }
        prop_assert!(p.buffered() <= FRAME_MAX_HELD, "FrameParser holds {} bytes", p.buffered());
        prop_assert_eq!(p.has_partial(), p.buffered() > 0);
    }
    Ok(frames)
}

/// The host side as the driver reads: bytes accumulate until `parse_response` decides. A
/// decision must come by [`RESPONSE_MAX_LEN`] bytes (so the receive buffer is bounded), a
/// response must re-encode to exactly the bytes it used, and an error costs one byte.
fn check_responses(bytes: &[u8], cuts: &[usize], expect: Option<u8>) -> Result<Vec<Response>, TestCaseError> {
    let mut buf: Vec<u8> = Vec::new();
    let mut got = Vec::new();
    for chunk in chunks(bytes, cuts) {
        buf.extend_from_slice(chunk);
        loop {
            match parse_response(&buf, expect) {
                Ok(Some((r, used))) => {
                    prop_assert!((2..=buf.len()).contains(&used));
                    prop_assert_eq!(&r.encode()[..], &buf[..used]);
                    if let (Response::Data(d), Some(n)) = (&r, expect) {
                        prop_assert_eq!(d.len(), n as usize);
                    }
                    buf.drain(..used);
                    got.push(r);
                }
                Ok(None) => {
                    prop_assert!(buf.len() < RESPONSE_MAX_LEN, "undecided after {} bytes", buf.len());
                    break;
                }
                Err(_) => {
                    buf.drain(..1);
                }
            }
        }
    }
    Ok(got)
}

proptest! {
    #![proptest_config(config(CI))]

    #[test]
    fn bursts_round_trip_within_one_lsb(acc in -100.0f64..100.0, gyr in -30.0f64..30.0, q in -1.0f64..1.0, unit_sel: u8) {
        let b = Burst { accel_mps2: [acc, -acc, acc / 2.0], gyro_radps: [gyr, 0.0, -gyr], quaternion: [q, 0.0, 0.0, q], ..Burst::default() };
        let u = Units::from_unit_sel(unit_sel);
        let d = Burst::decode_units(&b.encode_units(u), u).unwrap();
        prop_assert!((d.accel_mps2[0] - acc).abs() <= 1.0 / u.accel_per_mps2);
        prop_assert!((d.gyro_radps[2] + gyr).abs() <= 1.0 / u.gyro_per_radps);
        prop_assert!((d.quaternion[3] - q).abs() <= 1.0 / 16384.0);
    }

    /// Any register bytes of any length: the burst length decodes to finite values and
    /// calibration levels 0..=3, every other length is an error.
    #[test]
    fn any_burst_bytes(b in proptest::collection::vec(any::<u8>(), 0..64), unit_sel: u8) {
        match Burst::decode_units(&b, Units::from_unit_sel(unit_sel)) {
            Ok(d) => {
                prop_assert_eq!(b.len(), BURST_LEN as usize);
                prop_assert!(d.accel_mps2.iter().chain(&d.gyro_radps).chain(&d.quaternion).all(|v| v.is_finite()));
                prop_assert!(d.calibration.iter().all(|&c| c <= 3));
            }
            Err(_) => prop_assert_ne!(b.len(), BURST_LEN as usize),
        }
    }

    /// Every status code, known or not, survives the trip and prints.
    #[test]
    fn status_codes_round_trip(c: u8) {
        let s = Status::from_code(c);
        prop_assert_eq!(s.code(), c);
        prop_assert!(!s.to_string().is_empty());
    }

    #[test]
    fn valid_host_frames_decode_whole(reads in proptest::collection::vec((any::<u8>(), 1u8..=MAX_LEN as u8), 0..4),
                                      writes in proptest::collection::vec((any::<u8>(), proptest::collection::vec(any::<u8>(), 1..=MAX_LEN)), 0..4)) {
        let mut bytes = Vec::new();
        let mut want = Vec::new();
        for (&(register, len), (wr, data)) in reads.iter().zip(&writes) {
            bytes.extend(encode_read(register, len));
            bytes.extend(encode_write(*wr, data));
            want.push(Frame::Read { register, len });
            want.push(Frame::Write { register: *wr, data: data.clone() });
        }
        prop_assert_eq!(check_frames(&bytes, &[])?, want);
    }

    #[test]
    fn valid_responses_decode_whole(rs in proptest::collection::vec(response(), 0..8), cuts in cuts(64)) {
        let bytes: Vec<u8> = rs.iter().flat_map(Response::encode).collect();
        prop_assert_eq!(check_responses(&bytes, &cuts, None)?, rs);
    }

    #[test]
    fn random_bytes_never_panic_and_stay_bounded(bytes in proptest::collection::vec(any::<u8>(), 0..1024),
                                                 cuts in cuts(64), expect in proptest::option::of(1u8..=MAX_LEN as u8),
                                                 abandon in proptest::collection::vec(0usize..1024, 0..4)) {
        check_frames(&bytes, &abandon)?;
        check_responses(&bytes, &cuts, expect)?;
    }

    #[test]
    fn damaged_host_streams(bytes in mutated(host_stream()), abandon in proptest::collection::vec(0usize..1200, 0..3)) {
        check_frames(&bytes, &abandon)?;
    }

    #[test]
    fn damaged_device_streams(bytes in mutated(device_stream()), cuts in cuts(64), expect in proptest::option::of(1u8..=MAX_LEN as u8)) {
        check_responses(&bytes, &cuts, expect)?;
    }
}
