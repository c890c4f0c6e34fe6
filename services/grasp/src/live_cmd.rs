//! `grasp live`: a live cell on the public zenoh keys (see the grasp-live crate), served until
//! Ctrl-C / SIGTERM.

use crate::config::Overrides;
use anyhow::Result;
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
    /// Record each served frame's result in this run directory (Parquet, with a camera column).
    #[arg(long, value_name = "RUN_DIR")]
    record: Option<PathBuf>,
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
    let opts = grasp_live::service::LiveOptions {
        cell: a.cell.clone(),
        listen: a.listen.clone(),
        connect: a.connect,
        cameras,
        record: a.record,
        mcap: a.mcap,
        users: a.users,
    };
    grasp_live::service::serve(&opts, &cfg, &scorers, grasp_wire::signals::interrupted, || {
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
