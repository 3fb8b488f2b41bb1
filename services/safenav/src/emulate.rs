//! `safenav emulate DEVICE --link PATH`: one device emulator on its own, serving the default
//! world, so any client (ours or the vendor's tools) can be pointed at PATH.

use rand::SeedableRng;
use safenav_runtime::exit;
use safenav_runtime::shutdown::Shutdown;
use safenav_sim::emulator::{Fault, rplidar};
use safenav_sim::sensors::{LidarModel, Snapshot};
use std::path::Path;
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Device {
    Rplidar,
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
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let model = LidarModel::default();
    let result = match device {
        Device::Rplidar => {
            let mut cached: Option<(f64, Snapshot)> = None;
            let mut measure = |t: f64, deg: f64| {
                // The world moves slowly against the sample rate: re-place it every 10 ms.
                if cached.as_ref().is_none_or(|(at, _)| t - at > 0.01) {
                    let snap =
                        Snapshot { t, placed: world.placed(t), walls: world.walls.clone(), ..Snapshot::default() };
                    cached = Some((t, snap));
                }
                let snap = &cached.as_ref().expect("just set").1;
                model.measure(snap, deg, &mut rng)
            };
            eprintln!("rplidar emulator on {} (Ctrl-C to stop)", link.display());
            rplidar::run(link, rplidar::RplidarConfig::default(), faults, &clock, &mut measure, &|| {
                shutdown.requested().is_some()
            })
        }
    };
    result?;
    Ok(exit::OK)
}
