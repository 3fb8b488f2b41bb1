//! `safenav emulate DEVICE --link PATH`: one device emulator on its own, serving the default
//! world (robot standing at the origin), so any client (ours or the vendor's tools) can be
//! pointed at PATH.

use rand::SeedableRng;
use safenav_runtime::exit;
use safenav_runtime::shutdown::Shutdown;
use safenav_sim::emulator::{Fault, bno055, rplidar};
use safenav_sim::sensors::{ImuModel, LidarModel, Snapshot};
use safenav_sim::world::World;
use std::path::Path;
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Device {
    Rplidar,
    Bno055,
    A121,
}

pub fn run(
    device: Device,
    link: &Path,
    faults: &[Fault],
    seed: u64,
    shutdown: &Shutdown,
) -> Result<i32, Box<dyn std::error::Error>> {
    let world = safenav_sim::default_world();
    let start = Instant::now();
    let clock = move || start.elapsed().as_secs_f64();
    let stop = || shutdown.requested().is_some();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    eprintln!("{device:?} emulator on {} (Ctrl-C to stop)", link.display());
    match device {
        Device::Rplidar => {
            let model = LidarModel::default();
            let mut snapshots = Snapshots::new(&world);
            let mut measure = |t: f64, deg: f64| model.measure(snapshots.at(t), deg, &mut rng);
            rplidar::run(link, rplidar::RplidarConfig::default(), faults, &clock, &mut measure, &stop)?;
        }
        Device::Bno055 => {
            let mut model = ImuModel::default();
            let mut snapshots = Snapshots::new(&world);
            let mut reading = |t: f64, dt: f64| model.measure(snapshots.at(t), dt, &mut rng);
            bno055::run(link, bno055::Bno055Config::default(), faults, &clock, &mut reading, &stop)?;
        }
        Device::A121 => {
            use safenav_sim::emulator::a121;
            // The sensor itself sees beyond the driver's 3 m window (9.6 m at 15.6 MHz PRF).
            let model = safenav_sim::radar::RadarModel { range_max_m: 7.0, ..Default::default() };
            let mut snapshots = Snapshots::new(&world);
            let mut targets = |t: f64| model.measure(snapshots.at(t), &mut rng);
            a121::run(link, a121::A121Config::default(), faults, &clock, &mut targets, &stop)?;
        }
    }
    Ok(exit::OK)
}

/// The world re-placed at most every 10 ms: it moves slowly against sensor sample rates.
struct Snapshots<'w> {
    world: &'w World,
    current: Snapshot,
    valid: bool,
}

impl<'w> Snapshots<'w> {
    fn new(world: &'w World) -> Self {
        Self { world, current: Snapshot::default(), valid: false }
    }

    fn at(&mut self, t: f64) -> &Snapshot {
        if !self.valid || t - self.current.t > 0.01 {
            self.current =
                Snapshot { t, placed: self.world.placed(t), walls: self.world.walls.clone(), ..Snapshot::default() };
            self.valid = true;
        }
        &self.current
    }
}
