//! Property tests: encode/decode round trips, and garbage (random, or a valid stream damaged
//! by `safenav_fuzzkit::mutated`) never panics or hangs a decoder, nor grows its buffer past
//! the stated cap. Depth: `SAFENAV_FUZZ_CASES` (see `safenav-fuzzkit`; the default is the
//! short CI count).

use proptest::prelude::*;
use safenav_fuzzkit::{chunks, config, cuts, mutated};
use safenav_rplidar::protocol::*;

/// Cases per property in CI (debug build, a few seconds each).
const CI: u32 = 2000;

fn node() -> impl Strategy<Value = Node> {
    (any::<bool>(), 0u8..64, 0u16..(360 * 64), any::<u16>()).prop_map(|(start, quality, angle_q6, distance_q2)| Node {
        start,
        quality,
        angle_q6,
        distance_q2,
    })
}

fn capsule() -> impl Strategy<Value = Capsule> {
    (any::<bool>(), 0u16..(360 * 64), proptest::collection::vec((0u16..16384, 0u16..16384, 0u8..64, 0u8..64), 16))
        .prop_map(|(start, start_angle_q6, d)| {
            let mut cabins = [(0, 0, 0, 0); 16];
            cabins.copy_from_slice(&d);
            Capsule { start, start_angle_q6, cabins }
        })
}

/// A valid standard-scan stream: a descriptor, then nodes.
fn node_stream() -> impl Strategy<Value = Vec<u8>> {
    proptest::collection::vec(node(), 0..120).prop_map(|nodes| {
        let mut b = SCAN_DESCRIPTOR.encode().to_vec();
        b.extend(nodes.iter().flat_map(|n| n.encode()));
        b
    })
}

fn capsule_stream() -> impl Strategy<Value = Vec<u8>> {
    proptest::collection::vec(capsule(), 0..8).prop_map(|cs| cs.iter().flat_map(|c| c.encode()).collect())
}

/// A valid host → device stream: requests with and without payloads.
fn request_stream() -> impl Strategy<Value = Vec<u8>> {
    let request = prop_oneof![
        proptest::sample::select(vec![
            cmd::STOP,
            cmd::RESET,
            cmd::SCAN,
            cmd::FORCE_SCAN,
            cmd::GET_INFO,
            cmd::GET_HEALTH
        ])
        .prop_map(|c| encode_request(c, &[])),
        (
            proptest::sample::select(vec![
                cmd::EXPRESS_SCAN,
                cmd::SET_MOTOR_PWM,
                cmd::GET_LIDAR_CONF,
                cmd::GET_ACC_BOARD_FLAG
            ]),
            proptest::collection::vec(any::<u8>(), 0..300)
        )
            .prop_map(|(c, p)| encode_request(c, &p)),
    ];
    proptest::collection::vec(request, 0..12).prop_map(|rs| rs.concat())
}

/// Feeds `bytes` in the given cuts and checks the NodeStream's invariants after every push:
/// angles within a revolution, the buffer under its cap, and every byte accounted for (a
/// node, a skipped byte, or held): the decoder always consumes its input.
fn check_node_stream(bytes: &[u8], cuts: &[usize]) -> Result<Vec<Node>, TestCaseError> {
    let mut s = NodeStream::default();
    let mut got = Vec::new();
    let mut fed = 0usize;
    for chunk in chunks(bytes, cuts) {
        s.push(chunk, |n| got.push(n));
        fed += chunk.len();
        prop_assert!(s.buffered() <= NODE_STREAM_MAX_HELD, "NodeStream holds {} bytes", s.buffered());
        prop_assert_eq!(5 * got.len() + s.skipped_bytes as usize + s.buffered(), fed, "bytes unaccounted for");
    }
    prop_assert!(got.iter().all(|n| n.angle_q6 < 360 * 64));
    Ok(got)
}

fn check_capsule_stream(bytes: &[u8], cuts: &[usize]) -> Result<Vec<Capsule>, TestCaseError> {
    let mut s = CapsuleStream::default();
    let mut express = ExpressDecoder::default();
    let mut got = Vec::new();
    let mut fed = 0usize;
    for chunk in chunks(bytes, cuts) {
        s.push(chunk, |c| {
            let mut nodes = 0;
            express.push(c, |n| {
                assert!(n.angle_q6 < 360 * 64, "express node at {}", n.angle_q6);
                nodes += 1;
            });
            assert!(nodes == 0 || nodes == 32, "a capsule gave {nodes} nodes");
            got.push(c);
        });
        fed += chunk.len();
        prop_assert!(s.buffered() < CAPSULE_LEN, "CapsuleStream holds {} bytes", s.buffered());
        prop_assert_eq!(CAPSULE_LEN * got.len() + s.skipped_bytes as usize + s.buffered(), fed);
    }
    Ok(got)
}

fn check_requests(bytes: &[u8], cuts: &[usize]) -> Result<Vec<Request>, TestCaseError> {
    let mut p = RequestParser::default();
    let mut got = Vec::new();
    for chunk in chunks(bytes, cuts) {
        got.extend(p.push(chunk));
        prop_assert!(p.buffered() <= REQUEST_MAX_HELD, "RequestParser holds {} bytes", p.buffered());
    }
    for r in &got {
        prop_assert!(r.command & cmd::HAS_PAYLOAD != 0 || r.payload.is_empty());
        prop_assert!(r.payload.len() <= 255);
    }
    Ok(got)
}

proptest! {
    #![proptest_config(config(CI))]

    #[test]
    fn nodes_round_trip(n in node()) {
        prop_assert_eq!(Node::decode(&n.encode()), Ok(n));
    }

    #[test]
    fn capsules_round_trip(c in capsule()) {
        prop_assert_eq!(Capsule::decode(&c.encode()), Ok(c));
    }

    #[test]
    fn descriptors_round_trip(len in 0u32..(1 << 30), multiple: bool, ty: u8) {
        let d = Descriptor::new(len, if multiple { SendMode::Multiple } else { SendMode::Single }, ty);
        prop_assert_eq!(Descriptor::decode(&d.encode()), Ok(d));
    }

    /// Any 7 bytes: an error, or a descriptor that re-encodes to what decoding gives again.
    #[test]
    fn any_descriptor_bytes(b: [u8; 7], want_single: bool) {
        if let Ok(d) = Descriptor::decode(&b) {
            prop_assert_eq!(Descriptor::decode(&d.encode()), Ok(d));
            prop_assert_eq!(&d.encode()[..2], &b[..2]);
            let want = if want_single { HEALTH_DESCRIPTOR } else { SCAN_DESCRIPTOR };
            prop_assert_eq!(d.expect(&want).is_ok(), d.data_type == want.data_type && d.len == want.len);
        }
    }

    /// Any bytes that pass a capsule's sync and checksum re-encode to exactly themselves: no
    /// bit of a capsule is lost or invented.
    #[test]
    fn any_capsule_bytes(b in proptest::collection::vec(any::<u8>(), CAPSULE_LEN), valid in capsule(), edits in safenav_fuzzkit::edits()) {
        let damaged = safenav_fuzzkit::apply(&edits, valid.encode().to_vec());
        for bytes in [b, damaged] {
            let Ok(arr) = <[u8; CAPSULE_LEN]>::try_from(bytes.as_slice()) else { continue };
            if let Ok(c) = Capsule::decode(&arr) {
                prop_assert_eq!(c.encode(), arr);
            }
        }
    }

    /// The single-response payloads: any length, any bytes.
    #[test]
    fn any_payload_bytes(b in proptest::collection::vec(any::<u8>(), 0..32)) {
        if let Ok(i) = Info::decode(&b) { prop_assert_eq!(i.encode().to_vec(), b.clone()); }
        if let Ok(h) = Health::decode(&b) { prop_assert_eq!(h.encode().to_vec(), b.clone()); }
        if let Ok(r) = SampleRate::decode(&b) { prop_assert_eq!(r.encode().to_vec(), b.clone()); }
    }

    #[test]
    fn random_bytes_never_panic_and_stay_bounded(bytes in proptest::collection::vec(any::<u8>(), 0..2048), cuts in cuts(64)) {
        check_node_stream(&bytes, &cuts)?;
        check_capsule_stream(&bytes, &cuts)?;
        check_requests(&bytes, &cuts)?;
    }

    #[test]
    fn damaged_node_streams(bytes in mutated(node_stream()), cuts in cuts(300)) {
        check_node_stream(&bytes, &cuts)?;
    }

    #[test]
    fn damaged_capsule_streams(bytes in mutated(capsule_stream()), cuts in cuts(300)) {
        check_capsule_stream(&bytes, &cuts)?;
    }

    #[test]
    fn damaged_request_streams(bytes in mutated(request_stream()), cuts in cuts(64)) {
        check_requests(&bytes, &cuts)?;
    }

    /// Undamaged streams come out whole, however they are cut.
    #[test]
    fn valid_streams_decode_whole(nodes in proptest::collection::vec(node(), 1..60),
                                  caps in proptest::collection::vec(capsule(), 1..6),
                                  reqs in request_stream(), cuts in cuts(200)) {
        let bytes: Vec<u8> = nodes.iter().flat_map(|n| n.encode()).collect();
        prop_assert_eq!(check_node_stream(&bytes, &cuts)?, nodes);
        let bytes: Vec<u8> = caps.iter().flat_map(|c| c.encode()).collect();
        prop_assert_eq!(check_capsule_stream(&bytes, &cuts)?, caps);
        let got = check_requests(&reqs, &cuts)?;
        let again: Vec<u8> = got.iter().flat_map(|r| encode_request(r.command, &r.payload)).collect();
        prop_assert_eq!(again, reqs);
    }

    #[test]
    fn a_valid_stream_survives_inserted_garbage(prefix in proptest::collection::vec(any::<u8>(), 0..40)) {
        let good: Vec<Node> = (0..50).map(|i| Node { start: i == 0, quality: 30, angle_q6: i * 400, distance_q2: 4000 }).collect();
        let mut bytes = prefix;
        bytes.extend(good.iter().flat_map(|n| n.encode()));
        let mut s = NodeStream::default();
        let mut got = Vec::new();
        s.push(&bytes, |n| got.push(n));
        // Garbage in front costs at most a few nodes at the start.
        let tail: Vec<_> = good[5..].to_vec();
        prop_assert!(tail.iter().all(|n| got.contains(n)), "lost nodes after resync");
    }

    #[test]
    fn a_capsule_stream_survives_inserted_garbage(prefix in proptest::collection::vec(any::<u8>(), 0..200), caps in proptest::collection::vec(capsule(), 5..8)) {
        let mut bytes = prefix;
        bytes.extend(caps.iter().flat_map(|c| c.encode()));
        let got = check_capsule_stream(&bytes, &[97])?;
        // A false sync in the garbage can swallow a capsule or two; losing the last of five
        // takes four false syncs in a row (p < 1e-11).
        prop_assert_eq!(got.last(), caps.last());
    }
}
