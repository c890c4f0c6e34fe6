//! `grasp`: the commands of the grasp-detection pipeline (detect, eval, train, crossval,
//! synth, bench; up and run for the distributed cell). Thin wiring around the shared crates.

mod bench;
mod calibrate_cmd;
mod config;
mod defaults;
mod live_cmd;
mod progress;
mod report_cmd;
mod run_cmd;
mod status_cmd;
mod sweep_cmd;
mod train_cmd;

// The in-process detector lives in its library; these names keep the commands short.
use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use config::Overrides;
use grasp_eval::{engine as eval, report, scorers};
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "grasp", version, about = "Two-stage grasp detection (PSO proposals + GraspingNet scoring) on Cornell-style images", long_about = None)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

/// Which scorer the swarm asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ScorerArg {
    /// Score by the best match with the labels (tests the search without a CNN).
    Oracle,
    /// GraspingNet from --model (default: the shipped model).
    Cnn,
}

#[derive(clap::Args)]
pub(crate) struct ScorerOpts {
    /// Scorer: the CNN (default) or the label oracle.
    #[arg(long, value_enum)]
    scorer: Option<ScorerArg>,
    /// GraspingNet checkpoint (default: models/graspnet-default.gnet). Several, comma-separated
    /// (A.gnet,B.gnet): an ensemble that averages their scores, one forward pass per model.
    #[arg(long, value_name = "FILE", value_delimiter = ',')]
    model: Vec<PathBuf>,
    /// Inference precision of the CNN: auto (bf16 where the CPU has bf16 units, AMX or
    /// AVX512-BF16; else int8 on x86 for a calibrated model; else f32), f32, bf16 or int8.
    #[arg(long, default_value = "auto")]
    pub(crate) precision: grasp_model::PrecisionChoice,
    /// Test-time flips: also score every patch mirrored across its long axis and average
    /// (2x the forward-pass cost).
    #[arg(long)]
    pub(crate) tta: bool,
    /// Move the grasps by this checkpoint's refinement head (a model trained with
    /// `refine = true`) instead of the model's own; it scores nothing.
    #[arg(long, value_name = "FILE")]
    refiner: Option<PathBuf>,
}

impl ScorerOpts {
    pub(crate) fn build(&self) -> Result<scorers::Scorers> {
        match (self.scorer, self.model.as_slice()) {
            (Some(ScorerArg::Oracle), [_, ..]) => anyhow::bail!("--scorer oracle and --model exclude each other"),
            (Some(ScorerArg::Oracle), []) => Ok(scorers::Scorers::oracle()),
            (_, m) => {
                let paths = match m {
                    [] => vec![defaults::default_model().with_context(|| {
                        format!(
                            "no --model given and the shipped {} is missing (train one with `grasp train`, or use --scorer oracle)",
                            defaults::DEFAULT_MODEL
                        )
                    })?],
                    m => m.to_vec(),
                };
                let mut s = scorers::Scorers::ensemble(&paths)?;
                s.set_precision(self.precision)?;
                s.set_flip_tta(self.tta);
                if let Some(r) = &self.refiner {
                    s.set_refiner(r)?;
                }
                Ok(s)
            }
        }
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Detect grasps in images: JSON grasps in original pixels, and a PNG with them drawn.
    Detect {
        /// Images (PNG/JPEG). With the oracle scorer they must sit in a Cornell folder (labels next to them).
        #[arg(required = true)]
        images: Vec<PathBuf>,
        /// Folder for the annotated PNGs.
        #[arg(long, default_value = "out/detect")]
        out: PathBuf,
        /// Write the JSON here instead of stdout.
        #[arg(long, value_name = "FILE")]
        json: Option<PathBuf>,
        #[command(flatten)]
        scorer: ScorerOpts,
        #[command(flatten)]
        overrides: Overrides,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Run detection on every image of a Cornell dataset (or judge external predictions) and report accuracy and speed.
    Eval {
        /// Cornell-layout folder (default: ../shared/datasets/cornell-sample).
        #[arg(long, value_name = "DIR")]
        dataset: Option<PathBuf>,
        /// Judge these predictions (JSON lines, original pixels, best first) instead of running the detector.
        #[arg(long, value_name = "FILE.jsonl")]
        predictions: Option<PathBuf>,
        #[command(flatten)]
        scorer: ScorerOpts,
        #[command(flatten)]
        overrides: Overrides,
        /// Write the JSON report here.
        #[arg(long, value_name = "OUT")]
        json: Option<PathBuf>,
        /// Write annotated images (labels green, top-1 red, other top-k orange) into this folder.
        #[arg(long, value_name = "DIR")]
        annotate: Option<PathBuf>,
        /// Evaluate only held-out fold I of K (with --fold), or every fold with --fold-models.
        #[arg(long, value_name = "K")]
        folds: Option<usize>,
        #[arg(long, value_name = "I", requires = "folds", conflicts_with = "fold_models")]
        fold: Option<usize>,
        /// Cross-validated evaluation with the models `grasp crossval` wrote: fold I's images
        /// are scored by DIR/foldI.gnet, and all folds are pooled into one report. Several
        /// folders, comma-separated: each fold's models as an ensemble (see --model).
        #[arg(long = "fold-models", value_name = "DIR", requires = "folds", value_delimiter = ',')]
        fold_models: Vec<PathBuf>,
        /// With --fold-models: fold I's grasps are moved by DIR/foldI.gnet's refinement head
        /// (see --refiner).
        #[arg(long = "refiner-fold-models", value_name = "DIR", requires = "fold_models")]
        refiner_fold_models: Option<PathBuf>,
        /// Fold kind: object (unseen objects), category (unseen categories: the honest proxy for
        /// new objects) or image.
        #[arg(long, default_value = "object")]
        split: grasp_data::folds::SplitKind,
        /// Seed of the fold assignment.
        #[arg(long = "fold-seed", default_value_t = 0)]
        fold_seed: u64,
        #[command(flatten)]
        engine: eval::EngineOpts,
        #[arg(long)]
        quiet: bool,
    },
    /// Train a GraspingNet checkpoint.
    Train(train_cmd::TrainArgs),
    /// k-fold cross-validation: train on k-1 folds, detect on the held-out one, pool all folds (--folds K, --out DIR).
    Crossval(train_cmd::TrainArgs),
    /// Measure a checkpoint's int8 activation scales on its training images and write them
    /// into it (models trained here carry them already).
    Calibrate(calibrate_cmd::CalibrateArgs),
    /// Print a checkpoint's metadata as JSON (architecture, input channels, training config,
    /// validation figures) without loading its weights.
    Model {
        /// Checkpoint (default: the shipped model).
        #[arg(long, value_name = "FILE")]
        model: Option<PathBuf>,
    },
    /// Write a synthetic Cornell-layout dataset (for tests and demos without the real data).
    Synth {
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        #[arg(long, default_value_t = 24)]
        images: usize,
        #[arg(long, default_value_t = 8)]
        objects: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Start a cell, or this host's part of one (camera-ingest, preprocess, swarm-orchestrator, N
    /// cnn-scorers, over the config's transport) and supervise it until Ctrl-C / SIGTERM.
    Up(run_cmd::UpCmd),
    /// Serve a live cell on public zenoh keys: any camera puts PNG/JPEG frames, any controller
    /// reads their grasps as JSON or queries detect (the in-process detector, on every core).
    Live(live_cmd::LiveArgs),
    /// A running cell's members (role, id, host, pid, incarnation, up since) and its work (the
    /// job, scorers' shares, rate per camera, drops, restarts), read over its transport;
    /// `--expect ROLE` makes it a health check.
    Status(status_cmd::StatusArgs),
    /// Run one batch job through a cell (starting one if none is up): every frame's candidates
    /// and results land in a Parquet run directory; prints the `grasp eval` summary.
    Run(run_cmd::RunArgs),
    /// Search PSO's settings through one cell (grid, random or TPE; resumable): one Parquet run
    /// per trial in SWEEP_DIR/trials/trial=NNNN/, and SWEEP_DIR/trials.parquet with one row per
    /// trial (its settings, accuracy and speed).
    Sweep(sweep_cmd::SweepArgs),
    /// Write RUN_OR_SWEEP_DIR/report/index.html with PNG plots: for a sweep, accuracy over each
    /// setting, a w x c1 heat map and the speed/accuracy Pareto front; for a run, convergence,
    /// score distributions and the worst frames.
    Report(report_cmd::ReportArgs),
    /// The echo peer of `grasp bench transport` (internal).
    #[command(name = "bench-echo", hide = true)]
    BenchEcho {
        #[arg(long)]
        cell: String,
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Benchmarks: patch-extraction throughput, PSO overhead per iteration, CNN scorer throughput.
    Bench(bench::BenchArgs),
}

fn main() {
    grasp_service::allocator::keep_frame_buffers();
    let result = real_main();
    // Every cell session, view and router of the command is dropped by now.
    grasp_transport::before_exit();
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> Result<()> {
    let cli = Cli::parse();
    if matches!(cli.cmd, Cmd::Live(_)) {
        grasp_wire::signals::handle_termination_signals();
        grasp_service::init_logging_at("warn");
    }
    if matches!(cli.cmd, Cmd::Up(_) | Cmd::Run(_) | Cmd::Sweep(_)) {
        // These start cells: Ctrl-C must reach their clean-up, not kill them mid-start.
        grasp_wire::signals::handle_termination_signals();
        // A cell's zenoh router runs in this process: its warnings (a link closed, a peer
        // refused) belong in this command's log, beside its services' own.
        grasp_service::init_logging_at("warn");
    }
    match cli.cmd {
        Cmd::Detect { images, out, json, scorer, overrides, quiet } => {
            let cfg = overrides.resolve()?;
            let scorers = scorer.build()?;
            let doc = eval::detect_images(&images, &cfg, &scorers, &out, quiet)?;
            let text = serde_json::to_string_pretty(&doc)?;
            match json {
                Some(p) => std::fs::write(&p, text + "\n").with_context(|| format!("cannot write {}", p.display()))?,
                None => println!("{text}"),
            }
            Ok(())
        }
        Cmd::Eval {
            dataset,
            predictions,
            scorer,
            overrides,
            json,
            annotate,
            folds,
            fold,
            fold_models,
            refiner_fold_models,
            split,
            fold_seed,
            engine,
            quiet,
        } => {
            let root = defaults::dataset_or_default(dataset)?;
            let ds = grasp_data::Dataset::open(&root)?;
            let cfg = overrides.resolve()?;
            if scorer.refiner.is_some() && !fold_models.is_empty() {
                anyhow::bail!("--refiner takes one model; with --fold-models use --refiner-fold-models DIR");
            }
            let report = match predictions {
                Some(p) => eval::evaluate_predictions(&ds, &p, cfg.pso.top_k)?,
                None => match (folds, fold, fold_models.as_slice()) {
                    (Some(k), None, dirs @ [_, ..]) => grasp_eval::crossval::evaluate_folds(
                        &ds,
                        k,
                        split,
                        fold_seed,
                        (dirs, refiner_fold_models.as_deref()),
                        &cfg,
                        (scorer.precision, scorer.tta),
                        engine,
                        annotate.as_deref(),
                        quiet,
                    )?,
                    (Some(k), Some(i), []) => {
                        let held_out = grasp_eval::crossval::fold_indices(&ds, k, i, split, fold_seed)?.1;
                        eval::evaluate_detector_with(&ds, Some(&held_out), &cfg, &scorer.build()?, engine, annotate.as_deref(), quiet)?
                    }
                    (None, None, []) => eval::evaluate_detector_with(&ds, None, &cfg, &scorer.build()?, engine, annotate.as_deref(), quiet)?,
                    _ => anyhow::bail!("--folds K needs --fold I or --fold-models DIR"),
                },
            };
            print!("{}", report.table());
            if let Some(p) = json {
                report::write_json(&report, &p)?;
            }
            Ok(())
        }
        Cmd::Train(args) => train_cmd::run(args),
        Cmd::Crossval(args) => train_cmd::crossval(args),
        Cmd::Calibrate(args) => calibrate_cmd::run(args),
        Cmd::Model { model } => {
            let path = defaults::model_or_default(model)?;
            println!("{}", serde_json::to_string_pretty(&grasp_model::checkpoint::read_meta(&path)?)?);
            Ok(())
        }
        Cmd::Synth { out, images, objects, seed } => {
            grasp_data::synthetic::generate(&out, &grasp_data::synthetic::SyntheticSpec { images, objects, seed, first_number: 100 })?;
            println!("wrote {images} synthetic images of {objects} objects to {}", out.display());
            Ok(())
        }
        Cmd::Up(args) => run_cmd::up(args),
        Cmd::Live(args) => live_cmd::live(args),
        Cmd::Status(args) => status_cmd::status(args),
        Cmd::Run(args) => run_cmd::run(args),
        Cmd::Sweep(args) => sweep_cmd::sweep(args),
        Cmd::Report(args) => report_cmd::report(args),
        Cmd::Bench(args) => bench::run(args),
        Cmd::BenchEcho { cell, config } => grasp_bench::pipeline::echo(&cell, config.as_deref()),
    }
}
