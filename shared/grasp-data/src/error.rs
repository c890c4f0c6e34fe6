use std::path::{Path, PathBuf};

/// An error that names the file (and line, where there is one) it came from.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{}:{line}: {msg}", path.display())]
    Parse { path: PathBuf, line: usize, msg: String },
    #[error("{}: {msg}", path.display())]
    File { path: PathBuf, msg: String },
}

impl DataError {
    pub fn file(path: &Path, msg: impl Into<String>) -> Self {
        DataError::File { path: path.to_path_buf(), msg: msg.into() }
    }

    pub fn io(path: &Path, e: std::io::Error) -> Self {
        DataError::File { path: path.to_path_buf(), msg: e.to_string() }
    }
}
