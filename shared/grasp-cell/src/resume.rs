//! Resuming a run whose orchestrator or cell died: its job again, with the frames whose rows
//! are all on disk skipped.

use anyhow::{Context, Result, bail};
use grasp_wire::job::JobSpec;
use std::path::{Path, PathBuf};

/// The run directory `dir`, canonical, and the job it was started with (its job.json).
pub fn earlier_job(dir: &Path) -> Result<(PathBuf, JobSpec)> {
    let dir = std::fs::canonicalize(dir).with_context(|| format!("run directory {} not found", dir.display()))?;
    let text = std::fs::read_to_string(dir.join(grasp_store::JOB_FILE))
        .with_context(|| format!("cannot resume {}: it has no {} (not a run directory?)", dir.display(), grasp_store::JOB_FILE))?;
    let job = serde_json::from_str(&text).with_context(|| format!("{}/{} is not a job", dir.display(), grasp_store::JOB_FILE))?;
    Ok((dir, job))
}

/// The job of the run in `dir`, to resume it: the same run id, name, dataset, model and
/// detector, with the frames whose rows are all on disk skipped. The run is checked first
/// ([`grasp_store::check_run`]): frames with incomplete rows (a write that failed, a disk that
/// filled up) are searched again, and the orchestrator removes their leftover rows.
pub fn resumed_job(dir: &Path, earlier: JobSpec, model_fingerprint: &str) -> Result<JobSpec> {
    let mut job = earlier;
    if job.model_fingerprint != model_fingerprint {
        bail!(
            "cannot resume {}: its model {} has changed since the run started (fingerprint {} then)",
            dir.display(),
            job.model,
            job.model_fingerprint
        );
    }
    job.resume = true;
    let check = grasp_store::check_run(dir, job.log_candidates)?;
    if !check.incomplete.is_empty() || !check.duplicated.is_empty() {
        eprintln!(
            "{}: {} frame(s) have results without all their candidates, or candidates without results, and {} have rows twice: their incomplete rows are removed and they are searched again",
            dir.display(),
            check.incomplete.len(),
            check.duplicated.len()
        );
    }
    job.skip_frames = check.complete.into_iter().collect();
    job.out_dir = dir.display().to_string();
    Ok(job)
}
