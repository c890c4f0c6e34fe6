//! The byte layout of a GraspNet checkpoint file, without the tensors' meaning (grasp-model
//! builds the network from it): `GRASPNET` `\x01` | u64 LE meta length | meta JSON | u64 LE
//! weights length | weights | u64 LE FNV-1a of meta and weights. Pure bytes, so the format's
//! parser is tested and fuzzed without libtorch.

pub const MAGIC: &[u8; 9] = b"GRASPNET\x01";

/// What is wrong with a file that claims to be a checkpoint.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ContainerError {
    /// Not a checkpoint at all (no magic).
    Format(String),
    /// A checkpoint, but truncated or corrupted.
    Corrupt(String),
}

/// FNV-1a over `parts` in order.
pub fn checksum(parts: &[&[u8]]) -> u64 {
    parts.iter().fold(grasp_core::rng::FNV1A64_START, |h, p| grasp_core::rng::fnv1a64_continue(h, p))
}

/// The file's bytes for `meta` and `weights`.
pub fn encode(meta: &[u8], weights: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(meta.len() + weights.len() + 40);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(meta.len() as u64).to_le_bytes());
    out.extend_from_slice(meta);
    out.extend_from_slice(&(weights.len() as u64).to_le_bytes());
    out.extend_from_slice(weights);
    out.extend_from_slice(&checksum(&[meta, weights]).to_le_bytes());
    out
}

/// The metadata and weights sections of a checkpoint file, checksum verified. Every length is
/// checked against the file before it is used; nothing is allocated.
pub fn split(bytes: &[u8]) -> Result<(&[u8], &[u8]), ContainerError> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(ContainerError::Format("missing GRASPNET header".into()));
    }
    let mut at = MAGIC.len();
    let mut take = |n: u64, what: &str| -> Result<&[u8], ContainerError> {
        let end = usize::try_from(n)
            .ok()
            .and_then(|n| at.checked_add(n))
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| ContainerError::Corrupt(format!("truncated in {what}: file has {} bytes", bytes.len())))?;
        let s = &bytes[at..end];
        at = end;
        Ok(s)
    };
    let len = |b: &[u8]| u64::from_le_bytes(b.try_into().expect("8 bytes"));
    let meta_len = len(take(8, "header")?);
    let meta = take(meta_len, "metadata")?;
    let w_len = len(take(8, "header")?);
    let weights = take(w_len, "weights")?;
    let sum = len(take(8, "checksum")?);
    if sum != checksum(&[meta, weights]) {
        return Err(ContainerError::Corrupt("checksum mismatch".into()));
    }
    Ok((meta, weights))
}

/// The metadata section alone (no checksum: for a quick look at a file another process will
/// verify when it loads it).
pub fn meta_only(bytes: &[u8]) -> Result<&[u8], ContainerError> {
    if bytes.len() < MAGIC.len() + 8 || &bytes[..MAGIC.len()] != MAGIC {
        return Err(ContainerError::Format("missing GRASPNET header".into()));
    }
    let len = u64::from_le_bytes(bytes[MAGIC.len()..MAGIC.len() + 8].try_into().expect("8 bytes"));
    let start = MAGIC.len() + 8;
    usize::try_from(len)
        .ok()
        .and_then(|n| bytes.get(start..start.checked_add(n)?))
        .ok_or_else(|| ContainerError::Format(format!("metadata of {len} bytes overruns the file")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sections_round_trip_and_damage_is_named() {
        let f = encode(b"{\"a\":1}", b"WEIGHTS");
        assert_eq!(split(&f).unwrap(), (&b"{\"a\":1}"[..], &b"WEIGHTS"[..]));
        assert_eq!(meta_only(&f).unwrap(), b"{\"a\":1}");
        assert!(matches!(split(b"PNG...."), Err(ContainerError::Format(_))));
        let mut bad = f.clone();
        *bad.last_mut().unwrap() ^= 1;
        assert_eq!(split(&bad), Err(ContainerError::Corrupt("checksum mismatch".into())));
        assert!(matches!(split(&f[..f.len() - 3]), Err(ContainerError::Corrupt(m)) if m.contains("truncated")));
        // A length of u64::MAX is refused, not added.
        let mut huge = f.clone();
        huge[9..17].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(split(&huge).is_err() && meta_only(&huge).is_err());
    }
}
