//! Frames as they arrive, before the detector takes them: each camera's newest colour frame
//! ([`Slots`]) and its few newest depth frames, which pair with a colour frame by name (the
//! attachment on our keys) or by stamp (a ROS 2 message's header).

use crate::decode::{self, Depth, Format};
use crate::slots::Slots;
use grasp_ros::cdr::Stamp;
use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

/// Depth frames kept per camera, waiting for their colour frames: colour and depth are two
/// topics, and one may overtake the other by a frame or two.
const DEPTHS_KEPT: usize = 4;

/// How long a colour frame waits for its depth, and a depth frame for its colour frame,
/// before the camera gets an error.
pub const PAIRING_WAIT: Duration = Duration::from_millis(500);

/// A frame as it arrived: undecoded, since a newer one may replace it before it is served.
pub struct Arrived {
    pub payload: Vec<u8>,
    pub encoding: String,
    /// The message type of the ROS 2 topic it came on.
    pub ros_type: Option<String>,
    /// Its name (a UTF-8 attachment on our keys).
    pub name: Option<String>,
    /// Its header's stamp, when it is a ROS 2 message.
    pub stamp: Option<Stamp>,
    pub seq: u64,
    pub at: Instant,
}

impl Arrived {
    pub fn new(payload: Vec<u8>, encoding: String, ros_type: Option<String>, name: Option<String>) -> Self {
        let mut a = Arrived { payload, encoding, ros_type, name, stamp: None, seq: 0, at: Instant::now() };
        // The header only: the pixels are read if and when the frame is served.
        a.stamp = match a.format() {
            Ok(Format::RosImage) => grasp_ros::cdr::image(&a.payload).ok().map(|m| m.stamp),
            Ok(Format::RosCompressedImage) => grasp_ros::cdr::compressed_image(&a.payload).ok().map(|m| m.stamp),
            _ => None,
        };
        a
    }

    pub fn format(&self) -> Result<Format, String> {
        decode::format_of(&self.encoding, self.ros_type.as_deref())
    }

    /// Whether depth frame `d` belongs to this colour frame: named alike, or stamped alike,
    /// or (neither named nor stamped) simply the camera's depth.
    fn pairs_with(&self, d: &Arrived) -> bool {
        match (&self.name, &d.name) {
            (Some(a), Some(b)) => a == b,
            _ => match (self.stamp, d.stamp) {
                (Some(a), Some(b)) => a == b,
                (None, None) => self.name.is_none() && d.name.is_none(),
                _ => false,
            },
        }
    }
}

#[derive(Default)]
pub struct Inbox {
    pub slots: Slots<Arrived>,
    /// Colour frames received per camera.
    pub received: BTreeMap<String, u64>,
    /// Detect queries, answered first.
    pub queries: VecDeque<zenoh::query::Query>,
    depths: BTreeMap<String, VecDeque<Arrived>>,
}

impl Inbox {
    /// Files a colour frame: the camera's newest; returns its sequence number.
    pub fn put_colour(&mut self, camera: &str, mut frame: Arrived) {
        let n = self.received.entry(camera.to_string()).or_default();
        *n += 1;
        frame.seq = *n;
        self.slots.put(camera, frame);
    }

    pub fn put_depth(&mut self, camera: &str, frame: Arrived) {
        let q = self.depths.entry(camera.to_string()).or_default();
        q.push_back(frame);
        if q.len() > DEPTHS_KEPT {
            q.pop_front();
        }
    }

    /// Whether colour frame `colour`'s depth has arrived.
    pub fn has_depth_for(&self, camera: &str, colour: &Arrived) -> bool {
        self.depths.get(camera).is_some_and(|q| q.iter().any(|d| colour.pairs_with(d)))
    }

    /// Takes colour frame `colour`'s depth frame, the newest that pairs with it.
    pub fn take_depth(&mut self, camera: &str, colour: &Arrived) -> Option<Arrived> {
        let q = self.depths.get_mut(camera)?;
        let i = q.iter().rposition(|d| colour.pairs_with(d))?;
        q.remove(i)
    }

    /// Depth frames that waited longer than [`PAIRING_WAIT`] for a colour frame, taken out.
    pub fn stale_depths(&mut self, now: Instant) -> Vec<(String, Arrived)> {
        let mut out = Vec::new();
        for (camera, q) in &mut self.depths {
            while q.front().is_some_and(|d| now.saturating_duration_since(d.at) > PAIRING_WAIT) {
                out.push((camera.clone(), q.pop_front().expect("front")));
            }
        }
        out
    }
}

/// How a frame is named in errors: its name, its stamp, or its sequence number.
pub fn describe(a: &Arrived) -> String {
    match (&a.name, a.stamp) {
        (Some(n), _) => format!("{n:?}"),
        (None, Some(s)) => format!("stamped {s}"),
        (None, None) => format!("#{}", a.seq),
    }
}

/// The frame's decoded depth, or why there is none. The error names the depth key to use.
pub fn decoded_depth(depth: Option<Arrived>, depth_key: &str) -> Result<Depth, String> {
    let d = depth.ok_or_else(|| {
        format!(
            "the cell's model reads depth: put the frame's depth ({}) on {depth_key}, with the colour frame's name as attachment or the same header stamp",
            decode::DEPTH_ENCODINGS
        )
    })?;
    decode::decode_depth(&d.payload, d.format()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use grasp_ros::cdr::image_bytes as ros_image;

    fn arrived(name: Option<&str>, payload: Vec<u8>, encoding: &str) -> Arrived {
        Arrived::new(payload, encoding.into(), None, name.map(Into::into))
    }

    #[test]
    fn depth_pairs_by_name_or_by_stamp_whichever_arrived_first() {
        let mut inbox = Inbox::default();
        for n in ["a", "b"] {
            inbox.put_depth("1", arrived(Some(n), vec![], "image/tiff"));
        }
        let colour = arrived(Some("a"), vec![], "image/png");
        assert!(inbox.has_depth_for("1", &colour));
        assert_eq!(inbox.take_depth("1", &colour).unwrap().name.as_deref(), Some("a"), "an older depth is still found");
        assert!(inbox.take_depth("1", &colour).is_none(), "taken once");
        let cdr = "application/cdr;sensor_msgs/msg/Image";
        let frame = |sec, encoding| arrived(None, ros_image(Stamp { sec, nanosec: 0 }, 1, 1, encoding, 4, &[0; 4]), cdr);
        for sec in [7, 8] {
            inbox.put_depth("2", frame(sec, "32FC1"));
        }
        let got = inbox.take_depth("2", &frame(7, "mono8")).unwrap();
        assert_eq!(got.stamp, Some(Stamp { sec: 7, nanosec: 0 }));
        assert!(!inbox.has_depth_for("2", &frame(9, "mono8")), "no depth stamped 9");
        assert!(!inbox.has_depth_for("2", &arrived(Some("x"), vec![], "image/png")), "a named frame does not take an unnamed depth");
    }

    #[test]
    fn only_the_newest_depths_are_kept_and_stale_ones_come_out() {
        let mut inbox = Inbox::default();
        for n in 0..6 {
            inbox.put_depth("1", arrived(Some(&n.to_string()), vec![], "image/tiff"));
        }
        let later = Instant::now() + PAIRING_WAIT * 2;
        let stale: Vec<String> = inbox.stale_depths(later).into_iter().map(|(_, a)| a.name.unwrap()).collect();
        assert_eq!(stale, ["2", "3", "4", "5"]);
        assert!(inbox.stale_depths(later).is_empty(), "every depth frame came out");
    }
}
