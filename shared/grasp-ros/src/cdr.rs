//! ROS 2 image messages as their CDR bytes arrive over rmw_zenoh: `sensor_msgs/msg/Image` and
//! `sensor_msgs/msg/CompressedImage`, read without a ROS installation.
//!
//! The layout is plain CDR (XCDR1), what ROS 2's default type support writes: a 4-byte
//! encapsulation header (`00 01` little-endian, `00 00` big-endian, then two option bytes),
//! then the fields in declaration order, each aligned to its own size counted from the end of
//! the header; a string is a u32 length that includes its NUL, a sequence a u32 count.

/// A message's `std_msgs/Header` stamp: the time the frame was taken, which pairs a depth
/// frame with its colour frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Stamp {
    pub sec: i32,
    pub nanosec: u32,
}

impl std::fmt::Display for Stamp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{:09}", self.sec, self.nanosec)
    }
}

/// `sensor_msgs/msg/Image`, its pixels borrowed from the payload.
#[derive(Debug)]
pub struct Image<'a> {
    pub stamp: Stamp,
    pub frame_id: String,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: bool,
    /// Bytes per row (rows may be padded).
    pub step: u32,
    pub data: &'a [u8],
}

/// `sensor_msgs/msg/CompressedImage`: `format` names the codec (`png`, `jpeg`, or ROS's
/// `rgb8; jpeg compressed bgr8`).
#[derive(Debug)]
pub struct CompressedImage<'a> {
    pub stamp: Stamp,
    pub frame_id: String,
    pub format: String,
    pub data: &'a [u8],
}

/// The first bytes of a CDR message (either byte order, no options): what tells a CDR
/// attachment from a TIFF or a name.
pub fn looks_like_cdr(bytes: &[u8]) -> bool {
    matches!(bytes.get(..4), Some([0, 0 | 1, 0, 0]))
}

struct Reader<'a> {
    body: &'a [u8],
    at: usize,
    little: bool,
}

impl<'a> Reader<'a> {
    fn new(payload: &'a [u8]) -> Result<Self, String> {
        let little = match payload.get(..2) {
            Some([0, 1]) => true,
            Some([0, 0]) => false,
            Some([a, b]) => return Err(format!("CDR encapsulation {a:02x} {b:02x} is not plain CDR (00 00 or 00 01)")),
            _ => return Err("a CDR message needs its 4-byte encapsulation header".into()),
        };
        let body = payload.get(4..).ok_or("a CDR message needs its 4-byte encapsulation header")?;
        Ok(Reader { body, at: 0, little })
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.body.len());
        let end = end.ok_or_else(|| format!("the message ends at byte {} inside {what} ({n} bytes wanted)", self.body.len() + 4))?;
        let b = &self.body[self.at..end];
        self.at = end;
        Ok(b)
    }

    fn align(&mut self, n: usize) {
        self.at = self.at.div_ceil(n) * n;
    }

    fn u8(&mut self, what: &str) -> Result<u8, String> {
        Ok(self.take(1, what)?[0])
    }

    fn u32(&mut self, what: &str) -> Result<u32, String> {
        self.align(4);
        let b: [u8; 4] = self.take(4, what)?.try_into().expect("4 bytes");
        Ok(if self.little { u32::from_le_bytes(b) } else { u32::from_be_bytes(b) })
    }

    fn string(&mut self, what: &str) -> Result<String, String> {
        let n = self.u32(what)? as usize;
        let b = self.take(n, what)?;
        // The length counts the terminating NUL (0 from some writers for an empty string).
        let text = b.strip_suffix(&[0]).unwrap_or(b);
        String::from_utf8(text.to_vec()).map_err(|_| format!("{what} is not UTF-8"))
    }

    fn bytes(&mut self, what: &str) -> Result<&'a [u8], String> {
        let n = self.u32(what)? as usize;
        self.take(n, what)
    }

    fn header(&mut self) -> Result<(Stamp, String), String> {
        let sec = self.u32("header.stamp.sec")? as i32;
        let nanosec = self.u32("header.stamp.nanosec")?;
        Ok((Stamp { sec, nanosec }, self.string("header.frame_id")?))
    }
}

/// Reads a `sensor_msgs/msg/Image`.
pub fn image(payload: &[u8]) -> Result<Image<'_>, String> {
    let mut r = Reader::new(payload)?;
    let (stamp, frame_id) = r.header()?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let encoding = r.string("encoding")?;
    let is_bigendian = r.u8("is_bigendian")? != 0;
    let step = r.u32("step")?;
    let data = r.bytes("data")?;
    Ok(Image { stamp, frame_id, height, width, encoding, is_bigendian, step, data })
}

/// Reads a `sensor_msgs/msg/CompressedImage`.
pub fn compressed_image(payload: &[u8]) -> Result<CompressedImage<'_>, String> {
    let mut r = Reader::new(payload)?;
    let (stamp, frame_id) = r.header()?;
    let format = r.string("format")?;
    let data = r.bytes("data")?;
    Ok(CompressedImage { stamp, frame_id, format, data })
}

impl Image<'_> {
    /// The rows of `bytes_per_pixel`-byte pixels, without their padding; an error when the
    /// message's sizes do not add up.
    pub fn rows(&self, bytes_per_pixel: usize) -> Result<impl Iterator<Item = &[u8]>, String> {
        let (w, h, step) = (self.width as usize, self.height as usize, self.step as usize);
        let row = w.checked_mul(bytes_per_pixel).ok_or("width overflows")?;
        if w == 0 || h == 0 {
            return Err(format!("an empty {w}x{h} image"));
        }
        if step < row {
            return Err(format!("step {step} is less than width {w} x {bytes_per_pixel} bytes of {}", self.encoding));
        }
        let need = step.checked_mul(h - 1).and_then(|n| n.checked_add(row)).ok_or("height x step overflows")?;
        if self.data.len() < need {
            return Err(format!("{w}x{h} {} with step {step} needs {need} bytes of data, the message has {}", self.encoding, self.data.len()));
        }
        Ok((0..h).map(move |y| &self.data[y * step..y * step + row]))
    }
}

/// Writes a little-endian `sensor_msgs/msg/Image` as ROS 2 writes it (the unit tests' frames;
/// the integration tests use rosbags' serialiser instead).
pub fn image_bytes(stamp: Stamp, width: u32, height: u32, encoding: &str, step: u32, data: &[u8]) -> Vec<u8> {
    let mut b = vec![0, 1, 0, 0];
    let u32 = |b: &mut Vec<u8>, v: u32| {
        b.resize(4 + (b.len() - 4).div_ceil(4) * 4, 0);
        b.extend(v.to_le_bytes())
    };
    let string = |b: &mut Vec<u8>, s: &str| {
        u32(b, s.len() as u32 + 1);
        b.extend(s.as_bytes());
        b.push(0)
    };
    u32(&mut b, stamp.sec as u32);
    u32(&mut b, stamp.nanosec);
    string(&mut b, "camera_optical_frame");
    u32(&mut b, height);
    u32(&mut b, width);
    string(&mut b, encoding);
    b.push(0);
    u32(&mut b, step);
    u32(&mut b, data.len() as u32);
    b.extend(data);
    b
}

/// Writes a little-endian `sensor_msgs/msg/CompressedImage` (a PNG or JPEG frame recorded as
/// ROS 2 users read it).
pub fn compressed_image_bytes(stamp: Stamp, frame_id: &str, format: &str, data: &[u8]) -> Vec<u8> {
    let mut b = Vec::with_capacity(32 + frame_id.len() + format.len() + data.len());
    b.extend([0, 1, 0, 0]);
    // Every field starts 4-aligned: strings and byte sequences end where they end, so pad.
    let put_u32 = |b: &mut Vec<u8>, v: u32| {
        b.resize(4 + (b.len() - 4).div_ceil(4) * 4, 0);
        b.extend(v.to_le_bytes());
    };
    put_u32(&mut b, stamp.sec as u32);
    put_u32(&mut b, stamp.nanosec);
    for text in [frame_id, format] {
        put_u32(&mut b, text.len() as u32 + 1);
        b.extend(text.as_bytes());
        b.push(0);
    }
    put_u32(&mut b, data.len() as u32);
    b.extend(data);
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_image_reads_back_with_its_stamp_sizes_and_padded_rows() {
        let stamp = Stamp { sec: 12, nanosec: 34 };
        // 2x2 rgb8 with rows padded to 8 bytes.
        let data = [1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9, 10, 11, 12, 0, 0];
        let msg = image_bytes(stamp, 2, 2, "rgb8", 8, &data);
        let m = image(&msg).unwrap();
        assert_eq!((m.stamp, m.frame_id.as_str(), m.width, m.height, m.encoding.as_str(), m.step), (stamp, "camera_optical_frame", 2, 2, "rgb8", 8));
        let rows: Vec<&[u8]> = m.rows(3).unwrap().collect();
        assert_eq!(rows, [&[1, 2, 3, 4, 5, 6][..], &[7, 8, 9, 10, 11, 12][..]]);
        assert_eq!(stamp.to_string(), "12.000000034");
    }

    #[test]
    fn truncated_and_inconsistent_messages_say_what_is_wrong() {
        let msg = image_bytes(Stamp { sec: 1, nanosec: 0 }, 2, 2, "rgb8", 6, &[0; 12]);
        assert!(image(&msg[..msg.len() - 3]).unwrap_err().contains("inside data"));
        assert!(image(&[0, 1]).unwrap_err().contains("encapsulation header"));
        assert!(image(&[0, 2, 0, 0]).unwrap_err().contains("not plain CDR"));
        let short = image_bytes(Stamp { sec: 1, nanosec: 0 }, 4, 2, "rgb8", 12, &[0; 12]);
        assert!(image(&short).unwrap().rows(3).err().unwrap().contains("needs 24 bytes"));
        assert!(looks_like_cdr(&msg) && !looks_like_cdr(b"II*\0") && !looks_like_cdr(b"pcd0100r.png"));
    }

    #[test]
    fn a_compressed_image_written_here_reads_back() {
        let stamp = Stamp { sec: 5, nanosec: 6 };
        let b = compressed_image_bytes(stamp, "cam", "png", &[9, 8, 7]);
        let m = compressed_image(&b).unwrap();
        assert_eq!((m.stamp, m.frame_id.as_str(), m.format.as_str(), m.data), (stamp, "cam", "png", &[9, 8, 7][..]));
    }
}
