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
