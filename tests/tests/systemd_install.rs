//! `systemd/install.sh` into a staging root (`--root`), with the workspace's real binaries
//! (`--from target/debug`): what it installs, that a second run and a dry run change
//! nothing, that the user's edited config survives both an install and an uninstall, and
//! that `--uninstall` leaves the root as it found it.

use safenav_tests::harness::bin;
use std::collections::BTreeMap;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;

const SERVICES: [&str; 7] = ["rplidar", "bno055", "a121", "ekf", "nmpc", "watchdog", "base"];
const BINARIES: [&str; 8] = [
    "safenav",
    "safenav-rplidar",
    "safenav-bno055",
    "safenav-a121",
    "safenav-ekf",
    "safenav-nmpc",
    "safenav-watchdog",
    "safenav-base",
];

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn debug_dir() -> PathBuf {
    bin("safenav").parent().unwrap().to_owned()
}

/// Runs install.sh with `args`; panics with its output unless it exits 0. Returns stdout.
fn install(root: &Path, args: &[&str]) -> String {
    let out = Command::new(repo().join("systemd/install.sh"))
        .arg("--root")
        .arg(root)
        .args(args)
        .output()
        .expect("running systemd/install.sh");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "install.sh {args:?} failed ({}):\n{stdout}\n{stderr}", out.status);
    stdout
}

/// The binaries from target/debug, copied once: other builds may replace them while the
/// test runs, and a changed binary is (rightly) a change to install.
struct Bins(tempfile::TempDir);

impl Bins {
    fn copy() -> Self {
        let dir = tempfile::tempdir().unwrap();
        for name in BINARIES {
            std::fs::copy(debug_dir().join(name), dir.path().join(name)).unwrap();
        }
        Self(dir)
    }

    fn args(&self) -> Vec<String> {
        vec!["--from".into(), self.0.path().to_string_lossy().into_owned()]
    }

    fn get(&self, name: &str) -> Vec<u8> {
        std::fs::read(self.0.path().join(name)).unwrap()
    }
}

/// Every entry under `root`: relative path → kind, mode and content (or link target).
fn snapshot(root: &Path) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_owned()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
            let meta = std::fs::symlink_metadata(&p).unwrap();
            let mode = meta.permissions().mode() & 0o7777;
            let what = if meta.file_type().is_symlink() {
                format!("link {}", std::fs::read_link(&p).unwrap().display())
            } else if meta.is_dir() {
                stack.push(p.clone());
                format!("dir {mode:o}")
            } else {
                let bytes = std::fs::read(&p).unwrap();
                // Content as a cheap fingerprint: length and a FNV-1a hash.
                let h = bytes.iter().fold(0xcbf29ce484222325u64, |h, b| (h ^ *b as u64).wrapping_mul(0x100000001b3));
                format!("file {mode:o} {} {h:016x}", bytes.len())
            };
            out.insert(rel, what);
        }
    }
    out
}

/// A root that already holds unrelated files, as a real system does.
fn populated_root() -> tempfile::TempDir {
    let root = tempfile::tempdir().unwrap();
    let p = root.path();
    std::fs::create_dir_all(p.join("etc/systemd/system")).unwrap();
    std::fs::write(p.join("etc/systemd/system/other.service"), "[Service]\nExecStart=/bin/true\n").unwrap();
    std::fs::create_dir_all(p.join("usr/local/bin")).unwrap();
    std::fs::write(p.join("usr/local/bin/other-tool"), "#!/bin/sh\n").unwrap();
    std::fs::write(p.join("etc/hostname"), "pi\n").unwrap();
    root
}

/// One test, so the (large, debug) binaries are copied once; each part runs on its own root.
#[test]
fn install_idempotence_dry_run_and_uninstall() {
    let bins = Bins::copy();
    installs_every_file_with_bindir_substituted(&bins);
    second_run_and_dry_runs_change_nothing(&bins);
    uninstall_leaves_the_root_as_it_was_but_keeps_edited_config(&bins);
    an_unedited_old_default_is_upgraded(&bins);
}

fn installs_every_file_with_bindir_substituted(bins: &Bins) {
    let root = tempfile::tempdir().unwrap();
    let mut args = bins.args();
    args.extend(["--prefix".into(), "/opt/safenav".into()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = install(root.path(), &args);
    assert!(out.contains("installed ("), "{out}");
    let r = root.path();

    for name in BINARIES {
        let installed = r.join("opt/safenav/bin").join(name);
        assert_eq!(
            std::fs::read(&installed).unwrap_or_else(|e| panic!("{}: {e}", installed.display())),
            bins.get(name),
            "{name} is not the binary from target/debug"
        );
        assert_eq!(std::fs::metadata(&installed).unwrap().permissions().mode() & 0o777, 0o755);
    }
    for s in SERVICES {
        let unit = std::fs::read_to_string(r.join(format!("etc/systemd/system/safenav-{s}.service"))).unwrap();
        assert!(!unit.contains("@BINDIR@"), "safenav-{s}.service still has @BINDIR@");
        let exec = unit.lines().find(|l| l.starts_with("ExecStart=")).unwrap();
        let path = exec["ExecStart=".len()..].split_whitespace().next().unwrap();
        assert_eq!(path, format!("/opt/safenav/bin/safenav-{s}"), "{exec}");
        // The program the unit starts is there, inside the root.
        assert!(r.join(path.trim_start_matches('/')).is_file(), "{path} missing in the root");
        assert!(unit.contains("Documentation=file:///opt/safenav/share/doc/safenav/ARCHITECTURE.md"), "{s}");
        assert!(r.join("opt/safenav/share/doc/safenav/ARCHITECTURE.md").is_file());
        assert_eq!(
            std::fs::read(r.join(format!("etc/safenav/{s}.toml"))).unwrap(),
            std::fs::read(repo().join(format!("config/{s}.toml"))).unwrap()
        );
    }
    for (installed, shipped) in [
        ("etc/systemd/system/safenav.target", "systemd/safenav.target"),
        ("usr/lib/sysusers.d/safenav.conf", "systemd/safenav.conf.sysusers"),
        ("usr/lib/tmpfiles.d/safenav.conf", "systemd/safenav.conf.tmpfiles"),
        ("etc/udev/rules.d/99-safenav.rules", "systemd/99-safenav.rules"),
    ] {
        // Without serial numbers the rules' placeholders go, the rest is as shipped.
        let shipped_text = std::fs::read_to_string(repo().join(shipped)).unwrap();
        assert_eq!(
            std::fs::read_to_string(r.join(installed)).unwrap_or_else(|e| panic!("{installed}: {e}")),
            shipped_text.replace("@RPLIDAR_SERIAL@", "").replace("@A121_SERIAL@", ""),
            "{installed}"
        );
    }
    // Enabled as `systemctl enable` would, without calling it.
    assert_eq!(
        std::fs::read_link(r.join("etc/systemd/system/multi-user.target.wants/safenav.target")).unwrap(),
        Path::new("/etc/systemd/system/safenav.target")
    );
    // A staging root gets no user database: sysusers makes the user at boot.
    assert!(!r.join("etc/passwd").exists());
}

fn second_run_and_dry_runs_change_nothing(bins: &Bins) {
    let fresh = tempfile::tempdir().unwrap();
    let args = bins.args();
    let mut dry: Vec<&str> = args.iter().map(String::as_str).collect();
    dry.push("--dry-run");
    let out = install(fresh.path(), &dry);
    assert!(out.contains("would: install") && out.contains("dry run:"), "{out}");
    assert!(snapshot(fresh.path()).is_empty(), "--dry-run wrote into an empty root: {:?}", snapshot(fresh.path()));

    let root = populated_root();
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    install(root.path(), &args);
    let after_first = snapshot(root.path());
    let out = install(root.path(), &args);
    assert!(out.contains("nothing to do"), "second run:\n{out}");
    assert!(!out.contains("+ "), "second run acted:\n{out}");
    assert_eq!(snapshot(root.path()), after_first, "second run changed the root");

    // A changed unit is reported by a dry run, and left alone.
    let unit = root.path().join("etc/systemd/system/safenav-ekf.service");
    std::fs::write(&unit, "changed by hand\n").unwrap();
    let before = snapshot(root.path());
    let out = install(root.path(), &dry);
    assert!(out.contains("would: install") && out.contains("safenav-ekf.service"), "{out}");
    assert_eq!(snapshot(root.path()), before, "--dry-run changed the root");
    let out = install(root.path(), &["--uninstall", "--dry-run"]);
    assert!(out.contains("would: rm"), "{out}");
    assert_eq!(snapshot(root.path()), before, "--uninstall --dry-run changed the root");
    // A real run puts our unit back.
    install(root.path(), &args);
    assert_eq!(snapshot(root.path()), after_first);
}

fn uninstall_leaves_the_root_as_it_was_but_keeps_edited_config(bins: &Bins) {
    let root = populated_root();
    let r = root.path();
    let before = snapshot(r);
    let args = bins.args();
    let args: Vec<&str> = args.iter().map(String::as_str).collect();

    install(r, &args);
    install(r, &["--uninstall"]);
    assert_eq!(snapshot(r), before, "install + uninstall did not restore the root");
    let out = install(r, &["--uninstall"]);
    assert!(out.contains("nothing to do"), "{out}");

    // The user edits one file: a reinstall keeps it, an uninstall keeps it (and only it),
    // --purge removes it.
    install(r, &args);
    let edited = r.join("etc/safenav/ekf.toml");
    let mine = format!("{}\n# tuned on the robot\n", std::fs::read_to_string(&edited).unwrap());
    std::fs::write(&edited, &mine).unwrap();
    let out = install(r, &args);
    assert!(out.contains("keep /etc/safenav/ekf.toml"), "{out}");
    assert_eq!(std::fs::read_to_string(&edited).unwrap(), mine);
    let out = install(r, &["--uninstall"]);
    assert!(out.contains("keep /etc/safenav/ekf.toml"), "{out}");
    let mut expected = before.clone();
    expected.insert("etc/safenav".into(), "dir 755".into());
    let left = snapshot(r);
    assert_eq!(left.get("etc/safenav/ekf.toml").map(|s| s.starts_with("file 644")), Some(true), "{left:?}");
    let mut left_without = left.clone();
    left_without.remove("etc/safenav/ekf.toml");
    assert_eq!(left_without, expected, "uninstall left more than the edited config");
    assert_eq!(std::fs::read_to_string(&edited).unwrap(), mine);

    install(r, &args);
    install(r, &["--uninstall", "--purge"]);
    assert!(!edited.exists(), "--purge kept the edited config");
}

fn an_unedited_old_default_is_upgraded(bins: &Bins) {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    let args = bins.args();
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    install(r, &args);
    // As if an older release had shipped another default and the user never touched it.
    let old = "# an older default\n";
    std::fs::write(r.join("etc/safenav/nmpc.toml"), old).unwrap();
    std::fs::write(r.join("usr/local/share/safenav/config/nmpc.toml"), old).unwrap();
    let out = install(r, &args);
    assert!(!out.contains("keep /etc/safenav/nmpc.toml"), "{out}");
    assert_eq!(
        std::fs::read(r.join("etc/safenav/nmpc.toml")).unwrap(),
        std::fs::read(repo().join("config/nmpc.toml")).unwrap()
    );
}

#[test]
fn help_and_bad_options() {
    let script = repo().join("systemd/install.sh");
    let out = Command::new(&script).arg("--help").output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    for opt in ["--prefix", "--bindir", "--from", "--root", "--dry-run", "--uninstall", "--purge"] {
        assert!(text.contains(opt), "--help does not mention {opt}:\n{text}");
    }
    let out = Command::new(&script).arg("--bogus").output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let empty = tempfile::tempdir().unwrap();
    let out =
        Command::new(&script).args(["--root"]).arg(empty.path()).args(["--from"]).arg(empty.path()).output().unwrap();
    assert_eq!(out.status.code(), Some(1), "missing binaries must fail");
    assert!(String::from_utf8_lossy(&out.stderr).contains("is missing"));
    assert!(snapshot(empty.path()).is_empty());
}

/// A path the units cannot hold literally (sed's `&` and `|`, a space, a unit's `%`
/// specifier) is refused before anything is touched.
#[test]
fn a_path_the_units_cannot_hold_is_refused_before_anything_is_touched() {
    let script = repo().join("systemd/install.sh");
    for (opt, path) in
        [("--bindir", "/opt/a&b"), ("--bindir", "/opt/a|b"), ("--prefix", "/opt/my safenav"), ("--bindir", "/opt/%h")]
    {
        let root = populated_root();
        let before = snapshot(root.path());
        let out = Command::new(&script)
            .args(["--root"])
            .arg(root.path())
            .args([opt, path, "--from"])
            .arg(debug_dir())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{opt} {path:?}: {stderr}");
        assert!(stderr.contains(opt) && stderr.contains(path), "{opt} {path:?} not named: {stderr}");
        assert_eq!(snapshot(root.path()), before, "{opt} {path:?} touched the root");
    }
}

/// An install that fails half-way (here: the udev rules' folder is a file) has already
/// written its manifest, naming what it copied: `--uninstall` removes exactly that.
#[test]
fn an_install_that_fails_half_way_can_be_uninstalled() {
    let bins = Bins::copy();
    let root = populated_root();
    let before = snapshot(root.path());
    std::fs::create_dir_all(root.path().join("etc/udev")).unwrap();
    std::fs::write(root.path().join("etc/udev/rules.d"), "in the way\n").unwrap();
    let out = Command::new(repo().join("systemd/install.sh"))
        .arg("--root")
        .arg(root.path())
        .args(bins.args())
        .output()
        .unwrap();
    assert!(!out.status.success(), "the install should fail: {}", String::from_utf8_lossy(&out.stdout));
    let manifest = std::fs::read_to_string(root.path().join("usr/local/share/safenav/manifest")).unwrap();
    for b in BINARIES {
        assert!(root.path().join("usr/local/bin").join(b).exists(), "{b} not copied before the failure");
        assert!(manifest.lines().any(|l| l == format!("f /usr/local/bin/{b}")), "{b} not in the manifest:\n{manifest}");
    }
    std::fs::remove_file(root.path().join("etc/udev/rules.d")).unwrap();
    std::fs::remove_dir(root.path().join("etc/udev")).unwrap();
    install(root.path(), &["--uninstall"]);
    assert_eq!(snapshot(root.path()), before, "the uninstall left something of the failed install");
}

/// The udev rules are keyed to the adapters' serial numbers when given; one that cannot go
/// between quotes is refused before anything is touched; without, install.sh warns.
#[test]
fn udev_rules_carry_the_serial_numbers_given() {
    let bins = Bins::copy();
    let root = populated_root();
    let mut args = bins.args();
    args.extend(["--rplidar-serial", "0001A7C3", "--a121-serial", "XE125-0042"].map(String::from));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = install(root.path(), &args);
    assert!(!out.contains("matches any adapter"), "{out}");
    let rules = std::fs::read_to_string(root.path().join("etc/udev/rules.d/99-safenav.rules")).unwrap();
    assert!(
        rules.contains(r#"ATTRS{idProduct}=="ea60", ATTRS{serial}=="0001A7C3", SYMLINK+="safenav-rplidar""#),
        "{rules}"
    );
    assert!(
        rules.contains(r#"ATTRS{idProduct}=="ea70", ATTRS{serial}=="XE125-0042", ENV{ID_USB_INTERFACE_NUM}"#),
        "{rules}"
    );
    assert!(!rules.contains('@'), "{rules}");
    let bare = populated_root();
    let out = install(bare.path(), &bins.args().iter().map(String::as_str).collect::<Vec<_>>());
    assert!(out.contains("the rplidar's udev rule matches any adapter of its make"), "{out}");
    let untouched = populated_root();
    let before = snapshot(untouched.path());
    let bad = Command::new(repo().join("systemd/install.sh"))
        .arg("--root")
        .arg(untouched.path())
        .args(["--rplidar-serial", "x\" ,\"y"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2), "{}", String::from_utf8_lossy(&bad.stderr));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--rplidar-serial"));
    assert_eq!(snapshot(untouched.path()), before);
}
