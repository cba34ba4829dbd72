//! Any MCAP recording (ROS 2 bags in MCAP storage, Foxglove logs, …), summarised for a person
//! who will write a map from its topics into a store: per topic its schema's name and
//! encoding, the message encoding, the message count, the rate, the time span, and the fields
//! of its schema read from the schema text stored in the file (`ros2msg` definitions,
//! `jsonschema` properties, a `protobuf` `FileDescriptorSet`). One pass over the messages,
//! memory independent of the log's size.
use crate::{Error, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// One topic of a recording.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TopicSummary {
    /// Topic name.
    pub topic: String,
    /// Its schema's name (e.g. `sensor_msgs/msg/JointState`), if it has one.
    pub schema: Option<String>,
    /// `ros2msg`, `protobuf`, `jsonschema`, …
    pub schema_encoding: Option<String>,
    /// `cdr`, `protobuf`, `json`, …
    pub message_encoding: String,
    /// Messages on it.
    pub messages: u64,
    /// Log time of its first and last message, ns.
    pub first_ns: Option<u64>,
    /// See `first_ns`.
    pub last_ns: Option<u64>,
    /// Mean rate over its span: (messages − 1) / span.
    pub rate_hz: Option<f64>,
    /// The schema's top-level fields, `(name, type)`, where the schema encoding is one read here.
    pub fields: Vec<(String, String)>,
}

/// A recording.
#[derive(Debug, Clone, serde::Serialize)]
pub struct McapLogSummary {
    /// Messages in all.
    pub messages: u64,
    /// First and last log time, ns.
    pub start_ns: Option<u64>,
    /// See `start_ns`.
    pub end_ns: Option<u64>,
    /// Topics, by name.
    pub topics: Vec<TopicSummary>,
}

/// Runs `f`, turning a panic inside it into `None` without printing it: the mcap crate's
/// linear reader panics on some corrupt record lengths (a slice index past a short buffer).
fn guarded<T>(f: impl FnOnce() -> T) -> Option<T> {
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    std::panic::set_hook(hook);
    r.ok()
}

/// Whether the MCAP file at `path` should be read as a pbrl store: it has the store's
/// transition topic, or its summary cannot be read (then the store reader says what is wrong).
pub fn is_pbrl_store(path: &Path) -> bool {
    let Ok(bytes) = std::fs::read(path) else { return true };
    if check_records(path, &bytes).is_err() {
        return true;
    }
    match guarded(|| mcap::Summary::read(&bytes).map(|s| s.map(|s| s.channels.values().any(|c| c.topic == "/pbrl/transition")))) {
        Some(Ok(Some(store))) => store,
        _ => true,
    }
}

/// Checks the top-level records of an MCAP file before the mcap crate reads it: every
/// record length must fit in the file, and a chunk's uncompressed size must be plausible
/// for its compressed size (that crate allocates what a chunk header says, so one corrupt
/// size would abort the process).
fn check_records(path: &Path, b: &[u8]) -> Result<()> {
    let bad = |m: String| Error::format(path, m);
    let magic = mcap::MAGIC.len();
    if b.len() < 2 * magic || &b[..magic] != mcap::MAGIC {
        return Err(bad("not an MCAP file (bad start magic)".into()));
    }
    let end = b.len() - magic;
    if &b[end..] != mcap::MAGIC {
        return Err(bad("MCAP file is truncated or was not finished (no end magic)".into()));
    }
    let mut pos = magic;
    while pos < end {
        if pos + 9 > end {
            return Err(bad(format!("record at byte {pos} is cut short")));
        }
        let (op, len) = (b[pos], u64::from_le_bytes(b[pos + 1..pos + 9].try_into().expect("8 bytes")));
        let body = pos + 9;
        if len > (end - body) as u64 {
            return Err(bad(format!("record at byte {pos} (opcode {op:#04x}) says {len} bytes, the file has {} left", end - body)));
        }
        if op == 0x06 && len >= 32 {
            // chunk: message_start_time, message_end_time, uncompressed_size, uncompressed_crc, ...
            let uncompressed = u64::from_le_bytes(b[body + 16..body + 24].try_into().expect("8 bytes"));
            if uncompressed > (len.saturating_mul(1024)).max(1 << 20) {
                return Err(bad(format!("chunk at byte {pos} says {uncompressed} bytes uncompressed from {len} (corrupt chunk header)")));
            }
            // then uncompressed_crc (4), the compression's name (u32 length + text), and the
            // records (u64 length + bytes), which must fill the rest of the chunk exactly
            let clen = u32::from_le_bytes(b[body + 28..body + 32].try_into().expect("4 bytes")) as u64;
            let records_at = 32u64.saturating_add(clen);
            let fits = records_at.saturating_add(8) <= len && {
                let at = body + records_at as usize;
                u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes")) == len - records_at - 8
            };
            if !fits {
                return Err(bad(format!("chunk at byte {pos}: its compression name and records do not fill its {len} bytes (corrupt chunk header)")));
            }
            // a zstd frame that states its content size must state the chunk's
            let name = &b[body + 32..body + 32 + clen as usize];
            let data = &b[body + records_at as usize + 8..body + len as usize];
            // the chunk's own records must each fit in it (the mcap crate reserves what an
            // inner record's length says): decompressed here into a buffer of the checked size
            let inner: std::borrow::Cow<[u8]> = match name {
                b"" => std::borrow::Cow::Borrowed(data),
                b"zstd" => std::borrow::Cow::Owned(zstd::bulk::decompress(data, uncompressed as usize).map_err(|e| bad(format!("chunk at byte {pos}: {e}")))?),
                other => return Err(bad(format!("chunk at byte {pos}: compression '{}' is not read here", crate::excerpt(&String::from_utf8_lossy(other))))),
            };
            let mut at = 0usize;
            while at < inner.len() {
                let fits = at + 9 <= inner.len() && u64::from_le_bytes(inner[at + 1..at + 9].try_into().expect("8 bytes")) <= (inner.len() - at - 9) as u64;
                if !fits {
                    return Err(bad(format!("chunk at byte {pos}: a record inside it runs past its end (corrupt chunk)")));
                }
                at += 9 + u64::from_le_bytes(inner[at + 1..at + 9].try_into().expect("8 bytes")) as usize;
            }
        }
        pos = body + len as usize;
    }
    Ok(())
}

/// Summarises the recording at `path`.
pub fn summarize(path: &Path) -> Result<McapLogSummary> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    check_records(path, &bytes)?;
    drop(bytes);
    guarded(|| summarize_unguarded(path)).unwrap_or_else(|| Err(Error::format(path, "corrupt MCAP file (the reader stopped on a malformed record)")))
}

fn summarize_unguarded(path: &Path) -> Result<McapLogSummary> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    // SAFETY: the file is only read; a file truncated under us is an I/O error at worst.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
    let mut topics: BTreeMap<u16, TopicSummary> = BTreeMap::new();
    let (mut messages, mut start, mut end) = (0u64, None::<u64>, None::<u64>);
    for m in mcap::MessageStream::new(&map).map_err(|e| Error::format(path, format!("not a readable MCAP file: {e}")))? {
        let m = m.map_err(|e| Error::format(path, format!("corrupt MCAP file: {e}")))?;
        let c = &m.channel;
        let t = topics.entry(c.id).or_insert_with(|| TopicSummary {
            topic: c.topic.clone(),
            schema: c.schema.as_ref().map(|s| s.name.clone()),
            schema_encoding: c.schema.as_ref().map(|s| s.encoding.clone()),
            message_encoding: c.message_encoding.clone(),
            messages: 0,
            first_ns: None,
            last_ns: None,
            rate_hz: None,
            fields: c.schema.as_ref().map(|s| schema_fields(&s.encoding, &s.name, &s.data)).unwrap_or_default(),
        });
        t.messages += 1;
        t.first_ns = Some(t.first_ns.map_or(m.log_time, |f| f.min(m.log_time)));
        t.last_ns = Some(t.last_ns.map_or(m.log_time, |l| l.max(m.log_time)));
        messages += 1;
        start = Some(start.map_or(m.log_time, |s| s.min(m.log_time)));
        end = Some(end.map_or(m.log_time, |e| e.max(m.log_time)));
    }
    let mut topics: Vec<TopicSummary> = topics.into_values().collect();
    for t in &mut topics {
        if let (Some(a), Some(b)) = (t.first_ns, t.last_ns) {
            t.rate_hz = (b > a && t.messages > 1).then(|| (t.messages - 1) as f64 / ((b - a) as f64 / 1e9));
        }
    }
    topics.sort_by(|a, b| a.topic.cmp(&b.topic));
    Ok(McapLogSummary { messages, start_ns: start, end_ns: end, topics })
}

/// The top-level fields of a schema, `(name, type)`; empty for an encoding not read here or
/// a schema that does not parse.
pub fn schema_fields(encoding: &str, name: &str, data: &[u8]) -> Vec<(String, String)> {
    match encoding {
        "ros2msg" | "ros1msg" => ros_msg_fields(&String::from_utf8_lossy(data)),
        "jsonschema" => serde_json::from_slice::<serde_json::Value>(data)
            .ok()
            .and_then(|v| v.get("properties").and_then(|p| p.as_object()).cloned())
            .map(|p| p.iter().map(|(k, v)| (k.clone(), json_schema_type(v))).collect())
            .unwrap_or_default(),
        "protobuf" => protobuf_fields(name, data),
        _ => Vec::new(),
    }
}

/// A JSON-schema property's type as a map's author needs it: an object by its title where it
/// has one (Foxglove's `time`), a base64 string as bytes, an array with its items' type.
fn json_schema_type(v: &serde_json::Value) -> String {
    let ty = v.get("type").and_then(|t| t.as_str()).unwrap_or("object");
    match ty {
        "object" => v.get("title").and_then(|t| t.as_str()).unwrap_or("object").to_string(),
        "string" if v.get("contentEncoding").and_then(|e| e.as_str()) == Some("base64") => "bytes (base64)".into(),
        "array" => match v.get("items") {
            Some(items) => format!("{}[]", json_schema_type(items)),
            None => "array".into(),
        },
        _ => ty.to_string(),
    }
}

/// `type name` lines of a ROS message definition, before its first `===` separator (the
/// definitions of the types it uses follow that); comments and constants left out.
fn ros_msg_fields(text: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for line in text.lines() {
        if line.starts_with("===") {
            break;
        }
        let line = line.split('#').next().unwrap_or("").trim();
        let mut parts = line.split_whitespace();
        let (Some(ty), Some(name)) = (parts.next(), parts.next()) else { continue };
        if name.contains('=') || parts.next().is_some_and(|p| p.starts_with('=')) {
            continue; // a constant
        }
        out.push((name.to_string(), ty.to_string()));
    }
    out
}

/// The fields of message `name` in a serialised `FileDescriptorSet`.
fn protobuf_fields(name: &str, data: &[u8]) -> Vec<(String, String)> {
    use prost::Message;
    let Ok(set) = prost_types::FileDescriptorSet::decode(data) else { return Vec::new() };
    for file in &set.file {
        let package = file.package.clone().unwrap_or_default();
        for m in &file.message_type {
            let full = if package.is_empty() { m.name().to_string() } else { format!("{package}.{}", m.name()) };
            if full != name {
                continue;
            }
            return m
                .field
                .iter()
                .map(|f| {
                    let ty = match f.type_name.as_deref() {
                        Some(t) if !t.is_empty() => t.trim_start_matches('.').to_string(),
                        _ => format!("{:?}", f.r#type()).to_lowercase(),
                    };
                    let repeated = f.label() == prost_types::field_descriptor_proto::Label::Repeated;
                    (f.name().to_string(), if repeated { format!("{ty}[]") } else { ty })
                })
                .collect();
        }
    }
    Vec::new()
}

#[cfg(test)]
mod tests {
    use super::ros_msg_fields;

    #[test]
    fn ros_definitions_give_their_own_fields_only() {
        let text = "# comment\nstd_msgs/Header header\nuint8 MODE_A=1\nfloat64[] position  # rad\nstring name\n====\nMSG: std_msgs/Header\nint32 sec\n";
        let f = ros_msg_fields(text);
        assert_eq!(f, vec![("header".to_string(), "std_msgs/Header".to_string()), ("position".into(), "float64[]".into()), ("name".into(), "string".into())]);
    }
}
