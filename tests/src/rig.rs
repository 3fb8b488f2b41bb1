//! A device emulator and its driver, connected through a real pty, for driver tests.

use crate::harness::{Child, TestDomain, bin, wait_until};
use ipc_types::topics::Message;
use safenav_runtime::ipc::{Domain, Ipc};
use std::time::{Duration, Instant};

pub struct Rig {
    pub d: TestDomain,
    pub emulator: Child,
    pub driver: Child,
}

impl Rig {
    /// `safenav emulate DEVICE --link … EMULATOR_ARGS` and `DRIVER --device … [--config]`.
    pub fn start(device: &str, driver: &str, emulator_args: &[&str], driver_config: Option<&str>) -> Self {
        let d = TestDomain::new();
        let link = d.dir().join(device);
        let link_s = link.to_str().unwrap().to_owned();
        let mut args = vec!["emulate", device, "--link", &link_s];
        args.extend_from_slice(emulator_args);
        let emulator = d.spawn(&bin("safenav"), &args);
        assert!(wait_until(Duration::from_secs(10), || link.exists()), "no pty link for {device}");
        let mut dargs = vec!["--device".to_string(), link_s.clone()];
        if let Some(cfg) = driver_config {
            let path = d.dir().join(format!("{device}.toml"));
            std::fs::write(&path, cfg).unwrap();
            dargs.extend(["--config".to_string(), path.to_str().unwrap().to_owned()]);
        }
        let dargs: Vec<&str> = dargs.iter().map(String::as_str).collect();
        let driver = d.spawn(&bin(driver), &dargs);
        Self { d, emulator, driver }
    }

    /// Collects messages of `M` for `secs` seconds, with their receive time.
    pub fn collect<M: Message>(&self, secs: f64) -> Vec<(Instant, Box<M>)> {
        let ipc = Ipc::open("test-collector", &Domain::new(self.d.name()).unwrap()).unwrap();
        let sub = ipc.subscriber::<M>().unwrap();
        let start = Instant::now();
        let mut out = Vec::new();
        while start.elapsed().as_secs_f64() < secs {
            let _ = sub.receive_each(|s| out.push((Instant::now(), Box::new(*s))));
            std::thread::sleep(Duration::from_millis(5));
        }
        out
    }

    pub fn logs(&self) -> String {
        format!("--- driver\n{}\n--- emulator\n{}", self.driver.stderr(), self.emulator.stderr())
    }

    /// The driver's latest health counters.
    pub fn health_counters(&self, service: &str) -> Option<Vec<u64>> {
        let (status, out, _) = self.d.run(
            &bin("safenav"),
            &["echo", "health", "--count", "3", "--json", "--timeout", "5"],
            Duration::from_secs(10),
        );
        assert!(status.success());
        crate::harness::json_lines(&out)
            .iter()
            .rev()
            .find(|h| h["service"] == service)
            .map(|h| h["counters"].as_array().unwrap().iter().map(|c| c.as_u64().unwrap()).collect())
    }
}

/// Rate (Hz) from source stamps, and the largest gap between receive times (s).
pub fn rate_and_gap<M: Message>(msgs: &[(Instant, Box<M>)]) -> (f64, f64) {
    let t: Vec<f64> = msgs.iter().map(|(_, m)| m.header().source_stamp_ns as f64 / 1e9).collect();
    let rate = if t.len() > 1 { (t.len() - 1) as f64 / (t[t.len() - 1] - t[0]) } else { 0.0 };
    let gap = msgs.windows(2).map(|w| (w[1].0 - w[0].0).as_secs_f64()).fold(0.0, f64::max);
    (rate, gap)
}
