//! Cornell depth maps (`pcdNNNNd.tiff`): one-channel 32-bit float TIFF, uncompressed, metres,
//! registered pixel for pixel to `pcdNNNNr.png` (the GG-CNN / GR-ConvNet rendering of the point
//! clouds). Only that flavour is read, by a small baseline-TIFF reader of our own: the `image`
//! crate's TIFF support would pull in a decoder stack for formats these files never use.
//! Holes (NaN, 0 or negative) are kept as 0.0 so a caller can mask them.

use crate::error::DataError;
use std::path::Path;

pub use grasp_core::DepthMap;

/// Reads a depth TIFF; errors name the file and what is wrong with it.
pub fn read_depth(path: &Path) -> Result<DepthMap, DataError> {
    let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
    parse_depth(&bytes).map_err(|msg| DataError::file(path, format!("not a float32 depth TIFF: {msg}")))
}

/// TIFF field types we accept for the tags we read: SHORT (3) and LONG (4).
fn tag_value(b: &Reader<'_>, ty: u16, count: u32, at: usize) -> Result<u32, String> {
    match (ty, count) {
        (3, 1) => Ok(u32::from(b.u16(at)?)),
        (4, 1) => b.u32(at),
        _ => Err(format!("tag of type {ty} with {count} values where one SHORT or LONG was expected")),
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    little: bool,
}

impl Reader<'_> {
    fn take<const N: usize>(&self, at: usize) -> Result<[u8; N], String> {
        at.checked_add(N)
            .and_then(|end| self.bytes.get(at..end))
            .map(|s| s.try_into().expect("N bytes"))
            .ok_or_else(|| format!("truncated at byte {at} (file has {})", self.bytes.len()))
    }

    fn u16(&self, at: usize) -> Result<u16, String> {
        let b = self.take::<2>(at)?;
        Ok(if self.little { u16::from_le_bytes(b) } else { u16::from_be_bytes(b) })
    }

    fn u32(&self, at: usize) -> Result<u32, String> {
        let b = self.take::<4>(at)?;
        Ok(if self.little { u32::from_le_bytes(b) } else { u32::from_be_bytes(b) })
    }
}

/// Parses the bytes of a depth TIFF (one strip or several, no compression, one float sample).
pub fn parse_depth(bytes: &[u8]) -> Result<DepthMap, String> {
    let little = match bytes.get(..4) {
        Some(b"II*\0") => true,
        Some(b"MM\0*") => false,
        _ => return Err("missing TIFF header".into()),
    };
    let r = Reader { bytes, little };
    let ifd = r.u32(4)? as usize;
    let n = r.u16(ifd)? as usize;
    let (mut width, mut height, mut bits, mut compression, mut samples, mut format) = (0u32, 0u32, 0u32, 1u32, 1u32, 1u32);
    let (mut offsets, mut counts) = ((0u16, 0u32, 0u32), (0u16, 0u32, 0u32));
    for i in 0..n {
        let at = ifd + 2 + 12 * i;
        let (tag, ty, count) = (r.u16(at)?, r.u16(at + 2)?, r.u32(at + 4)?);
        let value = at + 8;
        match tag {
            256 => width = tag_value(&r, ty, count, value)?,
            257 => height = tag_value(&r, ty, count, value)?,
            258 => bits = tag_value(&r, ty, count, value)?,
            259 => compression = tag_value(&r, ty, count, value)?,
            277 => samples = tag_value(&r, ty, count, value)?,
            339 => format = tag_value(&r, ty, count, value)?,
            // Strip offsets / byte counts: the value itself for one strip, else an offset to
            // the array.
            273 => offsets = (ty, count, if count == 1 { tag_value(&r, ty, 1, value)? } else { r.u32(value)? }),
            279 => counts = (ty, count, if count == 1 { tag_value(&r, ty, 1, value)? } else { r.u32(value)? }),
            _ => {}
        }
    }
    if (bits, samples, format) != (32, 1, 3) {
        return Err(format!("{samples} sample(s) of {bits} bits, sample format {format}: expected one 32-bit float sample"));
    }
    if compression != 1 {
        return Err(format!("compression {compression}: only uncompressed files are read"));
    }
    let (w, h) = (width as usize, height as usize);
    if w == 0 || h == 0 || w > 1 << 15 || h > 1 << 15 {
        return Err(format!("image size {w}x{h}"));
    }
    if offsets.1 != counts.1 || offsets.1 == 0 {
        return Err(format!("{} strip offsets for {} strip byte counts", offsets.1, counts.1));
    }
    let strip = |(ty, count, v): (u16, u32, u32), i: u32| -> Result<usize, String> {
        if count == 1 {
            return Ok(v as usize);
        }
        let at = v as usize + i as usize * if ty == 3 { 2 } else { 4 };
        Ok(if ty == 3 { r.u16(at)? as usize } else { r.u32(at)? as usize })
    };
    // The pixels must fit in the file: checked before reserving them, so a header claiming
    // 32768 x 32768 in a few bytes is an error, not a 4 GiB allocation.
    if w * h * 4 > bytes.len() {
        return Err(format!("{w}x{h} float32 pixels do not fit in a file of {} bytes", bytes.len()));
    }
    let mut raw = Vec::with_capacity(w * h * 4);
    for i in 0..offsets.1 {
        let (off, len) = (strip(offsets, i)?, strip(counts, i)?);
        let end = off.checked_add(len).filter(|&e| e <= bytes.len()).ok_or_else(|| format!("strip {i} runs past the end of the file"))?;
        raw.extend_from_slice(&bytes[off..end]);
    }
    if raw.len() < w * h * 4 {
        return Err(format!("{} bytes of pixels for {w}x{h} float32", raw.len()));
    }
    let data = raw[..w * h * 4]
        .chunks_exact(4)
        .map(|c| {
            let c: [u8; 4] = c.try_into().expect("4 bytes");
            let v = if little { f32::from_le_bytes(c) } else { f32::from_be_bytes(c) };
            if v.is_finite() && v > 0.0 { v } else { 0.0 }
        })
        .collect();
    Ok(DepthMap { width: w, height: h, data })
}

/// A depth map as the Cornell renderings lay it out: little-endian TIFF, one strip, one 32-bit
/// float sample per pixel (what [`parse_depth`] reads; synthetic datasets and tests write it).
pub fn encode_depth(d: &DepthMap) -> Vec<u8> {
    let (w, h) = (d.width as u32, d.height as u32);
    let tags: [(u16, u16, u32); 8] =
        [(256, 4, w), (257, 4, h), (258, 3, 32), (259, 3, 1), (273, 4, 8 + 2 + 8 * 12 + 4), (277, 3, 1), (279, 4, w * h * 4), (339, 3, 3)];
    let mut b = b"II*\0".to_vec();
    b.extend(8u32.to_le_bytes());
    b.extend((tags.len() as u16).to_le_bytes());
    for (t, ty, v) in tags {
        b.extend(t.to_le_bytes());
        b.extend(ty.to_le_bytes());
        b.extend(1u32.to_le_bytes());
        if ty == 3 {
            b.extend((v as u16).to_le_bytes());
            b.extend([0, 0]);
        } else {
            b.extend(v.to_le_bytes());
        }
    }
    b.extend(0u32.to_le_bytes());
    for p in &d.data {
        b.extend(p.to_le_bytes());
    }
    b
}

/// Writes [`encode_depth`] of `d` to `path`.
pub fn write_depth(path: &Path, d: &DepthMap) -> Result<(), DataError> {
    std::fs::write(path, encode_depth(d)).map_err(|e| DataError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiff(w: u32, h: u32, px: &[f32]) -> Vec<u8> {
        encode_depth(&DepthMap { width: w as usize, height: h as usize, data: px.to_vec() })
    }

    #[test]
    fn reads_values_and_masks_holes() {
        let d = parse_depth(&tiff(3, 2, &[0.5, 0.6, f32::NAN, 0.0, -1.0, 1.25])).unwrap();
        assert_eq!((d.width, d.height), (3, 2));
        assert_eq!(d.data, vec![0.5, 0.6, 0.0, 0.0, 0.0, 1.25]);
    }

    #[test]
    fn refuses_what_it_cannot_read() {
        assert!(parse_depth(b"GIF89a").unwrap_err().contains("missing TIFF header"));
        let mut t = tiff(3, 2, &[0.0; 6]);
        t.truncate(t.len() - 3);
        assert!(parse_depth(&t).unwrap_err().contains("past the end"), "{}", parse_depth(&t).unwrap_err());
        let mut t = tiff(3, 2, &[0.0; 6]);
        // Bits per sample 32 -> 16 (tag 3 of 8, its value after the 8-byte entry head).
        let at = 8 + 2 + 2 * 12 + 8;
        t[at..at + 2].copy_from_slice(&16u16.to_le_bytes());
        assert!(parse_depth(&t).unwrap_err().contains("expected one 32-bit float sample"));
        assert!(parse_depth(&tiff(3, 2, &[0.0; 6])[..20]).is_err(), "a truncated header is an error, not a panic");
        // A header claiming 32768 x 32768 pixels in a 130-byte file.
        let mut t = tiff(3, 2, &[0.0; 6]);
        for tag in [0, 1] {
            let at = 8 + 2 + tag * 12 + 8;
            t[at..at + 4].copy_from_slice(&32768u32.to_le_bytes());
        }
        assert!(parse_depth(&t).unwrap_err().contains("do not fit"), "{}", parse_depth(&t).unwrap_err());
    }
}
