//! `safenav-sim`: the simulator process for the multi-process stack, in real time.
//!
//! Loads a scenario, integrates the robot from the wheel speeds the base applies
//! (`safenav/base/applied`) at 200 Hz with actuator lag and slip, serves the emulated
//! devices on ptys in `--links` (`rplidar`, `bno055`, `a121`), where the unmodified drivers connect,
//! and publishes ground truth on `safenav/sim/truth` at 50 Hz (for evaluation only).
//!
//! Exit codes: 0 on SIGTERM/SIGINT or at the end of the scenario, 69 when iceoryx2 or a pty
//! is unavailable, 78 on a bad scenario file.

use clap::Parser;
use iceoryx2::prelude::*;
use ipc_types::topics::Message;
use ipc_types::{AppliedMotion, GroundTruth, Producer, now_ns};
use rand::SeedableRng;
use safenav_runtime::config;
use safenav_runtime::exit;
use safenav_runtime::ipc::{IpcError, Publisher};
use safenav_runtime::service::{CommonArgs, Exit, Runtime};
use safenav_sim::emulator::{Fault, a121, bno055, rplidar};
use safenav_sim::radar::RadarModel;
use safenav_sim::robot::{Drive, Robot};
use safenav_sim::scenario::Scenario;
use safenav_sim::sensors::Snapshot;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, RwLock};
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(name = "safenav-sim", version, about = "The simulator: world, robot, emulated devices on ptys, ground truth")]
struct Args {
    /// Scenario file (config/scenarios/*.toml).
    #[arg(long)]
    scenario: PathBuf,
    /// Folder for the devices' pty links (rplidar, bno055, a121).
    #[arg(long)]
    links: PathBuf,
    /// A device fault DEVICE:KIND@T[+D], repeatable, e.g. rplidar:unplug@20+3.
    #[arg(long = "fault")]
    faults: Vec<String>,
    #[command(flatten)]
    common: CommonArgs,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let scenario = match config::load::<Scenario>(Some(&args.scenario)) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("safenav-sim: {e}");
            return ExitCode::from(exit::CONFIG as u8);
        }
    };
    let faults = match parse_faults(&args.faults) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("safenav-sim: {e}");
            return ExitCode::from(exit::USAGE as u8);
        }
    };
    let mut rt = match Runtime::start(Producer::Sim, &args.common) {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("safenav-sim: {e}");
            return ExitCode::from(e.exit_code() as u8);
        }
    };
    let result = run(&mut rt, &scenario, &args.links, &faults);
    ExitCode::from(rt.finish(result) as u8)
}

/// `DEVICE:KIND@T[+D]` → (device, fault).
fn parse_faults(specs: &[String]) -> Result<Vec<(String, Fault)>, String> {
    specs
        .iter()
        .map(|s| {
            let (device, fault) =
                s.split_once(':').ok_or_else(|| format!("fault {s:?}: expected DEVICE:KIND@T[+D]"))?;
            if !["rplidar", "bno055", "a121"].contains(&device) {
                return Err(format!("fault {s:?}: unknown device {device:?} (rplidar, bno055, a121)"));
            }
            Ok((device.to_owned(), fault.parse()?))
        })
        .collect()
}

fn for_device(faults: &[(String, Fault)], device: &str) -> Vec<Fault> {
    faults.iter().filter(|(d, _)| d == device).map(|(_, f)| *f).collect()
}

fn run(rt: &mut Runtime, sc: &Scenario, links: &std::path::Path, faults: &[(String, Fault)]) -> Result<Exit, IpcError> {
    let io_err = |what: &str, e: std::io::Error| IpcError { what: what.into(), cause: e.to_string() };
    std::fs::create_dir_all(links).map_err(|e| io_err("creating the links folder", e))?;
    let world = sc.world();
    let params = sc.robot_params();
    let mut robot = Robot::at(sc.start_pose());
    // Scenario time is CLOCK_MONOTONIC since this instant, the clock of every stamp: one
    // read gives both (two reads apart by a preemption put the wheels' record off by it).
    let start_ns = now_ns();
    let snapshot = Arc::new(RwLock::new(Snapshot {
        robot: robot.pose,
        placed: world.placed(0.0),
        walls: world.walls.clone(),
        ..Snapshot::default()
    }));
    let stop = Arc::new(AtomicBool::new(false));
    let mut threads = Vec::new();

    // The emulated devices, each on its own thread and pty, reading the shared world.
    {
        let (snap, stop, link, faults) =
            (snapshot.clone(), stop.clone(), links.join("rplidar"), for_device(faults, "rplidar"));
        let (seed, model) = (sc.seed, sc.lidar_model());
        threads.push(
            std::thread::Builder::new()
                .name("emu-rplidar".into())
                .spawn(move || {
                    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x11da);
                    let mut measure =
                        |_t: f64, deg: f64| model.measure(&snap.read().expect("snapshot lock"), deg, &mut rng);
                    let clock = move || now_ns().saturating_sub(start_ns) as f64 / 1e9;
                    let stopped = || stop.load(Ordering::Relaxed);
                    rplidar::run(&link, rplidar::RplidarConfig::default(), &faults, &clock, &mut measure, &stopped)
                })
                .map_err(|e| io_err("starting the rplidar emulator", e))?,
        );
    }
    {
        let (snap, stop, link, faults) =
            (snapshot.clone(), stop.clone(), links.join("bno055"), for_device(faults, "bno055"));
        let (seed, mut model) = (sc.seed, sc.imu_model());
        threads.push(
            std::thread::Builder::new()
                .name("emu-bno055".into())
                .spawn(move || {
                    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0xb055);
                    let mut reading =
                        |_t: f64, dt: f64| model.measure(&snap.read().expect("snapshot lock"), dt, &mut rng);
                    let clock = move || now_ns().saturating_sub(start_ns) as f64 / 1e9;
                    let stopped = || stop.load(Ordering::Relaxed);
                    bno055::run(&link, bno055::Bno055Config::default(), &faults, &clock, &mut reading, &stopped)
                })
                .map_err(|e| io_err("starting the bno055 emulator", e))?,
        );
    }

    {
        let (snap, stop, link, faults) =
            (snapshot.clone(), stop.clone(), links.join("a121"), for_device(faults, "a121"));
        // The sensor sees beyond the driver's window (9.6 m unambiguous at 15.6 MHz).
        let (seed, model) = (sc.seed, RadarModel { range_max_m: 7.0, ..sc.radar_model() });
        threads.push(
            std::thread::Builder::new()
                .name("emu-a121".into())
                .spawn(move || {
                    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0xa121);
                    let mut targets = |_t: f64| model.measure(&snap.read().expect("snapshot lock"), &mut rng);
                    let clock = move || now_ns().saturating_sub(start_ns) as f64 / 1e9;
                    let stopped = || stop.load(Ordering::Relaxed);
                    a121::run(&link, a121::A121Config::default(), &faults, &clock, &mut targets, &stopped)
                })
                .map_err(|e| io_err("starting the a121 emulator", e))?,
        );
    }

    let applied = rt.ipc().subscriber::<AppliedMotion>()?;
    let mut truth = rt.ipc().publisher::<GroundTruth>(Producer::Sim)?;
    let ws = rt.ipc().waitset()?;
    let tick = ws
        .attach_interval(Duration::from_millis(5))
        .map_err(|e| IpcError { what: "attaching the physics tick".into(), cause: format!("{e:?}") })?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(sc.seed);
    let mut wheels = [0.0f64; 2];
    let mut wheels_at = 0.0f64;
    // The command behind `wheels`, and what the wheels were driven to since the last truth.
    let mut wheels_command = 0u64;
    let mut drive = Drive::default();
    let mut pending: Vec<AppliedMotion> = Vec::with_capacity(AppliedMotion::QOS.buffer);
    let mut last_t = 0.0f64;
    let mut last_applied_seq = None::<u64>;
    let mut ticks = 0u64;
    rt.ready();
    tracing::info!(scenario = sc.name, links = %links.display(), "simulator running");
    let duration = sc.duration_s;
    let result = rt.run(&ws, None, |wake, stats| {
        if !wake.has_event_from(&tick) {
            return CallbackProgression::Continue;
        }
        let t_ns = now_ns();
        let t = t_ns.saturating_sub(start_ns) as f64 / 1e9;
        // Sim time `at` on the stamps' clock.
        let ns_at = |at: f64| start_ns + (at.max(0.0) * 1e9) as u64;
        // A motor controller stops by itself when commands stop coming.
        let target = |wheels, at: f64, now: f64| if now - at > params.command_timeout_s { [0.0; 2] } else { wheels };
        // Every applied motion since the last step, in order: a physics step late on a
        // loaded machine must not skip a zero the base applied in between (taking only the
        // latest drove the wheels on the command before it, up to 29 ms past its validity).
        pending.clear();
        match applied.receive_each(|a| pending.push(*a)) {
            Ok(r) => stats.count(&r),
            Err(e) => stats.error(e.to_string()),
        }
        for a in &pending {
            // A gap in the base's seq: applied motions this simulator never saw (its buffer
            // overran while it was not scheduled), so its wheels ran on an older target than
            // the base had applied. Counted in its health (counters[0]) for the report.
            // (A restarted base counts from 1 again.)
            if let Some(s) = last_applied_seq.filter(|&s| a.header.seq > s + 1) {
                let lost = a.header.seq - s - 1;
                stats.counters[0] += lost;
                tracing::warn!(
                    lost,
                    seq = a.header.seq,
                    "the simulator lost applied motions: its wheels ran behind the base"
                );
            }
            last_applied_seq = Some(a.header.seq);
            // The wheels had the old speeds until the base applied the new ones (its stamp,
            // on the same monotonic clock), and the new ones since.
            let ago = t_ns.saturating_sub(a.header.stamp_ns) as f64 / 1e9;
            let applied_at = (t - ago).clamp(last_t, t);
            let held = target(wheels, wheels_at, applied_at);
            robot.step(&params, held, applied_at - last_t, &mut rng);
            drive.held(held, wheels_command, ns_at(applied_at));
            last_t = applied_at;
            wheels = [a.wheel_left_radps, a.wheel_right_radps];
            wheels_command = a.command_stamp_ns;
            wheels_at = applied_at;
        }
        let held = target(wheels, wheels_at, t);
        robot.step(&params, held, t - last_t, &mut rng);
        drive.held(held, wheels_command, t_ns);
        last_t = t;
        let placed = world.placed(t);
        {
            let mut s = snapshot.write().expect("snapshot lock");
            s.t = t;
            s.robot = robot.pose;
            s.v_mps = robot.v_mps;
            s.accel_mps2 = robot.accel_mps2;
            s.omega_radps = robot.omega_radps;
            s.placed = placed.clone();
        }
        ticks += 1;
        if ticks.is_multiple_of(4) {
            publish_truth(&mut truth, t, &robot, drive.take(), &placed, stats);
        }
        if t > duration {
            tracing::info!("scenario time is up ({duration} s)");
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    stop.store(true, Ordering::Relaxed);
    for t in threads {
        match t.join() {
            Ok(Err(e)) => tracing::error!("emulator: {e}"),
            Err(_) => tracing::error!("an emulator thread panicked"),
            Ok(Ok(())) => {}
        }
    }
    result
}

fn publish_truth(
    truth: &mut Publisher<GroundTruth>,
    t: f64,
    robot: &Robot,
    drive: Drive,
    placed: &[safenav_sim::world::Placed],
    stats: &mut safenav_runtime::service::Stats,
) {
    let result = truth.publish_with(|g| {
        safenav_sim::truth::fill(g, t, robot, drive, placed);
        g.header.source_stamp_ns = now_ns();
    });
    match result {
        Ok(_) => stats.messages_out += 1,
        Err(e) => stats.error(e.to_string()),
    }
}
