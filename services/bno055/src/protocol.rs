//! The BNO055's UART register protocol (Bosch datasheet, section 4.7), both directions.
//!
//! ```text
//! write  host→dev: AA 00 REG LEN DATA…     dev→host: EE STATUS        (01 = WRITE_SUCCESS)
//! read   host→dev: AA 01 REG LEN           dev→host: BB LEN DATA…     or EE STATUS
//! ```
//! Pure code; the driver and the emulator share it.

use std::fmt;

pub const START: u8 = 0xAA;
pub const READ_OK: u8 = 0xBB;
pub const STATUS: u8 = 0xEE;
pub const WRITE: u8 = 0x00;
pub const READ: u8 = 0x01;
/// Longest read or write the device accepts in one frame.
pub const MAX_LEN: usize = 128;

/// Register addresses (page 0 unless noted).
pub mod reg {
    pub const CHIP_ID: u8 = 0x00;
    pub const PAGE_ID: u8 = 0x07;
    pub const ACC_DATA: u8 = 0x08;
    pub const MAG_DATA: u8 = 0x0E;
    pub const GYR_DATA: u8 = 0x14;
    pub const EUL_DATA: u8 = 0x1A;
    pub const QUA_DATA: u8 = 0x20;
    pub const LIA_DATA: u8 = 0x28;
    pub const GRV_DATA: u8 = 0x2E;
    pub const TEMP: u8 = 0x34;
    pub const CALIB_STAT: u8 = 0x35;
    pub const ST_RESULT: u8 = 0x36;
    pub const SYS_STATUS: u8 = 0x39;
    pub const SYS_ERR: u8 = 0x3A;
    pub const UNIT_SEL: u8 = 0x3B;
    pub const OPR_MODE: u8 = 0x3D;
    pub const PWR_MODE: u8 = 0x3E;
    pub const SYS_TRIGGER: u8 = 0x3F;
    pub const AXIS_MAP_CONFIG: u8 = 0x41;
    pub const AXIS_MAP_SIGN: u8 = 0x42;
    /// Page 1.
    pub const ACC_CONFIG: u8 = 0x08;
}

pub const CHIP_ID: u8 = 0xA0;
/// OPR_MODE values.
pub const MODE_CONFIG: u8 = 0x00;
pub const MODE_NDOF: u8 = 0x0C;
/// SYS_TRIGGER: reset the system.
pub const RST_SYS: u8 = 0x20;
/// SYS_STATUS: sensor fusion algorithm running.
pub const SYS_FUSION_RUNNING: u8 = 5;
pub const SYS_ERROR: u8 = 1;
/// UNIT_SEL used by the driver: m/s², rad/s, radians, °C, Windows orientation.
pub const UNITS_SI: u8 = 0b0000_0110;
/// From ACC_DATA (0x08) to CALIB_STAT (0x35): every data register in one burst.
pub const BURST_LEN: u8 = reg::CALIB_STAT - reg::ACC_DATA + 1;

/// Status codes after `EE`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    WriteSuccess,
    ReadFail,
    WriteFail,
    InvalidAddress,
    WriteDisabled,
    WrongStartByte,
    BusOverRun,
    MaxLength,
    MinLength,
    ReceiveCharacterTimeout,
    Unknown(u8),
}

impl Status {
    pub fn from_code(c: u8) -> Self {
        match c {
            0x01 => Self::WriteSuccess,
            0x02 => Self::ReadFail,
            0x03 => Self::WriteFail,
            0x04 => Self::InvalidAddress,
            0x05 => Self::WriteDisabled,
            0x06 => Self::WrongStartByte,
            0x07 => Self::BusOverRun,
            0x08 => Self::MaxLength,
            0x09 => Self::MinLength,
            0x0A => Self::ReceiveCharacterTimeout,
            c => Self::Unknown(c),
        }
    }

    pub fn code(self) -> u8 {
        match self {
            Self::WriteSuccess => 0x01,
            Self::ReadFail => 0x02,
            Self::WriteFail => 0x03,
            Self::InvalidAddress => 0x04,
            Self::WriteDisabled => 0x05,
            Self::WrongStartByte => 0x06,
            Self::BusOverRun => 0x07,
            Self::MaxLength => 0x08,
            Self::MinLength => 0x09,
            Self::ReceiveCharacterTimeout => 0x0A,
            Self::Unknown(c) => c,
        }
    }

    /// Worth sending the same frame again (the device was busy, or the line glitched).
    pub fn retryable(self) -> bool {
        matches!(self, Self::BusOverRun | Self::ReceiveCharacterTimeout | Self::WrongStartByte | Self::ReadFail)
    }
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = match self {
            Self::WriteSuccess => "WRITE_SUCCESS",
            Self::ReadFail => "READ_FAIL",
            Self::WriteFail => "WRITE_FAIL",
            Self::InvalidAddress => "REGMAP_INVALID_ADDRESS",
            Self::WriteDisabled => "REGMAP_WRITE_DISABLED",
            Self::WrongStartByte => "WRONG_START_BYTE",
            Self::BusOverRun => "BUS_OVER_RUN_ERROR",
            Self::MaxLength => "MAX_LENGTH_ERROR",
            Self::MinLength => "MIN_LENGTH_ERROR",
            Self::ReceiveCharacterTimeout => "RECEIVE_CHARACTER_TIMEOUT",
            Self::Unknown(c) => return write!(f, "unknown status {c:#04x}"),
        };
        write!(f, "{name} ({:#04x})", self.code())
    }
}

pub fn encode_read(register: u8, len: u8) -> [u8; 4] {
    [START, READ, register, len]
}

pub fn encode_write(register: u8, data: &[u8]) -> Vec<u8> {
    let mut out = vec![START, WRITE, register, data.len() as u8];
    out.extend_from_slice(data);
    out
}

/// A complete answer from the device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Response {
    Data(Vec<u8>),
    Status(Status),
}

impl Response {
    /// The bytes the device sends: `BB LEN DATA…` or `EE STATUS` (data beyond 255 bytes,
    /// which no register read returns, is cut).
    pub fn encode(&self) -> Vec<u8> {
        match self {
            Self::Data(d) => {
                let d = &d[..d.len().min(255)];
                let mut out = vec![READ_OK, d.len() as u8];
                out.extend_from_slice(d);
                out
            }
            Self::Status(s) => vec![STATUS, s.code()],
        }
    }
}

/// [`parse_response`] decides (a response or an error) once it has this many bytes, so the
/// host's receive buffer never needs more: `BB`, a length byte, 255 data bytes.
pub const RESPONSE_MAX_LEN: usize = 2 + 255;

/// What was wrong with the device's answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ResponseError {
    /// The first byte is neither `BB` nor `EE`.
    BadStart(u8),
    /// A read answered with a different length than asked.
    Length { want: u8, got: u8 },
}

impl fmt::Display for ResponseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadStart(b) => write!(f, "response starts with {b:#04x}, not BB or EE"),
            Self::Length { want, got } => write!(f, "read of {want} bytes answered with {got}"),
        }
    }
}

impl std::error::Error for ResponseError {}

/// Host side: parses one response from the bytes received so far. `Ok(None)`: incomplete.
/// `expect_len` is the length of the read in flight (None for a write).
pub fn parse_response(buf: &[u8], expect_len: Option<u8>) -> Result<Option<(Response, usize)>, ResponseError> {
    let Some(&first) = buf.first() else { return Ok(None) };
    match first {
        STATUS => Ok(buf.get(1).map(|&c| (Response::Status(Status::from_code(c)), 2))),
        READ_OK => {
            let Some(&len) = buf.get(1) else { return Ok(None) };
            if let Some(want) = expect_len
                && want != len
            {
                return Err(ResponseError::Length { want, got: len });
            }
            let total = 2 + len as usize;
            Ok((buf.len() >= total).then(|| (Response::Data(buf[2..total].to_vec()), total)))
        }
        b => Err(ResponseError::BadStart(b)),
    }
}

/// A frame as the device sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Frame {
    Read { register: u8, len: u8 },
    Write { register: u8, data: Vec<u8> },
}

/// Device side: accumulates the host's bytes into frames. Returns a status to send back
/// when the frame is malformed.
#[derive(Debug, Default)]
pub struct FrameParser {
    buf: Vec<u8>,
}

/// Most bytes a [`FrameParser`] holds between bytes: a 128-byte write short of its last byte.
pub const FRAME_MAX_HELD: usize = 4 + MAX_LEN - 1;

impl FrameParser {
    /// Bytes held for an incomplete frame (≤ [`FRAME_MAX_HELD`]).
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    /// Drops a partial frame (the inter-byte timeout elapsed).
    pub fn abandon(&mut self) -> bool {
        let had = !self.buf.is_empty();
        self.buf.clear();
        had
    }

    pub fn has_partial(&self) -> bool {
        !self.buf.is_empty()
    }

    /// Feeds one byte; `Some` once a frame (or a framing error) is complete.
    pub fn push(&mut self, byte: u8) -> Option<Result<Frame, Status>> {
        if self.buf.is_empty() && byte != START {
            return Some(Err(Status::WrongStartByte));
        }
        self.buf.push(byte);
        let b = &self.buf;
        if b.len() < 4 {
            return None;
        }
        let (op, register, len) = (b[1], b[2], b[3]);
        let result = match op {
            READ if len == 0 => Err(Status::MinLength),
            READ if len as usize > MAX_LEN => Err(Status::MaxLength),
            READ => Ok(Frame::Read { register, len }),
            WRITE if len == 0 => Err(Status::MinLength),
            WRITE if len as usize > MAX_LEN => Err(Status::MaxLength),
            WRITE if b.len() < 4 + len as usize => return None,
            WRITE => Ok(Frame::Write { register, data: b[4..4 + len as usize].to_vec() }),
            _ => Err(Status::WrongStartByte),
        };
        self.buf.clear();
        Some(result)
    }
}

/// One burst of data registers (0x08..=0x35), in SI units (UNIT_SEL = [`UNITS_SI`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Burst {
    pub accel_mps2: [f64; 3],
    pub mag_tesla: [f64; 3],
    pub gyro_radps: [f64; 3],
    /// Heading, roll, pitch (rad).
    pub euler_rad: [f64; 3],
    /// w, x, y, z.
    pub quaternion: [f64; 4],
    pub linear_accel_mps2: [f64; 3],
    pub gravity_mps2: [f64; 3],
    pub temperature_c: f64,
    /// (system, gyroscope, accelerometer, magnetometer), each 0..=3.
    pub calibration: [u8; 4],
}

/// How far a burst's redundant outputs may disagree (see [`Burst::check_consistent`]):
/// a few LSB of each, and room for the fusion's own filtering.
pub struct ConsistencyLimits {
    /// |ACC − (LIA + GRV)| per axis (m/s²; 1 LSB = 0.01).
    pub accel_sum_mps2: f64,
    /// | |q| − 1 | (1 LSB = 1/16384).
    pub quaternion_norm: f64,
    /// Quaternion heading against Euler heading (rad; 1 LSB = 1/900).
    pub heading_rad: f64,
}

pub const LIMITS: ConsistencyLimits =
    ConsistencyLimits { accel_sum_mps2: 0.3, quaternion_norm: 0.02, heading_rad: 2.0 * std::f64::consts::PI / 180.0 };

/// |x| ≤ limit, false for NaN (a NaN never passes).
fn within(x: f64, limit: f64) -> bool {
    x.abs() <= limit
}

/// Why a burst disagrees with itself.
#[derive(Debug, Clone, PartialEq)]
pub enum Inconsistent {
    Acceleration { axis: usize, accel: f64, sum: f64 },
    QuaternionNorm(f64),
    Heading { quaternion_deg: f64, euler_deg: f64 },
}

impl fmt::Display for Inconsistent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Acceleration { axis, accel, sum } => write!(
                f,
                "inconsistent burst: acceleration {} = {accel:.2} m/s² but linear + gravity = {sum:.2}",
                ["x", "y", "z"][*axis]
            ),
            Self::QuaternionNorm(n) => write!(f, "inconsistent burst: quaternion norm {n:.4}, not 1"),
            Self::Heading { quaternion_deg, euler_deg } => write!(
                f,
                "inconsistent burst: quaternion heading {quaternion_deg:.1}° against Euler heading {euler_deg:.1}° (clockwise)"
            ),
        }
    }
}

/// LSB per unit for UNIT_SEL = [`UNITS_SI`] (datasheet table 3-17 ff.).
pub mod scale {
    pub const ACCEL_PER_MPS2: f64 = 100.0;
    pub const MAG_PER_UT: f64 = 16.0;
    pub const GYRO_PER_RADPS: f64 = 900.0;
    pub const EULER_PER_RAD: f64 = 900.0;
    pub const QUAT: f64 = 16384.0;
}

fn i16_at(b: &[u8], i: usize) -> f64 {
    i16::from_le_bytes([b[i], b[i + 1]]) as f64
}

fn triple(b: &[u8], at: usize, per: f64) -> [f64; 3] {
    [i16_at(b, at) / per, i16_at(b, at + 2) / per, i16_at(b, at + 4) / per]
}

/// LSB per SI unit for a UNIT_SEL value (bit0 acc mg, bit1 gyro rps, bit2 Euler rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Units {
    pub accel_per_mps2: f64,
    pub gyro_per_radps: f64,
    pub euler_per_rad: f64,
}

impl Units {
    pub fn from_unit_sel(unit_sel: u8) -> Self {
        let deg = 180.0 / std::f64::consts::PI;
        Self {
            accel_per_mps2: if unit_sel & 1 != 0 { 1000.0 / 9.80665 } else { scale::ACCEL_PER_MPS2 },
            gyro_per_radps: if unit_sel & 2 != 0 { scale::GYRO_PER_RADPS } else { 16.0 * deg },
            euler_per_rad: if unit_sel & 4 != 0 { scale::EULER_PER_RAD } else { 16.0 * deg },
        }
    }
}

impl Burst {
    pub fn decode(b: &[u8]) -> Result<Self, ResponseError> {
        Self::decode_units(b, Units::from_unit_sel(UNITS_SI))
    }

    pub fn encode(&self) -> Vec<u8> {
        self.encode_units(Units::from_unit_sel(UNITS_SI))
    }

    pub fn decode_units(b: &[u8], u: Units) -> Result<Self, ResponseError> {
        if b.len() != BURST_LEN as usize {
            return Err(ResponseError::Length { want: BURST_LEN, got: b.len() as u8 });
        }
        let off = |r: u8| (r - reg::ACC_DATA) as usize;
        let q = off(reg::QUA_DATA);
        let c = b[off(reg::CALIB_STAT)];
        let mag_ut = triple(b, off(reg::MAG_DATA), scale::MAG_PER_UT);
        Ok(Self {
            accel_mps2: triple(b, off(reg::ACC_DATA), u.accel_per_mps2),
            mag_tesla: mag_ut.map(|v| v * 1e-6),
            gyro_radps: triple(b, off(reg::GYR_DATA), u.gyro_per_radps),
            euler_rad: triple(b, off(reg::EUL_DATA), u.euler_per_rad),
            quaternion: [0, 2, 4, 6].map(|k| i16_at(b, q + k) / scale::QUAT),
            linear_accel_mps2: triple(b, off(reg::LIA_DATA), u.accel_per_mps2),
            gravity_mps2: triple(b, off(reg::GRV_DATA), u.accel_per_mps2),
            temperature_c: b[off(reg::TEMP)] as i8 as f64,
            calibration: [c >> 6, (c >> 4) & 3, (c >> 2) & 3, c & 3],
        })
    }

    /// |q|: 1 up to the 14-bit fixed point's rounding.
    pub fn quaternion_norm(&self) -> f64 {
        self.quaternion.iter().map(|v| v * v).sum::<f64>().sqrt()
    }

    /// Whether the burst agrees with itself. UART frames carry no checksum, but the fusion
    /// outputs are redundant: linear acceleration plus gravity is the acceleration, the
    /// quaternion has unit norm, and its heading is the Euler heading (clockwise). A bit
    /// flipped in those bytes on the wire breaks one of these; the gyroscope and
    /// magnetometer have no such twin (the EKF's gates see to their outliers).
    pub fn check_consistent(&self) -> Result<(), Inconsistent> {
        for k in 0..3 {
            let (a, sum) = (self.accel_mps2[k], self.linear_accel_mps2[k] + self.gravity_mps2[k]);
            if !within(a - sum, LIMITS.accel_sum_mps2) {
                return Err(Inconsistent::Acceleration { axis: k, accel: a, sum });
            }
        }
        let norm = self.quaternion_norm();
        if !within(norm - 1.0, LIMITS.quaternion_norm) {
            return Err(Inconsistent::QuaternionNorm(norm));
        }
        let yaw = ipc_types::yaw_of(&self.quaternion);
        let d = ipc_types::wrap(yaw + self.euler_rad[0]);
        if !within(d, LIMITS.heading_rad) {
            return Err(Inconsistent::Heading {
                quaternion_deg: yaw.to_degrees(),
                euler_deg: self.euler_rad[0].to_degrees(),
            });
        }
        Ok(())
    }

    /// The register bytes a device would hold for these values (the emulator's side).
    pub fn encode_units(&self, u: Units) -> Vec<u8> {
        let mut b = vec![0u8; BURST_LEN as usize];
        let off = |r: u8| (r - reg::ACC_DATA) as usize;
        let mut put = |at: usize, v: f64| {
            let raw = v.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16;
            b[at..at + 2].copy_from_slice(&raw.to_le_bytes());
        };
        for k in 0..3 {
            put(off(reg::ACC_DATA) + 2 * k, self.accel_mps2[k] * u.accel_per_mps2);
            put(off(reg::MAG_DATA) + 2 * k, self.mag_tesla[k] * 1e6 * scale::MAG_PER_UT);
            put(off(reg::GYR_DATA) + 2 * k, self.gyro_radps[k] * u.gyro_per_radps);
            put(off(reg::EUL_DATA) + 2 * k, self.euler_rad[k] * u.euler_per_rad);
            put(off(reg::LIA_DATA) + 2 * k, self.linear_accel_mps2[k] * u.accel_per_mps2);
            put(off(reg::GRV_DATA) + 2 * k, self.gravity_mps2[k] * u.accel_per_mps2);
        }
        for k in 0..4 {
            put(off(reg::QUA_DATA) + 2 * k, self.quaternion[k] * scale::QUAT);
        }
        b[off(reg::TEMP)] = self.temperature_c.round().clamp(-128.0, 127.0) as i8 as u8;
        let c = self.calibration.map(|v| v.min(3));
        b[off(reg::CALIB_STAT)] = (c[0] << 6) | (c[1] << 4) | (c[2] << 2) | c[3];
        b
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_match_the_datasheet() {
        assert_eq!(encode_read(reg::CHIP_ID, 1), [0xAA, 0x01, 0x00, 0x01]);
        assert_eq!(encode_write(reg::PAGE_ID, &[0]), [0xAA, 0x00, 0x07, 0x01, 0x00]);
        assert_eq!(encode_write(reg::OPR_MODE, &[MODE_NDOF]), [0xAA, 0x00, 0x3D, 0x01, 0x0C]);
        assert_eq!(BURST_LEN, 46);
    }

    #[test]
    fn responses_parse_incrementally() {
        assert_eq!(parse_response(&[0xEE], None), Ok(None));
        assert_eq!(parse_response(&[0xEE, 0x01], None), Ok(Some((Response::Status(Status::WriteSuccess), 2))));
        assert_eq!(parse_response(&[0xEE, 0x07], Some(46)), Ok(Some((Response::Status(Status::BusOverRun), 2))));
        assert_eq!(parse_response(&[0xBB, 0x01], Some(1)), Ok(None));
        assert_eq!(parse_response(&[0xBB, 0x01, 0xA0], Some(1)), Ok(Some((Response::Data(vec![0xA0]), 3))));
        assert_eq!(parse_response(&[0xBB, 0x02, 0, 0], Some(1)), Err(ResponseError::Length { want: 1, got: 2 }));
        assert_eq!(parse_response(&[0x42], None), Err(ResponseError::BadStart(0x42)));
        assert!(Status::BusOverRun.retryable() && !Status::WriteSuccess.retryable());
        assert_eq!(Status::from_code(0x0A).to_string(), "RECEIVE_CHARACTER_TIMEOUT (0x0a)");
    }

    #[test]
    fn device_side_frames_and_errors() {
        let mut p = FrameParser::default();
        let mut got = Vec::new();
        for b in encode_write(reg::OPR_MODE, &[MODE_NDOF]).into_iter().chain(encode_read(reg::CHIP_ID, 1)) {
            if let Some(f) = p.push(b) {
                got.push(f);
            }
        }
        assert_eq!(
            got,
            [
                Ok(Frame::Write { register: reg::OPR_MODE, data: vec![MODE_NDOF] }),
                Ok(Frame::Read { register: 0, len: 1 })
            ]
        );
        assert_eq!(p.push(0x55), Some(Err(Status::WrongStartByte)));
        for b in [0xAA, 0x01, 0x08] {
            assert_eq!(p.push(b), None);
        }
        assert_eq!(p.push(0), Some(Err(Status::MinLength)));
        for b in [0xAA, 0x01, 0x08] {
            p.push(b);
        }
        assert_eq!(p.push(200), Some(Err(Status::MaxLength)));
    }

    #[test]
    fn a_burst_that_agrees_with_itself_passes_and_flipped_bits_do_not() {
        let yaw: f64 = 0.7;
        let v = Burst {
            accel_mps2: [0.31, -0.12, 9.81],
            gyro_radps: [0.0, 0.0, 0.4],
            // Clockwise heading: the counter-clockwise yaw negated.
            euler_rad: [(-yaw).rem_euclid(std::f64::consts::TAU), 0.0, 0.0],
            quaternion: [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()],
            linear_accel_mps2: [0.31, -0.12, 0.0],
            gravity_mps2: [0.0, 0.0, 9.81],
            ..Burst::default()
        };
        let bytes = v.encode();
        assert_eq!(Burst::decode(&bytes).unwrap().check_consistent(), Ok(()), "rounding to the LSB");
        let off = |r: u8| (r - reg::ACC_DATA) as usize;
        // High bits of the values the EKF uses: linear acceleration x, quaternion w and z,
        // and of their twins (acceleration y, Euler heading).
        let flips = [
            (off(reg::LIA_DATA) + 1, 0x04, "acceleration x"),
            (off(reg::ACC_DATA) + 3, 0x10, "acceleration y"),
            (off(reg::QUA_DATA) + 1, 0x02, "quaternion norm"),
            (off(reg::QUA_DATA) + 7, 0x02, "quaternion"),
            (off(reg::EUL_DATA) + 1, 0x01, "Euler heading"),
        ];
        for (at, bit, what) in flips {
            let mut b = bytes.clone();
            b[at] ^= bit;
            let e = Burst::decode(&b).unwrap().check_consistent();
            assert!(e.is_err(), "{what}: byte {at} bit {bit:#x} passed");
            assert!(e.unwrap_err().to_string().starts_with("inconsistent burst"));
        }
        // Every single-bit flip in those registers that moves a value beyond the limits.
        let mut caught = 0;
        let checked = [reg::ACC_DATA, reg::EUL_DATA, reg::QUA_DATA, reg::LIA_DATA, reg::GRV_DATA];
        let mut total = 0;
        for r in checked {
            let len = if r == reg::QUA_DATA { 8 } else { 6 };
            for at in off(r)..off(r) + len {
                for bit in 0..8 {
                    let mut b = bytes.clone();
                    b[at] ^= 1 << bit;
                    total += 1;
                    caught += usize::from(Burst::decode(&b).unwrap().check_consistent().is_err());
                }
            }
        }
        println!("{caught} of {total} single-bit flips in the checked registers caught");
        // The low bits (a few LSB) stay within the limits, as they must for rounding.
        assert!(caught * 2 >= total, "{caught} of {total} flips caught");
    }

    #[test]
    fn burst_round_trip_within_one_lsb() {
        let v = Burst {
            accel_mps2: [0.12, -0.5, 9.81],
            mag_tesla: [20e-6, -3e-6, -41e-6],
            gyro_radps: [0.0, 0.01, -0.4],
            euler_rad: [1.2, 0.0, 0.01],
            quaternion: [0.825, 0.0, 0.0, 0.565],
            linear_accel_mps2: [0.12, -0.5, 0.0],
            gravity_mps2: [0.0, 0.0, 9.81],
            temperature_c: 26.0,
            calibration: [3, 3, 2, 1],
        };
        let d = Burst::decode(&v.encode()).unwrap();
        for k in 0..3 {
            assert!((d.accel_mps2[k] - v.accel_mps2[k]).abs() <= 0.01);
            assert!((d.mag_tesla[k] - v.mag_tesla[k]).abs() <= 1e-6 / 16.0);
            assert!((d.gyro_radps[k] - v.gyro_radps[k]).abs() <= 1.0 / 900.0);
        }
        assert!((d.quaternion[3] - 0.565).abs() < 1e-4);
        assert_eq!(d.calibration, [3, 3, 2, 1]);
        assert_eq!(d.temperature_c, 26.0);
        assert!(Burst::decode(&[0; 10]).is_err());
        // The reset default (0x80: dps, degrees) scales differently, and both ends agree.
        let u = Units::from_unit_sel(0x80);
        let d = Burst::decode_units(&v.encode_units(u), u).unwrap();
        assert!((d.gyro_radps[2] + 0.4).abs() < 0.002 && (d.euler_rad[0] - 1.2).abs() < 0.002);
    }
}
