//! A table of a run on disk as numbered part files (`results-00000.parquet`,
//! `results-00001.parquet`, ...). A part is written under a hidden temporary name, closed (so it
//! has its footer), fsynced, renamed into place and the directory fsynced: a part that can be
//! seen under its real name is complete and durable, whatever process dies when. Readers take
//! the glob `RUN_DIR/results*.parquet`, during a run, after a crash and after it ends.

use crate::writer::{StoreError, io_err};
use arrow_array::{ArrayRef, RecordBatch};
use parquet::arrow::ArrowWriter;
use parquet::file::properties::WriterProperties;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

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
    File::open(dir).and_then(|d| d.sync_all()).map_err(|e| io_err(dir, e))
}

/// Writes `cols` as part `n` of `table` (one or more row groups, per `props`) and returns its
/// size in bytes.
pub fn write_part(
    dir: &Path,
    table: &str,
    n: u32,
    schema: Arc<arrow_schema::Schema>,
    cols: Vec<ArrayRef>,
    props: WriterProperties,
) -> Result<u64, StoreError> {
    let path = dir.join(part_name(table, n));
    let tmp = dir.join(format!(".{}.tmp", part_name(table, n)));
    let batch = RecordBatch::try_new(schema.clone(), cols).map_err(|e| io_err(&path, e))?;
    let f = File::create(&tmp).map_err(|e| io_err(&tmp, e))?;
    let mut w = ArrowWriter::try_new(f, schema, Some(props)).map_err(|e| io_err(&tmp, e))?;
    w.write(&batch).map_err(|e| io_err(&tmp, e))?;
    let f = w.into_inner().map_err(|e| io_err(&tmp, e))?;
    f.sync_all().map_err(|e| io_err(&tmp, e))?;
    let bytes = f.metadata().map_err(|e| io_err(&tmp, e))?.len();
    std::fs::rename(&tmp, &path).map_err(|e| io_err(&path, e))?;
    sync_dir(dir)?;
    Ok(bytes)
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
