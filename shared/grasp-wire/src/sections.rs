//! Variable-size payloads as consecutive byte sections whose lengths travel in the header.

/// The payload of `parts` laid back to back, with the section lengths for the header
/// (padded with zeros to `N`).
pub fn pack<const N: usize>(parts: &[&[u8]]) -> ([u32; N], Vec<u8>) {
    let l = lens::<N>(parts);
    let mut buf = vec![0; total(&l)];
    write(&mut buf, parts);
    (l, buf)
}

/// Bytes of a payload laid out by `lens`.
pub fn total(lens: &[u32]) -> usize {
    lens.iter().map(|&l| l as usize).sum()
}

/// Copies `parts` into `out` (which is `total` bytes long) in order: a sender fills the
/// transport's buffer with it directly, instead of packing a payload first.
pub fn write(out: &mut [u8], parts: &[&[u8]]) {
    let mut at = 0;
    for p in parts {
        out[at..at + p.len()].copy_from_slice(p);
        at += p.len();
    }
}

/// The section lengths of `parts`, padded with zeros to `N`.
pub fn lens<const N: usize>(parts: &[&[u8]]) -> [u32; N] {
    let mut l = [0u32; N];
    for (d, p) in l.iter_mut().zip(parts) {
        *d = u32::try_from(p.len()).expect("section larger than 4 GiB");
    }
    l
}

/// Section `i` of a payload laid out by `lens`, or an error when the payload is shorter than
/// its header says (a corrupt or foreign message).
pub fn get<'a>(payload: &'a [u8], lens: &[u32], i: usize) -> Result<&'a [u8], String> {
    let start: usize = lens[..i].iter().map(|&l| l as usize).sum();
    let end = start + lens[i] as usize;
    payload.get(start..end).ok_or_else(|| format!("payload of {} bytes is shorter than its header's sections ({})", payload.len(), total(lens)))
}

#[cfg(test)]
mod tests {
    #[test]
    fn sections_round_trip_and_short_payloads_are_errors() {
        let parts: [&[u8]; 3] = [b"abc", b"", b"de"];
        let (l, buf) = super::pack::<4>(&parts);
        assert_eq!(l, [3, 0, 2, 0]);
        assert_eq!(super::get(&buf, &l, 0).unwrap(), b"abc");
        assert_eq!(super::get(&buf, &l, 1).unwrap(), b"");
        assert_eq!(super::get(&buf, &l, 2).unwrap(), b"de");
        assert!(super::get(&buf[..4], &l, 2).is_err());
    }
}
