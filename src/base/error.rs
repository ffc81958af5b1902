//! The crate's typed error (Standards: bad input gets a clear, typed error
//! naming the file, key or value; never a panic, never a silent NaN).

use std::path::PathBuf;

/// Every fallible operation of the crate returns this error.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A value is outside its domain (`f <= 0`, zero-area box, ...).
    #[error("invalid {what}: {detail}")]
    Invalid {
        /// What was checked (a flag, key, parameter).
        what: String,
        /// Why the value is refused.
        detail: String,
    },
    /// A NaN or infinity where a finite number is required.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Where the value was found.
        what: String,
    },
    /// A tensor or array has the wrong shape or length.
    #[error("shape mismatch for {name}: expected {expected}, got {got}")]
    Shape {
        /// The tensor or array.
        name: String,
        /// The shape required.
        expected: String,
        /// The shape found.
        got: String,
    },
    /// A required key, tensor or entry is absent.
    #[error("missing {what}")]
    Missing {
        /// What is absent, with where it was looked for.
        what: String,
    },
    /// Input over a documented resource limit (rejected before allocation).
    #[error("{what} exceeds the limit: {got} > {limit}")]
    Limit {
        /// The bounded quantity.
        what: String,
        /// The limit in force.
        limit: u64,
        /// The value found (or declared).
        got: u64,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A mesh's MTL file or texture is missing or unusable while materials
    /// are strict (`LoadOptions::strict_materials`, `--strict-materials`);
    /// by default such a mesh loads with the default colour and a warning.
    #[error("{mesh}: {detail} (strict materials; without --strict-materials the mesh renders with the default colour)")]
    Material {
        /// The OBJ file (or input) name.
        mesh: String,
        /// The missing or unusable MTL file or texture.
        file: PathBuf,
        /// What is wrong with it (naming `file`).
        detail: String,
    },
    /// A file's content is malformed.
    #[error("{path}: {detail}")]
    Format {
        /// The file (or input) name.
        path: String,
        /// What is malformed.
        detail: String,
    },
}

/// Shorthand result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// `Error::Invalid` from anything printable.
    pub fn invalid(what: impl Into<String>, detail: impl Into<String>) -> Self {
        Error::Invalid {
            what: what.into(),
            detail: detail.into(),
        }
    }
    /// `Error::NonFinite` naming the offending input.
    pub fn non_finite(what: impl Into<String>) -> Self {
        Error::NonFinite { what: what.into() }
    }
    /// `Error::Format` for a file (or other named source).
    pub fn format(path: impl Into<String>, detail: impl Into<String>) -> Self {
        Error::Format {
            path: path.into(),
            detail: detail.into(),
        }
    }
    /// `Error::Io` for a path.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
    /// `Error::Shape`.
    pub fn shape(
        name: impl Into<String>,
        expected: impl Into<String>,
        got: impl Into<String>,
    ) -> Self {
        Error::Shape {
            name: name.into(),
            expected: expected.into(),
            got: got.into(),
        }
    }
}

/// Check that every value is finite; `what` names the input in the error.
pub fn ensure_finite<T: crate::Real>(what: &str, values: &[T]) -> Result<()> {
    // Blocks without an early exit inside, so that the test vectorises.
    let finite = values
        .chunks(1024)
        .all(|b| b.iter().fold(true, |ok, v| ok & v.is_finite()));
    if finite {
        Ok(())
    } else {
        Err(Error::non_finite(what))
    }
}

impl From<std::convert::Infallible> for Error {
    fn from(e: std::convert::Infallible) -> Self {
        match e {}
    }
}
