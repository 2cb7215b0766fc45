//! One error type for the crate. Parsers carry the file and the line (or byte offset for binary
//! formats) so a user can find what is wrong without a debugger.

use std::path::PathBuf;

/// Where in an input file a problem was found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Location {
    Line(usize),
    Byte(usize),
    /// The problem concerns the file as a whole (e.g. it ended early).
    File,
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Location::Line(l) => write!(f, "line {l}"),
            Location::Byte(b) => write!(f, "byte {b}"),
            Location::File => write!(f, "end of file"),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {at}: {msg}", file.display())]
    Parse {
        file: PathBuf,
        at: Location,
        msg: String,
    },

    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },

    #[error("invalid mesh{}: {msg}", origin.as_ref().map(|p| format!(" {}", p.display())).unwrap_or_default())]
    InvalidMesh {
        origin: Option<PathBuf>,
        msg: String,
    },

    #[error("invalid parameter `{name}`: {msg}")]
    InvalidParameter { name: String, msg: String },

    #[error("scene {}: {msg}", file.display())]
    Scene { file: PathBuf, msg: String },

    #[error("solver failed: {0}")]
    Solver(String),

    #[error("unsupported: {0}")]
    Unsupported(String),

    #[error(transparent)]
    Neural(#[from] romflex_training::Error),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
    pub fn param(name: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::InvalidParameter {
            name: name.into(),
            msg: msg.into(),
        }
    }
    pub fn mesh(msg: impl Into<String>) -> Self {
        Error::InvalidMesh {
            origin: None,
            msg: msg.into(),
        }
    }
    /// Attaches the file a mesh came from to a validation error.
    pub fn with_origin(self, path: &std::path::Path) -> Self {
        match self {
            Error::InvalidMesh { origin: None, msg } => Error::InvalidMesh {
                origin: Some(path.to_path_buf()),
                msg,
            },
            e => e,
        }
    }
}

/// Checks that a user-given number is finite, naming the parameter otherwise.
pub fn require_finite(name: &str, v: f64) -> Result<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(Error::param(name, format!("must be finite, got {v}")))
    }
}

/// Checks that a user-given number is finite and strictly positive.
pub fn require_positive(name: &str, v: f64) -> Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(Error::param(
            name,
            format!("must be a finite number > 0, got {v}"),
        ))
    }
}
