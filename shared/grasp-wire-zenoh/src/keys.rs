//! The key expressions of a cell. Topic names (`grasp/frames`, `grasp/scorer/3/work`) lose
//! their `grasp/` and move under the cell's own prefix, so cells never see each other.

use grasp_wire::transport::Peer;

fn topic_rest(topic: &str) -> &str {
    topic.strip_prefix("grasp/").unwrap_or(topic)
}

pub fn data(cell: &str, topic: &str) -> String {
    format!("grasp/{cell}/data/{}", topic_rest(topic))
}

/// A member's liveliness token. What an operator needs to find the process (host, pid, when
/// it joined) travels in the key, since a token carries nothing else; the name comes last
/// because it holds a `/` itself.
pub fn peer(cell: &str, p: &Peer) -> String {
    format!("grasp/{cell}/peer/{:016x}/{}/{}/{}/{}", p.incarnation, p.host, p.pid, p.joined_ms, p.name)
}

pub fn peers(cell: &str) -> String {
    format!("grasp/{cell}/peer/**")
}

/// The member a peer token's key names.
pub fn parse_peer(cell: &str, key: &str) -> Option<Peer> {
    let rest = key.strip_prefix(&format!("grasp/{cell}/peer/"))?;
    let mut chunks = rest.splitn(5, '/');
    let incarnation = u64::from_str_radix(chunks.next()?, 16).ok()?;
    let host = chunks.next()?.to_string();
    let pid = chunks.next()?.parse().ok()?;
    let joined_ms = chunks.next()?.parse().ok()?;
    let name = chunks.next()?.to_string();
    Some(Peer { name, incarnation, host, pid, joined_ms })
}

pub fn receiver(cell: &str, topic: &str, rx: u64) -> String {
    format!("grasp/{cell}/rx/{}/{rx:016x}", topic_rest(topic))
}

pub fn receivers(cell: &str, topic: &str) -> String {
    format!("grasp/{cell}/rx/{}/*", topic_rest(topic))
}

pub fn credit(cell: &str, topic: &str, rx: u64, tx: u64) -> String {
    format!("grasp/{cell}/credit/{}/{rx:016x}/{tx:016x}", topic_rest(topic))
}

/// Every grant addressed to sender `tx` on `topic`.
pub fn credits_for(cell: &str, topic: &str, tx: u64) -> String {
    format!("grasp/{cell}/credit/{}/*/{tx:016x}", topic_rest(topic))
}

/// The id in the last chunk of a key (`.../<id>`), or in the one before it with `back = 1`.
pub fn id_chunk(key: &str, back: usize) -> Option<u64> {
    let chunk = key.rsplit('/').nth(back)?;
    u64::from_str_radix(chunk, 16).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_parse_back() {
        let p = Peer { name: "cnn-scorer/7".into(), incarnation: 0xabc, host: "cell-a.lan".into(), pid: 41, joined_ms: 1_766_000_000_000 };
        let k = peer("c1", &p);
        assert_eq!(parse_peer("c1", &k), Some(p));
        assert_eq!(parse_peer("c2", &k), None);
        assert_eq!(data("c1", "grasp/scorer/7/work"), "grasp/c1/data/scorer/7/work");
        let c = credit("c1", "grasp/frames", 1, 2);
        assert_eq!((id_chunk(&c, 1), id_chunk(&c, 0)), (Some(1), Some(2)));
        assert_eq!(id_chunk(&receiver("c1", "grasp/frames", 9), 0), Some(9));
    }
}
