//! A decoded message as a dynamic tree, the common currency of every message
//! decoder (JSON, protobuf, CDR): readers turn bytes into a [`Value`], and the
//! layers above pick fields out of it by dotted path.

use std::fmt;

/// One decoded message or field.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Null,
    Bool(bool),
    Int(i64),
    UInt(u64),
    Float(f64),
    String(String),
    /// An array of numbers, kept flat: the common case for observations and
    /// actions, and far cheaper than a list of `Value::Float`.
    Floats(Vec<f64>),
    List(Vec<Value>),
    /// Fields in declaration order.
    Struct(Vec<(String, Value)>),
}

impl Value {
    /// The field at a dotted path (`"a.b.c"`); list elements are addressed by
    /// index (`"points.0.x"`). An empty path is the value itself.
    pub fn get_path(&self, path: &str) -> Option<&Value> {
        if path.is_empty() {
            return Some(self);
        }
        let mut cur = self;
        for part in path.split('.') {
            cur = match cur {
                Value::Struct(fields) => fields.iter().find(|(k, _)| k == part).map(|(_, v)| v)?,
                Value::List(items) => items.get(part.parse::<usize>().ok()?)?,
                _ => return None,
            };
        }
        Some(cur)
    }

    /// A scalar number as f64 (booleans are not numbers).
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Value::Int(i) => Some(i as f64),
            Value::UInt(u) => Some(u as f64),
            Value::Float(f) => Some(f),
            _ => None,
        }
    }

    /// A non-negative integer (a float only when it is integral).
    pub fn as_u64(&self) -> Option<u64> {
        match *self {
            Value::Int(i) => u64::try_from(i).ok(),
            Value::UInt(u) => Some(u),
            Value::Float(f) if f >= 0.0 && f.fract() == 0.0 && f <= u64::MAX as f64 => {
                Some(f as u64)
            }
            _ => None,
        }
    }

    pub fn as_bool(&self) -> Option<bool> {
        match *self {
            Value::Bool(b) => Some(b),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::String(s) => Some(s),
            _ => None,
        }
    }

    /// Numbers as a flat vector: an array of numbers, a list of scalar
    /// numbers, or a single scalar (a one-element vector).
    pub fn to_f64_vec(&self) -> Option<Vec<f64>> {
        match self {
            Value::Floats(v) => Some(v.clone()),
            Value::List(items) => items.iter().map(Value::as_f64).collect(),
            other => other.as_f64().map(|x| vec![x]),
        }
    }

    /// Appends the numbers of [`Value::to_f64_vec`] to `out` as f32, without
    /// an intermediate allocation; returns how many were appended, or `None`
    /// (leaving `out` as it was) when the value is not numeric.
    pub fn extend_f32(&self, out: &mut Vec<f32>) -> Option<usize> {
        let start = out.len();
        match self {
            Value::Floats(v) => out.extend(v.iter().map(|&x| x as f32)),
            Value::List(items) => {
                for item in items {
                    match item.as_f64() {
                        Some(x) => out.push(x as f32),
                        None => {
                            out.truncate(start);
                            return None;
                        }
                    }
                }
            }
            other => out.push(other.as_f64()? as f32),
        }
        Some(out.len() - start)
    }

    /// A short name of the variant, for error messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Value::Null => "null",
            Value::Bool(_) => "bool",
            Value::Int(_) | Value::UInt(_) => "integer",
            Value::Float(_) => "float",
            Value::String(_) => "string",
            Value::Floats(_) | Value::List(_) => "array",
            Value::Struct(_) => "struct",
        }
    }
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.kind())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msg() -> Value {
        Value::Struct(vec![
            (
                "header".into(),
                Value::Struct(vec![("seq".into(), Value::UInt(3))]),
            ),
            ("position".into(), Value::Floats(vec![1.0, 2.0])),
            (
                "pts".into(),
                Value::List(vec![Value::Struct(vec![("x".into(), Value::Float(0.5))])]),
            ),
        ])
    }

    #[test]
    fn dotted_paths() {
        let m = msg();
        assert_eq!(m.get_path("header.seq"), Some(&Value::UInt(3)));
        assert_eq!(m.get_path("pts.0.x").and_then(Value::as_f64), Some(0.5));
        assert_eq!(m.get_path("pts.1.x"), None);
        assert_eq!(m.get_path("nope"), None);
        assert_eq!(
            m.get_path("position").and_then(Value::to_f64_vec),
            Some(vec![1.0, 2.0])
        );
    }

    #[test]
    fn extend_f32_leaves_output_on_failure() {
        let mut out = vec![9.0];
        let bad = Value::List(vec![Value::Float(1.0), Value::String("x".into())]);
        assert_eq!(bad.extend_f32(&mut out), None);
        assert_eq!(out, vec![9.0]);
        assert_eq!(Value::UInt(2).extend_f32(&mut out), Some(1));
        assert_eq!(out, vec![9.0, 2.0]);
    }
}
