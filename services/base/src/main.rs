//! `safenav-base`: see the crate documentation (`lib.rs`) for behaviour and config.

use clap::Parser;
use iceoryx2::prelude::*;
use ipc_types::{AppliedMotion, ControlCommand, GateReason, Producer, SafetyState, now_ns};
use safenav_base::{BaseConfig, Inputs, Motion, MotorBackend, applied_message, backend, gate};
use safenav_runtime::ipc::{IpcError, Publisher};
use safenav_runtime::service::{CommonArgs, Exit, Runtime, Stats, Timer, start_service};
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "safenav-base",
    version,
    about = "The motion gate: applies a command only when it is valid, fresh and the watchdog says run"
)]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let (cfg, mut rt) = match start_service::<BaseConfig>("safenav-base", Producer::Base, &args.common) {
        Ok(started) => started,
        Err(code) => return code,
    };
    let result = run(&mut rt, &cfg);
    ExitCode::from(rt.finish(result) as u8)
}

fn attach(e: impl std::fmt::Debug) -> IpcError {
    IpcError { what: "attaching to the WaitSet".into(), cause: format!("{e:?}") }
}

/// The motor side: backend plus the `applied` topic.
struct Wheels {
    cfg: BaseConfig,
    backend: Box<dyn MotorBackend>,
    applied: Publisher<AppliedMotion>,
}

impl Wheels {
    /// Sends `m` to the backend and publishes it; `first_of` is the command when this is
    /// its first application (the hop and sensor-to-wheel latency are measured on those).
    fn apply(&mut self, m: &Motion, first_of: Option<&ControlCommand>, stats: &mut Stats) {
        let out = applied_message(&self.cfg, m, first_of);
        if let Err(e) = self.backend.apply(out.wheel_left_radps, out.wheel_right_radps) {
            tracing::error!("{e}");
            stats.error(e.to_string());
        }
        match self.applied.publish(&out) {
            Ok(_) => stats.messages_out += 1,
            Err(e) => {
                tracing::error!("publishing applied motion: {e}");
                stats.error(e.to_string());
            }
        }
    }
}

fn run(rt: &mut Runtime, cfg: &BaseConfig) -> Result<Exit, IpcError> {
    let commands = rt.ipc().subscriber::<ControlCommand>()?.authenticated(rt.control_key("command"));
    let verdicts = rt.ipc().subscriber::<SafetyState>()?.authenticated(rt.control_key("safety"));
    let mut wheels = Wheels {
        cfg: cfg.clone(),
        backend: backend(cfg.backend),
        applied: rt.ipc().publisher::<AppliedMotion>(Producer::Base)?,
    };
    let ws = rt.ipc().waitset()?;
    let _commands_guard = ws.attach_notification(commands.listener()).map_err(attach)?;
    let safety_guard =
        ws.attach_deadline(verdicts.listener(), Duration::from_millis(cfg.watchdog_timeout_ms)).map_err(attach)?;
    let tick = ws.attach_interval(Duration::from_millis(cfg.output_period_ms)).map_err(attach)?;
    let expiry = Timer::default();

    let mut inputs = Inputs::default();
    let mut last = Motion::zero(GateReason::NoCommand);
    wheels.apply(&last, None, &mut rt.stats);
    rt.ready();
    tracing::info!(backend = wheels.backend.name(), "base running; wheels at zero until the watchdog says run");

    let result = rt.run(&ws, Some(&expiry), |wake, stats| {
        let mut periodic = wake.has_event_from(&tick) || matches!(wake, safenav_runtime::service::Wake::Timer);
        // Whatever woke the base, it decides on everything pending, verdicts first: a
        // command (or the tick) handled while a "stop" waited unread would be applied under
        // the verdict before it.
        match verdicts.receive_latest() {
            Ok((latest, r)) => {
                stats.count(&r);
                if let Some(s) = latest {
                    inputs.safety = Some((s, now_ns()));
                }
            }
            Err(e) => stats.error(e.to_string()),
        }
        let mut newest = None;
        match commands.receive_each(|c| newest = Some(*c)) {
            Ok(r) => {
                stats.count(&r);
                if r.rejected > 0 {
                    // A garbage command means a broken controller: forget its last good one.
                    inputs.command = None;
                    inputs.command_rejected = true;
                } else if let Some(c) = newest {
                    inputs.command = Some(c);
                    inputs.command_rejected = false;
                    expiry.set_at_ns(c.valid_until_ns);
                }
            }
            Err(e) => stats.error(e.to_string()),
        }
        if wake.has_missed_deadline(&safety_guard) {
            periodic = true;
        }
        let m = gate(&wheels.cfg, &inputs, now_ns());
        if m != last || periodic {
            let first = m.command_seq != last.command_seq || m.gate != last.gate;
            wheels.apply(&m, inputs.command.as_ref().filter(|_| first), stats);
            // The wheels first, then the log.
            if m.gate != last.gate {
                log_gate_change(&last, &m, stats);
            }
            last = m;
        }
        CallbackProgression::Continue
    });
    // Whatever ended the loop, the wheels stop.
    wheels.apply(&Motion::zero(GateReason::Shutdown), None, &mut rt.stats);
    result
}

fn log_gate_change(from: &Motion, to: &Motion, stats: &mut Stats) {
    match to.gate {
        GateReason::Applied => {
            stats.counters[0] += 1;
            tracing::info!(was = %from.gate, "applying commands");
        }
        reason => {
            if from.gate == GateReason::Applied {
                stats.counters[1] += 1;
            }
            if reason == GateReason::WatchdogSilent {
                stats.counters[2] += 1;
            }
            if reason == GateReason::CommandStale {
                stats.counters[3] += 1;
            }
            tracing::warn!(was = %from.gate, "zero applied: {reason}");
        }
    }
}
