//! Protobuf messages decoded by reflection from the `FileDescriptorSet` an MCAP file stores as
//! a `protobuf` schema (Foxglove logs), into the same [`Value`] tree as ROS 2 messages.
//!
//! The wire format (protobuf.dev "Encoding"): each field a varint key `number << 3 | wire
//! type`, then a varint (0), 8 bytes (1), a length-delimited run (2: strings, bytes, nested
//! messages and packed repeated scalars) or 4 bytes (5). proto3 defaults stand in for absent
//! fields (0, empty, a message of defaults), so every message has every field of its
//! descriptor, in descriptor order. Unknown field numbers are skipped.
use crate::ros2msg::Value;
use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::DescriptorProto;
use std::collections::HashMap;

#[derive(Debug, Clone)]
struct Field {
    number: u32,
    name: std::sync::Arc<str>,
    ty: Type,
    /// Full name of a message type (no leading dot).
    message: Option<String>,
    repeated: bool,
}

/// The message types of one schema.
#[derive(Debug, Clone)]
pub struct ProtoDefs {
    root: String,
    messages: HashMap<String, Vec<Field>>,
}

fn collect(prefix: &str, m: &DescriptorProto, out: &mut HashMap<String, Vec<Field>>) {
    let full = if prefix.is_empty() { m.name().to_string() } else { format!("{prefix}.{}", m.name()) };
    let fields = m
        .field
        .iter()
        .map(|f| Field {
            number: f.number() as u32,
            name: f.name().into(),
            ty: f.r#type(),
            message: f.type_name.as_deref().filter(|t| !t.is_empty()).map(|t| t.trim_start_matches('.').to_string()),
            repeated: f.label() == Label::Repeated,
        })
        .collect();
    for n in &m.nested_type {
        collect(&full, n, out);
    }
    out.insert(full, fields);
}

impl ProtoDefs {
    /// The types of a serialised `FileDescriptorSet`, rooted at message `root` (full name).
    pub fn parse(root: &str, fds: &[u8]) -> Result<ProtoDefs, String> {
        let set = prost_types::FileDescriptorSet::decode(fds).map_err(|e| format!("the schema is not a FileDescriptorSet: {e}"))?;
        let mut messages = HashMap::new();
        for file in &set.file {
            for m in &file.message_type {
                collect(file.package(), m, &mut messages);
            }
        }
        if !messages.contains_key(root) {
            return Err(format!("the schema's descriptors have no message '{root}'"));
        }
        for fields in messages.values() {
            for f in fields {
                if f.ty == Type::Message && !f.message.as_ref().is_some_and(|m| messages.contains_key(m)) {
                    return Err(format!("field '{}' is of a message type the schema does not define ({:?})", f.name, f.message));
                }
            }
        }
        Ok(ProtoDefs { root: root.to_string(), messages })
    }

    /// Decodes one message of the root type.
    pub fn decode(&self, bytes: &[u8]) -> Result<Value, String> {
        self.message(&self.root, bytes, 0)
    }

    fn default_of(&self, f: &Field, depth: usize) -> Value {
        if f.repeated {
            return Value::Seq(Vec::new());
        }
        match (f.ty, &f.message) {
            (Type::String, _) => Value::Str(String::new()),
            (Type::Bytes, _) => Value::Bytes(Vec::new()),
            (Type::Message, Some(m)) if depth < 16 => Value::Msg(self.messages[m].iter().map(|g| (g.name.clone(), self.default_of(g, depth + 1))).collect()),
            (Type::Message, _) => Value::Msg(Vec::new()),
            _ => Value::Num(0.0),
        }
    }

    fn message(&self, name: &str, mut b: &[u8], depth: usize) -> Result<Value, String> {
        if depth > 32 {
            return Err("messages nested more than 32 deep".into());
        }
        let fields = &self.messages[name];
        let mut got: Vec<Option<Value>> = vec![None; fields.len()];
        while !b.is_empty() {
            let key = varint(&mut b)?;
            let (number, wire) = ((key >> 3) as u32, (key & 7) as u8);
            let Some(i) = fields.iter().position(|f| f.number == number) else {
                skip(&mut b, wire)?;
                continue;
            };
            let f = &fields[i];
            let one = |b: &mut &[u8], wire: u8| -> Result<Value, String> {
                Ok(match (f.ty, wire) {
                    (Type::Message, 2) => {
                        let run = delimited(b)?;
                        self.message(f.message.as_deref().expect("checked at parse"), run, depth + 1)?
                    }
                    (Type::String, 2) => Value::Str(String::from_utf8_lossy(delimited(b)?).into_owned()),
                    (Type::Bytes, 2) => Value::Bytes(delimited(b)?.to_vec()),
                    (t, w) => Value::Num(scalar(t, w, b)?),
                })
            };
            if f.repeated {
                let items = match got[i].get_or_insert_with(|| Value::Seq(Vec::new())) {
                    Value::Seq(v) => v,
                    _ => unreachable!("a repeated field holds a sequence"),
                };
                if wire == 2 && !matches!(f.ty, Type::Message | Type::String | Type::Bytes) {
                    let mut run = delimited(&mut b)?; // packed
                    let w = packed_wire(f.ty);
                    while !run.is_empty() {
                        items.push(Value::Num(scalar(f.ty, w, &mut run)?));
                    }
                } else {
                    items.push(one(&mut b, wire)?);
                }
            } else {
                got[i] = Some(one(&mut b, wire)?);
            }
        }
        Ok(Value::Msg(fields.iter().zip(got).map(|(f, v)| (f.name.clone(), v.unwrap_or_else(|| self.default_of(f, depth + 1)))).collect()))
    }
}

fn packed_wire(t: Type) -> u8 {
    match t {
        Type::Double | Type::Fixed64 | Type::Sfixed64 => 1,
        Type::Float | Type::Fixed32 | Type::Sfixed32 => 5,
        _ => 0,
    }
}

fn varint(b: &mut &[u8]) -> Result<u64, String> {
    let mut x = 0u64;
    for shift in (0..64).step_by(7) {
        let (&byte, rest) = b.split_first().ok_or("the message ends inside a varint")?;
        *b = rest;
        x |= ((byte & 0x7f) as u64) << shift;
        if byte & 0x80 == 0 {
            return Ok(x);
        }
    }
    Err("a varint longer than 10 bytes".into())
}

fn take<'a>(b: &mut &'a [u8], n: usize) -> Result<&'a [u8], String> {
    if b.len() < n {
        return Err(format!("the message ends {} bytes short", n - b.len()));
    }
    let (head, rest) = b.split_at(n);
    *b = rest;
    Ok(head)
}

fn delimited<'a>(b: &mut &'a [u8]) -> Result<&'a [u8], String> {
    let n = varint(b)? as usize;
    take(b, n)
}

fn skip(b: &mut &[u8], wire: u8) -> Result<(), String> {
    match wire {
        0 => varint(b).map(|_| ()),
        1 => take(b, 8).map(|_| ()),
        2 => delimited(b).map(|_| ()),
        5 => take(b, 4).map(|_| ()),
        w => Err(format!("wire type {w} is not read (groups are deprecated)")),
    }
}

fn scalar(t: Type, wire: u8, b: &mut &[u8]) -> Result<f64, String> {
    let bad = || format!("a {t:?} field sent with wire type {wire}");
    Ok(match (t, wire) {
        (Type::Double, 1) => f64::from_le_bytes(take(b, 8)?.try_into().expect("8 bytes")),
        (Type::Float, 5) => f32::from_le_bytes(take(b, 4)?.try_into().expect("4 bytes")) as f64,
        (Type::Fixed64, 1) => u64::from_le_bytes(take(b, 8)?.try_into().expect("8 bytes")) as f64,
        (Type::Sfixed64, 1) => i64::from_le_bytes(take(b, 8)?.try_into().expect("8 bytes")) as f64,
        (Type::Fixed32, 5) => u32::from_le_bytes(take(b, 4)?.try_into().expect("4 bytes")) as f64,
        (Type::Sfixed32, 5) => i32::from_le_bytes(take(b, 4)?.try_into().expect("4 bytes")) as f64,
        (Type::Int64 | Type::Enum, 0) => varint(b)? as i64 as f64,
        (Type::Int32, 0) => varint(b)? as i64 as i32 as f64,
        (Type::Uint64, 0) => varint(b)? as f64,
        (Type::Uint32, 0) => varint(b)? as u32 as f64,
        (Type::Bool, 0) => (varint(b)? != 0) as u8 as f64,
        (Type::Sint32 | Type::Sint64, 0) => {
            let z = varint(b)?;
            ((z >> 1) as i64 ^ -((z & 1) as i64)) as f64
        }
        _ => return Err(bad()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost_types::{FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

    fn field(name: &str, number: i32, ty: Type, label: Label, type_name: Option<&str>) -> FieldDescriptorProto {
        FieldDescriptorProto { name: Some(name.into()), number: Some(number), r#type: Some(ty as i32), label: Some(label as i32), type_name: type_name.map(str::to_string), ..Default::default() }
    }

    #[test]
    fn a_hand_encoded_message_decodes_with_packed_repeats_and_defaults() {
        let vec3 = DescriptorProto { name: Some("V".into()), field: vec![field("x", 1, Type::Double, Label::Optional, None), field("y", 2, Type::Double, Label::Optional, None)], ..Default::default() };
        let root = DescriptorProto {
            name: Some("Arm".into()),
            field: vec![
                field("joints", 1, Type::Float, Label::Repeated, None),
                field("tip", 2, Type::Message, Label::Optional, Some(".t.V")),
                field("name", 3, Type::String, Label::Optional, None),
                field("step", 4, Type::Sint32, Label::Optional, None),
            ],
            ..Default::default()
        };
        let set = FileDescriptorSet { file: vec![FileDescriptorProto { name: Some("t.proto".into()), package: Some("t".into()), message_type: vec![vec3, root], ..Default::default() }] };
        let defs = ProtoDefs::parse("t.Arm", &set.encode_to_vec()).unwrap();
        let mut b = vec![0x0a, 8]; // field 1, packed floats
        b.extend(1.5f32.to_le_bytes());
        b.extend((-2.0f32).to_le_bytes());
        b.extend([0x12, 9, 0x09]); // field 2, a V of 9 bytes: its field 1 (double)
        b.extend(0.25f64.to_le_bytes());
        b.extend([0x20, 3]); // field 4, sint32 zigzag 3 = -2
        b.extend([0x78, 5]); // field 15, unknown: skipped
        let v = defs.decode(&b).unwrap();
        assert_eq!(v.at("joints").unwrap().numbers(), Some(vec![1.5, -2.0]));
        assert_eq!(v.at("tip.x"), Some(&Value::Num(0.25)));
        assert_eq!(v.at("tip.y"), Some(&Value::Num(0.0)), "absent: its default");
        assert_eq!(v.at("tip").unwrap().numbers(), Some(vec![0.25, 0.0]));
        assert_eq!(v.at("step"), Some(&Value::Num(-2.0)));
        assert_eq!(v.at("name"), Some(&Value::Str(String::new())));
        assert!(defs.decode(&b[..5]).unwrap_err().contains("short"));
        assert!(ProtoDefs::parse("t.Nope", &set.encode_to_vec()).unwrap_err().contains("no message 't.Nope'"));
    }
}
