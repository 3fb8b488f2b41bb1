//! `safenav-a121`: drives an Acconeer A121 radar (XM125 / XE125 running the exploration
//! server) over its serial port, finds distance peaks in every IQ frame and publishes one
//! `RadarDetections` per frame on `safenav/sensors/radar`, with or without peaks.
//!
//! Start-up: open the port (RTS/CTS if configured), send a break and let the server settle
//! (exptool does the same; on a pty neither exists, which is logged and ignored),
//! `stop_streaming` (a previous client may have left it streaming) and flush,
//! `get_system_info` (`rss_version` must parse as `a121-vA.B.C`), `get_sensor_info`
//! (sensor 1 connected), `setup` with one subsweep from the config (the metadata must match
//! it), `start_streaming`.
//!
//! While streaming: a malformed line is reported and costs only itself (the reader resyncs
//! at the next `\n`); server `log` messages go to the log; an `error` status, silence
//! (`stall_timeout_ms`), an unplugged port, ten stall timeouts without a usable frame, or
//! a `calibration_needed` flag end the session, which is reported and reopened from the
//! start. Streaming is stopped whenever a session ends, shutdown included.
//!
//! Health counters: [frames published, damaged input dropped, reconnects, device errors]
//! (see the crate docs).
//! Exit codes: 0 on SIGTERM/SIGINT, 69 when iceoryx2 is unavailable, 78 on a bad config.

use clap::Parser;
use ipc_types::{HealthState, Producer, RadarDetections, Validate, now_ns};
use safenav_a121::clock::SensorClock;
use safenav_a121::config::A121Config;
use safenav_a121::detector::Detector;

/// How fast the sensor's crystal may lag the host's (ppm): crystals hold ±50.
const CLOCK_DRIFT_PPM: f64 = 100.0;
use safenav_a121::protocol::{
    Command, LogMessage, Message, MessageReader, ProtocolError, Response, ResultInfo, RssVersion, SensorConfig,
    decode_iq,
};
use safenav_runtime::exit;
use safenav_runtime::ipc::Publisher;
use safenav_runtime::service::{CommonArgs, Runtime, start_service};
use serialport::SerialPort;
use std::collections::VecDeque;
use std::convert::Infallible;
use std::io::{Read, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
#[command(name = "safenav-a121", version, about = "Acconeer A121 radar driver (exploration server over UART)")]
struct Args {
    /// Serial device: /dev/ttyAMA0, a udev name (/dev/safenav-a121), or an emulator's link.
    #[arg(long, env = "SAFENAV_A121_DEVICE", default_value = "/dev/safenav-a121")]
    device: PathBuf,
    #[command(flatten)]
    common: CommonArgs,
}

/// How long the server may take to answer a command (exptool's link timeout).
const ANSWER_TIMEOUT: Duration = Duration::from_secs(2);
/// pyserial's default break duration, as exptool sends it.
const BREAK_DURATION: Duration = Duration::from_millis(250);
/// After `stop_streaming` at connect: frames in flight end with the `stop` ack.
const STOP_TIMEOUT: Duration = Duration::from_millis(500);

/// Why a session ended.
#[derive(Debug, thiserror::Error)]
enum LinkError {
    #[error("cannot open {0}: {1}")]
    Open(String, serialport::Error),
    #[error("serial I/O: {0}")]
    Io(#[from] std::io::Error),
    #[error("protocol: {0}")]
    Protocol(#[from] ProtocolError),
    #[error("no answer to {0} within {1:?}")]
    Timeout(&'static str, Duration),
    #[error("server error: {0}")]
    Server(String),
    #[error("incompatible device: {0}")]
    Incompatible(String),
    #[error("no data for {0:?}: device silent")]
    Silent(Duration),
    #[error("bytes but no usable frame for {0:?}: link garbled")]
    Garbled(Duration),
    #[error("the server stopped streaming")]
    Stopped,
    #[error("the sensor needs recalibration; setting it up again")]
    Recalibrate,
    #[error("shutting down")]
    Shutdown,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let (cfg, mut rt) = match start_service::<A121Config>("safenav-a121", Producer::Radar, &args.common) {
        Ok(started) => started,
        Err(code) => return code,
    };
    let publisher = match rt.ipc().publisher::<RadarDetections>(Producer::Radar) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("safenav-a121: {e}");
            return ExitCode::from(exit::UNAVAILABLE as u8);
        }
    };
    rt.ready();
    let detector = Detector::new(cfg.detector(), cfg.grid());
    let clock = SensorClock::new(1_000_000, CLOCK_DRIFT_PPM);
    let mut driver = Driver { rt, cfg, detector, publisher, device: args.device, damaged: 0, saturated: 0, clock };
    driver.run();
    // `run` returns only on SIGTERM / SIGINT.
    ExitCode::from(driver.rt.finish_signalled() as u8)
}

/// A message (or what was wrong with the bytes) and the `CLOCK_MONOTONIC` time its last
/// byte arrived.
type Received = (Result<Message, ProtocolError>, u64);

/// The serial port and what has been read from it but not yet used.
struct Link {
    port: Box<dyn SerialPort>,
    reader: MessageReader,
    queue: VecDeque<Received>,
    last_bytes: Instant,
}

impl Link {
    fn new(port: Box<dyn SerialPort>) -> Self {
        Self { port, reader: MessageReader::default(), queue: VecDeque::new(), last_bytes: Instant::now() }
    }

    fn send(&mut self, cmd: &Command) -> Result<(), LinkError> {
        self.port.write_all(&cmd.encode())?;
        Ok(())
    }

    /// The next message, after at most one read (which waits up to the port's timeout).
    fn poll(&mut self) -> Result<Option<Received>, LinkError> {
        if let Some(m) = self.queue.pop_front() {
            return Ok(Some(m));
        }
        let mut buf = [0u8; 2048];
        let n = match self.port.read(&mut buf) {
            Ok(n) => n,
            // A signal (shutdown) interrupts the read: the caller checks for it.
            Err(e) if matches!(e.kind(), std::io::ErrorKind::TimedOut | std::io::ErrorKind::Interrupted) => 0,
            Err(e) => return Err(LinkError::Io(e)),
        };
        if n > 0 {
            self.last_bytes = Instant::now();
            let stamp = now_ns();
            self.queue.extend(self.reader.push(&buf[..n]).into_iter().map(|m| (m, stamp)));
        }
        Ok(self.queue.pop_front())
    }

    /// Forget everything received so far.
    fn flush(&mut self) {
        let _ = self.port.clear(serialport::ClearBuffer::Input);
        self.reader = MessageReader::default();
        self.queue.clear();
    }
}

struct Driver {
    rt: Runtime,
    cfg: A121Config,
    detector: Detector,
    publisher: Publisher<RadarDetections>,
    device: PathBuf,
    damaged: u64,
    saturated: u64,
    /// The session's sensor clock (set at `get_system_info`): frame stamps from ticks.
    clock: SensorClock,
}

impl Driver {
    /// Connect, stream, and on any failure report it and reconnect, until shutdown. The
    /// loop asks for shutdown itself: a session that fails before it first ticks (the port
    /// cannot be opened) never returns `Shutdown`, and after SIGTERM the pause returns at
    /// once, so checking only the session's error spun at 10^5 reconnects a second.
    fn run(&mut self) {
        let mut failures = 0u32;
        while self.rt.shutdown_requested().is_none() {
            let (e, streamed) = self.session();
            // A read the shutdown signal interrupted (EINTR) is the shutdown, not a link
            // failure to log (issue 19).
            if matches!(e, LinkError::Shutdown) || self.rt.shutdown_requested().is_some() {
                break;
            }
            // A session that streamed was fine until now: count failures afresh.
            failures = if streamed { 1 } else { failures + 1 };
            if matches!(e, LinkError::Server(_)) {
                self.rt.stats.counters[3] += 1;
            }
            self.rt.link_failed(&self.device, failures, &e);
            self.rt.stats.counters[2] += 1;
            self.pause(Duration::from_millis(self.cfg.reconnect_period_ms));
        }
    }

    /// Sleeps in short steps, keeping health and the systemd watchdog going.
    fn pause(&mut self, d: Duration) {
        let until = Instant::now() + d;
        while Instant::now() < until && self.rt.shutdown_requested().is_none() {
            self.rt.periodic();
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn tick(&mut self) -> Result<(), LinkError> {
        if self.rt.shutdown_requested().is_some() {
            return Err(LinkError::Shutdown);
        }
        self.rt.periodic();
        Ok(())
    }

    /// One connection, from opening the port to what ended it, and whether it got as far
    /// as streaming.
    fn session(&mut self) -> (LinkError, bool) {
        let mut link = match self.open() {
            Ok(link) => link,
            Err(e) => return (e, false),
        };
        let ended = match self.init(&mut link) {
            Err(e) => (e, false),
            Ok(()) => {
                self.rt.set_state(HealthState::Ok);
                let Err(e) = self.stream(&mut link);
                (e, true)
            }
        };
        // Leave the sensor idle, whatever ended the session.
        let _ = link.send(&Command::StopStreaming);
        ended
    }

    fn open(&mut self) -> Result<Link, LinkError> {
        let path = self.device.to_string_lossy().into_owned();
        let mut port = serialport::new(&path, self.cfg.baud)
            .timeout(Duration::from_millis(20))
            .open()
            .map_err(|e| LinkError::Open(path.clone(), e))?;
        if self.cfg.hardware_flow_control
            && let Err(e) = port.set_flow_control(serialport::FlowControl::Hardware)
        {
            tracing::debug!("RTS/CTS flow control not available: {e}");
        }
        // exptool resets the server's UART receiver with a break before it talks.
        match port.set_break() {
            Ok(()) => {
                std::thread::sleep(BREAK_DURATION);
                if let Err(e) = port.clear_break() {
                    tracing::debug!("clearing the break: {e}");
                }
            }
            Err(e) => tracing::debug!("break not available: {e}"),
        }
        self.pause(Duration::from_millis(self.cfg.connect_settle_ms));
        self.tick()?;
        let mut link = Link::new(port);
        link.flush();
        Ok(link)
    }

    fn init(&mut self, link: &mut Link) -> Result<(), LinkError> {
        self.stop_stale_stream(link)?;
        let info = self.request(link, Command::GetSystemInfo, "get_system_info", |r| match r {
            Response::SystemInfo(i) => Ok(i),
            other => Err(other),
        })?;
        let version = RssVersion::parse(&info.rss_version)?;
        // A new session may be a rebooted server: its ticks start again.
        self.clock = SensorClock::new(info.ticks_per_second, CLOCK_DRIFT_PPM);
        if version <= (RssVersion { major: 0, minor: 2, patch: 0 }) || info.sensor != "a121" || info.sensor_count == 0 {
            let what = format!(
                "{} with {} × {} (need a121-v0.2.1 or later, ≥ 1 a121)",
                version, info.sensor_count, info.sensor
            );
            return Err(LinkError::Incompatible(what));
        }
        let sensors = self.request(link, Command::GetSensorInfo, "get_sensor_info", |r| match r {
            Response::SensorInfo(s) => Ok(s),
            other => Err(other),
        })?;
        if !sensors.first().is_some_and(|s| s.connected) {
            return Err(LinkError::Incompatible("sensor 1 is not connected".into()));
        }
        let config = self.cfg.sensor_config();
        self.setup(link, &config)?;
        self.request(link, Command::StartStreaming, "start_streaming", |r| match r {
            Response::Start => Ok(()),
            other => Err(other),
        })?;
        tracing::info!(
            rss = %version,
            hw = info.hw.as_deref().unwrap_or("?"),
            serial = sensors[0].serial.as_deref().unwrap_or("?"),
            points = config.sweep_data_length(),
            sweeps = config.sweeps_per_frame,
            rate_hz = self.cfg.frame_rate_hz,
            "A121 streaming on {}",
            self.device.display()
        );
        Ok(())
    }

    /// A previous client may have left the server streaming: stop it and drop what was in
    /// flight. (An idle server answers with `stop` or an error; either is fine.)
    fn stop_stale_stream(&mut self, link: &mut Link) -> Result<(), LinkError> {
        link.send(&Command::StopStreaming)?;
        let deadline = Instant::now() + STOP_TIMEOUT;
        while Instant::now() < deadline {
            self.tick()?;
            let answer = link.poll()?.and_then(|(m, _)| m.ok()).map(Response::decode);
            if matches!(answer, Some(Ok(Response::Stop | Response::Error(_)))) {
                break;
            }
        }
        link.flush();
        Ok(())
    }

    fn setup(&mut self, link: &mut Link, config: &SensorConfig) -> Result<(), LinkError> {
        let metadata =
            self.request(link, Command::Setup { sensor_id: 1, config: config.clone() }, "setup", |r| match r {
                Response::Metadata { metadata, .. } => Ok(metadata),
                other => Err(other),
            })?;
        let Some(meta) = metadata.first().and_then(|g| g.first()) else {
            return Err(LinkError::Incompatible("setup answered without metadata".into()));
        };
        meta.check(config).map_err(LinkError::Incompatible)?;
        let sweep_rate = self.cfg.frame_rate_hz * config.sweeps_per_frame as f64;
        if meta.max_sweep_rate > 0.0 && meta.max_sweep_rate < sweep_rate {
            tracing::warn!(max = meta.max_sweep_rate, want = sweep_rate, "the sensor cannot sweep this fast");
        }
        Ok(())
    }

    /// Sends `cmd` and waits for the answer `want` picks. Logs are logged and stale frames
    /// skipped meanwhile; an error status is the answer's failure.
    fn request<T>(
        &mut self,
        link: &mut Link,
        cmd: Command,
        name: &'static str,
        want: fn(Response) -> Result<T, Response>,
    ) -> Result<T, LinkError> {
        link.send(&cmd)?;
        let deadline = Instant::now() + ANSWER_TIMEOUT;
        while Instant::now() < deadline {
            self.tick()?;
            let Some((item, _)) = link.poll()? else { continue };
            match item.and_then(Response::decode) {
                Ok(Response::Error(m)) => return Err(LinkError::Server(m)),
                Ok(Response::Log(l)) => log_server(&l),
                Ok(r) => match want(r) {
                    Ok(t) => return Ok(t),
                    Err(other) => tracing::debug!("waiting for the answer to {name}, skipped {}", kind(&other)),
                },
                Err(e @ ProtocolError::Field { .. }) => return Err(LinkError::Protocol(e)),
                Err(e) => self.damaged(&e),
            }
        }
        Err(LinkError::Timeout(name, ANSWER_TIMEOUT))
    }

    /// Frames until something ends the stream.
    fn stream(&mut self, link: &mut Link) -> Result<Infallible, LinkError> {
        let stall = Duration::from_millis(self.cfg.stall_timeout_ms);
        let garbled = stall * 10;
        let mut last_frame = Instant::now();
        loop {
            self.tick()?;
            if link.last_bytes.elapsed() > stall {
                return Err(LinkError::Silent(stall));
            }
            if last_frame.elapsed() > garbled {
                return Err(LinkError::Garbled(garbled));
            }
            let Some((item, stamp)) = link.poll()? else { continue };
            match item.and_then(Response::decode) {
                Ok(Response::Result { info, payload }) => {
                    if self.on_frame(&info, &payload, stamp)? {
                        last_frame = Instant::now();
                    }
                }
                Ok(Response::Error(m)) => return Err(LinkError::Server(m)),
                Ok(Response::Stop) => return Err(LinkError::Stopped),
                Ok(Response::Log(l)) => log_server(&l),
                Ok(other) => tracing::debug!("ignoring {} while streaming", kind(&other)),
                Err(e) => self.damaged(&e),
            }
        }
    }

    /// One result that arrived at `stamp`: detect and publish, stamped with its
    /// measurement time. False if the frame was unusable.
    fn on_frame(&mut self, info: &[Vec<ResultInfo>], payload: &[u8], stamp: u64) -> Result<bool, LinkError> {
        let Some(ri) = info.first().and_then(|g| g.first()) else {
            self.damaged(&"a result without result_info");
            return Ok(false);
        };
        if ri.calibration_needed {
            return Err(LinkError::Recalibrate);
        }
        if ri.data_saturated {
            self.saturated += 1;
            if self.saturated <= 3 || self.saturated.is_multiple_of(100) {
                tracing::warn!(frames = self.saturated, "receiver saturated: a reflector very close or strong");
            }
        }
        if ri.frame_delayed {
            tracing::debug!(tick = ri.tick, "the server reports a delayed frame");
        }
        let peaks = match decode_iq(payload).map_err(|e| e.to_string()) {
            Ok(iq) => self.detector.detect(&iq).map_err(|e| e.to_string()),
            Err(e) => Err(e),
        };
        match peaks {
            Ok(peaks) => {
                let wire_ns = (self.cfg.frame_bytes() as f64 / self.cfg.link_bytes_per_second() * 1e9) as u64;
                let acquired = self.clock.acquired(ri.tick, stamp, wire_ns);
                self.publish(self.cfg.detections(&peaks, acquired));
                Ok(true)
            }
            Err(e) => {
                self.damaged(&e);
                Ok(false)
            }
        }
    }

    /// Damaged input: counted, and logged for the first few and then one in fifty.
    fn damaged(&mut self, what: &dyn std::fmt::Display) {
        self.damaged += 1;
        self.rt.stats.counters[1] = self.damaged;
        if self.damaged <= 3 || self.damaged.is_multiple_of(50) {
            tracing::warn!(total = self.damaged, "dropped damaged input: {what}");
        } else {
            tracing::debug!(total = self.damaged, "dropped damaged input: {what}");
        }
    }

    fn publish(&mut self, msg: RadarDetections) {
        let mut checked = msg;
        // Validate with a provisional header: what goes out must pass every consumer's check.
        checked.header.seq = 1;
        checked.header.stamp_ns = now_ns();
        checked.header.producer = Producer::Radar.code();
        if let Err(e) = checked.validate() {
            tracing::error!("not publishing invalid detections: {e}");
            self.rt.stats.error(format!("invalid detections: {e}"));
            return;
        }
        match self.publisher.publish(&msg) {
            Ok(_) => {
                self.rt.stats.messages_out += 1;
                self.rt.stats.counters[0] += 1;
            }
            Err(e) => self.rt.stats.error(e.to_string()),
        }
    }
}

fn kind(r: &Response) -> &'static str {
    match r {
        Response::SystemInfo(_) => "system_info",
        Response::SensorInfo(_) => "sensor_info",
        Response::Metadata { .. } => "metadata",
        Response::Result { .. } => "a result frame",
        Response::Ok { .. } => "an ok",
        Response::Start => "start",
        Response::Stop => "stop",
        Response::Error(_) => "an error",
        Response::Log(_) => "a log",
    }
}

/// The server's own log lines, at their level.
fn log_server(l: &LogMessage) {
    let (module, text) = (l.module.as_str(), l.log.as_str());
    match l.level.as_str() {
        "ERROR" => tracing::error!(module, "A121 server: {text}"),
        "WARNING" => tracing::warn!(module, "A121 server: {text}"),
        "INFO" => tracing::info!(module, "A121 server: {text}"),
        _ => tracing::debug!(module, level = l.level, "A121 server: {text}"),
    }
}
