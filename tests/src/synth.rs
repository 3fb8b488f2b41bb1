//! Plausible synthetic messages of every type (valid by construction), and a way to spoil
//! each one, for the stand-in processes and tests.

use ipc_types::topics::Message;
use ipc_types::*;
use safenav_runtime::auth::Keys;
use safenav_runtime::ipc::Publisher;

pub trait Synth: Sized {
    /// The `i`-th message of a smooth synthetic stream; passes `validate` once the
    /// publisher has stamped its header.
    fn synth(i: u64) -> Self;
    /// Puts a NaN into the message's main value.
    fn corrupt_nan(&mut self);
    /// Sets the forward speed where the message has one (commands); others ignore it.
    fn set_speed(&mut self, _v_mps: f64) {}
    /// A publisher of this type that signs with its topic's key among `keys`, where the
    /// type is a control message (commands, verdicts); others publish unsigned.
    fn signing(p: Publisher<Self>, _keys: &Keys) -> Publisher<Self>
    where
        Self: Message,
    {
        p
    }
    /// Signs a message sent verbatim, where the type is a control message.
    fn sign(&mut self, _keys: &Keys) {}
}

fn t(i: u64) -> f64 {
    i as f64 * 0.01
}

impl Synth for ImuSample {
    fn synth(i: u64) -> Self {
        let yaw = 0.1 * t(i);
        ImuSample {
            accel_mps2: [0.01, 0.0, 9.80665],
            gyro_radps: [0.0, 0.0, 0.1],
            mag_tesla: [20e-6 * yaw.cos(), -20e-6 * yaw.sin(), -40e-6],
            orientation_wxyz: [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()],
            temperature_c: 24.0,
            calibration: [3, 3, 3, 3],
            ..Default::default()
        }
    }
    fn corrupt_nan(&mut self) {
        self.gyro_radps[2] = f64::NAN;
    }
}

impl Synth for LidarScan {
    fn synth(_i: u64) -> Self {
        let mut s = LidarScan {
            scan_duration_s: 0.1,
            range_min_m: 0.15,
            range_max_m: 12.0,
            blind_start_rad: 0.0,
            blind_width_rad: core::f32::consts::FRAC_PI_2,
            count: 720,
            ..Default::default()
        };
        for (k, p) in s.points.iter_mut().take(720).enumerate() {
            let a = k as f32 * core::f32::consts::TAU / 720.0;
            let blind = a < core::f32::consts::FRAC_PI_2;
            *p = LidarPoint {
                angle_rad: a,
                range_m: if blind { f32::INFINITY } else { 2.0 + 0.5 * (3.0 * a).sin() },
                quality: if blind { 0 } else { 47 },
                reserved: [0; 3],
            };
        }
        s
    }
    fn corrupt_nan(&mut self) {
        self.points[400].range_m = f32::NAN;
    }
}

impl Synth for RadarDetections {
    fn synth(i: u64) -> Self {
        let mut r = RadarDetections {
            mount: Pose2D { x: 0.1, y: 0.05, yaw: core::f64::consts::FRAC_PI_4 },
            fov_rad: 65f64.to_radians(),
            range_min_m: 0.1,
            range_max_m: 3.0,
            count: 1,
            ..Default::default()
        };
        r.peaks[0] = RadarPeak { distance_m: 1.0 + 0.5 * t(i).sin(), strength: 12.0 };
        r
    }
    fn corrupt_nan(&mut self) {
        self.peaks[0].distance_m = f64::NAN;
    }
}

impl Synth for StateEstimate {
    fn synth(i: u64) -> Self {
        let mut s = StateEstimate {
            pose: Pose2D { x: 0.15 * t(i), y: 0.0, yaw: 0.0 },
            velocity_world: [0.15, 0.0],
            speed_mps: 0.15,
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
            min_range_m: 1.2,
            track_count: 1,
            ..Default::default()
        };
        for d in 0..5 {
            s.covariance[d * 6] = 1e-4;
        }
        s.tracks[0] = ObstacleTrack {
            id: 1,
            last_sensor: SensorKind::Lidar.code(),
            position: [1.0, 0.0],
            radius_m: 0.1,
            range_m: 1.2,
            ..Default::default()
        };
        s
    }
    fn corrupt_nan(&mut self) {
        self.pose.x = f64::NAN;
    }
}

impl Synth for ControlCommand {
    fn signing(p: Publisher<Self>, keys: &Keys) -> Publisher<Self> {
        p.signing(keys.command)
    }
    fn sign(&mut self, keys: &Keys) {
        if let Some(k) = keys.command {
            k.sign(self);
        }
    }

    fn synth(_i: u64) -> Self {
        let mut c = ControlCommand {
            v_mps: 0.15,
            omega_radps: 0.0,
            // Set relative to now: the publisher stamps just after this.
            valid_until_ns: now_ns() + 100_000_000,
            status: SolverStatus::Solved.code(),
            predicted_len: 21,
            ..Default::default()
        };
        for k in 0..21 {
            c.predicted[k] = Pose2D { x: 0.015 * k as f64, y: 0.0, yaw: 0.0 };
        }
        c
    }
    fn corrupt_nan(&mut self) {
        self.v_mps = f64::NAN;
    }
    fn set_speed(&mut self, v_mps: f64) {
        self.v_mps = v_mps;
    }
}

impl Synth for SafetyState {
    fn signing(p: Publisher<Self>, keys: &Keys) -> Publisher<Self> {
        p.signing(keys.safety)
    }
    fn sign(&mut self, keys: &Keys) {
        if let Some(k) = keys.safety {
            k.sign(self);
        }
    }

    fn synth(_i: u64) -> Self {
        SafetyState {
            mode: SafetyMode::Run.code(),
            reason: StopReason::None.code(),
            since_ns: 1,
            input_age_ns: [u64::MAX; WATCHED_INPUTS],
            ..Default::default()
        }
    }
    fn corrupt_nan(&mut self) {
        self.mode = 0; // no float in it: an invalid code instead
    }
}

impl Synth for AppliedMotion {
    fn synth(i: u64) -> Self {
        AppliedMotion {
            v_mps: 0.15,
            wheel_left_radps: 3.0,
            wheel_right_radps: 3.0,
            command_seq: i,
            gate: GateReason::Applied.code(),
            ..Default::default()
        }
    }
    fn corrupt_nan(&mut self) {
        self.v_mps = f64::NAN;
    }
}

impl Synth for Health {
    fn synth(i: u64) -> Self {
        let mut h = Health {
            service: Producer::Test.code(),
            state: HealthState::Ok.code(),
            pid: std::process::id(),
            uptime_s: t(i),
            loop_count: i,
            ..Default::default()
        };
        h.set_last_error("synthetic");
        h
    }
    fn corrupt_nan(&mut self) {
        self.uptime_s = f64::NAN;
    }
}

impl Synth for GroundTruth {
    fn synth(i: u64) -> Self {
        let mut g = GroundTruth {
            sim_time_s: t(i),
            pose: Pose2D { x: 0.15 * t(i), y: 0.0, yaw: 0.0 },
            min_range_m: 0.9,
            obstacle_count: 1,
            ..Default::default()
        };
        g.obstacles[0] = TruthObstacle {
            id: 1,
            shape: ShapeKind::Circle.code(),
            position: [1.0, 0.0],
            size: [0.1, 0.0],
            active: 1,
            ..Default::default()
        };
        g
    }
    fn corrupt_nan(&mut self) {
        self.pose.y = f64::NAN;
    }
}
