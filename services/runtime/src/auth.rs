//! Keys and tags of the control topics: the NMPC signs its commands with the command key,
//! the watchdog its verdicts with the safety key; the base verifies both and the watchdog
//! the commands. What a tag covers is `ipc_types::auth`.
//!
//! A key is 16 random bytes in a file of its own, written as 32 hex digits, readable by its
//! owner only: `command.key` and `safety.key` in the directory given by `--keys` (or
//! `SAFENAV_KEYS`), or else systemd's `$CREDENTIALS_DIRECTORY` (the units' `LoadCredential=`).
//! `safenav run`, `safenav faults` and the tests' stacks make fresh keys for each stack;
//! `systemd/install.sh` makes them once in /etc/safenav/keys. A process without the key
//! cannot make a tag that verifies; a verifier ignores such messages and counts them
//! (health `foreign_in`), whatever they say.

use ipc_types::auth::{Signed, truncate};
use siphasher::sip::SipHasher24;
use std::hash::Hasher;
use std::path::{Path, PathBuf};

/// A 128-bit SipHash key.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Key([u8; 16]);

impl std::fmt::Debug for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Key(..)")
    }
}

/// The control topics' keys, as far as a process holds them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Keys {
    pub command: Option<Key>,
    pub safety: Option<Key>,
}

/// File names of the keys in a key directory.
pub const COMMAND_KEY: &str = "command.key";
pub const SAFETY_KEY: &str = "safety.key";

#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("{path}: {cause}")]
    Read { path: PathBuf, cause: std::io::Error },
    #[error("{path}: a key is 32 hex digits (16 random bytes); this is not one")]
    Format { path: PathBuf },
    #[error("{path}: mode {mode:o} lets others read the key; it must be readable by its owner only (chmod 600)")]
    Exposed { path: PathBuf, mode: u32 },
}

impl Key {
    /// 16 bytes from the kernel's random source.
    pub fn random() -> std::io::Result<Self> {
        let mut k = [0u8; 16];
        std::io::Read::read_exact(&mut std::fs::File::open("/dev/urandom")?, &mut k)?;
        Ok(Self(k))
    }

    pub fn from_bytes(k: [u8; 16]) -> Self {
        Self(k)
    }

    /// The key's file text: 32 lower-case hex digits and a newline.
    pub fn to_hex(&self) -> String {
        let mut s: String = self.0.iter().map(|b| format!("{b:02x}")).collect();
        s.push('\n');
        s
    }

    pub fn parse(text: &str) -> Option<Self> {
        let t = text.trim();
        if t.len() != 32 || !t.bytes().all(|b| b.is_ascii_hexdigit()) {
            return None;
        }
        let mut k = [0u8; 16];
        for (i, b) in k.iter_mut().enumerate() {
            *b = u8::from_str_radix(&t[2 * i..2 * i + 2], 16).ok()?;
        }
        Some(Self(k))
    }

    /// Reads a key file, refusing one that group or others may read.
    pub fn load(path: &Path) -> Result<Self, KeyError> {
        use std::os::unix::fs::PermissionsExt;
        let read = |cause| KeyError::Read { path: path.to_owned(), cause };
        let meta = std::fs::metadata(path).map_err(read)?;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(KeyError::Exposed { path: path.to_owned(), mode });
        }
        let text = crate::config::read_capped(path, 256).map_err(read)?;
        Self::parse(&text).ok_or_else(|| KeyError::Format { path: path.to_owned() })
    }

    /// Writes the key to `path`, owner-only (0600), replacing what is there.
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let _ = std::fs::remove_file(path);
        let mut f = std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(path)?;
        f.write_all(self.to_hex().as_bytes())
    }

    /// The tag `msg` must carry under this key.
    pub fn tag<M: Signed>(&self, msg: &M) -> u64 {
        let mut h = SipHasher24::new_with_key(&self.0);
        h.write(M::DOMAIN);
        msg.feed(&mut h);
        truncate::<M>(h.finish())
    }

    pub fn sign<M: Signed>(&self, msg: &mut M) {
        let t = self.tag(msg);
        msg.set_tag(t);
    }

    /// Whether `msg` carries the tag of this key (constant time in the tag).
    pub fn verifies<M: Signed>(&self, msg: &M) -> bool {
        (self.tag(msg) ^ msg.tag()) == 0
    }
}

impl Keys {
    /// The keys in `dir` (a missing file: that key absent; an unreadable, malformed or
    /// exposed one: an error).
    pub fn load_dir(dir: &Path) -> Result<Self, KeyError> {
        let one = |name: &str| {
            let path = dir.join(name);
            match std::fs::symlink_metadata(&path) {
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
                _ => Key::load(&path).map(Some),
            }
        };
        Ok(Self { command: one(COMMAND_KEY)?, safety: one(SAFETY_KEY)? })
    }

    /// Fresh random keys, saved owner-only into `dir` (made if missing).
    pub fn generate(dir: &Path) -> std::io::Result<Self> {
        use std::os::unix::fs::DirBuilderExt;
        std::fs::DirBuilder::new().recursive(true).mode(0o700).create(dir)?;
        let keys = Self { command: Some(Key::random()?), safety: Some(Key::random()?) };
        for (name, key) in [(COMMAND_KEY, keys.command), (SAFETY_KEY, keys.safety)] {
            if let Some(k) = key {
                k.save(&dir.join(name))?;
            }
        }
        Ok(keys)
    }

    /// Where a service finds its keys: `--keys`, else systemd's credentials directory.
    pub fn dir(given: Option<&Path>) -> Option<PathBuf> {
        given.map(Path::to_path_buf).or_else(|| std::env::var_os("CREDENTIALS_DIRECTORY").map(PathBuf::from))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::{ControlCommand, SafetyState};

    fn key(b: u8) -> Key {
        Key::from_bytes([b; 16])
    }

    #[test]
    fn a_tag_verifies_under_its_key_only_and_covers_every_field() {
        let mut c = ControlCommand { v_mps: 0.1, valid_until_ns: 5, ..Default::default() };
        c.header.stamp_ns = 3;
        key(1).sign(&mut c);
        assert!(key(1).verifies(&c));
        assert!(!key(2).verifies(&c), "another key");
        let mut changed = [c; 6];
        changed[0].v_mps = 0.11;
        changed[1].header.stamp_ns = 4;
        changed[2].valid_until_ns = 6;
        changed[3].predicted[40].y = 1e-9;
        changed[4].header.seq = 1;
        changed[5].status = 2;
        for (i, m) in changed.iter().enumerate() {
            assert!(!key(1).verifies(m), "field {i} is not covered");
        }
        let mut v = SafetyState { mode: 1, ..Default::default() };
        key(1).sign(&mut v);
        assert!(key(1).verifies(&v) && v.tag() >> 32 == 0, "a verdict's tag is 32 bits");
        v.mode = 2;
        assert!(!key(1).verifies(&v));
        // A tag is bound to its topic: the same fields under another domain differ.
        assert_ne!(key(1).tag(&ControlCommand::default()) as u32, key(1).tag(&SafetyState::default()) as u32);
    }

    #[test]
    fn key_files_are_hex_owner_only_and_errors_name_the_file() {
        let dir = std::env::temp_dir().join(format!("safenav-keys-test-{}", std::process::id()));
        let keys = Keys::generate(&dir).unwrap();
        assert_eq!(Keys::load_dir(&dir).unwrap(), keys);
        let path = dir.join(COMMAND_KEY);
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o640)).unwrap();
        let e = Keys::load_dir(&dir).unwrap_err().to_string();
        assert!(e.contains("command.key") && e.contains("640"), "{e}");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        std::fs::write(&path, "not a key\n").unwrap();
        let e = Keys::load_dir(&dir).unwrap_err().to_string();
        assert!(e.contains("command.key") && e.contains("32 hex digits"), "{e}");
        std::fs::remove_file(&path).unwrap();
        assert_eq!(Keys::load_dir(&dir).unwrap().command, None, "absent: no key");
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(Key::parse(&key(0xab).to_hex()), Some(key(0xab)));
    }
}
