//! CDR (ROS 2) messages: not built yet in this commit; the decoder lands
//! with its ros2msg schema parser.

use super::Value;

#[derive(Debug)]
pub struct Ros2Decoder;

impl Ros2Decoder {
    pub fn new(name: &str, _text: &str) -> Result<Self, String> {
        Err(format!("CDR decoding of `{name}` is not available in this build"))
    }
    pub fn decode(&self, _data: &[u8]) -> Result<Value, String> {
        Err("CDR decoding is not available in this build".into())
    }
}
