//! JSON message bytes to [`Value`], deserialised in one pass (no
//! intermediate `serde_json::Value`): arrays of numbers become
//! [`Value::Floats`] directly.

use std::fmt;

use serde::de::{self, DeserializeSeed, Deserializer, MapAccess, SeqAccess, Visitor};

use super::Value;

/// Decodes one JSON document.
pub fn decode(data: &[u8]) -> Result<Value, String> {
    let mut de = serde_json::Deserializer::from_slice(data);
    let v = ValueSeed
        .deserialize(&mut de)
        .map_err(|e| format!("invalid JSON: {e}"))?;
    de.end().map_err(|e| format!("invalid JSON: {e}"))?;
    Ok(v)
}

struct ValueSeed;

impl<'de> de::DeserializeSeed<'de> for ValueSeed {
    type Value = Value;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        d.deserialize_any(ValueVisitor)
    }
}

struct ValueVisitor;

impl<'de> Visitor<'de> for ValueVisitor {
    type Value = Value;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a JSON value")
    }
    fn visit_unit<E>(self) -> Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_bool<E>(self, v: bool) -> Result<Value, E> {
        Ok(Value::Bool(v))
    }
    fn visit_i64<E>(self, v: i64) -> Result<Value, E> {
        Ok(Value::Int(v))
    }
    fn visit_u64<E>(self, v: u64) -> Result<Value, E> {
        Ok(Value::UInt(v))
    }
    fn visit_f64<E>(self, v: f64) -> Result<Value, E> {
        Ok(Value::Float(v))
    }
    fn visit_str<E>(self, v: &str) -> Result<Value, E> {
        Ok(Value::String(v.to_owned()))
    }
    fn visit_string<E>(self, v: String) -> Result<Value, E> {
        Ok(Value::String(v))
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        // Numbers stay flat until the first non-number, which turns the
        // array into a general list.
        let mut floats = Vec::with_capacity(seq.size_hint().unwrap_or(8));
        while let Some(v) = seq.next_element_seed(ValueSeed)? {
            if let Some(x) = v.as_f64() {
                floats.push(x);
                continue;
            }
            let mut items: Vec<Value> = floats.into_iter().map(Value::Float).collect();
            items.push(v);
            while let Some(v) = seq.next_element_seed(ValueSeed)? {
                items.push(v);
            }
            return Ok(Value::List(items));
        }
        Ok(Value::Floats(floats))
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Value, A::Error> {
        let mut fields = Vec::with_capacity(map.size_hint().unwrap_or(8));
        while let Some(k) = map.next_key::<String>()? {
            let v = map.next_value_seed(ValueSeed)?;
            fields.push((k, v));
        }
        Ok(Value::Struct(fields))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_nested_documents() {
        let v =
            decode(br#"{"a": [1, 2.5, -3], "b": {"c": true, "d": "x"}, "e": [1, "y"], "f": []}"#)
                .unwrap();
        assert_eq!(v.get_path("a"), Some(&Value::Floats(vec![1.0, 2.5, -3.0])));
        assert_eq!(v.get_path("b.c"), Some(&Value::Bool(true)));
        assert_eq!(v.get_path("b.d").and_then(Value::as_str), Some("x"));
        assert_eq!(
            v.get_path("e"),
            Some(&Value::List(vec![
                Value::Float(1.0),
                Value::String("y".into())
            ]))
        );
        assert_eq!(v.get_path("f"), Some(&Value::Floats(vec![])));
    }

    #[test]
    fn rejects_trailing_garbage_and_nan() {
        assert!(decode(b"{} x").is_err());
        assert!(decode(b"{\"a\": NaN}").is_err());
    }
}
