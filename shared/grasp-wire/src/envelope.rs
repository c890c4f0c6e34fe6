//! How a message travels on every backend: `[type tag u64][sender u64][header][payload]`, all
//! one byte buffer. The tag says which header layout the sender speaks; the sender id lets a
//! receiver grant credits to each sender separately.

use crate::transport::WireHeader;

/// Bytes in front of the payload for header type `H`.
pub const fn prefix_len<H: WireHeader>() -> usize {
    16 + size_of::<H>()
}

/// Writes the prefix of a message into `out[..prefix_len::<H>()]`.
pub fn write_prefix<H: WireHeader>(out: &mut [u8], sender: u64, h: &H) {
    out[..8].copy_from_slice(&H::type_tag().to_le_bytes());
    out[8..16].copy_from_slice(&sender.to_le_bytes());
    out[16..prefix_len::<H>()].copy_from_slice(header_bytes(h));
}

/// A whole message as one buffer (for backends that send owned bytes).
pub fn encode<H: WireHeader>(sender: u64, h: &H, len: usize, fill: impl FnOnce(&mut [u8])) -> Vec<u8> {
    let mut out = vec![0u8; prefix_len::<H>() + len];
    write(&mut out, sender, h, fill);
    out
}

/// Writes a whole message into `out`, which is [`prefix_len`] + `len` bytes long.
pub fn write<H: WireHeader>(out: &mut [u8], sender: u64, h: &H, fill: impl FnOnce(&mut [u8])) {
    write_prefix(out, sender, h);
    fill(&mut out[prefix_len::<H>()..]);
}

/// Why a received buffer was not a message of the expected type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Malformed {
    Short { len: usize, need: usize },
    OtherLayout { tag: u64 },
}

/// A received message: the sender, its header (copied out: headers are small) and a view of
/// its payload.
pub fn parse<H: WireHeader>(bytes: &[u8]) -> Result<(u64, H, &[u8]), Malformed> {
    let need = prefix_len::<H>();
    if bytes.len() < need {
        return Err(Malformed::Short { len: bytes.len(), need });
    }
    let tag = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
    if tag != H::type_tag() {
        return Err(Malformed::OtherLayout { tag });
    }
    let sender = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes"));
    Ok((sender, header_from(&bytes[16..need]), &bytes[need..]))
}

fn header_bytes<H: WireHeader>(h: &H) -> &[u8] {
    // SAFETY: WireHeader promises a padding-free plain-data layout, so all size_of::<H>() bytes
    // are initialised.
    unsafe { std::slice::from_raw_parts((h as *const H).cast::<u8>(), size_of::<H>()) }
}

fn header_from<H: WireHeader>(b: &[u8]) -> H {
    assert_eq!(b.len(), size_of::<H>());
    // SAFETY: the length is checked; WireHeader promises every bit pattern is a valid H, and
    // read_unaligned copes with the buffer's alignment.
    unsafe { std::ptr::read_unaligned(b.as_ptr().cast::<H>()) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::{ScoresHeader, WorkHeader};

    #[test]
    fn messages_round_trip_and_foreign_or_short_ones_are_refused() {
        let h = WorkHeader { kind: 1, n: 2, run: 3, frame: 4, batch: 5, width: 6, height: 7 };
        let m = encode(42, &h, 3, |b| b.copy_from_slice(b"abc"));
        let (sender, back, payload) = parse::<WorkHeader>(&m).unwrap();
        assert_eq!((sender, back.batch, back.height, payload), (42, 5, 7, &b"abc"[..]));
        assert!(matches!(parse::<ScoresHeader>(&m), Err(Malformed::OtherLayout { .. }) | Err(Malformed::Short { .. })));
        assert_eq!(parse::<WorkHeader>(&m[..10]).unwrap_err(), Malformed::Short { len: 10, need: prefix_len::<WorkHeader>() });
        // Same size, other layout: refused by the tag, not by the length.
        let mut other = m.clone();
        other[0] ^= 1;
        assert!(matches!(parse::<WorkHeader>(&other), Err(Malformed::OtherLayout { .. })));
    }
}
