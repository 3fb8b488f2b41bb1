//! `safenav run --fast`: the same simulator models, LiDAR assembler (sector filter), EKF,
//! NMPC, watchdog logic and motion gate as the multi-process stack, stepped in one process
//! on simulated time. What it leaves out is the transport: no ptys and wire protocols
//! (the LiDAR's samples still go through the driver's revolution assembler; IMU readings
//! and radar targets become messages directly), no iceoryx2, no scheduling jitter.
//!
//! Rates as live: physics 200 Hz, IMU 100 Hz, LiDAR 5.5 rev/s at 2 kHz samples, radar
//! 20 Hz, estimate on every scan and at 20 Hz, NMPC every 100 ms, watchdog verdict and
//! applied motion every 20 ms and on every command, truth 50 Hz. Stamps are simulated
//! nanoseconds (+1 s, so no message is stamped 0).

use crate::record::Record;
use crate::run::Outcome;
use ipc_types::{
    ControlCommand, GroundTruth, Header, Health, ImuSample, Producer, SafetyState, StateEstimate, WatchedInput,
};
use rand::SeedableRng;
use rand::rngs::StdRng;
use safenav_a121::detector::Peak;
use safenav_base::{BaseConfig, Inputs as GateInputs, applied_message, gate};
use safenav_ekf::config::EkfConfig;
use safenav_ekf::estimator::Estimator;
use safenav_nmpc::config::NmpcConfig;
use safenav_nmpc::controller::Controller;
use safenav_nmpc::service::{StatusLog, control_step, fill_command};
use safenav_rplidar::scan::Assembler;
use safenav_sim::emulator::rplidar::{RplidarConfig as LidarDeviceConfig, standard_node};
use safenav_sim::robot::{Drive, Robot};
use safenav_sim::scenario::Scenario;
use safenav_sim::sensors::Snapshot;
use safenav_watchdog::{Watchdog, WatchdogConfig};

const PHYSICS_DT_NS: u64 = 5_000_000;
const MS: u64 = 1_000_000;
const EPOCH_NS: u64 = 1_000_000_000;

fn ns(t_s: f64) -> u64 {
    EPOCH_NS + (t_s * 1e9).round() as u64
}

/// Sequence numbers per producer: what a publisher would fill in.
struct Stamper {
    seq: u64,
    producer: Producer,
}

impl Stamper {
    fn new(producer: Producer) -> Self {
        Self { seq: 0, producer }
    }

    fn header(&mut self, stamp_ns: u64, source_ns: u64) -> Header {
        self.seq += 1;
        Header {
            seq: self.seq,
            stamp_ns,
            source_stamp_ns: source_ns,
            trigger_stamp_ns: 0,
            producer: self.producer.code(),
            ..Header::default()
        }
    }
}

/// The watchdog's health message: the report reads its stop and deadline counters.
fn watchdog_health(stamper: &mut Stamper, now: u64, wd: &Watchdog) -> Health {
    Health {
        header: stamper.header(now, 0),
        service: Producer::Watchdog.code(),
        counters: wd.counters,
        ..Health::default()
    }
}

/// The services' configurations for one fast run.
pub struct Configs {
    pub ekf: EkfConfig,
    pub nmpc: NmpcConfig,
    pub watchdog: WatchdogConfig,
    pub base: BaseConfig,
}

impl Configs {
    /// The shipped defaults, with start, goal and workspace from the scenario, as
    /// `safenav run` writes them for the services.
    pub fn for_scenario(sc: &Scenario) -> Result<Self, String> {
        let nmpc = safenav_runtime::config::parse::<NmpcConfig>(
            &crate::nmpc_config::for_scenario(sc),
            std::path::Path::new("nmpc.toml (from the scenario)"),
        )
        .map_err(|e| e.to_string())?;
        // On simulated time the solver's wall-clock cap models nothing and would make the
        // run depend on the machine (under qemu it cut every solve short): only the
        // iteration cap bounds a solve here, so a fast run is the same everywhere.
        let mut nmpc = nmpc;
        nmpc.solver.time_limit_ms = 60_000;
        let ekf: EkfConfig = safenav_runtime::config::parse(
            &crate::run::sim_ekf_toml(sc),
            std::path::Path::new("(simulated base) ekf.toml"),
        )
        .map_err(|e| e.to_string())?;
        Ok(Self { ekf, nmpc, watchdog: WatchdogConfig::default(), base: BaseConfig::default() })
    }
}

/// Runs `sc` for at most `limit_s` simulated seconds, or until the goal is reached.
pub fn simulate(sc: &Scenario, cfg: Configs, limit_s: f64, progress: impl FnMut(f64, &Record)) -> (Record, Outcome) {
    simulate_until(sc, cfg, limit_s, progress, || false)
}

/// [`simulate`], ending early (`interrupted`) once `stop` says so: asked every simulated
/// 100 ms, a few ms of wall time.
pub fn simulate_until(
    sc: &Scenario,
    cfg: Configs,
    limit_s: f64,
    mut progress: impl FnMut(f64, &Record),
    stop: impl Fn() -> bool,
) -> (Record, Outcome) {
    let wall = std::time::Instant::now();
    let world = sc.world();
    let params = sc.robot_params();
    let mut robot = Robot::at(sc.start_pose());
    let mut snap =
        Snapshot { robot: robot.pose, placed: world.placed(0.0), walls: world.walls.clone(), ..Default::default() };
    // The same seeds as the live simulator's devices.
    let mut rng_physics = StdRng::seed_from_u64(sc.seed);
    let mut rng_lidar = StdRng::seed_from_u64(sc.seed ^ 0x11da);
    let mut rng_imu = StdRng::seed_from_u64(sc.seed ^ 0xb055);
    let mut rng_radar = StdRng::seed_from_u64(sc.seed ^ 0xa121);

    let lidar_model = sc.lidar_model();
    let lidar_device = LidarDeviceConfig::default();
    let sample_s = lidar_device.sample_rate.standard_us as f64 * 1e-6;
    let step_deg = 360.0 * lidar_device.scan_hz * sample_s;
    let (mut lidar_angle, mut lidar_next_s) = (0.0f64, 0.0f64);
    let mut assembler = Assembler::new(sc.lidar_driver());
    let mut imu_model = sc.imu_model();
    let radar_model = sc.radar_model();
    let radar_driver = sc.radar_driver();

    let goal = sc.goal.waypoints.last().copied().unwrap_or([sc.robot.start[0], sc.robot.start[1]]);
    let mut est = Estimator::new(cfg.ekf, EPOCH_NS);
    let mut ctl = Controller::new(cfg.nmpc);
    let mut wd = Watchdog::new(cfg.watchdog, EPOCH_NS);
    let base_cfg = cfg.base;
    let mut gate_in = GateInputs::default();
    let mut obstacles = Vec::new();
    let mut latest_estimate: Option<StateEstimate> = None;
    let mut last_motion = None;
    // The wheel speeds the base set at the previous step: they drive the physics up to now.
    let mut wheels = [0.0f64; 2];
    // The command behind `wheels`, and what the wheels were driven to since the last truth.
    let mut wheels_command = 0u64;
    let mut drive = Drive::default();

    let (mut s_imu, mut s_lidar, mut s_radar, mut s_est) = (
        Stamper::new(Producer::Imu),
        Stamper::new(Producer::Lidar),
        Stamper::new(Producer::Radar),
        Stamper::new(Producer::Ekf),
    );
    let (mut s_cmd, mut s_safety, mut s_applied, mut s_truth, mut s_health) = (
        Stamper::new(Producer::Nmpc),
        Stamper::new(Producer::Watchdog),
        Stamper::new(Producer::Base),
        Stamper::new(Producer::Sim),
        Stamper::new(Producer::Watchdog),
    );
    let mut rec = Record::default();
    let mut reached = None;
    let mut interrupted = false;
    let mut tick: u64 = 0;
    let mut status_log = StatusLog::default();
    loop {
        let now = EPOCH_NS + tick * PHYSICS_DT_NS;
        let t = (now - EPOCH_NS) as f64 / 1e9;
        let ms = tick * 5; // simulated milliseconds
        // What the cores log in this step carries its simulated time (`logs/` of a fast run).
        let _step = tracing::info_span!("sim", t = format_args!("{t:.3}")).entered();

        // Physics up to now, on what the base decided a step ago: everything stamped `now`
        // (truth, sensors) sees the robot at `now`, and a command applied now moves the
        // wheels from now on, as it does on the robot.
        if tick > 0 {
            robot.step(&params, wheels, PHYSICS_DT_NS as f64 / 1e9, &mut rng_physics);
            drive.held(wheels, wheels_command, now);
        }
        snap.t = t;
        snap.robot = robot.pose;
        snap.v_mps = robot.v_mps;
        snap.accel_mps2 = robot.accel_mps2;
        snap.omega_radps = robot.omega_radps;
        snap.placed = world.placed(t);

        // The controller, every 100 ms on the latest estimate.
        let mut verdict_due = ms.is_multiple_of(20);
        if ms.is_multiple_of(100) {
            let cmd = control_step(&mut ctl, latest_estimate.as_ref(), now, &mut obstacles);
            status_log.step(&cmd, ctl.predicted(), obstacles.len());
            let mut msg = ControlCommand::default();
            fill_command(&mut msg, &cmd, ctl.predicted(), latest_estimate.as_ref(), now + 100 * MS);
            msg.header = Header {
                source_stamp_ns: msg.header.source_stamp_ns,
                trigger_stamp_ns: msg.header.trigger_stamp_ns,
                ..s_cmd.header(now, 0)
            };
            wd.on_command(&msg, now);
            gate_in.command = Some(msg);
            gate_in.command_rejected = false;
            rec.commands.push(msg);
            verdict_due = true;
        }
        if verdict_due {
            // The WaitSet deadline, in simulated time.
            if let Some(c) = gate_in.command
                && now.saturating_sub(c.header.stamp_ns) > wd.config().command.late_limit_ns()
            {
                wd.on_deadline_missed();
            }
            wd.evaluate(now);
            let mut s: SafetyState = wd.safety_state(now);
            s.header = s_safety.header(now, 0);
            gate_in.safety = Some((s, now));
            rec.safety.push(s);
        }
        if ms.is_multiple_of(1000) {
            rec.health.push(watchdog_health(&mut s_health, now, &wd));
            progress(t, &rec);
        }

        // The base: the gate's decision drives the wheels; the motor controller's own
        // timeout is moot here (the gate runs every step).
        let motion = gate(&base_cfg, &gate_in, now);
        let first_of = gate_in.command.filter(|c| {
            c.header.seq == motion.command_seq && last_motion.is_none_or(|(_, _, seq)| seq != motion.command_seq)
        });
        let mut a = applied_message(&base_cfg, &motion, first_of.as_ref());
        wheels = [a.wheel_left_radps, a.wheel_right_radps];
        wheels_command = a.command_stamp_ns;
        if ms.is_multiple_of(20) || last_motion != Some((motion.v_mps, motion.omega_radps, motion.command_seq)) {
            last_motion = Some((motion.v_mps, motion.omega_radps, motion.command_seq));
            a.header = Header {
                source_stamp_ns: a.header.source_stamp_ns,
                trigger_stamp_ns: a.header.trigger_stamp_ns,
                ..s_applied.header(now, 0)
            };
            est.on_applied(&a);
            rec.applied.push(a);
        }

        // Truth at 50 Hz, and at the moment the goal is reached, so that the record shows it.
        let at_goal =
            (robot.pose.x - goal[0]).hypot(robot.pose.y - goal[1]) < sc.goal.tolerance_m && robot.v_mps.abs() < 0.02;
        if ms.is_multiple_of(20) || at_goal {
            let mut g = GroundTruth { header: s_truth.header(now, now), ..GroundTruth::default() };
            safenav_sim::truth::fill(&mut g, t, &robot, drive.take(), &snap.placed);
            rec.truth.push(g);
        }

        // Sensors, in their own rhythm; each message processed as it "arrives".
        let mut publish_estimate = ms.is_multiple_of(50);
        while lidar_next_s <= t {
            let range = lidar_model.measure(&snap, lidar_angle, &mut rng_lidar);
            let node = standard_node(lidar_angle, range, step_deg);
            if let Some(mut scan) = assembler.push(&node, ns(lidar_next_s)) {
                let acquired = scan.header.source_stamp_ns;
                scan.header = s_lidar.header(now, acquired);
                est.on_lidar(&scan);
                wd.on_sensor(WatchedInput::Lidar, now);
                rec.push_scan(&scan);
                publish_estimate = true;
            }
            lidar_next_s += sample_s;
            lidar_angle += step_deg;
            if lidar_angle >= 360.0 {
                lidar_angle -= 360.0;
            }
        }
        if ms.is_multiple_of(10) {
            let r = imu_model.measure(&snap, 0.01, &mut rng_imu);
            let s = ImuSample {
                header: s_imu.header(now, now),
                accel_mps2: r.accel_mps2,
                linear_accel_mps2: r.linear_accel_mps2,
                gyro_radps: r.gyro_radps,
                mag_tesla: r.mag_tesla,
                orientation_wxyz: r.quaternion,
                temperature_c: r.temperature_c,
                calibration: [3; 4],
                reserved: [0; 4],
            };
            est.on_imu(&s);
            rec.imu.push(s);
            wd.on_sensor(WatchedInput::Imu, now);
        }
        if ms.is_multiple_of(50) {
            // The detector's peaks, strongest first, as the driver would find them.
            let mut peaks: Vec<Peak> = radar_model
                .measure(&snap, &mut rng_radar)
                .into_iter()
                .map(|t| Peak { distance_m: t.distance_m, strength: t.amplitude / 100.0, amplitude: t.amplitude })
                .collect();
            peaks.sort_by(|a, b| b.amplitude.total_cmp(&a.amplitude));
            let mut d = radar_driver.detections(&peaks, now);
            d.header = s_radar.header(now, now);
            est.on_radar(&d);
            rec.radar.push(d);
            wd.on_sensor(WatchedInput::Radar, now);
        }
        if publish_estimate {
            let mut m = StateEstimate::default();
            est.fill(&mut m, now);
            m.header = Header { source_stamp_ns: m.header.source_stamp_ns, ..s_est.header(now, 0) };
            wd.on_estimate(&m);
            rec.states.push(m);
            latest_estimate = Some(m);
        }

        if at_goal {
            reached = Some(t);
        }
        if at_goal || t >= limit_s {
            break;
        }
        if ms.is_multiple_of(100) && stop() {
            interrupted = true;
            break;
        }
        tick += 1;
    }
    // The last counters, for the report.
    rec.health.push(watchdog_health(&mut s_health, EPOCH_NS + tick * PHYSICS_DT_NS, &wd));
    let outcome = Outcome {
        reached: reached.is_some(),
        time_to_goal_s: reached,
        interrupted,
        duration_s: wall.elapsed().as_secs_f64(),
    };
    (rec, outcome)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(name: &str) -> Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../config/scenarios/{name}.toml"));
        safenav_runtime::config::load(Some(&path)).expect("shipped scenario parses")
    }

    #[test]
    fn fast_mode_is_deterministic() {
        let sc = scenario("experiment");
        let run = || simulate(&sc, Configs::for_scenario(&sc).unwrap(), 20.0, |_, _| {}).0;
        let (a, b) = (run(), run());
        let poses = |r: &Record| r.truth.iter().map(|t| (t.pose.x, t.pose.y)).collect::<Vec<_>>();
        assert_eq!(poses(&a), poses(&b));
    }

    /// Everything stamped t describes the robot at t: a command applied at t moves the
    /// wheels from t on, so the truth of that stamp is still at rest and the next is not.
    /// (Physics had run one step ahead of its stamp: the EKF saw the base answer 5 ms
    /// before the command, worth 12 in the yaw rate's NEES during turns.)
    #[test]
    fn a_command_moves_the_robot_after_its_own_stamp() {
        let sc = scenario("experiment");
        let (rec, _) = simulate(&sc, Configs::for_scenario(&sc).unwrap(), 3.0, |_, _| {});
        let first =
            rec.applied.iter().find(|a| a.v_mps != 0.0 || a.omega_radps != 0.0).expect("the robot is told to move");
        let at = first.header.stamp_ns;
        let truth_at = rec.truth.iter().find(|t| t.header.stamp_ns == at).expect("truth at the command's stamp");
        assert_eq!((truth_at.speed_mps, truth_at.yaw_rate_radps), (0.0, 0.0), "moved before its command");
        let next = rec.truth.iter().find(|t| t.header.stamp_ns > at).expect("truth after it");
        assert!(next.speed_mps > 0.0 || next.yaw_rate_radps != 0.0, "the command moved nothing");
    }
}
