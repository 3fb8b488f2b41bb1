//! An Acconeer A121 exploration server on a pty, as the XM125's UART firmware is: answers
//! `get_system_info`, `get_sensor_info`, `set_uart_baudrate`, `setup` (metadata computed
//! from the configuration; configurations the sensor cannot run get an error status),
//! `start_streaming` and `stop_streaming`; anything else gets an error status. While
//! streaming it sends one result frame per frame period, synthesised from a target list,
//! with output paced at the baud rate.
//!
//! Frame synthesis, per range point `p` at `r = p × 2.5 mm` and target (distance `d`,
//! amplitude `A`): `A · exp(−½((r − d)/σ)²) · exp(j·4π·d/λ)`, with σ from the profile's
//! envelope width (exptool's mock: FWHM 16/30/54/76/132 points) and λ ≈ 4.96 mm, plus
//! complex Gaussian receiver noise that averaging `hwaas` pulses divides by √hwaas.
//!
//! Faults: a device error sends a `log` message and `{"status":"error","message":"sensor
//! error"}`, stops the stream and fails setup/start while it lasts; a reboot loses all state; unplug closes the
//! pty (and reboots: the module loses power).

use super::{DeviceLink, Fault, FaultKind, active, byte_budget};
use crate::radar::RadarTarget;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use safenav_a121::protocol::{
    BASE_STEP_M, Command, CommandReader, Iq, LogMessage, Metadata, Response, ResultInfo, SensorConfig, SensorInfo,
    SystemInfo, WAVELENGTH_M, encode_iq,
};
use std::collections::VecDeque;
use std::f64::consts::PI;
use std::path::Path;
use std::time::Duration;

/// Envelope FWHM per profile 1..=5, in 2.5 mm points (exptool's mock values).
const PROFILE_FWHM_POINTS: [f64; 5] = [16.0, 30.0, 54.0, 76.0, 132.0];

/// Seconds the server ignores its UART after a reset.
const BOOT_S: f64 = 0.2;

#[derive(Debug, Clone)]
pub struct A121Config {
    pub system_info: SystemInfo,
    pub serial: String,
    pub baud: u32,
    /// The rate when the host asks for `frame_rate` 0 (as fast as possible): what a UART
    /// sensibly carries.
    pub default_frame_rate_hz: f64,
    /// Receiver noise σ per I/Q component with `hwaas` 1 (LSB).
    pub noise_lsb: f64,
    pub temperature_c: i32,
    pub seed: u64,
}

impl Default for A121Config {
    fn default() -> Self {
        Self {
            system_info: SystemInfo {
                rss_version: "a121-v1.9.0".into(),
                sensor: "a121".into(),
                sensor_count: 1,
                ticks_per_second: 1_000_000,
                hw: Some("xm125".into()),
                max_baudrate: None,
            },
            serial: "SAFENAV-A121-EMU".into(),
            baud: 115_200,
            default_frame_rate_hz: 20.0,
            noise_lsb: 40.0,
            temperature_c: 25,
            seed: 0x0a12_1a12,
        }
    }
}

/// The sensor's Gaussian envelope σ (m) for a profile.
pub fn envelope_sigma_m(profile: u8) -> f64 {
    let fwhm = PROFILE_FWHM_POINTS[(profile.clamp(1, 5) - 1) as usize] * BASE_STEP_M;
    fwhm / (8.0 * 2f64.ln()).sqrt()
}

/// A model of the sweep timing, for `max_sweep_rate`: 16 pulses per average at the PRF
/// per point, plus 50 µs of overhead. The order of magnitude of the sensor's, not its
/// datasheet figure.
pub fn max_sweep_rate(cfg: &SensorConfig) -> f64 {
    let pulses: f64 = cfg.subsweeps.iter().map(|s| s.num_points as f64 * s.hwaas as f64 * 16.0 / s.prf.hz()).sum();
    1.0 / (pulses + 50e-6)
}

/// One frame of IQ for `targets`, and whether any sample clipped.
pub fn synthesize(cfg: &SensorConfig, targets: &[RadarTarget], noise_lsb: f64, rng: &mut impl Rng) -> (Vec<Iq>, bool) {
    let mut out = Vec::with_capacity(cfg.frame_data_length() as usize);
    let mut saturated = false;
    for _ in 0..cfg.sweeps_per_frame {
        for s in &cfg.subsweeps {
            let sigma = envelope_sigma_m(s.profile);
            let noise = Normal::new(0.0, noise_lsb / (s.hwaas.max(1) as f64).sqrt()).ok();
            for k in 0..s.num_points {
                let r = s.distance_m(k as f64);
                let (mut re, mut im) = (0.0, 0.0);
                for t in targets {
                    let env = t.amplitude * (-0.5 * ((r - t.distance_m) / sigma).powi(2)).exp();
                    let phase = 4.0 * PI * t.distance_m / WAVELENGTH_M;
                    re += env * phase.cos();
                    im += env * phase.sin();
                }
                if let Some(n) = noise {
                    re += n.sample(rng);
                    im += n.sample(rng);
                }
                let (q_re, clip_re) = to_i16(re);
                let (q_im, clip_im) = to_i16(im);
                saturated |= clip_re || clip_im;
                out.push((q_re, q_im));
            }
        }
    }
    (out, saturated)
}

fn to_i16(v: f64) -> (i16, bool) {
    let r = v.round();
    let clipped = r.clamp(i16::MIN as f64, i16::MAX as f64);
    (clipped as i16, clipped != r)
}

#[derive(Debug, Clone, Copy)]
struct Stream {
    next_frame_t: f64,
    period_s: f64,
    /// A frame was skipped because the link had not carried the previous one.
    delayed: bool,
}

/// The server's behaviour, free of I/O: bytes in, bytes out, time passed in.
pub struct Device {
    cfg: A121Config,
    reader: CommandReader,
    out: VecDeque<u8>,
    setup: Option<SensorConfig>,
    stream: Option<Stream>,
    booting_until: f64,
    /// Set while a `DeviceError` fault is active.
    pub failing: bool,
    /// The UART's rate; `set_uart_baudrate` changes it.
    pub baud: u32,
    rng: rand::rngs::StdRng,
    last_frame_bytes: usize,
}

impl Device {
    pub fn new(cfg: A121Config) -> Self {
        let rng = rand::rngs::StdRng::seed_from_u64(cfg.seed);
        let baud = cfg.baud;
        Self {
            cfg,
            reader: CommandReader::default(),
            out: VecDeque::new(),
            setup: None,
            stream: None,
            booting_until: f64::NEG_INFINITY,
            failing: false,
            baud,
            rng,
            last_frame_bytes: 0,
        }
    }

    pub fn is_streaming(&self) -> bool {
        self.stream.is_some()
    }

    fn respond(&mut self, r: Response) {
        super::enqueue(&mut self.out, r.encode());
    }

    fn error(&mut self, message: impl Into<String>) {
        self.respond(Response::Error(message.into()));
    }

    /// Bytes from the host. While booting they are lost.
    pub fn input(&mut self, bytes: &[u8], now: f64) {
        if now < self.booting_until {
            return;
        }
        for cmd in self.reader.push(bytes) {
            match cmd {
                Ok(c) => self.handle(c, now),
                Err(e) => self.error(format!("bad command: {e}")),
            }
        }
    }

    fn handle(&mut self, cmd: Command, now: f64) {
        match cmd {
            Command::GetSystemInfo => self.respond(Response::SystemInfo(self.cfg.system_info.clone())),
            Command::GetSensorInfo => {
                let info = SensorInfo { connected: true, serial: Some(self.cfg.serial.clone()) };
                self.respond(Response::SensorInfo(vec![info]));
            }
            Command::SetUartBaudrate(b) if b > 0 => {
                self.respond(Response::Ok { message: Some("set baudrate".into()) });
                self.baud = b;
            }
            Command::SetUartBaudrate(_) => self.error("baudrate must be > 0"),
            Command::Setup { sensor_id, config } => self.handle_setup(sensor_id, config),
            Command::StartStreaming => self.start(now),
            Command::StopStreaming => {
                self.stream = None;
                self.respond(Response::Stop);
            }
        }
    }

    fn handle_setup(&mut self, sensor_id: u32, config: SensorConfig) {
        if self.stream.is_some() {
            return self.error("setup while streaming: stop_streaming first");
        }
        if sensor_id != 1 {
            return self.error(format!("no sensor {sensor_id}: sensor_count is 1"));
        }
        if self.failing {
            return self.error("sensor error");
        }
        if let Err(e) = config.validate() {
            self.setup = None;
            return self.error(format!("invalid config: {e}"));
        }
        // The sensor cannot deliver frames faster than it measures them. A host asking for
        // more (frame_rate 1e300) got a period the stream's clock could not advance by, and
        // the emulator spun for ever, deaf to SIGTERM.
        let fastest = max_sweep_rate(&config) / config.sweeps_per_frame as f64;
        if config.frame_rate > fastest {
            self.setup = None;
            return self.error(format!(
                "invalid config: frame_rate {} Hz exceeds what this configuration measures ({fastest:.0} Hz)",
                safenav_runtime::config::show(config.frame_rate)
            ));
        }
        let meta = Metadata::for_config(&config, self.cfg.temperature_c, max_sweep_rate(&config));
        self.setup = Some(config);
        self.respond(Response::Metadata { tick_period: 0, metadata: vec![vec![meta]] });
    }

    fn start(&mut self, now: f64) {
        if self.failing {
            return self.error("sensor error");
        }
        let Some(setup) = &self.setup else { return self.error("start_streaming before setup") };
        if self.stream.is_some() {
            return self.error("already streaming");
        }
        let rate = if setup.frame_rate > 0.0 { setup.frame_rate } else { self.cfg.default_frame_rate_hz };
        self.stream = Some(Stream { next_frame_t: now, period_s: 1.0 / rate, delayed: false });
        self.respond(Response::Start);
    }

    /// A sensor error: logged and reported once, and the stream stops.
    pub fn fail(&mut self, now: f64) {
        self.failing = true;
        if self.stream.take().is_some() {
            self.respond(Response::Log(LogMessage {
                level: "ERROR".into(),
                timestamp: (now * 1000.0) as i64,
                module: "sensor".into(),
                log: "sensor 1: measurement failed".into(),
            }));
            self.error("sensor error");
        }
    }

    /// Power cycle: configuration, stream and queued output are lost; the UART is deaf
    /// for a moment.
    pub fn reboot(&mut self, now: f64) {
        self.setup = None;
        self.stream = None;
        self.out.clear();
        self.reader = CommandReader::default();
        self.booting_until = now + BOOT_S;
    }

    /// Produces the frames due by `now`; `targets(t)` gives what the sensor sees at `t`.
    pub fn generate(&mut self, now: f64, targets: &mut dyn FnMut(f64) -> Vec<RadarTarget>) {
        let Some(mut stream) = self.stream else { return };
        // After a long gap (emulator paused), skip ahead rather than burst.
        if now - stream.next_frame_t > 0.5 {
            stream.next_frame_t = now;
        }
        while stream.next_frame_t <= now {
            let t = stream.next_frame_t;
            stream.next_frame_t += stream.period_s;
            // More than a whole frame still queued: the link is behind, the server's buffers
            // are full, this frame is lost and the next one says so. (A frame of slack: this
            // process may wait for the CPU where a real UART would have kept sending.)
            if self.last_frame_bytes > 0 && self.out.len() > self.last_frame_bytes {
                stream.delayed = true;
                continue;
            }
            let Some(setup) = &self.setup else { break };
            let (iq, saturated) = synthesize(setup, &targets(t), self.cfg.noise_lsb, &mut self.rng);
            let info = ResultInfo {
                tick: self.tick(t),
                data_saturated: saturated,
                frame_delayed: stream.delayed,
                calibration_needed: false,
                temperature: self.cfg.temperature_c,
            };
            stream.delayed = false;
            let bytes = Response::Result { info: vec![vec![info]], payload: encode_iq(&iq) }.encode();
            self.last_frame_bytes = bytes.len();
            super::enqueue(&mut self.out, bytes);
        }
        self.stream = Some(stream);
    }

    /// The sensor clock, wrapping at 2³² like the real one.
    fn tick(&self, t: f64) -> u32 {
        ((t.max(0.0) * self.cfg.system_info.ticks_per_second as f64).round() as u64 & 0xFFFF_FFFF) as u32
    }

    pub fn pending(&self) -> usize {
        self.out.len()
    }

    pub fn take(&mut self, n: usize) -> Vec<u8> {
        let n = n.min(self.out.len());
        self.out.drain(..n).collect()
    }
}

/// Runs the emulator on a pty reachable at `link` until `stop()` says so. `clock()` is the
/// emulator's time (s); `targets(t)` what the sensor sees, called once per frame.
pub fn run(
    link: &Path,
    cfg: A121Config,
    faults: &[Fault],
    clock: &dyn Fn() -> f64,
    targets: &mut dyn FnMut(f64) -> Vec<RadarTarget>,
    stop: &dyn Fn() -> bool,
) -> std::io::Result<()> {
    let mut device = Device::new(cfg);
    let mut port = DeviceLink::open("a121", link, faults, 0x0a12_1fa1)?;
    let mut last = clock();
    let mut buf = [0u8; 512];
    while !stop() {
        let now = clock();
        let dt = (now - last).max(0.0);
        last = now;
        let turn = port.turn(now)?;
        for _ in 0..turn.reboots {
            device.reboot(now);
        }
        apply_device_error(&mut device, faults, now);
        if turn.unplugged {
            device.reboot(now);
        }
        if !turn.up {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        }
        let input = port.read(&mut buf);
        if !input.is_empty() {
            device.input(input, now);
        }
        device.generate(now, targets);
        // A real UART keeps sending while this process waits for the CPU: up to 100 ms of
        // link time carries over, more would be a burst no UART makes.
        let cap = byte_budget(device.baud, 0.1).max(64.0);
        port.send(now, dt, device.baud, cap, device.pending(), |n| device.take(n));
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

/// The onset and end of device errors.
fn apply_device_error(device: &mut Device, faults: &[Fault], now: f64) {
    let failing = active(faults, FaultKind::DeviceError, now);
    if failing && !device.failing {
        tracing::warn!("a121 emulator: sensor error");
        device.fail(now);
    }
    device.failing = failing;
}

#[cfg(test)]
mod tests {
    use super::*;
    use safenav_a121::config::A121Config as DriverConfig;
    use safenav_a121::detector::Detector;
    use safenav_a121::protocol::{MessageReader, decode_iq};

    fn replies(d: &mut Device) -> Vec<Response> {
        let mut r = MessageReader::default();
        r.push(&d.take(usize::MAX)).into_iter().map(|m| Response::decode(m.unwrap()).unwrap()).collect()
    }

    fn one(d: &mut Device) -> Response {
        let mut r = replies(d);
        assert_eq!(r.len(), 1, "{r:?}");
        r.remove(0)
    }

    fn person(_t: f64) -> Vec<RadarTarget> {
        vec![RadarTarget { distance_m: 1.234, amplitude: 1500.0, id: Some(2) }]
    }

    fn streaming(cfg: &SensorConfig) -> Device {
        let mut d = Device::new(A121Config::default());
        d.input(&Command::Setup { sensor_id: 1, config: cfg.clone() }.encode(), 0.0);
        d.input(&Command::StartStreaming.encode(), 0.0);
        d.take(usize::MAX);
        d
    }

    #[test]
    fn a_client_that_floods_commands_and_never_reads_gets_answers_dropped_not_memory_grown() {
        let mut d = Device::new(A121Config::default());
        let ask = Command::GetSystemInfo.encode();
        for _ in 0..20_000 {
            d.input(&ask, 0.0);
        }
        assert!(d.pending() <= super::super::OUT_QUEUE_CAP, "{} bytes queued", d.pending());
        assert!(d.pending() > super::super::OUT_QUEUE_CAP / 2, "answers queued up to the cap");
        let mut fresh = Device::new(A121Config::default());
        fresh.input(&ask, 0.0);
        assert_eq!(d.pending() % fresh.pending(), 0, "whole answers only: {} bytes", d.pending());
    }

    #[test]
    fn answers_system_and_sensor_info() {
        let mut d = Device::new(A121Config::default());
        d.input(&Command::GetSystemInfo.encode(), 0.0);
        let Response::SystemInfo(i) = one(&mut d) else { panic!() };
        assert_eq!(
            (i.rss_version.as_str(), i.sensor.as_str(), i.hw.as_deref()),
            ("a121-v1.9.0", "a121", Some("xm125"))
        );
        assert_eq!((i.sensor_count, i.ticks_per_second), (1, 1_000_000));
        d.input(&Command::GetSensorInfo.encode(), 0.0);
        let Response::SensorInfo(s) = one(&mut d) else { panic!() };
        assert!(s[0].connected);
        d.generate(1.0, &mut person);
        assert_eq!(d.pending(), 0, "silent while idle");
    }

    #[test]
    fn streams_frames_at_the_frame_rate_that_the_detector_reads() {
        let driver = DriverConfig::default();
        let cfg = driver.sensor_config();
        let mut d = Device::new(A121Config::default());
        d.input(&Command::Setup { sensor_id: 1, config: cfg.clone() }.encode(), 0.0);
        let Response::Metadata { metadata, .. } = one(&mut d) else { panic!() };
        assert_eq!(metadata[0][0].check(&cfg), Ok(()));
        assert!(metadata[0][0].max_sweep_rate > 20.0);
        d.input(&Command::StartStreaming.encode(), 0.0);
        assert_eq!(one(&mut d), Response::Start);
        let detector = Detector::new(driver.detector(), driver.grid());
        let mut frames = 0;
        for step in 1..=510 {
            d.generate(step as f64 * 0.002, &mut person);
            for r in replies(&mut d) {
                let Response::Result { info, payload } = r else { panic!("{r:?}") };
                assert!(!info[0][0].data_saturated && !info[0][0].frame_delayed);
                let peaks = detector.detect(&decode_iq(&payload).unwrap()).unwrap();
                assert_eq!(peaks.len(), 1, "{peaks:?}");
                assert!((peaks[0].distance_m - 1.234).abs() < 0.003, "{peaks:?}");
                frames += 1;
            }
        }
        assert_eq!(frames, 21, "frames at 0, 0.05, …, 1.0 s");
        d.input(&Command::StopStreaming.encode(), 1.02);
        assert_eq!(one(&mut d), Response::Stop);
        d.generate(2.0, &mut person);
        assert_eq!(d.pending(), 0, "stop ends the stream");
    }

    #[test]
    fn frame_rate_zero_means_the_default_and_ticks_count_microseconds() {
        let cfg = SensorConfig { frame_rate: 0.0, ..DriverConfig::default().sensor_config() };
        let mut d = streaming(&cfg);
        let mut ticks = Vec::new();
        for step in 0..=52 {
            d.generate(10.0 + step as f64 * 0.01, &mut person);
            for r in replies(&mut d) {
                if let Response::Result { info, .. } = r {
                    ticks.push(info[0][0].tick);
                }
            }
        }
        // Started at t = 0 with no frames generated: skipped ahead to 10 s, then 20 Hz.
        assert_eq!(ticks.len(), 11);
        assert!(ticks.windows(2).all(|w| w[1] - w[0] == 50_000), "{ticks:?}");
    }

    #[test]
    fn configurations_the_sensor_cannot_run_are_refused() {
        let mut d = Device::new(A121Config::default());
        let mut big = DriverConfig::default().sensor_config();
        big.sweeps_per_frame = 82; // 50 points × 82 = 4100 > 4095
        d.input(&Command::Setup { sensor_id: 1, config: big }.encode(), 0.0);
        let Response::Error(m) = one(&mut d) else { panic!() };
        assert!(m.contains("4095"), "{m}");
        d.input(&Command::StartStreaming.encode(), 0.0);
        assert_eq!(one(&mut d), Response::Error("start_streaming before setup".into()));
        // Faster frames than the sensor measures (1e300 Hz spun the emulator for ever).
        let fast = SensorConfig { frame_rate: 1e300, ..DriverConfig::default().sensor_config() };
        d.input(&Command::Setup { sensor_id: 1, config: fast }.encode(), 0.0);
        let Response::Error(m) = one(&mut d) else { panic!() };
        assert!(m.contains("frame_rate 1e300"), "{m}");
        d.input(b"{\"cmd\":\"self_destruct\"}\n", 0.0);
        let Response::Error(m) = one(&mut d) else { panic!() };
        assert!(m.contains("self_destruct"), "{m}");
        d.input(b"{\"cmd\":\n", 0.0);
        assert!(matches!(one(&mut d), Response::Error(_)));
        let setup2 = Command::Setup { sensor_id: 2, config: DriverConfig::default().sensor_config() };
        d.input(&setup2.encode(), 0.0);
        assert!(matches!(one(&mut d), Response::Error(m) if m.contains("no sensor 2")));
    }

    #[test]
    fn a_sensor_error_is_reported_and_stops_the_stream() {
        let mut d = streaming(&DriverConfig::default().sensor_config());
        d.generate(0.1, &mut person);
        d.take(usize::MAX);
        d.fail(0.1);
        let r = replies(&mut d);
        assert!(matches!(&r[0], Response::Log(l) if l.level == "ERROR"), "{r:?}");
        assert_eq!(r[1..], [Response::Error("sensor error".into())]);
        d.generate(1.0, &mut person);
        assert_eq!(d.pending(), 0);
        d.input(&Command::StartStreaming.encode(), 1.0);
        assert_eq!(one(&mut d), Response::Error("sensor error".into()));
        d.failing = false;
        d.input(&Command::StartStreaming.encode(), 2.0);
        assert_eq!(one(&mut d), Response::Start, "recovers once the error clears");
    }

    #[test]
    fn a_reboot_forgets_everything() {
        let mut d = streaming(&DriverConfig::default().sensor_config());
        d.generate(0.1, &mut person);
        d.reboot(0.1);
        assert_eq!(d.pending(), 0);
        d.input(&Command::GetSystemInfo.encode(), 0.15);
        assert_eq!(d.pending(), 0, "deaf while booting");
        d.generate(1.0, &mut person);
        assert_eq!(d.pending(), 0, "not streaming after a reboot");
        d.input(&Command::StartStreaming.encode(), 1.0);
        assert_eq!(one(&mut d), Response::Error("start_streaming before setup".into()));
    }

    #[test]
    fn a_link_that_cannot_keep_up_delays_frames() {
        let mut d = streaming(&DriverConfig::default().sensor_config());
        // Nobody drains the output for 0.2 s: two frames queue up, the next three are lost.
        d.generate(0.2, &mut person);
        let frames = replies(&mut d);
        assert_eq!(frames.len(), 2);
        assert!(frames.iter().all(|f| matches!(f, Response::Result { info, .. } if !info[0][0].frame_delayed)));
        d.generate(0.25, &mut person);
        let Response::Result { info, .. } = one(&mut d) else { panic!() };
        assert!(info[0][0].frame_delayed);
    }

    #[test]
    fn synthesis_saturates_and_averages() {
        let cfg = DriverConfig::default().sensor_config();
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let close = [RadarTarget { distance_m: 0.12, amplitude: 2e5, id: None }];
        assert!(synthesize(&cfg, &close, 40.0, &mut rng).1, "a reflector at 12 cm clips");
        let sd = |hwaas: u32, rng: &mut rand::rngs::StdRng| {
            let mut c = cfg.clone();
            c.subsweeps[0].hwaas = hwaas;
            let v: Vec<f64> = (0..40).flat_map(|_| synthesize(&c, &[], 40.0, rng).0).map(|s| s.0 as f64).collect();
            (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
        };
        let (one_avg, sixteen) = (sd(1, &mut rng), sd(16, &mut rng));
        assert!((one_avg - 40.0).abs() < 3.0 && (sixteen - 10.0).abs() < 1.0, "{one_avg} {sixteen}");
        assert!((envelope_sigma_m(3) * (8.0 * 2f64.ln()).sqrt() - 0.135).abs() < 1e-12);
    }
}
