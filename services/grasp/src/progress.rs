//! Progress bars for multi-image work (hidden with --quiet or when there is nothing to show).

use grasp_core::outcome::FrameOutcome;
pub use grasp_eval::progress::bar;
use indicatif::ProgressBar;

/// A run followed on a progress bar: one step per frame, failed frames as warnings above it.
pub struct RunBar(pub ProgressBar);

impl RunBar {
    pub fn new(frames: u64, quiet: bool) -> Self {
        RunBar(bar(frames, "run", quiet))
    }
}

impl grasp_cell::RunProgress for RunBar {
    fn frame(&self, o: &FrameOutcome) {
        self.0.set_message(o.image.clone());
        if let Some(e) = &o.error {
            self.0.suspend(|| eprintln!("warning: {} ({}): {e}", o.image, o.path));
        }
        self.0.inc(1);
    }

    fn finished(&self) {
        self.0.finish_and_clear();
    }
}
