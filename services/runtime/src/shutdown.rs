//! SIGTERM / SIGINT handling with signal-hook, the one mechanism in every safenav process.
//!
//! iceoryx2's own signal handling is disabled on every node and WaitSet (see [`crate::ipc`]):
//! two handlers would race for the same signals. signal-hook sets a flag and writes a byte
//! to a socket pair; the read end is attachable to a WaitSet, so a sleeping event loop wakes
//! at once instead of at its next timeout. A second SIGINT while shutting down exits at once
//! (exit code 130), for a stack that hangs on Ctrl-C.

use iceoryx2::prelude::{FileDescriptor, FileDescriptorBased, SynchronousMultiplexing};
use signal_hook::consts::{SIGINT, SIGTERM};
use std::io::{self, Read};
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixStream;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// A shutdown request, observable by flag and by WaitSet.
#[derive(Debug)]
pub struct Shutdown {
    signal: Arc<AtomicUsize>,
    read: UnixStream,
    fd: FileDescriptor,
}

impl Shutdown {
    /// Installs the handlers. Call once per process, before any thread is spawned.
    pub fn install() -> io::Result<Self> {
        let (read, write) = UnixStream::pair()?;
        read.set_nonblocking(true)?;
        write.set_nonblocking(true)?;
        let signal = Arc::new(AtomicUsize::new(0));
        let second = Arc::new(AtomicBool::new(false));
        for sig in [SIGTERM, SIGINT] {
            // Order matters: the conditional exit runs first and only fires once `second`
            // is already set, i.e. on the second signal.
            signal_hook::flag::register_conditional_shutdown(sig, 130, second.clone())?;
            signal_hook::flag::register(sig, second.clone())?;
            signal_hook::flag::register_usize(sig, signal.clone(), sig as usize)?;
            signal_hook::low_level::pipe::register(sig, write.try_clone()?)?;
        }
        let fd = FileDescriptor::non_owning_new(read.as_raw_fd())
            .ok_or_else(|| io::Error::other("signal socket has no valid file descriptor"))?;
        Ok(Self { signal, read, fd })
    }

    /// The signal that requested shutdown, if any.
    pub fn requested(&self) -> Option<i32> {
        match self.signal.load(Ordering::SeqCst) {
            0 => None,
            s => Some(s as i32),
        }
    }

    /// Consumes the wake-up bytes so the WaitSet does not fire again.
    pub fn drain(&self) {
        let mut buf = [0u8; 64];
        while matches!((&self.read).read(&mut buf), Ok(n) if n > 0) {}
    }
}

impl FileDescriptorBased for Shutdown {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.fd
    }
}

impl SynchronousMultiplexing for Shutdown {}
