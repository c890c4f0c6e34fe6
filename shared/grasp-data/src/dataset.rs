//! The Cornell folder layout: `pcdNNNNr.png` with `pcdNNNNcpos.txt` / `pcdNNNNcneg.txt`, in one
//! folder or in numbered sub-folders (`01/`, `02/`, ...), optional `backgrounds/pcdbNNNNr.png`
//! and `meta/cgd_objects.txt`.

use crate::error::DataError;
use crate::image_io::load_rgb;
use crate::objects::{ObjectInfo, ObjectMap};
use crate::rect_file::read_rectangles;
use grasp_core::{Rectangle, RgbImage};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// One image of the dataset (paths only; [`Sample::load`] reads it).
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// `pcdNNNN`.
    pub id: String,
    pub number: u32,
    pub image: PathBuf,
    pub positives: PathBuf,
    pub negatives: PathBuf,
    pub object: Option<ObjectInfo>,
    pub background: Option<PathBuf>,
    /// `pcdNNNNd.tiff` beside the image, when there is one (read on demand: RGB models never
    /// pay for it).
    pub depth: Option<PathBuf>,
}

/// A sample read into memory.
#[derive(Debug, Clone)]
pub struct LoadedSample {
    pub id: String,
    pub image: RgbImage,
    pub positives: Vec<Rectangle>,
    pub negatives: Vec<Rectangle>,
    /// Shared: a Cornell folder has a few backgrounds for many images.
    pub background: Option<Arc<RgbImage>>,
    /// Read only when asked for ([`Sample::load_rgbd`]): RGB models never pay for it.
    pub depth: Option<grasp_core::DepthMap>,
}

/// Decoded backgrounds by path. Cornell's 885 images share 16 backgrounds, so a sweep over the
/// dataset decodes each once instead of once per image (a PNG decode is ~3 ms).
#[derive(Debug, Default)]
pub struct BackgroundCache {
    decoded: Mutex<HashMap<PathBuf, Arc<RgbImage>>>,
}

impl BackgroundCache {
    pub fn get(&self, path: &Path) -> Result<Arc<RgbImage>, DataError> {
        if let Some(b) = self.decoded.lock().expect("no panic while holding the cache").get(path) {
            return Ok(Arc::clone(b));
        }
        // Decoded outside the lock: two workers may both decode a new background once.
        let b = Arc::new(load_rgb(path)?);
        self.decoded.lock().expect("no panic while holding the cache").insert(path.to_path_buf(), Arc::clone(&b));
        Ok(b)
    }
}

impl Sample {
    /// Reads the image, the rectangle files and the background. A missing or empty negatives
    /// file means no negatives; a missing positives file is an error.
    pub fn load(&self) -> Result<LoadedSample, DataError> {
        self.load_with(&BackgroundCache::default())
    }

    /// The depth map registered to the image; an error names the image when it has none.
    pub fn load_depth(&self) -> Result<grasp_core::DepthMap, DataError> {
        match &self.depth {
            Some(p) => crate::depth::read_depth(p),
            None => Err(DataError::file(&self.image, format!("{} has no depth map ({}d.tiff beside it)", self.id, self.id))),
        }
    }

    /// [`Sample::load`] with backgrounds from (and into) `cache`.
    pub fn load_with(&self, cache: &BackgroundCache) -> Result<LoadedSample, DataError> {
        self.load_rgbd(cache, false)
    }

    /// [`Sample::load_with`], and the depth map when `depth` (an error names the image when it
    /// has none).
    pub fn load_rgbd(&self, cache: &BackgroundCache, depth: bool) -> Result<LoadedSample, DataError> {
        // The depth TIFF (1.2 MB for a Cornell frame) decodes on a second thread while the PNG
        // does: a single-image search waits for both before it starts.
        let (image, depth) = std::thread::scope(|s| {
            let depth = depth.then(|| s.spawn(|| self.load_depth()));
            (load_rgb(&self.image), depth.map(|d| d.join().expect("depth decoding does not panic")))
        });
        let image = image?;
        let depth = depth.transpose()?;
        let positives = read_rectangles(&self.positives)?;
        let negatives = if self.negatives.exists() { read_rectangles(&self.negatives)? } else { Vec::new() };
        let background = match &self.background {
            Some(p) => Some(cache.get(p)?).filter(|b| b.width == image.width && b.height == image.height),
            None => None,
        };
        Ok(LoadedSample { id: self.id.clone(), image, positives, negatives, background, depth })
    }
}

/// A Cornell-layout dataset folder.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    /// Sorted by id.
    pub samples: Vec<Sample>,
    pub objects: ObjectMap,
}

fn image_number(name: &str) -> Option<u32> {
    let digits = name.strip_prefix("pcd")?.strip_suffix("r.png")?;
    (digits.len() == 4 && digits.bytes().all(|b| b.is_ascii_digit())).then(|| digits.parse().ok())?
}

impl Dataset {
    /// Scans `root` and its numbered sub-folders for `pcdNNNNr.png`.
    pub fn open(root: &Path) -> Result<Self, DataError> {
        if !root.is_dir() {
            return Err(DataError::file(root, "dataset folder does not exist"));
        }
        let objects = ["meta/cgd_objects.txt", "cgd_objects.txt"]
            .iter()
            .map(|p| root.join(p))
            .find(|p| p.is_file())
            .map(|p| ObjectMap::read(&p))
            .transpose()?
            .unwrap_or_default();
        let mut dirs = vec![root.to_path_buf()];
        for entry in std::fs::read_dir(root).map_err(|e| DataError::io(root, e))? {
            let entry = entry.map_err(|e| DataError::io(root, e))?;
            let name = entry.file_name().to_string_lossy().to_string();
            if entry.path().is_dir() && !name.is_empty() && name.bytes().all(|b| b.is_ascii_digit()) {
                dirs.push(entry.path());
            }
        }
        let mut samples = Vec::new();
        for dir in &dirs {
            for entry in std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))? {
                let entry = entry.map_err(|e| DataError::io(dir, e))?;
                let name = entry.file_name().to_string_lossy().to_string();
                let Some(number) = image_number(&name) else { continue };
                let id = format!("pcd{number:04}");
                let object = objects.by_image.get(&number).cloned();
                let background = object.as_ref().and_then(|o| {
                    let f = o.background_file();
                    [root.join("backgrounds").join(&f), root.join(&f), dir.join(&f), dir.join("backgrounds").join(&f)]
                        .into_iter()
                        .find(|p| p.is_file())
                });
                samples.push(Sample {
                    image: entry.path(),
                    positives: dir.join(format!("{id}cpos.txt")),
                    negatives: dir.join(format!("{id}cneg.txt")),
                    depth: Some(dir.join(format!("{id}d.tiff"))).filter(|p| p.is_file()),
                    id,
                    number,
                    object,
                    background,
                });
            }
        }
        if samples.is_empty() {
            return Err(DataError::file(root, "no Cornell images (pcdNNNNr.png) found here or in numbered sub-folders"));
        }
        samples.sort_by(|a, b| a.id.cmp(&b.id));
        Ok(Self { root: root.to_path_buf(), samples, objects })
    }

    pub fn get(&self, id: &str) -> Option<&Sample> {
        self.samples.iter().find(|s| s.id == id)
    }

    /// A short fingerprint of the dataset's sample set (ids + file sizes), for checkpoints and
    /// run metadata.
    pub fn fingerprint(&self) -> String {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for s in &self.samples {
            let size = |p: &Path| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
            for b in s.id.bytes().chain(size(&s.image).to_le_bytes()).chain(size(&s.positives).to_le_bytes()) {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0000_0100_0000_01B3);
            }
        }
        format!("{}x{:016x}", self.samples.len(), h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_names() {
        assert_eq!(image_number("pcd0100r.png"), Some(100));
        assert_eq!(image_number("pcdb0013r.png"), None);
        assert_eq!(image_number("pcd0100d.tiff"), None);
        assert_eq!(image_number("pcd01000r.png"), None);
    }
}
