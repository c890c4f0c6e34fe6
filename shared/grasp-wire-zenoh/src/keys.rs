//! The key expressions of a cell. Topic names (`grasp/frames`, `grasp/scorer/3/work`) lose
//! their `grasp/` and move under the cell's own prefix, so cells never see each other.

fn topic_rest(topic: &str) -> &str {
    topic.strip_prefix("grasp/").unwrap_or(topic)
}

pub fn data(cell: &str, topic: &str) -> String {
    format!("grasp/{cell}/data/{}", topic_rest(topic))
}

pub fn peer(cell: &str, incarnation: u64, name: &str) -> String {
    format!("grasp/{cell}/peer/{incarnation:016x}/{name}")
}

pub fn peers(cell: &str) -> String {
    format!("grasp/{cell}/peer/**")
}

/// (incarnation, name) of a peer token's key.
pub fn parse_peer(cell: &str, key: &str) -> Option<(u64, String)> {
    let rest = key.strip_prefix(&format!("grasp/{cell}/peer/"))?;
    let (inc, name) = rest.split_once('/')?;
    Some((u64::from_str_radix(inc, 16).ok()?, name.to_string()))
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
        let k = peer("c1", 0xabc, "cnn-scorer/7");
        assert_eq!(parse_peer("c1", &k), Some((0xabc, "cnn-scorer/7".into())));
        assert_eq!(parse_peer("c2", &k), None);
        assert_eq!(data("c1", "grasp/scorer/7/work"), "grasp/c1/data/scorer/7/work");
        let c = credit("c1", "grasp/frames", 1, 2);
        assert_eq!((id_chunk(&c, 1), id_chunk(&c, 0)), (Some(1), Some(2)));
        assert_eq!(id_chunk(&receiver("c1", "grasp/frames", 9), 0), Some(9));
    }
}
