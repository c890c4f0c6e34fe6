//! Depth TIFFs (`pcdNNNNd.tiff`): any bytes parse or error; no allocation beyond the file's size.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(d) = grasp_data::depth::parse_depth(data) {
        assert_eq!(d.data.len(), d.width * d.height);
        assert!(d.data.len() * 4 <= data.len());
    }
});
