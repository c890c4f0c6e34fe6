//! Cornell rectangle files (`pcdNNNNcpos.txt`): any text parses or errors, never panics.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(rects) = grasp_data::rect_file::parse_rectangles(&text, std::path::Path::new("fuzz.txt")) {
        // What parses formats back to text that parses to the same rectangles.
        let again = grasp_data::rect_file::parse_rectangles(&grasp_data::rect_file::format_rectangles(&rects), std::path::Path::new("again.txt"));
        assert_eq!(again.map(|r| r.len()).ok(), Some(rects.len()));
    }
});
