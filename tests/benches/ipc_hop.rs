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
//! Three transports: iceoryx2 as every safenav service uses it (`ipc::Service`: the
//! listener's unix datagram socket in a WaitSet, beside the service's timers and signals),
//! iceoryx2 with its other cross-process event, a POSIX semaphore in shared memory (a
//! service variant; it has no file descriptor, so it cannot join a WaitSet and the
//! receiver blocks on that one listener), and the Unix stream socket. A receiver that was
//! not scheduled for a whole buffer (4 samples) loses the oldest (safe overflow): losses are
//! counted and printed, never waited for.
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
    for (mode, (name, iox, _, uds, _)) in &rows {
        println!(
            "{:<9} {name:<6} socket/iceoryx2: p50 {:.2}x, p99 {:.2}x",
            mode.name(),
            uds.p50 / iox.p50,
            uds.p99 / iox.p99
        );
    }
    for (mode, pair) in [(Mode::Sleeping, &rows[0..2]), (Mode::Spinning, &rows[2..4])] {
        let (_, (_, imu, _, imu_uds, imu_sem)) = &pair[0];
        let (_, (_, lidar, _, lidar_uds, lidar_sem)) = &pair[1];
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
        println!(
            "          semaphore event (no WaitSet): p50 ≤ 15 µs {} (imu {:.1}, lidar {:.1}); not slower than the socket {} (imu {:.1} vs {:.1}, lidar {:.1} vs {:.1})",
            yes(imu_sem.p50 <= 15.0 && lidar_sem.p50 <= 15.0),
            imu_sem.p50,
            lidar_sem.p50,
            yes(imu_sem.p50 <= imu_uds.p50 && lidar_sem.p50 <= lidar_uds.p50),
            imu_sem.p50,
            imu_uds.p50,
            lidar_sem.p50,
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

/// (name, iceoryx2 received, received + validated, unix socket, iceoryx2 semaphore event)
type Measured = (&'static str, Summary, Summary, Summary, Summary);

fn measure<M: Message + Synth>(mode: Mode, samples: usize) -> Measured {
    let size = core::mem::size_of::<M>();
    let (received, validated) = iceoryx::<M>(mode, samples);
    print_row(mode, M::SHORT, size, "iceoryx2 received", &received);
    print_row(mode, M::SHORT, size, "iceoryx2 received+validated", &validated);
    let sem = sem::measure::<M>(mode, samples);
    print_row(mode, M::SHORT, size, "iceoryx2 semaphore event", &sem);
    let uds = socket::<M>(mode, samples);
    print_row(mode, M::SHORT, size, "unix socket (stream)", &uds);
    (M::SHORT, received, validated, uds, sem)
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

/// The child's measured columns (one line of latencies each) and, on the line after them,
/// how many messages it lost (0 for a stream socket, which loses none).
fn read_summaries(child: std::process::Child, columns: usize) -> (Vec<Summary>, usize) {
    let out = child.wait_with_output().expect("receiver output");
    assert!(out.status.success(), "receiver failed: {}", out.status);
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = text.lines().collect();
    let values: Vec<Vec<f64>> =
        lines.iter().take(columns).map(|l| l.split(',').filter_map(|v| v.parse().ok()).collect()).collect();
    let lost = lines.get(columns).and_then(|l| l.trim().parse().ok()).unwrap_or(0);
    (values.into_iter().map(|mut v| Summary::of(&mut v).expect("receiver measured nothing")).collect(), lost)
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
    await_receiver(|| {
        pubsub.dynamic_config().number_of_subscribers() > 0 && listeners.dynamic_config().number_of_listeners() > 0
    });
    // The runtime's publisher stamps seq and time itself.
    paced(mode, samples + WARMUP, false, |msg: &M| {
        publisher.publish(msg).unwrap();
    });
    let (s, lost) = read_summaries(child, 2);
    report_lost("iceoryx2 (WaitSet, unix datagram event)", lost, samples + WARMUP);
    (s[0], s[1])
}

fn report_lost(what: &str, lost: usize, sent: usize) {
    if lost > 0 {
        println!("          {what}: {lost} of {sent} lost (receiver not scheduled for a whole buffer: safe overflow)");
    }
}

fn socket<M: Message + Synth>(mode: Mode, samples: usize) -> Summary {
    let dir = std::env::temp_dir().join(format!("safenav-bench-{}-{}", std::process::id(), M::SHORT));
    let _ = std::fs::remove_file(&dir);
    let listener = UnixListener::bind(&dir).unwrap();
    let child =
        spawn_child(format!("uds:{}:{}:{}:{}", M::SHORT, samples + WARMUP, mode.name(), dir.display()), "unused");
    let (mut stream, _) = listener.accept().unwrap();
    paced(mode, samples + WARMUP, true, |msg: &M| stream.write_all(as_bytes(msg)).unwrap());
    let (s, _) = read_summaries(child, 1);
    let _ = std::fs::remove_file(&dir);
    s[0]
}

/// Waits (at most 10 s) until the receiver's ports are there, then 100 ms more: its wait
/// is set up by then.
fn await_receiver(connected: impl Fn() -> bool) {
    let start = Instant::now();
    while !connected() {
        assert!(start.elapsed() < Duration::from_secs(10), "receiver did not connect");
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(100));
}

/// Sends `n` messages one [`PERIOD`] apart (sleeping or spinning between them), each
/// stamped with its seq (from 1) and the time of sending when `stamp` (a transport that
/// does not stamp itself).
fn paced<M: Message + Synth>(mode: Mode, n: usize, stamp: bool, mut send: impl FnMut(&M)) {
    let mut msg = M::synth(1);
    let mut next = Instant::now();
    for i in 0..n {
        next += PERIOD;
        if stamp {
            let h = msg.header_mut();
            h.seq = i as u64 + 1;
            h.stamp_ns = now_ns();
            h.source_stamp_ns = h.stamp_ns;
        }
        send(&msg);
        wait_until(mode, next);
    }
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
        ("sem", "imu") => sem::receiver::<ImuSample>(n, spin, parts[4]),
        ("sem", "lidar") => sem::receiver::<LidarScan>(n, spin, parts[4]),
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
    let take = |received: &mut Vec<f64>, validated: &mut Vec<f64>, last_seq: &mut u64| {
        while let Ok(Some(sample)) = subscriber.receive() {
            let stamp = Message::header(&*sample).stamp_ns;
            *last_seq = (*last_seq).max(Message::header(&*sample).seq);
            let t_received = now_ns();
            let ok = sample.validate().is_ok();
            let t_validated = now_ns();
            assert!(ok, "benchmark message failed validation");
            received.push((t_received - stamp) as f64 / 1e3);
            validated.push((t_validated - stamp) as f64 / 1e3);
        }
    };
    // Until the sender's last message (its seq is n) or 20 s: with safe overflow a receiver
    // that was not scheduled for 4 periods (the buffer) loses the oldest, which is counted,
    // not waited for.
    let start = Instant::now();
    let mut last_seq = 0u64;
    while last_seq < n as u64 && start.elapsed() < Duration::from_secs(20) {
        if spin {
            let _ = listener.try_wait(|_| {});
            take(&mut received, &mut validated, &mut last_seq);
            continue;
        }
        ws.wait_and_process_once(|id| {
            if id.has_missed_deadline(&guard) {
                return CallbackProgression::Stop;
            }
            let _ = listener.try_wait(|_| {});
            take(&mut received, &mut validated, &mut last_seq);
            CallbackProgression::Continue
        })
        .unwrap();
        if start.elapsed() > Duration::from_secs(20) {
            break;
        }
    }
    print_column(&received);
    print_column(&validated);
    println!("{}", n.saturating_sub(received.len()));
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

/// iceoryx2's other cross-process event: a POSIX semaphore in shared memory
/// (`SemaphoreShmCountingBitSet`) instead of the default unix datagram socket. It has no file
/// descriptor, so it cannot be attached to a WaitSet (which every safenav service sleeps
/// in, beside its timers and signals): the receiver blocks in `Listener::timed_wait` on this
/// one topic alone. A service variant identical to `ipc::Service` but for its `Event`.
mod sem {
    use super::*;
    use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
    use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
    use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
    use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
    use iceoryx2_cal::*;

    #[derive(Debug, Clone)]
    pub struct SemService {}

    impl iceoryx2::service::Service for SemService {
        type StaticStorage = static_storage::recommended::Ipc;
        type ConfigSerializer = serialize::recommended::Recommended;
        type PersistentDynamicStorage<T: core::fmt::Debug + Send + Sync + ZeroCopySend + 'static> =
            dynamic_storage::recommended::PersistentIpc<T>;
        type Bag = bag::recommended::Recommended;
        type DynamicStorage<T: core::fmt::Debug + Send + Sync + ZeroCopySend + 'static> =
            dynamic_storage::recommended::Ipc<T>;
        type ServiceNameHasher = hash::recommended::Recommended;
        type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
        type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
        type Connection = zero_copy_connection::recommended::Ipc;
        type Event = event::SemaphoreShmCountingBitSet;
        type Monitoring = monitoring::recommended::Ipc;
        type Reactor = reactor::recommended::Ipc;
        type ArcThreadSafetyPolicy<T: Send + core::fmt::Debug + Abandonable> =
            arc_sync_policy::single_threaded::SingleThreaded<T>;
        type BlackboardMgmt<KeyType: Send + Sync + core::fmt::Debug + ZeroCopySend + 'static> =
            dynamic_storage::recommended::Ipc<KeyType>;
        type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
        type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
    }

    impl iceoryx2::service::internal::ServiceInternal<SemService> for SemService {}

    type Ports<M> = (
        Node<SemService>,
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<SemService, M, ()>,
        iceoryx2::service::port_factory::event::PortFactory<SemService>,
    );

    fn open<M: Message>(name: &str) -> Ports<M> {
        let node = NodeBuilder::new().create::<SemService>().expect("semaphore-event node");
        let service: ServiceName = name.try_into().expect("service name");
        let pubsub = node
            .service_builder(&service)
            .publish_subscribe::<M>()
            .subscriber_max_buffer_size(M::QOS.buffer)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .expect("pubsub service");
        let events = node.service_builder(&service).event().open_or_create().expect("event service");
        (node, pubsub, events)
    }

    pub fn measure<M: Message + Synth>(mode: Mode, samples: usize) -> Summary {
        let name = format!("safenav_bench/sem/{}/{}/{}", std::process::id(), M::SHORT, mode.name());
        let (_node, pubsub, events) = open::<M>(&name);
        let publisher = pubsub.publisher_builder().create().expect("publisher");
        let notifier = events.notifier_builder().create().expect("notifier");
        let child = spawn_child(format!("sem:{}:{}:{}:{name}", M::SHORT, samples + WARMUP, mode.name()), "unused");
        use iceoryx2::service::port_factory::PortFactory;
        await_receiver(|| {
            pubsub.dynamic_config().number_of_subscribers() > 0 && events.dynamic_config().number_of_listeners() > 0
        });
        paced(mode, samples + WARMUP, true, |msg: &M| {
            publisher.send_copy(*msg).expect("send");
            notifier.notify().expect("notify");
        });
        let (s, lost) = read_summaries(child, 1);
        report_lost("iceoryx2 semaphore event", lost, samples + WARMUP);
        s[0]
    }

    pub fn receiver<M: Message>(n: usize, spin: bool, name: &str) {
        let (_node, pubsub, events) = open::<M>(name);
        let subscriber = pubsub.subscriber_builder().create().expect("subscriber");
        let listener = events.listener_builder().create().expect("listener");
        let mut lat = Vec::with_capacity(n);
        let (start, mut last_seq) = (Instant::now(), 0u64);
        while last_seq < n as u64 && start.elapsed() < Duration::from_secs(20) {
            if spin {
                let _ = listener.try_wait(|_| {});
            } else {
                listener.timed_wait(|_| {}, Duration::from_secs(1)).expect("listener wait");
            }
            while let Ok(Some(sample)) = subscriber.receive() {
                let t = now_ns();
                let h = Message::header(&*sample);
                last_seq = last_seq.max(h.seq);
                lat.push((t - h.stamp_ns) as f64 / 1e3);
            }
        }
        print_column(&lat);
        println!("{}", n.saturating_sub(lat.len()));
    }
}
