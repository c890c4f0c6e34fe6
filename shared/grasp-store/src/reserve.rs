//! Room for the run's summary on a disk that fills up. A run that fails on a full disk must
//! still say what is on disk (`run.json`), and the disk is full by then. So each run holds a
//! small hidden file of zeros from its start, and removes it just before it writes its
//! summary: the summary always has that much room, whoever else filled the disk.

use std::io::Write;
use std::path::{Path, PathBuf};

/// The hidden file's name (readers' globs never match it).
pub const RESERVE_FILE: &str = ".summary-reserve";
/// Room for a summary listing a few hundred failed frames (about 150 bytes each).
const RESERVE_BYTES: usize = 64 << 10;

pub struct Reserve {
    path: Option<PathBuf>,
}

impl Reserve {
    /// Sets the room aside in `dir`. Best effort: on a disk already too full for it the run
    /// goes on without (and a write failing later says so).
    pub fn take(dir: &Path) -> Reserve {
        let path = dir.join(RESERVE_FILE);
        let made = std::fs::File::create(&path).and_then(|mut f| {
            f.write_all(&vec![0u8; RESERVE_BYTES])?;
            f.sync_all()
        });
        match made {
            Ok(()) => Reserve { path: Some(path) },
            Err(_) => {
                let _ = std::fs::remove_file(&path);
                Reserve { path: None }
            }
        }
    }

    /// Frees the room, for the summary about to be written.
    pub fn release(&mut self) {
        if let Some(p) = self.path.take() {
            let _ = std::fs::remove_file(p);
        }
    }
}

impl Drop for Reserve {
    fn drop(&mut self) {
        self.release();
    }
}
