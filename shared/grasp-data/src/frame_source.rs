//! What a camera-ingest replays: a Cornell-layout dataset (images with labels and backgrounds)
//! or a plain folder of PNG images (no labels), in a stable order.

use crate::dataset::{Dataset, LoadedSample};
use crate::error::DataError;
use std::path::{Path, PathBuf};

/// One frame to replay.
#[derive(Debug, Clone)]
pub struct FrameItem {
    pub id: String,
    pub path: PathBuf,
    cornell: Option<crate::dataset::Sample>,
}

impl FrameItem {
    /// Decodes the image (and, for Cornell samples, reads its labels and background).
    pub fn load(&self) -> Result<LoadedSample, DataError> {
        self.load_with(&crate::dataset::BackgroundCache::default())
    }

    /// [`FrameItem::load`] with backgrounds decoded once per `cache`.
    pub fn load_with(&self, cache: &crate::dataset::BackgroundCache) -> Result<LoadedSample, DataError> {
        self.load_rgbd(cache, false)
    }

    /// [`FrameItem::load_with`], and the depth map when `depth`: Cornell samples read their
    /// `d.tiff`; a plain PNG has none, which is an error naming it.
    pub fn load_rgbd(&self, cache: &crate::dataset::BackgroundCache, depth: bool) -> Result<LoadedSample, DataError> {
        match &self.cornell {
            Some(s) => s.load_rgbd(cache, depth),
            None if depth => {
                Err(DataError::file(&self.path, "the model reads depth but a plain PNG has no depth map (use a Cornell layout with pcdNNNNd.tiff)"))
            }
            None => Ok(LoadedSample {
                id: self.id.clone(),
                image: crate::image_io::load_rgb(&self.path)?,
                positives: Vec::new(),
                negatives: Vec::new(),
                background: None,
                depth: None,
            }),
        }
    }
}

/// The frames of a folder: Cornell samples when there are any, else every `*.png` in it.
pub fn frames_in(root: &Path) -> Result<Vec<FrameItem>, DataError> {
    if !root.is_dir() {
        return Err(DataError::file(root, "frame source folder does not exist"));
    }
    if let Ok(ds) = Dataset::open(root) {
        return Ok(ds.samples.into_iter().map(|s| FrameItem { id: s.id.clone(), path: s.image.clone(), cornell: Some(s) }).collect());
    }
    let mut items = Vec::new();
    for entry in std::fs::read_dir(root).map_err(|e| DataError::io(root, e))? {
        let path = entry.map_err(|e| DataError::io(root, e))?.path();
        if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) && path.is_file() {
            let id = path.file_stem().map_or_else(String::new, |s| s.to_string_lossy().to_string());
            items.push(FrameItem { id, path, cornell: None });
        }
    }
    if items.is_empty() {
        return Err(DataError::file(root, "no Cornell images and no *.png files in this folder"));
    }
    items.sort_by(|a, b| a.id.cmp(&b.id));
    Ok(items)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_folders_replay_their_pngs_and_empty_folders_are_errors() {
        let d = std::env::temp_dir().join(format!("grasp-frames-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        assert!(frames_in(&d).unwrap_err().to_string().contains("no Cornell images"));
        let img = grasp_core::RgbImage::new(8, 6);
        crate::image_io::save_png(&img, &d.join("b.png")).unwrap();
        crate::image_io::save_png(&img, &d.join("a.png")).unwrap();
        std::fs::write(d.join("notes.txt"), "x").unwrap();
        let f = frames_in(&d).unwrap();
        assert_eq!(f.iter().map(|f| f.id.as_str()).collect::<Vec<_>>(), ["a", "b"]);
        let s = f[0].load().unwrap();
        assert_eq!((s.image.width, s.image.height, s.positives.len()), (8, 6, 0));
        std::fs::remove_dir_all(&d).unwrap();
    }
}
