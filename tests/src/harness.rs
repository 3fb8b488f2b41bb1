//! Real processes for integration tests.
//!
//! Each test makes a [`TestDomain`]: its own iceoryx2 prefix (so tests running in parallel
//! never share shared memory) and its own folder for the children's output. Children are
//! SIGKILLed and reaped when their handle drops, so a failing test leaves no orphan; the
//! domain's leftover iceoryx2 files are removed when the domain drops.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// Path of a workspace binary (`safenav`, `standin`, a service) in the test's target dir.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test>-<hash>  →  target/<profile>/<name>
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is not built: run `cargo build --workspace --bins` before the tests (the README's test command does)",
        path.display()
    );
    path
}

/// An isolated iceoryx2 world plus a scratch folder, for one test.
pub struct TestDomain {
    name: String,
    dir: tempfile::TempDir,
}

impl Default for TestDomain {
    fn default() -> Self {
        Self::new()
    }
}

impl TestDomain {
    pub fn new() -> Self {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let name = format!("t{}x{}", std::process::id(), NEXT.fetch_add(1, Ordering::SeqCst));
        let dir = tempfile::Builder::new().prefix(&format!("safenav-{name}-")).tempdir().expect("tempdir");
        Self { name, dir }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// Starts `bin` with `args` in this domain; stdout and stderr go to files.
    pub fn spawn(&self, bin: &Path, args: &[&str]) -> Child {
        self.spawn_env(bin, args, &[])
    }

    pub fn spawn_env(&self, bin: &Path, args: &[&str], env: &[(&str, &str)]) -> Child {
        self.spawn_to(bin, args, env, None)
    }

    /// [`Self::spawn_env`] with stderr going to `stderr` instead of a file (then
    /// [`Child::stderr`] reads empty).
    pub fn spawn_to(&self, bin: &Path, args: &[&str], env: &[(&str, &str)], stderr_to: Option<Stdio>) -> Child {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let tag = format!(
            "{}-{}",
            bin.file_name().and_then(|n| n.to_str()).unwrap_or("child"),
            NEXT.fetch_add(1, Ordering::SeqCst)
        );
        let stdout = self.dir().join(format!("{tag}.out"));
        let stderr = self.dir().join(format!("{tag}.err"));
        let mut cmd = Command::new(bin);
        cmd.args(args)
            .env("SAFENAV_DOMAIN", &self.name)
            .env("SAFENAV_LOG", "info")
            .env_remove("NOTIFY_SOCKET")
            .env_remove("JOURNAL_STREAM")
            .stdin(Stdio::null())
            .stdout(File::create(&stdout).expect("stdout file"))
            .stderr(stderr_to.unwrap_or_else(|| File::create(&stderr).expect("stderr file").into()));
        for (k, v) in env {
            cmd.env(k, v);
        }
        // The safety chain gets the scheduling its systemd unit gives it, where this test
        // process may give it (CI runs as root): a loaded machine must not make it late. A
        // stand-in gets the priority of the service it stands in for (`--name nmpc`): one
        // time-shared in the NMPC's place missed the watchdog's 100 ms deadline by a few
        // milliseconds on a loaded machine, and the test read that as the stack failing.
        let program = bin.to_string_lossy();
        let role = match args.iter().position(|a| *a == "--name") {
            Some(i) if program.ends_with("standin") => args.get(i + 1).map(|n| format!("safenav-{n}")),
            _ => None,
        };
        if let Some(priority) = safenav_runtime::realtime::priority_of(role.as_deref().unwrap_or(&program)) {
            safenav_runtime::realtime::apply(&mut cmd, priority);
        }
        let child = cmd.spawn().unwrap_or_else(|e| panic!("spawning {}: {e}", bin.display()));
        Child { child: Some(child), tag, stdout, stderr }
    }

    /// Runs to completion (killed after `timeout`), returning (status, stdout, stderr).
    pub fn run(&self, bin: &Path, args: &[&str], timeout: Duration) -> (ExitStatus, String, String) {
        let mut c = self.spawn(bin, args);
        let status = c.wait_timeout(timeout).unwrap_or_else(|| {
            c.kill();
            panic!("{} {args:?} did not finish within {timeout:?}; stderr:\n{}", bin.display(), c.stderr())
        });
        (status, c.stdout(), c.stderr())
    }
}

impl Drop for TestDomain {
    fn drop(&mut self) {
        remove_ipc_files(&self.name);
    }
}

/// iceoryx2 files of a domain: shared memory in /dev/shm and the node/service files under
/// the root path, all named with the domain prefix.
pub fn ipc_files(domain: &str) -> Vec<PathBuf> {
    let prefix = format!("{domain}_");
    let mut found = Vec::new();
    let mut stack = vec![PathBuf::from("/dev/shm"), PathBuf::from("/tmp/iceoryx2")];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let path = e.path();
            if path.is_dir() {
                stack.push(path);
            } else if e.file_name().to_string_lossy().starts_with(&prefix) {
                found.push(path);
            }
        }
    }
    found
}

fn remove_ipc_files(domain: &str) {
    for f in ipc_files(domain) {
        let _ = std::fs::remove_file(f);
    }
}

/// A child process that is SIGKILLed and reaped when dropped.
pub struct Child {
    child: Option<std::process::Child>,
    tag: String,
    stdout: PathBuf,
    stderr: PathBuf,
}

impl Child {
    pub fn pid(&self) -> i32 {
        self.child.as_ref().map_or(0, |c| c.id() as i32)
    }

    pub fn tag(&self) -> &str {
        &self.tag
    }

    /// Sends a real signal.
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) with a pid we own; failure (already gone) is harmless here.
        unsafe {
            libc::kill(self.pid(), sig);
        }
    }

    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// Exit status if it ends within `timeout`.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let start = Instant::now();
        let c = self.child.as_mut()?;
        loop {
            if let Ok(Some(status)) = c.try_wait() {
                return Some(status);
            }
            if start.elapsed() > timeout {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    pub fn is_running(&mut self) -> bool {
        self.child.as_mut().is_some_and(|c| matches!(c.try_wait(), Ok(None)))
    }

    pub fn stdout(&self) -> String {
        std::fs::read_to_string(&self.stdout).unwrap_or_default()
    }

    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// Waits until `pred(stdout)` holds; false on timeout.
    pub fn wait_stdout(&self, timeout: Duration, pred: impl Fn(&str) -> bool) -> bool {
        wait_until(timeout, || pred(&self.stdout()))
    }

    pub fn wait_stderr(&self, timeout: Duration, pred: impl Fn(&str) -> bool) -> bool {
        wait_until(timeout, || pred(&self.stderr()))
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Polls `cond` every 10 ms until it holds or `timeout` passes. (Tests only: services never
/// poll.)
pub fn wait_until(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    loop {
        if cond() {
            return true;
        }
        if start.elapsed() > timeout {
            return false;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Parses newline-separated JSON objects (as `safenav echo --json` prints).
pub fn json_lines(text: &str) -> Vec<serde_json::Value> {
    text.lines().filter(|l| !l.trim().is_empty()).filter_map(|l| serde_json::from_str(l).ok()).collect()
}
