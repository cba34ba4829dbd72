//! ROS 2 messages in CDR, decoded from the message definitions an MCAP file stores as its
//! schemas (`ros2msg` encoding: the root type's `.msg` text, then `MSG: pkg/Type` sections
//! for every type it uses, separated by `===` lines, as `ros2 bag record` writes them).
//!
//! No compiled message types: the definition text is parsed ([`MsgDefs::parse`]) and a
//! message decoded into a [`Value`] tree ([`MsgDefs::decode`]). CDR (XCDR1, the ROS 2
//! default): a 4-byte encapsulation header (`00 01` little-endian, `00 00` big-endian), then
//! the fields in order, each primitive aligned to its own size counted from the end of the
//! header; a string is a `uint32` length (with its NUL) and its bytes; a sequence a `uint32`
//! count and its elements; a fixed array its elements only. Written from the OMG CDR rules
//! and the ROS 2 `.msg` grammar (design.ros2.org "Interface definition"); `wstring` is not
//! read.
use std::collections::HashMap;
use std::sync::Arc;

/// A decoded value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// Any number or bool (bool as 0 / 1).
    Num(f64),
    /// A string.
    Str(String),
    /// An array or sequence.
    Seq(Vec<Value>),
    /// A run of bytes: a CDR `uint8[]` / `byte[]` sequence, a protobuf `bytes` field (an
    /// image's encoded data).
    Bytes(Vec<u8>),
    /// A nested message: its fields in order (names shared with the definitions: decoding
    /// allocates no name).
    Msg(Vec<(Arc<str>, Value)>),
}

impl Value {
    /// The value at a dotted path (`linear.x`, `position`, `position[1]`), `None` when a part
    /// is missing.
    pub fn at(&self, path: &str) -> Option<&Value> {
        let mut v = self;
        for part in path.split('.').filter(|p| !p.is_empty()) {
            let (name, index) = match part.split_once('[') {
                Some((n, rest)) => (n, Some(rest.trim_end_matches(']').parse::<usize>().ok()?)),
                None => (part, None),
            };
            if !name.is_empty() {
                v = match v {
                    Value::Msg(fields) => &fields.iter().find(|(k, _)| &**k == name)?.1,
                    _ => return None,
                };
            }
            if let Some(i) = index {
                v = match v {
                    Value::Seq(items) => items.get(i)?,
                    _ => return None, // (a byte run is a whole: map it, not one of its bytes)
                };
            }
        }
        Some(v)
    }

    /// The numbers of a number, of an array of numbers, or of a message whose fields are all
    /// numbers (a `Vector3`: x, y, z in order), flattened; `None` where a string is inside.
    pub fn numbers(&self) -> Option<Vec<f64>> {
        match self {
            Value::Num(x) => Some(vec![*x]),
            Value::Seq(items) => {
                let mut out = Vec::with_capacity(items.len());
                for i in items {
                    out.extend(i.numbers()?);
                }
                Some(out)
            }
            Value::Msg(fields) => {
                let mut out = Vec::new();
                for (_, v) in fields {
                    out.extend(v.numbers()?);
                }
                Some(out)
            }
            Value::Bytes(b) => Some(b.iter().map(|&x| f64::from(x)).collect()),
            Value::Str(_) => None,
        }
    }

    /// The bytes of a byte run, of a base64 string (how JSON carries bytes: Foxglove's JSON
    /// schemas mark them `contentEncoding: base64`), or of an array of numbers in 0..=255.
    pub fn bytes(&self) -> Option<Vec<u8>> {
        match self {
            Value::Bytes(b) => Some(b.clone()),
            Value::Str(s) => base64_decode(s),
            Value::Seq(items) => items.iter().map(|i| match i {
                Value::Num(x) if x.fract() == 0.0 && (0.0..=255.0).contains(x) => Some(*x as u8),
                _ => None,
            }).collect(),
            _ => None,
        }
    }

    /// The field names of a message, for error messages.
    pub fn field_names(&self) -> Vec<String> {
        match self {
            Value::Msg(fields) => fields.iter().map(|(k, _)| k.to_string()).collect(),
            _ => Vec::new(),
        }
    }
}

/// Standard base64 (RFC 4648, with or without padding); `None` on any other character.
pub fn base64_decode(s: &str) -> Option<Vec<u8>> {
    let mut out = Vec::with_capacity(s.len() / 4 * 3);
    let (mut acc, mut bits) = (0u32, 0u32);
    for c in s.bytes().filter(|c| !c.is_ascii_whitespace()) {
        let v = match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            b'=' => break,
            _ => return None,
        };
        acc = (acc << 6) | u32::from(v);
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    Some(out)
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Prim {
    Bool,
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Prim {
    fn parse(t: &str) -> Option<Prim> {
        Some(match t {
            "bool" => Prim::Bool,
            "int8" => Prim::I8,
            "uint8" | "byte" | "char" => Prim::U8,
            "int16" => Prim::I16,
            "uint16" => Prim::U16,
            "int32" => Prim::I32,
            "uint32" => Prim::U32,
            "int64" => Prim::I64,
            "uint64" => Prim::U64,
            "float32" => Prim::F32,
            "float64" => Prim::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Prim::Bool | Prim::I8 | Prim::U8 => 1,
            Prim::I16 | Prim::U16 => 2,
            Prim::I32 | Prim::U32 | Prim::F32 => 4,
            Prim::I64 | Prim::U64 | Prim::F64 => 8,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Ty {
    Prim(Prim),
    Str,
    Msg(String),
}

#[derive(Debug, Clone, PartialEq)]
enum Shape {
    One,
    Fixed(usize),
    Seq,
}

#[derive(Debug, Clone)]
struct Field {
    name: Arc<str>,
    ty: Ty,
    shape: Shape,
}

/// A parsed set of message definitions.
#[derive(Debug, Clone)]
pub struct MsgDefs {
    root: String,
    types: HashMap<String, Vec<Field>>,
}

/// `pkg/msg/Type` and `pkg/Type` as one key, `pkg/Type`.
fn key(name: &str) -> String {
    let parts: Vec<&str> = name.split('/').collect();
    match parts.as_slice() {
        [pkg, "msg", t] => format!("{pkg}/{t}"),
        _ => name.to_string(),
    }
}

impl MsgDefs {
    /// Parses the definition text of `root` (e.g. `sensor_msgs/msg/JointState`).
    pub fn parse(root: &str, text: &str) -> Result<MsgDefs, String> {
        let root = key(root);
        let mut sections: Vec<(String, Vec<&str>)> = vec![(root.clone(), Vec::new())];
        for line in text.lines() {
            if line.starts_with("===") {
                sections.push((String::new(), Vec::new()));
                continue;
            }
            let last = sections.last_mut().expect("one section at least");
            if let (true, Some(name)) = (last.0.is_empty(), line.trim().strip_prefix("MSG:")) {
                last.0 = key(name.trim());
                continue;
            }
            last.1.push(line);
        }
        let mut types = HashMap::new();
        for (name, lines) in &sections {
            if name.is_empty() {
                return Err("a definition section has no 'MSG: pkg/Type' line".into());
            }
            let pkg = name.split('/').next().unwrap_or("");
            let mut fields = Vec::new();
            for raw in lines {
                let line = raw.split('#').next().unwrap_or("").trim();
                if line.is_empty() {
                    continue;
                }
                let mut parts = line.split_whitespace();
                let (Some(ty), Some(fname)) = (parts.next(), parts.next()) else { return Err(format!("{name}: cannot read the line {line:?}")) };
                if fname.contains('=') || parts.clone().next().is_some_and(|p| p.starts_with('=')) {
                    continue; // a constant
                }
                let (base, shape) = match ty.find('[') {
                    Some(i) => {
                        let inside = &ty[i + 1..ty.len() - 1];
                        let shape = if inside.is_empty() || inside.starts_with("<=") { Shape::Seq } else { Shape::Fixed(inside.parse().map_err(|_| format!("{name}: bad array size in {ty:?}"))?) };
                        (&ty[..i], shape)
                    }
                    None => (ty, Shape::One),
                };
                let base = base.split("<=").next().unwrap_or(base); // string<=N
                let t = if let Some(p) = Prim::parse(base) {
                    Ty::Prim(p)
                } else if base == "string" {
                    Ty::Str
                } else if base == "wstring" {
                    return Err(format!("{name}.{fname}: wstring is not read"));
                } else if base == "Header" {
                    Ty::Msg("std_msgs/Header".into())
                } else if base.contains('/') {
                    Ty::Msg(key(base))
                } else {
                    Ty::Msg(format!("{pkg}/{base}"))
                };
                fields.push(Field { name: fname.into(), ty: t, shape });
            }
            types.insert(name.clone(), fields);
        }
        let defs = MsgDefs { root, types };
        // every nested type has its definition
        for fields in defs.types.values() {
            for f in fields {
                if let Ty::Msg(t) = &f.ty {
                    if !defs.types.contains_key(t) {
                        return Err(format!("type {t} (field {}) has no definition in the schema", f.name));
                    }
                }
            }
        }
        Ok(defs)
    }

    /// Decodes one CDR message of the root type.
    pub fn decode(&self, bytes: &[u8]) -> Result<Value, String> {
        if bytes.len() < 4 {
            return Err(format!("a CDR message of {} bytes has no encapsulation header", bytes.len()));
        }
        let little = match bytes[1] {
            0 => false,
            1 => true,
            k => return Err(format!("encapsulation kind {k} is not plain CDR (0 or 1)")),
        };
        let mut r = Reader { data: &bytes[4..], pos: 0, little };
        let v = self.message(&mut r, &self.root, 0)?;
        Ok(v)
    }

    fn message(&self, r: &mut Reader<'_>, name: &str, depth: usize) -> Result<Value, String> {
        if depth > 32 {
            return Err("messages nested more than 32 deep".into());
        }
        let fields = &self.types[name];
        let mut out = Vec::with_capacity(fields.len());
        for f in fields {
            let v = match f.shape {
                Shape::One => self.one(r, &f.ty, depth)?,
                Shape::Fixed(n) => Value::Seq((0..n).map(|_| self.one(r, &f.ty, depth)).collect::<Result<_, _>>()?),
                Shape::Seq => {
                    let n = r.u32()? as usize;
                    if n > r.data.len() {
                        return Err(format!("{name}.{}: a sequence of {n} elements in a message of {} bytes", f.name, r.data.len()));
                    }
                    if let Ty::Prim(Prim::U8) = f.ty {
                        // a byte run (an image's data): kept as bytes
                        Value::Bytes(r.take(n)?.to_vec())
                    } else if let Ty::Prim(p) = f.ty {
                        // numbers in bulk: one alignment, then back to back
                        r.align(p.size());
                        Value::Seq((0..n).map(|_| r.prim(p).map(Value::Num)).collect::<Result<_, _>>()?)
                    } else {
                        Value::Seq((0..n).map(|_| self.one(r, &f.ty, depth)).collect::<Result<_, _>>()?)
                    }
                }
            };
            out.push((f.name.clone(), v));
        }
        Ok(Value::Msg(out))
    }

    fn one(&self, r: &mut Reader<'_>, ty: &Ty, depth: usize) -> Result<Value, String> {
        match ty {
            Ty::Prim(p) => r.prim(*p).map(Value::Num),
            Ty::Str => r.string().map(Value::Str),
            Ty::Msg(t) => self.message(r, t, depth + 1),
        }
    }
}

struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
    little: bool,
}

impl Reader<'_> {
    fn align(&mut self, n: usize) {
        self.pos = self.pos.div_ceil(n) * n;
    }

    fn take(&mut self, n: usize) -> Result<&[u8], String> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len()).ok_or_else(|| format!("the message ends at byte {} of {} bytes it needs", self.data.len(), self.pos + n))?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u32(&mut self) -> Result<u32, String> {
        self.prim(Prim::U32).map(|v| v as u32)
    }

    fn prim(&mut self, p: Prim) -> Result<f64, String> {
        let n = p.size();
        self.align(n);
        let little = self.little;
        let b = self.take(n)?;
        let mut a = [0u8; 8];
        a[..n].copy_from_slice(b);
        if !little {
            a[..n].reverse();
        }
        Ok(match p {
            Prim::Bool | Prim::U8 => a[0] as f64,
            Prim::I8 => a[0] as i8 as f64,
            Prim::I16 => i16::from_le_bytes([a[0], a[1]]) as f64,
            Prim::U16 => u16::from_le_bytes([a[0], a[1]]) as f64,
            Prim::I32 => i32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Prim::U32 => u32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Prim::F32 => f32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Prim::I64 => i64::from_le_bytes(a) as f64,
            Prim::U64 => u64::from_le_bytes(a) as f64,
            Prim::F64 => f64::from_le_bytes(a),
        })
    }

    fn string(&mut self) -> Result<String, String> {
        let n = self.u32()? as usize;
        let b = self.take(n)?;
        let b = b.strip_suffix(&[0]).unwrap_or(b);
        Ok(String::from_utf8_lossy(b).into_owned())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWIST: &str = "Vector3 linear\nVector3 angular\n===\nMSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n";

    #[test]
    fn a_hand_written_cdr_message_decodes() {
        // JointState-like: a header with a string, then a sequence of doubles after padding
        let text = "std_msgs/Header header\nfloat64[] position\nint16 k=3\n===\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n===\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";
        let defs = MsgDefs::parse("sensor_msgs/msg/JointState", text).unwrap();
        let mut b = vec![0u8, 1, 0, 0];
        b.extend(7i32.to_le_bytes()); // sec
        b.extend(9u32.to_le_bytes()); // nanosec
        b.extend(3u32.to_le_bytes()); // "ab\0"
        b.extend(b"ab\0");
        b.push(0); // pad to 4 for the count (offset 15 -> 16)
        b.extend(2u32.to_le_bytes());
        b.extend([0u8; 4]); // pad to 8 for the doubles (offset 20 -> 24)
        b.extend(1.5f64.to_le_bytes());
        b.extend((-2.0f64).to_le_bytes());
        let v = defs.decode(&b).unwrap();
        assert_eq!(v.at("header.stamp.sec"), Some(&Value::Num(7.0)));
        assert_eq!(v.at("header.frame_id"), Some(&Value::Str("ab".into())));
        assert_eq!(v.at("position").unwrap().numbers(), Some(vec![1.5, -2.0]));
        assert_eq!(v.at("position[1]"), Some(&Value::Num(-2.0)));
        assert_eq!(v.field_names(), ["header", "position"]);
        // cut short: an error, not a panic
        assert!(defs.decode(&b[..b.len() - 3]).unwrap_err().contains("ends at byte"));
    }

    #[test]
    fn big_endian_and_nested_types_of_the_same_package() {
        let defs = MsgDefs::parse("geometry_msgs/msg/Twist", TWIST).unwrap();
        let mut b = vec![0u8, 0, 0, 0];
        for x in [1.0f64, 2.0, 3.0, 4.0, 5.0, 6.0] {
            b.extend(x.to_be_bytes());
        }
        let v = defs.decode(&b).unwrap();
        assert_eq!(v.at("angular.y"), Some(&Value::Num(5.0)));
        assert_eq!(v.at("linear").unwrap().numbers(), Some(vec![1.0, 2.0, 3.0]));
        assert!(MsgDefs::parse("a/msg/B", "Missing m\n").unwrap_err().contains("a/Missing"));
    }
}
