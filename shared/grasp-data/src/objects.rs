//! `meta/cgd_objects.txt`: one line per labelled rectangle, `<image id> <object id> <name>
//! <background id>` (e.g. `0102 27 Stapler pcdb_0013`). Used only for the image -> object and
//! image -> background mapping (its line counts do not always match the rectangle files).

use crate::error::DataError;
use std::collections::BTreeMap;
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObjectInfo {
    pub object_id: u32,
    pub name: String,
    /// Background image id as in the file, e.g. `pcdb_0013`.
    pub background: String,
}

impl ObjectInfo {
    /// File name of the background image, e.g. `pcdb0013r.png`.
    pub fn background_file(&self) -> String {
        format!("{}r.png", self.background.replace('_', ""))
    }
}

/// Image number (the NNNN of pcdNNNN) -> object.
#[derive(Debug, Clone, Default)]
pub struct ObjectMap {
    pub by_image: BTreeMap<u32, ObjectInfo>,
}

impl ObjectMap {
    pub fn parse(text: &str, path: &Path) -> Result<Self, DataError> {
        let mut by_image = BTreeMap::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() {
                continue;
            }
            let f: Vec<&str> = line.split_whitespace().collect();
            let bad = |msg: &str| DataError::Parse { path: path.to_path_buf(), line: i + 1, msg: format!("{msg}: {line:?}") };
            if f.len() != 4 {
                return Err(bad("expected \"<image id> <object id> <name> <background>\""));
            }
            let image: u32 = f[0].parse().map_err(|_| bad("bad image id"))?;
            let object_id: u32 = f[1].parse().map_err(|_| bad("bad object id"))?;
            by_image.entry(image).or_insert(ObjectInfo { object_id, name: f[2].to_string(), background: f[3].to_string() });
        }
        Ok(Self { by_image })
    }

    pub fn read(path: &Path) -> Result<Self, DataError> {
        let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
        Self::parse(&text, path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_maps_backgrounds() {
        let m = ObjectMap::parse("0102 27 Stapler pcdb_0013\r\n0102 27 Stapler pcdb_0013\n0103 28 Shoe pcdb_0002\n", Path::new("o.txt")).unwrap();
        assert_eq!(m.by_image.len(), 2);
        assert_eq!(m.by_image[&102].object_id, 27);
        assert_eq!(m.by_image[&103].background_file(), "pcdb0002r.png");
        let e = ObjectMap::parse("0102 x Stapler pcdb_0013\n", Path::new("o.txt")).unwrap_err().to_string();
        assert!(e.starts_with("o.txt:1: bad object id"), "{e}");
    }
}
