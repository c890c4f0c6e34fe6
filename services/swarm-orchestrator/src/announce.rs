//! A restarted orchestrator announces the job it resumes (see `restart`): the cameras replay
//! what no run has finished, since they get the job like any other.

use grasp_wire::job::JobSpec;
use grasp_wire::messages::JobHeader;
use grasp_wire::{Sender, Stop, Transport, topics};
use std::time::{Duration, Instant};

/// The job this cell's previous orchestrator was running, announced to camera-ingest and
/// preprocess, with the sender that announced it (a shared-memory message is gone with its
/// sender, so the caller keeps it). A failure to announce is logged, not fatal: the runs still
/// resume with the frames that reach this orchestrator. `Err(Stop)`: asked to stop meanwhile.
#[allow(clippy::type_complexity)]
pub fn resume_active_job<T: Transport>(t: &T, cell: &str) -> Result<Option<(JobSpec, Option<T::Sender<JobHeader>>)>, Stop> {
    let job = match crate::restart::resumed(cell) {
        Ok(Some(job)) => job,
        Ok(None) => {
            tracing::info!("restarted with no job to resume");
            return Ok(None);
        }
        Err(e) => {
            tracing::error!("cannot resume the job that was running: {e}");
            return Ok(None);
        }
    };
    tracing::warn!(job = job.run, runs = job.trials.len(), skipped = job.skip_frames.len(), "restarted: resuming the job that was running");
    let mut s = match t.sender::<JobHeader>(topics::JOBS, topics::JOBS_QOS) {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("cannot announce the resumed job: {e}");
            return Ok(Some((job, None)));
        }
    };
    // camera-ingest, preprocess and this process's own receiver.
    let start = Instant::now();
    while s.receivers() < 3 && start.elapsed() < Duration::from_secs(30) {
        t.wait(Duration::from_millis(5))?;
    }
    match s.send_bytes(&JobHeader { run: job.run }, &serde_json::to_vec(&job).unwrap_or_default()) {
        Ok(n) if n >= 2 => {}
        Ok(n) => tracing::error!(receivers = n, "the resumed job did not reach camera-ingest and preprocess"),
        Err(e) => tracing::error!("cannot announce the resumed job: {e}"),
    }
    Ok(Some((job, Some(s))))
}
