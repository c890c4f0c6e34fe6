//! One checkpoint file: magic and version, the metadata as JSON, the weights as a libtorch
//! tensor archive, and a checksum of both so a truncated or corrupted file is rejected with a
//! clear error instead of loading garbage.
//!
//! The byte layout is [`grasp_data::container`]'s.

use crate::arch::{ModelSpec, Net};
use crate::net::{GraspNet, ModelMeta};
use grasp_data::container::{self, ContainerError};
use std::io::Cursor;
use std::path::{Path, PathBuf};
use tch::{Device, Tensor, nn};

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{}: {msg}", path.display())]
    Io { path: PathBuf, msg: String },
    #[error("{}: not a GraspNet checkpoint ({msg})", path.display())]
    Format { path: PathBuf, msg: String },
    #[error("{}: checkpoint is corrupt ({msg})", path.display())]
    Corrupt { path: PathBuf, msg: String },
    #[error("{}: checkpoint holds architecture {found}, expected {expected}", path.display())]
    Architecture { path: PathBuf, found: String, expected: String },
}

pub fn save(net: &GraspNet, path: &Path) -> Result<(), CheckpointError> {
    let io = |e: String| CheckpointError::Io { path: path.to_path_buf(), msg: e };
    let meta = serde_json::to_vec_pretty(&net.meta).map_err(|e| io(e.to_string()))?;
    let mut named: Vec<(String, Tensor)> = net.vs.variables().into_iter().map(|(k, v)| (k, v.to_device(Device::Cpu))).collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    let mut weights = Vec::new();
    Tensor::save_multi_to_stream(&named, &mut weights).map_err(|e| io(e.to_string()))?;
    let out = container::encode(&meta, &weights);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| io(e.to_string()))?;
    }
    // Write then rename: a crash never leaves a half-written checkpoint under the real name.
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, &out).map_err(|e| io(e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| io(e.to_string()))
}

/// The metadata of a checkpoint without its weights (what a cell's head needs to know about the
/// model its scorers run: e.g. whether frames must carry depth). No checksum: the scorers
/// verify the whole file when they load it.
pub fn read_meta(path: &Path) -> Result<ModelMeta, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|e| CheckpointError::Io { path: path.to_path_buf(), msg: e.to_string() })?;
    meta_of(&bytes, path)
}

/// [`read_meta`] of a checkpoint already in memory (`path` names it in errors).
pub fn meta_of(bytes: &[u8], path: &Path) -> Result<ModelMeta, CheckpointError> {
    let meta = container::meta_only(bytes).map_err(|e| container_error(path, e))?;
    serde_json::from_slice(meta).map_err(|e| CheckpointError::Format { path: path.to_path_buf(), msg: format!("metadata: {e}") })
}

fn container_error(path: &Path, e: ContainerError) -> CheckpointError {
    match e {
        ContainerError::Format(msg) => CheckpointError::Format { path: path.to_path_buf(), msg },
        ContainerError::Corrupt(msg) => CheckpointError::Corrupt { path: path.to_path_buf(), msg },
    }
}

pub fn load(path: &Path, device: Device) -> Result<GraspNet, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|e| CheckpointError::Io { path: path.to_path_buf(), msg: e.to_string() })?;
    let corrupt = |m: String| CheckpointError::Corrupt { path: path.to_path_buf(), msg: m };
    let (meta, weights) = container::split(&bytes).map_err(|e| container_error(path, e))?;
    let meta: ModelMeta = serde_json::from_slice(meta).map_err(|e| corrupt(format!("metadata: {e}")))?;
    let tensors = Tensor::load_multi_from_stream(Cursor::new(weights)).map_err(|e| corrupt(format!("weights: {e}")))?;
    let vs = nn::VarStore::new(device);
    let net = Net::new(&vs.root(), &meta.spec);
    let arch_err = |m: String| CheckpointError::Architecture { path: path.to_path_buf(), found: m, expected: format!("{:?}", meta.spec) };
    let stored: std::collections::HashMap<String, Tensor> = tensors.into_iter().collect();
    let vars = vs.variables();
    if stored.len() != vars.len() {
        return Err(arch_err(format!("{} tensors for {} variables", stored.len(), vars.len())));
    }
    tch::no_grad(|| -> Result<(), CheckpointError> {
        for (name, mut var) in vars {
            let src = stored.get(&name).ok_or_else(|| arch_err(format!("no tensor {name:?}")))?;
            if src.size() != var.size() {
                return Err(arch_err(format!("tensor {name:?} has shape {:?}, the network needs {:?}", src.size(), var.size())));
            }
            var.copy_(src);
        }
        Ok(())
    })?;
    Ok(GraspNet::from_parts(vs, net, meta))
}

/// A network's checkpoint files: here, beside the format, so that the network itself knows
/// nothing of files.
impl GraspNet {
    /// Loads a checkpoint onto CUDA when available, else the CPU.
    pub fn load(path: &Path) -> Result<Self, CheckpointError> {
        load(path, Device::cuda_if_available())
    }

    /// Loads a checkpoint and insists on its architecture.
    pub fn load_expecting(path: &Path, spec: &ModelSpec) -> Result<Self, CheckpointError> {
        let net = Self::load(path)?;
        if &net.meta.spec != spec {
            return Err(CheckpointError::Architecture {
                path: path.to_path_buf(),
                found: format!("{:?}", net.meta.spec),
                expected: format!("{spec:?}"),
            });
        }
        Ok(net)
    }

    pub fn save(&self, path: &Path) -> Result<(), CheckpointError> {
        save(self, path)
    }
}
