//! A small CDR encoder for the ROS 2 messages lvrep writes (the inverse of
//! [`super::cdr::Ros2Decoder`]): little-endian plain CDR behind the 4-byte
//! encapsulation header `00 01 00 00`, each primitive aligned to its own
//! size counted from the end of the header, sequences as a `uint32` count
//! followed by the elements. Byte for byte what `mcap_ros2`'s Python
//! `CdrWriter` produces (an empty sequence adds no padding; the message is
//! not padded at its end).
//!
//! It writes fields in the order the caller calls it; the caller keeps that
//! order equal to the `ros2msg` definition it registers with the channel.

/// The encapsulation header: CDR, little-endian, no options.
pub const HEADER_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Builds one CDR message.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        CdrWriter::new()
    }
}

impl CdrWriter {
    pub fn new() -> Self {
        CdrWriter::with_capacity(64)
    }

    /// A writer whose buffer holds `capacity` bytes before it grows.
    pub fn with_capacity(capacity: usize) -> Self {
        let mut buf = Vec::with_capacity(capacity + HEADER_LE.len());
        buf.extend_from_slice(&HEADER_LE);
        CdrWriter { buf }
    }

    /// Pads with zeros to a multiple of `size` past the header.
    fn align(&mut self, size: usize) {
        let pos = self.buf.len() - HEADER_LE.len();
        let pad = (size - pos % size) % size;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    pub fn bool(&mut self, v: bool) -> &mut Self {
        self.buf.push(u8::from(v));
        self
    }

    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }

    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn i64(&mut self, v: i64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn f32(&mut self, v: f32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A `string`: `uint32` length including the NUL, the bytes, a NUL.
    pub fn string(&mut self, s: &str) -> Result<&mut Self, String> {
        let n = u32::try_from(s.len() + 1)
            .map_err(|_| format!("a string of {} bytes is too long for CDR", s.len()))?;
        self.u32(n);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        Ok(self)
    }

    /// A sequence count; errors past `u32::MAX` elements.
    fn count(&mut self, n: usize) -> Result<&mut Self, String> {
        let n = u32::try_from(n)
            .map_err(|_| format!("a sequence of {n} elements is too long for CDR"))?;
        Ok(self.u32(n))
    }

    /// A `float32[]` (unbounded sequence).
    pub fn f32_seq(&mut self, v: &[f32]) -> Result<&mut Self, String> {
        self.count(v.len())?;
        for &x in v {
            self.f32(x);
        }
        Ok(self)
    }

    /// A `float64[]` (unbounded sequence).
    pub fn f64_seq(&mut self, v: &[f64]) -> Result<&mut Self, String> {
        self.count(v.len())?;
        for &x in v {
            self.f64(x);
        }
        Ok(self)
    }

    /// The message bytes, header included.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::Value;
    use crate::io::cdr::Ros2Decoder;

    fn floats(v: &Value, name: &str) -> Vec<f64> {
        v.get_path(name).unwrap().to_f64_vec().unwrap()
    }

    #[test]
    fn round_trips_through_the_decoder_with_alignment() {
        // bool, then a float64 array: 1 byte, pad to 4 for the count, then
        // pad to 8 for the elements; a float64 after a uint8 pads to 8.
        let def = "bool flag\nfloat64[] xs\nuint8 tag\nfloat64 y\nstring name\nfloat32[] empty\nint64 t\nuint32 n\nfloat32 r\n";
        let dec = Ros2Decoder::new("t/msg/Mixed", def).unwrap();
        let mut w = CdrWriter::new();
        w.bool(true);
        w.f64_seq(&[1.5, -2.25e300]).unwrap();
        w.u8(7).f64(f64::MIN_POSITIVE);
        w.string("hé").unwrap();
        w.f32_seq(&[]).unwrap();
        w.i64(-5).u32(u32::MAX).f32(0.1);
        let bytes = w.finish();
        // header(4) bool(1) pad(3) count(4) xs(16) tag(1) pad(7) y(8)
        // len(4) "hé\0"(4) count(4) pad(4) t(8) n(4) r(4)
        assert_eq!(&bytes[..4], &HEADER_LE);
        assert_eq!(
            bytes.len(),
            4 + 1 + 3 + 4 + 16 + 1 + 7 + 8 + 4 + 4 + 4 + 4 + 8 + 4 + 4
        );
        let v = dec.decode(&bytes).unwrap();
        assert_eq!(v.get_path("flag").and_then(Value::as_bool), Some(true));
        assert_eq!(floats(&v, "xs"), [1.5, -2.25e300]);
        assert_eq!(v.get_path("tag").and_then(Value::as_u64), Some(7));
        assert_eq!(
            v.get_path("y").and_then(Value::as_f64),
            Some(f64::MIN_POSITIVE)
        );
        assert_eq!(v.get_path("name").and_then(Value::as_str), Some("hé"));
        assert!(floats(&v, "empty").is_empty());
        assert_eq!(v.get_path("t").and_then(Value::as_f64), Some(-5.0));
        assert_eq!(
            v.get_path("n").and_then(Value::as_u64),
            Some(u64::from(u32::MAX))
        );
        assert_eq!(
            v.get_path("r").and_then(Value::as_f64),
            Some(f64::from(0.1f32))
        );
    }

    #[test]
    fn an_empty_sequence_adds_no_padding_like_the_python_writer() {
        let mut w = CdrWriter::new();
        w.bool(false).f64_seq(&[]).unwrap();
        // bool, pad to 4, count: no padding for elements that are not there.
        assert_eq!(w.finish(), [0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
    }
}
