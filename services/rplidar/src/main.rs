//! `safenav-rplidar`: drives an RPLiDAR A1/A2 over its serial port and publishes one
//! sector-filtered `LidarScan` per revolution on `safenav/sensors/lidar`.
//!
//! Start-up: motor on (DTR low; a pty has no DTR, which is logged and ignored), STOP,
//! GET_INFO, GET_HEALTH (an error state is reported and answered with RESET), PWM on an A2,
//! then SCAN or EXPRESS_SCAN. It resynchronises on a corrupted stream, losing only the
//! damaged samples, and reconnects when the device goes silent or the port vanishes.
//!
//! Health counters: [revolutions, damaged bytes and samples dropped, reconnects, device
//! errors].
//! Exit codes: 0 on SIGTERM/SIGINT, 69 when iceoryx2 is unavailable, 78 on a bad config.

use clap::Parser;
use ipc_types::{HealthState, LidarScan, Producer, Validate, now_ns};
use safenav_rplidar::protocol::{
    self as p, CapsuleStream, Descriptor, ExpressDecoder, Health, HealthStatus, Info, Node, NodeStream, cmd,
    encode_request,
};
use safenav_rplidar::scan::{Assembler, RplidarConfig, ScanMode};
use safenav_runtime::exit;
use safenav_runtime::ipc::Publisher;
use safenav_runtime::service::{CommonArgs, Runtime, start_service};
use serialport::SerialPort;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
#[command(name = "safenav-rplidar", version, about = "RPLiDAR A1/A2 driver with the paper's sector filter")]
struct Args {
    /// Serial device: /dev/ttyUSB0, a udev name (/dev/safenav-rplidar), or an emulator's link.
    #[arg(long, env = "SAFENAV_RPLIDAR_DEVICE", default_value = "/dev/safenav-rplidar")]
    device: PathBuf,
    #[command(flatten)]
    common: CommonArgs,
}

/// Why a connection ended.
#[derive(Debug, thiserror::Error)]
enum LinkError {
    #[error("cannot open {0}: {1}")]
    Open(String, serialport::Error),
    #[error("serial I/O: {0}")]
    Io(#[from] std::io::Error),
    #[error("protocol: {0}")]
    Protocol(#[from] p::ProtocolError),
    #[error("no answer to {0} within {1:?}")]
    Timeout(&'static str, Duration),
    #[error("device health is {status:?}, error code {code:#06x}")]
    DeviceError { status: HealthStatus, code: u16 },
    #[error("no data for {0:?}: device silent")]
    Silent(Duration),
    #[error("shutting down")]
    Shutdown,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let (cfg, mut rt) = match start_service::<RplidarConfig>("safenav-rplidar", Producer::Lidar, &args.common) {
        Ok(started) => started,
        Err(code) => return code,
    };
    let publisher = match rt.ipc().publisher::<LidarScan>(Producer::Lidar) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("safenav-rplidar: {e}");
            return ExitCode::from(exit::UNAVAILABLE as u8);
        }
    };
    rt.ready();
    let mut driver = Driver { rt, cfg, publisher, device: args.device };
    driver.run();
    // `run` returns only on SIGTERM / SIGINT.
    ExitCode::from(driver.rt.finish_signalled() as u8)
}

struct Driver {
    rt: Runtime,
    cfg: RplidarConfig,
    publisher: Publisher<LidarScan>,
    device: PathBuf,
}

impl Driver {
    /// Connect, stream, and on any failure report it and reconnect, until shutdown.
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
                    if matches!(e, LinkError::DeviceError { .. }) {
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
            .timeout(Duration::from_millis(50))
            .open()
            .map_err(|e| LinkError::Open(path.clone(), e))?;
        if let Err(e) = port.write_data_terminal_ready(false) {
            // A pty (emulator) has no modem lines; a real USB adapter does.
            tracing::debug!("DTR (motor control) not available: {e}");
        }
        let info = self.init(&mut *port)?;
        tracing::info!(
            model = format!("{:#04x}", info.model),
            firmware = format!("{}.{}", info.firmware_major, info.firmware_minor),
            hardware = info.hardware,
            serial = info.serial_hex(),
            mode = ?self.cfg.scan_mode,
            "RPLiDAR connected on {path}"
        );
        self.rt.set_state(HealthState::Ok);
        let mut result = self.stream(&mut *port);
        if matches!(result, Err(LinkError::Silent(_))) {
            // A silent device may have gone into its error state: ask, so the log says why.
            if let Err(e @ LinkError::DeviceError { .. }) = self.diagnose(&mut *port) {
                result = Err(e);
            }
        }
        // Leave the device idle and the motor stopped, whatever ended the stream.
        let _ = port.write_all(&encode_request(cmd::STOP, &[]));
        if info.series() >= 2 {
            let _ = port.write_all(&encode_request(cmd::SET_MOTOR_PWM, &[0, 0]));
        }
        let _ = port.write_data_terminal_ready(true);
        result
    }

    /// After silence: STOP, then GET_HEALTH; an error state is reported (and reset).
    fn diagnose(&mut self, port: &mut dyn SerialPort) -> Result<(), LinkError> {
        port.write_all(&encode_request(cmd::STOP, &[]))?;
        std::thread::sleep(Duration::from_millis(10));
        let _ = port.clear(serialport::ClearBuffer::Input);
        let health = Health::decode(&self.request(port, cmd::GET_HEALTH, &[], p::HEALTH_DESCRIPTOR, "GET_HEALTH")?)?;
        if health.status == HealthStatus::Error {
            port.write_all(&encode_request(cmd::RESET, &[]))?;
            return Err(LinkError::DeviceError { status: health.status, code: health.error_code });
        }
        Ok(())
    }

    fn init(&mut self, port: &mut dyn SerialPort) -> Result<Info, LinkError> {
        port.write_all(&encode_request(cmd::STOP, &[]))?;
        std::thread::sleep(Duration::from_millis(10));
        let _ = port.clear(serialport::ClearBuffer::Input);
        let info = Info::decode(&self.request(port, cmd::GET_INFO, &[], p::INFO_DESCRIPTOR, "GET_INFO")?)?;
        let health = Health::decode(&self.request(port, cmd::GET_HEALTH, &[], p::HEALTH_DESCRIPTOR, "GET_HEALTH")?)?;
        match health.status {
            HealthStatus::Good => {}
            HealthStatus::Warning => tracing::warn!(code = health.error_code, "RPLiDAR health warning"),
            HealthStatus::Error => {
                // The SDK's answer to an error state: reset, then try again from the start.
                port.write_all(&encode_request(cmd::RESET, &[]))?;
                return Err(LinkError::DeviceError { status: health.status, code: health.error_code });
            }
        }
        if info.series() >= 2 {
            port.write_all(&encode_request(cmd::SET_MOTOR_PWM, &660u16.to_le_bytes()))?;
        }
        let (command, payload, want) = match self.cfg.scan_mode {
            ScanMode::Standard => (cmd::SCAN, vec![], p::SCAN_DESCRIPTOR),
            ScanMode::Express => (cmd::EXPRESS_SCAN, vec![0; 5], p::EXPRESS_DESCRIPTOR),
        };
        port.write_all(&encode_request(command, &payload))?;
        let d = read_descriptor(port, "SCAN")?;
        d.expect(&want)?;
        Ok(info)
    }

    /// A request with a single response: descriptor, then its payload.
    fn request(
        &mut self,
        port: &mut dyn SerialPort,
        command: u8,
        payload: &[u8],
        want: Descriptor,
        name: &'static str,
    ) -> Result<Vec<u8>, LinkError> {
        port.write_all(&encode_request(command, payload))?;
        let d = read_descriptor(port, name)?;
        d.expect(&want)?;
        let mut body = vec![0u8; want.len as usize];
        read_exact_within(port, &mut body, Duration::from_secs(1), name)?;
        Ok(body)
    }

    fn stream(&mut self, port: &mut dyn SerialPort) -> Result<(), LinkError> {
        let mut assembler = Assembler::new(self.cfg.clone());
        let mut nodes = NodeStream::default();
        let mut express = ExpressDecoder::default();
        let mut capsules = CapsuleStream::default();
        let stall = Duration::from_millis(self.cfg.stall_timeout_ms);
        let mut last_data = Instant::now();
        let mut buf = [0u8; 1024];
        let mut skipped_before = 0;
        loop {
            if self.rt.shutdown_requested().is_some() {
                return Err(LinkError::Shutdown);
            }
            self.rt.periodic();
            let n = match port.read(&mut buf) {
                Ok(0) => 0,
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
                Err(e) => return Err(LinkError::Io(e)),
            };
            if n == 0 {
                if last_data.elapsed() > stall {
                    return Err(LinkError::Silent(stall));
                }
                continue;
            }
            last_data = Instant::now();
            let stamp = now_ns();
            let mut done: Vec<LidarScan> = Vec::new();
            let mut on_node = |node: Node| {
                if let Some(scan) = assembler.push(&node, stamp) {
                    done.push(scan);
                }
            };
            match self.cfg.scan_mode {
                ScanMode::Standard => nodes.push(&buf[..n], &mut on_node),
                ScanMode::Express => capsules.push(&buf[..n], |c| express.push(c, &mut on_node)),
            }
            let skipped = nodes.skipped_bytes + capsules.skipped_bytes + assembler.implausible;
            if skipped != skipped_before {
                self.rt.stats.counters[1] = skipped;
                tracing::debug!(skipped, "resynchronised the sample stream");
                skipped_before = skipped;
            }
            for scan in done {
                self.publish(scan);
            }
        }
    }

    fn publish(&mut self, scan: LidarScan) {
        let mut checked = scan;
        // Validate with a provisional header: what goes out must pass every consumer's check.
        checked.header.seq = 1;
        checked.header.stamp_ns = now_ns();
        checked.header.producer = Producer::Lidar.code();
        if let Err(e) = checked.validate() {
            tracing::error!("not publishing an invalid scan: {e}");
            self.rt.stats.error(format!("invalid scan: {e}"));
            return;
        }
        match self.publisher.publish(&scan) {
            Ok(_) => {
                self.rt.stats.messages_out += 1;
                self.rt.stats.counters[0] += 1;
            }
            Err(e) => self.rt.stats.error(e.to_string()),
        }
    }
}

fn read_descriptor(port: &mut dyn SerialPort, name: &'static str) -> Result<Descriptor, LinkError> {
    let mut b = [0u8; 7];
    read_exact_within(port, &mut b, Duration::from_secs(1), name)?;
    Ok(Descriptor::decode(&b)?)
}

fn read_exact_within(
    port: &mut dyn SerialPort,
    buf: &mut [u8],
    within: Duration,
    name: &'static str,
) -> Result<(), LinkError> {
    let deadline = Instant::now() + within;
    let mut filled = 0;
    while filled < buf.len() {
        if Instant::now() > deadline {
            return Err(LinkError::Timeout(name, within));
        }
        match port.read(&mut buf[filled..]) {
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(e) => return Err(LinkError::Io(e)),
        }
    }
    Ok(())
}
