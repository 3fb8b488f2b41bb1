//! The simulator process with the real drivers on its emulated devices, the real watchdog
//! and base, and stand-ins for the EKF and NMPC: the robot moves when commanded, the
//! sensors see it move, and it stops when the controller dies.

use ipc_types::{GroundTruth, ImuSample, LidarScan};
use safenav_runtime::ipc::{Domain, Ipc};
use safenav_tests::harness::{TestDomain, bin, wait_until};
use std::time::{Duration, Instant};

/// One full stack at a time: two on two cores would race for the CPU.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn scenario(name: &str) -> String {
    format!("{}/../config/scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"))
}

/// The simulator, the three real drivers, watchdog and base, an EKF (real or stand-in) and
/// a stand-in NMPC driving straight at `v`.
struct Loop {
    d: TestDomain,
    children: Vec<safenav_tests::harness::Child>,
    nmpc: safenav_tests::harness::Child,
}

impl Loop {
    fn start(scenario_name: &str, real_ekf: bool, v: &str) -> Self {
        let d = TestDomain::new();
        let links = d.dir().join("dev");
        let links_s = links.to_str().unwrap().to_owned();
        let sim = d.spawn(&bin("safenav-sim"), &["--scenario", &scenario(scenario_name), "--links", &links_s]);
        let mut children = vec![sim];
        let devices = ["rplidar", "bno055", "a121"];
        assert!(wait_until(Duration::from_secs(10), || devices.iter().all(|n| links.join(n).exists())));
        for (name, driver) in devices.iter().zip(["safenav-rplidar", "safenav-bno055", "safenav-a121"]) {
            children.push(d.spawn(&bin(driver), &["--device", &format!("{links_s}/{name}")]));
        }
        children.push(d.spawn(&bin("safenav-watchdog"), &[]));
        children.push(d.spawn(&bin("safenav-base"), &[]));
        let standin = bin("standin");
        if real_ekf {
            children.push(d.spawn(&bin("safenav-ekf"), &[]));
        } else {
            children.push(d.spawn(&standin, &["--name", "ekf", "publish", "--topic", "state", "--rate", "10"]));
        }
        let nmpc = d.spawn(&standin, &["--name", "nmpc", "publish", "--topic", "command", "--rate", "10.2", "--v", v]);
        Self { d, children, nmpc }
    }

    fn logs(&self) -> String {
        self.children.iter().map(|c| format!("--- {}\n{}", c.tag(), c.stderr())).collect()
    }
}

#[test]
fn the_closed_loop_moves_the_robot_and_the_sensors_see_it() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let l = Loop::start("straight", false, "0.15");
    let (d, nmpc) = (&l.d, &l.nmpc);

    let ipc = Ipc::open("test-sim", &Domain::new(d.name()).unwrap()).unwrap();
    let truth = ipc.subscriber::<GroundTruth>().unwrap();
    let lidar = ipc.subscriber::<LidarScan>().unwrap();
    let imu = ipc.subscriber::<ImuSample>().unwrap();
    let mut truths: Vec<GroundTruth> = Vec::new();
    let mut scans: Vec<Box<LidarScan>> = Vec::new();
    let mut imus: Vec<ImuSample> = Vec::new();
    let poll =
        |secs: f64, truths: &mut Vec<GroundTruth>, scans: &mut Vec<Box<LidarScan>>, imus: &mut Vec<ImuSample>| {
            let start = Instant::now();
            while start.elapsed().as_secs_f64() < secs {
                let _ = truth.receive_each(|m| truths.push(*m));
                let _ = lidar.receive_each(|m| scans.push(Box::new(*m)));
                let _ = imu.receive_each(|m| imus.push(*m));
                std::thread::sleep(Duration::from_millis(5));
            }
        };
    // Start-up (drivers' init, the watchdog's three fresh commands), then drive.
    let started = Instant::now();
    while !truths.iter().any(|t| t.speed_mps > 0.1) {
        assert!(started.elapsed() < Duration::from_secs(20), "the robot never moved\n{}", l.logs());
        poll(0.2, &mut truths, &mut scans, &mut imus);
    }
    poll(0.5, &mut truths, &mut scans, &mut imus); // past the wheels' spin-up
    truths.clear();
    scans.clear();
    imus.clear();
    poll(3.0, &mut truths, &mut scans, &mut imus);

    let (first, last) = (truths.first().unwrap(), truths.last().unwrap());
    let rate = (truths.len() - 1) as f64 / (last.sim_time_s - first.sim_time_s);
    assert!((rate - 50.0).abs() < 5.0, "truth at {rate:.1} Hz");
    let speed = (last.pose.x - first.pose.x) / (last.sim_time_s - first.sim_time_s);
    assert!((speed - 0.15).abs() < 0.01, "driven at {speed:.3} m/s");
    assert!(last.pose.y.abs() < 0.1 && last.pose.yaw.abs() < 0.1, "{:?}", last.pose);

    // The LiDAR sees the rear wall (x = -1) recede as the robot advances.
    let mut errors = Vec::new();
    for s in scans.iter().skip(1) {
        let at = s.header.source_stamp_ns;
        let t = truths.iter().min_by_key(|t| t.header.stamp_ns.abs_diff(at)).unwrap();
        let rear = s
            .points()
            .iter()
            .filter(|p| ((p.angle_rad as f64).to_degrees() - 180.0).abs() < 1.0)
            .map(|p| p.range_m as f64);
        for r in rear {
            errors.push(r - (t.pose.x + 1.0));
        }
    }
    assert!(errors.len() > 5, "no rear samples");
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    assert!(mean.abs() < 0.08, "rear wall range error {mean:.3} m over {} samples", errors.len());
    let gz = imus.iter().map(|m| m.gyro_radps[2]).sum::<f64>() / imus.len() as f64;
    let az = imus.iter().map(|m| m.accel_mps2[2]).sum::<f64>() / imus.len() as f64;
    assert!(imus.len() > 250, "{} IMU samples in 3 s", imus.len());
    assert!(gz.abs() < 0.005 && (az - 9.80665).abs() < 0.02, "gyro z {gz}, accel z {az}");

    // Kill the controller: the base zeroes, the wheels spin down.
    nmpc.signal(libc::SIGKILL);
    let killed_at = ipc_types::now_ns();
    truths.clear();
    poll(1.0, &mut truths, &mut scans, &mut imus);
    let stopped = truths.iter().find(|t| t.speed_mps.abs() < 0.005).expect("the robot did not stop");
    let after = (stopped.header.stamp_ns - killed_at) as f64 / 1e6;
    assert!(after < 400.0, "robot still moving {after:.0} ms after the kill");
    println!(
        "closed loop: {speed:.3} m/s, rear-wall error {mean:.3} m, stopped {after:.0} ms after the NMPC was killed"
    );
}

#[test]
fn the_ekf_follows_the_robot_from_imu_and_applied_motion() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    use ipc_types::StateEstimate;
    let l = Loop::start("experiment", true, "0.1");
    let ipc = Ipc::open("test-ekf", &Domain::new(l.d.name()).unwrap()).unwrap();
    let truth = ipc.subscriber::<GroundTruth>().unwrap();
    let state = ipc.subscriber::<StateEstimate>().unwrap();
    let mut truths: Vec<GroundTruth> = Vec::new();
    let mut states: Vec<Box<StateEstimate>> = Vec::new();
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < 9.0 {
        let _ = truth.receive_each(|m| truths.push(*m));
        let _ = state.receive_each(|m| states.push(Box::new(*m)));
        std::thread::sleep(Duration::from_millis(5));
    }
    let moving = truths.iter().filter(|t| t.speed_mps > 0.05).count();
    assert!(moving > 100, "the robot hardly moved\n{}", l.logs());
    let (mut pos_err, mut vel_err) = (Vec::new(), Vec::new());
    for s in states.iter().filter(|s| s.stale & ipc_types::stale::ESTIMATE == 0) {
        let Some(t) = truths.iter().min_by_key(|t| t.header.stamp_ns.abs_diff(s.header.stamp_ns)) else { continue };
        if t.header.stamp_ns.abs_diff(s.header.stamp_ns) > 15_000_000 {
            continue;
        }
        pos_err.push((s.pose.x - t.pose.x).hypot(s.pose.y - t.pose.y));
        vel_err.push((s.speed_mps - t.speed_mps).abs());
    }
    assert!(pos_err.len() > 50, "{} comparable estimates\n{}", pos_err.len(), l.logs());
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (pe, ve) = (mean(&pos_err), mean(&vel_err));
    assert!(pe < 0.10, "position error mean {pe:.3} m");
    assert!(ve < 0.02, "speed error mean {ve:.4} m/s");
    // The two static obstacles ahead (r = 0.1 at (1, 0) and (2, 0)) are tracked.
    let last = states.last().unwrap();
    let found = |c: [f64; 2]| last.tracks().iter().any(|t| (t.position[0] - c[0]).hypot(t.position[1] - c[1]) < 0.15);
    assert!(
        found([1.0, 0.0]) || found([2.0, 0.0]),
        "tracks: {:?}",
        last.tracks().iter().map(|t| t.position).collect::<Vec<_>>()
    );
    println!(
        "ekf in the loop: position error mean {pe:.4} m, speed error mean {ve:.4} m/s over {} estimates",
        pos_err.len()
    );
}
