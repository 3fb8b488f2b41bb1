//! Writing into a run's output folder, with errors that name the path: a folder that cannot
//! be made or a file that cannot be written exits 73 (sysexits' CANTCREAT), not as if IPC
//! had failed.

use std::path::{Path, PathBuf};

/// A file or folder of the output that could not be made.
#[derive(Debug)]
pub struct OutputError {
    pub path: PathBuf,
    pub cause: std::io::Error,
}

impl std::fmt::Display for OutputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "cannot write the output {}: {}", self.path.display(), self.cause)
    }
}

impl std::error::Error for OutputError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(&self.cause)
    }
}

fn named(path: &Path) -> impl FnOnce(std::io::Error) -> OutputError + '_ {
    move |cause| OutputError { path: path.to_path_buf(), cause }
}

/// The output folder a command was given, or `runs/NAME-UNIXTIME` (seconds).
pub fn folder(given: Option<&Path>, name: &str) -> PathBuf {
    given.map(Path::to_path_buf).unwrap_or_else(|| {
        let stamp = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        PathBuf::from(format!("runs/{name}-{stamp}"))
    })
}

/// `create_dir_all`, naming the folder on failure.
pub fn create_dir(path: &Path) -> Result<(), OutputError> {
    std::fs::create_dir_all(path).map_err(named(path))
}

/// `fs::write`, naming the file on failure.
pub fn write(path: &Path, contents: impl AsRef<[u8]>) -> Result<(), OutputError> {
    std::fs::write(path, contents).map_err(named(path))
}

/// `fs::copy` of `from` to `to`, naming `to` on failure.
pub fn copy(from: &Path, to: &Path) -> Result<(), OutputError> {
    std::fs::copy(from, to).map(|_| ()).map_err(named(to))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failures_name_the_path() {
        let dir = std::env::temp_dir().join(format!("safenav-output-test-{}", std::process::id()));
        create_dir(&dir).unwrap();
        let file = dir.join("f");
        write(&file, "x").unwrap();
        let e = create_dir(&file.join("sub")).unwrap_err();
        assert!(e.to_string().starts_with(&format!("cannot write the output {}/sub: ", file.display())), "{e}");
        let e = write(&dir.join("no/such/file"), "x").unwrap_err();
        assert!(e.to_string().contains("no/such/file"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
