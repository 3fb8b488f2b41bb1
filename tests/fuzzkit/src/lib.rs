//! Test-only support for the property tests that fuzz safenav's decoders and config parser.
//!
//! - [`cases`] / [`config`]: the one knob for fuzz depth. `SAFENAV_FUZZ_CASES` sets the
//!   number of cases of every such property; without it each runs a short CI count that keeps
//!   a debug-build property under a few seconds. Long mode: `SAFENAV_FUZZ_CASES=1000000`
//!   (`scripts/fuzz-long.sh` runs that in release).
//! - [`mutated`]: "take a valid encoded stream and damage it": bit flips, overwritten,
//!   inserted, deleted, duplicated and spliced bytes, truncation. Random bytes alone rarely
//!   get past a decoder's first check; damaged valid streams reach the deep paths (resync,
//!   length fields, checksums that almost match).
//! - [`chunks`]: a stream cut at arbitrary points, as a serial port delivers it.

use proptest::prelude::*;
use proptest::test_runner::Config;

/// The environment variable that sets the number of cases of every fuzz property.
pub const CASES_ENV: &str = "SAFENAV_FUZZ_CASES";

/// Cases for one property: `SAFENAV_FUZZ_CASES` when set, else `ci` (the short CI count).
///
/// A value that is not a positive number is a mistake in the caller's command line, not a
/// reason to silently run the short mode: it panics naming the variable.
pub fn cases(ci: u32) -> u32 {
    match std::env::var(CASES_ENV) {
        Ok(v) => match v.trim().parse::<u32>() {
            Ok(n) if n > 0 => n,
            _ => panic!("{CASES_ENV}={v:?} is not a positive number of cases"),
        },
        Err(_) => ci,
    }
}

/// A proptest configuration running [`cases`]`(ci)` cases.
pub fn config(ci: u32) -> Config {
    scaled(ci, 1)
}

/// For a property whose cases are `per` times as costly as most (large inputs): a `per`-th
/// of [`cases`]`(ci)`, at least one.
///
/// In long mode (`SAFENAV_FUZZ_CASES` set) it says on stderr how many cases the property
/// runs, which `scripts/fuzz-long.sh` reports (run the tests with `--nocapture`).
pub fn scaled(ci: u32, per: u32) -> Config {
    let n = (cases(ci) / per.max(1)).max(1);
    if std::env::var_os(CASES_ENV).is_some() {
        eprintln!("{CASES_ENV}: {n} cases");
    }
    Config { cases: n, ..Config::default() }
}

/// One damage to a byte stream. Positions are taken modulo the stream's length when
/// applied, so any edit applies to any stream (and shrinks well).
#[derive(Debug, Clone)]
pub enum Edit {
    /// Flip one bit.
    Flip { at: usize, bit: u8 },
    /// Overwrite one byte.
    Set { at: usize, byte: u8 },
    /// Insert bytes.
    Insert { at: usize, bytes: Vec<u8> },
    /// Remove up to `len` bytes.
    Delete { at: usize, len: usize },
    /// Repeat a stretch right after itself (a stuck or echoing line).
    Duplicate { at: usize, len: usize },
    /// Copy a stretch from elsewhere in the stream (brings sync bytes and headers to odd places).
    Splice { from: usize, at: usize, len: usize },
    /// Cut the stream short.
    Truncate { at: usize },
}

/// Bytes that mean something to at least one of the protocols: sync and start bytes
/// (RPLiDAR `A5 5A`, BNO055 `AA BB EE`), JSON structure and line ends (A121), extremes.
const INTERESTING: &[u8] = &[
    0x00, 0x01, 0x0A, 0x0D, 0x20, 0x22, 0x2C, 0x3A, 0x5A, 0x5B, 0x5D, 0x7B, 0x7D, 0x7F, 0x80, 0xA5, 0xAA, 0xBB, 0xEE,
    0xFF,
];

fn byte() -> impl Strategy<Value = u8> {
    prop_oneof![any::<u8>(), proptest::sample::select(INTERESTING)]
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        3 => (any::<usize>(), 0u8..8).prop_map(|(at, bit)| Edit::Flip { at, bit }),
        2 => (any::<usize>(), byte()).prop_map(|(at, byte)| Edit::Set { at, byte }),
        2 => (any::<usize>(), proptest::collection::vec(byte(), 1..12)).prop_map(|(at, bytes)| Edit::Insert { at, bytes }),
        2 => (any::<usize>(), 1usize..16).prop_map(|(at, len)| Edit::Delete { at, len }),
        1 => (any::<usize>(), 1usize..64).prop_map(|(at, len)| Edit::Duplicate { at, len }),
        1 => (any::<usize>(), any::<usize>(), 1usize..32).prop_map(|(from, at, len)| Edit::Splice { from, at, len }),
        1 => any::<usize>().prop_map(|at| Edit::Truncate { at }),
    ]
}

/// 1 to 8 edits.
pub fn edits() -> impl Strategy<Value = Vec<Edit>> {
    proptest::collection::vec(edit(), 1..8)
}

/// `bytes` with `edits` applied in order.
pub fn apply(edits: &[Edit], mut bytes: Vec<u8>) -> Vec<u8> {
    for e in edits {
        let n = bytes.len();
        match *e {
            Edit::Flip { at, bit } if n > 0 => bytes[at % n] ^= 1 << (bit % 8),
            Edit::Set { at, byte } if n > 0 => bytes[at % n] = byte,
            Edit::Insert { at, bytes: ref ins } => {
                let at = at % (n + 1);
                bytes.splice(at..at, ins.iter().copied());
            }
            Edit::Delete { at, len } if n > 0 => {
                let at = at % n;
                bytes.drain(at..(at + len).min(n));
            }
            Edit::Duplicate { at, len } if n > 0 => {
                let at = at % n;
                let stretch = bytes[at..(at + len).min(n)].to_vec();
                let end = at + stretch.len();
                bytes.splice(end..end, stretch);
            }
            Edit::Splice { from, at, len } if n > 0 => {
                let from = from % n;
                let stretch = bytes[from..(from + len).min(n)].to_vec();
                let at = at % (n + 1);
                bytes.splice(at..at, stretch);
            }
            Edit::Truncate { at } if n > 0 => bytes.truncate(at % n),
            _ => {}
        }
    }
    bytes
}

/// A valid stream from `valid`, damaged by 1 to 8 [`Edit`]s.
pub fn mutated(valid: impl Strategy<Value = Vec<u8>>) -> impl Strategy<Value = Vec<u8>> {
    (valid, edits()).prop_map(|(v, e)| apply(&e, v))
}

/// Chunk sizes for [`chunks`]: 1 to 16 sizes of 1 to `max` bytes, used in turn.
pub fn cuts(max: usize) -> impl Strategy<Value = Vec<usize>> {
    proptest::collection::vec(1..=max.max(1), 1..16)
}

/// `bytes` cut into pieces of the sizes in `cuts`, cycled (every piece non-empty).
pub fn chunks<'a>(bytes: &'a [u8], cuts: &'a [usize]) -> impl Iterator<Item = &'a [u8]> + 'a {
    let mut at = 0;
    let mut k = 0;
    std::iter::from_fn(move || {
        if at >= bytes.len() {
            return None;
        }
        let size = cuts.get(k % cuts.len().max(1)).copied().unwrap_or(1).max(1);
        k += 1;
        let piece = &bytes[at..(at + size).min(bytes.len())];
        at += piece.len();
        Some(piece)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edits_do_what_they_say() {
        let v = || vec![1u8, 2, 3, 4, 5];
        assert_eq!(apply(&[Edit::Flip { at: 7, bit: 0 }], v()), [1, 2, 2, 4, 5]);
        assert_eq!(apply(&[Edit::Set { at: 0, byte: 9 }], v()), [9, 2, 3, 4, 5]);
        assert_eq!(apply(&[Edit::Insert { at: 5, bytes: vec![7, 7] }], v()), [1, 2, 3, 4, 5, 7, 7]);
        assert_eq!(apply(&[Edit::Delete { at: 3, len: 9 }], v()), [1, 2, 3]);
        assert_eq!(apply(&[Edit::Duplicate { at: 1, len: 2 }], v()), [1, 2, 3, 2, 3, 4, 5]);
        assert_eq!(apply(&[Edit::Splice { from: 3, at: 0, len: 2 }], v()), [4, 5, 1, 2, 3, 4, 5]);
        assert_eq!(apply(&[Edit::Truncate { at: 2 }], v()), [1, 2]);
        assert_eq!(apply(&[Edit::Delete { at: 0, len: 1 }], Vec::new()), Vec::<u8>::new());
    }

    #[test]
    fn chunks_cover_the_stream_in_order() {
        let bytes: Vec<u8> = (0..50).collect();
        let pieces: Vec<&[u8]> = chunks(&bytes, &[3, 7]).collect();
        assert_eq!(pieces[0], &[0, 1, 2]);
        assert_eq!(pieces[1].len(), 7);
        assert_eq!(pieces.concat(), bytes);
        assert_eq!(chunks(&[], &[3]).count(), 0);
    }

    #[test]
    fn the_knob_defaults_to_the_ci_count() {
        // Only meaningful when the variable is unset (the CI run); long mode sets it.
        if std::env::var_os(CASES_ENV).is_none() {
            assert_eq!(cases(123), 123);
        }
    }
}
