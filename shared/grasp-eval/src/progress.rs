//! A progress bar for multi-image work (hidden with `quiet`, or when there is nothing to show).

use indicatif::{ProgressBar, ProgressStyle};

pub fn bar(len: u64, what: &str, quiet: bool) -> ProgressBar {
    if quiet || len <= 1 {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template(&format!("{what} [{{elapsed_precise}}] {{bar:32}} {{pos}}/{{len}} {{per_sec}} eta {{eta}} {{msg}}"))
            .expect("valid template"),
    );
    pb
}
