//! Who may do what on a live cell, enforced by zenoh's access control on the cell's own
//! session. With a users file (zenoh's `user:password` dictionary), only its users connect,
//! and their names say what they may do:
//!
//! - `camera-<id>` puts camera `<id>`'s frames (`grasp/<cell>/camera/<id>/image` and `depth`, or
//!   the keys a cameras file gives that camera) and reads that camera's grasps;
//! - `controller` or `controller-<anything>` reads every camera's grasps and queries detect;
//! - anyone else connects but may do nothing.
//!
//! Everything not allowed is denied: a camera cannot publish another camera's frames, nor a
//! controller any frame.

use crate::cameras::CameraKeys;
use std::path::Path;

/// The user names of a zenoh users file (`user:password` per line).
pub fn users(path: &Path) -> Result<Vec<String>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read the users file {}: {e}", path.display()))?;
    let mut names = Vec::new();
    for (n, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let (user, _) = line.split_once(':').ok_or_else(|| format!("{}:{}: expected user:password", path.display(), n + 1))?;
        names.push(user.trim().to_string());
    }
    Ok(names)
}

/// What one user may touch: (messages, flow, key expressions). Flows are the cell's: ingress
/// is what the user sends the cell, egress what the cell sends the user.
fn grants(cell: &str, user: &str, cameras: &[CameraKeys]) -> Vec<(&'static str, &'static str, Vec<String>)> {
    let grasps_of = |id: &str| format!("grasp/{cell}/camera/{id}/grasps");
    if let Some(id) = user.strip_prefix("camera-").filter(|id| !id.is_empty() && !id.contains('/')) {
        let frames = match cameras.iter().find(|c| c.id == id) {
            Some(c) => std::iter::once(c.image.clone()).chain(c.depth.clone()).collect(),
            None => vec![format!("grasp/{cell}/camera/{id}/image"), format!("grasp/{cell}/camera/{id}/depth")],
        };
        return vec![
            // Its frames in (the cell's subscription goes out, so the camera knows to send).
            (r#"["put"]"#, "ingress", frames.clone()),
            (r#"["declare_subscriber"]"#, "egress", frames),
            // Its own grasps out.
            (r#"["declare_subscriber"]"#, "ingress", vec![grasps_of(id)]),
            (r#"["put"]"#, "egress", vec![grasps_of(id)]),
        ];
    }
    if user == "controller" || user.starts_with("controller-") {
        let detect = vec![format!("grasp/{cell}/detect")];
        return vec![
            (r#"["declare_subscriber"]"#, "ingress", vec![grasps_of("*")]),
            (r#"["put"]"#, "egress", vec![grasps_of("*")]),
            (r#"["query"]"#, "ingress", detect.clone()),
            (r#"["reply", "declare_queryable"]"#, "egress", detect),
        ];
    }
    Vec::new()
}

/// zenoh's `access_control` section (JSON5) for `users` of cell `cell`.
pub fn access_control(cell: &str, users: &[String], cameras: &[CameraKeys]) -> String {
    let q = |v: &[String]| v.iter().map(|s| format!("{s:?}")).collect::<Vec<_>>().join(", ");
    let (mut rules, mut subjects, mut policies) = (Vec::new(), Vec::new(), Vec::new());
    for (u, user) in users.iter().enumerate() {
        let mut ids = Vec::new();
        for (g, (messages, flow, keys)) in grants(cell, user, cameras).into_iter().enumerate() {
            let id = format!("user{u}-{g}");
            rules.push(format!(r#"{{ id: "{id}", messages: {messages}, flows: ["{flow}"], permission: "allow", key_exprs: [{}] }}"#, q(&keys)));
            ids.push(format!("{id:?}"));
        }
        if !ids.is_empty() {
            subjects.push(format!(r#"{{ id: "subject{u}", usernames: [{user:?}] }}"#));
            policies.push(format!(r#"{{ rules: [{}], subjects: ["subject{u}"] }}"#, ids.join(", ")));
        }
    }
    format!(
        "{{ enabled: true, default_permission: \"deny\", rules: [{}], subjects: [{}], policies: [{}] }}",
        rules.join(", "),
        subjects.join(", "),
        policies.join(", ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cameras_get_their_own_keys_controllers_grasps_and_detect_others_nothing() {
        let users: Vec<String> = ["camera-1", "controller-arm", "guest"].map(String::from).into();
        let acl = access_control("lab", &users, &[]);
        assert!(acl.contains(r#"key_exprs: ["grasp/lab/camera/1/image", "grasp/lab/camera/1/depth"]"#), "{acl}");
        assert!(acl.contains(r#"messages: ["query"], flows: ["ingress"], permission: "allow", key_exprs: ["grasp/lab/detect"]"#), "{acl}");
        assert!(!acl.contains("guest"), "a user with no grants is in no policy: {acl}");
        assert!(!acl.contains(r#"camera/*/image"#));
        let ros = CameraKeys { id: "front".into(), image: "0/cam/sensor_msgs::msg::dds_::Image_/*".into(), depth: None };
        assert!(access_control("lab", &["camera-front".to_string()], &[ros]).contains(r#"["0/cam/sensor_msgs::msg::dds_::Image_/*"]"#));
        // zenoh reads it.
        let mut c = zenoh::Config::default();
        c.insert_json5("access_control", &acl).unwrap();
    }
}
