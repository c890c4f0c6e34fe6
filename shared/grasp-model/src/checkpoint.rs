//! One checkpoint file: magic and version, the metadata as JSON, the weights as a libtorch
//! tensor archive, and a checksum of both so a truncated or corrupted file is rejected with a
//! clear error instead of loading garbage.
//!
//! Layout: `GRASPNET` `\x01` | u64 LE meta length | meta JSON | u64 LE weights length |
//! weights | u64 LE FNV-1a of meta and weights.

use crate::arch::Net;
use crate::net::{GraspNet, ModelMeta};
use std::io::Cursor;
use std::path::{Path, PathBuf};
use tch::{Device, Tensor, nn};

const MAGIC: &[u8; 9] = b"GRASPNET\x01";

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

fn fnv(parts: &[&[u8]]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for p in parts {
        for &b in *p {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01B3);
        }
    }
    h
}

pub fn save(net: &GraspNet, path: &Path) -> Result<(), CheckpointError> {
    let io = |e: String| CheckpointError::Io { path: path.to_path_buf(), msg: e };
    let meta = serde_json::to_vec_pretty(&net.meta).map_err(|e| io(e.to_string()))?;
    let mut named: Vec<(String, Tensor)> = net.vs.variables().into_iter().map(|(k, v)| (k, v.to_device(Device::Cpu))).collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    let mut weights = Vec::new();
    Tensor::save_multi_to_stream(&named, &mut weights).map_err(|e| io(e.to_string()))?;
    let mut out = Vec::with_capacity(meta.len() + weights.len() + 40);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(meta.len() as u64).to_le_bytes());
    out.extend_from_slice(&meta);
    out.extend_from_slice(&(weights.len() as u64).to_le_bytes());
    out.extend_from_slice(&weights);
    out.extend_from_slice(&fnv(&[&meta, &weights]).to_le_bytes());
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
    let format = |m: String| CheckpointError::Format { path: path.to_path_buf(), msg: m };
    if bytes.len() < MAGIC.len() + 8 || &bytes[..MAGIC.len()] != MAGIC {
        return Err(format("missing GRASPNET header".into()));
    }
    let len = u64::from_le_bytes(bytes[MAGIC.len()..MAGIC.len() + 8].try_into().expect("8 bytes"));
    let start = MAGIC.len() + 8;
    let meta = usize::try_from(len)
        .ok()
        .and_then(|n| bytes.get(start..start.checked_add(n)?))
        .ok_or_else(|| format(format!("metadata of {len} bytes overruns the file")))?;
    serde_json::from_slice(meta).map_err(|e| format(format!("metadata: {e}")))
}

pub fn load(path: &Path, device: Device) -> Result<GraspNet, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|e| CheckpointError::Io { path: path.to_path_buf(), msg: e.to_string() })?;
    let format = |m: &str| CheckpointError::Format { path: path.to_path_buf(), msg: m.to_string() };
    let corrupt = |m: String| CheckpointError::Corrupt { path: path.to_path_buf(), msg: m };
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(format("missing GRASPNET header"));
    }
    let mut at = MAGIC.len();
    let mut take = |n: usize, what: &str| -> Result<&[u8], CheckpointError> {
        let end =
            at.checked_add(n).filter(|&e| e <= bytes.len()).ok_or_else(|| corrupt(format!("truncated in {what}: file has {} bytes", bytes.len())))?;
        let s = &bytes[at..end];
        at = end;
        Ok(s)
    };
    let len = |b: &[u8]| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize;
    let meta_len = len(take(8, "header")?);
    let meta = take(meta_len, "metadata")?;
    let w_len = len(take(8, "header")?);
    let weights = take(w_len, "weights")?;
    let sum = u64::from_le_bytes(take(8, "checksum")?.try_into().expect("8 bytes"));
    if sum != fnv(&[meta, weights]) {
        return Err(corrupt("checksum mismatch".into()));
    }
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
