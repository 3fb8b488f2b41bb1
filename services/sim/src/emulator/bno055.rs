//! A BNO055 in UART mode on a pty: page-0 and page-1 registers, OPR_MODE with its switch
//! times, SYS_TRIGGER reset with its boot time, UNIT_SEL honoured in the data registers,
//! every status code, and the real quirks: the first frame after power-up is lost, reads
//! now and then answer BUS_OVER_RUN, a reset is not acknowledged, and a frame whose bytes
//! are spaced too far apart ends in RECEIVE_CHARACTER_TIMEOUT. Each quirk is a field of
//! [`Bno055Config`]. The lost frame is a power-on quirk only: a client that resets the chip,
//! waits out the boot and writes its power mode (as common UART libraries do) gets that
//! write acknowledged, as from a real chip.

use super::{DeviceLink, Fault, FaultKind, active};
use crate::sensors::ImuReading;
use rand::{Rng, SeedableRng};
use safenav_bno055::protocol::{self as p, Burst, Frame, FrameParser, Status, Units, reg};
use std::collections::VecDeque;
use std::path::Path;
use std::time::Duration;

#[derive(Debug, Clone)]
pub struct Bno055Config {
    /// Power-on or RST_SYS until the device answers (s).
    pub boot_s: f64,
    pub config_to_any_s: f64,
    pub any_to_config_s: f64,
    /// Chance that a data read answers BUS_OVER_RUN while fusion runs.
    pub overrun_probability: f64,
    /// Longest gap between two bytes of one frame (s).
    pub inter_byte_timeout_s: f64,
    /// The first frame after power-up is lost (the chip's UART wakes on it).
    pub lose_first_frame_after_power_on: bool,
    /// The same after each RST_SYS (off: a real chip answers the first write after a reset).
    pub lose_first_frame_after_reset: bool,
    pub baud: u32,
    pub seed: u64,
}

impl Default for Bno055Config {
    fn default() -> Self {
        Self {
            boot_s: 0.65,
            config_to_any_s: 0.007,
            any_to_config_s: 0.019,
            overrun_probability: 0.01,
            inter_byte_timeout_s: 0.02,
            lose_first_frame_after_power_on: true,
            lose_first_frame_after_reset: false,
            baud: 115_200,
            seed: 55,
        }
    }
}

/// Registers writable only in CONFIG mode (page 0).
fn config_only(register: u8) -> bool {
    matches!(register, reg::UNIT_SEL | reg::AXIS_MAP_CONFIG | reg::AXIS_MAP_SIGN | 0x40 | 0x55..=0x6A)
}

/// The chip, free of I/O: bytes and time in, bytes out.
pub struct Device {
    cfg: Bno055Config,
    pages: [[u8; 128]; 2],
    parser: FrameParser,
    last_byte_s: f64,
    out: VecDeque<u8>,
    booting_until: f64,
    lose_next_frame: bool,
    /// The mode being switched to and when the switch completes.
    pending_mode: Option<(u8, f64)>,
    rng: rand::rngs::StdRng,
    /// Set while a `DeviceError` fault is active.
    pub failing: bool,
}

impl Device {
    /// Powered on at `now`: booting, then the first frame is lost.
    pub fn new(cfg: Bno055Config, now: f64) -> Self {
        let rng = rand::rngs::StdRng::seed_from_u64(cfg.seed);
        let mut d = Self {
            cfg,
            pages: [[0; 128]; 2],
            parser: FrameParser::default(),
            last_byte_s: now,
            out: VecDeque::new(),
            booting_until: now,
            lose_next_frame: false,
            pending_mode: None,
            rng,
            failing: false,
        };
        d.reset(now);
        d.lose_next_frame = d.cfg.lose_first_frame_after_power_on;
        d
    }

    /// RST_SYS (and power-on): registers to their defaults, booting for `boot_s`.
    fn reset(&mut self, now: f64) {
        let mut p0 = [0u8; 128];
        p0[0x00] = p::CHIP_ID;
        p0[0x01] = 0xFB;
        p0[0x02] = 0x32;
        p0[0x03] = 0x0F;
        p0[0x04] = 0x11;
        p0[0x05] = 0x03;
        p0[0x06] = 0x15;
        p0[reg::ST_RESULT as usize] = 0x0F;
        p0[reg::UNIT_SEL as usize] = 0x80;
        p0[reg::AXIS_MAP_CONFIG as usize] = 0x24;
        let mut p1 = [0u8; 128];
        p1[0x08] = 0x0D; // ACC_Config
        p1[0x09] = 0x6D; // MAG_Config
        p1[0x0A] = 0x38; // GYR_Config_0
        self.pages = [p0, p1];
        self.parser = FrameParser::default();
        self.out.clear();
        self.pending_mode = None;
        self.booting_until = now + self.cfg.boot_s;
        self.lose_next_frame = self.cfg.lose_first_frame_after_reset;
    }

    fn page(&self) -> usize {
        (self.pages[0][reg::PAGE_ID as usize] & 1) as usize
    }

    fn mode(&self) -> u8 {
        self.pages[0][reg::OPR_MODE as usize] & 0x0F
    }

    fn status(&mut self, s: Status) {
        super::enqueue(&mut self.out, [p::STATUS, s.code()]);
    }

    pub fn input(&mut self, bytes: &[u8], now: f64) {
        for &b in bytes {
            if now < self.booting_until {
                continue; // the UART engine is not up yet
            }
            if self.parser.has_partial() && now - self.last_byte_s > self.cfg.inter_byte_timeout_s {
                self.parser.abandon();
                self.status(Status::ReceiveCharacterTimeout);
            }
            self.last_byte_s = now;
            match self.parser.push(b) {
                None => {}
                Some(Err(s)) => self.status(s),
                Some(Ok(frame)) => {
                    if std::mem::take(&mut self.lose_next_frame) {
                        continue; // the first frame after power-up is lost
                    }
                    self.handle(frame, now);
                }
            }
        }
    }

    fn handle(&mut self, frame: Frame, now: f64) {
        match frame {
            Frame::Read { register, len } => {
                if register as usize + len as usize > 128 {
                    return self.status(Status::InvalidAddress);
                }
                let data_read = self.page() == 0 && register < reg::SYS_STATUS;
                if self.failing && data_read {
                    return self.status(Status::ReadFail);
                }
                if data_read && self.mode() != p::MODE_CONFIG && self.rng.random_bool(self.cfg.overrun_probability) {
                    return self.status(Status::BusOverRun);
                }
                let page = self.page();
                let data = &self.pages[page][register as usize..register as usize + len as usize];
                let answer: Vec<u8> = [p::READ_OK, len].into_iter().chain(data.iter().copied()).collect();
                super::enqueue(&mut self.out, answer);
            }
            Frame::Write { register, data } => self.write(register, &data, now),
        }
    }

    fn write(&mut self, register: u8, data: &[u8], now: f64) {
        if register as usize + data.len() > 128 {
            return self.status(Status::InvalidAddress);
        }
        let page = self.page();
        if register == reg::PAGE_ID {
            self.pages[0][reg::PAGE_ID as usize] = data[0] & 1;
            return self.status(Status::WriteSuccess);
        }
        let configuring = self.mode() == p::MODE_CONFIG && self.pending_mode.is_none();
        if page == 1 || (page == 0 && config_only(register)) {
            if !configuring {
                return self.status(Status::WriteFail);
            }
            self.pages[page][register as usize..register as usize + data.len()].copy_from_slice(data);
            return self.status(Status::WriteSuccess);
        }
        match register {
            reg::SYS_TRIGGER if data[0] & p::RST_SYS != 0 => self.reset(now), // no ack: it reboots
            reg::SYS_TRIGGER | reg::PWR_MODE => {
                self.pages[0][register as usize] = data[0] & !p::RST_SYS;
                self.status(Status::WriteSuccess);
            }
            reg::OPR_MODE => {
                let to = data[0] & 0x0F;
                let delay = if to == p::MODE_CONFIG { self.cfg.any_to_config_s } else { self.cfg.config_to_any_s };
                self.pending_mode = Some((to, now + delay));
                self.status(Status::WriteSuccess);
            }
            r if r < reg::UNIT_SEL => self.status(Status::WriteDisabled), // data and status: read-only
            _ => {
                self.pages[0][register as usize..register as usize + data.len()].copy_from_slice(data);
                self.status(Status::WriteSuccess);
            }
        }
    }

    /// Advances time: completes mode switches and, while fusing, refreshes the data
    /// registers from `reading`.
    pub fn update(&mut self, now: f64, reading: &ImuReading) {
        if let Some((mode, at)) = self.pending_mode
            && now >= at
        {
            self.pages[0][reg::OPR_MODE as usize] = mode;
            self.pending_mode = None;
        }
        let fusing = self.mode() == p::MODE_NDOF && self.pending_mode.is_none();
        self.pages[0][reg::SYS_STATUS as usize] = match (self.failing, fusing) {
            (true, _) => p::SYS_ERROR,
            (false, true) => p::SYS_FUSION_RUNNING,
            (false, false) => 0,
        };
        self.pages[0][reg::SYS_ERR as usize] = if self.failing { 3 } else { 0 };
        if fusing && !self.failing {
            let units = Units::from_unit_sel(self.pages[0][reg::UNIT_SEL as usize]);
            let burst = Burst {
                accel_mps2: reading.accel_mps2,
                mag_tesla: reading.mag_tesla,
                gyro_radps: reading.gyro_radps,
                euler_rad: reading.euler_rad,
                quaternion: reading.quaternion,
                linear_accel_mps2: reading.linear_accel_mps2,
                gravity_mps2: reading.gravity_mps2,
                temperature_c: reading.temperature_c,
                calibration: [3, 3, 3, 3],
            };
            let bytes = burst.encode_units(units);
            let at = reg::ACC_DATA as usize;
            self.pages[0][at..at + bytes.len()].copy_from_slice(&bytes);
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

/// Runs the emulator on a pty at `link` until `stop()`. `reading(t, dt)` is the IMU model.
pub fn run(
    link: &Path,
    cfg: Bno055Config,
    faults: &[Fault],
    clock: &dyn Fn() -> f64,
    reading: &mut dyn FnMut(f64, f64) -> ImuReading,
    stop: &dyn Fn() -> bool,
) -> std::io::Result<()> {
    let baud = cfg.baud;
    let mut device = Device::new(cfg, clock());
    let mut port = DeviceLink::open("bno055", link, faults, 0x0b0_0055)?;
    let mut last = clock();
    let mut buf = [0u8; 256];
    while !stop() {
        let now = clock();
        let dt = (now - last).max(0.0);
        last = now;
        let turn = port.turn(now)?;
        for _ in 0..turn.reboots {
            device = Device::new(Bno055Config { seed: port.rng.random(), ..Bno055Config::default() }, now);
        }
        device.failing = active(faults, FaultKind::DeviceError, now);
        if turn.unplugged {
            device = Device::new(Bno055Config::default(), now);
        }
        if !turn.up {
            std::thread::sleep(Duration::from_millis(2));
            continue;
        }
        let r = reading(now, dt);
        device.update(now, &r);
        let input = port.read(&mut buf);
        if !input.is_empty() {
            device.input(input, now);
        }
        port.send(now, dt, baud, 64.0, device.pending(), |n| device.take(n));
        std::thread::sleep(Duration::from_micros(500));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use safenav_bno055::protocol::{Response, encode_read, encode_write, parse_response};

    fn answer(d: &mut Device, frame: &[u8], now: f64, expect: Option<u8>) -> Option<Response> {
        d.input(frame, now);
        let out = d.take(usize::MAX);
        parse_response(&out, expect).unwrap().map(|(r, _)| r)
    }

    fn quiet() -> Bno055Config {
        Bno055Config { overrun_probability: 0.0, ..Bno055Config::default() }
    }

    #[test]
    fn boots_loses_the_first_frame_and_reports_its_chip_id() {
        let mut d = Device::new(quiet(), 0.0);
        assert_eq!(answer(&mut d, &encode_read(reg::CHIP_ID, 1), 0.1, Some(1)), None, "still booting");
        assert_eq!(answer(&mut d, &encode_read(reg::CHIP_ID, 1), 0.7, Some(1)), None, "first frame lost");
        assert_eq!(answer(&mut d, &encode_read(reg::CHIP_ID, 1), 0.71, Some(1)), Some(Response::Data(vec![0xA0])));
    }

    #[test]
    fn config_registers_need_config_mode_and_fusion_fills_the_data() {
        let mut d = Device::new(quiet(), 0.0);
        d.input(&encode_write(reg::PAGE_ID, &[0]), 0.7); // the lost one
        d.take(usize::MAX);
        let ok = Some(Response::Status(Status::WriteSuccess));
        assert_eq!(answer(&mut d, &encode_write(reg::UNIT_SEL, &[p::UNITS_SI]), 0.71, None), ok);
        assert_eq!(answer(&mut d, &encode_write(reg::OPR_MODE, &[p::MODE_NDOF]), 0.72, None), ok);
        let reading = ImuReading {
            accel_mps2: [0.0, 0.0, 9.81],
            quaternion: [1.0, 0.0, 0.0, 0.0],
            gyro_radps: [0.0, 0.0, 0.3],
            ..Default::default()
        };
        d.update(0.74, &reading);
        assert_eq!(
            answer(&mut d, &encode_write(reg::UNIT_SEL, &[0]), 0.75, None),
            Some(Response::Status(Status::WriteFail)),
            "UNIT_SEL is config-mode only"
        );
        let Some(Response::Data(b)) =
            answer(&mut d, &encode_read(reg::ACC_DATA, p::BURST_LEN), 0.76, Some(p::BURST_LEN))
        else {
            panic!("no burst")
        };
        let burst = Burst::decode(&b).unwrap();
        assert!((burst.accel_mps2[2] - 9.81).abs() < 0.01 && (burst.gyro_radps[2] - 0.3).abs() < 0.002);
        let Some(Response::Data(s)) = answer(&mut d, &encode_read(reg::SYS_STATUS, 1), 0.77, Some(1)) else { panic!() };
        assert_eq!(s, [p::SYS_FUSION_RUNNING]);
    }

    #[test]
    fn a_client_that_floods_reads_and_never_reads_back_gets_answers_dropped_not_memory_grown() {
        let mut d = Device::new(quiet(), 0.0);
        d.input(&encode_write(reg::PAGE_ID, &[0]), 0.7); // the power-on frame, lost
        for _ in 0..100_000 {
            d.input(&encode_read(reg::CHIP_ID, 1), 0.8);
        }
        assert!(
            d.pending() <= super::super::OUT_QUEUE_CAP && d.pending() > super::super::OUT_QUEUE_CAP / 2,
            "{}",
            d.pending()
        );
        assert_eq!(d.pending() % 3, 0, "whole 3-byte answers only: {}", d.pending());
    }

    /// What a common UART client library does at start: reset, wait the 650 ms boot, set
    /// the power mode. A real chip acknowledges that write; the lost frame is power-on only
    /// (and, configured so, after a reset too).
    #[test]
    fn a_client_that_resets_waits_and_writes_the_power_mode_is_acknowledged() {
        let mut d = Device::new(quiet(), 0.0);
        d.input(&encode_write(reg::PAGE_ID, &[0]), 0.7); // the power-on frame, lost
        d.take(usize::MAX);
        assert_eq!(answer(&mut d, &encode_write(reg::SYS_TRIGGER, &[p::RST_SYS]), 0.8, None), None);
        let power_mode = encode_write(reg::PWR_MODE, &[0x00]);
        assert_eq!(answer(&mut d, &power_mode, 1.46, None), Some(Response::Status(Status::WriteSuccess)));
        let lossy = Bno055Config { lose_first_frame_after_reset: true, ..quiet() };
        let mut d = Device::new(lossy, 0.0);
        d.input(&encode_write(reg::PAGE_ID, &[0]), 0.7);
        d.take(usize::MAX);
        d.input(&encode_write(reg::SYS_TRIGGER, &[p::RST_SYS]), 0.8);
        assert_eq!(answer(&mut d, &power_mode, 1.46, None), None, "configured to lose it");
        let quirkless = Bno055Config { lose_first_frame_after_power_on: false, ..quiet() };
        let mut d = Device::new(quirkless, 0.0);
        assert_eq!(answer(&mut d, &power_mode, 0.7, None), Some(Response::Status(Status::WriteSuccess)));
    }

    #[test]
    fn reset_is_not_acknowledged_and_errors_have_codes() {
        let mut d = Device::new(quiet(), 0.0);
        d.input(&encode_write(reg::PAGE_ID, &[0]), 0.7);
        d.take(usize::MAX);
        assert_eq!(answer(&mut d, &encode_write(reg::SYS_TRIGGER, &[p::RST_SYS]), 0.8, None), None);
        assert_eq!(answer(&mut d, &encode_read(reg::CHIP_ID, 1), 1.0, Some(1)), None, "booting after reset");
        assert_eq!(answer(&mut d, &[0x55], 1.6, None), Some(Response::Status(Status::WrongStartByte)));
        assert_eq!(
            answer(&mut d, &encode_read(0x70, 32), 1.6, Some(32)),
            Some(Response::Status(Status::InvalidAddress))
        );
        assert_eq!(
            answer(&mut d, &encode_write(reg::CHIP_ID, &[1]), 1.6, None),
            Some(Response::Status(Status::WriteDisabled))
        );
        d.input(&[0xAA, 0x01], 1.7);
        assert_eq!(
            answer(&mut d, &[0x00, 0x01], 1.8, Some(1)),
            Some(Response::Status(Status::ReceiveCharacterTimeout))
        );
        d.failing = true;
        assert_eq!(
            answer(&mut d, &encode_read(reg::ACC_DATA, 6), 1.9, Some(6)),
            Some(Response::Status(Status::ReadFail))
        );
    }
}
