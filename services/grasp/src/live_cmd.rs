//! `grasp live`: a live cell on the public zenoh keys (see the grasp-live crate), served until
//! Ctrl-C / SIGTERM.

use crate::config::Overrides;
use anyhow::{Context, Result};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct LiveArgs {
    /// The cell's name: its keys are grasp/<cell>/camera/<id>/image, .../grasps and
    /// grasp/<cell>/detect.
    #[arg(long, default_value = "live")]
    cell: String,
    /// zenoh endpoints to listen on for cameras and controllers.
    #[arg(long, value_delimiter = ',', default_value = "tcp/127.0.0.1:7450")]
    listen: Vec<String>,
    /// zenoh endpoints to connect to (a router, other peers).
    #[arg(long, value_delimiter = ',')]
    connect: Vec<String>,
    /// Cameras on keys of their own, e.g. ROS 2 topics through rmw_zenoh (a TOML file of
    /// [[camera]] tables: id, image, depth; see configs/ros2-cameras.toml).
    #[arg(long, value_name = "FILE")]
    cameras: Option<PathBuf>,
    /// Record each served frame's result in this run directory (Parquet, with a camera column);
    /// with --cell-config, the directory the session's run goes in.
    #[arg(long, value_name = "RUN_DIR")]
    record: Option<PathBuf>,
    /// Serve through the scorers of this batch cell (a cell config, e.g. configs/local.toml),
    /// starting it when it is not running: frames are searched by its scorers, a scorer that
    /// dies is replaced while the others take its batches, and the session's run is written in
    /// the --record directory (default out/live). Without it the search runs in this process.
    #[arg(long, value_name = "FILE")]
    cell_config: Option<PathBuf>,
    /// Scorer processes of the cell started for --cell-config (overrides its `scorers`).
    #[arg(long, value_name = "N", requires = "cell_config")]
    scorers: Option<usize>,
    /// Frames in the cell at once with --cell-config (default: one per scorer); the others
    /// wait in their camera's slot, where a newer frame replaces them.
    #[arg(long, value_name = "N", requires = "cell_config")]
    in_flight: Option<usize>,
    /// Record each served frame's image and grasps in this MCAP file (ROS 2 encodings; Foxglove
    /// and ros2 bag replay it).
    #[arg(long, value_name = "FILE.mcap")]
    mcap: Option<PathBuf>,
    /// zenoh users file (user:password lines): only its users connect; camera-<id> may put
    /// only camera <id>'s frames, controller and controller-* may read grasps and query detect.
    #[arg(long, value_name = "FILE")]
    users: Option<PathBuf>,
    #[command(flatten)]
    scorer: crate::ScorerOpts,
    /// Detector settings (configs/live.toml is the latency-minded choice).
    #[command(flatten)]
    overrides: Overrides,
}

pub fn live(a: LiveArgs) -> Result<()> {
    let cfg = a.overrides.resolve()?;
    let scorers = a.scorer.build()?;
    let cameras = a.cameras.as_deref().map(grasp_live::cameras::load).transpose().map_err(anyhow::Error::msg)?.unwrap_or_default();
    let needs_depth = scorers.input().needs_depth();
    let (detector, record): (Box<dyn grasp_live::detector::Detector>, _) = match &a.cell_config {
        None => (Box::new(grasp_live::detector::InProcess::new(&cfg, &scorers)), a.record.clone()),
        Some(path) => {
            let cell = grasp_cell::cell_config(Some(path), None, a.scorers)?;
            let model = scorers.model_path().context("--cell-config needs the CNN: the cell's scorers run a model")?.to_path_buf();
            let runs = a.record.clone().unwrap_or_else(|| PathBuf::from("out/live"));
            let o = grasp_live::through_cell::CellOptions {
                in_flight: a.in_flight.unwrap_or(cell.scorers.max(1)),
                log: runs.join(format!("cell-{}.log", cell.cell)),
                cfg: cell,
                config_path: Some(path.clone()),
                model,
                runs,
                revision: crate::defaults::REVISION.to_string(),
            };
            std::fs::create_dir_all(&o.runs).with_context(|| format!("cannot create {}", o.runs.display()))?;
            let through = grasp_live::through_cell::ThroughCell::open(&o, &cfg, scorers.input())?;
            eprintln!("live cell {:?}: searching through cell {:?}, its run in {}", a.cell, o.cfg.cell, through.run_dir().display());
            // The cell's run is the session's record.
            (Box::new(through), None)
        }
    };
    let opts = grasp_live::service::LiveOptions {
        cell: a.cell.clone(),
        listen: a.listen.clone(),
        connect: a.connect,
        cameras,
        record,
        mcap: a.mcap,
        users: a.users,
    };
    grasp_live::service::serve(&opts, &cfg, needs_depth, detector, grasp_wire::signals::interrupted, || {
        eprintln!(
            "live cell {:?} on {}: cameras put to grasp/{}/camera/<id>/image, grasps on .../grasps, queries to grasp/{}/detect; Ctrl-C stops it",
            a.cell,
            a.listen.join(", "),
            a.cell,
            a.cell
        );
    })?;
    eprintln!("live cell {:?}: stopped", a.cell);
    Ok(())
}
