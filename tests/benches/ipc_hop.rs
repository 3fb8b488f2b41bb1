//! One IPC hop between two real processes, event-driven, iceoryx2 vs a Unix domain socket.
//!
//! The sender stamps a message and sends it at 1 kHz; the receiver sleeps (in an iceoryx2
//! WaitSet on the topic's listener, or in a blocking `read` on the socket), wakes, takes the
//! message and computes now − stamp on the same CLOCK_MONOTONIC. Reported: p50 / p99 / max in
//! µs, for the smallest message (`ImuSample`, 184 B) and the largest (`LidarScan`, ~24 KiB),
//! with the ratio socket / iceoryx2 from the same run.
//!
//! iceoryx2 "received" is the time until the subscriber holds the sample (zero copy: a
//! pointer into shared memory); "validated" adds `Validate::validate`, what every safenav
//! consumer runs. The socket figure includes the copy through the kernel and no validation.
//!
//! Two receiver modes, side by side:
//! - **sleeping** (what safenav's services do): the receiver blocks until woken. On a VM the
//!   figure is dominated by waking an idle vCPU (HLT exit and IPI through the hypervisor),
//!   for iceoryx2 and the socket alike.
//! - **spinning**: receiver and sender busy-wait, which removes the wake-up and shows the
//!   transport's own cost (iceoryx2: loan, send, a pointer; socket: two copies through the
//!   kernel).
//!
//! Run: `cargo bench -p safenav-tests --bench ipc_hop` (add `-- --samples N`).

use iceoryx2::prelude::*;
use ipc_types::topics::Message;
use ipc_types::{ImuSample, LidarScan, Producer, now_ns};
use safenav_runtime::ipc::{Domain, Ipc};
use safenav_runtime::summary::Summary;
use safenav_tests::synth::Synth;
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const ROLE: &str = "SAFENAV_BENCH_ROLE";
const PERIOD: Duration = Duration::from_millis(1);
const WARMUP: usize = 200;

fn main() {
    if let Ok(role) = std::env::var(ROLE) {
        child(&role);
        return;
    }
    let args: Vec<String> = std::env::args().collect();
    let samples = args
        .iter()
        .position(|a| a == "--samples")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(3000usize);
    println!("ipc hop between two processes, one way, {samples} samples each at 1 kHz after {WARMUP} warm-up (µs)");
    println!(
        "{:<9} {:<7} {:>7}  {:<28} {:>8} {:>8} {:>8}",
        "receiver", "message", "bytes", "transport", "p50", "p99", "max"
    );
    let mut rows = Vec::new();
    for mode in [Mode::Sleeping, Mode::Spinning] {
        rows.push((mode, measure::<ImuSample>(mode, samples)));
        rows.push((mode, measure::<LidarScan>(mode, samples)));
    }
    println!();
    for (mode, (name, iox, _, uds)) in &rows {
        println!(
            "{:<9} {name:<6} socket/iceoryx2: p50 {:.2}x, p99 {:.2}x",
            mode.name(),
            uds.p50 / iox.p50,
            uds.p99 / iox.p99
        );
    }
    for (mode, pair) in [(Mode::Sleeping, &rows[0..2]), (Mode::Spinning, &rows[2..4])] {
        let (_, (_, imu, _, _)) = &pair[0];
        let (_, (_, lidar, _, lidar_uds)) = &pair[1];
        println!(
            "goals, {} receiver: iceoryx2 p50 ≤ 10 µs {} (imu {:.1}, lidar {:.1}); p99 ≤ 50 µs {} (imu {:.1}, lidar {:.1}); lidar faster than socket {} (p50 {:.1} vs {:.1})",
            mode.name(),
            yes(imu.p50 <= 10.0 && lidar.p50 <= 10.0),
            imu.p50,
            lidar.p50,
            yes(imu.p99 <= 50.0 && lidar.p99 <= 50.0),
            imu.p99,
            lidar.p99,
            yes(lidar.p50 < lidar_uds.p50),
            lidar.p50,
            lidar_uds.p50
        );
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Sleeping,
    Spinning,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::Sleeping => "sleeping",
            Mode::Spinning => "spinning",
        }
    }
}

fn yes(b: bool) -> &'static str {
    if b { "met" } else { "NOT met" }
}

fn print_row(mode: Mode, name: &str, size: usize, transport: &str, s: &Summary) {
    println!("{:<9} {name:<7} {size:>7}  {transport:<28} {:>8.1} {:>8.1} {:>8.1}", mode.name(), s.p50, s.p99, s.max);
}

fn measure<M: Message + Synth>(mode: Mode, samples: usize) -> (&'static str, Summary, Summary, Summary) {
    let size = core::mem::size_of::<M>();
    let (received, validated) = iceoryx::<M>(mode, samples);
    print_row(mode, M::SHORT, size, "iceoryx2 received", &received);
    print_row(mode, M::SHORT, size, "iceoryx2 received+validated", &validated);
    let uds = socket::<M>(mode, samples);
    print_row(mode, M::SHORT, size, "unix socket (stream)", &uds);
    (M::SHORT, received, validated, uds)
}

fn spawn_child(role: String, domain: &str) -> std::process::Child {
    Command::new(std::env::current_exe().expect("bench exe"))
        .env(ROLE, role)
        .env(Domain::ENV, domain)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn receiver")
}

/// The child's summary line: "p50 p99 max count" for each measured column.
fn read_summaries(child: std::process::Child, columns: usize) -> Vec<Summary> {
    let out = child.wait_with_output().expect("receiver output");
    assert!(out.status.success(), "receiver failed");
    let text = String::from_utf8_lossy(&out.stdout);
    let values: Vec<Vec<f64>> =
        text.lines().take(columns).map(|l| l.split(',').filter_map(|v| v.parse().ok()).collect()).collect();
    values.into_iter().map(|mut v| Summary::of(&mut v).expect("receiver measured nothing")).collect()
}

fn iceoryx<M: Message + Synth>(mode: Mode, samples: usize) -> (Summary, Summary) {
    let domain = format!("bench{}{}{}", std::process::id(), M::SHORT, mode.name());
    let d = Domain::new(&domain).unwrap();
    let ipc = Ipc::open("bench-sender", &d).unwrap();
    let mut publisher = ipc.publisher::<M>(Producer::Tool).unwrap();
    let child = spawn_child(format!("iox:{}:{}:{}", M::SHORT, samples + WARMUP, mode.name()), &domain);
    let pubsub = ipc.pubsub::<M>().unwrap();
    let listeners = ipc.events::<M>().unwrap();
    use iceoryx2::service::port_factory::PortFactory;
    let start = Instant::now();
    while pubsub.dynamic_config().number_of_subscribers() == 0 || listeners.dynamic_config().number_of_listeners() == 0
    {
        assert!(start.elapsed() < Duration::from_secs(10), "receiver did not connect");
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(100)); // its WaitSet is attached by now
    let msg = M::synth(1);
    let mut next = Instant::now();
    for _ in 0..samples + WARMUP {
        next += PERIOD;
        publisher.publish(&msg).unwrap();
        wait_until(mode, next);
    }
    let s = read_summaries(child, 2);
    (s[0], s[1])
}

fn socket<M: Message + Synth>(mode: Mode, samples: usize) -> Summary {
    let dir = std::env::temp_dir().join(format!("safenav-bench-{}-{}", std::process::id(), M::SHORT));
    let _ = std::fs::remove_file(&dir);
    let listener = UnixListener::bind(&dir).unwrap();
    let child =
        spawn_child(format!("uds:{}:{}:{}:{}", M::SHORT, samples + WARMUP, mode.name(), dir.display()), "unused");
    let (mut stream, _) = listener.accept().unwrap();
    let mut msg = M::synth(1);
    let mut next = Instant::now();
    for i in 0..samples + WARMUP {
        next += PERIOD;
        let h = msg.header_mut();
        h.seq = i as u64 + 1;
        h.stamp_ns = now_ns();
        h.source_stamp_ns = h.stamp_ns;
        stream.write_all(as_bytes(&msg)).unwrap();
        wait_until(mode, next);
    }
    let s = read_summaries(child, 1);
    let _ = std::fs::remove_file(&dir);
    s[0]
}

fn wait_until(mode: Mode, t: Instant) {
    match mode {
        Mode::Sleeping => {
            if let Some(d) = t.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        }
        Mode::Spinning => {
            while Instant::now() < t {
                core::hint::spin_loop();
            }
        }
    }
}

fn as_bytes<M: Copy>(m: &M) -> &[u8] {
    // SAFETY: M is a #[repr(C)] plain-data message; reading its bytes is always defined.
    unsafe { core::slice::from_raw_parts((m as *const M).cast::<u8>(), core::mem::size_of::<M>()) }
}

fn child(role: &str) {
    let parts: Vec<&str> = role.split(':').collect();
    let n: usize = parts[2].parse().unwrap();
    let spin = parts[3] == "spinning";
    match (parts[0], parts[1]) {
        ("iox", "imu") => iox_receiver::<ImuSample>(n, spin),
        ("iox", "lidar") => iox_receiver::<LidarScan>(n, spin),
        ("uds", "imu") => uds_receiver::<ImuSample>(n, spin, parts[4]),
        ("uds", "lidar") => uds_receiver::<LidarScan>(n, spin, parts[4]),
        _ => panic!("unknown role {role}"),
    }
}

fn print_column(v: &[f64]) {
    let line: Vec<String> = v.iter().skip(WARMUP).map(|x| format!("{x:.3}")).collect();
    println!("{}", line.join(","));
}

fn iox_receiver<M: Message>(n: usize, spin: bool) {
    let ipc = Ipc::open("bench-receiver", &Domain::from_env().unwrap()).unwrap();
    let pubsub = ipc.pubsub::<M>().unwrap();
    let events = ipc.events::<M>().unwrap();
    let subscriber = pubsub.subscriber_builder().buffer_size(M::QOS.buffer).create().unwrap();
    let listener = events.listener_builder().create().unwrap();
    let ws = ipc.waitset().unwrap();
    let guard = ws.attach_deadline(&listener, Duration::from_secs(10)).unwrap();
    let mut received = Vec::with_capacity(n);
    let mut validated = Vec::with_capacity(n);
    let take = |received: &mut Vec<f64>, validated: &mut Vec<f64>| {
        while let Ok(Some(sample)) = subscriber.receive() {
            let stamp = Message::header(&*sample).stamp_ns;
            let t_received = now_ns();
            let ok = sample.validate().is_ok();
            let t_validated = now_ns();
            assert!(ok, "benchmark message failed validation");
            received.push((t_received - stamp) as f64 / 1e3);
            validated.push((t_validated - stamp) as f64 / 1e3);
        }
    };
    let start = Instant::now();
    while received.len() < n {
        if spin {
            let _ = listener.try_wait(|_| {});
            take(&mut received, &mut validated);
            assert!(start.elapsed() < Duration::from_secs(60), "sender went quiet");
            continue;
        }
        let mut timed_out = false;
        ws.wait_and_process_once(|id| {
            if id.has_missed_deadline(&guard) {
                timed_out = true;
            }
            let _ = listener.try_wait(|_| {});
            take(&mut received, &mut validated);
            CallbackProgression::Continue
        })
        .unwrap();
        assert!(!timed_out, "sender went quiet after {} samples", received.len());
    }
    print_column(&received);
    print_column(&validated);
}

fn uds_receiver<M: Message>(n: usize, spin: bool, path: &str) {
    let mut stream = UnixStream::connect(path).unwrap();
    stream.set_nonblocking(spin).unwrap();
    let mut buf = vec![0u8; core::mem::size_of::<M>()];
    let mut lat = Vec::with_capacity(n);
    for _ in 0..n {
        let mut filled = 0;
        while filled < buf.len() {
            match stream.read(&mut buf[filled..]) {
                Ok(0) => panic!("sender closed the socket"),
                Ok(k) => filled += k,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => core::hint::spin_loop(),
                Err(e) => panic!("socket read: {e}"),
            }
        }
        let t = now_ns();
        // The header is the first field of every message: stamp_ns at offset 8.
        let stamp = u64::from_ne_bytes(buf[8..16].try_into().unwrap());
        lat.push((t - stamp) as f64 / 1e3);
    }
    print_column(&lat);
}
