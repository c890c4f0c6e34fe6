//! `grasp sweep`: a search over the detector's PSO settings through one cell. Each trial is a
//! run (`SWEEP_DIR/trials/trial=NNNN/`); `SWEEP_DIR/trials.parquet` holds one row per trial
//! and is what a repeated command (more --trials, or after a kill) continues from.

use crate::config::{CommonFlags, DetectorFlags};
use crate::progress::RunBar;
use crate::run_cmd::JobArgs;
use anyhow::{Context, Result, bail};
use grasp_cell::sweep::{SweepOptions, SweepSummary, run_sweep};
use grasp_cell::sweep_plan::{SweepPlan, table};
use grasp_sweep::{Domain, Objective, Param, Search, Space};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    #[command(flatten)]
    pub job: JobArgs,
    /// How trials are chosen: grid (every combination of the choices), random, or tpe (a
    /// Tree-structured Parzen Estimator: random for the first 4 finished trials, then drawn
    /// where the best quarter of the finished trials are). Default: grid when every setting is a
    /// list of choices, random otherwise.
    #[arg(long, value_name = "grid|random|tpe")]
    pub search: Option<Search>,
    /// Trials in all, counting those already in SWEEP_DIR (default: the grid's size; 10 for
    /// random and tpe). Run the same command with a larger N to add trials.
    #[arg(long, value_name = "N")]
    pub trials: Option<usize>,
    /// Inertia weight: a range `LO:HI`, choices `A,B,C` or one value.
    #[arg(long, value_name = "SPEC", allow_hyphen_values = true)]
    pub w: Option<String>,
    /// Cognitive coefficient (range, choices or value).
    #[arg(long, value_name = "SPEC")]
    pub c1: Option<String>,
    /// Social coefficient (range, choices or value).
    #[arg(long, value_name = "SPEC")]
    pub c2: Option<String>,
    /// Particles per swarm (range, choices or value; whole numbers).
    #[arg(long = "swarm-size", value_name = "SPEC")]
    pub swarm_size: Option<String>,
    /// Search iterations after initialisation (range, choices or value; whole numbers).
    #[arg(long, alias = "max-iter", value_name = "SPEC")]
    pub iterations: Option<String>,
    /// Early-stop score (range, choices or value; > 1 never stops early).
    #[arg(long, value_name = "SPEC")]
    pub prob: Option<String>,
    /// Initialisation ends once a particle scores above this (range, choices or value).
    #[arg(long = "init-threshold", value_name = "SPEC")]
    pub init_threshold: Option<String>,
    /// The space as a file: one key per setting (w, c1, c2, swarm_size, iterations, prob,
    /// init_threshold), each "LO:HI", a list or a value; flags override its keys.
    #[arg(long, value_name = "FILE.toml")]
    pub space: Option<PathBuf>,
    /// Inertia weights to try, as a grid (the same as --w A,B,C).
    #[arg(long = "w-grid", value_delimiter = ',', value_name = "W,...")]
    pub w_grid: Vec<f64>,
    /// Cognitive coefficients to try, as a grid.
    #[arg(long = "c1-grid", value_delimiter = ',', value_name = "C1,...")]
    pub c1_grid: Vec<f64>,
    /// Social coefficients to try, as a grid.
    #[arg(long = "c2-grid", value_delimiter = ',', value_name = "C2,...")]
    pub c2_grid: Vec<f64>,
    /// What the search maximises: top1 or topk accuracy.
    #[arg(long, default_value = "top1", value_name = "top1|topk")]
    pub objective: grasp_sweep::objective::Metric,
    /// Accuracy under a budget: a trial whose mean compute per image (preprocessing plus
    /// scoring) is over MS ranks below every trial within it.
    #[arg(long = "budget-ms", value_name = "MS")]
    pub budget_ms: Option<f64>,
    #[command(flatten)]
    pub common: CommonFlags,
    /// Trials in flight at once, sharing the cell's scorers, each frame's preprocessing and
    /// identical batches (trials with the same seed and swarm size start from the same swarm).
    #[arg(long, value_name = "P", default_value_t = 4)]
    pub parallel: usize,
    /// Score every trial's batches itself (to measure what sharing saves).
    #[arg(long = "no-shared-work")]
    pub no_shared_work: bool,
    /// Sweep directory (default: runs/sweep-<time>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Also write the trials as JSON here.
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
}

impl SweepArgs {
    /// The space from --space, the setting flags and the grid flags (later ones win).
    fn space(&self) -> Result<Space> {
        let mut space = match &self.space {
            Some(p) => {
                let text = std::fs::read_to_string(p).with_context(|| format!("cannot read space file {}", p.display()))?;
                Space::from_toml(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?
            }
            None => Space::default(),
        };
        let flags = [
            (Param::W, &self.w),
            (Param::C1, &self.c1),
            (Param::C2, &self.c2),
            (Param::SwarmSize, &self.swarm_size),
            (Param::Iterations, &self.iterations),
            (Param::Prob, &self.prob),
            (Param::InitThreshold, &self.init_threshold),
        ];
        for (p, spec) in flags {
            if let Some(s) = spec {
                space.set(p, Domain::parse(p, s).map_err(|e| anyhow::anyhow!("--{}: {e}", p.name().replace('_', "-")))?);
            }
        }
        for (p, grid) in [(Param::W, &self.w_grid), (Param::C1, &self.c1_grid), (Param::C2, &self.c2_grid)] {
            if !grid.is_empty() {
                space.set(p, Domain::Choices(grid.clone()));
            }
        }
        Ok(space)
    }
}

pub fn sweep(a: SweepArgs) -> Result<()> {
    let flags = DetectorFlags { common: a.common.clone(), ..Default::default() };
    let setup = a.job.resolve(&flags)?;
    let space = a.space()?;
    let all_choices = space.dims.iter().all(|(_, d)| matches!(d, Domain::Choices(_)));
    let search = a.search.unwrap_or(if all_choices { Search::Grid } else { Search::Random });
    let capacity = search.capacity(&space).map_err(|e| anyhow::anyhow!("--search grid: {e}"))?;
    let trials = a.trials.unwrap_or(capacity.unwrap_or(10));
    if trials == 0 {
        bail!("--trials must be at least 1");
    }
    if a.parallel == 0 {
        bail!("--parallel must be at least 1");
    }
    let out = match &a.out {
        Some(o) => o.clone(),
        None => PathBuf::from("runs").join(grasp_cell::new_run_name("sweep")?.1),
    };
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create sweep directory {}", out.display()))?;
    let out = std::fs::canonicalize(&out)?;
    let objective = Objective { metric: a.objective, budget_ms: a.budget_ms };
    let plan = SweepPlan { search, space, base: setup.detector.clone(), objective, dataset: setup.source.display().to_string() };
    plan.check_or_record(&out)?;

    let started = Instant::now();
    let opts = SweepOptions { trials: capacity.map_or(trials, |c| trials.min(c)), parallel: a.parallel, share: !a.no_shared_work };
    let quiet = a.job.quiet;
    let progress = move |frames| Box::new(RunBar::new(frames, quiet)) as Box<dyn grasp_cell::RunProgress>;
    let SweepSummary { rows, evaluations, evaluations_shared: shared, failures } = run_sweep(&setup, &plan, &out, &opts, &progress)?;
    let text = serde_json::to_string_pretty(&rows)? + "\n";
    if let Some(p) = &a.json {
        std::fs::write(p, &text).with_context(|| format!("cannot write {}", p.display()))?;
    }
    print!("{}", table(&plan, &rows));
    eprintln!(
        "sweep: {} trial(s) in {} ({:.1} s this time); trials.parquet is the table, and read_parquet('{}/trials/*/results*.parquet', hive_partitioning = true) every trial's results",
        rows.len(),
        out.display(),
        started.elapsed().as_secs_f64(),
        out.display()
    );
    if evaluations > 0 {
        eprintln!(
            "sweep: {shared} of the {evaluations} particle evaluations run this time ({:.1}%) were another trial's identical batch, scored once{}",
            100.0 * shared as f64 / evaluations as f64,
            if a.no_shared_work { " (--no-shared-work: none shared)" } else { "" }
        );
    }
    if failures > 0 {
        bail!("{failures} trial(s) failed (see above and {})", out.join(grasp_store::trials::TRIALS_FILE).display());
    }
    Ok(())
}
