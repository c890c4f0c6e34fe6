//! Numbers in payloads: little-endian, copied out element by element, so a payload needs no
//! particular alignment in shared memory.

use grasp_core::Grasp;

pub const GRASP_BYTES: usize = 5 * 8;

pub fn put_grasps(out: &mut [u8], grasps: &[Grasp]) {
    for (chunk, g) in out.chunks_exact_mut(GRASP_BYTES).zip(grasps) {
        for (c, v) in chunk.chunks_exact_mut(8).zip([g.x, g.y, g.theta, g.h, g.w]) {
            c.copy_from_slice(&v.to_le_bytes());
        }
    }
}

pub fn get_grasps(bytes: &[u8], out: &mut Vec<Grasp>) {
    out.clear();
    out.extend(bytes.chunks_exact(GRASP_BYTES).map(|c| {
        let v = |i: usize| f64::from_le_bytes(c[i * 8..i * 8 + 8].try_into().unwrap());
        Grasp::new(v(0), v(1), v(2), v(3), v(4))
    }));
}

/// Decodes exactly `n` grasps, or nothing: a header's count is checked against the payload's
/// length before anything is allocated, so a malformed count from a peer (say 2^32 - 1 with a
/// few bytes behind it) is refused instead of reserving ~170 GB.
pub fn get_grasps_exact(n: u32, bytes: &[u8], out: &mut Vec<Grasp>) -> bool {
    if (n as usize).checked_mul(GRASP_BYTES) != Some(bytes.len()) {
        out.clear();
        return false;
    }
    get_grasps(bytes, out);
    true
}

/// A depth section (f32 LE metres, row-major): its length is checked against the frame size
/// before anything is allocated.
pub fn depth_from_bytes(width: usize, height: usize, b: &[u8]) -> Option<grasp_core::DepthMap> {
    if width.checked_mul(height)?.checked_mul(4)? != b.len() {
        return None;
    }
    let mut data = Vec::new();
    get_f32s(b, &mut data);
    Some(grasp_core::DepthMap { width, height, data })
}

/// A depth map as a DEPTH section (what [`depth_from_bytes`] reads).
pub fn depth_to_bytes(d: &grasp_core::DepthMap) -> Vec<u8> {
    let mut out = vec![0; d.data.len() * 4];
    put_f32s(&mut out, &d.data);
    out
}

pub fn f64s_to_bytes(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

pub fn bytes_to_f64s(b: &[u8]) -> Vec<f64> {
    b.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect()
}

pub fn put_f32s(out: &mut [u8], v: &[f32]) {
    for (c, x) in out.chunks_exact_mut(4).zip(v) {
        c.copy_from_slice(&x.to_le_bytes());
    }
}

pub fn get_f32s(b: &[u8], out: &mut Vec<f32>) {
    out.clear();
    out.extend(b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())));
}

/// Rectangles as 8 f64 per rectangle (4 corners).
pub fn rects_to_bytes(r: &[grasp_core::Rectangle]) -> Vec<u8> {
    f64s_to_bytes(&r.iter().flat_map(|r| r.corners.iter().flat_map(|p| [p.x, p.y])).collect::<Vec<_>>())
}

pub fn bytes_to_rects(b: &[u8]) -> Vec<grasp_core::Rectangle> {
    bytes_to_f64s(b)
        .chunks_exact(8)
        .map(|c| grasp_core::Rectangle { corners: [0, 1, 2, 3].map(|i| grasp_core::Point::new(c[2 * i], c[2 * i + 1])) })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grasps_scores_and_rectangles_round_trip_exactly() {
        let gs = vec![Grasp::new(1.5, -2.25, 0.1, 7.0, 33.3), Grasp::new(f64::MIN_POSITIVE, 1e300, -1.5, 0.0, 1.0)];
        let mut buf = vec![0u8; gs.len() * GRASP_BYTES];
        put_grasps(&mut buf, &gs);
        let mut back = Vec::new();
        get_grasps(&buf, &mut back);
        assert_eq!(back, gs);
        let s = [0.25f32, 1.0, f32::NAN];
        let mut b = vec![0u8; 12];
        put_f32s(&mut b, &s);
        let mut sb = Vec::new();
        get_f32s(&b, &mut sb);
        assert_eq!(sb[..2], s[..2]);
        assert!(sb[2].is_nan());
        let r = grasp_core::Rectangle { corners: [0, 1, 2, 3].map(|i| grasp_core::Point::new(i as f64 + 0.5, 300.7 - i as f64)) };
        assert_eq!(bytes_to_rects(&rects_to_bytes(&[r])), vec![r]);
    }

    #[test]
    fn a_grasp_count_that_does_not_match_the_payload_is_refused_before_allocating() {
        let g = [Grasp::new(1.0, 2.0, 0.5, 8.0, 20.0), Grasp::new(3.0, 4.0, -0.5, 9.0, 30.0)];
        let mut bytes = vec![0u8; 2 * GRASP_BYTES];
        put_grasps(&mut bytes, &g);
        let mut out = Vec::new();
        assert!(get_grasps_exact(2, &bytes, &mut out));
        assert_eq!(out, g);
        let mut fresh = Vec::new();
        assert!(!get_grasps_exact(u32::MAX, &bytes, &mut fresh), "a huge count is refused");
        assert!(fresh.is_empty() && fresh.capacity() == 0, "nothing was reserved: capacity {}", fresh.capacity());
        assert!(!get_grasps_exact(3, &bytes, &mut out));
        assert!(!get_grasps_exact(2, &bytes[..bytes.len() - 1], &mut out), "a cut payload is refused");
    }

    #[test]
    fn image_sizes_from_a_header_never_wrap() {
        assert_eq!(grasp_core::RgbImage::byte_len(224, 224), Some(224 * 224 * 3));
        assert_eq!(grasp_core::RgbImage::byte_len(u32::MAX as usize, u32::MAX as usize), None);
        // 0xAAAA_AAAA_AAAA_AAAB * 3 * 3 wraps to 3 on 64 bits: such an image must not pass for
        // a 3-byte payload.
        assert!(grasp_core::RgbImage::from_raw(0xAAAA_AAAA_AAAA_AAAB, 3, vec![0; 3]).is_none());
    }

    #[test]
    fn depth_sections_round_trip_and_a_wrong_size_is_refused() {
        let d = grasp_core::DepthMap { width: 3, height: 2, data: vec![0.5, 0.6, 0.0, 0.7, 1.25, 0.65] };
        let b = depth_to_bytes(&d);
        assert_eq!(depth_from_bytes(3, 2, &b), Some(d));
        assert_eq!(depth_from_bytes(2, 2, &b), None);
        assert_eq!(depth_from_bytes(usize::MAX, 2, &b), None, "an overflowing size is refused");
    }
}
