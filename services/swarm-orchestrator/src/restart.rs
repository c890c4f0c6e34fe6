//! Surviving its own death. While a job runs, it is recorded beside the cell
//! (`$TMPDIR/grasp-cell-<cell>/active-job.json`); an orchestrator that its launcher restarted
//! (`--resume-active-job`) continues that job: every run resumes from its directory, frames
//! whose rows are all on disk are not searched again, and the cameras replay the rest.
//!
//! The resumed job gets a new job id. Frames of the old job may still be in the pipeline
//! (camera-ingest finishing its replay, preprocess's queue); under the new id they are told
//! apart and dropped, and the cameras' replay of the new job brings every frame a run lacks.
//! The runs keep their ids, so a `grasp run` following one sees its results keep coming.

use grasp_wire::job::{JobSpec, TrialRun};
use std::path::PathBuf;

pub fn record_path(cell: &str) -> PathBuf {
    std::env::temp_dir().join(format!("grasp-cell-{cell}")).join("active-job.json")
}

/// Records the job being run (atomically: a reader sees the old record or the new one).
pub fn record(cell: &str, job: &JobSpec) {
    let path = record_path(cell);
    let dir = path.parent().expect("the record has a folder");
    let saved = std::fs::create_dir_all(dir)
        .map_err(|e| e.to_string())
        .and_then(|()| grasp_store::writer::write_json(dir, "active-job.json", job).map_err(|e| e.to_string()));
    if let Err(e) = saved {
        tracing::warn!("cannot record the active job at {} ({e}): a restarted orchestrator could not resume it", path.display());
    }
}

/// The job ended (or a fresh orchestrator starts): nothing to resume.
pub fn clear(cell: &str) {
    let _ = std::fs::remove_file(record_path(cell));
}

/// The recorded job, continued: each of its runs resumed from its directory, under a new job
/// id; the frames every run has finished are not replayed.
pub fn resumed(cell: &str) -> Result<Option<JobSpec>, String> {
    let path = record_path(cell);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("{}: {e}", path.display())),
    };
    let job: JobSpec = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let runs = job.runs();
    let mut skip: Option<std::collections::BTreeSet<u64>> = None;
    for r in &runs {
        let done = grasp_store::check_run(std::path::Path::new(&r.out_dir), r.log_candidates).map_err(|e| e.to_string())?.complete;
        skip = Some(match skip {
            None => done,
            Some(s) => s.intersection(&done).copied().collect(),
        });
    }
    let trials =
        runs.iter().map(|r| TrialRun { run: r.run, name: r.name.clone(), out_dir: r.out_dir.clone(), detector: r.detector.clone() }).collect();
    let fresh = job.run ^ std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(1, |d| d.as_nanos() as u64 | 1);
    Ok(Some(JobSpec { run: fresh, trials, resume: true, skip_frames: skip.unwrap_or_default().into_iter().collect(), ..job }))
}
