//! The default dataset: the Cornell sample handed to the project beside the repository.

use std::path::PathBuf;

/// `../shared/datasets/cornell-sample` next to the repository (found from the current
/// directory or from where the binary was built), if it exists.
pub fn default_dataset() -> Option<PathBuf> {
    let rel = "../shared/datasets/cornell-sample";
    let built = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel);
    [PathBuf::from(rel), built].into_iter().find(|p| p.is_dir())
}

pub fn dataset_or_default(given: Option<PathBuf>) -> anyhow::Result<PathBuf> {
    given.or_else(default_dataset).ok_or_else(|| {
        anyhow::anyhow!("no --dataset given and the default ../shared/datasets/cornell-sample does not exist (use `grasp synth --out DIR` for synthetic data)")
    })
}
