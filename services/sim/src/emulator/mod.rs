//! Device emulators: each is a pseudo-terminal whose far end behaves like the device on its
//! UART, paced at the real baud rate (a pty ignores the baud rate), with fault knobs.

pub mod a121;
pub mod bno055;
pub mod rplidar;

use serialport::{SerialPort, TTYPort};
use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A fault on the device's link or in the device, active in `[at_s, at_s + for_s)` of the
/// emulator's own clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fault {
    pub kind: FaultKind,
    pub at_s: f64,
    pub for_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// Flip one bit in one byte of 50 sent, at random.
    Corrupt,
    /// Drop one byte of 50 sent, at random.
    Drop,
    /// Send nothing (the device hangs); what it would have sent is lost.
    Stall,
    /// Close the pty (the USB adapter is pulled) and reopen it afterwards.
    Unplug,
    /// The device reports an error in its health (RPLiDAR) or status registers.
    DeviceError,
    /// The device reboots at `at_s` (scan stops, state resets).
    Reboot,
}

impl std::str::FromStr for Fault {
    type Err = String;
    /// `KIND@T` or `KIND@T+D` (seconds), e.g. `unplug@2+1.5`.
    fn from_str(s: &str) -> Result<Self, String> {
        let (kind, when) = s.split_once('@').ok_or_else(|| format!("fault {s:?}: expected KIND@T[+D]"))?;
        let kind = match kind {
            "corrupt" => FaultKind::Corrupt,
            "drop" => FaultKind::Drop,
            "stall" => FaultKind::Stall,
            "unplug" => FaultKind::Unplug,
            "error" => FaultKind::DeviceError,
            "reboot" => FaultKind::Reboot,
            k => return Err(format!("fault {s:?}: unknown kind {k:?} (corrupt, drop, stall, unplug, error, reboot)")),
        };
        let (at, dur) = when.split_once('+').unwrap_or((when, "0"));
        let num = |v: &str, what: &str| {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x >= 0.0)
                .ok_or_else(|| format!("fault {s:?}: {what} {v:?} is not a number of seconds ≥ 0"))
        };
        Ok(Fault { kind, at_s: num(at, "time")?, for_s: num(dur, "duration")? })
    }
}

/// Which faults are active at `t`.
pub fn active(faults: &[Fault], kind: FaultKind, t: f64) -> bool {
    faults.iter().any(|f| f.kind == kind && t >= f.at_s && t < f.at_s + f.for_s.max(1e-3))
}

/// A pty whose slave end is reachable at a stable symlink, like a udev name.
///
/// A tty keeps the exclusive mode a driver sets (TIOCEXCL) for as long as the tty exists,
/// and a pty's exists while its master is open: a driver killed and restarted as an
/// unprivileged user would get EBUSY forever. A real device's mode ends with its client's
/// last close, so here the pty is replaced by a fresh one at the same link when the client
/// leaves (the master then reads EIO, a hang-up). With no client attached what the device sends is
/// lost, as on a UART with nothing plugged in.
pub struct PtyLink {
    pub master: TTYPort,
    link: PathBuf,
    slave_path: String,
    /// A client had the slave open at the last read.
    attached: bool,
}

/// No client has the slave open: the master reads EIO (serialport reports the hang-up
/// its poll sees first as a broken pipe).
fn no_client(e: &io::Error) -> bool {
    e.raw_os_error() == Some(libc::EIO) || e.kind() == io::ErrorKind::BrokenPipe
}

impl PtyLink {
    /// Creates a pty in raw mode and points `link` at its slave.
    pub fn open(link: &Path) -> io::Result<Self> {
        let (master, slave_path) = Self::pair(link)?;
        Ok(Self { master, link: link.to_owned(), slave_path, attached: false })
    }

    fn pair(link: &Path) -> io::Result<(TTYPort, String)> {
        let (mut master, slave) = TTYPort::pair().map_err(|e| io::Error::other(format!("creating a pty: {e}")))?;
        master.set_timeout(Duration::from_millis(1)).map_err(|e| io::Error::other(e.to_string()))?;
        let slave_path = slave.name().ok_or_else(|| io::Error::other("pty without a slave name"))?;
        drop(slave);
        Self::clear_for_link(link)?;
        std::os::unix::fs::symlink(&slave_path, link)?;
        Ok((master, slave_path))
    }

    /// Makes room for the link at `link`: nothing there, or a symlink to a pty (a previous
    /// emulator's, live or dead) that may go. Anything else is the user's and is kept: the
    /// link used to replace whatever file stood at the path.
    fn clear_for_link(link: &Path) -> io::Result<()> {
        match std::fs::symlink_metadata(link) {
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(io::Error::new(e.kind(), format!("{}: {e}", link.display()))),
            Ok(m)
                if m.file_type().is_symlink() && std::fs::read_link(link).is_ok_and(|t| t.starts_with("/dev/pts/")) =>
            {
                std::fs::remove_file(link)
            }
            Ok(_) => Err(io::Error::new(
                io::ErrorKind::AlreadyExists,
                format!("{} exists and is not a link to a pty; refusing to replace it", link.display()),
            )),
        }
    }

    pub fn slave_path(&self) -> &str {
        &self.slave_path
    }

    /// Reads what the client sent, without blocking for more than a millisecond; when the
    /// client has left, a fresh pty takes the link.
    pub fn read_available(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        use std::io::Read;
        match self.master.read(buf) {
            Ok(n) => {
                self.attached = true;
                Ok(n)
            }
            Err(e) if e.kind() == io::ErrorKind::TimedOut || e.kind() == io::ErrorKind::WouldBlock => {
                self.attached = true;
                Ok(0)
            }
            Err(e) if no_client(&e) => {
                if std::mem::take(&mut self.attached) {
                    (self.master, self.slave_path) = Self::pair(&self.link)?;
                }
                Ok(0)
            }
            Err(e) => Err(e),
        }
    }

    /// Sends to the client; with none attached the bytes are lost.
    pub fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        use std::io::Write;
        match self.master.write_all(bytes) {
            Err(e) if no_client(&e) => Ok(()),
            r => r,
        }
    }
}

impl Drop for PtyLink {
    fn drop(&mut self) {
        // The link disappears with the device, as a udev name does.
        if std::fs::read_link(&self.link).is_ok_and(|t| t.to_string_lossy() == self.slave_path) {
            let _ = std::fs::remove_file(&self.link);
        }
    }
}

/// The most bytes a device holds for its client (64 KiB). A real device's transmit buffer
/// is far smaller; a client that floods commands and never reads makes it drop answers.
/// An emulator drops each answer that would pass this, whole, so its memory stays bounded.
pub const OUT_QUEUE_CAP: usize = 64 * 1024;

/// Appends `bytes` to a device's output unless that would pass [`OUT_QUEUE_CAP`]; false:
/// dropped.
pub fn enqueue(
    out: &mut std::collections::VecDeque<u8>,
    bytes: impl IntoIterator<Item = u8, IntoIter: ExactSizeIterator>,
) -> bool {
    let bytes = bytes.into_iter();
    if out.len() + bytes.len() > OUT_QUEUE_CAP {
        return false;
    }
    out.extend(bytes);
    true
}

/// Bytes the link may carry in `dt_s` seconds at `baud` (8N1: 10 bits a byte).
pub fn byte_budget(baud: u32, dt_s: f64) -> f64 {
    baud as f64 / 10.0 * dt_s
}

/// What happened to a device's link at the start of a loop turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Turn {
    /// Reboot faults that came due (each fires once).
    pub reboots: usize,
    /// The link was pulled just now: the device lost power.
    pub unplugged: bool,
    /// The link is there (reopened if it had been pulled).
    pub up: bool,
}

/// The part of every emulator's loop that is about the link, not the device: the pty that
/// goes away under an Unplug fault and comes back after it, one-shot reboots, and output
/// paced at the baud rate and damaged by the Stall, Corrupt and Drop faults.
pub struct DeviceLink<'a> {
    name: &'static str,
    path: &'a Path,
    faults: &'a [Fault],
    pty: Option<PtyLink>,
    rebooted: Vec<bool>,
    /// Faults hit random bytes: a fixed period could always land on the same byte of a
    /// frame and never on its check bits.
    pub rng: rand::rngs::StdRng,
    budget: f64,
}

impl<'a> DeviceLink<'a> {
    pub fn open(name: &'static str, path: &'a Path, faults: &'a [Fault], seed: u64) -> io::Result<Self> {
        use rand::SeedableRng;
        let pty = PtyLink::open(path)?;
        tracing::info!(link = %path.display(), "{name} emulator ready");
        Ok(Self {
            name,
            path,
            faults,
            pty: Some(pty),
            rebooted: vec![false; faults.len()],
            rng: rand::rngs::StdRng::seed_from_u64(seed),
            budget: 0.0,
        })
    }

    /// Reboots due at `now`, and the link's state under the Unplug fault.
    pub fn turn(&mut self, now: f64) -> io::Result<Turn> {
        let mut reboots = 0;
        for (f, done) in self.faults.iter().zip(self.rebooted.iter_mut()) {
            if f.kind == FaultKind::Reboot && now >= f.at_s && !*done {
                *done = true;
                tracing::warn!("{} emulator: reboot", self.name);
                reboots += 1;
            }
        }
        if active(self.faults, FaultKind::Unplug, now) {
            let unplugged = self.pty.take().is_some();
            if unplugged {
                tracing::warn!("{} emulator: unplugged", self.name);
            }
            return Ok(Turn { reboots, unplugged, up: false });
        }
        if self.pty.is_none() {
            tracing::warn!("{} emulator: plugged in again", self.name);
            self.pty = Some(PtyLink::open(self.path)?);
        }
        Ok(Turn { reboots, unplugged: false, up: true })
    }

    /// What the client sent since the last turn (empty while unplugged).
    pub fn read<'b>(&mut self, buf: &'b mut [u8]) -> &'b [u8] {
        let n = match self.pty.as_mut().map(|p| p.read_available(buf)) {
            Some(Ok(n)) => n,
            Some(Err(e)) => {
                tracing::debug!("{} emulator read: {e}", self.name);
                0
            }
            None => 0,
        };
        &buf[..n]
    }

    /// Sends what `dt_s` of link time at `baud` carries (the unused budget saved up to
    /// `cap` bytes) of the `pending` bytes `take` hands out, damaged as the faults say.
    pub fn send(
        &mut self,
        now: f64,
        dt_s: f64,
        baud: u32,
        cap: f64,
        pending: usize,
        take: impl FnOnce(usize) -> Vec<u8>,
    ) {
        self.budget = (self.budget + byte_budget(baud, dt_s)).min(cap);
        let n = (self.budget as usize).min(pending);
        if n == 0 {
            return;
        }
        self.budget -= n as f64;
        let bytes = damage(take(n), self.faults, now, &mut self.rng);
        if !bytes.is_empty()
            && let Some(pty) = self.pty.as_mut()
            && let Err(e) = pty.write_all(&bytes)
        {
            tracing::debug!("{} emulator write: {e}", self.name);
        }
    }
}

/// What the link does to bytes under the Stall, Corrupt and Drop faults.
fn damage(mut bytes: Vec<u8>, faults: &[Fault], now: f64, rng: &mut impl rand::Rng) -> Vec<u8> {
    if active(faults, FaultKind::Stall, now) {
        bytes.clear();
    }
    if active(faults, FaultKind::Corrupt, now) {
        for b in bytes.iter_mut() {
            if rng.random_ratio(1, 50) {
                *b ^= 1 << rng.random_range(0..8);
            }
        }
    }
    if active(faults, FaultKind::Drop, now) {
        bytes.retain(|_| !rng.random_ratio(1, 50));
    }
    bytes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_link_replaces_an_old_pty_link_and_nothing_else() {
        let dir = std::env::temp_dir().join(format!("safenav-link-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A user's file at the path: refused, kept.
        let file = dir.join("notes.txt");
        std::fs::write(&file, "keep me").unwrap();
        let e = PtyLink::open(&file).err().expect("a regular file is not replaced");
        assert!(e.to_string().contains("notes.txt") && e.to_string().contains("refusing"), "{e}");
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep me");
        // A symlink somewhere else than a pty: refused, kept.
        let other = dir.join("other");
        std::os::unix::fs::symlink(&file, &other).unwrap();
        assert!(PtyLink::open(&other).is_err());
        assert_eq!(std::fs::read_link(&other).unwrap(), file);
        // A dead emulator's link to a pty: replaced.
        let stale = dir.join("stale");
        std::os::unix::fs::symlink("/dev/pts/987654", &stale).unwrap();
        let pty = PtyLink::open(&stale).unwrap();
        assert_eq!(std::fs::read_link(&stale).unwrap().to_string_lossy(), pty.slave_path());
        drop(pty);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_client_that_leaves_leaves_a_fresh_pty_at_the_link() {
        use std::io::{Read, Write};
        let dir = std::env::temp_dir().join(format!("safenav-pty-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let link = dir.join("dev");
        let mut pty = PtyLink::open(&link).unwrap();
        let mut buf = [0u8; 8];
        assert_eq!(pty.read_available(&mut buf).unwrap(), 0, "no client yet: nothing, no error");
        let first = pty.slave_path().to_owned();
        // A driver opens it the way the drivers do (serialport: exclusive), talks, dies.
        let mut client =
            serialport::new(link.to_string_lossy(), 115_200).timeout(Duration::from_millis(50)).open_native().unwrap();
        client.write_all(b"hi").unwrap();
        std::thread::sleep(Duration::from_millis(20));
        assert_eq!(pty.read_available(&mut buf).unwrap(), 2);
        drop(client);
        assert_eq!(pty.read_available(&mut buf).unwrap(), 0);
        assert_ne!(pty.slave_path(), first, "the exclusive tty is gone with its client");
        assert_eq!(std::fs::read_link(&link).unwrap().to_string_lossy(), pty.slave_path());
        // The next client gets through and is heard.
        let mut again =
            serialport::new(link.to_string_lossy(), 115_200).timeout(Duration::from_millis(50)).open_native().unwrap();
        pty.write_all(b"ok").unwrap();
        let mut two = [0u8; 2];
        again.read_exact(&mut two).unwrap();
        assert_eq!(&two, b"ok");
        drop(pty);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn faults_parse_and_name_what_is_wrong() {
        assert_eq!("unplug@2+1.5".parse(), Ok(Fault { kind: FaultKind::Unplug, at_s: 2.0, for_s: 1.5 }));
        assert_eq!("reboot@3".parse(), Ok(Fault { kind: FaultKind::Reboot, at_s: 3.0, for_s: 0.0 }));
        assert!("melt@1".parse::<Fault>().unwrap_err().contains("unknown kind"));
        assert!("stall@x".parse::<Fault>().unwrap_err().contains("not a number"));
        assert!("stall".parse::<Fault>().unwrap_err().contains("KIND@T"));
        let f = [Fault { kind: FaultKind::Stall, at_s: 1.0, for_s: 0.5 }];
        assert!(
            active(&f, FaultKind::Stall, 1.2)
                && !active(&f, FaultKind::Stall, 1.6)
                && !active(&f, FaultKind::Drop, 1.2)
        );
    }
}
