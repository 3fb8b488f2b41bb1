//! `safenav replay RUN_DIR`: the EKF and the NMPC run again, in this process, on the
//! sensor messages a run recorded (IMU, LiDAR, radar, and the motion the base applied),
//! and the run's report is made again from their output against the recorded ground
//! truth. The robot's path is the recorded one: a replay is open loop, so it measures the
//! estimator and what the controller would have commanded, not a new drive.
//!
//! Events are taken in stamp order; what shares a stamp goes in the order fast mode
//! handles it within a step (command, applied motion, LiDAR, IMU, radar, estimate), so
//! that the replay of a fast run reproduces it exactly. The estimator publishes at the
//! recorded estimates' stamps and the controller runs at the recorded commands' stamps,
//! so each replayed message has a recorded twin to compare with. No clock is read: two
//! replays of one recording are identical.

use crate::fast::Configs;
use crate::record::Record;
use crate::recording::Recorded;
use crate::run::Outcome;
use ipc_types::{ControlCommand, StateEstimate};
use safenav_ekf::estimator::Estimator;
use safenav_nmpc::controller::Controller;
use safenav_nmpc::service::{control_step, fill_command};
use safenav_runtime::exit;
use safenav_sim::scenario::Scenario;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// A run folder written by `safenav run` (live or --fast): its recording.mcap and
    /// scenario.toml.
    pub run_dir: PathBuf,
    /// Where the replay's report goes (default: RUN_DIR/replay).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print report.json to stdout instead of report.md.
    #[arg(long)]
    pub json: bool,
}

const MS: u64 = 1_000_000;

/// The replayed run: the record the report is made from (recorded truth, safety, applied
/// motion; replayed estimates and commands), and how the replay compares with the run.
pub struct Replayed {
    pub record: Record,
    pub agreement: Value,
}

#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Event {
    Command(usize),
    Applied(usize),
    Lidar(usize),
    Imu(usize),
    Radar(usize),
    Estimate(usize),
}

pub fn replay_recorded(sc: &Scenario, rec: &Recorded) -> Result<Replayed, String> {
    let cfg = Configs::for_scenario(sc)?;
    let stamp = |e: &Event| match *e {
        Event::Command(i) => rec.command[i].msg.header.stamp_ns,
        Event::Applied(i) => rec.applied[i].msg.header.stamp_ns,
        Event::Lidar(i) => rec.lidar[i].msg.header.stamp_ns,
        Event::Imu(i) => rec.imu[i].msg.header.stamp_ns,
        Event::Radar(i) => rec.radar[i].msg.header.stamp_ns,
        Event::Estimate(i) => rec.state[i].msg.header.stamp_ns,
    };
    let mut events: Vec<Event> = (0..rec.command.len())
        .map(Event::Command)
        .chain((0..rec.applied.len()).map(Event::Applied))
        .chain((0..rec.lidar.len()).map(Event::Lidar))
        .chain((0..rec.imu.len()).map(Event::Imu))
        .chain((0..rec.radar.len()).map(Event::Radar))
        .chain((0..rec.state.len()).map(Event::Estimate))
        .collect();
    // Stamp first, then the event kind's place in a fast-mode step (the enum's order),
    // then arrival.
    events.sort_by_key(|e| (stamp(e), *e));
    let first = events.first().map_or(0, stamp);
    let mut est = Estimator::new(cfg.ekf, first.saturating_sub(1_000 * MS));
    let mut ctl = Controller::new(cfg.nmpc);
    let mut obstacles = Vec::new();
    let mut latest: Option<StateEstimate> = None;
    let mut out = rec.to_record();
    out.states.clear();
    out.commands.clear();
    for e in &events {
        match *e {
            Event::Imu(i) => est.on_imu(&rec.imu[i].msg),
            Event::Lidar(i) => est.on_lidar(&rec.lidar[i].msg),
            Event::Radar(i) => est.on_radar(&rec.radar[i].msg),
            Event::Applied(i) => est.on_applied(&rec.applied[i].msg),
            Event::Estimate(i) => {
                let twin = &rec.state[i].msg;
                let mut m = StateEstimate::default();
                est.fill(&mut m, twin.header.stamp_ns);
                m.header = ipc_types::Header { source_stamp_ns: m.header.source_stamp_ns, ..twin.header };
                out.states.push(m);
                latest = Some(m);
            }
            Event::Command(i) => {
                let twin = &rec.command[i].msg;
                let now = twin.header.stamp_ns;
                let cmd = control_step(&mut ctl, latest.as_ref(), now, &mut obstacles);
                let mut m = ControlCommand::default();
                fill_command(&mut m, &cmd, ctl.predicted(), latest.as_ref(), now + 100 * MS);
                m.header = ipc_types::Header {
                    source_stamp_ns: m.header.source_stamp_ns,
                    trigger_stamp_ns: m.header.trigger_stamp_ns,
                    ..twin.header
                };
                out.commands.push(m);
            }
        }
    }
    Ok(Replayed { agreement: agreement(rec, &out), record: out })
}

/// How the replayed estimates and commands differ from their recorded twins.
fn agreement(rec: &Recorded, out: &Record) -> Value {
    let stats = |v: Vec<f64>| match crate::evaluate::error_stats(&v) {
        Some(e) => json!({"mean": e.mean, "max": e.max, "count": e.count}),
        None => json!({"mean": 0.0, "max": 0.0, "count": 0}),
    };
    let pose: Vec<f64> = rec
        .state
        .iter()
        .zip(&out.states)
        .map(|(a, b)| (a.msg.pose.x - b.pose.x).hypot(a.msg.pose.y - b.pose.y))
        .collect();
    let (mut dv, mut dw, mut same_status) = (Vec::new(), Vec::new(), 0usize);
    for (a, b) in rec.command.iter().zip(&out.commands) {
        dv.push((a.msg.v_mps - b.v_mps).abs());
        dw.push((a.msg.omega_radps - b.omega_radps).abs());
        same_status += usize::from(a.msg.status == b.status);
    }
    json!({
        "estimate_position_difference_m": stats(pose),
        "command_v_difference_mps": stats(dv),
        "command_omega_difference_radps": stats(dw),
        "commands_with_the_same_status": same_status,
        "commands": out.commands.len(),
    })
}

/// The goal as the recorded ground truth saw it: the first time the robot stood within
/// the tolerance of the last waypoint.
fn outcome_of(sc: &Scenario, rec: &Record) -> Outcome {
    let goal = sc.goal.waypoints.last().copied().unwrap_or([sc.robot.start[0], sc.robot.start[1]]);
    let at = rec
        .truth
        .iter()
        .find(|t| (t.pose.x - goal[0]).hypot(t.pose.y - goal[1]) < sc.goal.tolerance_m && t.speed_mps.abs() < 0.02);
    Outcome {
        reached: at.is_some(),
        time_to_goal_s: at.map(|t| rec.secs(t.header.stamp_ns)),
        interrupted: false,
        duration_s: 0.0,
    }
}

pub fn run(args: &ReplayArgs) -> Result<i32, Box<dyn std::error::Error>> {
    let sc_path = args.run_dir.join("scenario.toml");
    let sc: Scenario = match safenav_runtime::config::load(Some(&sc_path)) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("safenav replay: {e}");
            return Ok(exit::CONFIG);
        }
    };
    let recorded = match crate::recording::read(&args.run_dir.join("recording.mcap")) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("safenav replay: {e}");
            return Ok(exit::DATA);
        }
    };
    if recorded.imu.is_empty() || recorded.command.is_empty() {
        eprintln!(
            "safenav replay: {} holds no IMU samples or no commands: nothing to replay",
            args.run_dir.join("recording.mcap").display()
        );
        return Ok(exit::DATA);
    }
    let started = std::time::Instant::now();
    let replayed = match replay_recorded(&sc, &recorded) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("safenav replay: {e}");
            return Ok(exit::CONFIG);
        }
    };
    let mut outcome = outcome_of(&sc, &replayed.record);
    outcome.duration_s = started.elapsed().as_secs_f64();
    let out = args.out.clone().unwrap_or_else(|| args.run_dir.join("replay"));
    crate::output::create_dir(&out)?;
    let mut report = crate::run::build_report(&sc, &replayed.record, &outcome, &Default::default(), &[]);
    report["replay_of"] = json!(args.run_dir.display().to_string());
    report["agreement_with_the_run"] = replayed.agreement;
    report["plots"] = crate::plots::for_report(&sc, &replayed.record, &out);
    crate::run::write_report(&out, &report)?;
    crate::run::print_report(args.json, &out, &report)?;
    Ok(exit::OK)
}

/// Where a run folder keeps the scenario it ran, for replay.
pub fn save_scenario(from: &Path, run_dir: &Path) -> Result<(), crate::output::OutputError> {
    crate::output::copy(from, &run_dir.join("scenario.toml"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fast run, recorded and read back, replays to the same estimates exactly and the
    /// same commands (to float rounding in the solver's warm start), twice alike.
    #[test]
    fn a_recorded_fast_run_replays_to_itself_deterministically() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios/experiment.toml");
        let sc: Scenario = safenav_runtime::config::load(Some(&path)).unwrap();
        let (rec, _) = crate::fast::simulate(&sc, Configs::for_scenario(&sc).unwrap(), 20.0, |_, _| {});
        let dir = std::env::temp_dir().join(format!("safenav-replay-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("recording.mcap");
        crate::recording::write_record(&rec, &file).unwrap();
        let recorded = crate::recording::read(&file).unwrap();
        std::fs::remove_dir_all(&dir).ok();
        let a = replay_recorded(&sc, &recorded).unwrap();
        let b = replay_recorded(&sc, &recorded).unwrap();
        assert_eq!(a.agreement, b.agreement);
        let poses = |r: &Record| r.states.iter().map(|s| (s.pose.x, s.pose.y, s.pose.yaw)).collect::<Vec<_>>();
        assert_eq!(poses(&a.record), poses(&b.record));
        assert_eq!(poses(&a.record), poses(&rec), "the replayed estimates are the run's");
        assert_eq!(a.record.commands.len(), rec.commands.len());
        let g = &a.agreement;
        assert!(g["command_v_difference_mps"]["max"].as_f64().unwrap() < 1e-6, "{g}");
        assert!(g["command_omega_difference_radps"]["max"].as_f64().unwrap() < 1e-6, "{g}");
        assert_eq!(g["commands_with_the_same_status"], g["commands"]);
    }
}
