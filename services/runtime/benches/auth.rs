//! What authenticating the control topics costs per message (issue 18: ≤ 5 µs p99), beside
//! what a subscriber already does with every message in the same run: copy it out of
//! shared memory and `validate` it (the baseline). Sign = the publisher's tag; verify = the subscriber's check. Timed one message
//! at a time, as the services do, in batches of 100 to stay above the clock's resolution.
//!
//! `cargo bench -p safenav-runtime --bench auth`

use ipc_types::auth::Signed;
use ipc_types::{ControlCommand, MAX_PREDICTED, Pose2D, SafetyState, Validate};
use safenav_runtime::auth::Key;
use safenav_runtime::summary::Summary;
use std::hint::black_box;
use std::time::Instant;

const BATCH: usize = 100;

fn per_message(mut f: impl FnMut()) -> Summary {
    let mut us = Vec::with_capacity(5000);
    for _ in 0..5000 {
        let t0 = Instant::now();
        for _ in 0..BATCH {
            f();
        }
        us.push(t0.elapsed().as_secs_f64() * 1e6 / BATCH as f64);
    }
    Summary::of(&mut us).expect("samples")
}

/// Copy + validate (the baseline), sign and verify of `msg`, one message at a time.
fn measure<M: Signed + Validate>(key: &Key, msg: &M) -> [Summary; 3] {
    [
        per_message(|| {
            let m = *black_box(msg);
            let _ = black_box(black_box(&m).validate());
        }),
        per_message(|| key.sign(black_box(&mut msg.clone()))),
        per_message(|| assert!(key.verifies(black_box(msg)))),
    ]
}

fn main() {
    let key = Key::random().expect("/dev/urandom");
    let mut c = ControlCommand {
        v_mps: 0.1,
        omega_radps: 0.2,
        valid_until_ns: 1 << 40,
        predicted_len: MAX_PREDICTED as u32,
        ..Default::default()
    };
    for (k, p) in c.predicted.iter_mut().enumerate() {
        *p = Pose2D { x: k as f64 * 0.01, y: 0.0, yaw: 0.0 };
    }
    c.header.stamp_ns = 1 << 40;
    let mut v = SafetyState { mode: 1, ..Default::default() };
    v.header.stamp_ns = 1 << 40;
    key.sign(&mut c);
    key.sign(&mut v);
    println!("per message (µs): p50 / p99 / max, and p99 over the baseline's");
    for (name, [validate, sign, verify]) in [("command", measure(&key, &c)), ("safety", measure(&key, &v))] {
        for (what, s) in [("copy+validate (base)", &validate), ("sign", &sign), ("verify", &verify)] {
            println!(
                "{name:8} {what:20} {:6.3} / {:6.3} / {:7.3}   {:5.2}x",
                s.p50,
                s.p99,
                s.max,
                s.p99 / validate.p99
            );
        }
    }
}
