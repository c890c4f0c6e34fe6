//! `grasp report DIR`: `DIR/report/index.html` and its PNG plots, for a sweep directory (it has
//! trials.parquet) or a run directory (it has results*.parquet).

use anyhow::Result;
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
    let (index, n) = grasp_report::report::build(&a.dir, a.worst)?;
    eprintln!("report: {} ({n} plots)", index.display());
    Ok(())
}
