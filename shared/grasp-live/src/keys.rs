//! The public key expressions of a live cell (zenoh's `/`-separated chunks; `*` is one chunk).

/// Every camera's colour frames.
pub fn images(cell: &str) -> String {
    format!("grasp/{cell}/camera/*/image")
}

/// Every camera's depth frames.
pub fn depths(cell: &str) -> String {
    format!("grasp/{cell}/camera/*/depth")
}

/// Where camera `camera`'s grasps go.
pub fn grasps(cell: &str, camera: &str) -> String {
    format!("grasp/{cell}/camera/{camera}/grasps")
}

/// The request/reply detector.
pub fn detect(cell: &str) -> String {
    format!("grasp/{cell}/detect")
}

/// The message type of a ROS 2 topic's key as rmw_zenoh writes it,
/// `<domain>/<topic...>/<package>::msg::dds_::<Type>_/<type hash>`: the chunk before the hash.
/// `None` for a key of ours.
pub fn ros_type(key: &str) -> Option<&str> {
    let mut chunks = key.rsplit('/');
    let (_hash, ty) = (chunks.next()?, chunks.next()?);
    ty.contains("::dds_::").then_some(ty)
}

/// Live camera ids as the numbers of a run's `camera` column: a camera's own number when its id
/// is one (below [`NAMED_CAMERAS`]), else [`NAMED_CAMERAS`] and up in order of appearance, so a
/// named camera never takes a numbered camera's number.
#[derive(Default)]
pub struct CameraNumbers(std::collections::BTreeMap<String, u32>);

/// The first number of cameras whose ids are not numbers.
pub const NAMED_CAMERAS: u32 = 0x10_0000;

impl CameraNumbers {
    pub fn number(&mut self, camera: &str) -> u32 {
        let next = NAMED_CAMERAS + self.0.len() as u32;
        *self.0.entry(camera.to_string()).or_insert_with(|| camera.parse().ok().filter(|&c| c < NAMED_CAMERAS).unwrap_or(next))
    }
}

/// The camera of a key `grasp/<cell>/camera/<id>/<what>` (`image`, `depth`).
pub fn camera_of<'a>(cell: &str, key: &'a str, what: &str) -> Option<&'a str> {
    let rest = key.strip_prefix("grasp/")?.strip_prefix(cell)?.strip_prefix("/camera/")?;
    let id = rest.strip_suffix(what)?.strip_suffix('/')?;
    (!id.is_empty() && !id.contains('/')).then_some(id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_camera_is_the_one_chunk_between_camera_and_image() {
        assert_eq!(camera_of("c", "grasp/c/camera/7/image", "image"), Some("7"));
        assert_eq!(camera_of("c", "grasp/c/camera/left/depth", "depth"), Some("left"));
        for other in
            ["grasp/d/camera/7/image", "grasp/c/camera/7/depth", "grasp/c/camera//image", "grasp/c/camera/a/b/image", "grasp/c/camera/7/myimage"]
        {
            assert_eq!(camera_of("c", other, "image"), None, "{other}");
        }
    }

    #[test]
    fn numbered_cameras_keep_their_numbers_and_named_ones_never_collide_with_them() {
        let mut n = CameraNumbers::default();
        assert_eq!((n.number("front"), n.number("2"), n.number("back"), n.number("front")), (NAMED_CAMERAS, 2, NAMED_CAMERAS + 2, NAMED_CAMERAS));
    }

    #[test]
    fn a_ros_topics_type_is_the_chunk_before_its_hash() {
        let key = "0/camera/color/image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_d31";
        assert_eq!(ros_type(key), Some("sensor_msgs::msg::dds_::Image_"));
        assert_eq!(ros_type("grasp/c/camera/1/image"), None);
        assert_eq!(ros_type("image"), None);
    }
}
