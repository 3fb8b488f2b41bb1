//! A run's every message as MCAP (`runs/…/recording.mcap`), readable by Foxglove and by
//! `safenav replay`.
//!
//! - One channel per topic, named as the iceoryx2 service (`safenav/sensors/imu`, see
//!   `ipc_types::topics::ALL`), all created up front so an empty topic still shows.
//! - Messages are the JSON views of [`crate::json`] (`message_encoding` `json`), with one
//!   JSON Schema per message type (`jsonschema`, named by the type's iceoryx2 type name,
//!   e.g. `safenav.ImuSample.v1`) derived from the same views, in the subset Foxglove's
//!   schema parser takes: one type per field, typed array items.
//! - `log_time` is when the recorder received the message, `publish_time` its
//!   `header.stamp_ns`; both `CLOCK_MONOTONIC` ns of the machine (simulated time in fast
//!   mode). The `safenav` metadata record gives the offset to Unix time.
//! - Uncompressed chunks with message indexes: no compression library to build.
//!
//! [`read`] decodes a recording back into the messages, bit for bit (see
//! [`crate::json::FromJson`] for what the views leave out).

use crate::json::{FromJson, JsonError, ToJson};
use crate::record::Record;
use ipc_types::topics::{self, Message};
use ipc_types::*;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// What went wrong with a recording.
#[derive(Debug)]
pub enum RecordingError {
    /// Creating, writing or reading the file.
    Io { path: PathBuf, source: std::io::Error },
    /// The MCAP library refused a record, or the file is not valid MCAP.
    Mcap { path: PathBuf, source: mcap::McapError },
    /// A message on a known topic that does not decode (`index`: its place on the topic).
    Decode { path: PathBuf, topic: String, index: usize, source: JsonError },
    /// A message that is not JSON.
    NotJson { path: PathBuf, topic: String, index: usize, source: serde_json::Error },
    /// A message type the recorder has no channel for (a topic added to `topics::ALL`
    /// but not to `each_topic!`).
    UnknownTopic(&'static str),
}

impl std::fmt::Display for RecordingError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Io { path, source } => write!(f, "{}: {source}", path.display()),
            Self::Mcap { path, source } => write!(f, "{}: MCAP: {source}", path.display()),
            Self::Decode { path, topic, index, source } => {
                write!(f, "{}: message {index} on {topic}: {source}", path.display())
            }
            Self::NotJson { path, topic, index, source } => {
                write!(f, "{}: message {index} on {topic} is not JSON: {source}", path.display())
            }
            Self::UnknownTopic(topic) => write!(f, "no recording channel for {topic}"),
        }
    }
}

impl std::error::Error for RecordingError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Io { source, .. } => Some(source),
            Self::Mcap { source, .. } => Some(source),
            Self::Decode { source, .. } => Some(source),
            Self::NotJson { source, .. } => Some(source),
            Self::UnknownTopic(_) => None,
        }
    }
}

/// A message with at least one entry in every variable-length array, for deriving the
/// schema of its JSON view.
fn sample<M: Message>() -> M {
    let mut m = M::default();
    let any = &mut m as &mut dyn std::any::Any;
    if let Some(s) = any.downcast_mut::<LidarScan>() {
        s.count = 1;
    } else if let Some(r) = any.downcast_mut::<RadarDetections>() {
        r.count = 1;
    } else if let Some(s) = any.downcast_mut::<StateEstimate>() {
        s.track_count = 1;
    } else if let Some(c) = any.downcast_mut::<ControlCommand>() {
        c.predicted_len = 1;
    } else if let Some(t) = any.downcast_mut::<GroundTruth>() {
        t.obstacle_count = 1;
    }
    m
}

/// The JSON Schema of a JSON view, from one sample of it. `null` only stands for a
/// non-finite number (or a never-seen age), so it is typed as a number; Foxglove takes one
/// type per field and decodes `null` values regardless.
pub fn schema_of(v: &Value) -> Value {
    match v {
        Value::Null => json!({"type": "number"}),
        Value::Bool(_) => json!({"type": "boolean"}),
        Value::Number(n) if n.is_f64() => json!({"type": "number"}),
        Value::Number(_) => json!({"type": "integer"}),
        Value::String(_) => json!({"type": "string"}),
        Value::Array(a) => json!({"type": "array", "items": a.first().map_or(json!({"type": "number"}), schema_of)}),
        Value::Object(m) => json!({
            "type": "object",
            "properties": m.iter().map(|(k, v)| (k.clone(), schema_of(v))).collect::<serde_json::Map<_, _>>(),
        }),
    }
}

/// The iceoryx2 type name of a message type (`safenav.ImuSample.v1`).
fn type_name<M: Message>() -> &'static str {
    // SAFETY: only reads the name the type was declared with; nothing is sent with it.
    unsafe { <M as iceoryx2::prelude::ZeroCopySend>::type_name() }
}

/// Writes a recording. Dropping it without [`Recorder::finish`] still writes a valid file
/// (the MCAP writer finishes on drop), but errors then go unreported.
pub struct Recorder {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    /// Channel id per entry of `topics::ALL`.
    channels: Vec<u16>,
    messages: u64,
}

/// `each_topic!(f)`: `[f::<M>(), …]` for every message type `M`, in `topics::ALL` order
/// (a test checks the two agree).
macro_rules! each_topic {
    ($f:ident) => {
        [
            $f::<ImuSample>(),
            $f::<LidarScan>(),
            $f::<RadarDetections>(),
            $f::<StateEstimate>(),
            $f::<ControlCommand>(),
            $f::<SafetyState>(),
            $f::<AppliedMotion>(),
            $f::<Health>(),
            $f::<GroundTruth>(),
        ]
    };
}

/// (topic, schema name, schema) of a message type.
fn channel_spec<M: Message + ToJson>() -> (&'static str, &'static str, Value) {
    let mut schema = schema_of(&sample::<M>().to_json());
    schema["title"] = json!(type_name::<M>());
    schema["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
    (M::TOPIC, type_name::<M>(), schema)
}

impl Recorder {
    /// Creates (truncates) `path` and writes the header, schemas and channels.
    pub fn create(path: &Path) -> Result<Self, RecordingError> {
        Self::create_with_clock(path, "CLOCK_MONOTONIC ns (log_time: received, publish_time: header.stamp_ns)")
    }

    /// As [`Recorder::create`], saying in the metadata which clock the times are on.
    pub fn create_with_clock(path: &Path, clock: &str) -> Result<Self, RecordingError> {
        let io = |source| RecordingError::Io { path: path.to_path_buf(), source };
        let mc = |source| RecordingError::Mcap { path: path.to_path_buf(), source };
        let file = File::create(path).map_err(io)?;
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(concat!("safenav ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(mc)?;
        let specs = each_topic!(channel_spec);
        let mut channels = Vec::with_capacity(specs.len());
        for (topic, name, schema) in specs {
            let schema_id = writer.add_schema(name, "jsonschema", schema.to_string().as_bytes()).map_err(mc)?;
            channels.push(writer.add_channel(schema_id, topic, "json", &BTreeMap::new()).map_err(mc)?);
        }
        let unix_ns = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
        let offset = unix_ns as i128 - now_ns() as i128;
        let metadata = BTreeMap::from([
            ("clock".to_string(), clock.to_string()),
            ("monotonic_to_unix_offset_ns".to_string(), offset.to_string()),
        ]);
        writer.write_metadata(&mcap::records::Metadata { name: "safenav".into(), metadata }).map_err(mc)?;
        Ok(Self { path: path.to_path_buf(), writer, channels, messages: 0 })
    }

    /// Appends one message, received at `log_time_ns`.
    pub fn record<M: Message + ToJson>(&mut self, msg: &M, log_time_ns: u64) -> Result<(), RecordingError> {
        let Some(&channel_id) = topics::ALL.iter().position(|t| t.name == M::TOPIC).and_then(|i| self.channels.get(i))
        else {
            return Err(RecordingError::UnknownTopic(M::TOPIC));
        };
        let data = msg.to_json().to_string();
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: msg.header().seq as u32,
            log_time: log_time_ns,
            publish_time: msg.header().stamp_ns,
        };
        self.writer
            .write_to_known_channel(&header, data.as_bytes())
            .map_err(|source| RecordingError::Mcap { path: self.path.clone(), source })?;
        self.messages += 1;
        Ok(())
    }

    /// Writes the summary (indexes, statistics) and flushes the file to disk.
    pub fn finish(mut self) -> Result<u64, RecordingError> {
        let path = self.path.clone();
        self.writer.finish().map_err(|source| RecordingError::Mcap { path: path.clone(), source })?;
        let file = self
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| RecordingError::Io { path: path.clone(), source: e.into_error() })?;
        file.sync_all().map_err(|source| RecordingError::Io { path, source })?;
        Ok(self.messages)
    }
}

/// The recorder of a run, which the run outlives: the first error is logged, ends the
/// recording (the file stays readable up to its last chunk) and is reported at the end.
pub struct Tape {
    recorder: Option<Recorder>,
    error: Option<String>,
}

impl Tape {
    pub fn create(path: &Path) -> Self {
        Self::with_recorder(Recorder::create(path))
    }

    /// As [`Tape::create`], saying in the metadata which clock the times are on.
    pub fn create_with_clock(path: &Path, clock: &str) -> Self {
        Self::with_recorder(Recorder::create_with_clock(path, clock))
    }

    fn with_recorder(recorder: Result<Recorder, RecordingError>) -> Self {
        match recorder {
            Ok(r) => Self { recorder: Some(r), error: None },
            Err(e) => {
                tracing::warn!("not recording: {e}");
                Self { recorder: None, error: Some(e.to_string()) }
            }
        }
    }

    /// Records `msg` as received now.
    pub fn record<M: Message + ToJson>(&mut self, msg: &M) {
        self.record_at(msg, now_ns());
    }

    /// Records `msg` as received at `log_time_ns` (simulated time in a fast run).
    pub fn record_at<M: Message + ToJson>(&mut self, msg: &M, log_time_ns: u64) {
        if let Some(r) = self.recorder.as_mut()
            && let Err(e) = r.record(msg, log_time_ns)
        {
            tracing::warn!("recording stopped: {e}");
            self.error = Some(e.to_string());
            self.recorder = None;
        }
    }

    /// Messages recorded, or why the recording failed.
    pub fn finish(self) -> Result<u64, String> {
        match (self.recorder, self.error) {
            (_, Some(e)) => Err(e),
            (Some(r), None) => r.finish().map_err(|e| e.to_string()),
            (None, None) => Err("not recorded".into()),
        }
    }
}

/// Writes everything `rec` holds as one recording, the topics merged by stamp, each
/// message logged at its stamp (a fast run's simulated time). Messages with the same stamp
/// keep the order in which fast mode handles them within a step: command, applied motion,
/// LiDAR, IMU, radar, estimate, safety, health, truth.
pub fn write_record(rec: &Record, path: &Path) -> Result<u64, String> {
    let clock = "simulated ns since the run's start + 1 s (log_time = publish_time = header.stamp_ns)";
    let mut tape = Tape::create_with_clock(path, clock);
    let mut events: Vec<(u64, u8, usize)> = Vec::new();
    let mut add = |kind: u8, stamps: &mut dyn Iterator<Item = u64>| {
        events.extend(stamps.enumerate().map(|(i, s)| (s, kind, i)));
    };
    add(0, &mut rec.commands.iter().map(|m| m.header.stamp_ns));
    add(1, &mut rec.applied.iter().map(|m| m.header.stamp_ns));
    add(2, &mut rec.scans.iter().map(|m| m.header.stamp_ns));
    add(3, &mut rec.imu.iter().map(|m| m.header.stamp_ns));
    add(4, &mut rec.radar.iter().map(|m| m.header.stamp_ns));
    add(5, &mut rec.states.iter().map(|m| m.header.stamp_ns));
    add(6, &mut rec.safety.iter().map(|m| m.header.stamp_ns));
    add(7, &mut rec.health.iter().map(|m| m.header.stamp_ns));
    add(8, &mut rec.truth.iter().map(|m| m.header.stamp_ns));
    events.sort_unstable();
    for (stamp, kind, i) in events {
        match kind {
            0 => tape.record_at(&rec.commands[i], stamp),
            1 => tape.record_at(&rec.applied[i], stamp),
            2 => tape.record_at(&rec.scans[i], stamp),
            3 => tape.record_at(&rec.imu[i], stamp),
            4 => tape.record_at(&rec.radar[i], stamp),
            5 => tape.record_at(&rec.states[i], stamp),
            6 => tape.record_at(&rec.safety[i], stamp),
            7 => tape.record_at(&rec.health[i], stamp),
            _ => tape.record_at(&rec.truth[i], stamp),
        }
    }
    tape.finish()
}

/// The recording's entry in report.json: file, messages, size, and the check that it
/// reads back into the messages the run observed (`matches_record`: the same count per
/// observed topic); or why there is none.
pub fn for_report(finished: Result<u64, String>, path: &Path, observed: &Record) -> Value {
    let file = path.file_name().map(|f| f.to_string_lossy().into_owned());
    let messages = match finished {
        Ok(m) => m,
        Err(e) => return json!({"file": file, "error": e}),
    };
    let bytes = std::fs::metadata(path).map_or(0, |m| m.len());
    let back = match read(path) {
        Ok(r) => r,
        Err(e) => {
            return json!({"file": file, "messages": messages, "bytes": bytes, "error": format!("reading back: {e}")});
        }
    };
    let logs = back.order.iter().map(|&(t, i)| back.log_time_ns(t, i));
    let (first, last) = logs.fold((u64::MAX, 0), |(a, b), t| (a.min(t), b.max(t)));
    let span_s = last.saturating_sub(first) as f64 / 1e9;
    let r = back.to_record();
    let matches = r.truth.len() == observed.truth.len()
        && r.states.len() == observed.states.len()
        && r.commands.len() == observed.commands.len()
        && r.safety.len() == observed.safety.len()
        && r.applied.len() == observed.applied.len()
        && r.health.len() == observed.health.len()
        && r.lidar_min.len() == observed.lidar_min.len();
    json!({
        "file": file,
        "messages": messages,
        "decoded": back.order.len(),
        "unknown_topics": back.unknown,
        "matches_record": matches,
        "bytes": bytes,
        "span_s": span_s,
        "mb_per_min": if span_s > 0.0 { bytes as f64 / 1e6 / span_s * 60.0 } else { 0.0 },
        "clock": back.metadata.get("clock"),
    })
}

/// The recording's line of report.md, from [`for_report`]'s value.
pub fn markdown(v: &Value) -> String {
    match (v["file"].as_str(), v["error"].as_str()) {
        (_, Some(e)) => format!("\nrecording: _failed: {e}_\n"),
        (Some(f), None) => format!(
            "\nrecording: [{f}]({f}), every topic, {} messages, {:.1} MB ({:.1} MB/min; MCAP, opens in Foxglove){}\n",
            v["messages"],
            v["bytes"].as_f64().unwrap_or(0.0) / 1e6,
            v["mb_per_min"].as_f64().unwrap_or(0.0),
            if v["matches_record"] == true { "" } else { " — **does not read back as observed**" },
        ),
        (None, None) => String::new(),
    }
}

/// One recorded message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Entry<M> {
    /// When the recorder received it.
    pub log_time_ns: u64,
    /// Its `header.stamp_ns`.
    pub publish_time_ns: u64,
    pub msg: M,
}

/// A recording decoded, per topic in file (= arrival) order.
#[derive(Debug, Clone, Default)]
pub struct Recorded {
    pub imu: Vec<Entry<ImuSample>>,
    pub lidar: Vec<Entry<LidarScan>>,
    pub radar: Vec<Entry<RadarDetections>>,
    pub state: Vec<Entry<StateEstimate>>,
    pub command: Vec<Entry<ControlCommand>>,
    pub safety: Vec<Entry<SafetyState>>,
    pub applied: Vec<Entry<AppliedMotion>>,
    pub health: Vec<Entry<Health>>,
    pub truth: Vec<Entry<GroundTruth>>,
    /// Every message in file order as (index into `topics::ALL`, index into that topic's
    /// vector): the interleaving of the topics as they arrived, for a replay.
    pub order: Vec<(usize, usize)>,
    /// Messages on topics this version does not know (skipped).
    pub unknown: usize,
    /// The `safenav` metadata record (clock, offset to Unix time), if present.
    pub metadata: BTreeMap<String, String>,
}

impl Recorded {
    /// `log_time_ns` of the `i`-th message of topic `t` (an `order` entry).
    pub fn log_time_ns(&self, t: usize, i: usize) -> u64 {
        let get = |v: Option<u64>| v.unwrap_or(0);
        match topics::ALL.get(t).map(|t| t.short) {
            Some("imu") => get(self.imu.get(i).map(|e| e.log_time_ns)),
            Some("lidar") => get(self.lidar.get(i).map(|e| e.log_time_ns)),
            Some("radar") => get(self.radar.get(i).map(|e| e.log_time_ns)),
            Some("state") => get(self.state.get(i).map(|e| e.log_time_ns)),
            Some("command") => get(self.command.get(i).map(|e| e.log_time_ns)),
            Some("safety") => get(self.safety.get(i).map(|e| e.log_time_ns)),
            Some("applied") => get(self.applied.get(i).map(|e| e.log_time_ns)),
            Some("health") => get(self.health.get(i).map(|e| e.log_time_ns)),
            Some("truth") => get(self.truth.get(i).map(|e| e.log_time_ns)),
            _ => 0,
        }
    }

    /// The report's input, as a live run would have collected it from the same messages.
    pub fn to_record(&self) -> Record {
        let mut rec = Record {
            truth: self.truth.iter().map(|e| e.msg).collect(),
            states: self.state.iter().map(|e| e.msg).collect(),
            commands: self.command.iter().map(|e| e.msg).collect(),
            safety: self.safety.iter().map(|e| e.msg).collect(),
            applied: self.applied.iter().map(|e| e.msg).collect(),
            health: self.health.iter().map(|e| e.msg).collect(),
            imu: self.imu.iter().map(|e| e.msg).collect(),
            radar: self.radar.iter().map(|e| e.msg).collect(),
            ..Record::default()
        };
        for e in &self.lidar {
            rec.push_scan(&e.msg);
        }
        rec
    }
}

fn push<M: FromJson>(list: &mut Vec<Entry<M>>, msg: &mcap::Message<'_>, path: &Path) -> Result<usize, RecordingError> {
    let topic = msg.channel.topic.clone();
    let index = list.len();
    let value: Value = serde_json::from_slice(&msg.data).map_err(|source| RecordingError::NotJson {
        path: path.to_path_buf(),
        topic: topic.clone(),
        index,
        source,
    })?;
    let m = M::from_json(&value).map_err(|source| RecordingError::Decode {
        path: path.to_path_buf(),
        topic,
        index,
        source,
    })?;
    list.push(Entry { log_time_ns: msg.log_time, publish_time_ns: msg.publish_time, msg: m });
    Ok(index)
}

/// The largest recording read (4 GiB): a run's recording grows by about 0.7 MB per
/// simulated second (31 MB for the 45 s experiment), so this is well over an hour of run;
/// the whole file is decoded in memory.
pub const MAX_RECORDING_BYTES: u64 = 4 << 30;

/// Reads a recording made by [`Recorder`] back into the messages: a regular file of at most
/// [`MAX_RECORDING_BYTES`] (a FIFO or a device is refused before it is opened, a longer
/// file before it is read).
pub fn read(path: &Path) -> Result<Recorded, RecordingError> {
    let io = |source| RecordingError::Io { path: path.to_path_buf(), source };
    let bytes = safenav_runtime::config::read_capped_bytes(path, MAX_RECORDING_BYTES).map_err(io)?;
    let mc = |source| RecordingError::Mcap { path: path.to_path_buf(), source };
    let mut out = Recorded::default();
    for msg in mcap::MessageStream::new(&bytes).map_err(mc)? {
        let msg = msg.map_err(mc)?;
        let Some(t) = topics::ALL.iter().position(|t| t.name == msg.channel.topic) else {
            out.unknown += 1;
            continue;
        };
        let i = match topics::ALL[t].short {
            "imu" => push(&mut out.imu, &msg, path)?,
            "lidar" => push(&mut out.lidar, &msg, path)?,
            "radar" => push(&mut out.radar, &msg, path)?,
            "state" => push(&mut out.state, &msg, path)?,
            "command" => push(&mut out.command, &msg, path)?,
            "safety" => push(&mut out.safety, &msg, path)?,
            "applied" => push(&mut out.applied, &msg, path)?,
            "health" => push(&mut out.health, &msg, path)?,
            "truth" => push(&mut out.truth, &msg, path)?,
            _ => {
                out.unknown += 1;
                continue;
            }
        };
        out.order.push((t, i));
    }
    if let Ok(Some(summary)) = mcap::Summary::read(&bytes) {
        for index in &summary.metadata_indexes {
            if index.name == "safenav"
                && let Ok(m) = mcap::read::metadata(&bytes, index)
            {
                out.metadata = m.metadata;
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bytes<T: Copy>(t: &T) -> &[u8] {
        // SAFETY: a valid `T` (the messages have no implicit padding, see ipc-types).
        unsafe { core::slice::from_raw_parts((t as *const T).cast::<u8>(), core::mem::size_of::<T>()) }
    }

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("safenav-recording-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join("recording.mcap")
    }

    /// A FIFO, a device and a file past the cap are refused by name before a byte is read
    /// (a FIFO blocked the replay until a writer came; a sparse 4 GiB file would have been
    /// read whole).
    #[test]
    fn a_recording_that_is_no_file_or_too_long_is_refused_unread() {
        let fifo = temp("fifo");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: mkfifo(3) on a path in this test's own temporary folder.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let long = temp("long");
        std::fs::File::create(&long).unwrap().set_len(MAX_RECORDING_BYTES + 1).unwrap();
        for (path, why) in [
            (fifo.as_path(), "not a regular file"),
            (Path::new("/dev/zero"), "not a regular file"),
            (long.as_path(), "limit"),
        ] {
            let Err(e) = read(path) else { panic!("{} was read", path.display()) };
            let e = e.to_string();
            assert!(e.contains(&path.display().to_string()) && e.contains(why), "{e}");
        }
        for p in [fifo, long] {
            std::fs::remove_dir_all(p.parent().unwrap()).unwrap();
        }
    }

    #[test]
    fn one_channel_per_topic_in_topics_order() {
        let specs = each_topic!(channel_spec);
        let names: Vec<_> = specs.iter().map(|s| s.0).collect();
        let want: Vec<_> = topics::ALL.iter().map(|t| t.name).collect();
        assert_eq!(names, want);
    }

    /// The rules of Foxglove's `parseJsonSchema` (packages/mcap-support): an object root,
    /// one string `type` per field from its supported set, arrays with typed items and no
    /// arrays of arrays.
    fn foxglove_accepts(schema: &Value, path: &str) -> Result<(), String> {
        if schema["type"] != "object" {
            return Err(format!("{path}: not an object"));
        }
        let props = schema["properties"].as_object().ok_or(format!("{path}: no properties"))?;
        for (k, f) in props {
            let p = format!("{path}.{k}");
            match f["type"].as_str() {
                Some("boolean" | "string" | "number" | "integer") => {}
                Some("object") => foxglove_accepts(f, &p)?,
                Some("array") => match f["items"]["type"].as_str() {
                    Some("boolean" | "string" | "number" | "integer") => {}
                    Some("object") => foxglove_accepts(&f["items"], &p)?,
                    other => return Err(format!("{p}: array items of type {other:?}")),
                },
                other => return Err(format!("{p}: type {other:?}")),
            }
        }
        Ok(())
    }

    /// Whether a JSON view has the shape its schema says (`null` only for numbers).
    fn conforms(v: &Value, schema: &Value, path: &str) -> Result<(), String> {
        let ok = match (schema["type"].as_str(), v) {
            (Some("number"), Value::Number(_) | Value::Null) => true,
            (Some("integer"), Value::Number(n)) => n.is_u64() || n.is_i64(),
            (Some("integer"), Value::Null) => true, // a never-seen age
            (Some("boolean"), Value::Bool(_)) | (Some("string"), Value::String(_)) => true,
            (Some("array"), Value::Array(a)) => {
                for (i, x) in a.iter().enumerate() {
                    conforms(x, &schema["items"], &format!("{path}[{i}]"))?;
                }
                true
            }
            (Some("object"), Value::Object(m)) => {
                let props = schema["properties"].as_object().unwrap();
                if m.len() != props.len() {
                    return Err(format!("{path}: {} fields, schema {}", m.len(), props.len()));
                }
                for (k, x) in m {
                    conforms(x, props.get(k).ok_or(format!("{path}.{k}: not in the schema"))?, &format!("{path}.{k}"))?;
                }
                true
            }
            _ => false,
        };
        if ok { Ok(()) } else { Err(format!("{path}: {v} is not {}", schema["type"])) }
    }

    fn check<M: Message + ToJson>() -> Result<(), String> {
        let (topic, _, schema) = channel_spec::<M>();
        foxglove_accepts(&schema, topic)?;
        conforms(&sample::<M>().to_json(), &schema, topic)?;
        conforms(&M::default().to_json(), &schema, topic)
    }

    #[test]
    fn schemas_are_what_foxglove_parses_and_the_views_conform() {
        for r in each_topic!(check) {
            r.unwrap();
        }
        // The checker itself rejects what Foxglove rejects.
        assert!(
            foxglove_accepts(&json!({"type": "object", "properties": {"a": {"type": ["number", "null"]}}}), "t")
                .is_err()
        );
        assert!(
            foxglove_accepts(&json!({"type": "object", "properties": {"a": {"type": "array", "items": {}}}}), "t")
                .is_err()
        );
        let s = schema_of(&json!({"a": 1.5, "b": [1, 2]}));
        assert!(conforms(&json!({"a": "x", "b": [1]}), &s, "t").is_err());
        assert!(conforms(&json!({"a": null, "b": [1.5]}), &s, "t").is_err());
    }

    /// One message of every topic, with values that must come back exactly.
    fn messages() -> (ImuSample, LidarScan, StateEstimate, ControlCommand, GroundTruth, [Health; 2]) {
        let h = |p: Producer, seq: u64| Header {
            seq,
            stamp_ns: 1_000_000_000 + seq * 7_000_001,
            source_stamp_ns: 999_000_000 + seq,
            trigger_stamp_ns: 0,
            producer: p.code(),
            auth_tag: 0,
        };
        let imu = ImuSample {
            header: h(Producer::Imu, 1),
            gyro_radps: [0.1, -0.0, 1.0 / 3.0],
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..ImuSample::default()
        };
        let mut scan =
            LidarScan { header: h(Producer::Lidar, 2), count: 360, range_max_m: 12.0, ..LidarScan::default() };
        for (i, p) in scan.points[..360].iter_mut().enumerate() {
            p.angle_rad = (i as f32).to_radians();
            p.range_m = if i < 90 { f32::INFINITY } else { 1.0 + i as f32 / 7.0 };
            p.quality = 47;
        }
        let mut state = StateEstimate {
            header: h(Producer::Ekf, 3),
            min_range_m: f64::INFINITY,
            track_count: 1,
            ..Default::default()
        };
        state.pose = Pose2D { x: std::f64::consts::E, y: -1e-300, yaw: 3.0 };
        state.tracks[0] =
            ObstacleTrack { id: 5, last_sensor: SensorKind::Radar.code(), range_m: 0.45, ..Default::default() };
        let mut cmd = ControlCommand {
            header: h(Producer::Nmpc, 4),
            v_mps: 0.15,
            solve_time_us: 3210,
            status: SolverStatus::Solved.code(),
            predicted_len: 3,
            ..Default::default()
        };
        cmd.predicted[2] = Pose2D { x: 0.3, y: 0.01, yaw: 0.1 };
        let mut truth =
            GroundTruth { header: h(Producer::Sim, 5), sim_time_s: 0.02, obstacle_count: 1, ..Default::default() };
        truth.obstacles[0] =
            TruthObstacle { id: 1, shape: ShapeKind::Circle.code(), size: [0.1, 0.0], active: 1, ..Default::default() };
        let mut health =
            [Health { header: h(Producer::Ekf, 6), service: Producer::Ekf.code(), ..Default::default() }; 2];
        health[1].header.seq = 7;
        health[1].set_last_error("lidar stale");
        (imu, scan, state, cmd, truth, health)
    }

    #[test]
    fn a_recording_reads_back_bit_for_bit_in_arrival_order() {
        let path = temp("roundtrip");
        let (imu, scan, state, cmd, truth, health) = messages();
        let radar = RadarDetections {
            header: Header { seq: 1, producer: Producer::Radar.code(), ..Header::default() },
            ..Default::default()
        };
        // Unused age slots are "never seen", as the watchdog sends them.
        let safety = SafetyState {
            mode: SafetyMode::Run.code(),
            reason: StopReason::None.code(),
            input_age_ns: [u64::MAX; WATCHED_INPUTS],
            ..Default::default()
        };
        let applied = AppliedMotion { gate: GateReason::Applied.code(), v_mps: 0.15, ..Default::default() };
        let mut r = Recorder::create(&path).unwrap();
        r.record(&truth, 10).unwrap();
        r.record(&imu, 11).unwrap();
        r.record(&scan, 12).unwrap();
        r.record(&health[0], 13).unwrap();
        r.record(&radar, 14).unwrap();
        r.record(&state, 15).unwrap();
        r.record(&cmd, 16).unwrap();
        r.record(&safety, 17).unwrap();
        r.record(&applied, 18).unwrap();
        r.record(&health[1], 19).unwrap();
        assert_eq!(r.finish().unwrap(), 10);

        let back = read(&path).unwrap();
        let short = |i: usize| topics::ALL[i].short;
        let order: Vec<_> = back.order.iter().map(|&(t, i)| (short(t), i)).collect();
        assert_eq!(
            order,
            [
                ("truth", 0),
                ("imu", 0),
                ("lidar", 0),
                ("health", 0),
                ("radar", 0),
                ("state", 0),
                ("command", 0),
                ("safety", 0),
                ("applied", 0),
                ("health", 1)
            ]
        );
        assert!(bytes(&back.imu[0].msg) == bytes(&imu));
        assert!(bytes(&back.lidar[0].msg) == bytes(&scan));
        assert!(bytes(&back.radar[0].msg) == bytes(&radar));
        assert!(bytes(&back.state[0].msg) == bytes(&state));
        assert!(bytes(&back.command[0].msg) == bytes(&cmd));
        assert!(bytes(&back.safety[0].msg) == bytes(&safety));
        assert!(bytes(&back.applied[0].msg) == bytes(&applied));
        assert!(bytes(&back.truth[0].msg) == bytes(&truth));
        assert!(bytes(&back.health[1].msg) == bytes(&health[1]));
        assert_eq!((back.lidar[0].log_time_ns, back.lidar[0].publish_time_ns), (12, scan.header.stamp_ns));
        assert!(back.metadata.contains_key("monotonic_to_unix_offset_ns"), "{:?}", back.metadata);
        let rec = back.to_record();
        assert_eq!(rec.lidar_min.len(), 1);
        assert!((rec.lidar_min[0].range_m - (1.0 + 90.0f32 / 7.0) as f64).abs() < 1e-6);

        // The file as another MCAP reader sees it: indexed, with statistics and schemas.
        let file = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&file).unwrap().expect("a summary section");
        let stats = summary.stats.expect("statistics");
        assert_eq!((stats.message_count, stats.channel_count, stats.schema_count), (10, 9, 9));
        assert!(!summary.chunk_indexes.is_empty());
        for ch in summary.channels.values() {
            let schema = ch.schema.as_ref().unwrap();
            assert_eq!((ch.message_encoding.as_str(), schema.encoding.as_str()), ("json", "jsonschema"));
            assert!(schema.name.starts_with("safenav.") && schema.name.contains(".v"), "{}", schema.name);
        }
        let _ = std::fs::remove_dir_all(path.parent().unwrap());
    }

    #[test]
    fn a_cut_file_is_an_error_not_a_panic() {
        let path = temp("cut");
        let (imu, ..) = messages();
        let mut r = Recorder::create(&path).unwrap();
        for k in 0..200 {
            r.record(&ImuSample { header: Header { seq: k + 1, ..imu.header }, ..imu }, k).unwrap();
        }
        r.finish().unwrap();
        let full = std::fs::read(&path).unwrap();
        std::fs::write(&path, &full[..full.len() / 2]).unwrap();
        assert!(read(&path).is_err());
        let mut garbage = full.clone();
        let mid = garbage.len() / 2;
        garbage[mid - 100..mid + 100].fill(b'{');
        std::fs::write(&path, &garbage).unwrap();
        assert!(read(&path).is_err());
        let _ = std::fs::remove_dir_all(path.parent().unwrap());
    }
}
