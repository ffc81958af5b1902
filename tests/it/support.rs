//! Helpers shared by every test module.
#![allow(dead_code)]

use std::path::PathBuf;

/// The `focalpose` binary built for these tests.
pub const EXE: &str = env!("CARGO_BIN_EXE_focalpose");

/// The repository root (where `golden/` lives).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A scratch folder for one test: a fresh, empty folder under the system
/// temp directory, removed with its files when the value is dropped, so a
/// run of the suite leaves nothing behind. A test that is failing (the
/// value dropped while its thread panics) keeps the folder and prints its
/// path, so its files can be read. Derefs to the folder's path.
pub struct Scratch(Option<tempfile::TempDir>);

impl Scratch {
    /// A folder named `focalpose-NAME-XXXXXX`.
    pub fn new(name: &str) -> Scratch {
        let d = tempfile::Builder::new()
            .prefix(&format!("focalpose-{name}-"))
            .tempdir()
            .expect("create a scratch folder in the temp directory");
        Scratch(Some(d))
    }

    /// The folder.
    pub fn path(&self) -> &std::path::Path {
        self.0.as_ref().expect("scratch folder").path()
    }
}

impl std::ops::Deref for Scratch {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        self.path()
    }
}

impl AsRef<std::path::Path> for Scratch {
    fn as_ref(&self) -> &std::path::Path {
        self.path()
    }
}

impl AsRef<std::ffi::OsStr> for Scratch {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.path().as_os_str()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if std::thread::panicking() {
            if let Some(d) = self.0.take() {
                eprintln!("scratch folder kept: {}", d.keep().display());
            }
        }
    }
}

/// A file path in its own [`Scratch`] folder, removed with it. Derefs to
/// the file's path.
pub struct ScratchFile {
    path: PathBuf,
    _dir: Scratch,
}

impl Scratch {
    /// The path of `file` in this folder, which lives as long as the result.
    pub fn file(self, file: &str) -> ScratchFile {
        ScratchFile {
            path: self.join(file),
            _dir: self,
        }
    }
}

impl std::ops::Deref for ScratchFile {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.path
    }
}

impl AsRef<std::path::Path> for ScratchFile {
    fn as_ref(&self) -> &std::path::Path {
        &self.path
    }
}

impl AsRef<std::ffi::OsStr> for ScratchFile {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.path.as_os_str()
    }
}
