//! `grasp bench`: which bench, with which inputs (the benches themselves are the grasp-bench
//! library). Figures are printed, not asserted.

use crate::defaults;
use anyhow::Result;
use grasp_bench::kernels::Net;
use grasp_model::Architecture;
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum What {
    Patches,
    Pso,
    Scorer,
    /// Round trip of one 64-particle batch between two processes (no forward pass).
    Transport,
    /// `grasp run` with 1 and 2 scorers against in-process `grasp eval`, side by side.
    Pipeline,
    /// The default in-process detector (`grasp eval`) over a dataset, beside --baseline.
    Detector,
    /// What a slow disk (each fsync --fsync-ms longer) costs the orchestrator's thread.
    Store,
    /// patches, pso and scorer (the pipeline benches run on their own).
    All,
}

#[derive(clap::Args)]
pub struct BenchArgs {
    #[arg(value_enum, default_value = "all")]
    what: What,
    /// Checkpoint for the scorer bench (default: the shipped model, else an untrained final-s2).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Architecture of the untrained network when no model is given.
    #[arg(long, default_value = "final-s2")]
    arch: Architecture,
    /// Channel multiplier of the untrained network when no model is given.
    #[arg(long, default_value_t = 1.0)]
    width: f64,
    /// Batch sizes for the scorer bench.
    #[arg(long, value_delimiter = ',', default_value = "32,64,128,256,512,1024")]
    batches: Vec<usize>,
    /// Dataset for the pipeline bench (default: ../shared/datasets/cornell-sample).
    #[arg(long, value_name = "DIR")]
    dataset: Option<PathBuf>,
    /// Scorer counts for the pipeline bench.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    scorers: Vec<usize>,
    /// Round trips for the transport bench.
    #[arg(long, default_value_t = 20000)]
    trips: usize,
    /// Cell configs for the transport and pipeline benches, each measured in turn (default:
    /// the built-in iceoryx2 cell); e.g. --config configs/local.toml,configs/zenoh-local.toml.
    /// The transport bench runs a zenoh cell's router in its own process.
    #[arg(long, value_name = "FILE", value_delimiter = ',')]
    config: Vec<PathBuf>,
    /// Transport bench: run the echo peer in this network namespace (`ip netns exec`), so the
    /// round trip crosses a veth to another "host" (scripts/bench_hosts.sh).
    #[arg(long, value_name = "NAME")]
    echo_netns: Option<String>,
    /// Seconds per measurement.
    #[arg(long, default_value_t = 1.5)]
    seconds: f64,
    /// Detector bench: another `grasp` binary (e.g. an older build) run alternately with this one.
    #[arg(long, value_name = "PATH_TO_OTHER_GRASP_BINARY")]
    baseline: Option<PathBuf>,
    /// Detector bench: rounds (each runs the baseline, then this binary). Pipeline bench:
    /// rounds of eval then every run, each run set against the evals either side of it.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Detector bench: extra `grasp eval` arguments for this binary only (e.g. --eval-arg=--workers=1).
    #[arg(long = "eval-arg", value_name = "ARG", allow_hyphen_values = true)]
    eval_args: Vec<String>,
    /// Store bench: extra time each fsync takes, ms (one measurement each).
    #[arg(long = "fsync-ms", value_delimiter = ',', default_value = "0,20,100,250")]
    fsync_ms: Vec<u64>,
    /// Store bench: frames, and the rate they finish at (frames/s).
    #[arg(long, default_value_t = 300)]
    frames: u64,
    #[arg(long, default_value_t = 50.0)]
    rate: f64,
}

pub fn run(a: BenchArgs) -> Result<()> {
    if matches!(a.what, What::Patches | What::All) {
        grasp_bench::kernels::preprocess(a.seconds);
        grasp_bench::kernels::patches(a.seconds);
    }
    if matches!(a.what, What::Pso | What::All) {
        grasp_bench::kernels::pso(a.seconds);
    }
    if matches!(a.what, What::Scorer | What::All) {
        let net = match a.model.clone().or_else(defaults::default_model) {
            Some(p) => Net::Checkpoint(p),
            None => Net::Untrained(a.arch, a.width),
        };
        grasp_bench::kernels::scorer(net, &a.batches, a.seconds)?;
    }
    match a.what {
        What::Transport => grasp_bench::pipeline::transports(a.trips, &a.config, a.echo_netns.as_deref())?,
        What::Pipeline => grasp_bench::pipeline::pipeline(defaults::dataset_or_default(a.dataset.clone())?, &a.scorers, &a.config, a.rounds)?,
        What::Detector => grasp_bench::detector::run(defaults::dataset_or_default(a.dataset.clone())?, a.baseline.clone(), a.rounds, &a.eval_args)?,
        What::Store => grasp_bench::store::run_bench(a.frames, a.rate, &a.fsync_ms)?,
        _ => {}
    }
    Ok(())
}
