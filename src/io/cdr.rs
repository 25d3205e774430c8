//! ROS 2 messages in CDR (the plain, XCDR1 encoding that Fast-DDS and
//! Cyclone DDS write), decoded to [`Value`] by the `ros2msg` schema of their
//! MCAP channel.
//!
//! A channel's schema is compiled once into a plan: a table of struct
//! layouts whose nested types are indices into the table, so decoding a
//! message walks the plan without looking any name up. Alignment is counted
//! from the end of the 4-byte encapsulation header, each primitive aligned
//! to its own size. Corrupt input yields an error naming the field path and
//! byte offset; counts are checked against the bytes left before anything
//! is allocated.

use std::collections::HashMap;

use super::Value;
use super::ros2msg::{BaseType, MsgDef, Primitive, Schema, Shape as MsgShape, TypeName};

/// The encapsulation header before the CDR body.
const HEADER_LEN: usize = 4;

/// Deepest nesting of messages a decode follows. Only a recursive type
/// (through a sequence) can reach it, and only with data that says so; the
/// limit keeps such data from exhausting the stack of a decoding thread.
const MAX_DEPTH: usize = 128;

/// Decodes the CDR messages of one ROS 2 type.
#[derive(Debug)]
pub struct Ros2Decoder {
    /// The schema name, for error messages.
    name: String,
    /// Struct layouts; the top-level type is the first.
    types: Vec<StructPlan>,
}

#[derive(Debug)]
struct StructPlan {
    fields: Vec<FieldPlan>,
    /// A lower bound on the bytes one value takes, padding left out, so that
    /// an element count can be checked against the bytes left.
    min_size: usize,
}

#[derive(Debug)]
struct FieldPlan {
    name: String,
    elem: Elem,
    shape: Shape,
}

#[derive(Debug, Clone, Copy)]
enum Elem {
    Prim(Primitive),
    String {
        bound: Option<usize>,
    },
    /// Index into `Ros2Decoder::types`.
    Struct(usize),
}

#[derive(Debug, Clone, Copy)]
enum Shape {
    Single,
    Fixed(usize),
    Seq { bound: Option<usize> },
}

impl Ros2Decoder {
    /// Compiles the schema `schema_name` (`pkg/msg/Name`) from its `ros2msg`
    /// text: every type reachable from the top-level one must be defined
    /// (or be a `builtin_interfaces` time type) and have a finite size.
    pub fn new(schema_name: &str, schema_text: &str) -> Result<Self, String> {
        let schema = Schema::parse(schema_name, schema_text).map_err(|e| e.to_string())?;
        let types = compile(&schema).map_err(|e| format!("ros2msg schema `{schema_name}`: {e}"))?;
        Ok(Ros2Decoder {
            name: schema_name.to_owned(),
            types,
        })
    }

    /// Decodes one message: the encapsulation header, then the top-level
    /// struct. Bytes after it (CDR pads messages to 4 bytes) are ignored.
    pub fn decode(&self, data: &[u8]) -> Result<Value, String> {
        self.decode_message(data).map_err(|e| e.render(&self.name))
    }

    /// Whether the top-level type has exactly `fields`, in order, each a
    /// single primitive or an unbounded sequence of one: then a
    /// [`FlatReader`] reads its messages field by field, as
    /// [`Ros2Decoder::decode`] does, without building a [`Value`].
    pub fn declares(&self, fields: &[FlatField<'_>]) -> bool {
        self.types.first().is_some_and(|t| {
            t.fields.len() == fields.len()
                && t.fields.iter().zip(fields).all(|(f, &(name, p, seq))| {
                    f.name == name
                        && matches!(f.elem, Elem::Prim(q) if q == p)
                        && match f.shape {
                            Shape::Single => !seq,
                            Shape::Seq { bound: None } => seq,
                            _ => false,
                        }
                })
        })
    }

    /// A reader at the first field of one message (after its header);
    /// `None` for a header [`Ros2Decoder::decode`] rejects.
    pub fn flat_reader<'a>(&self, data: &'a [u8]) -> Option<FlatReader<'a>> {
        body_reader(data).ok().map(FlatReader)
    }

    fn decode_message(&self, data: &[u8]) -> Result<Value, DecodeError> {
        let mut r = body_reader(data)?;
        self.read_struct(&mut r, 0, 0)
    }

    fn read_struct(
        &self,
        r: &mut Reader<'_>,
        id: usize,
        depth: usize,
    ) -> Result<Value, DecodeError> {
        if depth > MAX_DEPTH {
            return Err(DecodeError::new(
                r.offset(),
                format!("messages nest more than {MAX_DEPTH} deep"),
            ));
        }
        let Some(plan) = self.types.get(id) else {
            return Err(DecodeError::new(
                r.offset(),
                format!("internal error: no struct plan {id}"),
            ));
        };
        if plan.fields.is_empty() {
            // ROS 2 gives a type without fields one `uint8
            // structure_needs_at_least_one_member`, which means nothing.
            r.take(1)?;
            return Ok(Value::Struct(Vec::new()));
        }
        let mut out = Vec::with_capacity(plan.fields.len());
        for f in &plan.fields {
            let v = self
                .read_field(r, f, depth)
                .map_err(|e| e.in_field(&f.name))?;
            out.push((f.name.clone(), v));
        }
        Ok(Value::Struct(out))
    }

    fn read_field(
        &self,
        r: &mut Reader<'_>,
        f: &FieldPlan,
        depth: usize,
    ) -> Result<Value, DecodeError> {
        match f.shape {
            Shape::Single => match f.elem {
                Elem::Prim(p) => r.scalar(p),
                Elem::String { bound } => r.string(bound).map(Value::String),
                Elem::Struct(id) => self.read_struct(r, id, depth + 1),
            },
            Shape::Fixed(n) => self.read_array(r, f.elem, n, depth),
            Shape::Seq { bound } => {
                r.align(4);
                let at = r.offset();
                let n = r.u32()? as usize;
                if let Some(b) = bound
                    && n > b
                {
                    return Err(DecodeError::new(
                        at,
                        format!("sequence of {n} elements exceeds its bound of {b}"),
                    ));
                }
                self.read_array(r, f.elem, n, depth)
            }
        }
    }

    fn read_array(
        &self,
        r: &mut Reader<'_>,
        elem: Elem,
        n: usize,
        depth: usize,
    ) -> Result<Value, DecodeError> {
        let min_size = match elem {
            Elem::Prim(p) => p.size(),
            Elem::String { .. } => 4,
            Elem::Struct(id) => self.types.get(id).map_or(1, |t| t.min_size),
        };
        // A corrupt count must not allocate far beyond what the message holds.
        if n.saturating_mul(min_size) > r.remaining() {
            return Err(DecodeError::new(
                r.offset(),
                format!(
                    "{n} elements of at least {min_size} bytes each do not fit in the {} bytes left",
                    r.remaining()
                ),
            ));
        }
        match elem {
            Elem::Prim(Primitive::Bool) => Ok(Value::List(
                r.take(n)?.iter().map(|&b| Value::Bool(b != 0)).collect(),
            )),
            Elem::Prim(p) => r.numbers(p, n).map(Value::Floats),
            Elem::String { bound } => {
                let mut items = Vec::with_capacity(n);
                for i in 0..n {
                    items.push(Value::String(r.string(bound).map_err(|e| e.in_index(i))?));
                }
                Ok(Value::List(items))
            }
            Elem::Struct(id) => {
                let mut items = Vec::with_capacity(n);
                for i in 0..n {
                    items.push(
                        self.read_struct(r, id, depth + 1)
                            .map_err(|e| e.in_index(i))?,
                    );
                }
                Ok(Value::List(items))
            }
        }
    }
}

/// A field of a flat message ([`Ros2Decoder::declares`]): name, type, and
/// whether it is an unbounded sequence (else one value).
pub type FlatField<'a> = (&'a str, Primitive, bool);

/// The reader of a message body after its 4-byte encapsulation header.
fn body_reader(data: &[u8]) -> Result<Reader<'_>, DecodeError> {
    let [id0, id1, _options0, _options1, body @ ..] = data else {
        return Err(DecodeError::new(
            0,
            format!(
                "the message is {} bytes, shorter than the 4-byte CDR header",
                data.len()
            ),
        ));
    };
    let big_endian = match (*id0, *id1) {
        (0, 0) => true,
        (0, 1) => false,
        (a, b) => {
            return Err(DecodeError::new(
                0,
                unsupported_encapsulation(u16::from_be_bytes([a, b])),
            ));
        }
    };
    Ok(Reader {
        data: body,
        pos: 0,
        big_endian,
    })
}

/// One message's fields read in order, each as [`Ros2Decoder::decode`]
/// reads it (alignment, byte order, a sequence's count checked against
/// the bytes left); `None` where decode would fail.
pub struct FlatReader<'a>(Reader<'a>);

impl FlatReader<'_> {
    pub fn u32(&mut self) -> Option<u32> {
        self.0.u32().ok()
    }

    pub fn f32(&mut self) -> Option<f32> {
        self.0.f32().ok()
    }

    pub fn bool(&mut self) -> Option<bool> {
        Some(self.0.u8().ok()? != 0)
    }

    /// A `float32[]` into `out` (replacing what it held).
    pub fn f32_seq(&mut self, out: &mut Vec<f32>) -> Option<()> {
        let r = &mut self.0;
        r.align(4);
        let n = r.u32().ok()? as usize;
        out.clear();
        if n == 0 {
            return Some(());
        }
        if n.saturating_mul(4) > r.remaining() {
            return None;
        }
        // After the 4-byte count the elements are aligned already.
        let (chunks, _) = r.take(n * 4).ok()?.as_chunks::<4>();
        if r.big_endian {
            out.extend(chunks.iter().map(|c| f32::from_be_bytes(*c)));
        } else {
            out.extend(chunks.iter().map(|c| f32::from_le_bytes(*c)));
        }
        Some(())
    }
}

fn unsupported_encapsulation(id: u16) -> String {
    let kind = match id {
        0x0002 => " (PL_CDR_BE)",
        0x0003 => " (PL_CDR_LE)",
        0x0006 => " (CDR2_BE, XCDR2)",
        0x0007 => " (CDR2_LE, XCDR2)",
        0x0008 => " (PL_CDR2_BE, XCDR2)",
        0x0009 => " (PL_CDR2_LE, XCDR2)",
        0x000a => " (D_CDR2_BE, XCDR2)",
        0x000b => " (D_CDR2_LE, XCDR2)",
        _ => "",
    };
    format!(
        "CDR encapsulation id {id:#06x}{kind} is not supported; only plain CDR \
         (0x0000 big endian, 0x0001 little endian) is"
    )
}

/// Builds the struct table of every type reachable from the schema's
/// top-level type, then checks that none contains itself except through a
/// sequence, and computes minimum sizes.
fn compile(schema: &Schema) -> Result<Vec<StructPlan>, String> {
    let mut ids: HashMap<TypeName, usize> = HashMap::new();
    let mut pending: Vec<&MsgDef> = vec![schema.root()];
    ids.insert(schema.root().name.clone(), 0);
    let mut types = Vec::new();

    // Types get ids in order of discovery and are laid out in that order,
    // so `types[id]` is the plan of the id handed out.
    let mut next = 0;
    while let Some(&def) = pending.get(next) {
        next += 1;
        let mut fields = Vec::with_capacity(def.fields.len());
        for field in &def.fields {
            let place = || {
                format!(
                    "field `{}` of `{}` (line {})",
                    field.name, def.name, field.line
                )
            };
            let elem = match &field.ty.base {
                BaseType::Primitive(p) => Elem::Prim(*p),
                BaseType::String { bound } => Elem::String { bound: *bound },
                BaseType::WString { .. } => {
                    return Err(format!("{}: wstring is not supported", place()));
                }
                BaseType::Named(r) => {
                    let target = schema.resolve(&def.name.package, r).map_err(|looked_for| {
                        format!("{}: type `{r}` is not defined in the schema (looked for `{looked_for}`)", place())
                    })?;
                    let id = *ids.entry(target.name.clone()).or_insert_with(|| {
                        pending.push(target);
                        pending.len() - 1
                    });
                    Elem::Struct(id)
                }
            };
            let shape = match field.ty.shape {
                MsgShape::Single => Shape::Single,
                MsgShape::Fixed(n) => Shape::Fixed(n),
                MsgShape::Bounded(n) => Shape::Seq { bound: Some(n) },
                MsgShape::Unbounded => Shape::Seq { bound: None },
            };
            fields.push(FieldPlan {
                name: field.name.clone(),
                elem,
                shape,
            });
        }
        types.push(StructPlan {
            fields,
            min_size: 0,
        });
    }

    let names: Vec<&TypeName> = pending.iter().map(|d| &d.name).collect();
    let mut state = vec![Visit::New; types.len()];
    for id in 0..types.len() {
        min_size(&mut types, &mut state, &names, id)?;
    }
    Ok(types)
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Visit {
    New,
    InProgress,
    Done,
}

/// The minimum size of type `id`, found depth-first over the fields that
/// hold a struct inline (not through a sequence): meeting a type that is
/// still in progress means it contains itself and could never end.
fn min_size(
    types: &mut [StructPlan],
    state: &mut [Visit],
    names: &[&TypeName],
    id: usize,
) -> Result<usize, String> {
    match state.get(id) {
        Some(Visit::Done) => return Ok(types.get(id).map_or(0, |t| t.min_size)),
        Some(Visit::InProgress) => {
            let name = names.get(id).map_or(String::new(), |n| n.to_string());
            return Err(format!(
                "`{name}` contains itself without a sequence in between, so its messages would never end"
            ));
        }
        Some(Visit::New) => {}
        None => return Err(format!("internal error: no struct plan {id}")),
    }
    state[id] = Visit::InProgress;
    let inline: Vec<(Elem, Shape)> = types[id].fields.iter().map(|f| (f.elem, f.shape)).collect();
    let mut total: usize = 0;
    for (elem, shape) in inline {
        let count = match shape {
            Shape::Single => 1,
            Shape::Fixed(n) => n,
            Shape::Seq { .. } => {
                total = total.saturating_add(4);
                continue;
            }
        };
        let elem_size = match elem {
            Elem::Prim(p) => p.size(),
            Elem::String { .. } => 4,
            Elem::Struct(nested) => min_size(types, state, names, nested)?,
        };
        total = total.saturating_add(count.saturating_mul(elem_size));
    }
    // An empty struct still sends its one `structure_needs_at_least_one_member` byte.
    let size = if types[id].fields.is_empty() {
        1
    } else {
        total
    };
    types[id].min_size = size;
    state[id] = Visit::Done;
    Ok(size)
}

/// A decode failure: where (field path, byte offset from the start of the
/// message, header included) and what.
#[derive(Debug, thiserror::Error)]
#[error("byte {offset}: {msg}")]
struct DecodeError {
    /// Innermost first: pushed while the error travels up the plan.
    path: Vec<Seg>,
    offset: usize,
    msg: String,
}

#[derive(Debug)]
enum Seg {
    Field(String),
    Index(usize),
}

impl DecodeError {
    fn new(offset: usize, msg: String) -> Self {
        DecodeError {
            path: Vec::new(),
            offset,
            msg,
        }
    }

    fn in_field(mut self, name: &str) -> Self {
        self.path.push(Seg::Field(name.to_owned()));
        self
    }

    fn in_index(mut self, i: usize) -> Self {
        self.path.push(Seg::Index(i));
        self
    }

    /// `cdr message `pkg/msg/T`, field `a.b[2].c`, byte 40: ...`
    fn render(&self, type_name: &str) -> String {
        let mut path = String::new();
        for seg in self.path.iter().rev() {
            match seg {
                Seg::Field(name) if path.is_empty() => path.push_str(name),
                Seg::Field(name) => {
                    path.push('.');
                    path.push_str(name);
                }
                Seg::Index(i) => path.push_str(&format!("[{i}]")),
            }
        }
        if path.is_empty() {
            format!("cdr message `{type_name}`, {self}")
        } else {
            format!("cdr message `{type_name}`, field `{path}`, {self}")
        }
    }
}

/// A cursor over the CDR body (the bytes after the encapsulation header).
struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
    big_endian: bool,
}

/// Reads one number of type `$t`, aligned to its size, in the message's
/// byte order.
macro_rules! read_num {
    ($r:expr, $t:ty) => {{
        let bytes = $r.array::<{ size_of::<$t>() }>()?;
        if $r.big_endian {
            <$t>::from_be_bytes(bytes)
        } else {
            <$t>::from_le_bytes(bytes)
        }
    }};
}

impl<'a> Reader<'a> {
    /// The position as a byte offset into the whole message.
    fn offset(&self) -> usize {
        self.pos + HEADER_LEN
    }

    fn remaining(&self) -> usize {
        self.data.len().saturating_sub(self.pos)
    }

    fn align(&mut self, size: usize) {
        self.pos = self.pos.next_multiple_of(size);
    }

    fn short(&self, n: usize) -> DecodeError {
        DecodeError::new(
            self.offset(),
            format!(
                "needs {n} bytes, but the message ends at byte {}",
                self.data.len() + HEADER_LEN
            ),
        )
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        let start = self.pos;
        match start
            .checked_add(n)
            .and_then(|end| self.data.get(start..end))
        {
            Some(bytes) => {
                self.pos = start + n;
                Ok(bytes)
            }
            None => Err(self.short(n)),
        }
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        self.align(N);
        match self.data.get(self.pos..).and_then(|s| s.first_chunk::<N>()) {
            Some(bytes) => {
                self.pos += N;
                Ok(*bytes)
            }
            None => Err(self.short(N)),
        }
    }

    fn u32(&mut self) -> Result<u32, DecodeError> {
        Ok(read_num!(self, u32))
    }

    fn u8(&mut self) -> Result<u8, DecodeError> {
        Ok(read_num!(self, u8))
    }

    fn f32(&mut self) -> Result<f32, DecodeError> {
        Ok(read_num!(self, f32))
    }

    fn scalar(&mut self, p: Primitive) -> Result<Value, DecodeError> {
        use Primitive::*;
        Ok(match p {
            Bool => Value::Bool(read_num!(self, u8) != 0),
            Byte | Char | UInt8 => Value::UInt(u64::from(read_num!(self, u8))),
            Int8 => Value::Int(i64::from(read_num!(self, i8))),
            Int16 => Value::Int(i64::from(read_num!(self, i16))),
            UInt16 => Value::UInt(u64::from(read_num!(self, u16))),
            Int32 => Value::Int(i64::from(read_num!(self, i32))),
            UInt32 => Value::UInt(u64::from(read_num!(self, u32))),
            Int64 => Value::Int(read_num!(self, i64)),
            UInt64 => Value::UInt(read_num!(self, u64)),
            Float32 => Value::Float(f64::from(read_num!(self, f32))),
            Float64 => Value::Float(read_num!(self, f64)),
        })
    }

    /// `n` consecutive numbers, widened to f64. Padding comes before the
    /// first element only, and not at all for an empty array, as CDR
    /// writers do.
    fn numbers(&mut self, p: Primitive, n: usize) -> Result<Vec<f64>, DecodeError> {
        use Primitive::*;
        if n == 0 {
            return Ok(Vec::new());
        }
        let size = p.size();
        self.align(size);
        let len = n.checked_mul(size).ok_or_else(|| self.short(usize::MAX))?;
        let bytes = self.take(len)?;
        let big = self.big_endian;
        let mut out = Vec::with_capacity(n);
        macro_rules! widen {
            ($t:ty) => {{
                let (chunks, _) = bytes.as_chunks::<{ size_of::<$t>() }>();
                if big {
                    out.extend(chunks.iter().map(|c| <$t>::from_be_bytes(*c) as f64));
                } else {
                    out.extend(chunks.iter().map(|c| <$t>::from_le_bytes(*c) as f64));
                }
            }};
        }
        match p {
            Bool | Byte | Char | UInt8 => widen!(u8),
            Int8 => widen!(i8),
            Int16 => widen!(i16),
            UInt16 => widen!(u16),
            Int32 => widen!(i32),
            UInt32 => widen!(u32),
            Int64 => widen!(i64),
            UInt64 => widen!(u64),
            Float32 => widen!(f32),
            Float64 => widen!(f64),
        }
        Ok(out)
    }

    /// A `uint32` length counting the terminating NUL, then the bytes.
    fn string(&mut self, bound: Option<usize>) -> Result<String, DecodeError> {
        let len = self.u32()? as usize;
        if len == 0 {
            // ROS 2's own writers always count the NUL, but some serialisers
            // send an empty string as length 0.
            return Ok(String::new());
        }
        let start = self.offset();
        let bytes = self.take(len)?;
        let Some((&0, text)) = bytes.split_last() else {
            return Err(DecodeError::new(
                start + len - 1,
                format!("string of length {len} does not end in NUL"),
            ));
        };
        if let Some(b) = bound
            && text.len() > b
        {
            return Err(DecodeError::new(
                start,
                format!("string of {} bytes exceeds its bound of {b}", text.len()),
            ));
        }
        match std::str::from_utf8(text) {
            Ok(s) => Ok(s.to_owned()),
            Err(e) => Err(DecodeError::new(
                start + e.valid_up_to(),
                "string is not valid UTF-8".into(),
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SEP: &str =
        "================================================================================";

    /// Vectors written by mcap-ros2-support's own serialiser; see
    /// tests/python/make_cdr_vectors.py.
    fn vectors() -> Vec<serde_json::Value> {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/cdr_vectors.json");
        let text = std::fs::read_to_string(path).unwrap();
        let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
        doc["vectors"].as_array().unwrap().clone()
    }

    fn vector(name: &str) -> (String, String, Vec<u8>) {
        let v = vectors().into_iter().find(|v| v["name"] == name).unwrap();
        (
            v["schema_name"].as_str().unwrap().into(),
            v["schema_text"].as_str().unwrap().into(),
            hex(&v["cdr_hex"]),
        )
    }

    fn hex(v: &serde_json::Value) -> Vec<u8> {
        let s = v.as_str().unwrap();
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    fn bits(v: &serde_json::Value) -> f64 {
        f64::from_bits(u64::from_str_radix(v.as_str().unwrap(), 16).unwrap())
    }

    /// The generator's tagged tree as a `Value`.
    fn expected(v: &serde_json::Value) -> Value {
        let (tag, x) = v.as_object().unwrap().iter().next().unwrap();
        match tag.as_str() {
            "struct" => Value::Struct(
                x.as_array()
                    .unwrap()
                    .iter()
                    .map(|pair| (pair[0].as_str().unwrap().to_owned(), expected(&pair[1])))
                    .collect(),
            ),
            "int" => Value::Int(x.as_i64().unwrap()),
            "uint" => Value::UInt(x.as_u64().unwrap()),
            "float" => Value::Float(bits(x)),
            "bool" => Value::Bool(x.as_bool().unwrap()),
            "string" => Value::String(x.as_str().unwrap().to_owned()),
            "floats" => Value::Floats(x.as_array().unwrap().iter().map(bits).collect()),
            "list" => Value::List(x.as_array().unwrap().iter().map(expected).collect()),
            other => panic!("unknown tag {other}"),
        }
    }

    /// Equality with floats compared bit for bit (NaN equals itself, -0.0
    /// differs from 0.0), and variants compared strictly (Int is not UInt).
    fn same(a: &Value, b: &Value) -> bool {
        match (a, b) {
            (Value::Float(x), Value::Float(y)) => x.to_bits() == y.to_bits(),
            (Value::Floats(x), Value::Floats(y)) => {
                x.len() == y.len() && x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits())
            }
            (Value::List(x), Value::List(y)) => {
                x.len() == y.len() && x.iter().zip(y).all(|(p, q)| same(p, q))
            }
            (Value::Struct(x), Value::Struct(y)) => {
                x.len() == y.len()
                    && x.iter()
                        .zip(y)
                        .all(|((kp, p), (kq, q))| kp == kq && same(p, q))
            }
            _ => a == b,
        }
    }

    #[test]
    fn decodes_what_the_python_writer_wrote() {
        let all = vectors();
        let names: Vec<&str> = all.iter().map(|v| v["name"].as_str().unwrap()).collect();
        assert_eq!(
            names,
            [
                "joint_state",
                "joint_state_negative_time",
                "float64_multi_array",
                "everything",
                "everything_big_endian",
                "tree"
            ]
        );
        for v in &all {
            let name = v["name"].as_str().unwrap();
            let dec = Ros2Decoder::new(
                v["schema_name"].as_str().unwrap(),
                v["schema_text"].as_str().unwrap(),
            )
            .unwrap_or_else(|e| panic!("{name}: {e}"));
            let got = dec
                .decode(&hex(&v["cdr_hex"]))
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            let want = expected(&v["expected"]);
            assert!(same(&got, &want), "{name}:\n got {got:?}\nwant {want:?}");
        }
    }

    #[test]
    fn big_endian_and_little_endian_agree() {
        let (name, text, le) = vector("everything");
        let (_, _, be) = vector("everything_big_endian");
        assert_eq!(&be[..2], [0, 0]);
        assert_ne!(le, be);
        let dec = Ros2Decoder::new(&name, &text).unwrap();
        let (a, b) = (dec.decode(&le).unwrap(), dec.decode(&be).unwrap());
        assert!(same(&a, &b));
        assert_eq!(a.get_path("u64"), Some(&Value::UInt(u64::MAX)));
        assert_eq!(
            a.get_path("points.1.label"),
            Some(&Value::String(String::new()))
        );
    }

    #[test]
    fn joint_state_fields() {
        let (name, text, data) = vector("joint_state");
        let v = Ros2Decoder::new(&name, &text)
            .unwrap()
            .decode(&data)
            .unwrap();
        assert_eq!(
            v.get_path("header.stamp.sec"),
            Some(&Value::Int(1_700_000_000))
        );
        assert_eq!(
            v.get_path("header.frame_id").and_then(Value::as_str),
            Some("base_link")
        );
        assert_eq!(
            v.get_path("position"),
            Some(&Value::Floats(vec![0.5, -1.25, std::f64::consts::PI]))
        );
        assert_eq!(v.get_path("effort"), Some(&Value::Floats(vec![])));
    }

    #[test]
    fn ros1_style_bare_header_and_missing_builtin_sections() {
        let (name, text, data) = vector("joint_state");
        let want = Ros2Decoder::new(&name, &text)
            .unwrap()
            .decode(&data)
            .unwrap();

        let bare = text.replacen("std_msgs/Header header", "Header header", 1);
        assert_ne!(bare, text);
        let got = Ros2Decoder::new(&name, &bare)
            .unwrap()
            .decode(&data)
            .unwrap();
        assert!(same(&got, &want));

        // No builtin_interfaces/Time section: the builtin definition is used.
        let cut = text
            .find(&format!("{SEP}\nMSG: builtin_interfaces/Time"))
            .unwrap();
        let got = Ros2Decoder::new(&name, &text[..cut])
            .unwrap()
            .decode(&data)
            .unwrap();
        assert!(same(&got, &want));
    }

    #[test]
    fn package_msg_name_field_types() {
        // mcap-ros2-support rejects `pkg/msg/Name` in a field, so this one is
        // written by hand: 0x0001 header, int8 7, pad, uint16 0x0102.
        let text =
            format!("other/msg/Inner inner\n{SEP}\nMSG: other/msg/Inner\nint8 a\nuint16 b\n");
        let dec = Ros2Decoder::new("top/msg/Outer", &text).unwrap();
        let v = dec.decode(&[0, 1, 0, 0, 7, 0, 2, 1]).unwrap();
        let want = Value::Struct(vec![(
            "inner".into(),
            Value::Struct(vec![
                ("a".into(), Value::Int(7)),
                ("b".into(), Value::UInt(0x0102)),
            ]),
        )]);
        assert_eq!(v, want);
        // Big endian, and the two option bytes ignored.
        assert_eq!(dec.decode(&[0, 0, 0xab, 0xcd, 7, 0, 1, 2]).unwrap(), want);
    }

    #[test]
    fn empty_struct_is_one_byte() {
        let dec = Ros2Decoder::new("std_msgs/msg/Empty", "# nothing\nint8 K=1\n").unwrap();
        assert_eq!(dec.decode(&[0, 1, 0, 0, 0]).unwrap(), Value::Struct(vec![]));
        let e = dec.decode(&[0, 1, 0, 0]).unwrap_err();
        assert_eq!(
            e,
            "cdr message `std_msgs/msg/Empty`, byte 4: needs 1 bytes, but the message ends at byte 4"
        );
    }

    #[test]
    fn every_truncation_fails_cleanly() {
        for v in vectors() {
            let name = v["name"].as_str().unwrap();
            let dec = Ros2Decoder::new(
                v["schema_name"].as_str().unwrap(),
                v["schema_text"].as_str().unwrap(),
            )
            .unwrap();
            let data = hex(&v["cdr_hex"]);
            for n in 0..data.len() {
                let e = dec.decode(&data[..n]).unwrap_err();
                assert!(e.starts_with("cdr message `"), "{name}[..{n}]: {e}");
            }
        }
    }

    #[test]
    fn truncation_names_field_and_offset() {
        let (name, text, data) = vector("joint_state");
        let dec = Ros2Decoder::new(&name, &text).unwrap();
        let e = dec.decode(&data[..8]).unwrap_err();
        assert_eq!(
            e,
            "cdr message `sensor_msgs/msg/JointState`, field `header.stamp.nanosec`, \
             byte 8: needs 4 bytes, but the message ends at byte 8"
        );
        assert!(
            dec.decode(&[0, 1])
                .unwrap_err()
                .contains("shorter than the 4-byte CDR header")
        );
    }

    #[test]
    fn unsupported_encapsulation_is_named() {
        let (name, text, mut data) = vector("joint_state");
        let dec = Ros2Decoder::new(&name, &text).unwrap();
        data[1] = 0x07;
        let e = dec.decode(&data).unwrap_err();
        assert!(
            e.contains("encapsulation id 0x0007 (CDR2_LE, XCDR2) is not supported"),
            "{e}"
        );
        data[1] = 0x03;
        assert!(
            dec.decode(&data)
                .unwrap_err()
                .contains("0x0003 (PL_CDR_LE)")
        );
        data[0] = 0x12;
        data[1] = 0x34;
        assert!(
            dec.decode(&data)
                .unwrap_err()
                .contains("0x1234 is not supported")
        );
    }

    #[test]
    fn absurd_counts_are_refused_before_allocating() {
        let (name, text, data) = vector("joint_state");
        let dec = Ros2Decoder::new(&name, &text).unwrap();
        // `name` count sits right after the frame_id string: header (4) +
        // stamp (8) + length (4) + "base_link\0" (10) + pad (2) = byte 28.
        assert_eq!(&data[28..32], [3, 0, 0, 0]);
        let mut bad = data.clone();
        bad[28..32].copy_from_slice(&u32::MAX.to_le_bytes());
        let e = dec.decode(&bad).unwrap_err();
        assert!(
            e.contains("field `name`, byte 32: 4294967295 elements of at least 4 bytes"),
            "{e}"
        );

        // A string length past the end.
        let mut bad = data.clone();
        bad[12..16].copy_from_slice(&0x7fff_ffffu32.to_le_bytes());
        let e = dec.decode(&bad).unwrap_err();
        assert!(
            e.contains("field `header.frame_id`, byte 16: needs 2147483647 bytes"),
            "{e}"
        );

        // A float64 sequence whose count is too large for what is left.
        let (name, text, data) = vector("float64_multi_array");
        let dec = Ros2Decoder::new(&name, &text).unwrap();
        // The count, then 4 bytes of padding before the 8-aligned float64s.
        let at = data.len() - 7 * 8 - 8;
        assert_eq!(&data[at..at + 4], [7, 0, 0, 0]);
        let mut bad = data.clone();
        bad[at..at + 4].copy_from_slice(&8u32.to_le_bytes());
        let e = dec.decode(&bad).unwrap_err();
        assert!(e.contains("field `data`"), "{e}");
    }

    #[test]
    fn bad_strings_and_bounds() {
        let dec =
            Ros2Decoder::new("p/msg/S", "string s\nint8[<=2] few\nstring<=3 short\n").unwrap();
        // s = "a", few = [5], short = "" (length 1, just the NUL).
        let ok = [
            0, 1, 0, 0, 2, 0, 0, 0, b'a', 0, 0, 0, 1, 0, 0, 0, 5, 0, 0, 0, 1, 0, 0, 0, 0,
        ];
        let v = dec.decode(&ok).unwrap();
        assert_eq!(v.get_path("s").and_then(Value::as_str), Some("a"));
        assert_eq!(v.get_path("few"), Some(&Value::Floats(vec![5.0])));
        assert_eq!(v.get_path("short").and_then(Value::as_str), Some(""));

        let mut no_nul = ok;
        no_nul[9] = b'b';
        assert!(
            dec.decode(&no_nul)
                .unwrap_err()
                .contains("field `s`, byte 9: string of length 2 does not end in NUL")
        );
        let mut bad_utf8 = ok;
        bad_utf8[8] = 0xff;
        assert!(
            dec.decode(&bad_utf8)
                .unwrap_err()
                .contains("field `s`, byte 8: string is not valid UTF-8")
        );
        let mut too_many = ok;
        too_many[12] = 3;
        let e = dec.decode(&too_many).unwrap_err();
        assert!(
            e.contains("field `few`, byte 12: sequence of 3 elements exceeds its bound of 2"),
            "{e}"
        );
        let long = [
            0, 1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 5, 0, 0, 0, b'a', b'b', b'c', b'd', 0,
        ];
        assert!(
            dec.decode(&long)
                .unwrap_err()
                .contains("field `short`, byte 20: string of 4 bytes exceeds its bound of 3")
        );
    }

    #[test]
    fn recursion_through_a_sequence_is_limited() {
        let dec = Ros2Decoder::new("t/msg/Tree", "string name\nTree[] children\n").unwrap();
        // Each level: name "" (length 1, NUL, 3 pad bytes), then one child.
        let mut data = vec![0, 1, 0, 0];
        for _ in 0..MAX_DEPTH + 5 {
            data.extend_from_slice(&[1, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0]);
        }
        let e = dec.decode(&data).unwrap_err();
        assert!(
            e.contains(&format!("messages nest more than {MAX_DEPTH} deep")),
            "{e}"
        );
        assert!(e.contains("field `children[0].children[0]."), "{e}");
    }

    #[test]
    fn schema_errors() {
        let e = Ros2Decoder::new("p/msg/T", "int32 a\nMissing m\n").unwrap_err();
        assert_eq!(
            e,
            "ros2msg schema `p/msg/T`: field `m` of `p/msg/T` (line 2): \
             type `Missing` is not defined in the schema (looked for `p/msg/Missing`)"
        );
        let e = Ros2Decoder::new(
            "p/msg/T",
            &format!("q/Inner i\n{SEP}\nMSG: q/Inner\ngeometry_msgs/Point p\n"),
        )
        .unwrap_err();
        assert!(
            e.contains(
                "field `p` of `q/msg/Inner` (line 4): type `geometry_msgs/Point` is not defined"
            ),
            "{e}"
        );
        let e = Ros2Decoder::new("p/msg/T", "wstring w\n").unwrap_err();
        assert!(
            e.contains("field `w` of `p/msg/T` (line 1): wstring is not supported"),
            "{e}"
        );
        let e = Ros2Decoder::new(
            "p/msg/T",
            &format!("A a\n{SEP}\nMSG: p/A\nB[2] b\n{SEP}\nMSG: p/B\nA a\n"),
        )
        .unwrap_err();
        assert!(e.contains("contains itself without a sequence"), "{e}");
        assert!(
            Ros2Decoder::new("p/msg/T", "int32[0] a\n")
                .unwrap_err()
                .contains("line 1")
        );
        // A wstring or an unknown type in a section nothing uses is harmless.
        let ok = Ros2Decoder::new(
            "p/msg/T",
            &format!("int8 a\n{SEP}\nMSG: p/Unused\nwstring w\nNope n\n"),
        );
        assert!(ok.is_ok());
    }

    #[test]
    fn decodes_every_message_of_the_ros2_ingest_fixtures() {
        for (file, want) in [("transition-ros2.mcap", 30), ("stream-ros2.mcap", 1)] {
            let path = format!("{}/datasets/fixtures/{file}", env!("CARGO_MANIFEST_DIR"));
            let bytes = std::fs::read(&path).unwrap();
            let mut decoders: HashMap<u16, Ros2Decoder> = HashMap::new();
            let mut count = 0;
            for msg in mcap::MessageStream::new(&bytes).unwrap() {
                let msg = msg.unwrap();
                if msg.channel.message_encoding != "cdr" {
                    continue;
                }
                let dec = decoders.entry(msg.channel.id).or_insert_with(|| {
                    let schema = msg.channel.schema.as_ref().unwrap();
                    Ros2Decoder::new(&schema.name, std::str::from_utf8(&schema.data).unwrap())
                        .unwrap()
                });
                let v = dec
                    .decode(&msg.data)
                    .unwrap_or_else(|e| panic!("{file} {}: {e}", msg.channel.topic));
                if msg.channel.topic == "/lvrep/transition" {
                    assert!(matches!(v.get_path("obs"), Some(Value::Floats(x)) if !x.is_empty()));
                    assert!(v.get_path("terminated").and_then(Value::as_bool).is_some());
                }
                count += 1;
            }
            assert!(count >= want, "{file}: only {count} cdr messages");
        }
    }

    #[test]
    fn decoder_is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<Ros2Decoder>();
    }
}
