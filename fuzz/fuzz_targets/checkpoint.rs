//! Checkpoint files: the container (magic, lengths, checksum) and the metadata JSON it holds.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok((meta, weights)) = grasp_data::container::split(data) {
        assert!(meta.len() + weights.len() <= data.len());
        let _ = serde_json::from_slice::<serde_json::Value>(meta);
    }
    if let Ok(meta) = grasp_data::container::meta_only(data) {
        assert!(meta.len() <= data.len());
    }
});
