//! An RPLiDAR A1/A2 on a pty: answers GET_INFO, GET_HEALTH, GET_SAMPLERATE,
//! GET_ACC_BOARD_FLAG, SET_MOTOR_PWM, STOP, RESET; streams SCAN (5-byte nodes) and legacy
//! EXPRESS_SCAN (84-byte capsules) from a range function; silent while idle; output paced
//! at 115200 baud.

use super::{DeviceLink, Fault, FaultKind, active};
use safenav_rplidar::protocol::{self as p, Capsule, Descriptor, Health, HealthStatus, Info, Node, SampleRate, cmd};
use std::collections::VecDeque;
use std::path::Path;
use std::time::Duration;

#[derive(Debug, Clone)]
pub struct RplidarConfig {
    pub info: Info,
    pub sample_rate: SampleRate,
    /// Rotation during SCAN and EXPRESS_SCAN (revolutions per second).
    pub scan_hz: f64,
    pub express_hz: f64,
    pub baud: u32,
    /// Error code GET_HEALTH reports during a `DeviceError` fault.
    pub error_code: u16,
}

impl Default for RplidarConfig {
    fn default() -> Self {
        Self {
            // An A1M8: model 0x18, firmware 1.29.
            info: Info {
                model: 0x18,
                firmware_minor: 29,
                firmware_major: 1,
                hardware: 7,
                serial: *b"SAFENAV-EMULATED",
            },
            // 2 kHz standard (5.5 Hz → 364 samples, ~1°), 4 kHz express (10 Hz → 400, 0.9°).
            sample_rate: SampleRate { standard_us: 500, express_us: 250 },
            scan_hz: 5.5,
            express_hz: 10.0,
            baud: 115_200,
            error_code: 0x8004,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Idle,
    Standard,
    Express { first: bool },
    Booting { until: f64 },
}

/// The device's behaviour, free of I/O: bytes in, bytes out, time passed in.
pub struct Device {
    cfg: RplidarConfig,
    parser: p::RequestParser,
    out: VecDeque<u8>,
    mode: Mode,
    motor_pwm: u16,
    next_sample_t: f64,
    angle_deg: f64,
    capsule: Vec<(f64, Option<f64>)>,
    /// Set while a `DeviceError` fault is active.
    pub failing: bool,
}

impl Device {
    pub fn new(cfg: RplidarConfig) -> Self {
        Self {
            cfg,
            parser: p::RequestParser::default(),
            out: VecDeque::new(),
            mode: Mode::Idle,
            motor_pwm: 660,
            next_sample_t: 0.0,
            angle_deg: 0.0,
            capsule: Vec::with_capacity(32),
            failing: false,
        }
    }

    pub fn is_scanning(&self) -> bool {
        matches!(self.mode, Mode::Standard | Mode::Express { .. })
    }

    fn respond(&mut self, d: Descriptor, payload: &[u8]) {
        let mut bytes = d.encode().to_vec();
        bytes.extend_from_slice(payload);
        super::enqueue(&mut self.out, bytes);
    }

    /// Bytes from the host.
    pub fn input(&mut self, bytes: &[u8], now: f64) {
        for req in self.parser.push(bytes) {
            self.handle(req, now);
        }
    }

    fn start_scan(&mut self, mode: Mode, now: f64) {
        self.mode = mode;
        self.next_sample_t = now;
        self.capsule.clear();
    }

    fn handle(&mut self, req: p::Request, now: f64) {
        if let Mode::Booting { until } = self.mode {
            if now < until {
                return; // still booting: the request is lost
            }
            self.mode = Mode::Idle;
        }
        match req.command {
            cmd::STOP => {
                self.mode = Mode::Idle;
                self.out.clear();
            }
            cmd::RESET => self.reboot(now),
            // While scanning a device takes only STOP and RESET.
            _ if self.is_scanning() => {}
            cmd::SCAN | cmd::FORCE_SCAN if !self.failing => {
                self.respond(p::SCAN_DESCRIPTOR, &[]);
                self.start_scan(Mode::Standard, now);
            }
            cmd::EXPRESS_SCAN if !self.failing => {
                self.respond(p::EXPRESS_DESCRIPTOR, &[]);
                self.start_scan(Mode::Express { first: true }, now);
            }
            cmd::GET_INFO => {
                let info = self.cfg.info.encode();
                self.respond(p::INFO_DESCRIPTOR, &info);
            }
            cmd::GET_HEALTH => {
                let health = if self.failing {
                    Health { status: HealthStatus::Error, error_code: self.cfg.error_code }
                } else {
                    Health { status: HealthStatus::Good, error_code: 0 }
                };
                self.respond(p::HEALTH_DESCRIPTOR, &health.encode());
            }
            cmd::GET_SAMPLERATE => {
                let r = self.cfg.sample_rate.encode();
                self.respond(p::SAMPLERATE_DESCRIPTOR, &r);
            }
            cmd::GET_ACC_BOARD_FLAG => {
                let flag: u32 = if self.cfg.info.series() >= 2 { 1 } else { 0 };
                self.respond(p::ACC_BOARD_DESCRIPTOR, &flag.to_le_bytes());
            }
            cmd::SET_MOTOR_PWM
                // An A1 receives this from generic hosts too: parsed, honoured by A2 only.
                if req.payload.len() == 2 => {
                    self.motor_pwm = u16::from_le_bytes([req.payload[0], req.payload[1]]);
                }
            _ => {} // unknown or unsupported (GET_LIDAR_CONF on firmware < 1.24): ignored
        }
    }

    /// Power cycle: scanning stops, queued output is lost, requests are ignored for 2 ms.
    pub fn reboot(&mut self, now: f64) {
        self.mode = Mode::Booting { until: now + 0.002 };
        self.out.clear();
        self.parser = p::RequestParser::default();
    }

    fn motor_running(&self) -> bool {
        self.cfg.info.series() < 2 || self.motor_pwm > 0
    }

    /// Produces the samples due by `now`. `measure(t, device_deg)` gives the range (m).
    pub fn generate(&mut self, now: f64, measure: &mut dyn FnMut(f64, f64) -> Option<f64>) {
        if self.failing && self.is_scanning() {
            self.mode = Mode::Idle; // a device in error state stops scanning
        }
        if !self.is_scanning() || !self.motor_running() {
            return;
        }
        let (period, hz) = match self.mode {
            Mode::Standard => (self.cfg.sample_rate.standard_us as f64 * 1e-6, self.cfg.scan_hz),
            _ => (self.cfg.sample_rate.express_us as f64 * 1e-6, self.cfg.express_hz),
        };
        let step = 360.0 * hz * period;
        // After a long gap (host stalled, emulator paused), skip ahead rather than burst.
        if now - self.next_sample_t > 0.5 {
            self.next_sample_t = now;
        }
        while self.next_sample_t <= now {
            let t = self.next_sample_t;
            let angle = self.angle_deg;
            let range = measure(t, angle);
            self.next_sample_t += period;
            self.angle_deg += step;
            let wrapped = self.angle_deg >= 360.0;
            if wrapped {
                self.angle_deg -= 360.0;
            }
            match self.mode {
                Mode::Standard => {
                    super::enqueue(&mut self.out, standard_node(angle, range, step).encode());
                }
                Mode::Express { first } => {
                    self.capsule.push((angle, range));
                    if self.capsule.len() == 32 {
                        let mut cabins = [(0u16, 0u16, 0u8, 0u8); 16];
                        let mm = |r: Option<f64>| r.map_or(0, |r| (r * 1000.0).round().min(16383.0) as u16);
                        for (k, c) in cabins.iter_mut().enumerate() {
                            *c = (mm(self.capsule[2 * k].1), mm(self.capsule[2 * k + 1].1), 0, 0);
                        }
                        let capsule = Capsule {
                            start: first,
                            start_angle_q6: (self.capsule[0].0 * 64.0).round() as u16 % (360 * 64),
                            cabins,
                        };
                        super::enqueue(&mut self.out, capsule.encode());
                        self.capsule.clear();
                        self.mode = Mode::Express { first: false };
                    }
                }
                _ => {}
            }
        }
    }

    pub fn pending(&self) -> usize {
        self.out.len()
    }

    pub fn take(&mut self, n: usize) -> Vec<u8> {
        let n = n.min(self.out.len());
        self.out.drain(..n).collect()
    }
}

/// The standard-scan sample the device sends for a range measured at `angle_deg`, the
/// revolution advancing `step_deg` per sample (fast mode feeds these to the driver's
/// assembler directly).
pub fn standard_node(angle_deg: f64, range_m: Option<f64>, step_deg: f64) -> Node {
    Node {
        start: angle_deg < step_deg, // first sample of a revolution
        quality: if range_m.is_some() { 47 } else { 0 },
        angle_q6: (angle_deg * 64.0).round() as u16 % (360 * 64),
        distance_q2: range_m.map_or(0, |r| (r * 4000.0).round().min(65535.0) as u16),
    }
}

/// Runs the emulator on a pty reachable at `link` until `stop()` says so. `clock()` is the
/// emulator's time (s); `measure(t, device_deg)` the range model.
pub fn run(
    link: &Path,
    cfg: RplidarConfig,
    faults: &[Fault],
    clock: &dyn Fn() -> f64,
    measure: &mut dyn FnMut(f64, f64) -> Option<f64>,
    stop: &dyn Fn() -> bool,
) -> std::io::Result<()> {
    let baud = cfg.baud;
    let mut device = Device::new(cfg);
    let mut port = DeviceLink::open("rplidar", link, faults, 0x05af_e4a7)?;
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
        device.failing = active(faults, FaultKind::DeviceError, now);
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
        device.generate(now, measure);
        port.send(now, dt, baud, 256.0, device.pending(), |n| device.take(n));
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use safenav_rplidar::protocol::{ExpressDecoder, NodeStream, encode_request};

    fn flat(_t: f64, _deg: f64) -> Option<f64> {
        Some(2.0)
    }

    #[test]
    fn answers_info_health_and_streams_a_standard_scan() {
        let mut d = Device::new(RplidarConfig::default());
        d.input(&encode_request(cmd::GET_INFO, &[]), 0.0);
        let out = d.take(usize::MAX);
        assert_eq!(&out[..7], &p::INFO_DESCRIPTOR.encode());
        assert_eq!(Info::decode(&out[7..]).unwrap().model, 0x18);
        d.generate(1.0, &mut flat);
        assert_eq!(d.pending(), 0, "silent while idle");
        d.input(&encode_request(cmd::SCAN, &[]), 1.0);
        d.generate(1.0 + 1.0 / 5.5, &mut flat);
        let out = d.take(usize::MAX);
        assert_eq!(&out[..7], &p::SCAN_DESCRIPTOR.encode());
        let mut nodes = Vec::new();
        NodeStream::default().push(&out[7..], |n| nodes.push(n));
        assert!((360..=370).contains(&nodes.len()), "{} samples in one revolution", nodes.len());
        assert!(nodes[0].start);
        assert!(nodes.iter().all(|n| (n.distance_m() - 2.0).abs() < 1e-3));
        d.input(&encode_request(cmd::STOP, &[]), 1.5);
        d.generate(2.0, &mut flat);
        assert_eq!(d.pending(), 0, "STOP ends the stream");
    }

    #[test]
    fn express_scan_capsules_decode_to_the_same_revolution() {
        let mut d = Device::new(RplidarConfig::default());
        d.input(&encode_request(cmd::EXPRESS_SCAN, &[0; 5]), 0.0);
        d.generate(0.25, &mut |_, deg: f64| Some(1.5 + 0.5 * deg.to_radians().sin()));
        let out = d.take(usize::MAX);
        assert_eq!(&out[..7], &p::EXPRESS_DESCRIPTOR.encode());
        let mut dec = ExpressDecoder::default();
        let mut nodes = Vec::new();
        for chunk in out[7..].chunks_exact(84) {
            dec.push(Capsule::decode(chunk.try_into().unwrap()).unwrap(), |n| nodes.push(n));
        }
        assert!(nodes.len() >= 900, "{}", nodes.len());
        for n in &nodes {
            let want = 1.5 + 0.5 * n.angle_deg().to_radians().sin();
            assert!((n.distance_m() - want).abs() < 0.005, "{} m at {}°", n.distance_m(), n.angle_deg());
        }
        assert!(nodes.iter().filter(|n| n.start).count() >= 2);
    }

    #[test]
    fn a_client_that_floods_commands_and_never_reads_gets_answers_dropped_not_memory_grown() {
        let mut d = Device::new(RplidarConfig::default());
        for _ in 0..100_000 {
            d.input(&encode_request(cmd::GET_HEALTH, &[]), 0.1);
        }
        assert!(
            d.pending() <= super::super::OUT_QUEUE_CAP && d.pending() > super::super::OUT_QUEUE_CAP / 2,
            "{}",
            d.pending()
        );
        // Whole answers only: the queue is a whole number of 10-byte health answers.
        assert_eq!(d.pending() % 10, 0, "{}", d.pending());
    }

    #[test]
    fn a_device_error_shows_in_health_and_stops_the_scan() {
        let mut d = Device::new(RplidarConfig::default());
        d.input(&encode_request(cmd::SCAN, &[]), 0.0);
        d.failing = true;
        d.generate(0.1, &mut flat);
        d.take(usize::MAX);
        d.input(&encode_request(cmd::GET_HEALTH, &[]), 0.1);
        let out = d.take(usize::MAX);
        let h = Health::decode(&out[7..10]).unwrap();
        assert_eq!(h.status, HealthStatus::Error);
        d.input(&encode_request(cmd::SCAN, &[]), 0.2);
        assert_eq!(d.pending(), 0, "no scan while failing");
    }
}
