//! What a run's and a sweep's report pages share: the page with its pictures, and how figures
//! print on it.

use crate::html::Page;
use anyhow::Result;
use std::path::{Path, PathBuf};

/// The pictures written so far and the page that shows them.
pub struct Report {
    pub dir: PathBuf,
    pub page: Page,
    pub pngs: Vec<PathBuf>,
}

impl Report {
    /// Writes `img` as `name` and shows it on the page with `caption`.
    pub fn picture(&mut self, name: &str, img: Result<grasp_core::RgbImage, String>, caption: &str) -> Result<()> {
        let img = img.map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
        let path = self.dir.join(name);
        grasp_data::image_io::save_png(&img, &path)?;
        self.page.image(name, caption);
        self.pngs.push(path);
        Ok(())
    }
}

/// `x` as a percentage, or "-".
pub fn pct(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{:.1}%", 100.0 * v))
}

/// The directory's run.json, when the run ended.
pub fn summary(dir: &Path) -> Option<grasp_core::outcome::RunSummary> {
    let text = std::fs::read_to_string(dir.join(grasp_store::SUMMARY_FILE)).ok()?;
    serde_json::from_str(&text).ok()
}
