//! The Acconeer A121 exploration-server protocol (what `acconeer-exptool` speaks over a
//! UART or TCP port 6110), both directions: the driver encodes commands and decodes
//! responses, the emulator the reverse. Pure code: bytes in, values out, errors as values.
//!
//! - Framing: one compact JSON object per line, terminated by `\n`. From the server only, a
//!   header with `"payload_size": N` is followed by exactly N binary bytes.
//! - Every server header has a `"status"`: `ok`, `start`, `stop`, `error` or `log`.
//! - A frame is `frame_data_length` complex samples, each int16 LE real then int16 LE imag,
//!   row-major `sweeps_per_frame × sweep_data_length`.
//! - Range grid: point `p` lies at `p × 2.5 mm` from the sensor.
//!
//! Garbage is bounded: a line longer than [`MAX_LINE`] or a payload above [`MAX_PAYLOAD`] is
//! an error, never an unbounded buffer, and the readers resynchronise at the next `\n`.

use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::fmt;

/// Distance between range points with `step_length = 1` (m).
pub const BASE_STEP_M: f64 = 0.0025;
/// Complex samples the sensor buffers per frame: `Σ num_points × sweeps_per_frame` limit.
pub const BUFFER_SAMPLES: usize = 4095;
/// One complex sample on the wire: int16 real, int16 imaginary.
pub const BYTES_PER_SAMPLE: usize = 4;
/// Longest header line accepted; real headers are a few hundred bytes.
pub const MAX_LINE: usize = 64 * 1024;
/// Largest payload accepted: four sensors' full buffers.
pub const MAX_PAYLOAD: usize = 4 * BUFFER_SAMPLES * BYTES_PER_SAMPLE;
/// Subsweeps per sensor configuration.
pub const MAX_SUBSWEEPS: usize = 4;
/// Radio carrier (Hz) and its wavelength (m).
pub const CARRIER_HZ: f64 = 60.5e9;
pub const SPEED_OF_LIGHT_MPS: f64 = 299_792_458.0;
pub const WAVELENGTH_M: f64 = SPEED_OF_LIGHT_MPS / CARRIER_HZ;

/// What was wrong with bytes from the wire.
#[derive(Debug, Clone, PartialEq)]
pub enum ProtocolError {
    /// A line without `\n` within [`MAX_LINE`] bytes; dropped up to the next `\n`.
    LineTooLong {
        limit: usize,
    },
    /// A line that is not JSON (`line` is its start, for the log).
    Json {
        line: String,
        reason: String,
    },
    /// JSON, but not an object.
    NotAnObject {
        line: String,
    },
    /// A server header without a string `"status"`.
    MissingStatus {
        line: String,
    },
    /// A `payload_size` that is not a non-negative integer.
    BadPayloadSize {
        value: String,
    },
    /// A `payload_size` above [`MAX_PAYLOAD`].
    PayloadTooLarge {
        size: u64,
        limit: usize,
    },
    /// A field missing or of the wrong type.
    Field {
        what: &'static str,
        reason: String,
    },
    UnknownStatus(String),
    UnknownCommand(String),
    /// IQ data whose length is not a multiple of [`BYTES_PER_SAMPLE`].
    FrameLength {
        got: usize,
    },
    /// `rss_version` not of the form `a121-vA.B.C`.
    Version(String),
}

impl fmt::Display for ProtocolError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::LineTooLong { limit } => write!(f, "no line end within {limit} bytes; skipped to the next one"),
            Self::Json { line, reason } => write!(f, "line {line:?} is not JSON: {reason}"),
            Self::NotAnObject { line } => write!(f, "line {line:?} is not a JSON object"),
            Self::MissingStatus { line } => write!(f, "server header {line:?} has no \"status\""),
            Self::BadPayloadSize { value } => write!(f, "payload_size {value} is not a byte count"),
            Self::PayloadTooLarge { size, limit } => {
                write!(f, "payload_size {size} exceeds the limit of {limit} bytes")
            }
            Self::Field { what, reason } => write!(f, "{what}: {reason}"),
            Self::UnknownStatus(s) => write!(f, "unknown status {s:?}"),
            Self::UnknownCommand(c) => write!(f, "unknown command {c:?}"),
            Self::FrameLength { got } => {
                write!(f, "IQ data of {got} bytes is not a whole number of {BYTES_PER_SAMPLE}-byte samples")
            }
            Self::Version(v) => write!(f, "rss_version {v:?} is not of the form a121-vA.B.C"),
        }
    }
}

impl std::error::Error for ProtocolError {}

/// The start of a line, printable, for error messages.
fn preview(line: &[u8]) -> String {
    let s = String::from_utf8_lossy(&line[..line.len().min(60)]).into_owned();
    if line.len() > 60 { s + "…" } else { s }
}

/// A typed view of a JSON value, naming the field when it does not fit.
fn typed<T: for<'de> Deserialize<'de>>(what: &'static str, v: Value) -> Result<T, ProtocolError> {
    serde_json::from_value(v).map_err(|e| ProtocolError::Field { what, reason: e.to_string() })
}

/// A header as one compact JSON line.
fn json_line<T: Serialize>(v: &T) -> Vec<u8> {
    // Plain derived structs with string keys: serde_json cannot fail on them.
    let mut out = serde_json::to_vec(v).expect("serialising a plain struct");
    out.push(b'\n');
    out
}

// ---------------------------------------------------------------------------------------
// Configuration and its metadata
// ---------------------------------------------------------------------------------------

/// Pulse repetition frequency; it bounds the unambiguous range.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Prf {
    #[serde(rename = "19_5_MHz")]
    Mhz19_5,
    #[serde(rename = "15_6_MHz")]
    Mhz15_6,
    #[serde(rename = "13_0_MHz")]
    Mhz13_0,
    #[serde(rename = "8_7_MHz")]
    Mhz8_7,
    #[serde(rename = "6_5_MHz")]
    Mhz6_5,
    #[serde(rename = "5_2_MHz")]
    Mhz5_2,
}

impl Prf {
    pub fn hz(self) -> f64 {
        match self {
            Self::Mhz19_5 => 19.5e6,
            Self::Mhz15_6 => 15.6e6,
            Self::Mhz13_0 => 13.0e6,
            Self::Mhz8_7 => 8.7e6,
            Self::Mhz6_5 => 6.5e6,
            Self::Mhz5_2 => 5.2e6,
        }
    }

    /// `c / (2·PRF)`: beyond it, echoes fold back into the range.
    pub fn max_range_m(self) -> f64 {
        SPEED_OF_LIGHT_MPS / (2.0 * self.hz())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IdleState {
    DeepSleep,
    Sleep,
    Ready,
}

/// One subsweep: a contiguous stretch of the range grid measured with one profile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Subsweep {
    /// First point, in 2.5 mm steps from the sensor.
    pub start_point: i32,
    pub num_points: u32,
    /// Points between samples: a divisor or a multiple of 24.
    pub step_length: u32,
    /// Pulse length 1..=5 (longer: more energy, coarser range resolution).
    pub profile: u8,
    /// Hardware averages per sample.
    pub hwaas: u32,
    pub receiver_gain: u32,
    pub enable_tx: bool,
    pub enable_loopback: bool,
    pub phase_enhancement: bool,
    pub prf: Prf,
    /// Only sent to servers from rss a121-v1.9.1.dev84 on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iq_imbalance_compensation: Option<bool>,
}

impl Default for Subsweep {
    /// exptool's defaults.
    fn default() -> Self {
        Self {
            start_point: 80,
            num_points: 160,
            step_length: 1,
            profile: 3,
            hwaas: 8,
            receiver_gain: 16,
            enable_tx: true,
            enable_loopback: false,
            phase_enhancement: false,
            prf: Prf::Mhz15_6,
            iq_imbalance_compensation: None,
        }
    }
}

impl Subsweep {
    /// Distance of point index `i` of this subsweep (fractional indices allowed), in m.
    pub fn distance_m(&self, i: f64) -> f64 {
        (self.start_point as f64 + i * self.step_length as f64) * BASE_STEP_M
    }

    /// The last point. Saturates: `(num_points - 1) × step_length` of two u32 values from
    /// the wire can exceed i64 (such a subsweep fails the range check either way).
    pub fn end_point(&self) -> i64 {
        let span = (self.num_points.max(1) as i64 - 1).saturating_mul(self.step_length as i64);
        (self.start_point as i64).saturating_add(span)
    }
}

/// A sensor configuration as `setup` carries it. Unknown keys are ignored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SensorConfig {
    /// 0: as fast as possible.
    pub sweep_rate: f64,
    /// 0: as fast as possible (or as requested by the host).
    pub frame_rate: f64,
    pub continuous_sweep_mode: bool,
    pub double_buffering: bool,
    pub inter_frame_idle_state: IdleState,
    pub inter_sweep_idle_state: IdleState,
    pub sweeps_per_frame: u32,
    pub subsweeps: Vec<Subsweep>,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            sweep_rate: 0.0,
            frame_rate: 0.0,
            continuous_sweep_mode: false,
            double_buffering: false,
            inter_frame_idle_state: IdleState::DeepSleep,
            inter_sweep_idle_state: IdleState::Ready,
            sweeps_per_frame: 1,
            subsweeps: vec![Subsweep::default()],
        }
    }
}

/// A sensor configuration the sensor cannot run, naming the field.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InvalidSensorConfig {
    pub key: String,
    pub reason: String,
}

impl fmt::Display for InvalidSensorConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.key, self.reason)
    }
}

impl std::error::Error for InvalidSensorConfig {}

fn invalid(key: impl Into<String>, reason: impl Into<String>) -> InvalidSensorConfig {
    InvalidSensorConfig { key: key.into(), reason: reason.into() }
}

/// A divisor or a multiple of 24, the A121's step lengths.
pub fn valid_step_length(s: u32) -> bool {
    s > 0 && (24 % s == 0 || s.is_multiple_of(24))
}

impl SensorConfig {
    /// `Σ num_points`: complex samples per sweep.
    /// Saturates: several subsweeps of 2³¹ points (a negative `start_point` keeps each in
    /// range) would overflow u32; the buffer check rejects such a configuration.
    pub fn sweep_data_length(&self) -> u32 {
        self.subsweeps.iter().fold(0u32, |sum, s| sum.saturating_add(s.num_points))
    }

    pub fn frame_data_length(&self) -> u64 {
        self.sweep_data_length() as u64 * self.sweeps_per_frame as u64
    }

    /// The checks the sensor applies before it accepts a configuration.
    pub fn validate(&self) -> Result<(), InvalidSensorConfig> {
        if self.sweeps_per_frame == 0 {
            return Err(invalid("sweeps_per_frame", "must be ≥ 1"));
        }
        if self.subsweeps.is_empty() || self.subsweeps.len() > MAX_SUBSWEEPS {
            return Err(invalid("subsweeps", format!("must have 1..={MAX_SUBSWEEPS} entries")));
        }
        for (k, name) in [(self.frame_rate, "frame_rate"), (self.sweep_rate, "sweep_rate")] {
            if !k.is_finite() || k < 0.0 {
                return Err(invalid(name, format!("must be ≥ 0 Hz, got {k}")));
            }
        }
        for (i, s) in self.subsweeps.iter().enumerate() {
            validate_subsweep(s).map_err(|e| invalid(format!("subsweeps[{i}].{}", e.key), e.reason))?;
        }
        if self.frame_data_length() > BUFFER_SAMPLES as u64 {
            return Err(invalid(
                "sweeps_per_frame",
                format!(
                    "{} points × {} sweeps = {} samples exceeds the buffer of {BUFFER_SAMPLES}",
                    self.sweep_data_length(),
                    self.sweeps_per_frame,
                    self.frame_data_length()
                ),
            ));
        }
        Ok(())
    }
}

fn validate_subsweep(s: &Subsweep) -> Result<(), InvalidSensorConfig> {
    if s.num_points == 0 {
        return Err(invalid("num_points", "must be ≥ 1"));
    }
    if !valid_step_length(s.step_length) {
        return Err(invalid("step_length", format!("{} is neither a divisor nor a multiple of 24", s.step_length)));
    }
    if !(1..=5).contains(&s.profile) {
        return Err(invalid("profile", format!("{} is not 1..=5", s.profile)));
    }
    if !(1..=511).contains(&s.hwaas) {
        return Err(invalid("hwaas", format!("{} is not 1..=511", s.hwaas)));
    }
    if s.receiver_gain > 23 {
        return Err(invalid("receiver_gain", format!("{} is not 0..=23", s.receiver_gain)));
    }
    let end_m = s.end_point() as f64 * BASE_STEP_M;
    if end_m >= s.prf.max_range_m() {
        return Err(invalid(
            "prf",
            format!("the last point at {end_m:.3} m lies beyond the unambiguous range {:.2} m", s.prf.max_range_m()),
        ));
    }
    Ok(())
}

/// What the server says about a configuration it accepted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metadata {
    pub frame_data_length: u32,
    pub sweep_data_length: u32,
    pub subsweep_data_offset: Vec<u32>,
    pub subsweep_data_length: Vec<u32>,
    pub calibration_temperature: i32,
    pub base_step_length_m: f64,
    pub max_sweep_rate: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub high_speed_mode: Option<bool>,
}

impl Metadata {
    /// The data layout a configuration implies; the device adds its temperature and timing.
    pub fn for_config(cfg: &SensorConfig, calibration_temperature: i32, max_sweep_rate: f64) -> Self {
        let lengths: Vec<u32> = cfg.subsweeps.iter().map(|s| s.num_points).collect();
        let offsets = lengths
            .iter()
            .scan(0u32, |acc, &n| {
                let at = *acc;
                *acc = acc.saturating_add(n);
                Some(at)
            })
            .collect();
        Self {
            frame_data_length: u32::try_from(cfg.frame_data_length()).unwrap_or(u32::MAX),
            sweep_data_length: cfg.sweep_data_length(),
            subsweep_data_offset: offsets,
            subsweep_data_length: lengths,
            calibration_temperature,
            base_step_length_m: BASE_STEP_M,
            max_sweep_rate,
            high_speed_mode: None,
        }
    }

    /// Does this metadata describe the frames `cfg` asked for?
    pub fn check(&self, cfg: &SensorConfig) -> Result<(), String> {
        let want = Self::for_config(cfg, self.calibration_temperature, self.max_sweep_rate);
        let mismatch = |what: &str, got: &dyn fmt::Debug, want: &dyn fmt::Debug| {
            Err(format!("metadata {what} is {got:?}, the configuration implies {want:?}"))
        };
        if self.frame_data_length != want.frame_data_length {
            return mismatch("frame_data_length", &self.frame_data_length, &want.frame_data_length);
        }
        if self.sweep_data_length != want.sweep_data_length {
            return mismatch("sweep_data_length", &self.sweep_data_length, &want.sweep_data_length);
        }
        if self.subsweep_data_offset != want.subsweep_data_offset {
            return mismatch("subsweep_data_offset", &self.subsweep_data_offset, &want.subsweep_data_offset);
        }
        if self.subsweep_data_length != want.subsweep_data_length {
            return mismatch("subsweep_data_length", &self.subsweep_data_length, &want.subsweep_data_length);
        }
        if (self.base_step_length_m - BASE_STEP_M).abs() > 1e-9 {
            return mismatch("base_step_length_m", &self.base_step_length_m, &BASE_STEP_M);
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// Server -> client
// ---------------------------------------------------------------------------------------

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SystemInfo {
    pub rss_version: String,
    pub sensor: String,
    pub sensor_count: u32,
    pub ticks_per_second: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hw: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_baudrate: Option<u32>,
}

/// `a121-vA.B.C`, optionally with a suffix such as `.dev84`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct RssVersion {
    pub major: u32,
    pub minor: u32,
    pub patch: u32,
}

impl RssVersion {
    pub fn parse(s: &str) -> Result<Self, ProtocolError> {
        let bad = || ProtocolError::Version(s.to_owned());
        let rest = s.strip_prefix("a121-v").ok_or_else(bad)?;
        let mut parts = rest.splitn(3, '.');
        let number = |p: Option<&str>| p.and_then(|p| p.parse::<u32>().ok()).ok_or_else(bad);
        let major = number(parts.next())?;
        let minor = number(parts.next())?;
        // The patch may carry a suffix: "0", "1.dev84", "2-rc1".
        let patch_text = parts.next().ok_or_else(bad)?;
        let digits = patch_text.find(|c: char| !c.is_ascii_digit()).unwrap_or(patch_text.len());
        let suffix_ok = patch_text[digits..].is_empty() || patch_text[digits..].starts_with(['.', '-', '+']);
        if !suffix_ok {
            return Err(bad());
        }
        let patch = number(Some(&patch_text[..digits]))?;
        Ok(Self { major, minor, patch })
    }
}

impl fmt::Display for RssVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "a121-v{}.{}.{}", self.major, self.minor, self.patch)
    }
}

/// One entry of `sensor_info`; list index + 1 is the sensor id.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorInfo {
    pub connected: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub serial: Option<String>,
}

/// Per-frame status of one sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ResultInfo {
    /// Sensor clock at the frame; divide by `ticks_per_second`. Wraps at 2³².
    pub tick: u32,
    pub data_saturated: bool,
    pub frame_delayed: bool,
    pub calibration_needed: bool,
    /// °C
    pub temperature: i32,
}

/// A `{"status":"log"}` message; it may arrive at any time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogMessage {
    pub level: String,
    #[serde(default)]
    pub timestamp: i64,
    #[serde(default)]
    pub module: String,
    #[serde(default)]
    pub log: String,
}

/// A server message, typed.
#[derive(Debug, Clone, PartialEq)]
pub enum Response {
    SystemInfo(SystemInfo),
    SensorInfo(Vec<SensorInfo>),
    /// The answer to `setup`: per group, per sensor.
    Metadata {
        tick_period: u32,
        metadata: Vec<Vec<Metadata>>,
    },
    /// A frame: per group, per sensor, and the IQ bytes of all of them.
    Result {
        info: Vec<Vec<ResultInfo>>,
        payload: Vec<u8>,
    },
    /// Any other `ok`, e.g. `{"status":"ok","message":"set baudrate"}`.
    Ok {
        message: Option<String>,
    },
    /// `start_streaming` acknowledged.
    Start,
    /// `stop_streaming` acknowledged.
    Stop,
    Error(String),
    Log(LogMessage),
}

impl Response {
    /// The bytes the server sends: header line, then the payload of a result.
    pub fn encode(&self) -> Vec<u8> {
        #[derive(Serialize)]
        struct Status<'a> {
            status: &'a str,
        }
        #[derive(Serialize)]
        struct WithSystemInfo<'a> {
            status: &'a str,
            system_info: &'a SystemInfo,
        }
        #[derive(Serialize)]
        struct WithSensorInfo<'a> {
            status: &'a str,
            sensor_info: &'a [SensorInfo],
        }
        #[derive(Serialize)]
        struct WithMetadata<'a> {
            status: &'a str,
            tick_period: u32,
            metadata: &'a [Vec<Metadata>],
        }
        #[derive(Serialize)]
        struct WithResult<'a> {
            status: &'a str,
            result_info: &'a [Vec<ResultInfo>],
            payload_size: usize,
        }
        #[derive(Serialize)]
        struct WithMessage<'a> {
            status: &'a str,
            message: &'a str,
        }
        #[derive(Serialize)]
        struct Log<'a> {
            status: &'a str,
            #[serde(flatten)]
            log: &'a LogMessage,
        }
        match self {
            Self::SystemInfo(i) => json_line(&WithSystemInfo { status: "ok", system_info: i }),
            Self::SensorInfo(s) => json_line(&WithSensorInfo { status: "ok", sensor_info: s }),
            Self::Metadata { tick_period, metadata } => {
                json_line(&WithMetadata { status: "ok", tick_period: *tick_period, metadata })
            }
            Self::Result { info, payload } => {
                let mut out = json_line(&WithResult { status: "ok", result_info: info, payload_size: payload.len() });
                out.extend_from_slice(payload);
                out
            }
            Self::Ok { message: Some(m) } => json_line(&WithMessage { status: "ok", message: m }),
            Self::Ok { message: None } => json_line(&Status { status: "ok" }),
            Self::Start => json_line(&Status { status: "start" }),
            Self::Stop => json_line(&Status { status: "stop" }),
            Self::Error(m) => json_line(&WithMessage { status: "error", message: m }),
            Self::Log(l) => json_line(&Log { status: "log", log: l }),
        }
    }

    /// Types a message the [`MessageReader`] split off.
    pub fn decode(msg: Message) -> Result<Self, ProtocolError> {
        let Message { mut header, payload } = msg;
        let status = header.get("status").and_then(Value::as_str).unwrap_or_default().to_owned();
        let mut take = |key: &str| header.get_mut(key).map(Value::take);
        match status.as_str() {
            "ok" => {
                if let Some(v) = take("result_info") {
                    Ok(Self::Result { info: typed("result_info", v)?, payload })
                } else if let Some(v) = take("system_info") {
                    Ok(Self::SystemInfo(typed("system_info", v)?))
                } else if let Some(v) = take("sensor_info") {
                    Ok(Self::SensorInfo(typed("sensor_info", v)?))
                } else if let Some(v) = take("metadata") {
                    let tick_period = take("tick_period").map(|t| typed("tick_period", t)).transpose()?;
                    Ok(Self::Metadata { tick_period: tick_period.unwrap_or(0), metadata: typed("metadata", v)? })
                } else {
                    let message = take("message").map(|m| typed("message", m)).transpose()?;
                    Ok(Self::Ok { message })
                }
            }
            "start" => Ok(Self::Start),
            "stop" => Ok(Self::Stop),
            "error" => {
                let message = take("message").and_then(|m| m.as_str().map(str::to_owned));
                Ok(Self::Error(message.unwrap_or_else(|| "<no message>".into())))
            }
            "log" => Ok(Self::Log(typed("log message", header)?)),
            other => Err(ProtocolError::UnknownStatus(other.to_owned())),
        }
    }
}

/// A server header and the payload that followed it.
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    pub header: Value,
    pub payload: Vec<u8>,
}

/// Splits a byte stream into lines, with raw byte runs in between when asked. Holds at most
/// one incomplete line (≤ [`MAX_LINE`]) or payload plus the last chunk.
#[derive(Debug, Default)]
struct Lines {
    buf: Vec<u8>,
    pos: usize,
    /// Bytes before this offset hold no `\n` (so a long line is not rescanned per chunk).
    scanned: usize,
    /// Inside an over-long line: drop until its `\n`.
    discarding: bool,
    skipped: u64,
}

impl Lines {
    fn extend(&mut self, bytes: &[u8]) {
        if self.pos > 0 {
            self.buf.drain(..self.pos);
            self.scanned = self.scanned.saturating_sub(self.pos);
            self.pos = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    fn next_line(&mut self) -> Option<Result<Vec<u8>, ProtocolError>> {
        loop {
            let from = self.scanned.max(self.pos);
            let Some(off) = self.buf[from..].iter().position(|&b| b == b'\n') else {
                self.scanned = self.buf.len();
                let held = self.buf.len() - self.pos;
                if self.discarding || held > MAX_LINE {
                    self.skipped += held as u64;
                    self.pos = self.buf.len();
                    if !self.discarding {
                        self.discarding = true;
                        return Some(Err(ProtocolError::LineTooLong { limit: MAX_LINE }));
                    }
                }
                return None;
            };
            let end = from + off;
            let line = self.buf[self.pos..end].to_vec();
            self.pos = end + 1;
            self.scanned = self.pos;
            if self.discarding {
                // The tail of a line already reported as too long.
                self.discarding = false;
                self.skipped += line.len() as u64 + 1;
                continue;
            }
            if line.len() > MAX_LINE {
                self.skipped += line.len() as u64 + 1;
                return Some(Err(ProtocolError::LineTooLong { limit: MAX_LINE }));
            }
            if line.iter().all(u8::is_ascii_whitespace) {
                self.skipped += line.len() as u64 + 1;
                continue;
            }
            return Some(Ok(line));
        }
    }

    fn take(&mut self, n: usize) -> Option<Vec<u8>> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len())?;
        let bytes = self.buf[self.pos..end].to_vec();
        self.pos = end;
        self.scanned = self.scanned.max(end);
        Some(bytes)
    }
}

/// A JSON object, or why not.
fn parse_object(line: &[u8]) -> Result<Value, ProtocolError> {
    let v: Value =
        serde_json::from_slice(line).map_err(|e| ProtocolError::Json { line: preview(line), reason: e.to_string() })?;
    if v.is_object() { Ok(v) } else { Err(ProtocolError::NotAnObject { line: preview(line) }) }
}

/// A server header and its payload size.
fn parse_header(line: &[u8]) -> Result<(Value, usize), ProtocolError> {
    let v = parse_object(line)?;
    if !v.get("status").is_some_and(Value::is_string) {
        return Err(ProtocolError::MissingStatus { line: preview(line) });
    }
    let size = match v.get("payload_size") {
        None => 0,
        Some(s) => {
            let n = s.as_u64().ok_or_else(|| ProtocolError::BadPayloadSize { value: s.to_string() })?;
            if n > MAX_PAYLOAD as u64 {
                return Err(ProtocolError::PayloadTooLarge { size: n, limit: MAX_PAYLOAD });
            }
            n as usize
        }
    };
    Ok((v, size))
}

/// How every exploration-server header begins (resynchronisation looks for it).
const HEADER_START: &[u8] = b"{\"status\"";

/// Host side: splits the server's byte stream, fed in arbitrary chunks, into messages. A bad
/// header costs only its own line: the reader resynchronises at the next `\n`.
#[derive(Debug, Default)]
pub struct MessageReader {
    lines: Lines,
    /// A header waiting for its payload.
    pending: Option<(Value, usize)>,
}

impl MessageReader {
    /// Everything `bytes` completes, in order.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Result<Message, ProtocolError>> {
        self.lines.extend(bytes);
        let mut out = Vec::new();
        loop {
            if let Some((_, size)) = &self.pending {
                let Some(payload) = self.lines.take(*size) else { break };
                let (header, _) = self.pending.take().expect("pending checked above");
                out.push(Ok(Message { header, payload }));
                continue;
            }
            let header = match self.lines.next_line() {
                None => break,
                Some(Ok(line)) => self.header_of(&line, &mut out),
                Some(Err(e)) => {
                    out.push(Err(e));
                    None
                }
            };
            match header {
                Some((header, 0)) => out.push(Ok(Message { header, payload: Vec::new() })),
                Some((header, size)) => self.pending = Some((header, size)),
                None => {}
            }
        }
        out
    }

    /// The header on `line`. When a header was lost, its payload is read as lines, and the
    /// binary tail of that payload sticks to the front of the next header: then the garbage
    /// is reported and the header behind it recovered, or sync would never come back.
    fn header_of(&mut self, line: &[u8], out: &mut Vec<Result<Message, ProtocolError>>) -> Option<(Value, usize)> {
        let e = match parse_header(line) {
            Ok(h) => return Some(h),
            Err(e) => e,
        };
        out.push(Err(e));
        let start = line.windows(HEADER_START.len()).rposition(|w| w == HEADER_START).filter(|&i| i > 0);
        let Some(start) = start else {
            self.lines.skipped += line.len() as u64 + 1;
            return None;
        };
        self.lines.skipped += start as u64;
        let recovered = parse_header(&line[start..]);
        if recovered.is_err() {
            self.lines.skipped += (line.len() - start) as u64 + 1;
        }
        recovered.ok()
    }

    /// Bytes dropped to resynchronise (bad or over-long lines).
    pub fn skipped_bytes(&self) -> u64 {
        self.lines.skipped
    }

    /// Bytes held for an incomplete line or payload.
    pub fn buffered(&self) -> usize {
        self.lines.buf.len() - self.lines.pos
    }
}

// ---------------------------------------------------------------------------------------
// Client -> server
// ---------------------------------------------------------------------------------------

#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    GetSystemInfo,
    GetSensorInfo,
    SetUartBaudrate(u32),
    /// One group with one sensor: what a single-sensor client sends.
    Setup {
        sensor_id: u32,
        config: SensorConfig,
    },
    StartStreaming,
    StopStreaming,
}

impl Command {
    /// Compact JSON and `\n`, keys in exptool's order.
    pub fn encode(&self) -> Vec<u8> {
        #[derive(Serialize)]
        struct Cmd<'a> {
            cmd: &'a str,
        }
        #[derive(Serialize)]
        struct Baud {
            cmd: &'static str,
            baudrate: u32,
        }
        #[derive(Serialize)]
        struct Entry<'a> {
            sensor_id: u32,
            config: &'a SensorConfig,
        }
        #[derive(Serialize)]
        struct Setup<'a> {
            groups: [[Entry<'a>; 1]; 1],
            cmd: &'static str,
        }
        match self {
            Self::GetSystemInfo => json_line(&Cmd { cmd: "get_system_info" }),
            Self::GetSensorInfo => json_line(&Cmd { cmd: "get_sensor_info" }),
            Self::SetUartBaudrate(b) => json_line(&Baud { cmd: "set_uart_baudrate", baudrate: *b }),
            Self::Setup { sensor_id, config } => {
                json_line(&Setup { groups: [[Entry { sensor_id: *sensor_id, config }]], cmd: "setup" })
            }
            Self::StartStreaming => json_line(&Cmd { cmd: "start_streaming" }),
            Self::StopStreaming => json_line(&Cmd { cmd: "stop_streaming" }),
        }
    }

    /// Server side: one command line (without its `\n`).
    pub fn decode(line: &[u8]) -> Result<Self, ProtocolError> {
        let mut v = parse_object(line)?;
        let name = match v.get("cmd").and_then(Value::as_str) {
            Some(c) => c.to_owned(),
            None => return Err(ProtocolError::Field { what: "cmd", reason: "missing or not a string".into() }),
        };
        match name.as_str() {
            "get_system_info" => Ok(Self::GetSystemInfo),
            "get_sensor_info" => Ok(Self::GetSensorInfo),
            "start_streaming" => Ok(Self::StartStreaming),
            "stop_streaming" => Ok(Self::StopStreaming),
            "set_uart_baudrate" => Ok(Self::SetUartBaudrate(typed("baudrate", v["baudrate"].take())?)),
            "setup" => decode_setup(v["groups"].take()),
            _ => Err(ProtocolError::UnknownCommand(name)),
        }
    }
}

fn decode_setup(groups: Value) -> Result<Command, ProtocolError> {
    #[derive(Deserialize)]
    struct Entry {
        sensor_id: u32,
        config: SensorConfig,
    }
    let mut groups: Vec<Vec<Entry>> = typed("groups", groups)?;
    let single = groups.len() == 1 && groups[0].len() == 1;
    if !single {
        return Err(ProtocolError::Field {
            what: "groups",
            reason: "only one group with one sensor is supported".into(),
        });
    }
    let Entry { sensor_id, config } = groups.remove(0).remove(0);
    Ok(Command::Setup { sensor_id, config })
}

/// Server side: splits the client's byte stream into commands. A bad line costs only itself.
#[derive(Debug, Default)]
pub struct CommandReader {
    lines: Lines,
}

impl CommandReader {
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Result<Command, ProtocolError>> {
        self.lines.extend(bytes);
        let mut out = Vec::new();
        while let Some(line) = self.lines.next_line() {
            out.push(line.and_then(|l| Command::decode(&l)));
        }
        out
    }
}

// ---------------------------------------------------------------------------------------
// IQ frames
// ---------------------------------------------------------------------------------------

/// One complex sample: (real, imaginary).
pub type Iq = (i16, i16);

pub fn decode_iq(bytes: &[u8]) -> Result<Vec<Iq>, ProtocolError> {
    if !bytes.len().is_multiple_of(BYTES_PER_SAMPLE) {
        return Err(ProtocolError::FrameLength { got: bytes.len() });
    }
    Ok(bytes
        .chunks_exact(BYTES_PER_SAMPLE)
        .map(|c| (i16::from_le_bytes([c[0], c[1]]), i16::from_le_bytes([c[2], c[3]])))
        .collect())
}

pub fn encode_iq(samples: &[Iq]) -> Vec<u8> {
    samples.iter().flat_map(|&(re, im)| [re.to_le_bytes(), im.to_le_bytes()]).flatten().collect()
}

/// Samples as complex `f32` pairs, for processing.
pub fn iq_to_f32(samples: &[Iq]) -> Vec<[f32; 2]> {
    samples.iter().map(|&(re, im)| [re as f32, im as f32]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The setup config from the reference, as exptool sent it to a121-v1.9.0.
    const REF_CONFIG: &str = concat!(
        r#"{"sweep_rate":0.0,"frame_rate":0.0,"continuous_sweep_mode":false,"double_buffering":false,"#,
        r#""inter_frame_idle_state":"deep_sleep","inter_sweep_idle_state":"ready","sweeps_per_frame":2,"#,
        r#""subsweeps":[{"start_point":80,"num_points":40,"step_length":2,"profile":1,"hwaas":8,"#,
        r#""receiver_gain":16,"enable_tx":true,"enable_loopback":false,"phase_enhancement":false,"prf":"15_6_MHz"}]}"#
    );

    fn ref_config() -> SensorConfig {
        SensorConfig {
            sweeps_per_frame: 2,
            subsweeps: vec![Subsweep {
                start_point: 80,
                num_points: 40,
                step_length: 2,
                profile: 1,
                hwaas: 8,
                ..Subsweep::default()
            }],
            ..SensorConfig::default()
        }
    }

    #[test]
    fn commands_are_the_reference_bytes() {
        assert_eq!(Command::GetSystemInfo.encode(), b"{\"cmd\":\"get_system_info\"}\n");
        assert_eq!(Command::GetSensorInfo.encode(), b"{\"cmd\":\"get_sensor_info\"}\n");
        assert_eq!(Command::StartStreaming.encode(), b"{\"cmd\":\"start_streaming\"}\n");
        assert_eq!(Command::StopStreaming.encode(), b"{\"cmd\":\"stop_streaming\"}\n");
        assert_eq!(
            Command::SetUartBaudrate(2_000_000).encode(),
            b"{\"cmd\":\"set_uart_baudrate\",\"baudrate\":2000000}\n"
        );
        let setup = Command::Setup { sensor_id: 1, config: ref_config() }.encode();
        let want = format!("{{\"groups\":[[{{\"sensor_id\":1,\"config\":{REF_CONFIG}}}]],\"cmd\":\"setup\"}}\n");
        assert_eq!(String::from_utf8(setup).unwrap(), want);
    }

    #[test]
    fn the_reference_setup_decodes_and_unknown_keys_are_ignored() {
        let line = format!("{{\"groups\":[[{{\"sensor_id\":1,\"config\":{REF_CONFIG}}}]],\"cmd\":\"setup\"}}");
        assert_eq!(Command::decode(line.as_bytes()), Ok(Command::Setup { sensor_id: 1, config: ref_config() }));
        // A newer client: iq_imbalance_compensation, plus keys this codec has never heard of.
        let newer = line
            .replace("\"prf\":\"15_6_MHz\"", "\"prf\":\"15_6_MHz\",\"iq_imbalance_compensation\":true,\"shiny\":1")
            .replace("\"cmd\":\"setup\"", "\"cmd\":\"setup\",\"update_rate\":10.0");
        let Ok(Command::Setup { config, .. }) = Command::decode(newer.as_bytes()) else { panic!("{newer}") };
        assert_eq!(config.subsweeps[0].iq_imbalance_compensation, Some(true));
        assert_eq!(config.subsweeps[0].num_points, 40);
    }

    #[test]
    fn bad_commands_name_what_is_wrong() {
        assert_eq!(Command::decode(b"{\"cmd\":\"fly\"}"), Err(ProtocolError::UnknownCommand("fly".into())));
        assert!(matches!(Command::decode(b"{\"x\":1}"), Err(ProtocolError::Field { what: "cmd", .. })));
        assert!(matches!(Command::decode(b"[1,2]"), Err(ProtocolError::NotAnObject { .. })));
        assert!(matches!(Command::decode(b"{\"cmd\":"), Err(ProtocolError::Json { .. })));
        let e = Command::decode(
            b"{\"cmd\":\"setup\",\"groups\":[[{\"sensor_id\":1,\"config\":{\"sweeps_per_frame\":\"x\"}}]]}",
        );
        assert!(e.unwrap_err().to_string().contains("groups"));
        let two = br#"{"cmd":"setup","groups":[[{"sensor_id":1,"config":{}},{"sensor_id":2,"config":{}}]]}"#;
        assert!(Command::decode(two).unwrap_err().to_string().contains("one group with one sensor"));
    }

    #[test]
    fn server_headers_are_the_reference_bytes() {
        assert_eq!(Response::Start.encode(), b"{\"status\":\"start\"}\n");
        assert_eq!(Response::Stop.encode(), b"{\"status\":\"stop\"}\n");
        assert_eq!(
            Response::Error("sensor error".into()).encode(),
            b"{\"status\":\"error\",\"message\":\"sensor error\"}\n"
        );
        let info = SystemInfo {
            rss_version: "a121-v1.9.0".into(),
            sensor: "a121".into(),
            sensor_count: 1,
            ticks_per_second: 1_000_000,
            hw: Some("xm125".into()),
            max_baudrate: None,
        };
        assert_eq!(
            String::from_utf8(Response::SystemInfo(info).encode()).unwrap(),
            "{\"status\":\"ok\",\"system_info\":{\"rss_version\":\"a121-v1.9.0\",\"sensor\":\"a121\",\
             \"sensor_count\":1,\"ticks_per_second\":1000000,\"hw\":\"xm125\"}}\n"
        );
        let sensors = vec![SensorInfo { connected: true, serial: Some("X1".into()) }];
        assert_eq!(
            Response::SensorInfo(sensors).encode(),
            b"{\"status\":\"ok\",\"sensor_info\":[{\"connected\":true,\"serial\":\"X1\"}]}\n"
        );
        let meta = Metadata::for_config(&ref_config(), 25, 3000.0);
        assert_eq!(
            String::from_utf8(Response::Metadata { tick_period: 0, metadata: vec![vec![meta]] }.encode()).unwrap(),
            "{\"status\":\"ok\",\"tick_period\":0,\"metadata\":[[{\"frame_data_length\":80,\"sweep_data_length\":40,\
             \"subsweep_data_offset\":[0],\"subsweep_data_length\":[40],\"calibration_temperature\":25,\
             \"base_step_length_m\":0.0025,\"max_sweep_rate\":3000.0}]]}\n"
        );
        let log = LogMessage { level: "INFO".into(), timestamp: 7, module: "m".into(), log: "hi".into() };
        assert_eq!(
            Response::Log(log).encode(),
            b"{\"status\":\"log\",\"level\":\"INFO\",\"timestamp\":7,\"module\":\"m\",\"log\":\"hi\"}\n"
        );
    }

    fn result_info(tick: u32) -> ResultInfo {
        ResultInfo { tick, data_saturated: false, frame_delayed: false, calibration_needed: false, temperature: 25 }
    }

    #[test]
    fn a_result_is_header_then_payload() {
        let iq = vec![(1, -1), (0x0A0A, 0x0A0A), (-32768, 32767)];
        let payload = encode_iq(&iq);
        let bytes = Response::Result { info: vec![vec![result_info(123_456)]], payload: payload.clone() }.encode();
        let header = "{\"status\":\"ok\",\"result_info\":[[{\"tick\":123456,\"data_saturated\":false,\
                      \"frame_delayed\":false,\"calibration_needed\":false,\"temperature\":25}]],\"payload_size\":12}\n";
        assert_eq!(&bytes[..header.len()], header.as_bytes());
        assert_eq!(&bytes[header.len()..], [1, 0, 0xFF, 0xFF, 0x0A, 0x0A, 0x0A, 0x0A, 0x00, 0x80, 0xFF, 0x7F]);
        let mut r = MessageReader::default();
        let msgs = r.push(&bytes);
        assert_eq!(msgs.len(), 1);
        let Ok(Response::Result { info, payload: got }) = Response::decode(msgs[0].clone().unwrap()) else {
            panic!("{msgs:?}")
        };
        assert_eq!(info[0][0].tick, 123_456);
        assert_eq!(decode_iq(&got).unwrap(), iq);
    }

    #[test]
    fn the_reader_takes_any_chunking_and_binary_newlines() {
        let payload = encode_iq(&[(10, 0x0A), (0x0A00, -5)]);
        let mut stream = Response::Start.encode();
        for tick in 0..3 {
            stream.extend(Response::Result { info: vec![vec![result_info(tick)]], payload: payload.clone() }.encode());
        }
        stream.extend(Response::Stop.encode());
        for chunk in [1, 2, 7, 64, 1000] {
            let mut r = MessageReader::default();
            let msgs: Vec<Response> =
                stream.chunks(chunk).flat_map(|c| r.push(c)).map(|m| Response::decode(m.unwrap()).unwrap()).collect();
            assert_eq!(msgs.len(), 5, "chunk {chunk}");
            assert_eq!(msgs[0], Response::Start);
            assert!(matches!(&msgs[2], Response::Result { info, payload: p } if info[0][0].tick == 1 && *p == payload));
            assert_eq!(msgs[4], Response::Stop);
            assert_eq!(r.buffered(), 0);
        }
    }

    #[test]
    fn garbage_costs_only_its_line() {
        let mut r = MessageReader::default();
        let mut bytes = b"{\"status\":\"start\"}\n{\"stat\x01us\":\"ok\"\n[1]\n{\"x\":1}\n\r\n".to_vec();
        bytes.extend(b"{\"status\":\"ok\",\"payload_size\":-4}\n{\"status\":\"ok\",\"payload_size\":999999999}\n");
        bytes.extend(Response::Stop.encode());
        let got = r.push(&bytes);
        assert_eq!(Response::decode(got[0].clone().unwrap()), Ok(Response::Start));
        assert!(matches!(got[1], Err(ProtocolError::Json { .. })), "{:?}", got[1]);
        assert!(matches!(got[2], Err(ProtocolError::NotAnObject { .. })));
        assert!(matches!(got[3], Err(ProtocolError::MissingStatus { .. })));
        assert!(matches!(got[4], Err(ProtocolError::BadPayloadSize { .. })));
        assert!(matches!(got[5], Err(ProtocolError::PayloadTooLarge { size: 999_999_999, .. })));
        assert_eq!(Response::decode(got[6].clone().unwrap()), Ok(Response::Stop));
        assert_eq!(got.len(), 7);
        assert!(r.skipped_bytes() > 0);
    }

    #[test]
    fn a_lost_header_costs_one_frame_not_the_sync() {
        // A payload without any 0x0A: read as a line, it would swallow the next header.
        let payload = encode_iq(&[(0x1234, -2); 50]);
        let frame = |tick| Response::Result { info: vec![vec![result_info(tick)]], payload: payload.clone() }.encode();
        let mut bytes = frame(1);
        let mut broken = frame(2);
        broken[5] ^= 0x40; // "status" → "s4atus": the header is lost, its payload becomes a line
        bytes.extend(broken);
        for tick in 3..6 {
            bytes.extend(frame(tick));
        }
        let mut r = MessageReader::default();
        let got: Vec<_> = bytes.chunks(17).flat_map(|c| r.push(c)).collect();
        let ticks: Vec<u32> = got
            .iter()
            .filter_map(|m| match Response::decode(m.clone().ok()?) {
                Ok(Response::Result { info, payload: p }) if p == payload => Some(info[0][0].tick),
                _ => None,
            })
            .collect();
        assert_eq!(ticks, [1, 3, 4, 5], "{got:?}");
        assert_eq!(got.iter().filter(|m| m.is_err()).count(), 2, "the bad header and the payload glued to the next");
    }

    #[test]
    fn an_endless_line_is_bounded_and_reported_once() {
        let mut r = MessageReader::default();
        let junk = vec![b'x'; 4096];
        let mut errors = 0;
        for _ in 0..40 {
            errors += r.push(&junk).iter().filter(|m| m.is_err()).count();
            assert!(r.buffered() <= MAX_LINE + junk.len());
        }
        assert_eq!(errors, 1);
        let after = r.push(b"tail of the junk\n{\"status\":\"stop\"}\n");
        assert_eq!(after.len(), 1);
        assert_eq!(Response::decode(after[0].clone().unwrap()), Ok(Response::Stop));
        assert!(r.skipped_bytes() >= 40 * 4096);
    }

    #[test]
    fn responses_decode_to_their_types() {
        let decode = |text: &str| {
            let mut r = MessageReader::default();
            Response::decode(r.push(text.as_bytes()).remove(0).unwrap())
        };
        let Ok(Response::SystemInfo(i)) = decode(
            "{\"status\":\"ok\",\"system_info\":{\"rss_version\":\"a121-v1.9.0\",\"sensor\":\"a121\",\
             \"sensor_count\":1,\"ticks_per_second\":1000000,\"hw\":\"xm125\",\"max_baudrate\":2000000}}\n",
        ) else {
            panic!()
        };
        assert_eq!(i.max_baudrate, Some(2_000_000));
        let Ok(Response::SensorInfo(s)) = decode("{\"status\":\"ok\",\"sensor_info\":[{\"connected\":true}]}\n") else {
            panic!()
        };
        assert!(s[0].connected && s[0].serial.is_none());
        assert_eq!(
            decode("{\"status\":\"ok\",\"message\":\"set baudrate\"}\n"),
            Ok(Response::Ok { message: Some("set baudrate".into()) })
        );
        assert_eq!(decode("{\"status\":\"error\"}\n"), Ok(Response::Error("<no message>".into())));
        let Ok(Response::Log(l)) = decode(
            "{\"status\":\"log\",\"level\":\"WARNING\",\"timestamp\":12,\"module\":\"sensor\",\"log\":\"hot\"}\n",
        ) else {
            panic!()
        };
        assert_eq!((l.level.as_str(), l.log.as_str()), ("WARNING", "hot"));
        assert_eq!(decode("{\"status\":\"busy\"}\n"), Err(ProtocolError::UnknownStatus("busy".into())));
        let e = decode("{\"status\":\"ok\",\"system_info\":{\"sensor\":\"a121\"}}\n").unwrap_err();
        assert!(e.to_string().starts_with("system_info: missing field `rss_version`"), "{e}");
    }

    #[test]
    fn command_reader_splits_and_survives_garbage() {
        let mut c = CommandReader::default();
        let mut bytes = Command::GetSystemInfo.encode();
        bytes.extend(b"\x00\xFFnoise\n");
        bytes.extend(Command::Setup { sensor_id: 1, config: ref_config() }.encode());
        bytes.extend(Command::StopStreaming.encode());
        let got: Vec<_> = bytes.chunks(3).flat_map(|b| c.push(b)).collect();
        assert_eq!(got.len(), 4);
        assert_eq!(got[0], Ok(Command::GetSystemInfo));
        assert!(got[1].is_err());
        assert_eq!(got[2], Ok(Command::Setup { sensor_id: 1, config: ref_config() }));
        assert_eq!(got[3], Ok(Command::StopStreaming));
    }

    #[test]
    fn iq_round_trip_and_length_check() {
        let iq: Vec<Iq> = (-50..50).map(|k: i16| (k * 300, -k * 7)).collect();
        assert_eq!(decode_iq(&encode_iq(&iq)).unwrap(), iq);
        assert_eq!(decode_iq(&[1, 2, 3]), Err(ProtocolError::FrameLength { got: 3 }));
        assert_eq!(iq_to_f32(&[(3, -4)]), vec![[3.0, -4.0]]);
    }

    #[test]
    fn rss_versions() {
        assert_eq!(RssVersion::parse("a121-v1.9.0"), Ok(RssVersion { major: 1, minor: 9, patch: 0 }));
        assert_eq!(RssVersion::parse("a121-v1.9.1.dev84").unwrap().patch, 1);
        assert!(RssVersion::parse("a121-v1.9.1.dev84").unwrap() > RssVersion::parse("a121-v1.9.0").unwrap());
        for bad in ["a111-v2.0.0", "a121-v1.9", "a121-vx.1.2", "a121-v1.2.3x", ""] {
            assert!(RssVersion::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn sensor_config_checks_name_the_field() {
        assert_eq!(ref_config().validate(), Ok(()));
        let mut big = ref_config();
        big.subsweeps[0].num_points = 2048;
        big.subsweeps[0].step_length = 1;
        let e = big.validate().unwrap_err();
        assert_eq!(e.key, "sweeps_per_frame");
        assert!(e.reason.contains("4096 samples exceeds the buffer of 4095"), "{e}");
        let mut step = ref_config();
        step.subsweeps[0].step_length = 5;
        assert_eq!(step.validate().unwrap_err().key, "subsweeps[0].step_length");
        let mut far = ref_config();
        far.subsweeps[0].start_point = 4000;
        assert_eq!(far.validate().unwrap_err().key, "subsweeps[0].prf");
        assert!((Prf::Mhz15_6.max_range_m() - 9.6).abs() < 0.05);
        assert!([1, 2, 3, 4, 6, 8, 12, 24, 48, 72].iter().all(|&s| valid_step_length(s)));
        assert!(![0, 5, 7, 9, 16, 36].iter().any(|&s| valid_step_length(s)));
    }

    #[test]
    fn wire_extremes_are_rejected_not_overflowed() {
        // Found by the fuzzer: these overflowed (a panic in debug builds, a wrapped and
        // possibly accepted value in release).
        let mut far = ref_config();
        far.subsweeps[0].num_points = u32::MAX;
        far.subsweeps[0].step_length = u32::MAX / 24 * 24;
        assert_eq!(far.validate().unwrap_err().key, "subsweeps[0].prf");
        let huge = Subsweep {
            start_point: i32::MIN,
            num_points: 1 << 31,
            step_length: 1,
            ..ref_config().subsweeps[0].clone()
        };
        let two = SensorConfig { subsweeps: vec![huge.clone(), huge], ..ref_config() };
        assert_eq!(two.sweep_data_length(), u32::MAX);
        assert_eq!(two.validate().unwrap_err().key, "sweeps_per_frame");
    }

    #[test]
    fn metadata_must_match_the_configuration() {
        let cfg = SensorConfig {
            sweeps_per_frame: 3,
            subsweeps: vec![
                Subsweep { num_points: 10, ..Subsweep::default() },
                Subsweep { num_points: 5, ..Subsweep::default() },
            ],
            ..SensorConfig::default()
        };
        let m = Metadata::for_config(&cfg, 30, 1000.0);
        assert_eq!((m.frame_data_length, m.sweep_data_length), (45, 15));
        assert_eq!(
            (m.subsweep_data_offset.as_slice(), m.subsweep_data_length.as_slice()),
            (&[0, 10][..], &[10, 5][..])
        );
        assert_eq!(m.check(&cfg), Ok(()));
        let wrong = Metadata { frame_data_length: 44, ..m };
        assert!(wrong.check(&cfg).unwrap_err().contains("frame_data_length"));
    }
}
