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
    fn a_ros_topics_type_is_the_chunk_before_its_hash() {
        let key = "0/camera/color/image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_d31";
        assert_eq!(ros_type(key), Some("sensor_msgs::msg::dds_::Image_"));
        assert_eq!(ros_type("grasp/c/camera/1/image"), None);
        assert_eq!(ros_type("image"), None);
    }
}
