//! The RPLiDAR A1/A2 serial protocol (Slamtec `sl_lidar_cmd.h` / `sl_lidar_protocol.h`), both
//! directions: the driver encodes requests and decodes responses, the emulator the reverse.
//! Pure code: bytes in, values out, errors as values.
//!
//! - Request: `A5 CMD` or, for commands with bit 7 set, `A5 CMD SIZE PAYLOAD CHK` with
//!   `CHK = A5 ^ CMD ^ SIZE ^ PAYLOAD…`.
//! - Response descriptor: `A5 5A` + u32 LE (bits 0..29 length, 30..31 send mode) + data type.
//! - Standard scan node (5 B): quality/S/!S, C/angle low, angle high, distance q2 (u16 LE).
//! - Express scan capsule (84 B): sync nibbles + XOR checksum, start angle q6 + S, 16 cabins.
//!
//! Angles on the wire are the device's: degrees, **clockwise** seen from above.

use std::fmt;

pub const SYNC1: u8 = 0xA5;
pub const SYNC2: u8 = 0x5A;

/// Request command bytes.
pub mod cmd {
    pub const STOP: u8 = 0x25;
    pub const RESET: u8 = 0x40;
    pub const SCAN: u8 = 0x20;
    pub const FORCE_SCAN: u8 = 0x21;
    pub const EXPRESS_SCAN: u8 = 0x82;
    pub const GET_INFO: u8 = 0x50;
    pub const GET_HEALTH: u8 = 0x52;
    pub const GET_SAMPLERATE: u8 = 0x59;
    pub const GET_LIDAR_CONF: u8 = 0x84;
    pub const SET_MOTOR_PWM: u8 = 0xF0;
    pub const GET_ACC_BOARD_FLAG: u8 = 0xFF;
    /// Commands with this bit carry a payload and a checksum.
    pub const HAS_PAYLOAD: u8 = 0x80;
}

/// Response data types (last byte of the descriptor).
pub mod data_type {
    pub const INFO: u8 = 0x04;
    pub const HEALTH: u8 = 0x06;
    pub const SAMPLERATE: u8 = 0x15;
    pub const SCAN: u8 = 0x81;
    pub const EXPRESS_LEGACY: u8 = 0x82;
    pub const ACC_BOARD_FLAG: u8 = 0xFF;
}

/// What was wrong with bytes from the wire.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ProtocolError {
    /// A response descriptor did not start with `A5 5A`.
    BadDescriptorSync([u8; 2]),
    /// A descriptor of another type or size than the request expects.
    UnexpectedDescriptor { want_type: u8, got_type: u8, got_len: u32 },
    /// A scan node whose S / !S or C bits are inconsistent.
    BadNode([u8; 5]),
    /// An express capsule without its sync nibbles.
    BadCapsuleSync,
    /// An express capsule whose checksum does not match.
    BadCapsuleChecksum { want: u8, got: u8 },
    /// A payload of the wrong length.
    Length { what: &'static str, want: usize, got: usize },
    /// A health status code outside 0..=2.
    BadHealthStatus(u8),
}

impl fmt::Display for ProtocolError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadDescriptorSync(b) => write!(f, "response descriptor starts {:02X} {:02X}, not A5 5A", b[0], b[1]),
            Self::UnexpectedDescriptor { want_type, got_type, got_len } => {
                write!(f, "expected a response of type {want_type:#04x}, got type {got_type:#04x} of {got_len} bytes")
            }
            Self::BadNode(b) => write!(f, "invalid scan node {b:02X?} (check bits)"),
            Self::BadCapsuleSync => write!(f, "express capsule without sync nibbles A/5"),
            Self::BadCapsuleChecksum { want, got } => {
                write!(f, "express capsule checksum {got:#04x}, computed {want:#04x}")
            }
            Self::Length { what, want, got } => write!(f, "{what}: expected {want} bytes, got {got}"),
            Self::BadHealthStatus(s) => write!(f, "health status {s} is not 0 (good), 1 (warning) or 2 (error)"),
        }
    }
}

impl std::error::Error for ProtocolError {}

// ---------------------------------------------------------------------------------------
// Requests
// ---------------------------------------------------------------------------------------

/// The bytes of a request.
pub fn encode_request(command: u8, payload: &[u8]) -> Vec<u8> {
    let mut out = vec![SYNC1, command];
    if command & cmd::HAS_PAYLOAD != 0 {
        let size = payload.len().min(255) as u8;
        out.push(size);
        out.extend_from_slice(&payload[..size as usize]);
        out.push(checksum(&out));
    }
    out
}

fn checksum(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0, |acc, b| acc ^ b)
}

/// A request as the device sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Request {
    pub command: u8,
    pub payload: Vec<u8>,
}

/// Device side: splits the host's byte stream into requests. Bytes before a sync byte and
/// requests with a bad checksum are dropped, as the device does.
#[derive(Debug, Default)]
pub struct RequestParser {
    buf: Vec<u8>,
    /// Requests dropped for a bad checksum.
    pub rejected: u64,
}

/// Most bytes a [`RequestParser`] holds between pushes: a request with a 255-byte payload
/// short of its checksum.
pub const REQUEST_MAX_HELD: usize = 3 + 255;

impl RequestParser {
    /// Bytes held for an incomplete request (≤ [`REQUEST_MAX_HELD`]).
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    pub fn push(&mut self, bytes: &[u8]) -> Vec<Request> {
        self.buf.extend_from_slice(bytes);
        let mut out = Vec::new();
        loop {
            match self.buf.iter().position(|&b| b == SYNC1) {
                Some(0) => {}
                Some(i) => {
                    self.buf.drain(..i);
                }
                None => {
                    self.buf.clear();
                    return out;
                }
            }
            if self.buf.len() < 2 {
                return out;
            }
            let command = self.buf[1];
            if command & cmd::HAS_PAYLOAD == 0 {
                out.push(Request { command, payload: Vec::new() });
                self.buf.drain(..2);
                continue;
            }
            if self.buf.len() < 3 {
                return out;
            }
            let size = self.buf[2] as usize;
            if self.buf.len() < 4 + size {
                return out;
            }
            let frame: Vec<u8> = self.buf.drain(..4 + size).collect();
            if checksum(&frame[..3 + size]) == frame[3 + size] {
                out.push(Request { command, payload: frame[3..3 + size].to_vec() });
            } else {
                self.rejected += 1;
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// Response descriptor and single responses
// ---------------------------------------------------------------------------------------

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SendMode {
    Single,
    Multiple,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Descriptor {
    pub len: u32,
    pub mode: SendMode,
    pub data_type: u8,
}

impl Descriptor {
    pub const fn new(len: u32, mode: SendMode, data_type: u8) -> Self {
        Self { len, mode, data_type }
    }

    pub fn encode(&self) -> [u8; 7] {
        let mode = match self.mode {
            SendMode::Single => 0u32,
            SendMode::Multiple => 1u32,
        };
        let word = (self.len & 0x3FFF_FFFF) | (mode << 30);
        let w = word.to_le_bytes();
        [SYNC1, SYNC2, w[0], w[1], w[2], w[3], self.data_type]
    }

    pub fn decode(b: &[u8; 7]) -> Result<Self, ProtocolError> {
        if b[0] != SYNC1 || b[1] != SYNC2 {
            return Err(ProtocolError::BadDescriptorSync([b[0], b[1]]));
        }
        let word = u32::from_le_bytes([b[2], b[3], b[4], b[5]]);
        let mode = if word >> 30 == 0 { SendMode::Single } else { SendMode::Multiple };
        Ok(Self { len: word & 0x3FFF_FFFF, mode, data_type: b[6] })
    }

    /// Checks that this is the response `want` that a request expects.
    pub fn expect(&self, want: &Descriptor) -> Result<(), ProtocolError> {
        if self.data_type == want.data_type && self.len == want.len {
            Ok(())
        } else {
            Err(ProtocolError::UnexpectedDescriptor {
                want_type: want.data_type,
                got_type: self.data_type,
                got_len: self.len,
            })
        }
    }
}

/// The descriptors a device sends, per request.
pub const INFO_DESCRIPTOR: Descriptor = Descriptor::new(20, SendMode::Single, data_type::INFO);
pub const HEALTH_DESCRIPTOR: Descriptor = Descriptor::new(3, SendMode::Single, data_type::HEALTH);
pub const SAMPLERATE_DESCRIPTOR: Descriptor = Descriptor::new(4, SendMode::Single, data_type::SAMPLERATE);
pub const SCAN_DESCRIPTOR: Descriptor = Descriptor::new(5, SendMode::Multiple, data_type::SCAN);
pub const EXPRESS_DESCRIPTOR: Descriptor = Descriptor::new(84, SendMode::Multiple, data_type::EXPRESS_LEGACY);
pub const ACC_BOARD_DESCRIPTOR: Descriptor = Descriptor::new(4, SendMode::Single, data_type::ACC_BOARD_FLAG);

fn exact<'a, const N: usize>(what: &'static str, b: &'a [u8]) -> Result<&'a [u8; N], ProtocolError> {
    b.try_into().map_err(|_| ProtocolError::Length { what, want: N, got: b.len() })
}

/// GET_INFO payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Info {
    pub model: u8,
    pub firmware_minor: u8,
    pub firmware_major: u8,
    pub hardware: u8,
    pub serial: [u8; 16],
}

impl Info {
    pub fn encode(&self) -> [u8; 20] {
        let mut b = [0u8; 20];
        b[0] = self.model;
        b[1] = self.firmware_minor;
        b[2] = self.firmware_major;
        b[3] = self.hardware;
        b[4..].copy_from_slice(&self.serial);
        b
    }

    pub fn decode(b: &[u8]) -> Result<Self, ProtocolError> {
        let b = exact::<20>("GET_INFO payload", b)?;
        let mut serial = [0u8; 16];
        serial.copy_from_slice(&b[4..]);
        Ok(Self { model: b[0], firmware_minor: b[1], firmware_major: b[2], hardware: b[3], serial })
    }

    /// A2/A3 and later (model series ≥ 2) have the PWM motor accessory board.
    pub fn series(&self) -> u8 {
        self.model >> 4
    }

    pub fn serial_hex(&self) -> String {
        self.serial.iter().map(|b| format!("{b:02X}")).collect()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HealthStatus {
    Good,
    Warning,
    Error,
}

/// GET_HEALTH payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Health {
    pub status: HealthStatus,
    pub error_code: u16,
}

impl Health {
    pub fn encode(&self) -> [u8; 3] {
        let s = match self.status {
            HealthStatus::Good => 0,
            HealthStatus::Warning => 1,
            HealthStatus::Error => 2,
        };
        let e = self.error_code.to_le_bytes();
        [s, e[0], e[1]]
    }

    pub fn decode(b: &[u8]) -> Result<Self, ProtocolError> {
        let b = exact::<3>("GET_HEALTH payload", b)?;
        let status = match b[0] {
            0 => HealthStatus::Good,
            1 => HealthStatus::Warning,
            2 => HealthStatus::Error,
            s => return Err(ProtocolError::BadHealthStatus(s)),
        };
        Ok(Self { status, error_code: u16::from_le_bytes([b[1], b[2]]) })
    }
}

/// GET_SAMPLERATE payload: time per sample in µs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleRate {
    pub standard_us: u16,
    pub express_us: u16,
}

impl SampleRate {
    pub fn encode(&self) -> [u8; 4] {
        let a = self.standard_us.to_le_bytes();
        let b = self.express_us.to_le_bytes();
        [a[0], a[1], b[0], b[1]]
    }

    pub fn decode(b: &[u8]) -> Result<Self, ProtocolError> {
        let b = exact::<4>("GET_SAMPLERATE payload", b)?;
        Ok(Self { standard_us: u16::from_le_bytes([b[0], b[1]]), express_us: u16::from_le_bytes([b[2], b[3]]) })
    }
}

// ---------------------------------------------------------------------------------------
// Scan samples
// ---------------------------------------------------------------------------------------

/// One measurement, in the device's units.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Node {
    /// First sample of a new revolution.
    pub start: bool,
    /// 0..=63 (standard scan); 0 with distance 0 means no return.
    pub quality: u8,
    /// Degrees × 64, clockwise, 0..23040.
    pub angle_q6: u16,
    /// Millimetres × 4; 0 = invalid.
    pub distance_q2: u16,
}

impl Node {
    pub fn angle_deg(&self) -> f64 {
        self.angle_q6 as f64 / 64.0
    }

    pub fn distance_m(&self) -> f64 {
        self.distance_q2 as f64 / 4000.0
    }

    pub fn encode(&self) -> [u8; 5] {
        let s = self.start as u8;
        let b0 = (self.quality.min(63) << 2) | ((1 - s) << 1) | s;
        let a = self.angle_q6 & 0x7FFF;
        let d = self.distance_q2.to_le_bytes();
        [b0, (((a & 0x7F) << 1) as u8) | 1, (a >> 7) as u8, d[0], d[1]]
    }

    pub fn decode(b: &[u8; 5]) -> Result<Self, ProtocolError> {
        let s = b[0] & 1;
        let not_s = (b[0] >> 1) & 1;
        if s == not_s || b[1] & 1 != 1 {
            return Err(ProtocolError::BadNode(*b));
        }
        Ok(Self {
            start: s == 1,
            quality: b[0] >> 2,
            angle_q6: ((b[2] as u16) << 7) | (b[1] as u16 >> 1),
            distance_q2: u16::from_le_bytes([b[3], b[4]]),
        })
    }
}

/// Host side: decodes the endless stream of standard scan nodes. A corrupted node costs
/// only its damaged bytes: on a failed check the decoder slides by one byte and retries. A
/// node's check bits are weak (a random window passes one time in eight), so after losing
/// sync a position is accepted only when the node after it checks out too; an angle beyond
/// 360° counts as corruption.
#[derive(Debug, Default)]
pub struct NodeStream {
    buf: Vec<u8>,
    lost_sync: bool,
    /// Bytes skipped to regain sync.
    pub skipped_bytes: u64,
}

fn plausible(b: &[u8]) -> Option<Node> {
    let chunk: &[u8; 5] = b.try_into().ok()?;
    Node::decode(chunk).ok().filter(|n| n.angle_q6 < 360 * 64)
}

/// Most bytes a [`NodeStream`] holds between pushes: a node waiting for the one after it.
pub const NODE_STREAM_MAX_HELD: usize = 9;

impl NodeStream {
    /// Bytes held for an incomplete node (≤ [`NODE_STREAM_MAX_HELD`]).
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    pub fn push(&mut self, bytes: &[u8], mut on_node: impl FnMut(Node)) {
        self.buf.extend_from_slice(bytes);
        let mut i = 0;
        while self.buf.len() - i >= 5 {
            let Some(n) = plausible(&self.buf[i..i + 5]) else {
                i += 1;
                self.skipped_bytes += 1;
                self.lost_sync = true;
                continue;
            };
            if self.lost_sync {
                if self.buf.len() - i < 10 {
                    break; // wait for the next node to confirm this position
                }
                if plausible(&self.buf[i + 5..i + 10]).is_none() {
                    i += 1;
                    self.skipped_bytes += 1;
                    continue;
                }
                self.lost_sync = false;
            }
            on_node(n);
            i += 5;
        }
        self.buf.drain(..i);
    }
}

/// Angle units per revolution in q6.
const REV_Q6: i32 = 360 * 64;

/// One legacy express-scan capsule: 32 samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Capsule {
    /// Set only in the first capsule after EXPRESS_SCAN starts.
    pub start: bool,
    pub start_angle_q6: u16,
    /// Per cabin: (distance mm, distance mm, dθ1 q3, dθ2 q3); dθ are 6-bit.
    pub cabins: [(u16, u16, u8, u8); 16],
}

impl Capsule {
    pub fn encode(&self) -> [u8; 84] {
        let mut b = [0u8; 84];
        let angle = (self.start_angle_q6 & 0x7FFF) | ((self.start as u16) << 15);
        b[2..4].copy_from_slice(&angle.to_le_bytes());
        for (k, &(d1, d2, o1, o2)) in self.cabins.iter().enumerate() {
            let base = 4 + 5 * k;
            let w1 = ((d1.min(0x3FFF)) << 2) | ((o1 as u16 >> 4) & 0x3);
            let w2 = ((d2.min(0x3FFF)) << 2) | ((o2 as u16 >> 4) & 0x3);
            b[base..base + 2].copy_from_slice(&w1.to_le_bytes());
            b[base + 2..base + 4].copy_from_slice(&w2.to_le_bytes());
            b[base + 4] = (o1 & 0xF) | ((o2 & 0xF) << 4);
        }
        let sum = checksum(&b[2..]);
        b[0] = 0xA0 | (sum & 0xF);
        b[1] = 0x50 | (sum >> 4);
        b
    }

    pub fn decode(b: &[u8; 84]) -> Result<Self, ProtocolError> {
        if b[0] >> 4 != 0xA || b[1] >> 4 != 0x5 {
            return Err(ProtocolError::BadCapsuleSync);
        }
        let got = (b[0] & 0xF) | ((b[1] & 0xF) << 4);
        let want = checksum(&b[2..]);
        if got != want {
            return Err(ProtocolError::BadCapsuleChecksum { want, got });
        }
        let angle = u16::from_le_bytes([b[2], b[3]]);
        let mut cabins = [(0, 0, 0, 0); 16];
        for (k, c) in cabins.iter_mut().enumerate() {
            let base = 4 + 5 * k;
            let w1 = u16::from_le_bytes([b[base], b[base + 1]]);
            let w2 = u16::from_le_bytes([b[base + 2], b[base + 3]]);
            let off = b[base + 4];
            *c = (w1 >> 2, w2 >> 2, (off & 0xF) | (((w1 & 0x3) as u8) << 4), (off >> 4) | (((w2 & 0x3) as u8) << 4));
        }
        Ok(Self { start: angle & 0x8000 != 0, start_angle_q6: angle & 0x7FFF, cabins })
    }
}

/// Host side: splits the EXPRESS_SCAN byte stream into capsules. A capsule that fails its
/// sync or checksum costs one byte: the stream slides to the next possible sync nibble.
#[derive(Debug, Default)]
pub struct CapsuleStream {
    buf: Vec<u8>,
    /// Bytes skipped to regain sync.
    pub skipped_bytes: u64,
}

impl CapsuleStream {
    /// Bytes held for an incomplete capsule (< [`CAPSULE_LEN`]).
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    pub fn push(&mut self, bytes: &[u8], mut on_capsule: impl FnMut(Capsule)) {
        self.buf.extend_from_slice(bytes);
        let mut i = 0;
        while self.buf.len() - i >= CAPSULE_LEN {
            let chunk: &[u8; CAPSULE_LEN] = self.buf[i..i + CAPSULE_LEN].try_into().expect("CAPSULE_LEN bytes");
            match Capsule::decode(chunk) {
                Ok(c) => {
                    on_capsule(c);
                    i += CAPSULE_LEN;
                }
                Err(_) => {
                    self.skipped_bytes += 1;
                    i += 1;
                }
            }
        }
        self.buf.drain(..i);
    }
}

/// Bytes of one express-scan capsule.
pub const CAPSULE_LEN: usize = 84;

/// Host side: turns capsules into nodes the way Slamtec's SDK does (`_capsuleToNormal`):
/// the 32 samples of a capsule are spread between its start angle and the next capsule's,
/// so output lags one capsule. A new revolution starts where the angle wraps.
#[derive(Debug, Default)]
pub struct ExpressDecoder {
    previous: Option<Capsule>,
    /// The last sample's angle (q16, within one revolution), to see the wrap.
    last_q16: Option<i32>,
}

impl ExpressDecoder {
    pub fn push(&mut self, capsule: Capsule, mut on_node: impl FnMut(Node)) {
        if capsule.start {
            // A (re)started scan: nothing to pair with.
            self.previous = Some(capsule);
            self.last_q16 = None;
            return;
        }
        let Some(prev) = self.previous.replace(capsule) else { return };
        let cur = (capsule.start_angle_q6 as i32) << 2; // q8
        let start = (prev.start_angle_q6 as i32) << 2;
        let mut diff_q8 = cur - start;
        if start > cur {
            diff_q8 += 360 << 8;
        }
        let inc_q16 = diff_q8 << 3; // diff / 32 per sample, in q16
        let mut raw_q16 = start << 8;
        for &(d1, d2, o1, o2) in &prev.cabins {
            for (d, o) in [(d1, o1), (d2, o2)] {
                let angle_q6 = ((raw_q16 - ((o as i32) << 13)) >> 10).rem_euclid(REV_Q6);
                // The first sample after the angle wraps past 0° starts a revolution.
                let within = raw_q16 % (360 << 16);
                let start_bit = self.last_q16.is_some_and(|last| within < last);
                self.last_q16 = Some(within);
                raw_q16 += inc_q16;
                let distance_q2 = d.saturating_mul(4);
                on_node(Node {
                    start: start_bit,
                    quality: if d == 0 { 0 } else { 47 },
                    angle_q6: angle_q6 as u16,
                    distance_q2,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_match_the_documented_bytes() {
        assert_eq!(encode_request(cmd::SCAN, &[]), [0xA5, 0x20]);
        assert_eq!(encode_request(cmd::GET_HEALTH, &[]), [0xA5, 0x52]);
        assert_eq!(encode_request(cmd::EXPRESS_SCAN, &[0, 0, 0, 0, 0]), [0xA5, 0x82, 0x05, 0, 0, 0, 0, 0, 0x22]);
        assert_eq!(encode_request(cmd::SET_MOTOR_PWM, &660u16.to_le_bytes()), [0xA5, 0xF0, 0x02, 0x94, 0x02, 0xC1]);
        assert_eq!(encode_request(cmd::SET_MOTOR_PWM, &[0, 0]), [0xA5, 0xF0, 0x02, 0x00, 0x00, 0x57]);
        assert_eq!(encode_request(cmd::GET_ACC_BOARD_FLAG, &[0; 4]), [0xA5, 0xFF, 0x04, 0, 0, 0, 0, 0x5E]);
    }

    #[test]
    fn descriptors_match_the_documented_bytes() {
        assert_eq!(SCAN_DESCRIPTOR.encode(), [0xA5, 0x5A, 0x05, 0x00, 0x00, 0x40, 0x81]);
        assert_eq!(EXPRESS_DESCRIPTOR.encode(), [0xA5, 0x5A, 0x54, 0x00, 0x00, 0x40, 0x82]);
        assert_eq!(INFO_DESCRIPTOR.encode(), [0xA5, 0x5A, 0x14, 0x00, 0x00, 0x00, 0x04]);
        assert_eq!(HEALTH_DESCRIPTOR.encode(), [0xA5, 0x5A, 0x03, 0x00, 0x00, 0x00, 0x06]);
        assert_eq!(SAMPLERATE_DESCRIPTOR.encode(), [0xA5, 0x5A, 0x04, 0x00, 0x00, 0x00, 0x15]);
        let d = Descriptor::decode(&[0xA5, 0x5A, 0x05, 0x00, 0x00, 0x40, 0x81]).unwrap();
        assert_eq!(d, SCAN_DESCRIPTOR);
        assert!(matches!(Descriptor::decode(&[0xA5, 0x00, 0, 0, 0, 0, 0]), Err(ProtocolError::BadDescriptorSync(_))));
        assert!(HEALTH_DESCRIPTOR.expect(&INFO_DESCRIPTOR).is_err());
    }

    #[test]
    fn request_parser_splits_a_stream_and_drops_bad_checksums() {
        let mut p = RequestParser::default();
        let mut bytes = vec![0x00, 0x13]; // noise before the sync byte
        bytes.extend(encode_request(cmd::GET_INFO, &[]));
        bytes.extend(encode_request(cmd::SET_MOTOR_PWM, &[0x94, 0x02]));
        let mut bad = encode_request(cmd::EXPRESS_SCAN, &[0; 5]);
        *bad.last_mut().unwrap() ^= 0xFF;
        bytes.extend(bad);
        bytes.extend(encode_request(cmd::STOP, &[]));
        // Fed one byte at a time, as a serial line may deliver it.
        let mut got = Vec::new();
        for b in bytes {
            got.extend(p.push(&[b]));
        }
        let cmds: Vec<u8> = got.iter().map(|r| r.command).collect();
        assert_eq!(cmds, [cmd::GET_INFO, cmd::SET_MOTOR_PWM, cmd::STOP]);
        assert_eq!(got[1].payload, [0x94, 0x02]);
        assert_eq!(p.rejected, 1);
    }

    #[test]
    fn node_round_trip_and_check_bits() {
        let n = Node { start: true, quality: 47, angle_q6: 123 * 64 + 17, distance_q2: 4 * 1234 };
        let b = n.encode();
        assert_eq!(Node::decode(&b), Ok(n));
        assert!((n.angle_deg() - (123.0 + 17.0 / 64.0)).abs() < 1e-9);
        assert!((n.distance_m() - 1.234).abs() < 1e-9);
        let mut bad = b;
        bad[0] ^= 0b10; // !S equal to S
        assert!(Node::decode(&bad).is_err());
        let mut bad = b;
        bad[1] &= !1; // C bit cleared
        assert!(Node::decode(&bad).is_err());
    }

    #[test]
    fn node_stream_resyncs_and_loses_only_damaged_nodes() {
        let nodes: Vec<Node> = (0..100)
            .map(|i| Node { start: i == 0, quality: 40, angle_q6: (i * 230) as u16, distance_q2: 4000 + i as u16 })
            .collect();
        let mut bytes: Vec<u8> = nodes.iter().flat_map(|n| n.encode()).collect();
        // Corrupt node 10 (clear its C bit) and drop a byte of node 50.
        bytes[10 * 5 + 1] &= !1;
        bytes.remove(50 * 5 + 2);
        let mut s = NodeStream::default();
        let mut got = Vec::new();
        for chunk in bytes.chunks(7) {
            s.push(chunk, |n| got.push(n));
        }
        let lost: Vec<_> = nodes.iter().filter(|n| !got.contains(n)).collect();
        assert!(lost.len() <= 3, "lost {} nodes: {lost:?}", lost.len());
        assert!(got.len() >= 97);
        assert!(s.skipped_bytes > 0);
    }

    #[test]
    fn health_info_samplerate_round_trip() {
        let h = Health { status: HealthStatus::Error, error_code: 0x8001 };
        assert_eq!(Health::decode(&h.encode()), Ok(h));
        assert_eq!(Health::decode(&[3, 0, 0]), Err(ProtocolError::BadHealthStatus(3)));
        assert!(matches!(Health::decode(&[0, 0]), Err(ProtocolError::Length { .. })));
        let i = Info { model: 0x18, firmware_minor: 29, firmware_major: 1, hardware: 7, serial: [0xAB; 16] };
        assert_eq!(Info::decode(&i.encode()), Ok(i));
        assert_eq!(i.series(), 1);
        let r = SampleRate { standard_us: 500, express_us: 250 };
        assert_eq!(SampleRate::decode(&r.encode()), Ok(r));
    }

    #[test]
    fn capsules_round_trip_and_decode_like_the_sdk() {
        let mut cabins = [(0u16, 0u16, 0u8, 0u8); 16];
        for (k, c) in cabins.iter_mut().enumerate() {
            *c = (1000 + k as u16, 2000 + k as u16, 0, 0);
        }
        let a = Capsule { start: false, start_angle_q6: 10 * 64, cabins };
        let b = Capsule { start: false, start_angle_q6: 20 * 64, cabins };
        let bytes = a.encode();
        assert_eq!(Capsule::decode(&bytes), Ok(a));
        let mut bad = bytes;
        bad[40] ^= 1;
        assert!(matches!(Capsule::decode(&bad), Err(ProtocolError::BadCapsuleChecksum { .. })));
        let mut d = ExpressDecoder::default();
        let mut nodes = Vec::new();
        d.push(a, |n| nodes.push(n));
        assert!(nodes.is_empty(), "the first capsule waits for the next start angle");
        d.push(b, |n| nodes.push(n));
        assert_eq!(nodes.len(), 32);
        // 10° spread over 32 samples from 10°.
        for (k, n) in nodes.iter().enumerate() {
            let want = 10.0 + 10.0 * k as f64 / 32.0;
            assert!((n.angle_deg() - want).abs() < 0.02, "sample {k}: {} vs {want}", n.angle_deg());
        }
        assert_eq!(nodes[0].distance_q2, 4 * 1000);
        assert_eq!(nodes[1].distance_q2, 4 * 2000);
    }

    #[test]
    fn express_marks_the_revolution_at_the_wrap() {
        let cabins = [(1500u16, 1500u16, 0u8, 0u8); 16];
        let a = Capsule { start: false, start_angle_q6: 355 * 64, cabins };
        let b = Capsule { start: false, start_angle_q6: 5 * 64, cabins };
        let mut d = ExpressDecoder::default();
        let mut nodes = Vec::new();
        d.push(a, |_| {});
        d.push(b, |n| nodes.push(n));
        assert_eq!(nodes.iter().filter(|n| n.start).count(), 1);
        let i = nodes.iter().position(|n| n.start).unwrap();
        assert!(nodes[i].angle_deg() < 1.0, "wrap at {}", nodes[i].angle_deg());
    }
}
