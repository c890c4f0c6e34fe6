//! Every decoder of what a peer sends: section tables against payloads, the numeric codecs
//! (grasps, scores, rectangles, images, depth), and the JSON payloads (jobs, frame outcomes, run
//! summaries), the envelope every backend wraps a message in, and the bundles a network backend
//! sends several messages in. Input: a 4-byte section count
//! and lengths, then the payload.
#![no_main]
use grasp_wire::codec;

/// A whole received buffer as each header type: parsed or refused, never a panic.
fn envelopes(data: &[u8]) {
    use grasp_wire::envelope::parse;
    use grasp_wire::messages::*;
    let _ = parse::<JobHeader>(data);
    let _ = parse::<FrameHeader>(data);
    let _ = parse::<PreparedHeader>(data);
    let _ = parse::<WorkHeader>(data);
    let _ = parse::<ScoresHeader>(data);
    if let Ok((_, h, p)) = parse::<ResultHeader>(data) {
        assert_eq!(p.len() + grasp_wire::envelope::prefix_len::<ResultHeader>(), data.len());
        let _ = h.kind;
    }
}

/// A received zenoh payload as a bundle: split whole or refused, every range inside it.
fn bundle(data: &[u8]) {
    use grasp_wire::bundle;
    if let Ok(ranges) = bundle::split(data) {
        assert!(ranges.len() <= data.len() / bundle::RECORD_PREFIX);
        for r in ranges {
            envelopes(&data[r]);
        }
    }
    if let Some(head) = data.first_chunk::<{ bundle::RECORD_PREFIX }>()
        && let Some(r) = bundle::single(*head, data.len())
    {
        assert_eq!(bundle::split(data), Ok(vec![r]));
    }
}

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    envelopes(data);
    bundle(data);
    if data.len() < 8 {
        return;
    }
    let n = (data[0] % 8) as usize + 1;
    let lens: Vec<u32> = data[1..].chunks(4).take(n).map(|c| c.iter().fold(0u32, |a, &b| a << 8 | u32::from(b))).collect();
    let payload = &data[(1 + 4 * n).min(data.len())..];
    for i in 0..lens.len() {
        let Ok(sec) = grasp_wire::sections::get(payload, &lens, i) else { continue };
        let count = lens.first().copied().unwrap_or(0);
        let mut grasps = Vec::new();
        if codec::get_grasps_exact(count, sec, &mut grasps) {
            assert_eq!(grasps.len(), count as usize);
        }
        let mut scores = Vec::new();
        codec::get_f32s(sec, &mut scores);
        let _ = codec::bytes_to_rects(sec);
        let (w, h) = (count as usize & 0xffff, (count >> 16) as usize);
        if let Some(d) = codec::depth_from_bytes(w, h, sec) {
            assert_eq!(d.data.len() * 4, sec.len());
        }
        if let Some(img) = grasp_core::RgbImage::from_raw(w, h, sec.to_vec()) {
            assert_eq!(Some(img.data.len()), grasp_core::RgbImage::byte_len(w, h));
        }
        let _ = serde_json::from_slice::<grasp_wire::job::JobSpec>(sec);
        let _ = serde_json::from_slice::<grasp_core::outcome::FrameOutcome>(sec);
        let _ = serde_json::from_slice::<grasp_core::outcome::RunSummary>(sec);
    }
});
