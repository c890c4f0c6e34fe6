//! The shipped default model.

use std::path::PathBuf;

pub const DEFAULT_MODEL: &str = "models/graspnet-default.gnet";

/// `models/graspnet-default.gnet` in the current directory or in the repository the binary
/// was built from.
pub fn default_model() -> Option<PathBuf> {
    let built = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(DEFAULT_MODEL);
    [PathBuf::from(DEFAULT_MODEL), built].into_iter().find(|p| p.is_file())
}
