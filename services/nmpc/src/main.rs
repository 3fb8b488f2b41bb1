//! `safenav-nmpc`: see the crate documentation (`lib.rs`) for behaviour and config.

use clap::Parser;
use iceoryx2::prelude::*;
use ipc_types::{ControlCommand, HealthState, MAX_TRACKS, Producer, SolverStatus, StateEstimate, now_ns};
use safenav_nmpc::service::{Counters, StatusLog, control_step, fill_command};
use safenav_nmpc::{Controller, NmpcConfig};
use safenav_runtime::ipc::IpcError;
use safenav_runtime::service::{CommonArgs, Exit, Runtime, start_service};
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "safenav-nmpc",
    version,
    about = "Solves the collision-avoidance NMPC every period and publishes the command"
)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let (cfg, mut rt) = match start_service::<NmpcConfig>("safenav-nmpc", Producer::Nmpc, &args.common) {
        Ok(started) => started,
        Err(code) => return code,
    };
    let result = run(&mut rt, cfg);
    ExitCode::from(rt.finish(result) as u8)
}

fn attach(e: impl std::fmt::Debug) -> IpcError {
    IpcError { what: "attaching to the WaitSet".into(), cause: format!("{e:?}") }
}

fn run(rt: &mut Runtime, cfg: NmpcConfig) -> Result<Exit, IpcError> {
    let period = Duration::from_millis(cfg.control_loop.period_ms);
    let valid_ns = cfg.control_loop.command_valid_ms * 1_000_000;
    let states = rt.ipc().subscriber::<StateEstimate>()?;
    let mut commands = rt.ipc().publisher::<ControlCommand>(Producer::Nmpc)?.signing(rt.control_key("command"));
    let ws = rt.ipc().waitset()?;
    let state_guard = ws.attach_notification(states.listener()).map_err(attach)?;
    let tick = ws.attach_interval(period).map_err(attach)?;

    let goal = cfg.goal();
    let mut ctl = Controller::new(cfg);
    let mut latest: Option<StateEstimate> = None;
    let mut obstacles = Vec::with_capacity(MAX_TRACKS);
    let mut counters = Counters::default();
    let mut status_log = StatusLog::default();
    let mut last_publish_ns: Option<u64> = None;
    rt.ready();
    tracing::info!(
        period_ms = period.as_millis() as u64,
        goal = ?(goal.x, goal.y, goal.theta),
        "nmpc running; commands are stops until a fresh estimate arrives"
    );

    rt.run(&ws, None, |wake, stats| {
        if wake.has_event_from(&state_guard) {
            match states.receive_latest() {
                Ok((msg, r)) => {
                    stats.count(&r);
                    if let Some(m) = msg {
                        latest = Some(m);
                    }
                    if r.publisher_died {
                        tracing::warn!("the estimate publisher died");
                    }
                }
                Err(e) => {
                    tracing::error!("receiving the estimate: {e}");
                    stats.error(e.to_string());
                }
            }
        }
        if !wake.has_event_from(&tick) {
            return CallbackProgression::Continue;
        }
        let cmd = control_step(&mut ctl, latest.as_ref(), now_ns(), &mut obstacles);
        counters.count(cmd.status);
        status_log.step(&cmd, ctl.predicted(), obstacles.len());
        let predicted = ctl.predicted();
        let est = latest.as_ref();
        let sent = commands.publish_with(|m| fill_command(m, &cmd, predicted, est, now_ns() + valid_ns));
        match sent {
            Ok(stamp) => {
                stats.messages_out += 1;
                if let Some(prev) = last_publish_ns
                    && stamp.saturating_sub(prev) > valid_ns
                {
                    counters.overruns += 1;
                    tracing::warn!(gap_ms = (stamp - prev) as f64 / 1e6, "command later than its deadline");
                }
                last_publish_ns = Some(stamp);
            }
            Err(e) => {
                tracing::error!("publishing the command: {e}");
                stats.error(e.to_string());
            }
        }
        stats.counters = counters.as_array();
        stats.state = Some(match cmd.status {
            SolverStatus::Solved | SolverStatus::Acceptable | SolverStatus::GoalReached => HealthState::Ok,
            _ => HealthState::Degraded,
        });
        CallbackProgression::Continue
    })
}
