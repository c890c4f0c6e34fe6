//! Several messages in one network send, for backends where each send is costly.
//!
//! Over zenoh every message costs a syscall, a wake-up and a routing step at each hop, about
//! 100 us of CPU on one host (BENCHMARKS.md, "zenoh on one host"), and a cell exchanges ~40 per
//! image: a batch and its scores for every swarm iteration. A scorer answers a merged pass of up
//! to eight batches at once, and the orchestrator dispatches several batches per loop, so those
//! travel together. A bundle is records `[u32 little-endian length][message]`, one record for
//! a message sent alone. Shared memory has no such cost and never bundles.

use std::ops::Range;

/// Bytes in front of each message of a bundle.
pub const RECORD_PREFIX: usize = 4;

/// Why a received buffer is not a bundle.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BadBundle {
    /// A record's length runs past the end of the buffer (`at`: where the record starts).
    Truncated { at: usize, len: usize, left: usize },
}

/// Messages waiting to leave as one bundle.
#[derive(Debug, Default)]
pub struct BundleWriter {
    bytes: Vec<u8>,
}

impl BundleWriter {
    /// Appends a message of `len` bytes that `write` fills in place.
    pub fn push(&mut self, len: usize, write: impl FnOnce(&mut [u8])) {
        let len32 = u32::try_from(len).expect("a message of 4 GiB or more cannot be bundled");
        let start = self.bytes.len();
        self.bytes.resize(start + RECORD_PREFIX + len, 0);
        self.bytes[start..start + RECORD_PREFIX].copy_from_slice(&len32.to_le_bytes());
        write(&mut self.bytes[start + RECORD_PREFIX..]);
    }

    /// Bytes held, records included.
    pub fn len(&self) -> usize {
        self.bytes.len()
    }

    /// Nothing held (every message, even an empty one, holds its record's length).
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    /// The bundle of everything held, leaving the writer empty.
    pub fn take(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.bytes)
    }
}

/// The single message a bundle of `len` bytes holds when its first record, whose length the
/// first four bytes `head` give, fills it exactly; `None` when it holds more (or is not a
/// bundle). Lets a receiver take a large message without reading all of it first.
pub fn single(head: [u8; RECORD_PREFIX], len: usize) -> Option<Range<usize>> {
    let first = u32::from_le_bytes(head) as usize;
    (len.checked_sub(RECORD_PREFIX) == Some(first)).then_some(RECORD_PREFIX..len)
}

/// Where each message of a bundle lies. All or nothing: a record that runs past the end
/// refuses the whole buffer. Nothing is allocated from a length before it is checked, and the
/// list holds at most one range per four bytes of input.
pub fn split(bytes: &[u8]) -> Result<Vec<Range<usize>>, BadBundle> {
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let left = bytes.len() - at;
        let Some(head) = bytes.get(at..at + RECORD_PREFIX) else {
            return Err(BadBundle::Truncated { at, len: RECORD_PREFIX, left });
        };
        let len = u32::from_le_bytes(head.try_into().expect("four bytes")) as usize;
        if len > left - RECORD_PREFIX {
            return Err(BadBundle::Truncated { at, len, left });
        }
        let start = at + RECORD_PREFIX;
        out.push(start..start + len);
        at = start + len;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_come_back_in_order_and_a_lone_one_is_found_from_its_head() {
        let mut w = BundleWriter::default();
        w.push(3, |b| b.copy_from_slice(b"abc"));
        w.push(0, |_| {});
        w.push(2, |b| b.copy_from_slice(b"de"));
        assert_eq!(w.len(), 12 + 5);
        let bytes = w.take();
        assert!(w.is_empty());
        assert_eq!(w.len(), 0);
        let parts: Vec<&[u8]> = split(&bytes).unwrap().into_iter().map(|r| &bytes[r]).collect();
        assert_eq!(parts, vec![&b"abc"[..], b"", b"de"]);
        assert_eq!(single(bytes[..4].try_into().unwrap(), bytes.len()), None, "three messages, not one");

        w.push(5, |b| b.copy_from_slice(b"hello"));
        let one = w.take();
        assert_eq!(single(one[..4].try_into().unwrap(), one.len()), Some(4..9));
        assert_eq!(split(&one).unwrap(), vec![4..9]);
        assert_eq!(split(&[]).unwrap(), Vec::<Range<usize>>::new());
    }

    #[test]
    fn a_record_past_the_end_refuses_the_bundle() {
        let mut w = BundleWriter::default();
        w.push(3, |b| b.copy_from_slice(b"abc"));
        let mut bytes = w.take();
        bytes.extend_from_slice(&u32::MAX.to_le_bytes());
        assert_eq!(split(&bytes), Err(BadBundle::Truncated { at: 7, len: u32::MAX as usize, left: 4 }));
        assert_eq!(split(&bytes[..9]), Err(BadBundle::Truncated { at: 7, len: 4, left: 2 }), "a cut-off length");
        assert_eq!(split(&bytes[..6]), Err(BadBundle::Truncated { at: 0, len: 3, left: 6 }));
        assert_eq!(single(u32::MAX.to_le_bytes(), 3), None);
    }
}
