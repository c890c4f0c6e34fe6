//! A minimal MCAP writer (<https://mcap.dev/spec>): a header, schema and channel records, one
//! message record per message, unchunked, then a summary section repeating the schemas and
//! channels so that indexed readers find them, and the footer. Foxglove, `ros2 bag` (with
//! rosbag2's mcap plugin) and the `mcap` Python readers read it.
//!
//! Records are written as they come: a session killed before [`McapWriter::finish`] leaves a
//! file whose messages a streaming reader still reads, up to the last whole record.

use std::io::{self, Write};

const MAGIC: &[u8] = b"\x89MCAP0\r\n";

mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const DATA_END: u8 = 0x0F;
}

/// A message type: its name, how its definition is written, and the definition.
#[derive(Debug, Clone)]
pub struct Schema {
    pub name: &'static str,
    /// `ros2msg` (a ROS 2 .msg text) or `jsonschema`.
    pub encoding: &'static str,
    pub data: String,
}

pub struct McapWriter<W: Write> {
    out: W,
    /// Bytes written so far: where the summary section starts.
    at: u64,
    schemas: Vec<&'static str>,
    channels: Vec<String>,
    /// Schema and channel records again, for the summary section.
    summary: Vec<u8>,
    sequence: u32,
}

fn string(b: &mut Vec<u8>, s: &str) {
    b.extend((s.len() as u32).to_le_bytes());
    b.extend(s.as_bytes());
}

fn record(op: u8, content: &[u8]) -> Vec<u8> {
    let mut r = Vec::with_capacity(9 + content.len());
    r.push(op);
    r.extend((content.len() as u64).to_le_bytes());
    r.extend(content);
    r
}

impl<W: Write> McapWriter<W> {
    /// Starts a file of `profile` (`ros2` when its messages are ROS 2 messages).
    pub fn new(mut out: W, profile: &str) -> io::Result<Self> {
        let mut h = Vec::new();
        string(&mut h, profile);
        string(&mut h, concat!("grasp-pipeline ", env!("CARGO_PKG_VERSION")));
        let h = record(op::HEADER, &h);
        out.write_all(MAGIC)?;
        out.write_all(&h)?;
        let at = (MAGIC.len() + h.len()) as u64;
        Ok(McapWriter { out, at, schemas: Vec::new(), channels: Vec::new(), summary: Vec::new(), sequence: 0 })
    }

    fn write(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.out.write_all(bytes)?;
        self.at += bytes.len() as u64;
        Ok(())
    }

    /// The channel of `topic`, declared (with its schema) the first time it is asked for.
    /// `message_encoding`: `cdr` for ROS 2 messages, `json`.
    pub fn channel(&mut self, topic: &str, schema: &Schema, message_encoding: &str) -> io::Result<u16> {
        if let Some(i) = self.channels.iter().position(|t| t == topic) {
            return Ok(i as u16 + 1);
        }
        let schema_id = match self.schemas.iter().position(|s| *s == schema.name) {
            Some(i) => i as u16 + 1,
            None => {
                self.schemas.push(schema.name);
                let id = self.schemas.len() as u16;
                let mut c = id.to_le_bytes().to_vec();
                string(&mut c, schema.name);
                string(&mut c, schema.encoding);
                string(&mut c, &schema.data);
                let r = record(op::SCHEMA, &c);
                self.write(&r)?;
                self.summary.extend(r);
                id
            }
        };
        self.channels.push(topic.to_string());
        let id = self.channels.len() as u16;
        let mut c = id.to_le_bytes().to_vec();
        c.extend(schema_id.to_le_bytes());
        string(&mut c, topic);
        string(&mut c, message_encoding);
        c.extend(0u32.to_le_bytes()); // no metadata
        let r = record(op::CHANNEL, &c);
        self.write(&r)?;
        self.summary.extend(r);
        Ok(id)
    }

    /// One message on `channel`, logged at `time_ns` (nanoseconds since the Unix epoch).
    pub fn message(&mut self, channel: u16, time_ns: u64, data: &[u8]) -> io::Result<()> {
        let mut r = Vec::with_capacity(9 + 22 + data.len());
        r.push(op::MESSAGE);
        r.extend((22 + data.len() as u64).to_le_bytes());
        r.extend(channel.to_le_bytes());
        r.extend(self.sequence.to_le_bytes());
        r.extend(time_ns.to_le_bytes()); // log time
        r.extend(time_ns.to_le_bytes()); // publish time
        r.extend(data);
        self.sequence += 1;
        self.write(&r)
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// Ends the data section, writes the summary and the footer; returns the output.
    pub fn finish(mut self) -> io::Result<W> {
        // A CRC of 0 means "not computed" (the spec allows it).
        self.write(&record(op::DATA_END, &0u32.to_le_bytes()))?;
        let summary_start = if self.summary.is_empty() { 0 } else { self.at };
        let summary = std::mem::take(&mut self.summary);
        self.write(&summary)?;
        let mut f = summary_start.to_le_bytes().to_vec();
        f.extend(0u64.to_le_bytes()); // no summary offset section
        f.extend(0u32.to_le_bytes());
        self.write(&record(op::FOOTER, &f))?;
        self.write(MAGIC)?;
        self.out.flush()?;
        Ok(self.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_is_framed_by_magic_and_its_records_add_up() {
        let json = Schema { name: "t", encoding: "jsonschema", data: "{}".into() };
        let mut w = McapWriter::new(Vec::new(), "").unwrap();
        let a = w.channel("/a", &json, "json").unwrap();
        assert_eq!(w.channel("/a", &json, "json").unwrap(), a, "a channel is declared once");
        let b = w.channel("/b", &json, "json").unwrap();
        w.message(b, 7, b"{}").unwrap();
        let bytes = w.finish().unwrap();
        assert!(bytes.starts_with(MAGIC) && bytes.ends_with(MAGIC));
        // Walk the records: each opcode's length leads exactly to the next one.
        let (mut at, mut ops) = (MAGIC.len(), Vec::new());
        while at < bytes.len() - MAGIC.len() {
            let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
            ops.push(bytes[at]);
            at += 9 + len;
        }
        assert_eq!(at, bytes.len() - MAGIC.len());
        use op::*;
        assert_eq!(ops, [HEADER, SCHEMA, CHANNEL, CHANNEL, MESSAGE, DATA_END, SCHEMA, CHANNEL, CHANNEL, FOOTER]);
    }
}
