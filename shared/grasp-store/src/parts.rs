//! A table of a run on disk as numbered part files (`results-00000.parquet`,
//! `results-00001.parquet`, ...). A part is written under a hidden temporary name, closed (so it
//! has its footer), fsynced, renamed into place and the directory fsynced: a part that can be
//! seen under its real name is complete and durable, whatever process dies when. Readers take
//! the glob `RUN_DIR/results*.parquet`, during a run, after a crash and after it ends.
//!
//! A write that fails (a full disk, an I/O error) removes its temporary file, so the space it
//! took is free again and nothing half-written is left behind.

use crate::error::{StoreError, io_err};
use crate::faults::{Faults, FaultyFile, FileOp};
use arrow_array::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use std::fs::File;
use std::path::{Path, PathBuf};

/// `table-NNNNN.parquet`.
pub fn part_name(table: &str, n: u32) -> String {
    format!("{table}-{n:05}.parquet")
}

/// The part number of `name` if it is a part of `table`.
fn part_number(table: &str, name: &str) -> Option<u32> {
    let digits = name.strip_prefix(table)?.strip_prefix('-')?.strip_suffix(".parquet")?;
    (digits.len() == 5 && digits.bytes().all(|b| b.is_ascii_digit())).then(|| digits.parse().ok())?
}

/// The parts of `table` in `dir`, in part order.
pub fn list_parts(dir: &Path, table: &str) -> Result<Vec<(u32, PathBuf)>, StoreError> {
    let mut parts = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| io_err(dir, e))? {
        let entry = entry.map_err(|e| io_err(dir, e))?;
        if let Some(n) = entry.file_name().to_str().and_then(|name| part_number(table, name)) {
            parts.push((n, entry.path()));
        }
    }
    parts.sort();
    Ok(parts)
}

/// Temporary files of parts that were being written when a process died.
pub fn stale_temporaries(dir: &Path) -> Result<Vec<PathBuf>, StoreError> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| io_err(dir, e))? {
        let entry = entry.map_err(|e| io_err(dir, e))?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with('.') && name.ends_with(".parquet.tmp") {
            out.push(entry.path());
        }
    }
    Ok(out)
}

/// Makes a rename or removal in `dir` durable.
pub fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    sync_dir_with(dir, &mut crate::faults::NoFaults)
}

fn sync_dir_with(dir: &Path, faults: &mut dyn Faults) -> Result<(), StoreError> {
    faults.check(FileOp::SyncDir, dir).and_then(|()| File::open(dir)?.sync_all()).map_err(|e| io_err(dir, e))
}

/// How every part is encoded: zstd, `group` rows per row group, `kv` in the footer.
pub fn part_properties(kv: Vec<KeyValue>, group: usize) -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).expect("valid zstd level")))
        .set_max_row_group_row_count(Some(group))
        .set_key_value_metadata(Some(kv))
        .set_created_by(format!("grasp-pipeline {}", env!("CARGO_PKG_VERSION")))
        .build()
}

/// Writes `batch` as part `n` of `table` (one or more row groups, per `props`) and returns its
/// size in bytes.
pub fn write_part(dir: &Path, table: &str, n: u32, batch: &RecordBatch, props: WriterProperties, faults: &mut dyn Faults) -> Result<u64, StoreError> {
    write_parquet(dir, &part_name(table, n), batch, Some(props), faults)
}

/// Writes `batch` as `dir/name` crash-safe: a temporary file, fsynced, renamed into place, the
/// directory fsynced. On any failure the temporary file is removed and `dir/name` is as it was,
/// or (the directory's fsync failed) already the new file but perhaps not yet durable.
pub fn write_parquet(
    dir: &Path,
    name: &str,
    batch: &RecordBatch,
    props: Option<WriterProperties>,
    faults: &mut dyn Faults,
) -> Result<u64, StoreError> {
    let path = dir.join(name);
    let tmp = dir.join(format!(".{name}.tmp"));
    let written = write_temporary(&tmp, batch, props, faults);
    let bytes = match written {
        Ok(bytes) => bytes,
        Err(e) => {
            // Best effort: the error that matters is the write's.
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
    };
    if let Err(e) = faults.check(FileOp::Rename, &path).and_then(|()| std::fs::rename(&tmp, &path)) {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err(&path, e));
    }
    sync_dir_with(dir, faults)?;
    Ok(bytes)
}

fn write_temporary(tmp: &Path, batch: &RecordBatch, props: Option<WriterProperties>, faults: &mut dyn Faults) -> Result<u64, StoreError> {
    let e = |x: &dyn std::fmt::Display| io_err(tmp, x);
    faults.check(FileOp::Create, tmp).map_err(|x| e(&x))?;
    let f = File::create(tmp).map_err(|x| e(&x))?;
    let mut w = ArrowWriter::try_new(FaultyFile::new(f, tmp, faults), batch.schema(), props).map_err(|x| e(&x))?;
    w.write(batch).map_err(|x| e(&x))?;
    let f = w.into_inner().map_err(|x| e(&x))?;
    let (f, faults) = f.into_parts();
    faults.check(FileOp::SyncFile, tmp).and_then(|()| f.sync_all()).map_err(|x| e(&x))?;
    Ok(f.metadata().map_err(|x| e(&x))?.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn part_names_parse_back_and_nothing_else_does() {
        assert_eq!(part_name("results", 7), "results-00007.parquet");
        assert_eq!(part_number("results", "results-00007.parquet"), Some(7));
        for other in ["results.parquet", "results-7.parquet", "candidates-00007.parquet", ".results-00007.parquet.tmp", "results-0000x.parquet"] {
            assert_eq!(part_number("results", other), None, "{other}");
        }
    }
}
