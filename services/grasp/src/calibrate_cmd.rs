//! `grasp calibrate`: measures a model's int8 activation scales on its training images and
//! writes them into the checkpoint, for models trained before training did so itself.

use crate::config::Overrides;
use anyhow::{Context, Result};
use grasp_data::Dataset;
use grasp_model::GraspNet;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct CalibrateArgs {
    /// Checkpoint to calibrate (default: the shipped model).
    #[arg(long, value_name = "FILE")]
    model: Option<PathBuf>,
    /// Where to write the calibrated checkpoint (default: over --model).
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Cornell-layout folder with the model's training images (default:
    /// ../shared/datasets/cornell-sample). The images the checkpoint lists as its training
    /// images are used; every image of the folder where it lists none.
    #[arg(long, value_name = "DIR")]
    dataset: Option<PathBuf>,
    /// Seed of the calibration swarms and of the particles kept.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Detector settings (crop centre, the search that proposes the calibration particles).
    #[command(flatten)]
    overrides: Overrides,
}

pub fn run(a: CalibrateArgs) -> Result<()> {
    let model = crate::defaults::model_or_default(a.model)?;
    let mut net = GraspNet::load(&model)?;
    let ds = Dataset::open(&crate::defaults::dataset_or_default(a.dataset)?)?;
    let det = a.overrides.resolve()?;
    let listed: Vec<String> =
        net.meta.training["train_images"].as_array().map(|v| v.iter().filter_map(|s| s.as_str().map(String::from)).collect()).unwrap_or_default();
    let idx: Vec<usize> = match listed.is_empty() {
        true => (0..ds.samples.len()).collect(),
        false => {
            let idx: Vec<usize> = (0..ds.samples.len()).filter(|&i| listed.contains(&ds.samples[i].id)).collect();
            anyhow::ensure!(
                idx.len() == listed.len(),
                "{} lists {} training images; {} of them are in {}",
                model.display(),
                listed.len(),
                idx.len(),
                ds.root.display()
            );
            idx
        }
    };
    let images = grasp_eval::crossval::load_train_images(&ds, &idx, &det, net.meta.spec.input)?;
    anyhow::ensure!(!images.is_empty(), "no images could be loaded from {}", ds.root.display());
    let c = grasp_model::calibrate::calibrate_on(&net, &images, &det.pso, a.seed).map_err(|e| anyhow::anyhow!("{}: {e}", model.display()))?;
    let scales: Vec<String> = c.output_scales.iter().map(|s| format!("{s:.4}")).collect();
    let (patches, n) = (c.patches, c.images);
    net.set_int8_calibration(c).map_err(anyhow::Error::msg).with_context(|| format!("the int8 network of {} does not build", model.display()))?;
    let out = a.out.unwrap_or(model);
    net.save(&out)?;
    println!("wrote {}: int8 scales [{}] from {patches} patches of {n} images", out.display(), scales.join(", "));
    Ok(())
}
