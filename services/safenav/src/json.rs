//! JSON views of the messages, for `safenav echo --json` and machine-readable reports.
//! Fixed-capacity arrays are cut to their valid `count`; codes are shown by name.

use ipc_types::*;
use serde_json::{Value, json};

pub trait ToJson {
    fn to_json(&self) -> Value;
}

fn code_name<T: core::fmt::Display>(code: u32, parse: fn(u32) -> Option<T>) -> Value {
    match parse(code) {
        Some(v) => json!(v.to_string()),
        None => json!(format!("unknown({code})")),
    }
}

/// JSON has no infinity: `+inf` ranges become `null`.
fn num(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

impl ToJson for Header {
    fn to_json(&self) -> Value {
        json!({
            "seq": self.seq,
            "stamp_ns": self.stamp_ns,
            "source_stamp_ns": self.source_stamp_ns,
            "trigger_stamp_ns": self.trigger_stamp_ns,
            "producer": code_name(self.producer, Producer::from_u32),
        })
    }
}

impl ToJson for Pose2D {
    fn to_json(&self) -> Value {
        json!({"x": self.x, "y": self.y, "yaw": self.yaw})
    }
}

impl ToJson for ImuSample {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "accel_mps2": self.accel_mps2,
            "linear_accel_mps2": self.linear_accel_mps2,
            "gyro_radps": self.gyro_radps,
            "mag_tesla": self.mag_tesla,
            "orientation_wxyz": self.orientation_wxyz,
            "temperature_c": self.temperature_c,
            "calibration": {"sys": self.calibration[0], "gyro": self.calibration[1],
                            "accel": self.calibration[2], "mag": self.calibration[3]},
        })
    }
}

impl ToJson for LidarScan {
    fn to_json(&self) -> Value {
        let pts = self.points();
        json!({
            "header": self.header.to_json(),
            "scan_duration_s": self.scan_duration_s,
            "range_min_m": self.range_min_m,
            "range_max_m": self.range_max_m,
            "blind_start_rad": self.blind_start_rad,
            "blind_width_rad": self.blind_width_rad,
            "sweep_dir": self.sweep_dir,
            "start_bearing_rad": self.start_bearing_rad,
            "count": self.count,
            "angle_rad": pts.iter().map(|p| p.angle_rad).collect::<Vec<_>>(),
            "range_m": pts.iter().map(|p| num(p.range_m as f64)).collect::<Vec<_>>(),
            "quality": pts.iter().map(|p| p.quality).collect::<Vec<_>>(),
        })
    }
}

impl ToJson for RadarDetections {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "mount": self.mount.to_json(),
            "fov_rad": self.fov_rad,
            "range_min_m": self.range_min_m,
            "range_max_m": self.range_max_m,
            "peaks": self.peaks().iter()
                .map(|p| json!({"distance_m": p.distance_m, "strength": p.strength}))
                .collect::<Vec<_>>(),
        })
    }
}

impl ToJson for ObstacleTrack {
    fn to_json(&self) -> Value {
        json!({
            "id": self.id,
            "last_sensor": code_name(self.last_sensor, SensorKind::from_u32),
            "position": self.position,
            "velocity": self.velocity,
            "radius_m": self.radius_m,
            "covariance": self.covariance,
            "age_s": self.age_s,
            "since_update_s": self.since_update_s,
            "range_m": num(self.range_m),
        })
    }
}

impl ToJson for StateEstimate {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "pose": self.pose.to_json(),
            "velocity_world": self.velocity_world,
            "speed_mps": self.speed_mps,
            "yaw_rate_radps": self.yaw_rate_radps,
            "accel_world": self.accel_world,
            "orientation_wxyz": self.orientation_wxyz,
            "covariance": self.covariance,
            "min_range_m": num(self.min_range_m),
            "stale": self.stale,
            "tracks": self.tracks().iter().map(ToJson::to_json).collect::<Vec<_>>(),
        })
    }
}

impl ToJson for ControlCommand {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "v_mps": self.v_mps,
            "omega_radps": self.omega_radps,
            "valid_until_ns": self.valid_until_ns,
            "cost": self.cost,
            "solve_time_us": self.solve_time_us,
            "iterations": self.iterations,
            "status": code_name(self.status, SolverStatus::from_u32),
            "halt_reason": if self.halt_reason == 0 { Value::Null } else { code_name(self.halt_reason, HaltReason::from_u32) },
            "predicted": self.predicted().iter().map(ToJson::to_json).collect::<Vec<_>>(),
        })
    }
}

impl ToJson for SafetyState {
    fn to_json(&self) -> Value {
        let ages: serde_json::Map<String, Value> = WatchedInput::ALL
            .iter()
            .map(|w| {
                let age = self.input_age_ns[(w.code() - 1) as usize];
                (w.to_string(), if age == u64::MAX { Value::Null } else { json!(age) })
            })
            .collect();
        json!({
            "header": self.header.to_json(),
            "mode": code_name(self.mode, SafetyMode::from_u32),
            "reason": code_name(self.reason, StopReason::from_u32),
            "since_ns": self.since_ns,
            "stops_total": self.stops_total,
            "fresh_commands": self.fresh_commands,
            "input_age_ns": ages,
        })
    }
}

impl ToJson for AppliedMotion {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "v_mps": self.v_mps,
            "omega_radps": self.omega_radps,
            "wheel_left_radps": self.wheel_left_radps,
            "wheel_right_radps": self.wheel_right_radps,
            "command_seq": self.command_seq,
            "command_stamp_ns": self.command_stamp_ns,
            "gate": code_name(self.gate, GateReason::from_u32),
        })
    }
}

impl ToJson for Health {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "service": code_name(self.service, Producer::from_u32),
            "state": code_name(self.state, HealthState::from_u32),
            "pid": self.pid,
            "uptime_s": self.uptime_s,
            "loop_count": self.loop_count,
            "messages_in": self.messages_in,
            "messages_out": self.messages_out,
            "rejected_in": self.rejected_in,
            "foreign_in": self.foreign_in,
            "errors": self.errors,
            "counters": self.counters,
            "last_error": self.last_error(),
        })
    }
}

impl ToJson for GroundTruth {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "sim_time_s": self.sim_time_s,
            "pose": self.pose.to_json(),
            "velocity_world": self.velocity_world,
            "speed_mps": self.speed_mps,
            "yaw_rate_radps": self.yaw_rate_radps,
            "min_range_m": num(self.min_range_m),
            "min_range_bearing_rad": self.min_range_bearing_rad,
            "drive_command_stamp_ns": self.drive_command_stamp_ns,
            "drive_until_ns": self.drive_until_ns,
            "obstacles": self.obstacles().iter().map(|o| json!({
                "id": o.id,
                "shape": code_name(o.shape, ShapeKind::from_u32),
                "position": o.position,
                "velocity": o.velocity,
                "size": o.size,
                "yaw": o.yaw,
                "active": o.active != 0,
            })).collect::<Vec<_>>(),
        })
    }
}

// ---------------------------------------------------------------------------------------
// Decoding: the JSON views back into the messages (recordings, replay).
// ---------------------------------------------------------------------------------------

/// Decodes a message from its [`ToJson`] view.
///
/// Exact for every message a service publishes: numbers come back bit for bit (serde_json's
/// `float_roundtrip`; `f32` fields travel as their exact `f64` widening), `null` ranges come
/// back as `+inf`, code names as their codes, `unknown(N)` as `N`. What the views leave out
/// comes back as zero or default: `reserved` fields, array slots past `count`, the
/// unnamed slots of `SafetyState::input_age_ns` (`u64::MAX`, "never seen") and the bytes
/// of `Health::last_error` after its text. A non-finite number outside a range field (the
/// view writes `null`, JSON has no NaN) comes back as NaN.
pub trait FromJson: Sized {
    fn from_json(v: &Value) -> Result<Self, JsonError>;
}

/// Where a JSON value does not have the shape of the message, and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JsonError {
    /// Path of the offending value, e.g. `header.producer` or `tracks[2].position`.
    pub path: String,
    pub what: String,
}

impl core::fmt::Display for JsonError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "`{}`: {}", self.path, self.what)
    }
}

impl std::error::Error for JsonError {}

/// A JSON object being decoded, with its path for errors.
struct Obj<'a> {
    map: &'a serde_json::Map<String, Value>,
    path: String,
}

fn err<T>(path: &str, what: impl Into<String>) -> Result<T, JsonError> {
    Err(JsonError { path: path.to_string(), what: what.into() })
}

fn obj<'a>(v: &'a Value, path: String) -> Result<Obj<'a>, JsonError> {
    match v.as_object() {
        Some(map) => Ok(Obj { map, path }),
        None => err(&path, "not an object"),
    }
}

/// A number; `null` is `when_null` (JSON has no NaN or infinity).
fn number(v: &Value, path: &str, when_null: f64) -> Result<f64, JsonError> {
    match v {
        Value::Null => Ok(when_null),
        Value::Number(n) => match n.as_f64() {
            Some(x) => Ok(x),
            None => err(path, "not representable as f64"),
        },
        _ => err(path, "not a number"),
    }
}

/// A code enum's name (as its `Display`) back to its code.
trait CodeName: Copy + 'static {
    const ALL: &'static [Self];
    fn name(self) -> &'static str;
    fn code(self) -> u32;
}

macro_rules! code_names {
    ($($t:ty),+) => {$(
        impl CodeName for $t {
            const ALL: &'static [Self] = <$t>::ALL;
            fn name(self) -> &'static str { self.as_str() }
            fn code(self) -> u32 { <$t>::code(self) }
        }
    )+};
}

code_names!(Producer, SensorKind, SolverStatus, HaltReason, SafetyMode, StopReason, GateReason, HealthState, ShapeKind);

impl<'a> Obj<'a> {
    fn path(&self, key: &str) -> String {
        if self.path.is_empty() { key.to_string() } else { format!("{}.{key}", self.path) }
    }

    fn get(&self, key: &str) -> Result<&'a Value, JsonError> {
        match self.map.get(key) {
            Some(v) => Ok(v),
            None => err(&self.path(key), "missing"),
        }
    }

    fn obj(&self, key: &str) -> Result<Obj<'a>, JsonError> {
        obj(self.get(key)?, self.path(key))
    }

    fn array(&self, key: &str) -> Result<&'a Vec<Value>, JsonError> {
        match self.get(key)?.as_array() {
            Some(a) => Ok(a),
            None => err(&self.path(key), "not an array"),
        }
    }

    /// Elements of an array decoded by `f` (with each element's path).
    fn each<T>(
        &self,
        key: &str,
        capacity: usize,
        mut f: impl FnMut(&'a Value, String) -> Result<T, JsonError>,
    ) -> Result<Vec<T>, JsonError> {
        let a = self.array(key)?;
        if a.len() > capacity {
            return err(&self.path(key), format!("{} entries, capacity {capacity}", a.len()));
        }
        a.iter().enumerate().map(|(i, v)| f(v, format!("{}[{i}]", self.path(key)))).collect()
    }

    fn f64(&self, key: &str) -> Result<f64, JsonError> {
        number(self.get(key)?, &self.path(key), f64::NAN)
    }

    /// A range: `null` is `+inf`, nothing seen.
    fn range(&self, key: &str) -> Result<f64, JsonError> {
        number(self.get(key)?, &self.path(key), f64::INFINITY)
    }

    fn f32(&self, key: &str) -> Result<f32, JsonError> {
        Ok(self.f64(key)? as f32)
    }

    fn f64s<const N: usize>(&self, key: &str) -> Result<[f64; N], JsonError> {
        let v = self.each(key, N, |v, p| number(v, &p, f64::NAN))?;
        v.try_into().or_else(|v: Vec<f64>| err(&self.path(key), format!("{} entries, expected {N}", v.len())))
    }

    fn u64(&self, key: &str) -> Result<u64, JsonError> {
        match self.get(key)?.as_u64() {
            Some(x) => Ok(x),
            None => err(&self.path(key), "not an unsigned integer"),
        }
    }

    /// [`Self::u64`] of a key that older recordings lack (absent or null: 0).
    fn opt_u64(&self, key: &str) -> Result<u64, JsonError> {
        match self.map.get(key) {
            None | Some(Value::Null) => Ok(0),
            Some(_) => self.u64(key),
        }
    }

    fn u32(&self, key: &str) -> Result<u32, JsonError> {
        u32::try_from(self.u64(key)?).or_else(|_| err(&self.path(key), "out of u32 range"))
    }

    fn u8(&self, key: &str) -> Result<u8, JsonError> {
        u8::try_from(self.u64(key)?).or_else(|_| err(&self.path(key), "out of u8 range"))
    }

    fn bool(&self, key: &str) -> Result<bool, JsonError> {
        match self.get(key)?.as_bool() {
            Some(b) => Ok(b),
            None => err(&self.path(key), "not a boolean"),
        }
    }

    fn str(&self, key: &str) -> Result<&'a str, JsonError> {
        match self.get(key)?.as_str() {
            Some(s) => Ok(s),
            None => err(&self.path(key), "not a string"),
        }
    }

    /// A code written by `code_name`: the variant's name, or `unknown(N)`.
    fn code<T: CodeName>(&self, key: &str) -> Result<u32, JsonError> {
        let s = self.str(key)?;
        if let Some(v) = T::ALL.iter().find(|v| v.name() == s) {
            return Ok(v.code());
        }
        match s.strip_prefix("unknown(").and_then(|r| r.strip_suffix(')')).and_then(|n| n.parse().ok()) {
            Some(code) => Ok(code),
            None => err(&self.path(key), format!("unknown name {s:?}")),
        }
    }

    fn header(&self) -> Result<Header, JsonError> {
        let h = self.obj("header")?;
        Ok(Header {
            seq: h.u64("seq")?,
            stamp_ns: h.u64("stamp_ns")?,
            source_stamp_ns: h.u64("source_stamp_ns")?,
            trigger_stamp_ns: h.u64("trigger_stamp_ns")?,
            producer: h.code::<Producer>("producer")?,
            // Tags are not carried in JSON: a message from JSON is unsigned.
            auth_tag: 0,
        })
    }

    fn pose(&self, key: &str) -> Result<Pose2D, JsonError> {
        pose(&self.obj(key)?)
    }
}

fn pose(p: &Obj<'_>) -> Result<Pose2D, JsonError> {
    Ok(Pose2D { x: p.f64("x")?, y: p.f64("y")?, yaw: p.f64("yaw")? })
}

impl FromJson for ImuSample {
    fn from_json(v: &Value) -> Result<Self, JsonError> {
        let o = obj(v, String::new())?;
        let c = o.obj("calibration")?;
        Ok(ImuSample {
            header: o.header()?,
            accel_mps2: o.f64s("accel_mps2")?,
            linear_accel_mps2: o.f64s("linear_accel_mps2")?,
            gyro_radps: o.f64s("gyro_radps")?,
            mag_tesla: o.f64s("mag_tesla")?,
            orientation_wxyz: o.f64s("orientation_wxyz")?,
            temperature_c: o.f64("temperature_c")?,
            calibration: [c.u8("sys")?, c.u8("gyro")?, c.u8("accel")?, c.u8("mag")?],
            reserved: [0; 4],
        })
    }
}

impl FromJson for LidarScan {
    fn from_json(v: &Value) -> Result<Self, JsonError> {
        let o = obj(v, String::new())?;
        let count = o.u32("count")?;
        let angle = o.each("angle_rad", LIDAR_MAX_POINTS, |v, p| number(v, &p, f64::NAN))?;
        let range = o.each("range_m", LIDAR_MAX_POINTS, |v, p| number(v, &p, f64::INFINITY))?;
        let quality = o.each("quality", LIDAR_MAX_POINTS, |v, p| match v.as_u64().map(u8::try_from) {
            Some(Ok(q)) => Ok(q),
            _ => err(&p, "not a u8"),
        })?;
        if angle.len() != count as usize || range.len() != angle.len() || quality.len() != angle.len() {
            return err(&o.path("count"), "angle_rad, range_m and quality must each have `count` entries");
        }
        let mut scan = LidarScan {
            header: o.header()?,
            scan_duration_s: o.f64("scan_duration_s")?,
            range_min_m: o.f32("range_min_m")?,
            range_max_m: o.f32("range_max_m")?,
            blind_start_rad: o.f32("blind_start_rad")?,
            blind_width_rad: o.f32("blind_width_rad")?,
            sweep_dir: match o.get("sweep_dir")?.as_i64().map(i32::try_from) {
                Some(Ok(d)) => d,
                _ => return err(&o.path("sweep_dir"), "not an i32"),
            },
            start_bearing_rad: o.f32("start_bearing_rad")?,
            count,
            ..LidarScan::default()
        };
        for (i, p) in scan.points[..count as usize].iter_mut().enumerate() {
            *p = LidarPoint {
                angle_rad: angle[i] as f32,
                range_m: range[i] as f32,
                quality: quality[i],
                reserved: [0; 3],
            };
        }
        Ok(scan)
    }
}

impl FromJson for RadarDetections {
    fn from_json(v: &Value) -> Result<Self, JsonError> {
        let o = obj(v, String::new())?;
        let peaks = o.each("peaks", RADAR_MAX_PEAKS, |v, p| {
            let p = obj(v, p)?;
            Ok(RadarPeak { distance_m: p.f64("distance_m")?, strength: p.f64("strength")? })
        })?;
        let mut r = RadarDetections {
            header: o.header()?,
            mount: o.pose("mount")?,
            fov_rad: o.f64("fov_rad")?,
            range_min_m: o.f64("range_min_m")?,
            range_max_m: o.f64("range_max_m")?,
            count: peaks.len() as u32,
            ..RadarDetections::default()
        };
        r.peaks[..peaks.len()].copy_from_slice(&peaks);
        Ok(r)
    }
}

impl FromJson for ObstacleTrack {
    fn from_json(v: &Value) -> Result<Self, JsonError> {
        let o = obj(v, String::new())?;
        track(&o)
    }
}

fn track(o: &Obj<'_>) -> Result<ObstacleTrack, JsonError> {
    Ok(ObstacleTrack {
        id: o.u32("id")?,
        last_sensor: o.code::<SensorKind>("last_sensor")?,
        position: o.f64s("position")?,
        velocity: o.f64s("velocity")?,
        radius_m: o.f64("radius_m")?,
        covariance: o.f64s("covariance")?,
        age_s: o.f64("age_s")?,
        since_update_s: o.f64("since_update_s")?,
        range_m: o.range("range_m")?,
    })
}

impl FromJson for StateEstimate {
    fn from_json(v: &Value) -> Result<Self, JsonError> {
        let o = obj(v, String::new())?;
        let tracks = o.each("tracks", MAX_TRACKS, |v, p| track(&obj(v, p)?))?;
        let mut s = StateEstimate {
            header: o.header()?,
            pose: o.pose("pose")?,
            velocity_world: o.f64s("velocity_world")?,
            speed_mps: o.f64("speed_mps")?,
            yaw_rate_radps: o.f64("yaw_rate_radps")?,
            accel_world: o.f64s("accel_world")?,
            orientation_wxyz: o.f64s("orientation_wxyz")?,
            covariance: o.f64s("covariance")?,
            min_range_m: o.range("min_range_m")?,
            stale: o.u32("stale")?,
            track_count: tracks.len() as u32,
            ..StateEstimate::default()
        };
        s.tracks[..tracks.len()].copy_from_slice(&tracks);
        Ok(s)
    }
}

impl FromJson for ControlCommand {
    fn from_json(v: &Value) -> Result<Self, JsonError> {
        let o = obj(v, String::new())?;
        let predicted = o.each("predicted", MAX_PREDICTED, |v, p| pose(&obj(v, p)?))?;
        let mut c = ControlCommand {
            header: o.header()?,
            v_mps: o.f64("v_mps")?,
            omega_radps: o.f64("omega_radps")?,
            valid_until_ns: o.u64("valid_until_ns")?,
            cost: o.f64("cost")?,
            solve_time_us: o.u32("solve_time_us")?,
            iterations: o.u32("iterations")?,
            status: o.code::<SolverStatus>("status")?,
            // Absent in recordings from before ControlCommand.v2.
            halt_reason: match o.map.get("halt_reason") {
                None | Some(Value::Null) => 0,
                Some(_) => o.code::<HaltReason>("halt_reason")?,
            },
            predicted_len: predicted.len() as u32,
            ..ControlCommand::default()
        };
        c.predicted[..predicted.len()].copy_from_slice(&predicted);
        Ok(c)
    }
}

impl FromJson for SafetyState {
    fn from_json(v: &Value) -> Result<Self, JsonError> {
        let o = obj(v, String::new())?;
        let ages = o.obj("input_age_ns")?;
        let mut input_age_ns = [u64::MAX; WATCHED_INPUTS];
        for w in WatchedInput::ALL {
            let key = w.as_str();
            input_age_ns[(w.code() - 1) as usize] = match ages.get(key)? {
                Value::Null => u64::MAX,
                _ => ages.u64(key)?,
            };
        }
        Ok(SafetyState {
            header: o.header()?,
            mode: o.code::<SafetyMode>("mode")?,
            reason: o.code::<StopReason>("reason")?,
            since_ns: o.u64("since_ns")?,
            stops_total: o.u32("stops_total")?,
            fresh_commands: o.u32("fresh_commands")?,
            input_age_ns,
        })
    }
}

impl FromJson for AppliedMotion {
    fn from_json(v: &Value) -> Result<Self, JsonError> {
        let o = obj(v, String::new())?;
        Ok(AppliedMotion {
            header: o.header()?,
            v_mps: o.f64("v_mps")?,
            omega_radps: o.f64("omega_radps")?,
            wheel_left_radps: o.f64("wheel_left_radps")?,
            wheel_right_radps: o.f64("wheel_right_radps")?,
            command_seq: o.u64("command_seq")?,
            command_stamp_ns: o.u64("command_stamp_ns")?,
            gate: o.code::<GateReason>("gate")?,
            reserved: 0,
        })
    }
}

impl FromJson for Health {
    fn from_json(v: &Value) -> Result<Self, JsonError> {
        let o = obj(v, String::new())?;
        let mut h = Health {
            header: o.header()?,
            service: o.code::<Producer>("service")?,
            state: o.code::<HealthState>("state")?,
            pid: o.u32("pid")?,
            foreign_in: o.opt_u64("foreign_in")?.min(u32::MAX as u64) as u32,
            uptime_s: o.f64("uptime_s")?,
            loop_count: o.u64("loop_count")?,
            messages_in: o.u64("messages_in")?,
            messages_out: o.u64("messages_out")?,
            rejected_in: o.u64("rejected_in")?,
            errors: o.u64("errors")?,
            counters: {
                let c = o.each("counters", 4, |v, p| match v.as_u64() {
                    Some(x) => Ok(x),
                    None => err(&p, "not an unsigned integer"),
                })?;
                c.try_into().or_else(|_| err(&o.path("counters"), "expected 4 entries"))?
            },
            last_error: [0; HEALTH_TEXT_LEN],
        };
        h.set_last_error(o.str("last_error")?);
        Ok(h)
    }
}

impl FromJson for GroundTruth {
    fn from_json(v: &Value) -> Result<Self, JsonError> {
        let o = obj(v, String::new())?;
        let obstacles = o.each("obstacles", MAX_TRUTH_OBSTACLES, |v, p| {
            let b = obj(v, p)?;
            Ok(TruthObstacle {
                id: b.u32("id")?,
                shape: b.code::<ShapeKind>("shape")?,
                position: b.f64s("position")?,
                velocity: b.f64s("velocity")?,
                size: b.f64s("size")?,
                yaw: b.f64("yaw")?,
                active: b.bool("active")? as u32,
                reserved: 0,
            })
        })?;
        let mut t = GroundTruth {
            header: o.header()?,
            sim_time_s: o.f64("sim_time_s")?,
            pose: o.pose("pose")?,
            velocity_world: o.f64s("velocity_world")?,
            speed_mps: o.f64("speed_mps")?,
            yaw_rate_radps: o.f64("yaw_rate_radps")?,
            min_range_m: o.range("min_range_m")?,
            min_range_bearing_rad: o.f64("min_range_bearing_rad")?,
            // Absent in recordings from before GroundTruth.v2: no drive known.
            drive_command_stamp_ns: o.opt_u64("drive_command_stamp_ns")?,
            drive_until_ns: o.opt_u64("drive_until_ns")?,
            obstacle_count: obstacles.len() as u32,
            ..GroundTruth::default()
        };
        t.obstacles[..obstacles.len()].copy_from_slice(&obstacles);
        Ok(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The raw bytes of a message (the types are `repr(C)` without implicit padding, see
    /// `assert_layout!` in ipc-types): equal bytes are equal bits, `-0.0` and NaN included.
    fn bytes<T: Copy>(t: &T) -> &[u8] {
        // SAFETY: `t` is a valid, fully initialised `T` of `size_of::<T>()` bytes.
        unsafe { core::slice::from_raw_parts((t as *const T).cast::<u8>(), core::mem::size_of::<T>()) }
    }

    /// Through text, as a recording stores it.
    fn round_trip<T: ToJson + FromJson + Copy + core::fmt::Debug>(m: &T) -> T {
        let text = m.to_json().to_string();
        let back = T::from_json(&serde_json::from_str(&text).unwrap()).unwrap_or_else(|e| panic!("{e}\n{text}"));
        assert!(bytes(m) == bytes(&back), "round trip changed the message:\n{m:?}\n{back:?}\n{text}");
        back
    }

    /// Numbers that break naive float printing or parsing.
    const AWKWARD: [f64; 8] =
        [0.1, -0.0, 1.0 / 3.0, std::f64::consts::PI, 5e-324, 1.7976931348623157e308, -2.2250738585072014e-308, 1e-7];

    fn awkward(i: usize) -> f64 {
        AWKWARD[i % AWKWARD.len()] * if (i / AWKWARD.len()).is_multiple_of(2) { 1.0 } else { -1.0 }
    }

    fn header(producer: Producer, seq: u64) -> Header {
        Header {
            seq,
            stamp_ns: 9_007_199_254_740_993, // 2^53 + 1: lost if ever held as f64
            source_stamp_ns: 123_456_789_012,
            trigger_stamp_ns: u64::MAX,
            producer: producer.code(),
            auth_tag: 0,
        }
    }

    #[test]
    fn every_message_survives_json_bit_for_bit() {
        let imu = ImuSample {
            header: header(Producer::Imu, 7),
            accel_mps2: [awkward(0), awkward(1), 9.80665],
            linear_accel_mps2: [awkward(2), awkward(3), awkward(4)],
            gyro_radps: [awkward(5), awkward(6), awkward(7)],
            mag_tesla: [2.5e-5, -4.1e-5, awkward(9)],
            orientation_wxyz: [0.9238795325112867, 0.0, 0.0, 0.3826834323650898],
            temperature_c: 31.5,
            calibration: [3, 2, 1, 0],
            reserved: [0; 4],
        };
        round_trip(&imu);

        let mut scan = LidarScan {
            header: header(Producer::Lidar, 8),
            scan_duration_s: 0.1428571428571429,
            range_min_m: 0.15,
            range_max_m: 12.0,
            blind_start_rad: 0.0,
            blind_width_rad: std::f32::consts::FRAC_PI_2,
            sweep_dir: -1,
            start_bearing_rad: 0.25,
            count: 720,
            ..LidarScan::default()
        };
        for (i, p) in scan.points[..720].iter_mut().enumerate() {
            let angle = i as f32 * (std::f32::consts::TAU / 720.0);
            // The blind sector and every 7th point read nothing: +inf.
            let blank = angle < std::f32::consts::FRAC_PI_2 || i % 7 == 0;
            let range = if blank { f32::INFINITY } else { 0.15 + (i as f32 * 0.731).sin().abs() * 11.0 };
            *p = LidarPoint { angle_rad: angle, range_m: range, quality: (i % 64) as u8, reserved: [0; 3] };
        }
        let back = round_trip(&scan);
        assert!(back.points[0].range_m == f32::INFINITY);

        let mut radar = RadarDetections {
            header: header(Producer::Radar, 9),
            mount: Pose2D { x: 0.1, y: 0.05, yaw: std::f64::consts::FRAC_PI_4 },
            fov_rad: 1.0471975511965976,
            range_min_m: 0.1,
            range_max_m: 3.0,
            count: 3,
            ..RadarDetections::default()
        };
        for k in 0..3 {
            radar.peaks[k] = RadarPeak { distance_m: awkward(k).abs() + 0.2, strength: 1.0 + awkward(k + 3).abs() };
        }
        round_trip(&radar);

        let mut state = StateEstimate {
            header: header(Producer::Ekf, 10),
            pose: Pose2D { x: awkward(0), y: awkward(1), yaw: awkward(3) },
            velocity_world: [0.15, -0.0],
            speed_mps: 0.15000000000000002,
            yaw_rate_radps: awkward(7),
            accel_world: [awkward(2), awkward(4)],
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
            min_range_m: f64::INFINITY,
            stale: stale::RADAR | stale::IMU,
            track_count: 2,
            ..StateEstimate::default()
        };
        for (i, c) in state.covariance.iter_mut().enumerate() {
            *c = awkward(i) * 1e-3;
        }
        for k in 0..2 {
            let mut t = ObstacleTrack {
                id: 40 + k as u32,
                last_sensor: if k == 0 { SensorKind::Lidar.code() } else { SensorKind::Radar.code() },
                position: [1.0 + awkward(k), awkward(k + 1)],
                velocity: [0.0, 0.3],
                radius_m: 0.1,
                age_s: 12.25,
                since_update_s: 0.05,
                range_m: if k == 0 { 0.7 } else { f64::INFINITY },
                ..ObstacleTrack::default()
            };
            for (i, c) in t.covariance.iter_mut().enumerate() {
                *c = awkward(i + k);
            }
            state.tracks[k] = t;
        }
        let back = round_trip(&state);
        assert!(back.min_range_m == f64::INFINITY && back.tracks[1].range_m == f64::INFINITY);

        let mut cmd = ControlCommand {
            header: header(Producer::Nmpc, 11),
            v_mps: 0.15,
            omega_radps: -std::f64::consts::FRAC_PI_4,
            valid_until_ns: 9_007_199_254_740_993 + 100_000_000,
            cost: 12.345678901234567,
            solve_time_us: 4_321,
            iterations: 6,
            status: SolverStatus::Acceptable.code(),
            predicted_len: MAX_PREDICTED as u32,
            ..ControlCommand::default()
        };
        for (k, p) in cmd.predicted.iter_mut().enumerate() {
            *p = Pose2D { x: k as f64 * 0.015, y: awkward(k) * 1e-3, yaw: awkward(k + 1) };
        }
        round_trip(&cmd);
        // A halted command carries its reason (ControlCommand.v2).
        let halted = ControlCommand {
            status: SolverStatus::Halted.code(),
            halt_reason: HaltReason::GoalOccupied.code(),
            v_mps: 0.0,
            omega_radps: 0.0,
            ..cmd
        };
        assert_eq!(halted.to_json()["halt_reason"], "GoalOccupied");
        round_trip(&halted);
        // A recording from before v2 has no such key: read as no reason.
        let mut old = cmd.to_json();
        old.as_object_mut().unwrap().remove("halt_reason");
        assert_eq!(ControlCommand::from_json(&old).unwrap().halt_reason, 0);

        let mut safety = SafetyState {
            header: header(Producer::Watchdog, 12),
            mode: SafetyMode::Stopped.code(),
            reason: StopReason::CommandDeadline.code(),
            since_ns: 42,
            stops_total: 3,
            fresh_commands: 1,
            input_age_ns: [u64::MAX; WATCHED_INPUTS],
        };
        safety.input_age_ns[..4].copy_from_slice(&[0, 1_000_000, u64::MAX - 1, 7]);
        round_trip(&safety);

        let applied = AppliedMotion {
            header: header(Producer::Base, 13),
            v_mps: 0.1,
            omega_radps: -0.2,
            wheel_left_radps: 3.3333333333333335,
            wheel_right_radps: awkward(6),
            command_seq: 11,
            command_stamp_ns: 9_007_199_254_740_993,
            gate: GateReason::WatchdogStop.code(),
            reserved: 0,
        };
        round_trip(&applied);

        let mut health = Health {
            header: header(Producer::Ekf, 14),
            service: Producer::Ekf.code(),
            state: HealthState::Degraded.code(),
            pid: 4242,
            uptime_s: 61.000000001,
            loop_count: 1 << 40,
            messages_in: 5,
            messages_out: 6,
            rejected_in: 1,
            errors: 2,
            counters: [1, 2, 3, u64::MAX],
            ..Health::default()
        };
        health.set_last_error("radar: stale for 0.5 s — µ ω");
        round_trip(&health);

        let mut truth = GroundTruth {
            header: header(Producer::Sim, 15),
            sim_time_s: 14.000000000000002,
            pose: Pose2D { x: 2.5, y: -0.125, yaw: awkward(3) },
            velocity_world: [0.15, 0.0],
            speed_mps: 0.15,
            yaw_rate_radps: -0.0,
            min_range_m: f64::INFINITY,
            min_range_bearing_rad: 1.5,
            obstacle_count: 2,
            drive_command_stamp_ns: 9_007_199_254_740_993,
            drive_until_ns: u64::MAX - 2,
            ..GroundTruth::default()
        };
        truth.obstacles[0] = TruthObstacle {
            id: 1,
            shape: ShapeKind::Circle.code(),
            position: [1.0, 0.0],
            size: [0.1, 0.0],
            active: 1,
            ..TruthObstacle::default()
        };
        truth.obstacles[1] = TruthObstacle {
            id: 3,
            shape: ShapeKind::Box.code(),
            position: [3.0, awkward(0)],
            velocity: [0.0, -0.3],
            size: [0.25, 0.5],
            yaw: awkward(3),
            active: 0,
            reserved: 0,
        };
        round_trip(&truth);
        // A recording from before GroundTruth.v2 has no drive: read as none.
        let mut old = truth.to_json();
        old.as_object_mut().unwrap().remove("drive_command_stamp_ns");
        old.as_object_mut().unwrap().remove("drive_until_ns");
        let t = GroundTruth::from_json(&old).unwrap();
        assert_eq!((t.drive_command_stamp_ns, t.drive_until_ns), (0, 0));
    }

    #[test]
    fn unknown_codes_survive_and_bad_input_names_the_field() {
        let cmd =
            ControlCommand { status: 99, header: Header { producer: 0, ..Header::default() }, ..Default::default() };
        let v = cmd.to_json();
        assert_eq!(v["status"], "unknown(99)");
        assert_eq!(ControlCommand::from_json(&v).unwrap().status, 99);

        let mut v = ImuSample::default().to_json();
        v["header"].as_object_mut().unwrap().remove("stamp_ns");
        assert_eq!(ImuSample::from_json(&v).unwrap_err().path, "header.stamp_ns");
        let mut v = StateEstimate { track_count: 1, ..Default::default() }.to_json();
        v["tracks"][0]["last_sensor"] = json!("sonar");
        let e = StateEstimate::from_json(&v).unwrap_err();
        assert_eq!(e.path, "tracks[0].last_sensor", "{e}");
        let mut v = LidarScan { count: 2, ..Default::default() }.to_json();
        v["count"] = json!(3);
        assert!(LidarScan::from_json(&v).is_err());
        let mut v = RadarDetections::default().to_json();
        v["peaks"] = json!(vec![json!({"distance_m": 1.0, "strength": 1.0}); RADAR_MAX_PEAKS + 1]);
        assert!(RadarDetections::from_json(&v).unwrap_err().what.contains("capacity"));
    }
}
