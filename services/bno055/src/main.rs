//! `safenav-bno055`: drives a Bosch BNO055 in UART mode and publishes `ImuSample` at 100 Hz
//! on `safenav/sensors/imu`.
//!
//! Init: a throw-away frame (the first one after power-up is lost), CHIP_ID check, CONFIG
//! mode, RST_SYS (not acknowledged; wait for the boot), normal power, UNIT_SEL = m/s², rad/s,
//! rad, page-1 accelerometer range, NDOF. Then one 46-byte burst read of every data
//! register per cycle. BUS_OVER_RUN and the other transient statuses are retried (up to 5
//! times), timeouts likewise; a device that keeps failing, reports a system error or
//! vanishes is reinitialised, and the port reopened.
//!
//! Health counters: [samples, retries, reconnects, device errors].
//! Exit codes: 0 on SIGTERM/SIGINT, 69 when iceoryx2 is unavailable, 78 on a bad config.

use clap::Parser;
use ipc_types::{HealthState, ImuSample, Producer, Validate, now_ns};
use safenav_bno055::Bno055Config;
use safenav_bno055::protocol::{self as p, Burst, Response, Status, encode_read, encode_write, parse_response, reg};
use safenav_runtime::exit;
use safenav_runtime::ipc::Publisher;
use safenav_runtime::service::{CommonArgs, Runtime, start_service};
use serialport::SerialPort;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
#[command(name = "safenav-bno055", version, about = "BNO055 IMU driver (UART mode), 100 Hz")]
struct Args {
    /// Serial device: /dev/serial0, a udev name (/dev/safenav-bno055), or an emulator's link.
    #[arg(long, env = "SAFENAV_BNO055_DEVICE", default_value = "/dev/safenav-bno055")]
    device: PathBuf,
    #[command(flatten)]
    common: CommonArgs,
}

#[derive(Debug, thiserror::Error)]
enum LinkError {
    #[error("cannot open {0}: {1}")]
    Open(String, serialport::Error),
    #[error("serial I/O: {0}")]
    Io(#[from] std::io::Error),
    #[error("{what}: {status}")]
    Status { what: &'static str, status: Status },
    #[error("{0}: no answer after {1} tries")]
    NoAnswer(&'static str, u32),
    #[error("{0}: {1}")]
    Response(&'static str, p::ResponseError),
    #[error("not a BNO055: chip id {0:#04x}, expected 0xa0")]
    WrongChip(u8),
    #[error("device reports system error (SYS_STATUS 1, SYS_ERR {0})")]
    SystemError(u8),
    #[error("device left fusion mode (SYS_STATUS {0}): it rebooted")]
    NotFusing(u8),
    #[error("{0} cycles in a row failed; last: {1}")]
    Failing(u32, String),
    #[error("shutting down")]
    Shutdown,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let (cfg, mut rt) = match start_service::<Bno055Config>("safenav-bno055", Producer::Imu, &args.common) {
        Ok(started) => started,
        Err(code) => return code,
    };
    let publisher = match rt.ipc().publisher::<ImuSample>(Producer::Imu) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("safenav-bno055: {e}");
            return ExitCode::from(exit::UNAVAILABLE as u8);
        }
    };
    rt.ready();
    let mut d = Driver { rt, cfg, publisher, device: args.device };
    d.run();
    // `run` returns only on SIGTERM / SIGINT.
    ExitCode::from(d.rt.finish_signalled() as u8)
}

struct Driver {
    rt: Runtime,
    cfg: Bno055Config,
    publisher: Publisher<ImuSample>,
    device: PathBuf,
}

impl Driver {
    fn run(&mut self) {
        let mut failures = 0u32;
        while self.rt.shutdown_requested().is_none() {
            match self.session() {
                Err(LinkError::Shutdown) => break,
                // A read the shutdown signal interrupted (EINTR) is the shutdown, not a
                // link failure to log (issue 19).
                Err(_) if self.rt.shutdown_requested().is_some() => break,
                Err(e) => {
                    failures += 1;
                    if matches!(e, LinkError::SystemError(_)) {
                        self.rt.stats.counters[3] += 1;
                    }
                    self.rt.link_failed(&self.device, failures, &e);
                    self.rt.stats.counters[2] += 1;
                    self.rt.sleep(Duration::from_millis(self.cfg.reconnect_period_ms));
                }
                Ok(()) => failures = 0,
            }
        }
    }

    fn session(&mut self) -> Result<(), LinkError> {
        let path = self.device.to_string_lossy().into_owned();
        let mut port = serialport::new(&path, self.cfg.baud)
            .timeout(Duration::from_millis(5))
            .open()
            .map_err(|e| LinkError::Open(path.clone(), e))?;
        self.init(&mut *port)?;
        tracing::info!("BNO055 in NDOF mode on {path}");
        self.rt.set_state(HealthState::Ok);
        self.stream(&mut *port)
    }

    fn init(&mut self, port: &mut dyn SerialPort) -> Result<(), LinkError> {
        // The first frame after power-up is often lost: send one whose loss does not matter.
        let _ = self.write_reg(port, reg::PAGE_ID, 0, "PAGE_ID (wake-up)");
        let chip = self.read_reg(port, reg::CHIP_ID, "CHIP_ID")?;
        if chip != p::CHIP_ID {
            return Err(LinkError::WrongChip(chip));
        }
        self.write_reg(port, reg::OPR_MODE, p::MODE_CONFIG, "OPR_MODE=CONFIG")?;
        self.rt.sleep(Duration::from_millis(25));
        // RST_SYS: no acknowledgement (the chip resets first), then about 650 ms of boot.
        port.write_all(&encode_write(reg::SYS_TRIGGER, &[p::RST_SYS]))?;
        self.rt.sleep(Duration::from_millis(700));
        let _ = port.clear(serialport::ClearBuffer::Input);
        let boot_deadline = Instant::now() + Duration::from_millis(1000);
        loop {
            // Again the first frame after the reset may be lost: retries cover it.
            match self.read_reg(port, reg::CHIP_ID, "CHIP_ID after reset") {
                Ok(p::CHIP_ID) => break,
                Ok(other) => return Err(LinkError::WrongChip(other)),
                Err(_) if Instant::now() < boot_deadline => self.rt.sleep(Duration::from_millis(20)),
                Err(e) => return Err(e),
            }
        }
        for (register, value, what) in [
            (reg::PWR_MODE, 0, "PWR_MODE=normal"),
            (reg::PAGE_ID, 0, "PAGE_ID=0"),
            (reg::SYS_TRIGGER, 0, "SYS_TRIGGER=0"),
            (reg::UNIT_SEL, p::UNITS_SI, "UNIT_SEL"),
            (reg::PAGE_ID, 1, "PAGE_ID=1"),
            (reg::ACC_CONFIG, 0x0D, "ACC_Config (±4 g)"),
            (reg::PAGE_ID, 0, "PAGE_ID=0"),
            (reg::OPR_MODE, p::MODE_NDOF, "OPR_MODE=NDOF"),
        ] {
            self.write_reg(port, register, value, what)?;
        }
        self.rt.sleep(Duration::from_millis(20));
        Ok(())
    }

    fn stream(&mut self, port: &mut dyn SerialPort) -> Result<(), LinkError> {
        let period = Duration::from_secs_f64(1.0 / self.cfg.rate_hz);
        let mut next = Instant::now();
        let mut failed = 0u32;
        let mut last_status_check = Instant::now();
        loop {
            if self.rt.shutdown_requested().is_some() {
                return Err(LinkError::Shutdown);
            }
            self.rt.periodic();
            next += period;
            if let Some(wait) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            } else if Instant::now() - next > period * 10 {
                next = Instant::now(); // fell far behind (a stall): restart the cadence
            }
            let acquired = now_ns();
            match self.read(port, reg::ACC_DATA, p::BURST_LEN, "data burst") {
                Ok(bytes) => {
                    let burst = Burst::decode(&bytes)
                        .map_err(|e| e.to_string())
                        .and_then(|b| b.check_consistent().map(|()| b).map_err(|e| e.to_string()));
                    match burst.and_then(|b| self.publish(&b, acquired)) {
                        Ok(()) => failed = 0,
                        Err(why) => {
                            failed += 1;
                            self.cycle_failed(failed, &why)?;
                        }
                    }
                }
                Err(e @ (LinkError::Io(_) | LinkError::Shutdown)) => return Err(e),
                Err(e) => {
                    failed += 1;
                    self.cycle_failed(failed, &e.to_string())?;
                }
            }
            if last_status_check.elapsed() > Duration::from_secs(1) {
                last_status_check = Instant::now();
                match self.read_reg(port, reg::SYS_STATUS, "SYS_STATUS") {
                    Ok(p::SYS_ERROR) => {
                        let err = self.read_reg(port, reg::SYS_ERR, "SYS_ERR").unwrap_or(0xFF);
                        return Err(LinkError::SystemError(err));
                    }
                    // Not fusing any more: the chip rebooted (brown-out, watchdog) into CONFIG.
                    Ok(status) if status != p::SYS_FUSION_RUNNING => return Err(LinkError::NotFusing(status)),
                    _ => {}
                }
            }
        }
    }

    /// The `n`-th failed cycle in a row; too many end the session.
    fn cycle_failed(&mut self, n: u32, why: &str) -> Result<(), LinkError> {
        self.rt.stats.error(why.to_owned());
        if n >= self.cfg.max_failed_cycles {
            return Err(LinkError::Failing(n, why.to_owned()));
        }
        if n == 1 {
            tracing::warn!("read cycle failed: {why}");
        }
        Ok(())
    }

    /// Publishes a reading, or says why it is not fit to publish.
    fn publish(&mut self, b: &Burst, acquired_ns: u64) -> Result<(), String> {
        let (q, norm) = (b.quaternion, b.quaternion_norm());
        let mut s = ImuSample {
            accel_mps2: b.accel_mps2,
            linear_accel_mps2: b.linear_accel_mps2,
            gyro_radps: b.gyro_radps,
            mag_tesla: b.mag_tesla,
            // 14-bit fixed point: renormalise the rounding away (a zero quaternion stays
            // invalid and is refused below).
            orientation_wxyz: if norm > 0.5 { q.map(|v| v / norm) } else { q },
            temperature_c: b.temperature_c,
            calibration: b.calibration,
            ..ImuSample::default()
        };
        s.header.source_stamp_ns = acquired_ns;
        let mut check = s;
        check.header.seq = 1;
        check.header.stamp_ns = now_ns();
        check.header.producer = Producer::Imu.code();
        check.validate().map_err(|e| format!("not publishing an invalid IMU sample: {e}"))?;
        match self.publisher.publish(&s) {
            Ok(_) => {
                self.rt.stats.messages_out += 1;
                self.rt.stats.counters[0] += 1;
            }
            Err(e) => self.rt.stats.error(e.to_string()),
        }
        Ok(())
    }

    fn read_reg(&mut self, port: &mut dyn SerialPort, register: u8, what: &'static str) -> Result<u8, LinkError> {
        Ok(self.read(port, register, 1, what)?[0])
    }

    fn write_reg(
        &mut self,
        port: &mut dyn SerialPort,
        register: u8,
        value: u8,
        what: &'static str,
    ) -> Result<(), LinkError> {
        match self.transact(port, &encode_write(register, &[value]), None, what)? {
            Response::Status(Status::WriteSuccess) => Ok(()),
            Response::Status(status) => Err(LinkError::Status { what, status }),
            Response::Data(_) => Err(LinkError::Response(what, p::ResponseError::BadStart(p::READ_OK))),
        }
    }

    fn read(
        &mut self,
        port: &mut dyn SerialPort,
        register: u8,
        len: u8,
        what: &'static str,
    ) -> Result<Vec<u8>, LinkError> {
        match self.transact(port, &encode_read(register, len), Some(len), what)? {
            Response::Data(d) => Ok(d),
            Response::Status(status) => Err(LinkError::Status { what, status }),
        }
    }

    /// Sends one frame and waits for its answer; transient statuses and silence are retried.
    fn transact(
        &mut self,
        port: &mut dyn SerialPort,
        frame: &[u8],
        expect: Option<u8>,
        what: &'static str,
    ) -> Result<Response, LinkError> {
        let timeout = Duration::from_millis(self.cfg.response_timeout_ms);
        let mut last = None;
        for attempt in 0..=self.cfg.retries {
            if attempt > 0 {
                self.rt.stats.counters[1] += 1;
                // The last answer came late or torn: let it finish arriving, or clearing the
                // input mid-answer leaves its tail to be read as the next answer's start.
                wait_for_quiet_line(port)?;
            }
            // A late answer (e.g. to a frame sent before a reset) must not be taken for this one.
            let _ = port.clear(serialport::ClearBuffer::Input);
            // One write() per frame: the device times out on bytes spaced too far apart.
            port.write_all(frame)?;
            match read_response(port, expect, timeout) {
                Ok(Some(Response::Status(s))) if s.retryable() => last = Some(LinkError::Status { what, status: s }),
                Ok(Some(r)) => return Ok(r),
                Ok(None) => last = Some(LinkError::NoAnswer(what, attempt + 1)),
                Err(ReadError::Io(e)) => return Err(LinkError::Io(e)),
                Err(ReadError::Response(e)) => last = Some(LinkError::Response(what, e)),
            }
        }
        Err(last.unwrap_or(LinkError::NoAnswer(what, self.cfg.retries + 1)))
    }
}

/// Reads and drops bytes until none arrived for [`QUIET`] (an answer of the longest burst
/// takes 4 ms at 115200 Bd), giving up after [`QUIET_MAX`] of chatter.
fn wait_for_quiet_line(port: &mut dyn SerialPort) -> Result<(), LinkError> {
    const QUIET: Duration = Duration::from_millis(10);
    const QUIET_MAX: Duration = Duration::from_millis(100);
    let start = Instant::now();
    let mut last_byte = start;
    let mut chunk = [0u8; 64];
    while last_byte.elapsed() < QUIET && start.elapsed() < QUIET_MAX {
        match port.read(&mut chunk) {
            Ok(n) if n > 0 => last_byte = Instant::now(),
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(e) => return Err(LinkError::Io(e)),
        }
    }
    Ok(())
}

enum ReadError {
    Io(std::io::Error),
    Response(p::ResponseError),
}

/// Reads one response within `timeout`; `Ok(None)` when nothing complete arrived.
fn read_response(
    port: &mut dyn SerialPort,
    expect: Option<u8>,
    timeout: Duration,
) -> Result<Option<Response>, ReadError> {
    let deadline = Instant::now() + timeout;
    let mut buf = Vec::with_capacity(64);
    let mut chunk = [0u8; 64];
    while Instant::now() < deadline {
        match port.read(&mut chunk) {
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(e) => return Err(ReadError::Io(e)),
        }
        match parse_response(&buf, expect) {
            Ok(Some((r, _))) => return Ok(Some(r)),
            Ok(None) => {}
            Err(e) => return Err(ReadError::Response(e)),
        }
    }
    Ok(None)
}
