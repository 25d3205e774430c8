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

/// The powers of ten an f64 holds exactly.
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// The significant digits of a number as they are scanned: leading zeros
/// skipped, the rest accumulated while they fit 19 places.
struct Significand {
    m: u64,
    /// Digits in `m` (from the first non-zero one).
    sig: u32,
    /// Whether every significant digit is in `m`.
    fits: bool,
}

impl Significand {
    fn new() -> Self {
        Significand {
            m: 0,
            sig: 0,
            fits: true,
        }
    }

    /// Consumes the run of ASCII digits at `d[i..]` and returns where it
    /// ends: eight at a time while they fit (SWAR, as simdjson does), then
    /// one at a time.
    #[inline(always)]
    fn digits(&mut self, d: &[u8], mut i: usize) -> usize {
        while self.sig <= 11
            && let Some(v) = eight_digits(d, i)
        {
            self.sig = if self.m == 0 {
                v.checked_ilog10().map_or(0, |l| l + 1)
            } else {
                self.sig + 8
            };
            self.m = self.m * 100_000_000 + v;
            i += 8;
        }
        while let Some(&c) = d.get(i).filter(|c| c.is_ascii_digit()) {
            if self.m != 0 || c != b'0' {
                if self.sig == 19 {
                    self.fits = false;
                } else {
                    self.m = self.m * 10 + u64::from(c - b'0');
                    self.sig += 1;
                }
            }
            i += 1;
        }
        i
    }
}

/// The value of the eight ASCII digits at `d[i..i + 8]`; `None` unless
/// there are eight and all are digits.
#[inline(always)]
fn eight_digits(d: &[u8], i: usize) -> Option<u64> {
    let bytes: [u8; 8] = d.get(i..i + 8)?.try_into().ok()?;
    let x = u64::from_le_bytes(bytes);
    // Each byte is 0x30..=0x39: its high nibble is 3, and adding 6 to it
    // does not carry out of the low nibble.
    let high = 0xF0F0_F0F0_F0F0_F0F0u64;
    if (x & high) | ((x.wrapping_add(0x0606_0606_0606_0606) & high) >> 4) != 0x3333_3333_3333_3333 {
        return None;
    }
    // Pairs, then quadruples, then all eight (the first digit is the
    // lowest byte).
    let x = x - 0x3030_3030_3030_3030;
    let x = x.wrapping_mul(10) + (x >> 8);
    let mask = 0x0000_00FF_0000_00FFu64;
    let x = (x & mask)
        .wrapping_mul(0x000F_4240_0000_0064)
        .wrapping_add(((x >> 16) & mask).wrapping_mul(0x0000_2710_0000_0001))
        >> 32;
    Some(x)
}

/// A JSON number as [`Cursor`] scans it.
struct NumberToken<'a> {
    text: &'a [u8],
    /// No fraction and no exponent.
    integer: bool,
    negative: bool,
    /// The significant digits as an integer (leading zeros skipped), when
    /// there are at most 19; the value is ± digits × 10^e10.
    digits: Option<u64>,
    e10: i64,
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

    /// A string without escapes (a key), then the `:` after it; its bytes
    /// (compared with known keys, so never checked as UTF-8: a key that is
    /// not is simply none of them).
    pub fn key(&mut self) -> Option<&'a [u8]> {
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
        self.eat(b':').then_some(bytes)
    }

    /// The token of a JSON number (`-?(0|[1-9]d*)(.d+)?([eE][+-]?d+)?`),
    /// scanned once: its text, whether it is an integer (no fraction, no
    /// exponent), and its value as significant digits × 10^e10 when the
    /// digits fit 19 places.
    // Inlined into `number`, its hot caller (callgrind on the ingest bench:
    // 4.39 G instructions without, 4.24 G with).
    #[inline(always)]
    fn number_token(&mut self) -> Option<NumberToken<'a>> {
        self.ws();
        let d = self.data;
        let start = self.pos;
        let mut i = start;
        let negative = d.get(i) == Some(&b'-');
        if negative {
            i += 1;
        }
        let mut sig = Significand::new();
        let mut e10: i64 = 0;
        match d.get(i) {
            Some(b'0') => i += 1,
            Some(b'1'..=b'9') => i = sig.digits(d, i),
            _ => return None,
        }
        let mut integer = true;
        if d.get(i) == Some(&b'.') {
            i += 1;
            integer = false;
            let end = sig.digits(d, i);
            if end == i {
                return None;
            }
            e10 -= (end - i) as i64;
            i = end;
        }
        if let Some(b'e' | b'E') = d.get(i) {
            i += 1;
            integer = false;
            let sign = match d.get(i) {
                Some(b'-') => {
                    i += 1;
                    -1
                }
                Some(b'+') => {
                    i += 1;
                    1
                }
                _ => 1,
            };
            let first = i;
            let mut e = 0i64;
            while let Some(&c) = d.get(i).filter(|c| c.is_ascii_digit()) {
                e = (e * 10 + i64::from(c - b'0')).min(1 << 20);
                i += 1;
            }
            if i == first {
                return None;
            }
            e10 += sign * e;
        }
        self.pos = i;
        Some(NumberToken {
            text: &d[start..i],
            integer,
            negative,
            digits: sig.fits.then_some(sig.m),
            e10,
        })
    }

    /// A number as the nearest f64; `None` beyond the f64 range.
    ///
    /// When the token's significant digits fit 2^53 and its exponent is
    /// within ±22, both are exact f64s and one multiplication or division
    /// rounds correctly (Clinger's fast path, which covers the numbers
    /// loggers write at float32 precision). Anything else goes to
    /// `fast-float2`.
    pub fn number(&mut self) -> Option<f64> {
        if let Some(x) = self.plain_decimal() {
            return Some(x);
        }
        let t = self.number_token()?;
        if let Some(m) = t.digits.filter(|&m| m <= 1 << 53)
            && (-22..=22).contains(&t.e10)
        {
            let x = m as f64;
            let x = if t.e10 >= 0 {
                x * POW10[t.e10 as usize]
            } else {
                x / POW10[(-t.e10) as usize]
            };
            return Some(if t.negative { -x } else { x });
        }
        let x: f64 = fast_float2::parse(t.text).ok()?;
        x.is_finite().then_some(x)
    }

    /// The common form in one pass: `-?(0|[1-9]d*)(.d+)?` with no
    /// exponent and at most 19 digits in all, whose value (digits as an
    /// integer ≤ 2^53 over 10^fraction digits) Clinger's fast path gives
    /// exactly. `None`, with the cursor not moved, for anything else (the
    /// general path then reads or rejects it).
    #[inline(always)]
    fn plain_decimal(&mut self) -> Option<f64> {
        self.ws();
        let d = self.data;
        let start = self.pos;
        let negative = d.get(start) == Some(&b'-');
        let int_start = start + usize::from(negative);
        let mut i = int_start;
        // Wrapping: a run too long to fit is refused by its length below.
        let mut m = 0u64;
        while let Some(v) = d.get(i).map(|c| c.wrapping_sub(b'0')).filter(|v| *v <= 9) {
            m = m.wrapping_mul(10).wrapping_add(u64::from(v));
            i += 1;
        }
        let int_len = i - int_start;
        if int_len == 0 || (int_len > 1 && d[int_start] == b'0') {
            return None;
        }
        let mut frac_len = 0;
        if d.get(i) == Some(&b'.') {
            let frac_start = i + 1;
            i = frac_start;
            if let Some(v) = eight_digits(d, i) {
                m = m.wrapping_mul(100_000_000).wrapping_add(v);
                i += 8;
            }
            while let Some(v) = d.get(i).map(|c| c.wrapping_sub(b'0')).filter(|v| *v <= 9) {
                m = m.wrapping_mul(10).wrapping_add(u64::from(v));
                i += 1;
            }
            frac_len = i - frac_start;
            if frac_len == 0 {
                return None;
            }
        }
        if int_len + frac_len > 19 || m > 1 << 53 || matches!(d.get(i), Some(b'e' | b'E')) {
            return None;
        }
        // At most 19 digits, so at most 18 after the point: within 10^22.
        let x = m as f64 / POW10[frac_len];
        self.pos = i;
        Some(if negative { -x } else { x })
    }

    /// A non-negative integer written without fraction or exponent.
    pub fn uint(&mut self) -> Option<u64> {
        let t = self.number_token()?;
        if !t.integer {
            return None;
        }
        std::str::from_utf8(t.text).ok()?.parse().ok()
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
            // The separator first: it is the common case.
            if !self.eat(b',') {
                return self.eat(b']').then_some(());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The one-pass number reader gives fast-float2's f64 to the bit on
    /// what its fast path takes and on what it hands over: short decimals,
    /// float32 values widened, 17-digit shortest forms, 19 and 20
    /// significant digits, leading zeros, exponents at and past ±22,
    /// negative zero; and it stops where the JSON number ends.
    #[test]
    fn numbers_read_as_fast_float_reads_them() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut tokens: Vec<String> = [
            "0",
            "-0",
            "0.0",
            "-0.0",
            "1",
            "-1",
            "0.5",
            "-3.99609375",
            "0.00390625",
            "9007199254740992",
            "9007199254740993",
            "12345678901234567890",
            "1234567890123456789",
            "0.1234567890123456789",
            "1e22",
            "1e23",
            "1e-22",
            "1e-23",
            "123e-24",
            "4.9e-324",
            "2.2250738585072014e-308",
            "1.7976931348623157e308",
            "0e999",
            "100000000000000000000000",
            "0.000000000000000000000001",
            "1E5",
            "1e+5",
            "-2.5E-3",
            // Runs of eight digits and more (read eight at a time while
            // they fit), with leading zeros inside them.
            "0.00000000123456789",
            "0.0000000000000000",
            "10000000.00000001",
            "123456789012.5",
            "1.0000000000000000000001",
            "99999999999999999999.9",
            "12345678123456781234.5",
            "0.1234567812345678",
            "-87654321.87654321e-3",
            // The one-pass form's edges: 19 digits in all, 18 after the
            // point, digits just above 2^53, a leading zero run.
            "1234567890.123456789",
            "0.000000000000000001",
            "-0.000000000000000009",
            "9007199254740993.0",
            "900719925474099.3",
            "12345678901234567890.5",
            "0.00000000000000000012",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        for _ in 0..20000 {
            let x: f64 = match rng.random_range(0..4) {
                0 => f64::from(rng.random::<f32>() * 20.0 - 10.0),
                1 => f64::from(rng.random_range(-1024i32..1024)) / 256.0,
                2 => rng.random::<f64>() * 10f64.powi(rng.random_range(-30..30)),
                _ => f64::from(rng.random::<u32>()) * 10f64.powi(rng.random_range(-25..5)),
            };
            tokens.push(match rng.random_range(0..3) {
                0 => format!("{x:e}"),
                1 => format!("{x:.prec$}", prec = rng.random_range(0..24)),
                _ => format!("{x}"),
            });
        }
        for t in &tokens {
            let doc = format!("{t},");
            let mut c = Cursor::new(doc.as_bytes());
            let got = c.number().unwrap_or_else(|| panic!("{t} not read"));
            let want: f64 = fast_float2::parse(t.as_bytes()).unwrap();
            assert_eq!(got.to_bits(), want.to_bits(), "{t}");
            assert!(c.eat(b','), "{t}: the cursor must stop after the number");
            // And at the very end of the input.
            let mut c = Cursor::new(t.as_bytes());
            assert_eq!(c.number().map(f64::to_bits), Some(want.to_bits()), "{t}");
            assert!(c.at_end(), "{t}");
        }
    }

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
