//! `safenav latency`: latency figures from the live traffic of a running stack.
//!
//! For every message received, from its header and the receive time:
//! - **transport**: receive − `stamp_ns` (publish to delivery, this tool as the consumer);
//! - **hop**: `stamp_ns` − `trigger_stamp_ns` (time inside the producing process, from the
//!   input that triggered it to its output: EKF, NMPC, base);
//! - **source age**: `stamp_ns` − `source_stamp_ns` (sensor acquisition to this output).
//!
//! End to end is the source age of the `command` topic (sensor to command out) and of the
//! `applied` topic (sensor to motion applied).

use crate::tap::{self, Tap};
use ipc_types::now_ns;
use safenav_runtime::exit;
use safenav_runtime::ipc::Ipc;
use safenav_runtime::shutdown::Shutdown;
use safenav_runtime::summary::Summary;
use serde_json::{Value, json};
use std::time::{Duration, Instant};

#[derive(Default)]
struct Samples {
    transport: Vec<f64>,
    hop: Vec<f64>,
    source_age: Vec<f64>,
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

pub fn run(ipc: &Ipc, shutdown: &Shutdown, duration: f64, json_out: bool) -> Result<i32, Box<dyn std::error::Error>> {
    let duration =
        Duration::try_from_secs_f64(duration).map_err(|_| format!("--duration must be ≥ 0 s, got {duration}"))?;
    let mut taps: Vec<Box<dyn Tap>> = Vec::new();
    for t in ipc_types::topics::ALL {
        if let Some(tap) = tap::open(ipc, t.short) {
            taps.push(tap?);
        }
    }
    let mut samples: Vec<Samples> = taps.iter().map(|_| Samples::default()).collect();
    let start = Instant::now();
    tap::pump(ipc, &taps, shutdown, duration, true, |i, h, _| {
        let s = &mut samples[i];
        s.transport.push(us(now_ns().saturating_sub(h.stamp_ns)));
        if h.trigger_stamp_ns != 0 {
            s.hop.push(us(h.stamp_ns.saturating_sub(h.trigger_stamp_ns)));
        }
        if h.source_stamp_ns != h.stamp_ns {
            s.source_age.push(us(h.stamp_ns.saturating_sub(h.source_stamp_ns)));
        }
        true
    })?;
    let secs = start.elapsed().as_secs_f64().max(1e-9);

    let summary = |v: &mut Vec<f64>| Summary::of(v).map_or(Value::Null, |s| json!(s));
    let mut per_topic = serde_json::Map::new();
    let mut end_to_end = serde_json::Map::new();
    let mut total = 0usize;
    for (t, s) in taps.iter().zip(samples.iter_mut()) {
        let n = s.transport.len();
        total += n;
        if n == 0 {
            continue;
        }
        let age = summary(&mut s.source_age);
        match t.info().short {
            "command" => {
                end_to_end.insert("source_to_command".into(), age.clone());
            }
            "applied" => {
                end_to_end.insert("source_to_applied".into(), age.clone());
            }
            _ => {}
        }
        per_topic.insert(
            t.info().short.into(),
            json!({
                "topic": t.info().name,
                "count": n,
                "rate_hz": n as f64 / secs,
                "transport_us": summary(&mut s.transport),
                "hop_us": summary(&mut s.hop),
                "source_age_us": age,
            }),
        );
    }
    let report = json!({
        "domain": ipc.domain().name(),
        "duration_s": secs,
        "topics": per_topic,
        "end_to_end_us": end_to_end,
    });
    if json_out {
        println!("{report}");
    } else {
        print_table(&report);
    }
    if total == 0 {
        eprintln!("safenav: no traffic in domain {:?} within {secs:.1} s: is the stack running?", ipc.domain().name());
        return Ok(exit::FAILURE);
    }
    Ok(exit::OK)
}

fn print_table(report: &Value) {
    let cell = |v: &Value| -> String {
        if v.is_null() {
            return format!("{:>31}", "-");
        }
        let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        format!("{:>7.1}/{:>7.1}/{:>7.1}/{:>7.1}", f("p50"), f("p90"), f("p99"), f("max"))
    };
    println!(
        "latency over {:.1} s in domain {} (µs, p50/p90/p99/max)",
        report["duration_s"].as_f64().unwrap_or(0.0),
        report["domain"].as_str().unwrap_or("?")
    );
    println!(
        "{:<9} {:>6} {:>7}  {:<31}  {:<31}  {:<31}",
        "TOPIC", "COUNT", "Hz", "TRANSPORT", "HOP (in process)", "SOURCE AGE"
    );
    if let Some(topics) = report["topics"].as_object() {
        for (name, t) in topics {
            println!(
                "{:<9} {:>6} {:>7.1}  {}  {}  {}",
                name,
                t["count"],
                t["rate_hz"].as_f64().unwrap_or(0.0),
                cell(&t["transport_us"]),
                cell(&t["hop_us"]),
                cell(&t["source_age_us"])
            );
        }
    }
    if let Some(e2e) = report["end_to_end_us"].as_object() {
        for (name, v) in e2e {
            println!("end to end {name:<18} {}", cell(v));
        }
    }
}
