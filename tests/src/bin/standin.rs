//! `standin`: test-only stand-in processes (never installed, never in the control path).
//!
//! - `standin publish --topic T`: publishes plausible synthetic messages on any topic, or
//!   corrupted ones (`--corrupt nan|backwards|future`) to prove consumers reject them.
//! - `standin relay --from A --to B`: on every message of A publishes one of B that carries
//!   A's `source_stamp_ns` and has `trigger_stamp_ns` = A's stamp: a multi-process chain
//!   for latency measurement before the real EKF / NMPC exist.

use clap::{Parser, Subcommand, ValueEnum};
use iceoryx2::prelude::*;
use ipc_types::topics::Message;
use ipc_types::{Producer, now_ns, with_topic};
use safenav_runtime::exit;
use safenav_runtime::ipc::IpcError;
use safenav_runtime::service::{CommonArgs, Exit, Runtime};
use safenav_tests::synth::Synth;
use std::time::Duration;

#[derive(Parser)]
#[command(about = "Test-only stand-in publishers and relays")]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
    /// iceoryx2 node name: lets a stand-in pose as the process it replaces (e.g. `nmpc`),
    /// which the watchdog recognises by name.
    #[arg(long, default_value = "standin")]
    name: String,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Corrupt {
    /// A NaN in the message's main value.
    Nan,
    /// Sequence numbers counting down.
    Backwards,
    /// `stamp_ns` one second in the future.
    Future,
}

#[derive(Subcommand)]
enum Cmd {
    Publish {
        /// Short topic name (imu, lidar, …).
        #[arg(long)]
        topic: String,
        #[arg(long, default_value_t = 50.0)]
        rate: f64,
        /// Stop publishing after N messages but stay alive (the history stays available).
        #[arg(long)]
        count: Option<u64>,
        #[arg(long, value_enum)]
        corrupt: Option<Corrupt>,
        /// For `command`: the forward speed to command (m/s).
        #[arg(long)]
        v: Option<f64>,
        /// After this many messages, slow down to `--slow-rate` (a controller that turns late).
        #[arg(long)]
        slow_after: Option<u64>,
        #[arg(long, default_value_t = 1.0)]
        slow_rate: f64,
    },
    Relay {
        #[arg(long)]
        from: String,
        #[arg(long)]
        to: String,
    },
}

fn main() {
    let cli = Cli::parse();
    let mut rt = match Runtime::start_named(producer_named(&cli.name), &cli.name, &cli.common) {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("standin: {e}");
            std::process::exit(e.exit_code());
        }
    };
    let result = match &cli.command {
        Cmd::Publish { topic, rate, count, corrupt, v, slow_after, slow_rate } => {
            let pace = Pace {
                period: Duration::from_secs_f64(1.0 / rate.max(0.01)),
                slow_after: slow_after.unwrap_or(u64::MAX),
                slow_period: Duration::from_secs_f64(1.0 / slow_rate.max(0.01)),
            };
            with_topic!(topic.as_str(), M => publish::<M>(&mut rt, pace, *count, *corrupt, *v))
        }
        Cmd::Relay { from, to } => {
            with_topic!(from.as_str(), A => with_topic!(to.as_str(), B => relay::<A, B>(&mut rt))).flatten()
        }
    };
    let code = match result {
        Some(r) => rt.finish(r),
        None => {
            eprintln!("standin: unknown topic");
            exit::USAGE
        }
    };
    std::process::exit(code);
}

/// A stand-in named like a service (`nmpc`, `ekf`, …) also speaks as that producer, so
/// the watchdog treats it as the real one (pid watching, health).
fn producer_named(name: &str) -> Producer {
    Producer::ALL.iter().copied().find(|p| p.as_str().eq_ignore_ascii_case(name)).unwrap_or(Producer::Test)
}

fn attach_err(e: impl std::fmt::Debug) -> IpcError {
    IpcError { what: "attaching to the WaitSet".into(), cause: format!("{e:?}") }
}

/// When a `publish` stand-in sends.
struct Pace {
    period: Duration,
    slow_after: u64,
    slow_period: Duration,
}

fn publish<M: Message + Synth>(
    rt: &mut Runtime,
    pace: Pace,
    count: Option<u64>,
    corrupt: Option<Corrupt>,
    v: Option<f64>,
) -> Result<Exit, IpcError> {
    // With --keys, a control message is signed as the real NMPC or watchdog signs it;
    // without, it is a foreign publisher's.
    let keys = rt.keys();
    let mut publisher = M::signing(rt.ipc().publisher::<M>(rt.producer())?, &keys);
    let ws = rt.ipc().waitset()?;
    // Tick often enough for both paces; send when the current period has elapsed, so a
    // stand-in resumed after SIGSTOP sends one message, not a burst of missed ticks.
    // A stand-in that turns late ticks every millisecond: its late period is then kept to
    // about a millisecond, not rounded to a quarter period.
    let granularity =
        if pace.slow_after < u64::MAX { Duration::from_millis(1) } else { pace.period.min(pace.slow_period) / 4 };
    let tick = ws.attach_interval(granularity).map_err(attach_err)?;
    rt.ready();
    let mut last_sent: Option<std::time::Instant> = None;
    let mut i = 0u64;
    let limit = count.unwrap_or(u64::MAX);
    let rt_producer = rt.producer();
    rt.run(&ws, None, |id, stats| {
        if !id.has_event_from(&tick) {
            return CallbackProgression::Continue;
        }
        let period = if i >= pace.slow_after { pace.slow_period } else { pace.period };
        match last_sent {
            Some(t) if t.elapsed() + pace.period.min(pace.slow_period) / 8 < period => {
                return CallbackProgression::Continue;
            }
            _ => {}
        }
        if i >= limit {
            if let Err(e) = publisher.deliver_history() {
                stats.error(e.to_string());
            }
            return CallbackProgression::Continue;
        }
        i += 1;
        last_sent = Some(match last_sent {
            // Keep the cadence drift-free while on time; restart it after a stall.
            Some(t) if t.elapsed() < period * 2 => t + period,
            _ => std::time::Instant::now(),
        });
        let mut m = M::synth(i);
        if let Some(v) = v {
            m.set_speed(v);
        }
        let sent = match corrupt {
            None => publisher.publish(&m).map(drop),
            Some(Corrupt::Nan) => {
                m.corrupt_nan();
                publisher.publish(&m).map(drop)
            }
            Some(c) => {
                let now = now_ns();
                let h = m.header_mut();
                h.producer = rt_producer.code();
                h.seq = if c == Corrupt::Backwards { 1_000_000 - i } else { i };
                h.stamp_ns = if c == Corrupt::Future { now + 1_000_000_000 } else { now };
                h.source_stamp_ns = h.stamp_ns;
                m.sign(&keys);
                publisher.publish_verbatim(&m)
            }
        };
        match sent {
            Ok(()) => stats.messages_out += 1,
            Err(e) => {
                tracing::error!("{e}");
                stats.error(e.to_string());
            }
        }
        CallbackProgression::Continue
    })
}

fn relay<A: Message, B: Message + Synth>(rt: &mut Runtime) -> Result<Exit, IpcError> {
    let input = rt.ipc().subscriber::<A>()?;
    let mut output = rt.ipc().publisher::<B>(rt.producer())?;
    let ws = rt.ipc().waitset()?;
    let guard = ws.attach_notification(input.listener()).map_err(attach_err)?;
    rt.ready();
    rt.run(&ws, None, |id, stats| {
        if !id.has_event_from(&guard) {
            return CallbackProgression::Continue;
        }
        match input.receive_latest() {
            Ok((latest, r)) => {
                stats.count(&r);
                if let Some(a) = latest {
                    let mut b = B::synth(a.header().seq);
                    let h = b.header_mut();
                    h.source_stamp_ns = a.header().source_stamp_ns;
                    h.trigger_stamp_ns = a.header().stamp_ns;
                    match output.publish(&b) {
                        Ok(_) => stats.messages_out += 1,
                        Err(e) => stats.error(e.to_string()),
                    }
                }
            }
            Err(e) => stats.error(e.to_string()),
        }
        CallbackProgression::Continue
    })
}
