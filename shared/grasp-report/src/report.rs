//! `DIR/report/index.html` and its PNG plots, for a sweep directory (it has trials.parquet) or
//! a run directory (it has results*.parquet).

use crate::html::Page;
use crate::page::Report;
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

/// Writes the report of run or sweep directory `dir` (a run's contact sheet shows its `worst`
/// frames): its index.html and how many plots it has.
pub fn build(dir: &Path, worst: usize) -> Result<(PathBuf, usize)> {
    let dir = std::fs::canonicalize(dir).with_context(|| format!("{} not found", dir.display()))?;
    let out = dir.join("report");
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let is_sweep = dir.join(grasp_store::trials::TRIALS_FILE).is_file();
    let is_run = !grasp_store::parts::list_parts(&dir, grasp_store::RESULTS)?.is_empty();
    let title = if is_sweep { "Sweep" } else { "Run" };
    let mut r = Report { dir: out.clone(), page: Page::new(&format!("{title} {}", dir.display())), pngs: Vec::new() };
    match (is_sweep, is_run) {
        (true, _) => crate::sweep_page::sweep_report(&dir, &mut r)?,
        (false, true) => crate::run_page::run_report(&dir, worst, &mut r)?,
        (false, false) => bail!("{}: neither a sweep (no trials.parquet) nor a run (no results*.parquet)", dir.display()),
    }
    let index = out.join("index.html");
    std::fs::write(&index, r.page.finish()).with_context(|| format!("cannot write {}", index.display()))?;
    Ok((index, r.pngs.len()))
}
