//! Property tests: encode/decode round trips, and garbage never panics or hangs a decoder.

use proptest::prelude::*;
use safenav_rplidar::protocol::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn nodes_round_trip(start: bool, quality in 0u8..64, angle in 0u16..(360 * 64), dist: u16) {
        let n = Node { start, quality, angle_q6: angle, distance_q2: dist };
        prop_assert_eq!(Node::decode(&n.encode()), Ok(n));
    }

    #[test]
    fn capsules_round_trip(start: bool, angle in 0u16..(360 * 64), d in proptest::collection::vec((0u16..16384, 0u16..16384, 0u8..64, 0u8..64), 16)) {
        let mut cabins = [(0, 0, 0, 0); 16];
        cabins.copy_from_slice(&d);
        let c = Capsule { start, start_angle_q6: angle, cabins };
        prop_assert_eq!(Capsule::decode(&c.encode()), Ok(c));
    }

    #[test]
    fn descriptors_round_trip(len in 0u32..(1 << 30), multiple: bool, ty: u8) {
        let d = Descriptor::new(len, if multiple { SendMode::Multiple } else { SendMode::Single }, ty);
        prop_assert_eq!(Descriptor::decode(&d.encode()), Ok(d));
    }

    #[test]
    fn garbage_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..2048), split in 1usize..64) {
        let mut nodes = NodeStream::default();
        let mut requests = RequestParser::default();
        let mut express = ExpressDecoder::default();
        for chunk in bytes.chunks(split) {
            nodes.push(chunk, |n| assert!(n.angle_q6 < 360 * 64));
            let _ = requests.push(chunk);
        }
        for chunk in bytes.chunks_exact(84) {
            if let Ok(c) = Capsule::decode(chunk.try_into().unwrap()) {
                express.push(c, |n| assert!(n.angle_q6 < 360 * 64));
            }
        }
        let _ = Info::decode(&bytes[..bytes.len().min(20)]);
        let _ = Health::decode(&bytes[..bytes.len().min(3)]);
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
}
