//! swarm-orchestrator: one particle swarm per prepared frame and run, many frames in flight.
//! Each swarm iteration goes to one scorer as one batch; the PSO update runs when its scores
//! come back. Every scored particle and every result goes to the run's Parquet files; results
//! also go out on the results topic.
//!
//! A job may hold several runs over the same frames (a sweep's trials): each frame is taken
//! once and sent to each scorer once, every run searches it with its own swarm, and their
//! batches share the scorers; with `share_scores`, identical batches are scored once
//! (`shared`).
//!
//! Fault tolerance: scorers are found (and lost) through the transport's peer list. A batch
//! whose scorer died, or that a scorer could not score because it lacked the frame, is sent
//! again; since each swarm is seeded by (run seed, image id) and a patch's score does not
//! depend on which scorer computed it, the run's results are the same either way.
//!
//! The modules: `orchestrator` (the state and one step of the event loop), `intake` (prepared
//! frames in), `schedule` (batches out, scores in), `recovery` (lost, hung and refusing
//! scorers), `outbox` (results out), `carried` (first batches kept across jobs), `run` (one
//! run's swarms, writer and summary), `store_retry`, `restart` and `announce` (surviving a
//! restart). `tests` drives the orchestrator over the in-memory transport.

mod announce;
mod carried;
mod intake;
mod metrics;
mod orchestrator;
mod outbox;
mod recovery;
mod restart;
mod run;
mod schedule;
mod scorer_pool;
mod shared;
mod status;
mod store_retry;
#[cfg(test)]
mod tests;

use clap::Parser;
use grasp_service::{Idle, ServiceArgs, ServiceError};
use grasp_wire::messages::{JobHeader, PreparedHeader};
use grasp_wire::{Transport, topics};
use orchestrator::Orchestrator;
use std::time::Duration;

#[derive(Parser)]
#[command(name = "swarm-orchestrator", about = "Runs the particle swarms of a grasp cell (started by `grasp up`)")]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
    /// Continue the job a previous orchestrator of this cell was running when it died (the
    /// launcher passes this when it restarts the orchestrator).
    #[arg(long = "resume-active-job", hide = true)]
    resume_active_job: bool,
}

fn main() {
    grasp_service::main("swarm-orchestrator", run)
}

fn run(args: &Args) -> Result<(), ServiceError> {
    let cfg = args.service.cell_config().map_err(ServiceError::Config)?;
    let t = grasp_transport::join(&cfg, topics::ORCHESTRATOR_NODE)?;
    let mut jobs = t.receiver::<JobHeader>(topics::JOBS, topics::JOBS_QOS)?;
    let mut prepared = t.receiver::<PreparedHeader>(topics::PREPARED, topics::PREPARED_QOS)?;
    let mut o = Orchestrator::new(&t, &cfg)?;
    if let Some(registry) = o.registry.take().filter(|_| !cfg.metrics.listen.is_empty()) {
        let at = metrics::serve(&cfg.metrics.listen, registry)
            .map_err(|e| ServiceError::Config(format!("[metrics] listen {:?}: {e}", cfg.metrics.listen)))?;
        tracing::info!(cell = cfg.cell, "metrics on http://{at}/metrics");
    }
    // Kept for the process's life: a shared-memory message is gone with its sender.
    let mut _announced = None;
    if args.resume_active_job {
        match announce::resume_active_job(&t, &cfg.cell) {
            Ok(Some((job, sender))) => {
                _announced = sender;
                o.start(job);
            }
            Ok(None) => {}
            Err(grasp_wire::Stop) => return Ok(()),
        }
    } else {
        restart::clear(&cfg.cell);
    }
    let mut idle = Idle::new(
        Duration::from_micros(100),
        Duration::from_micros(cfg.orchestrator.idle_sleep_us),
        Duration::from_micros(cfg.orchestrator.idle_sleep_max_us),
    );
    tracing::info!(cell = cfg.cell, "swarm-orchestrator ready");
    loop {
        if o.step(&t, &mut jobs, &mut prepared)? {
            idle.worked();
        } else if idle.pause(&t).is_err() {
            return Ok(());
        }
    }
}
