//! Where a part write may fail, named so that tests can make any one of them fail. A store
//! carries a [`Faults`]; outside tests it is [`NoFaults`], which lets every operation through.
//! The store's guarantees on a full disk or an I/O error are tested by failing the Nth
//! operation of a run, for every N (`tests/store_faults.rs`).

use std::io::Write;
use std::path::{Path, PathBuf};

/// One file operation of a crash-safe write, in the order a part write makes them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FileOp {
    /// Creating the temporary file.
    Create,
    /// One `write` call into it (a part takes several).
    Write,
    /// fsync of the temporary file.
    SyncFile,
    /// Renaming it into place.
    Rename,
    /// fsync of the directory.
    SyncDir,
}

/// Decides, before each file operation, whether it fails (with the error it fails with).
pub trait Faults: Send {
    fn check(&mut self, op: FileOp, path: &Path) -> std::io::Result<()>;
}

/// Every operation goes through.
pub struct NoFaults;

impl Faults for NoFaults {
    fn check(&mut self, _: FileOp, _: &Path) -> std::io::Result<()> {
        Ok(())
    }
}

/// A file whose every `write` asks the store's [`Faults`] first.
pub(crate) struct FaultyFile<'a> {
    file: std::fs::File,
    path: PathBuf,
    faults: &'a mut dyn Faults,
}

impl<'a> FaultyFile<'a> {
    pub(crate) fn new(file: std::fs::File, path: &Path, faults: &'a mut dyn Faults) -> Self {
        FaultyFile { file, path: path.to_path_buf(), faults }
    }

    pub(crate) fn into_parts(self) -> (std::fs::File, &'a mut dyn Faults) {
        (self.file, self.faults)
    }
}

impl Write for FaultyFile<'_> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.faults.check(FileOp::Write, &self.path)?;
        self.file.write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}
