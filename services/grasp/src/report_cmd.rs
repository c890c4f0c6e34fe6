//! `grasp report DIR`: `DIR/report/index.html` and its PNG plots, for a sweep directory (it has
//! trials.parquet) or a run directory (it has results*.parquet).

use crate::report_page::Report;
use anyhow::{Context, Result, bail};
use grasp_report::html::Page;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// A run directory (grasp run --out) or a sweep directory (grasp sweep --out).
    #[arg(value_name = "RUN_OR_SWEEP_DIR")]
    pub dir: PathBuf,
    /// Images on the contact sheet of a run's worst frames.
    #[arg(long, default_value_t = 6, value_name = "N")]
    pub worst: usize,
}

pub fn report(a: ReportArgs) -> Result<()> {
    let dir = std::fs::canonicalize(&a.dir).with_context(|| format!("{} not found", a.dir.display()))?;
    let out = dir.join("report");
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let is_sweep = dir.join(grasp_store::trials::TRIALS_FILE).is_file();
    let is_run = !grasp_store::parts::list_parts(&dir, grasp_store::RESULTS)?.is_empty();
    let title = if is_sweep { "Sweep" } else { "Run" };
    let mut r = Report { dir: out.clone(), page: Page::new(&format!("{title} {}", dir.display())), pngs: Vec::new() };
    match (is_sweep, is_run) {
        (true, _) => crate::report_sweep::sweep_report(&dir, &mut r)?,
        (false, true) => crate::report_run::run_report(&dir, a.worst, &mut r)?,
        (false, false) => bail!("{}: neither a sweep (no trials.parquet) nor a run (no results*.parquet)", dir.display()),
    }
    let index = out.join("index.html");
    let n = r.pngs.len();
    std::fs::write(&index, r.page.finish()).with_context(|| format!("cannot write {}", index.display()))?;
    eprintln!("report: {} ({n} plots)", index.display());
    Ok(())
}
