//! TOML configuration into typed structs.
//!
//! Every service has one config struct with `#[serde(default, deny_unknown_fields)]`, so a
//! missing file section means defaults and a typo is an error, never silently ignored.
//! Errors name the file, the line and column, and the dotted key.

use serde::de::DeserializeOwned;
use std::fmt;
use std::path::{Path, PathBuf};

/// A value that parsed but makes no sense (negative distance, zero limit, …).
#[derive(Debug, Clone, PartialEq)]
pub struct Invalid {
    /// Dotted key, e.g. `limits.v_max_mps`.
    pub key: String,
    pub reason: String,
}

impl Invalid {
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self { key: key.into(), reason: reason.into() }
    }
}

/// Why a configuration could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read the config file: {source}")]
    Read { file: PathBuf, source: std::io::Error },
    #[error("{file}:{line}:{column}: key `{key}`: {message}")]
    Parse { file: PathBuf, line: usize, column: usize, key: String, message: String },
    #[error("{file}: key `{key}`: {reason}")]
    Invalid { file: PathBuf, key: String, reason: String },
}

/// A configuration: defaults for everything, plus the checks serde cannot express.
pub trait Config: DeserializeOwned + Default {
    fn validate(&self) -> Result<(), Invalid>;
}

/// Loads `path`, or the defaults when `path` is `None`; validated either way.
pub fn load<T: Config>(path: Option<&Path>) -> Result<T, ConfigError> {
    let Some(path) = path else {
        let value = T::default();
        return check(value, Path::new("<defaults>"));
    };
    let text =
        read_capped(path, MAX_CONFIG_BYTES).map_err(|source| ConfigError::Read { file: path.to_owned(), source })?;
    parse(&text, path)
}

/// The largest config or scenario file read (1 MiB; the shipped ones are under 10 KiB).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// Reads a text file of at most `max_bytes`: [`read_capped_bytes`], as UTF-8.
pub fn read_capped(path: &Path, max_bytes: u64) -> std::io::Result<String> {
    String::from_utf8(read_capped_bytes(path, max_bytes)?)
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidData, "stream did not contain valid UTF-8"))
}

/// Reads a file of at most `max_bytes`. Anything but a regular file (a FIFO, which would
/// block until a writer came; `/dev/zero`, which never ends; a directory) is refused before
/// it is opened, and a longer file is refused instead of read into memory.
pub fn read_capped_bytes(path: &Path, max_bytes: u64) -> std::io::Result<Vec<u8>> {
    use std::io::{Error, ErrorKind, Read};
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        let kind = if meta.is_dir() { "a directory" } else { "not a regular file (a FIFO, socket or device)" };
        return Err(Error::new(ErrorKind::InvalidInput, format!("{kind}: refused")));
    }
    let too_long = || Error::new(ErrorKind::InvalidData, format!("longer than the {max_bytes}-byte limit: refused"));
    if meta.len() > max_bytes {
        return Err(too_long());
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    std::fs::File::open(path)?.take(max_bytes + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_long());
    }
    Ok(bytes)
}

/// Parses `text` (whose origin, for messages, is `file`) and validates it.
pub fn parse<T: Config>(text: &str, file: &Path) -> Result<T, ConfigError> {
    let de = toml::Deserializer::new(text);
    let value: T = serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let key = match path {
            // The TOML reader itself failed (an integer beyond i64, a bad token) before
            // serde reached a key: the key written at the error's place, if one is.
            k if k == "." => {
                inner.span().and_then(|s| key_at(text, s.start)).unwrap_or_else(|| "<top level>".to_owned())
            }
            // TOML allows an empty quoted key (`'' = 1`): name it as it is written, not as ``.
            k if k.is_empty() => "\"\"".to_owned(),
            k => k,
        };
        let (line, column) = inner.span().map(|s| line_column(text, s.start)).unwrap_or((1, 1));
        ConfigError::Parse { file: file.to_owned(), line, column, key, message: inner.message().trim().to_owned() }
    })?;
    check(value, file)
}

fn check<T: Config>(value: T, file: &Path) -> Result<T, ConfigError> {
    value.validate().map_err(|Invalid { key, reason }| ConfigError::Invalid { file: file.to_owned(), key, reason })?;
    Ok(value)
}

/// The dotted key whose `key = value` line holds byte `offset` of `text`, under the table
/// header before it (`[a.b]`; `[[list]]` as `list[i]`, counting its headers): how a reader
/// error is named when serde never reached the key.
fn key_at(text: &str, offset: usize) -> Option<String> {
    let mut section = String::new();
    let mut arrays: std::collections::HashMap<String, usize> = Default::default();
    let mut start = 0;
    for line in text.split_inclusive('\n') {
        let end = start + line.len();
        let t = line.trim();
        if let Some(name) = t.strip_prefix("[[").and_then(|r| r.split("]]").next()) {
            let name = name.trim().to_owned();
            let i = arrays.entry(name.clone()).and_modify(|i| *i += 1).or_insert(0);
            section = format!("{name}[{i}]");
        } else if let Some(name) = t.strip_prefix('[').and_then(|r| r.split(']').next()) {
            section = name.trim().to_owned();
        } else if (start..end).contains(&offset) || (offset == end && end == text.len()) {
            let (k, _) = t.split_once('=')?;
            let k = k.trim();
            if k.is_empty() || k.starts_with('#') {
                return None;
            }
            return Some(if section.is_empty() { k.to_owned() } else { format!("{section}.{k}") });
        }
        start = end;
    }
    None
}

fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.rfind('\n').map_or(before.len(), |nl| before.len() - nl - 1) + 1;
    (line, column)
}

/// A number as a message shows it: 1e300 in exponent form, not its 301 digits.
pub fn show(v: f64) -> String {
    if v != 0.0 && v.is_finite() && !(1e-4..1e6).contains(&v.abs()) { format!("{v:e}") } else { format!("{v}") }
}

/// Helpers for `Config::validate` implementations.
pub fn positive(key: &str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(Invalid::new(key, format!("must be > 0, got {}", show(v)))) }
}

pub fn non_negative(key: &str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() && v >= 0.0 { Ok(()) } else { Err(Invalid::new(key, format!("must be ≥ 0, got {}", show(v)))) }
}

/// No config may allow a faster motion than this (m/s): the platform's envelope (a 0.05 m
/// wheel at about 200 rpm). A limit above it is a typo, not a tuning.
pub const SPEED_CEILING_MPS: f64 = 1.0;
/// Likewise for the yaw rate (rad/s): one turn a second.
pub const YAW_RATE_CEILING_RADPS: f64 = std::f64::consts::TAU;

/// A config's motion limits `{section}v_max_mps` and `{section}omega_max_radps`: each
/// finite, > 0 and within the platform's envelope ([`SPEED_CEILING_MPS`],
/// [`YAW_RATE_CEILING_RADPS`]).
pub fn motion_limits(section: &str, v_max_mps: f64, omega_max_radps: f64) -> Result<(), Invalid> {
    for (key, v, ceiling) in
        [("v_max_mps", v_max_mps, SPEED_CEILING_MPS), ("omega_max_radps", omega_max_radps, YAW_RATE_CEILING_RADPS)]
    {
        if !(v.is_finite() && v > 0.0 && v <= ceiling) {
            return Err(Invalid::new(
                format!("{section}{key}"),
                format!("must be in (0, {ceiling}] (the platform's envelope), got {}", show(v)),
            ));
        }
    }
    Ok(())
}

pub fn in_range(key: &str, v: f64, min: f64, max: f64) -> Result<(), Invalid> {
    if v.is_finite() && (min..=max).contains(&v) {
        Ok(())
    } else {
        Err(Invalid::new(key, format!("must be in [{min}, {max}], got {}", show(v))))
    }
}

/// A count or a duration in whole units (ms, points, retries) in `min..=max`.
pub fn count_in(key: &str, v: u64, min: u64, max: u64) -> Result<(), Invalid> {
    if (min..=max).contains(&v) { Ok(()) } else { Err(Invalid::new(key, format!("must be in {min}..={max}, got {v}"))) }
}

/// A length, time or noise figure that must be > 0 and at most `max`: finite, so that no
/// 1e300 reaches a `Duration`, a square or an allocation.
pub fn positive_at_most(key: &str, v: f64, max: f64) -> Result<(), Invalid> {
    if v.is_finite() && v > 0.0 && v <= max {
        Ok(())
    } else {
        Err(Invalid::new(key, format!("must be in (0, {}], got {}", show(max), show(v))))
    }
}

impl fmt::Display for Invalid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "key `{}`: {}", self.key, self.reason)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(default, deny_unknown_fields)]
    struct Limits {
        v_max_mps: f64,
        deadline_ms: u64,
    }
    impl Default for Limits {
        fn default() -> Self {
            Self { v_max_mps: 0.15, deadline_ms: 100 }
        }
    }

    #[derive(Debug, Default, Deserialize, PartialEq)]
    #[serde(default, deny_unknown_fields)]
    struct Cfg {
        limits: Limits,
        name: String,
    }
    impl Config for Cfg {
        fn validate(&self) -> Result<(), Invalid> {
            positive("limits.v_max_mps", self.limits.v_max_mps)
        }
    }

    fn p(text: &str) -> Result<Cfg, ConfigError> {
        parse(text, Path::new("svc.toml"))
    }

    #[test]
    fn defaults_fill_what_is_missing() {
        let c = p("[limits]\ndeadline_ms = 50\n").unwrap();
        assert_eq!(c.limits, Limits { v_max_mps: 0.15, deadline_ms: 50 });
        assert_eq!(load::<Cfg>(None).unwrap(), Cfg::default());
    }

    /// A number the TOML reader cannot hold fails before serde reaches its key; it is named
    /// from the text (issue 19: "key `<top level>`").
    #[test]
    fn an_integer_beyond_i64_names_its_key() {
        let e = p("[limits]\ndeadline_ms = 18446744073709551616\n").unwrap_err().to_string();
        assert!(e.starts_with("svc.toml:2:") && e.contains("key `limits.deadline_ms`"), "{e}");
        assert_eq!(key_at("a = 1\n[[o]]\nr = 1\n[[o]]\nr = 99\n", 28).as_deref(), Some("o[1].r"));
        assert_eq!(key_at("# only a comment\n", 3), None);
    }

    #[test]
    fn wrong_type_names_file_line_and_key() {
        let e = p("name = \"x\"\n[limits]\ndeadline_ms = \"soon\"\n").unwrap_err().to_string();
        assert!(e.starts_with("svc.toml:3:"), "{e}");
        assert!(e.contains("limits.deadline_ms"), "{e}");
    }

    #[test]
    fn unknown_key_is_an_error() {
        let e = p("[limits]\nv_maxx = 1.0\n").unwrap_err().to_string();
        assert!(e.contains("svc.toml:2:"), "{e}");
        assert!(e.contains("v_maxx"), "{e}");
    }

    #[test]
    fn impossible_value_names_key() {
        let e = p("[limits]\nv_max_mps = 0.0\n").unwrap_err().to_string();
        assert_eq!(e, "svc.toml: key `limits.v_max_mps`: must be > 0, got 0");
    }

    #[test]
    fn missing_file_names_file() {
        // A FIFO (would block until a writer), a device that never ends, a directory and
        // an over-long file are refused at once, named.
        let dir = std::env::temp_dir().join(format!("safenav-cfg-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let fifo = dir.join("fifo.toml");
        let _ = std::fs::remove_file(&fifo);
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: mkfifo(3) on a path of our own temp dir.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let big = dir.join("big.toml");
        std::fs::write(&big, "# x\n".repeat((MAX_CONFIG_BYTES / 4 + 1) as usize)).unwrap();
        for (p, says) in [
            (fifo.as_path(), "not a regular file"),
            (Path::new("/dev/zero"), "not a regular file"),
            (dir.as_path(), "a directory"),
            (big.as_path(), "limit"),
        ] {
            let e = load::<Cfg>(Some(p)).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains(p.to_str().unwrap()), "{e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
        let e = load::<Cfg>(Some(Path::new("/nonexistent/safenav.toml"))).unwrap_err();
        assert!(e.to_string().starts_with("/nonexistent/safenav.toml: cannot read"), "{e}");
    }

    #[test]
    fn an_empty_key_is_named_visibly() {
        // Found by the config fuzzing: the message said "key ``".
        let e = p("''.x = \"\"\n").unwrap_err().to_string();
        assert!(e.starts_with("svc.toml:1:1: key `\"\"`: unknown field ``"), "{e}");
    }

    #[test]
    fn malformed_toml_names_line() {
        let e = p("name = \"x\"\n[limits\n").unwrap_err().to_string();
        assert!(e.starts_with("svc.toml:2:"), "{e}");
    }
}
