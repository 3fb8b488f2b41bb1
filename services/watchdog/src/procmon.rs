//! Instant detection of dead processes with pidfds.
//!
//! A pidfd (`pidfd_open(2)`, Linux ≥ 5.3) becomes readable the moment its process exits,
//! SIGKILL included. All pidfds sit in one epoll set of our own, and that epoll fd is what
//! the iceoryx2 WaitSet watches (an epoll fd is itself pollable), so processes can be added
//! and removed at run time without re-attaching anything. The pids come from the processes'
//! own `Health` messages.
//!
//! iceoryx2's dead-node scan stays as the backstop (it also reclaims the dead process's
//! shared memory), but it costs about a millisecond per scan, too much to run every tick.

use iceoryx2::prelude::{FileDescriptor, FileDescriptorBased, SynchronousMultiplexing};
use std::cell::RefCell;
use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};

#[derive(Debug)]
struct Watched {
    name: String,
    pid: u32,
    fd: OwnedFd,
}

/// Processes being watched, and the epoll fd that becomes readable when one of them exits.
#[derive(Debug)]
pub struct ProcessMonitor {
    epoll: OwnedFd,
    epoll_view: FileDescriptor,
    // Interior mutability: the WaitSet guard borrows the monitor for the whole event loop.
    watched: RefCell<Vec<Watched>>,
}

fn check(rc: libc::c_int, what: &str) -> io::Result<libc::c_int> {
    if rc < 0 {
        Err(io::Error::new(io::Error::last_os_error().kind(), format!("{what}: {}", io::Error::last_os_error())))
    } else {
        Ok(rc)
    }
}

impl ProcessMonitor {
    pub fn new() -> io::Result<Self> {
        // SAFETY: plain syscall; the returned fd is owned below.
        let fd = check(unsafe { libc::epoll_create1(libc::EPOLL_CLOEXEC) }, "epoll_create1")?;
        // SAFETY: `fd` is a fresh, valid descriptor that nothing else owns.
        let epoll = unsafe { OwnedFd::from_raw_fd(fd) };
        let epoll_view = FileDescriptor::non_owning_new(epoll.as_raw_fd())
            .ok_or_else(|| io::Error::other("epoll fd is not a valid descriptor"))?;
        Ok(Self { epoll, epoll_view, watched: RefCell::new(Vec::new()) })
    }

    /// Starts watching `pid` under `name`; a different pid for the same name (a restart)
    /// replaces the old one. Returns false when already watched.
    pub fn watch(&self, name: &str, pid: u32) -> io::Result<bool> {
        if self.watched.borrow().iter().any(|w| w.name == name && w.pid == pid) {
            return Ok(false);
        }
        self.unwatch(name);
        // SAFETY: pidfd_open takes a pid and flags and returns a new fd or -1.
        let raw = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) } as RawFd;
        check(raw, "pidfd_open")?;
        // SAFETY: `raw` is a fresh pidfd owned from here on.
        let fd = unsafe { OwnedFd::from_raw_fd(raw) };
        let mut ev = libc::epoll_event { events: libc::EPOLLIN as u32, u64: raw as u64 };
        // SAFETY: both fds are valid; `ev` outlives the call.
        check(unsafe { libc::epoll_ctl(self.epoll.as_raw_fd(), libc::EPOLL_CTL_ADD, raw, &mut ev) }, "epoll_ctl")?;
        self.watched.borrow_mut().push(Watched { name: name.to_owned(), pid, fd });
        Ok(true)
    }

    fn unwatch(&self, name: &str) {
        // Closing a pidfd removes it from the epoll set.
        self.watched.borrow_mut().retain(|w| w.name != name);
    }

    /// The processes that exited since the last call (name, pid); they are no longer
    /// watched.
    pub fn take_exited(&self) -> Vec<(String, u32)> {
        let mut events = [libc::epoll_event { events: 0, u64: 0 }; 16];
        // SAFETY: `events` is a valid buffer of the length passed; timeout 0 never blocks.
        let n = unsafe { libc::epoll_wait(self.epoll.as_raw_fd(), events.as_mut_ptr(), events.len() as i32, 0) };
        let mut exited = Vec::new();
        for ev in events.iter().take(n.max(0) as usize) {
            let fd = ev.u64 as RawFd;
            let mut watched = self.watched.borrow_mut();
            if let Some(i) = watched.iter().position(|w| w.fd.as_raw_fd() == fd) {
                let w = watched.remove(i);
                exited.push((w.name, w.pid));
            }
        }
        exited
    }

    /// (name, pid) of every watched process.
    pub fn watched(&self) -> Vec<(String, u32)> {
        self.watched.borrow().iter().map(|w| (w.name.clone(), w.pid)).collect()
    }
}

impl FileDescriptorBased for ProcessMonitor {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.epoll_view
    }
}

impl SynchronousMultiplexing for ProcessMonitor {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reports_a_killed_child_at_once() {
        let mut child = std::process::Command::new("sleep").arg("30").spawn().expect("spawn sleep");
        let m = ProcessMonitor::new().unwrap();
        assert!(m.watch("sleeper", child.id()).unwrap());
        assert!(!m.watch("sleeper", child.id()).unwrap(), "already watched");
        assert!(m.take_exited().is_empty());
        child.kill().unwrap();
        let _ = child.wait();
        assert_eq!(m.take_exited(), vec![("sleeper".to_string(), child.id())]);
        assert!(m.watched().is_empty());
    }

    #[test]
    fn an_unknown_pid_is_an_error() {
        let m = ProcessMonitor::new().unwrap();
        assert!(m.watch("ghost", 0x3fff_fff0).is_err());
    }
}
