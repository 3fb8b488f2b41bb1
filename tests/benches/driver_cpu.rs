//! CPU used by each driver per second of data, against its emulator over a real pty
//! (release builds). Goal: each well under 2 % of one core.
//!
//! `cargo build --release --workspace --bins && cargo bench -p safenav-tests --bench driver_cpu [-- --seconds N]`

use ipc_types::{ImuSample, LidarScan, RadarDetections};
use safenav_tests::rig::Rig;
use std::time::{Duration, Instant};

/// utime + stime of a process, in seconds.
fn cpu_seconds(pid: i32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("process alive");
    // Fields after the parenthesised command name; utime and stime are the 14th and 15th.
    let rest = &stat[stat.rfind(')').expect("comm") + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap();
    // SAFETY: sysconf has no preconditions.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

fn measure(
    name: &str,
    device: &str,
    driver: &str,
    config: Option<&str>,
    secs: f64,
    count: impl Fn(&Rig, f64) -> usize,
) {
    let rig = Rig::start(device, driver, &[], config);
    // Past initialisation (the BNO055 reset alone takes 650 ms).
    std::thread::sleep(Duration::from_secs(3));
    let (d0, e0, t0) = (cpu_seconds(rig.driver.pid()), cpu_seconds(rig.emulator.pid()), Instant::now());
    let n = count(&rig, secs);
    let wall = t0.elapsed().as_secs_f64();
    let (d1, e1) = (cpu_seconds(rig.driver.pid()), cpu_seconds(rig.emulator.pid()));
    let pct = 100.0 * (d1 - d0) / wall;
    println!(
        "{name:<28} driver {pct:>5.2} % of a core ({:.1} msg/s); emulator {:>5.2} %; goal < 2 %: {}",
        n as f64 / secs,
        100.0 * (e1 - e0) / wall,
        if pct < 2.0 { "met" } else { "NOT met" }
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let secs = args
        .iter()
        .position(|a| a == "--seconds")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(10.0);
    println!("driver CPU over {secs} s of data (utime + stime from /proc)");
    measure("rplidar standard 5.5 Hz", "rplidar", "safenav-rplidar", None, secs, |r, s| {
        r.collect::<LidarScan>(s).len()
    });
    measure("rplidar express 10 Hz", "rplidar", "safenav-rplidar", Some("scan_mode = \"express\"\n"), secs, |r, s| {
        r.collect::<LidarScan>(s).len()
    });
    measure("bno055 100 Hz", "bno055", "safenav-bno055", None, secs, |r, s| r.collect::<ImuSample>(s).len());
    measure("a121 20 Hz", "a121", "safenav-a121", None, secs, |r, s| r.collect::<RadarDetections>(s).len());
}
