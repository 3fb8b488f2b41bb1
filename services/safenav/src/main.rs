//! `safenav`: the command-line tool of the safenav stack.
//!
//! - `safenav topics`: every topic, its publishers and subscribers, observed rate.
//! - `safenav echo TOPIC`: print messages as they arrive.
//! - `safenav latency`: per-topic and end-to-end latency of the running stack.
//! - `safenav coverage`: which bearings no sensor sees, for a configuration.
//!
//! Exit codes: 0 success, 1 nothing received / runtime failure, 2 usage, 69 IPC
//! unavailable.

mod battery;
mod check;
mod checks;
mod consistency;
mod coverage;
mod emulate;
mod evaluate;
mod expect;
mod fast;
#[cfg(test)]
mod fast_scenarios;
mod faults;
mod inject;
mod json;
mod latency;
mod nmpc_config;
mod output;
mod plots;
mod pool;
mod record;
mod recording;
mod replay;
mod run;
mod tap;

use clap::{Parser, Subcommand};
use safenav_runtime::exit;
use safenav_runtime::ipc::{Domain, Ipc};
use safenav_runtime::shutdown::Shutdown;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
#[command(name = "safenav", version, about = "Inspect and measure a running safenav stack")]
struct Cli {
    /// iceoryx2 domain of the stack to look at (`run`: to start its stack in, when given
    /// here; it must not be in use).
    #[arg(long, global = true, env = Domain::ENV, default_value = Domain::DEFAULT)]
    domain: String,
    /// Log filter (tracing EnvFilter syntax).
    #[arg(long, global = true, env = "SAFENAV_LOG", default_value = "warn")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum NmpcCommand {
    /// Solve one problem instance (JSON: N, x0, xr, ur, obstacles, constraint) and print the
    /// solution: status, objective, X, U, iterations, solve_time_ms. By default the paper's
    /// formulation exactly as written (φ for every obstacle at every distance; state and
    /// obstacle terms over k = 1..N, control terms over k = 0..N−1), and that objective is
    /// reported; with --deployed the service's formulation (φ cut off, see config/nmpc.toml),
    /// still reporting the literal objective of its answer.
    Solve {
        #[arg(long)]
        instance: std::path::PathBuf,
        /// Solve what the service runs instead of the literal formulation.
        #[arg(long)]
        deployed: bool,
        /// Compact JSON (default: pretty).
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand, Debug)]
enum Command {
    /// List every topic with its publishers (the process behind each: name and pid),
    /// subscribers and observed rate.
    Topics {
        /// How long to observe traffic for the rate (s).
        #[arg(long, default_value_t = 1.0)]
        window: f64,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Print the messages of one topic (short name like `imu`, or the full service name).
    Echo {
        topic: String,
        /// Stop after this many messages.
        #[arg(long, short = 'n')]
        count: Option<u64>,
        /// Give up after this many seconds (exit 1 if fewer than --count arrived).
        #[arg(long)]
        timeout: Option<f64>,
        /// One compact JSON object per line instead of pretty JSON.
        #[arg(long)]
        json: bool,
    },
    /// Measure latency from live traffic: per topic (transport, hop) and end to end
    /// (sensor acquisition to command out and to motion applied), in µs.
    Latency {
        /// Measurement duration (s).
        #[arg(long, default_value_t = 5.0)]
        duration: f64,
        #[arg(long)]
        json: bool,
    },
    /// Run the whole stack on the simulator (each part its own process, supervised) until
    /// the goal is reached or the scenario's time is up, and write the run folder with
    /// report.json and report.md.
    Run(run::RunArgs),
    /// The fault matrix against the real multi-process stack: SIGKILL and SIGSTOP of every
    /// service, every device fault of every device, random faults (seeded), optionally a CPU
    /// stress and a soak; several faults per run, spaced to recover. Prints per fault the
    /// count survived and the detection, stop and resumption times, and per run what was
    /// lost (collisions, motion on stale commands, dead services, leaked or exposed iceoryx2
    /// files). Writes faults.json and faults.md in the out folder. Exit 0: every fault
    /// survived and nothing lost; 1: anything lost; 78: bad arguments or scenario.
    Faults(faults::FaultsArgs),
    /// The EKF's Monte-Carlo consistency test: the scenario in fast mode under N noise
    /// seeds, the NEES at each 100 ms step averaged over the runs against its 95 % χ² band
    /// (pose, whole state, each component). Writes consistency.json, consistency.md and
    /// nees_mc.png. Exit 0: pose and state consistent; 1: not; 78: bad scenario.
    Consistency(consistency::ConsistencyArgs),
    /// Issues 15 and 16's battery: N seeded fields of 8 posts between start and goal (each
    /// with a path keeping d_safe + 2 cm), in fast mode. Per field the goal, collisions,
    /// least true clearance and halts; writes battery.json, battery.md and the fields'
    /// scenario files in the out folder. Exit 0: nothing touched and every field kept
    /// d_safe − 3 cm; 1: not; 2: bad arguments.
    Battery(battery::BatteryArgs),
    /// Run a suite of scenarios in fast mode (files, or folders of *.toml; default
    /// config/scenarios), each judged by its own [expect] section; one table of every
    /// expectation with its figure, check.json and check.md in the out folder. Exit 0: all
    /// pass; 1: any fails (or states no expectations); 78: a scenario file is broken.
    Check(check::CheckArgs),
    /// Run the EKF and the NMPC again on a run folder's recorded sensor data
    /// (deterministic, open loop: the recorded path) and make its report again, with how
    /// far the replayed estimates and commands are from the recorded ones.
    Replay(replay::ReplayArgs),
    /// Which bearings around the robot no sensor sees: the LiDAR's blanked sector less the
    /// radar's cone, from the drivers' configurations (their defaults, or --rplidar/--a121
    /// files) or a scenario's [sensors]. Warns when an uncovered wedge faces the direction
    /// of travel. Exit 0: printed; 78: a configuration could not be read.
    Coverage(coverage::CoverageArgs),
    /// NMPC tools.
    #[command(subcommand)]
    Nmpc(NmpcCommand),
    /// Run one device emulator on a pseudo-terminal and make LINK a symlink to it, serving
    /// the default world (robot standing in a 6 m room, a box, a person pacing front-left).
    /// Devices: rplidar (A1), bno055 (UART mode), a121 (exploration server).
    Emulate {
        #[arg(value_enum)]
        device: emulate::Device,
        /// Path of the symlink to the emulated device's pty.
        #[arg(long)]
        link: std::path::PathBuf,
        /// A fault KIND@T[+D] (seconds from start), repeatable: corrupt, drop, stall,
        /// unplug, error (device error state), reboot.
        #[arg(long = "fault")]
        faults: Vec<safenav_sim::emulator::Fault>,
        /// Seed of the sensor noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

fn main() -> ExitCode {
    let matches = <Cli as clap::CommandFactory>::command().get_matches();
    let mut cli = match <Cli as clap::FromArgMatches>::from_arg_matches(&matches) {
        Ok(cli) => cli,
        Err(e) => e.exit(),
    };
    // `safenav run --domain X` runs its stack in X; only when given on the command line: a
    // SAFENAV_DOMAIN set for the installed stack's tools must not put a simulated stack there.
    if let Command::Run(args) = &mut cli.command
        && matches.value_source("domain") == Some(clap::parser::ValueSource::CommandLine)
    {
        args.domain = Some(cli.domain.clone());
    }
    safenav_runtime::logging::init("safenav", Some(&cli.log), safenav_runtime::logging::Output::Direct);
    let code = match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("safenav: {e}");
            if e.downcast_ref::<output::OutputError>().is_some() { exit::CANTCREAT } else { exit::UNAVAILABLE }
        }
    };
    ExitCode::from(code as u8)
}

fn run(cli: Cli) -> Result<i32, Box<dyn std::error::Error>> {
    // Batch commands that only compute and write at the end keep the default SIGINT /
    // SIGTERM: they end at once. With the handler installed they ignored the first signal
    // (issue 19: replay, consistency, nmpc solve), since nothing in them looks at it.
    let command = match batch(cli.command) {
        Ok(done) => return done,
        Err(other) => *other,
    };
    let shutdown = Shutdown::install()?;
    // Only the commands that look at a stack join its iceoryx2 domain. `run` makes its own,
    // `run --fast`, `nmpc` and `emulate` need none: opening a node for them left iceoryx2
    // files in the user's domain even when the command was refused (a bad scenario).
    let ipc = || -> Result<Ipc, Box<dyn std::error::Error>> {
        let domain = Domain::new(&cli.domain)?;
        Ok(Ipc::open("safenav-tool", &domain)?)
    };
    match command {
        Command::Topics { window, json } => topics(&ipc()?, &shutdown, window, json),
        Command::Echo { topic, count, timeout, json } => echo(&ipc()?, &shutdown, &topic, count, timeout, json),
        Command::Latency { duration, json } => latency::run(&ipc()?, &shutdown, duration, json),
        Command::Run(args) => {
            if let Some(d) = &args.domain
                && !checks::ipc_files(d).is_empty()
            {
                eprintln!(
                    "safenav: domain {d} is in use (it has iceoryx2 files): a second stack there would mix with it"
                );
                return Ok(exit::USAGE);
            }
            run::run(&args, &shutdown)
        }
        Command::Faults(args) => faults::run(&args, &shutdown),
        Command::Emulate { device, link, faults, seed } => emulate::run(device, &link, &faults, seed, &shutdown),
        other => batch(other).unwrap_or_else(|_| Ok(exit::SOFTWARE)),
    }
}

/// The commands that run to completion without watching for a shutdown request; any
/// other command is handed back.
fn batch(command: Command) -> Result<Result<i32, Box<dyn std::error::Error>>, Box<Command>> {
    Ok(match command {
        Command::Replay(args) => replay::run(&args),
        Command::Consistency(args) => consistency::run(&args),
        Command::Battery(args) => battery::run(&args),
        Command::Check(args) => check::run(&args),
        Command::Coverage(args) => Ok(coverage::run(&args)),
        Command::Nmpc(NmpcCommand::Solve { instance, deployed, json }) => nmpc_solve(&instance, deployed, json),
        other => return Err(Box::new(other)),
    })
}

/// `safenav nmpc solve`: one NMPC instance from a file.
fn nmpc_solve(instance: &std::path::Path, deployed: bool, json: bool) -> Result<i32, Box<dyn std::error::Error>> {
    // An instance holds at most MAX_TRACKS obstacles: a few KiB.
    let text = match safenav_runtime::config::read_capped(instance, safenav_runtime::config::MAX_CONFIG_BYTES) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("safenav: {}: {e}", instance.display());
            return Ok(exit::USAGE);
        }
    };
    match safenav_nmpc::solve_instance_json(&text, deployed) {
        Ok(v) => {
            println!("{}", if json { v.to_string() } else { serde_json::to_string_pretty(&v)? });
            // The answer is printed either way; the exit says whether it may be applied
            // (issue 19: "failed" exited 0).
            let usable = matches!(v["status"].as_str(), Some("solved" | "acceptable"));
            if !usable {
                eprintln!("safenav: {}: the solve ended {}: no usable trajectory", instance.display(), v["status"]);
            }
            Ok(if usable { exit::OK } else { exit::FAILURE })
        }
        Err(e) => {
            eprintln!("safenav: {}: {e}", instance.display());
            Ok(exit::CONFIG)
        }
    }
}

fn seconds(s: f64, what: &str) -> Result<Duration, String> {
    Duration::try_from_secs_f64(s).map_err(|_| format!("{what} must be a non-negative number of seconds, got {s}"))
}

fn echo(
    ipc: &Ipc,
    shutdown: &Shutdown,
    topic: &str,
    count: Option<u64>,
    timeout: Option<f64>,
    json: bool,
) -> Result<i32, Box<dyn std::error::Error>> {
    let Some(tap) = tap::open(ipc, topic) else {
        let names: Vec<_> = ipc_types::topics::ALL.iter().map(|t| t.short).collect();
        eprintln!("safenav: unknown topic {topic:?}; topics are: {}", names.join(", "));
        return Ok(exit::USAGE);
    };
    let taps = [tap?];
    let duration = timeout.map(|t| seconds(t, "--timeout")).transpose()?.unwrap_or(Duration::MAX);
    let want = count.unwrap_or(u64::MAX);
    let mut printed = 0u64;
    let mut out = std::io::stdout().lock();
    use std::io::Write;
    let end = tap::pump(ipc, &taps, shutdown, duration, false, |_, _, m| {
        let v = m.to_json();
        let text = if json { v.to_string() } else { serde_json::to_string_pretty(&v).unwrap_or_default() };
        let _ = writeln!(out, "{text}");
        let _ = out.flush();
        printed += 1;
        printed < want
    })?;
    if end == tap::PumpEnd::TimeUp && count.is_some() {
        eprintln!("safenav: {printed} of {want} messages on {topic} before the timeout");
        return Ok(exit::FAILURE);
    }
    Ok(exit::OK)
}

fn topics(ipc: &Ipc, shutdown: &Shutdown, window: f64, json: bool) -> Result<i32, Box<dyn std::error::Error>> {
    let window = seconds(window, "--window")?;
    // Probe first, so neither the counts nor the list include this tool's own subscribers.
    let present: Vec<_> = ipc_types::topics::ALL.iter().filter_map(|t| tap::ports(ipc, t).map(|p| (t, p))).collect();
    let mut taps = Vec::new();
    for (t, _) in &present {
        if let Some(tap) = tap::open(ipc, t.short) {
            taps.push(tap?);
        }
    }
    let mut counts = vec![0u64; taps.len()];
    // Foreign messages each service ignored on the control topics (its health's foreign_in).
    let mut foreign: std::collections::BTreeMap<String, u64> = Default::default();
    let health = present.iter().position(|(t, _)| t.short == "health");
    let start = Instant::now();
    if !taps.is_empty() {
        tap::pump(ipc, &taps, shutdown, window, true, |i, _, m| {
            counts[i] += 1;
            if Some(i) == health {
                let v = m.to_json();
                if let (Some(s), Some(n)) = (v["service"].as_str(), v["foreign_in"].as_u64())
                    && (n > 0 || matches!(s, "Base" | "Watchdog"))
                {
                    foreign.insert(s.to_owned(), n);
                }
            }
            true
        })?;
    }
    let secs = start.elapsed().as_secs_f64().max(1e-9);
    let alive = ipc.alive_nodes();
    let dead = ipc.dead_nodes();
    // Who publishes each topic: the process behind each publisher's node (issue 18: a
    // foreign publisher on a control topic shows here by name and pid).
    let owners = ipc.node_owners();
    let who = |p: &tap::Ports| -> Vec<String> {
        let mut w: Vec<String> = p
            .publisher_nodes
            .iter()
            .map(|id| owners.get(id).cloned().unwrap_or_else(|| format!("node {id} (gone)")))
            .collect();
        w.sort();
        w
    };
    if json {
        let rows: Vec<_> = present
            .iter()
            .zip(counts.iter())
            .map(|((t, p), c)| {
                serde_json::json!({
                    "topic": t.name, "short": t.short, "type": t.type_name, "size_bytes": t.size,
                    "publishers": p.publisher_nodes.len(), "subscribers": p.subscribers,
                    "published_by": who(p),
                    "rate_hz": *c as f64 / secs,
                })
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({"domain": ipc.domain().name(), "topics": rows,
            "nodes": {"alive": alive, "dead": dead}, "foreign_ignored": foreign})
        );
    } else {
        println!(
            "domain {}: {} of {} topics present",
            ipc.domain().name(),
            present.len(),
            ipc_types::topics::ALL.len()
        );
        println!(
            "{:<26} {:<16} {:>7} {:>4} {:>4} {:>9}  PUBLISHED BY",
            "TOPIC", "TYPE", "BYTES", "PUB", "SUB", "RATE Hz"
        );
        for ((t, p), c) in present.iter().zip(counts.iter()) {
            println!(
                "{:<26} {:<16} {:>7} {:>4} {:>4} {:>9.1}  {}",
                t.name,
                t.type_name,
                t.size,
                p.publisher_nodes.len(),
                p.subscribers,
                *c as f64 / secs,
                who(p).join(", ")
            );
        }
        println!("nodes alive: {}", alive.join(", "));
        if !foreign.is_empty() {
            let said: Vec<String> = foreign.iter().map(|(s, n)| format!("{s} {n}")).collect();
            println!("foreign control messages ignored (no valid tag, or a replay): {}", said.join(", "));
        }
        if !dead.is_empty() {
            println!("nodes dead (not yet cleaned up): {}", dead.join(", "));
        }
    }
    Ok(exit::OK)
}
