//! `grasp sweep`: a grid over PSO's w, c1 and c2 through one cell, one Parquet run per
//! setting in hive-style folders (`w=0.7/c1=1.5/c2=1.5/`), and a table of what each gave.

use crate::progress::RunBar;
use crate::run_cmd::JobArgs;
use anyhow::{Context, Result, bail};
use grasp_cell::new_run_name;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    #[command(flatten)]
    pub job: JobArgs,
    /// Inertia weights to try (default: the config's w).
    #[arg(long = "w-grid", value_delimiter = ',', value_name = "W,...")]
    pub w_grid: Vec<f64>,
    /// Cognitive coefficients to try (default: the config's c1).
    #[arg(long = "c1-grid", value_delimiter = ',', value_name = "C1,...")]
    pub c1_grid: Vec<f64>,
    /// Social coefficients to try (default: the config's c2).
    #[arg(long = "c2-grid", value_delimiter = ',', value_name = "C2,...")]
    pub c2_grid: Vec<f64>,
    /// Sweep directory (default: runs/sweep-<time>); each setting's run goes below it.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Also write the sweep table (sweep.json) here.
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
}

/// One setting's outcome.
#[derive(Debug, serde::Serialize)]
pub struct SweepRow {
    pub w: f64,
    pub c1: f64,
    pub c2: f64,
    pub images: usize,
    pub accuracy_top1: f64,
    pub accuracy_topk: f64,
    pub evaluations_per_image_mean: Option<f64>,
    pub images_per_second: Option<f64>,
    pub run_dir: String,
}

pub fn sweep(a: SweepArgs) -> Result<()> {
    let setup = a.job.resolve()?;
    let base = &setup.detector;
    let or_base = |g: &[f64], v: f64| if g.is_empty() { vec![v] } else { g.to_vec() };
    let grid: Vec<(f64, f64, f64)> = or_base(&a.w_grid, base.pso.w)
        .iter()
        .flat_map(|&w| or_base(&a.c1_grid, base.pso.c1).into_iter().map(move |c1| (w, c1)))
        .flat_map(|(w, c1)| or_base(&a.c2_grid, base.pso.c2).into_iter().map(move |c2| (w, c1, c2)))
        .collect();
    let out = match &a.out {
        Some(o) => o.clone(),
        None => PathBuf::from("runs").join(new_run_name("sweep")?.1),
    };
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create sweep directory {}", out.display()))?;
    let out = std::fs::canonicalize(&out)?;
    let mut settings = Vec::new();
    for &(w, c1, c2) in &grid {
        let mut det = base.clone();
        (det.pso.w, det.pso.c1, det.pso.c2) = (w, c1, c2);
        det.pso.validate().map_err(|e| anyhow::anyhow!("w={w} c1={c1} c2={c2}: {e}"))?;
        settings.push(det);
    }
    let frames = setup.frames();
    let mut session = setup.open_session(&out.join("cell.log"))?;
    let mut rows = Vec::new();
    for (i, det) in settings.into_iter().enumerate() {
        let (w, c1, c2) = (det.pso.w, det.pso.c1, det.pso.c2);
        let dir = out.join(format!("w={w}")).join(format!("c1={c1}")).join(format!("c2={c2}"));
        let (run, name) = new_run_name("run")?;
        let job = setup.job(run, name, &dir, det.clone(), 0.0);
        if !setup.quiet {
            eprintln!("sweep {}/{}: w={w} c1={c1} c2={c2}", i + 1, grid.len());
        }
        let (summary, outcomes) = session.run_job(&job, &RunBar::new(frames, setup.quiet))?;
        let r = setup.report(&summary, outcomes, &det)?;
        rows.push(SweepRow {
            w,
            c1,
            c2,
            images: r.images,
            accuracy_top1: r.accuracy_top1,
            accuracy_topk: r.accuracy_topk,
            evaluations_per_image_mean: r.evaluations_per_image_mean,
            images_per_second: r.images_per_second,
            run_dir: dir.display().to_string(),
        });
    }
    session.close();
    if rows.is_empty() {
        bail!("empty grid");
    }
    let text = serde_json::to_string_pretty(&rows)? + "\n";
    let table = out.join("sweep.json");
    std::fs::write(&table, &text).with_context(|| format!("cannot write {}", table.display()))?;
    if let Some(p) = &a.json {
        std::fs::write(p, &text).with_context(|| format!("cannot write {}", p.display()))?;
    }
    let mut order: Vec<&SweepRow> = rows.iter().collect();
    order.sort_by(|x, y| y.accuracy_top1.total_cmp(&x.accuracy_top1));
    println!("{:>6} {:>6} {:>6} {:>7} {:>7} {:>8} {:>9}", "w", "c1", "c2", "top-1", "top-k", "evals", "images/s");
    for r in order {
        println!(
            "{:>6} {:>6} {:>6} {:>6.1}% {:>6.1}% {:>8.0} {:>9.2}",
            r.w,
            r.c1,
            r.c2,
            100.0 * r.accuracy_top1,
            100.0 * r.accuracy_topk,
            r.evaluations_per_image_mean.unwrap_or(f64::NAN),
            r.images_per_second.unwrap_or(f64::NAN)
        );
    }
    eprintln!(
        "sweep: {} runs in {} (query them all: read_parquet('{}/*/*/*/results*.parquet', hive_partitioning = true))",
        rows.len(),
        out.display(),
        out.display()
    );
    Ok(())
}
