//! Default inputs found beside the repository: the Cornell sample handed to the project and
//! the shipped model. Each is looked up relative to the current directory first, then to the
//! repository the binary was built from, so the commands work from the repo root and from
//! anywhere else on the machine that built them.

use std::path::PathBuf;

pub const DEFAULT_DATASET: &str = "../shared/datasets/cornell-sample";
pub const DEFAULT_MODEL: &str = "models/graspnet-default.gnet";

/// `rel` (relative to the repository root) where it exists.
fn beside_repo(rel: &str) -> Option<PathBuf> {
    let built = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel);
    [PathBuf::from(rel), built].into_iter().find(|p| p.exists()).map(|p| std::fs::canonicalize(&p).unwrap_or(p))
}

pub fn default_model() -> Option<PathBuf> {
    beside_repo(DEFAULT_MODEL).filter(|p| p.is_file())
}

/// `given`, else the shipped model; an error when neither exists.
pub fn model_or_default(given: Option<PathBuf>) -> anyhow::Result<PathBuf> {
    given.or_else(default_model).ok_or_else(|| anyhow::anyhow!("no --model given and {DEFAULT_MODEL} does not exist"))
}

pub fn dataset_or_default(given: Option<PathBuf>) -> anyhow::Result<PathBuf> {
    given.or_else(|| beside_repo(DEFAULT_DATASET).filter(|p| p.is_dir())).ok_or_else(|| {
        anyhow::anyhow!("no --dataset given and the default {DEFAULT_DATASET} does not exist (use `grasp synth --out DIR` for synthetic data)")
    })
}

/// This build's git revision (build.rs), which every job records; "unknown" outside a checkout.
pub const REVISION: &str = match option_env!("GRASP_REVISION") {
    Some(r) => r,
    None => "unknown",
};
