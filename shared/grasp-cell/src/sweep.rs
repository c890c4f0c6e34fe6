//! Running a sweep through one cell: waves of up to `parallel` trials, each wave one job whose
//! frames are read and prepared once and searched by every trial's own swarm; trials.parquet
//! is rewritten after each wave, so a repeated command continues from it.

use crate::job_setup::JobSetup;
use crate::session::{RunProgress, Session, new_run_name};
use crate::sweep_plan::{SweepPlan, describe, trial_dir};
use anyhow::{Result, bail};
use grasp_core::config::DetectorConfig;
use grasp_core::outcome::{FrameOutcome, RunSummary};
use grasp_store::trials::{COMPLETE, FAILED, RUNNING, TrialRow};
use grasp_sweep::{Trial, propose};
use grasp_wire::job::TrialRun;
use std::path::Path;

pub struct SweepOptions {
    /// Trials in all, counting those already in the sweep directory.
    pub trials: usize,
    /// Trials in flight at once (one wave).
    pub parallel: usize,
    /// Score batches identical across a wave's trials once.
    pub share: bool,
}

/// A progress display for a wave of `frames` frame outcomes.
pub type ProgressFactory<'a> = &'a dyn Fn(u64) -> Box<dyn RunProgress>;

/// What a sweep command did: every trial's row, and what it ran this time.
pub struct SweepSummary {
    pub rows: Vec<TrialRow>,
    /// Particles evaluated this time, and how many of those another trial's identical batch
    /// scored.
    pub evaluations: u64,
    pub evaluations_shared: u64,
    /// Trials that failed this time.
    pub failures: usize,
}

/// Runs the sweep `plan` in `out` (which holds its plan already) until it has `opts.trials`
/// trials or its search runs out. Trials that were cut short or failed run again, from scratch,
/// with the values they were given.
pub fn run_sweep(setup: &JobSetup, plan: &SweepPlan, out: &Path, opts: &SweepOptions, progress: ProgressFactory) -> Result<SweepSummary> {
    if opts.trials == 0 || opts.parallel == 0 {
        bail!("a sweep needs at least 1 trial and 1 trial in flight");
    }
    let quiet = setup.options.quiet;
    let mut rows = grasp_store::read_trials(out)?;
    for r in rows.iter_mut().filter(|r| r.state == RUNNING || r.state == FAILED) {
        if !quiet {
            let why = if r.state == RUNNING {
                "was cut short".to_string()
            } else {
                format!("failed ({})", r.error.as_deref().unwrap_or("no error recorded"))
            };
            eprintln!("trial {} {why}; running it again", r.trial);
        }
        r.state = RUNNING.into();
        let _ = std::fs::remove_dir_all(&r.run_dir);
    }
    let finished = rows.iter().filter(|r| r.state != RUNNING).count();
    if !quiet && finished > 0 {
        eprintln!("{}: {finished} trial(s) already finished", out.display());
    }
    let mut session = setup.open_session(&out.join("cell.log"))?;
    let mut summary = SweepSummary { rows: Vec::new(), evaluations: 0, evaluations_shared: 0, failures: 0 };
    let mut index = 0;
    while index < opts.trials {
        // The next wave: up to `parallel` unfinished trials, proposed from every finished one.
        let mut wave = Vec::new();
        while index < opts.trials && wave.len() < opts.parallel {
            if rows.iter().any(|r| r.trial as usize == index && r.state != RUNNING) {
                index += 1;
                continue;
            }
            let values = match rows.iter().find(|r| r.trial as usize == index) {
                Some(r) => plan.values_of(r),
                None => {
                    let history: Vec<Trial> = rows.iter().map(|r| Trial { values: plan.values_of(r), objective: r.objective }).collect();
                    match propose(plan.search, &plan.space, plan.base.seed, index, &history) {
                        Some(v) => v,
                        None => break,
                    }
                }
            };
            let row = plan.running_row(index as u32, &values, out);
            rows.retain(|r| r.trial != row.trial);
            rows.push(row);
            wave.push((index, values));
            index += 1;
        }
        if wave.is_empty() {
            break;
        }
        rows.sort_by_key(|r| r.trial);
        grasp_store::write_trials(out, &rows)?;
        for (i, o) in run_wave(&mut session, setup, plan, out, &wave, opts.share, progress)? {
            let row = rows.iter_mut().find(|r| r.trial as usize == i).expect("wave rows were added");
            match o {
                Ok(f) => {
                    summary.evaluations += f.evaluations;
                    summary.evaluations_shared += f.evaluations_shared;
                    row.state = COMPLETE.into();
                    row.accuracy_top1 = Some(f.top1);
                    row.accuracy_topk = Some(f.topk);
                    row.ms_per_image_mean = f.ms_per_image;
                    row.images_per_second = f.images_per_second;
                    row.evaluations_per_image_mean = f.evaluations_per_image;
                    row.objective = Some(plan.objective.value(f.top1, f.topk, f.ms_per_image));
                    row.duration_s = Some(f.duration_s);
                }
                Err(e) => {
                    eprintln!("trial {i} failed: {e:#}");
                    summary.failures += 1;
                    row.state = FAILED.into();
                    row.error = Some(format!("{e:#}"));
                }
            }
        }
        grasp_store::write_trials(out, &rows)?;
    }
    session.close();
    summary.rows = rows;
    Ok(summary)
}

/// A finished trial's figures.
struct TrialFigures {
    top1: f64,
    topk: f64,
    /// Mean preprocessing-plus-scoring time spent on each image: its cost, whatever else the
    /// cell ran at the same time.
    ms_per_image: Option<f64>,
    images_per_second: Option<f64>,
    evaluations_per_image: Option<f64>,
    duration_s: f64,
    /// Particles the trial's swarms evaluated, and how many of those another trial's identical
    /// batch scored for it.
    evaluations: u64,
    evaluations_shared: u64,
}

fn figures(setup: &JobSetup, s: &RunSummary, outcomes: Vec<FrameOutcome>, det: &DetectorConfig) -> Result<TrialFigures> {
    let compute: Vec<f64> = outcomes.iter().filter(|o| o.error.is_none()).map(|o| o.compute_ms).collect();
    let ms_per_image = (!compute.is_empty()).then(|| compute.iter().sum::<f64>() / compute.len() as f64);
    let evaluations = outcomes.iter().map(|o| o.evaluations as u64).sum();
    let r = setup.report(s, outcomes, det)?;
    if r.images == 0 {
        bail!("no image of {} was judged (no labels, or every frame failed)", setup.source.display());
    }
    Ok(TrialFigures {
        top1: r.accuracy_top1,
        topk: r.accuracy_topk,
        ms_per_image,
        images_per_second: r.images_per_second,
        evaluations_per_image: r.evaluations_per_image_mean,
        duration_s: s.wall_s,
        evaluations,
        evaluations_shared: s.evaluations_shared,
    })
}

/// Runs one wave of trials (index, values) as one job: its frames are read and prepared once,
/// every trial searches each of them with its own swarm, and (with `share`) batches identical
/// across trials are scored once. Returns each trial's outcome.
fn run_wave(
    session: &mut Session,
    setup: &JobSetup,
    plan: &SweepPlan,
    out: &Path,
    wave: &[(usize, Vec<f64>)],
    share: bool,
    progress: ProgressFactory,
) -> Result<Vec<(usize, Result<TrialFigures>)>> {
    let mut done = Vec::new();
    let mut trials = Vec::new();
    let mut indices = Vec::new();
    for (i, values) in wave {
        let det = plan.detector(values);
        if let Err(e) = det.pso.validate() {
            done.push((*i, Err(anyhow::anyhow!("invalid settings: {e}"))));
            continue;
        }
        let (run, name) = new_run_name("trial")?;
        // Distinct ids even within one clock tick.
        let run = run ^ (*i as u64).rotate_left(20);
        if !setup.options.quiet {
            eprintln!("trial {i}: {}", describe(plan, values));
        }
        trials.push(TrialRun { run, name, out_dir: trial_dir(out, *i as u32).display().to_string(), detector: det });
        indices.push(*i);
    }
    if trials.is_empty() {
        return Ok(done);
    }
    let (stream, name) = new_run_name("wave")?;
    let mut job = setup.job(stream, name, Path::new(&trials[0].out_dir), plan.base.clone(), 0.0);
    job.trials = trials;
    job.share_scores = share;
    let bar = progress(setup.frames * indices.len() as u64);
    let results = session.run_runs(&job, bar.as_ref())?;
    for ((i, result), det) in indices.into_iter().zip(results).zip(job.trials.iter().map(|t| &t.detector)) {
        done.push((i, result.and_then(|(summary, outcomes)| figures(setup, &summary, outcomes, det))));
    }
    Ok(done)
}
