//! JSON message bytes to [`Value`], deserialised in one pass (no
//! intermediate `serde_json::Value`): arrays of numbers become
//! [`Value::Floats`] directly. [`Cursor`] is a strict lexer for the flat
//! messages of the common case (fields of numbers, number arrays and bools),
//! a fast path whose callers fall back to [`decode`] whenever it returns
//! `None`.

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

/// A cursor over one JSON document for a fast path: it accepts only what
/// JSON accepts (RFC 8259 numbers, `true`/`false`, keys without escapes)
/// and answers `None` for anything else, including what it does not handle
/// (escapes, nested values, numbers out of the f64 range), so a caller can
/// retry with [`decode`], which errors where JSON is invalid. Numbers are
/// parsed by `fast-float2`, correctly rounded to the nearest f64 (as
/// serde_json with `float_roundtrip` does).
pub struct Cursor<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    pub fn new(data: &'a [u8]) -> Self {
        Cursor { data, pos: 0 }
    }

    fn ws(&mut self) {
        while let Some(b' ' | b'\t' | b'\n' | b'\r') = self.data.get(self.pos) {
            self.pos += 1;
        }
    }

    /// Skips whitespace, then consumes `b` if it is next.
    pub fn eat(&mut self, b: u8) -> bool {
        self.ws();
        if self.data.get(self.pos) == Some(&b) {
            self.pos += 1;
            true
        } else {
            false
        }
    }

    /// Whether only whitespace is left.
    pub fn at_end(&mut self) -> bool {
        self.ws();
        self.pos == self.data.len()
    }

    /// A string without escapes (a key), then the `:` after it.
    pub fn key(&mut self) -> Option<&'a str> {
        if !self.eat(b'"') {
            return None;
        }
        let start = self.pos;
        let len = self.data[start..].iter().position(|&b| b == b'"')?;
        let bytes = &self.data[start..start + len];
        if bytes.iter().any(|&b| b == b'\\' || b < 0x20) {
            return None;
        }
        self.pos = start + len + 1;
        let key = std::str::from_utf8(bytes).ok()?;
        self.eat(b':').then_some(key)
    }

    /// The token of a JSON number (`-?(0|[1-9]d*)(.d+)?([eE][+-]?d+)?`),
    /// and whether it is an integer (no fraction, no exponent).
    fn number_token(&mut self) -> Option<(&'a [u8], bool)> {
        self.ws();
        let d = self.data;
        let start = self.pos;
        let mut i = start;
        let digits = |i: &mut usize| {
            let s = *i;
            while d.get(*i).is_some_and(u8::is_ascii_digit) {
                *i += 1;
            }
            *i > s
        };
        if d.get(i) == Some(&b'-') {
            i += 1;
        }
        match d.get(i) {
            Some(b'0') => i += 1,
            Some(b'1'..=b'9') => {
                digits(&mut i);
            }
            _ => return None,
        }
        let mut integer = true;
        if d.get(i) == Some(&b'.') {
            i += 1;
            integer = false;
            if !digits(&mut i) {
                return None;
            }
        }
        if let Some(b'e' | b'E') = d.get(i) {
            i += 1;
            integer = false;
            if let Some(b'+' | b'-') = d.get(i) {
                i += 1;
            }
            if !digits(&mut i) {
                return None;
            }
        }
        self.pos = i;
        Some((&d[start..i], integer))
    }

    /// A number as the nearest f64; `None` beyond the f64 range.
    pub fn number(&mut self) -> Option<f64> {
        let (t, _) = self.number_token()?;
        let x: f64 = fast_float2::parse(t).ok()?;
        x.is_finite().then_some(x)
    }

    /// A non-negative integer written without fraction or exponent.
    pub fn uint(&mut self) -> Option<u64> {
        let (t, integer) = self.number_token()?;
        if !integer {
            return None;
        }
        std::str::from_utf8(t).ok()?.parse().ok()
    }

    pub fn boolean(&mut self) -> Option<bool> {
        self.ws();
        for (word, v) in [(&b"true"[..], true), (&b"false"[..], false)] {
            if self.data[self.pos..].starts_with(word) {
                self.pos += word.len();
                return Some(v);
            }
        }
        None
    }

    /// An array of numbers, each appended to `out` as f64 → f32; `None`
    /// for a number beyond the f32 range (as serde_json refuses it).
    pub fn floats_f32(&mut self, out: &mut Vec<f32>) -> Option<()> {
        if !self.eat(b'[') {
            return None;
        }
        if self.eat(b']') {
            return Some(());
        }
        loop {
            let x = self.number()? as f32;
            if x.is_infinite() {
                return None;
            }
            out.push(x);
            if self.eat(b']') {
                return Some(());
            }
            if !self.eat(b',') {
                return None;
            }
        }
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
