//! Fault injection under real systemd: systemd 252 as PID 1 of private pid, mount, UTS and
//! cgroup namespaces (see `../shared/reference/systemd-in-namespace.md`), the shipped units
//! as `systemd/install.sh` installs them, the simulator in place of the devices.
//!
//! Every service is SIGKILLed in turn, then the NMPC is SIGSTOPped (only systemd's
//! `WatchdogSec=` can catch a hung loop). For each: systemd restarts it within 2 s
//! (`WatchdogSec` + 2 s for the hang); while a control-path service (ekf, nmpc, watchdog,
//! base) is down the base applies zero (for the base itself: the simulated wheels stop);
//! motion resumes after the restart; the dead instance's iceoryx2 node and every shared
//! memory segment of its ports are gone; `systemctl show` and the journal say why.
//!
//! The "machine": `/etc` and `/usr` are read-only overlays of the staging root on the
//! host's, so the units, config, binaries and the `safenav` user exist only inside it;
//! `/run` is private, with `/run/safenav` bound to a test folder, and `/dev/shm` is the
//! host's, so the test watches the stack from outside through iceoryx2 (as the `safenav`
//! user: the segments are owner-only). Needs root; prints SKIP and returns when the
//! namespace cannot be made.

use safenav_tests::harness::{Child, TestDomain, bin, json_lines, wait_until};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const SERVICES: [&str; 7] = ["rplidar", "bno055", "a121", "ekf", "nmpc", "watchdog", "base"];
const CONTROL_PATH: [&str; 4] = ["ekf", "nmpc", "watchdog", "base"];
const DRIVERS: [&str; 3] = ["rplidar", "bno055", "a121"];
/// `WatchdogSec=` of the shipped units.
const WATCHDOG_SEC: Duration = Duration::from_secs(2);

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn now_ns() -> u64 {
    ipc_types::now_ns()
}

fn sh(cmd: &mut Command) -> (bool, String) {
    match cmd.output() {
        Ok(o) => (
            o.status.success(),
            format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr)),
        ),
        Err(e) => (false, e.to_string()),
    }
}

/// Why the namespace cannot be made on this machine, if it cannot.
fn unsupported() -> Option<String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Some("not root (unshare, mount and the cgroup tree need CAP_SYS_ADMIN)".into());
    }
    for tool in ["/usr/lib/systemd/systemd", "/usr/bin/unshare", "/usr/bin/nsenter", "/usr/bin/setpriv"] {
        if !Path::new(tool).exists() {
            return Some(format!("{tool} is missing"));
        }
    }
    if cgroup2_root().is_none() {
        return Some("no writable cgroup2 hierarchy (/sys/fs/cgroup/unified or /sys/fs/cgroup)".into());
    }
    None
}

/// The host's cgroup2 mount: hybrid layout here, pure v2 elsewhere.
fn cgroup2_root() -> Option<PathBuf> {
    ["/sys/fs/cgroup/unified", "/sys/fs/cgroup"]
        .into_iter()
        .map(PathBuf::from)
        .find(|p| p.join("cgroup.procs").exists() && !p.join("cpu").exists())
}

/// One booted machine; torn down (systemd exits, cgroups removed) when dropped.
struct Machine {
    work: tempfile::TempDir,
    cgroup: PathBuf,
    unshare: std::process::Child,
    systemd: i32,
    uid: u32,
}

impl Machine {
    /// Installs into a staging root, writes the test's units and drop-ins, boots systemd.
    /// Err(reason) when the namespace or systemd cannot be brought up at all.
    fn boot(domain: &str) -> Result<Self, String> {
        let work = tempfile::Builder::new().prefix("safenav-sd-").tempdir().unwrap();
        let w = work.path().to_owned();
        let root = w.join("root");
        std::fs::create_dir_all(root.join("etc")).unwrap();
        // The host's user database, plus the safenav user made by the shipped sysusers file.
        for f in ["passwd", "group", "shadow", "gshadow"] {
            std::fs::copy(Path::new("/etc").join(f), root.join("etc").join(f)).unwrap();
        }
        let (ok, out) = sh(Command::new(repo().join("systemd/install.sh"))
            .arg("--root")
            .arg(&root)
            .arg("--from")
            .arg(bin("safenav").parent().unwrap())
            .arg("--no-enable"));
        assert!(ok, "install.sh:\n{out}");
        std::fs::copy(bin("safenav-sim"), root.join("usr/local/bin/safenav-sim")).unwrap();
        let (ok, out) = sh(Command::new("systemd-sysusers")
            .arg(format!("--root={}", root.display()))
            .arg(root.join("usr/lib/sysusers.d/safenav.conf")));
        assert!(ok, "systemd-sysusers --root:\n{out}");
        let passwd = std::fs::read_to_string(root.join("etc/passwd")).unwrap();
        let uid: u32 = passwd
            .lines()
            .find_map(|l| l.strip_prefix("safenav:x:"))
            .and_then(|r| r.split(':').next())
            .and_then(|u| u.parse().ok())
            .expect("sysusers made the safenav user");

        // /run/safenav: the tmpfiles entry's folders, owner safenav, no world access.
        let run = w.join("run-safenav");
        std::fs::create_dir_all(run.join("iceoryx2")).unwrap();
        for d in [run.clone(), run.join("iceoryx2")] {
            std::os::unix::fs::chown(&d, Some(uid), Some(uid)).unwrap();
            std::fs::set_permissions(&d, std::os::unix::fs::PermissionsExt::from_mode(0o750)).unwrap();
        }
        // The scenario outlasts the test; otherwise as straight.toml.
        let scenario = std::fs::read_to_string(repo().join("config/scenarios/straight.toml"))
            .unwrap()
            .replace("duration_s = 60.0", "duration_s = 600.0");
        assert!(scenario.contains("duration_s = 600.0"));
        std::fs::write(run.join("scenario.toml"), scenario).unwrap();
        std::os::unix::fs::chown(run.join("scenario.toml"), Some(uid), Some(uid)).unwrap();

        let units = w.join("units");
        std::fs::create_dir_all(&units).unwrap();
        let write = |name: &str, text: String| {
            let p = units.join(name);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, text).unwrap();
        };
        write(
            "safenav-test.target",
            "[Unit]\nDefaultDependencies=no\n\
             Wants=systemd-journald.socket safenav-sim.service safenav.target\n\
             After=systemd-journald.socket safenav-sim.service safenav.target\n"
                .into(),
        );
        write(
            "safenav-sim.service",
            format!(
                "[Unit]\nDefaultDependencies=no\nAfter=systemd-journald.socket\n\
                 [Service]\nType=notify\nUser=safenav\nGroup=safenav\nUMask=0077\n\
                 Environment=SAFENAV_DOMAIN={domain} SAFENAV_IPC_ROOT=/run/safenav/iceoryx2\n\
                 ExecStart=/usr/local/bin/safenav-sim --scenario /run/safenav/scenario.toml --links /run/safenav/sim\n"
            ),
        );
        // The shipped units, unchanged, plus what a test machine needs: no default
        // dependencies (they would start the host's sysinit units), the test's domain, and
        // the drivers on the simulator's ptys instead of /dev/safenav-*.
        write("safenav.target.d/test.conf", "[Unit]\nDefaultDependencies=no\n".into());
        for s in SERVICES {
            let mut conf = format!(
                "[Unit]\nDefaultDependencies=no\nAfter=systemd-journald.socket safenav-sim.service\n\
                 [Service]\nEnvironment=SAFENAV_DOMAIN={domain}\n"
            );
            if DRIVERS.contains(&s) {
                conf += &format!(
                    "ExecStart=\nExecStart=/usr/local/bin/safenav-{s} --config /etc/safenav/{s}.toml \
                     --device /run/safenav/sim/{s}\nDeviceAllow=char-pts rw\n"
                );
            }
            write(&format!("safenav-{s}.service.d/test.conf"), conf);
        }

        let (r, u, ws) = (root.display(), units.display(), w.display());
        let init = w.join("init.sh");
        std::fs::write(
            &init,
            format!(
                "#!/bin/bash\nset -e\n\
                 mount --make-rprivate /\n\
                 umount -R /sys/fs/cgroup 2>/dev/null || umount -l /sys/fs/cgroup\n\
                 mount -t cgroup2 -o nsdelegate cgroup2 /sys/fs/cgroup\n\
                 mount -t overlay overlay -o lowerdir={r}/etc:/etc /etc\n\
                 mount -t overlay overlay -o lowerdir={r}/usr:/usr /usr\n\
                 mount -t tmpfs -o mode=755 tmpfs /run\n\
                 mkdir -p /run/safenav && mount --bind {ws}/run-safenav /run/safenav\n\
                 if [ -d /var/log/journal ]; then mount -t tmpfs tmpfs /var/log/journal; fi\n\
                 mkdir -p /run/systemd/system && cp -r {u}/. /run/systemd/system/\n\
                 export container=other\n\
                 exec /usr/lib/systemd/systemd --system --unit=safenav-test.target --log-target=journal --show-status=no\n"
            ),
        )
        .unwrap();
        std::fs::set_permissions(&init, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();

        let cgroup = cgroup2_root().unwrap().join(format!("safenav-test-{}", std::process::id()));
        std::fs::create_dir(&cgroup).map_err(|e| format!("creating {}: {e}", cgroup.display()))?;
        let console = std::fs::File::create(w.join("console.log")).unwrap();
        let unshare = Command::new("setsid")
            .arg("bash")
            .arg("-c")
            .arg(format!(
                "echo $$ > {}/cgroup.procs && exec unshare --pid --fork --mount --mount-proc --uts --cgroup {}",
                cgroup.display(),
                init.display()
            ))
            .stdin(Stdio::null())
            .stdout(console.try_clone().unwrap())
            .stderr(console)
            .spawn()
            .map_err(|e| format!("spawning unshare: {e}"))?;
        let mut m = Self { work, cgroup, unshare, systemd: 0, uid };
        let parent = m.unshare.id();
        let found = wait_until(Duration::from_secs(10), || {
            let (ok, out) = sh(Command::new("pgrep").args(["-P", &parent.to_string(), "-x", "systemd"]));
            if ok && let Ok(pid) = out.trim().parse() {
                m.systemd = pid;
                return true;
            }
            false
        });
        if !found {
            return Err(format!("systemd did not start in the namespace: {}", m.console()));
        }
        let running = wait_until(Duration::from_secs(20), || {
            matches!(m.ctl(&["is-system-running"]).1.trim(), "running" | "degraded")
        });
        if !running {
            return Err(format!(
                "systemd in the namespace did not finish booting: {} {}",
                m.ctl(&["is-system-running"]).1,
                m.console()
            ));
        }
        Ok(m)
    }

    fn console(&self) -> String {
        std::fs::read_to_string(self.work.path().join("console.log")).unwrap_or_default()
    }

    /// A command inside the machine.
    fn inside(&self, args: &[&str]) -> (bool, String) {
        let t = self.systemd.to_string();
        sh(Command::new("nsenter").args(["-t", &t, "-m", "-p", "-u", "-C", "--"]).args(args))
    }

    fn ctl(&self, args: &[&str]) -> (bool, String) {
        let mut a = vec!["systemctl"];
        a.extend_from_slice(args);
        self.inside(&a)
    }

    fn show(&self, unit: &str, prop: &str) -> String {
        self.ctl(&["show", "-p", prop, "--value", unit]).1.trim().to_owned()
    }

    fn journal(&self, unit: &str) -> String {
        self.inside(&["journalctl", "--no-pager", "-o", "cat", "-u", unit]).1
    }

    /// Host pids of a unit's processes (cgroup.procs lists host pids).
    fn host_pids(&self, unit: &str) -> Vec<i32> {
        std::fs::read_to_string(self.cgroup.join("system.slice").join(unit).join("cgroup.procs"))
            .unwrap_or_default()
            .lines()
            .filter_map(|l| l.trim().parse().ok())
            .collect()
    }

    /// The last lines of the journals that explain a failure around `unit`.
    fn diag(&self, unit: &str) -> String {
        let mut out = String::new();
        for u in [unit, "safenav-watchdog.service", "safenav-sim.service"] {
            let j = self.journal(u);
            let tail: Vec<&str> = j.lines().rev().take(15).collect();
            out += &format!("--- {u}\n{}\n", tail.into_iter().rev().collect::<Vec<_>>().join("\n"));
        }
        out
    }

    fn ipc_root(&self) -> PathBuf {
        self.work.path().join("run-safenav/iceoryx2")
    }

    /// `program args` from the host, as the safenav user (the segments are owner-only, and
    /// the services' user namespaces map no other user), in the stack's IPC root.
    fn as_safenav(&self, domain: &TestDomain, program: &Path, args: &[&str]) -> Child {
        let uid = self.uid.to_string();
        let ipc_root = self.ipc_root();
        let mut argv = vec!["--reuid", &uid, "--regid", &uid, "--clear-groups", "--", program.to_str().unwrap()];
        argv.extend_from_slice(args);
        domain.spawn_env(Path::new("/usr/bin/setpriv"), &argv, &[("SAFENAV_IPC_ROOT", ipc_root.to_str().unwrap())])
    }

    /// `safenav echo TOPIC --json` as the safenav user.
    fn echo(&self, domain: &TestDomain, topic: &str) -> Child {
        self.as_safenav(domain, &bin("safenav"), &["echo", topic, "--json"])
    }

    /// Everything of a node in the domain's files: its folder under nodes/ and the port
    /// ids named in it (which also name the node's shared-memory segments).
    fn node_of(&self, name: &str) -> Option<(PathBuf, Vec<String>)> {
        let nodes = self.ipc_root().join("nodes");
        for e in std::fs::read_dir(&nodes).ok()?.flatten() {
            let dir = e.path();
            if !dir.is_dir() {
                continue;
            }
            let Ok(files) = std::fs::read_dir(&dir) else { continue };
            let files: Vec<PathBuf> = files.flatten().map(|f| f.path()).collect();
            let named = files.iter().any(|f| {
                f.to_string_lossy().ends_with("node.details")
                    && std::fs::read(f).is_ok_and(|b| {
                        String::from_utf8_lossy(&b)
                            .split(|c: char| !c.is_ascii_alphanumeric() && c != '-')
                            .any(|w| w == name)
                    })
            });
            if named {
                let ports = files
                    .iter()
                    .filter_map(|f| f.file_name()?.to_str()?.strip_suffix(".port_tag").map(str::to_owned))
                    .filter_map(|n| n.rsplit('_').next().map(str::to_owned))
                    .collect();
                return Some((dir, ports));
            }
        }
        None
    }
}

impl Drop for Machine {
    fn drop(&mut self) {
        if self.systemd > 0 {
            let _ = self.ctl(&["exit"]);
            let gone = wait_until(Duration::from_secs(8), || matches!(self.unshare.try_wait(), Ok(Some(_))));
            if !gone {
                // SAFETY: kill(2) on the namespace's PID 1 (a host pid we started): the
                // kernel then kills every process of the pid namespace.
                unsafe {
                    libc::kill(self.systemd, libc::SIGKILL);
                }
            }
        }
        let _ = self.unshare.kill();
        let _ = self.unshare.wait();
        // The cgroup subtree, depth first, once its processes are gone.
        wait_until(Duration::from_secs(5), || {
            let mut dirs = Vec::new();
            let mut stack = vec![self.cgroup.clone()];
            while let Some(d) = stack.pop() {
                for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
                    if e.path().is_dir() {
                        stack.push(e.path());
                    }
                }
                dirs.push(d);
            }
            for d in dirs.iter().rev() {
                let _ = std::fs::remove_dir(d);
            }
            !self.cgroup.exists()
        });
    }
}

/// What the base applied, from `safenav echo applied --json`: (stamp, moving).
fn applied(echo: &Child) -> Vec<(u64, bool)> {
    json_lines(&echo.stdout())
        .iter()
        .filter_map(|m| {
            let stamp = m["header"]["stamp_ns"].as_u64()?;
            let moving = m["gate"] == "Applied" && (m["v_mps"].as_f64()? != 0.0 || m["omega_radps"].as_f64()? != 0.0);
            Some((stamp, moving))
        })
        .collect()
}

/// Issue 18 under systemd: a publisher without the keys, as the stack's own user, sends
/// plausible commands at 500 Hz while the NMPC hangs: the robot never moves on them, the
/// base counts them foreign, and the NMPC drives again once it is back.
fn rogue_commands_move_nothing(m: &Machine, domain: &TestDomain, applied_echo: &Child) {
    let nmpc = m.host_pids("safenav-nmpc.service");
    let signal = |sig| {
        for p in &nmpc {
            // SAFETY: kill(2) on the unit's processes, host pids read from its cgroup.
            unsafe { libc::kill(*p, sig) };
        }
    };
    assert!(wait_until(Duration::from_secs(30), || applied(applied_echo).iter().rev().take(3).all(|&(_, mv)| mv)));
    signal(libc::SIGSTOP);
    let stopped = wait_until(Duration::from_secs(5), || applied(applied_echo).last().is_some_and(|&(_, mv)| !mv));
    assert!(stopped, "the robot did not stop when the NMPC hung");
    let health = m.echo(domain, "health");
    let rogue = m.as_safenav(
        domain,
        &bin("standin"),
        &["--name", "nmpc", "publish", "--topic", "command", "--rate", "500", "--v", "0.1"],
    );
    let from = ipc_types::now_ns();
    std::thread::sleep(Duration::from_secs(3));
    // Motion at the foreigner's speed, exactly 0.1 m/s (systemd's watchdog restarts the hung
    // NMPC after 2 s, and the new one drives, on its own commands).
    let moved = json_lines(&applied_echo.stdout())
        .iter()
        .filter(|a| a["header"]["stamp_ns"].as_u64().is_some_and(|t| t > from))
        .filter(|a| a["gate"] == "Applied" && a["v_mps"].as_f64() == Some(0.1))
        .count();
    let foreign = json_lines(&health.stdout())
        .iter()
        .filter(|h| h["service"] == "Base")
        .filter_map(|h| h["foreign_in"].as_u64())
        .max()
        .unwrap_or(0);
    let rogue_log = rogue.stderr();
    drop(rogue);
    signal(libc::SIGCONT);
    println!("rogue commands under systemd: the base ignored {foreign} as foreign; {moved} moving applied");
    assert_eq!(moved, 0, "the robot moved on foreign commands under systemd");
    assert!(foreign >= 1000, "too few foreign commands reached the base: {foreign}\n{rogue_log}");
    let again = wait_until(Duration::from_secs(30), || applied(applied_echo).last().is_some_and(|&(_, mv)| mv));
    assert!(again, "the NMPC did not drive again after SIGCONT");
}

/// The simulated robot's motion from `safenav echo truth --json`: (stamp, max(|v|, |ω|)).
fn truth_speed(echo: &Child) -> Vec<(u64, f64)> {
    json_lines(&echo.stdout())
        .iter()
        .filter_map(|m| {
            let stamp = m["header"]["stamp_ns"].as_u64()?;
            let v = m["speed_mps"].as_f64()?.abs().max(m["yaw_rate_radps"].as_f64()?.abs());
            Some((stamp, v))
        })
        .collect()
}

fn ms(ns: u64) -> f64 {
    ns as f64 / 1e6
}

struct Outcome {
    unit: String,
    fault: &'static str,
    restart_ms: f64,
    stop_ms: Option<f64>,
    resume_ms: f64,
    result: String,
}

/// Injects `fault` into `svc` and checks everything the module header lists.
fn inject(m: &Machine, applied_echo: &Child, truth_echo: &Child, svc: &str, fault: &'static str) -> Outcome {
    let unit = format!("safenav-{svc}.service");
    let old_main = m.show(&unit, "MainPID");
    let restarts: u32 = m.show(&unit, "NRestarts").parse().unwrap();
    let node = match svc {
        "rplidar" => "lidar",
        "bno055" => "imu",
        "a121" => "radar",
        s => s,
    };
    let (node_dir, ports) =
        m.node_of(node).unwrap_or_else(|| panic!("{svc}: no iceoryx2 node named {node} in {}", m.ipc_root().display()));
    assert!(!ports.is_empty(), "{svc}: its node has no ports");
    let pids = m.host_pids(&unit);
    assert!(!pids.is_empty(), "{unit}: no processes in its cgroup");

    let t0 = now_ns();
    let start = Instant::now();
    let sig = if fault == "SIGKILL" { libc::SIGKILL } else { libc::SIGSTOP };
    for p in &pids {
        // SAFETY: kill(2) on the unit's processes, host pids read from its cgroup.
        unsafe {
            libc::kill(*p, sig);
        }
    }

    // Restarted: a new main process that is active again (Type=notify: READY=1 sent).
    let limit = if fault == "SIGKILL" { Duration::from_secs(2) } else { WATCHDOG_SEC + Duration::from_secs(2) };
    let mut results_seen = Vec::new();
    let back = wait_until(limit + Duration::from_secs(10), || {
        let r = m.show(&unit, "Result");
        if !results_seen.contains(&r) {
            results_seen.push(r);
        }
        let main = m.show(&unit, "MainPID");
        main != old_main && main != "0" && m.show(&unit, "ActiveState") == "active"
    });
    let restart = start.elapsed();
    assert!(back, "{unit} not back after {fault} within {:?}; journal:\n{}", restart, m.journal(&unit));
    let t_back = now_ns();
    assert!(
        restart <= limit,
        "{unit}: restart after {fault} took {restart:?} (limit {limit:?}); journal:\n{}",
        m.journal(&unit)
    );

    // The reason is visible.
    let n: u32 = m.show(&unit, "NRestarts").parse().unwrap();
    assert_eq!(n, restarts + 1, "{unit}: NRestarts");
    let journal = m.journal(&unit);
    let (want_result, want_line) =
        if fault == "SIGKILL" { ("signal", "status=9/KILL") } else { ("watchdog", "Watchdog timeout") };
    assert!(journal.contains(want_line), "{unit}: journal lacks {want_line:?}:\n{journal}");
    assert!(
        journal.contains(&format!("Failed with result '{want_result}'")),
        "{unit}: journal lacks the result {want_result}:\n{journal}"
    );
    let result = results_seen.iter().find(|r| *r != "success").cloned().unwrap_or_else(|| "success".into());

    // Motion resumes after the restart.
    let resumed = wait_until(Duration::from_secs(20), || applied(applied_echo).iter().any(|&(t, mv)| t > t_back && mv));
    assert!(resumed, "{unit}: no motion within 20 s after the restart after {fault}\n{}", m.diag(&unit));
    let resume = applied(applied_echo).iter().find(|&&(t, mv)| t > t_back && mv).unwrap().0;

    // Stopped while a control-path service was down: the base applied zero (for the base
    // itself, whose zero cannot be published, the simulated robot came to rest).
    let stop_ms = if svc == "base" {
        // The simulator zeroes the wheels 100 ms after the last applied motion; they then
        // slow down through their 50 ms lag. The restarted base applies zero until the
        // NMPC has sent 3 fresh commands, so "at rest" must come before motion resumes.
        let rest = truth_speed(truth_echo).iter().find(|&&(t, v)| t > t0 && t < resume && v < 0.01).map(|&(t, _)| t);
        assert!(
            rest.is_some(),
            "base down for {} ms: the robot was not at rest (< 1 cm/s) before motion resumed at {} ms",
            ms(t_back - t0),
            ms(resume - t0)
        );
        rest.map(|t| ms(t - t0))
    } else {
        // The stop: the first zero after the last motion applied while the service was
        // down (the stack may also have been stopped, briefly, before the fault).
        let log = applied(applied_echo);
        let last_motion = log.iter().filter(|&&(t, mv)| t > t0 && t < t_back && mv).map(|&(t, _)| t).max();
        let from = last_motion.unwrap_or(t0);
        let zero = log.iter().find(|&&(t, mv)| t > from && !mv).map(|&(t, _)| t);
        if CONTROL_PATH.contains(&svc) {
            let z = zero.unwrap_or_else(|| panic!("{unit} down: the base never applied zero"));
            assert!(z < t_back, "{unit} down: no zero before the restart ({} ms)", ms(t_back - t0));
            // Motion on a dead or hung control path may last only as long as the last
            // command is valid plus the watchdog's deadline (100 ms each), with slack.
            assert!(from - t0 <= 300_000_000, "{unit} down: motion still applied {} ms after the fault", ms(from - t0));
        }
        zero.filter(|&z| z < resume).map(|z| ms(z - t0))
    };

    // No iceoryx2 files of the dead instance: its node folder and its ports' segments.
    let clean = wait_until(Duration::from_secs(5), || !node_dir.exists() && leftovers(m, &ports).is_empty());
    assert!(
        clean,
        "{unit}: the dead instance left {} (node folder exists: {})",
        leftovers(m, &ports).join(", "),
        node_dir.exists()
    );

    Outcome {
        unit,
        fault,
        restart_ms: restart.as_secs_f64() * 1e3,
        stop_ms,
        resume_ms: ms(resume.saturating_sub(t0)),
        result,
    }
}

/// Files in /dev/shm or the iceoryx2 root whose names carry one of `ports`.
fn leftovers(m: &Machine, ports: &[String]) -> Vec<String> {
    let mut found = Vec::new();
    let mut stack = vec![PathBuf::from("/dev/shm"), m.ipc_root()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let name = e.file_name().to_string_lossy().into_owned();
                if ports.iter().any(|id| name.contains(id.as_str())) {
                    found.push(p.display().to_string());
                }
            }
        }
    }
    found
}

#[test]
fn every_service_comes_back_under_systemd_and_the_robot_stops_meanwhile() {
    if let Some(why) = unsupported() {
        println!("SKIP systemd fault injection: {why}");
        return;
    }
    let domain = TestDomain::new();
    let machine = match Machine::boot(domain.name()) {
        Ok(m) => m,
        Err(why) => {
            println!("SKIP systemd fault injection: the namespace cannot be made here: {why}");
            return;
        }
    };
    let m = &machine;
    let state = m.ctl(&["is-system-running"]).1;
    let failed = m.ctl(&["list-units", "--failed", "--no-legend", "--plain"]).1;
    assert_eq!(state.trim(), "running", "failed units: {failed}");
    for s in SERVICES {
        let unit = format!("safenav-{s}.service");
        // Type=notify: a service is active once it says READY, a moment after start-up.
        wait_until(Duration::from_secs(10), || m.show(&unit, "ActiveState") == "active");
        assert_eq!(m.show(&unit, "ActiveState"), "active", "{unit}:\n{}", m.journal(&unit));
    }

    // No world access: a user other than safenav cannot join the stack's shared memory.
    let ipc_root = m.ipc_root();
    let (ok, out) = sh(Command::new("setpriv")
        .args(["--reuid", "65534", "--regid", "65534", "--clear-groups", "--"])
        .arg(bin("safenav"))
        .args(["echo", "applied", "-n", "1", "--timeout", "2"])
        .env("SAFENAV_DOMAIN", domain.name())
        .env("SAFENAV_IPC_ROOT", &ipc_root));
    assert!(!ok, "user nobody read the stack's applied motion:\n{out}");

    let applied_echo = m.echo(&domain, "applied");
    let truth_echo = m.echo(&domain, "truth");
    let moving = wait_until(Duration::from_secs(60), || applied(&applied_echo).iter().any(|&(_, mv)| mv));
    assert!(
        moving,
        "the stack never moved the robot; echo: {}\nnmpc journal:\n{}\nwatchdog journal:\n{}\nekf journal:\n{}",
        applied_echo.stderr(),
        m.journal("safenav-nmpc.service"),
        m.journal("safenav-watchdog.service"),
        m.journal("safenav-ekf.service")
    );

    let mut outcomes = Vec::new();
    for s in SERVICES {
        outcomes.push(inject(m, &applied_echo, &truth_echo, s, "SIGKILL"));
    }
    outcomes.push(inject(m, &applied_echo, &truth_echo, "nmpc", "SIGSTOP"));
    rogue_commands_move_nothing(m, &domain, &applied_echo);

    println!("{:<26} {:<8} {:>10} {:>9} {:>10}  result", "unit", "fault", "restart ms", "stop ms", "resume ms");
    for o in &outcomes {
        let stop = o.stop_ms.map_or("-".into(), |s| format!("{s:.0}"));
        println!(
            "{:<26} {:<8} {:>10.0} {:>9} {:>10.0}  {}",
            o.unit, o.fault, o.restart_ms, stop, o.resume_ms, o.result
        );
    }
    drop(applied_echo);
    drop(truth_echo);
    drop(machine);
}
