//! Protobuf messages decoded dynamically from the schema MCAP registers with
//! them: a serialized `FileDescriptorSet` and the full message name.

use prost::Message as _;
use prost_reflect::{DescriptorPool, DynamicMessage, Kind, MessageDescriptor, ReflectMessage};

use super::Value;

/// A field as a schema declares it: name, number, type, and whether it is
/// repeated ([`ProtoDecoder::declares`]).
pub type FieldDecl<'a> = (&'a str, u32, Kind, bool);

/// Decodes messages of one protobuf type.
#[derive(Debug, Clone)]
pub struct ProtoDecoder {
    descriptor: MessageDescriptor,
    /// The message's fields in number order, as [`FieldDecl`]s; `None`
    /// when one of them declares a default value or belongs to a oneof
    /// (what a struct decoded by prost's derive would not reproduce).
    plain_fields: Option<Vec<(String, u32, Kind, bool)>>,
}

impl ProtoDecoder {
    /// `schema_data` is a serialized `FileDescriptorSet`; `name` the fully
    /// qualified message name (`lvrep.Transition`).
    pub fn new(name: &str, schema_data: &[u8]) -> Result<Self, String> {
        let fds = prost_types::FileDescriptorSet::decode(schema_data)
            .map_err(|e| format!("schema `{name}` is not a valid FileDescriptorSet: {e}"))?;
        let pool = DescriptorPool::from_file_descriptor_set(fds)
            .map_err(|e| format!("schema `{name}`: invalid descriptors: {e}"))?;
        let descriptor = pool
            .get_message_by_name(name)
            .ok_or_else(|| format!("schema does not define message `{name}`"))?;
        let mut fields: Vec<_> = descriptor.fields().collect();
        fields.sort_by_key(|f| f.number());
        let plain_fields = fields
            .iter()
            .map(|f| {
                let plain = f.field_descriptor_proto().default_value.is_none()
                    && f.containing_oneof().is_none();
                plain.then(|| (f.name().to_owned(), f.number(), f.kind(), f.is_list()))
            })
            .collect();
        Ok(ProtoDecoder {
            descriptor,
            plain_fields,
        })
    }

    pub fn descriptor(&self) -> &MessageDescriptor {
        &self.descriptor
    }

    /// Whether the message type has exactly `fields` (in number order),
    /// none with a declared default or in a oneof. Then a struct with the
    /// same fields and tags, decoded by prost's derive, reads every message
    /// as [`ProtoDecoder::decode`] does: the same wire rules (a scalar given
    /// twice keeps the last, repeated fields packed or not and concatenated,
    /// unknown fields skipped) and the same defaults for absent fields.
    pub fn declares(&self, fields: &[FieldDecl<'_>]) -> bool {
        self.plain_fields.as_ref().is_some_and(|own| {
            own.len() == fields.len()
                && own
                    .iter()
                    .zip(fields)
                    .all(|((n, num, k, list), (n2, num2, k2, list2))| {
                        n == n2 && num == num2 && k == k2 && list == list2
                    })
        })
    }

    pub fn decode(&self, data: &[u8]) -> Result<Value, String> {
        let msg = DynamicMessage::decode(self.descriptor.clone(), data).map_err(|e| {
            format!(
                "protobuf message does not decode as `{}`: {e}",
                self.descriptor.full_name()
            )
        })?;
        Ok(message_to_value(&msg))
    }
}

fn message_to_value(msg: &DynamicMessage) -> Value {
    let fields = msg
        .descriptor()
        .fields()
        .map(|f| {
            let v = msg.get_field(&f);
            (f.name().to_owned(), to_value(&v))
        })
        .collect();
    Value::Struct(fields)
}

fn to_value(v: &prost_reflect::Value) -> Value {
    use prost_reflect::Value as P;
    match v {
        P::Bool(b) => Value::Bool(*b),
        P::I32(x) => Value::Int(i64::from(*x)),
        P::I64(x) => Value::Int(*x),
        P::U32(x) => Value::UInt(u64::from(*x)),
        P::U64(x) => Value::UInt(*x),
        P::F32(x) => Value::Float(f64::from(*x)),
        P::F64(x) => Value::Float(*x),
        P::String(s) => Value::String(s.clone()),
        P::Bytes(b) => Value::List(b.iter().map(|&x| Value::UInt(u64::from(x))).collect()),
        P::EnumNumber(n) => Value::Int(i64::from(*n)),
        P::Message(m) => message_to_value(m),
        P::List(items) => {
            let numbers: Option<Vec<f64>> = items
                .iter()
                .map(|i| match i {
                    P::F32(x) => Some(f64::from(*x)),
                    P::F64(x) => Some(*x),
                    P::I32(x) => Some(f64::from(*x)),
                    P::U32(x) => Some(f64::from(*x)),
                    _ => None,
                })
                .collect();
            match numbers {
                Some(f) => Value::Floats(f),
                None => Value::List(items.iter().map(to_value).collect()),
            }
        }
        P::Map(m) => Value::Struct(
            m.iter()
                .map(|(k, v)| {
                    let key = match k {
                        prost_reflect::MapKey::String(s) => s.clone(),
                        other => format!("{other:?}"),
                    };
                    (key, to_value(v))
                })
                .collect(),
        ),
    }
}
