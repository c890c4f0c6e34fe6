//! Cameras on keys of their own: a ROS 2 camera node publishing through rmw_zenoh feeds the
//! cell with no bridge when its topics' keys are named here. A file of `[[camera]]` tables:
//!
//! ```toml
//! [[camera]]
//! id = "front"
//! image = "0/camera/color/image_raw/sensor_msgs::msg::dds_::Image_/*"
//! depth = "0/camera/aligned_depth_to_color/image_raw/sensor_msgs::msg::dds_::Image_/*"
//! ```
//!
//! rmw_zenoh names a topic's key `<domain id>/<topic>/<type>/<type hash>`; `*` stands for the
//! hash. The camera's grasps go to `grasp/<cell>/camera/<id>/grasps` as any camera's.

use serde::Deserialize;
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraKeys {
    /// The camera's id: the chunk of its grasps key.
    pub id: String,
    /// The key expression its colour frames come on.
    pub image: String,
    /// The key expression its depth frames come on, for models that read depth.
    #[serde(default)]
    pub depth: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CamerasFile {
    #[serde(default)]
    camera: Vec<CameraKeys>,
}

/// Reads and checks a cameras file; errors name the file.
pub fn load(path: &Path) -> Result<Vec<CameraKeys>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    parse(&text).map_err(|e| format!("{}: {e}", path.display()))
}

pub fn parse(text: &str) -> Result<Vec<CameraKeys>, String> {
    let f: CamerasFile = toml::from_str(text).map_err(|e| e.to_string())?;
    let mut seen = std::collections::BTreeSet::new();
    for c in &f.camera {
        if c.id.is_empty() || c.id.contains(['/', '*', '$', '#', '?']) {
            return Err(format!("camera id {:?} must be one key chunk (no / * $ # ?)", c.id));
        }
        if !seen.insert(c.id.as_str()) {
            return Err(format!("camera {:?} is listed twice", c.id));
        }
        for key in std::iter::once(&c.image).chain(&c.depth) {
            zenoh::key_expr::KeyExpr::try_from(key.as_str()).map_err(|e| format!("camera {:?}: {key:?} is not a zenoh key expression: {e}", c.id))?;
        }
    }
    Ok(f.camera)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ros_camera_is_read_and_bad_entries_are_refused() {
        let ok = "[[camera]]\nid = \"front\"\nimage = \"0/cam/image_raw/sensor_msgs::msg::dds_::Image_/*\"\n";
        let cams = parse(ok).unwrap();
        assert_eq!((cams[0].id.as_str(), cams[0].depth.as_ref()), ("front", None));
        assert!(parse(&format!("{ok}{ok}")).unwrap_err().contains("listed twice"));
        assert!(parse("[[camera]]\nid = \"a/b\"\nimage = \"x\"\n").unwrap_err().contains("one key chunk"));
        assert!(parse("[[camera]]\nid = \"a\"\nimage = \"x/#\"\n").unwrap_err().contains("not a zenoh key expression"));
        assert!(parse("[[camera]]\nid = \"a\"\nimage = \"x\"\nfps = 3\n").unwrap_err().contains("fps"));
    }

    #[test]
    fn the_shipped_example_reads() {
        let cams = load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ros2-cameras.toml")).unwrap();
        assert_eq!(cams.len(), 1);
        assert!(cams[0].depth.is_some());
    }
}
