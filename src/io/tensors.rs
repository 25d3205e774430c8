//! Float32 tensors in safetensors files: the one encoding and decoding that
//! the policy, model and online checkpoints share.

use safetensors::Dtype;
use safetensors::tensor::TensorView;

/// The safetensors bytes of named float32 tensors (`name`, `shape`,
/// values; little-endian), with `format: pt` metadata as PyTorch's
/// `save_file` writes it.
pub fn encode_f32<'a>(
    tensors: impl IntoIterator<Item = (&'a str, &'a [usize], &'a [f32])>,
) -> Result<Vec<u8>, String> {
    let bytes: Vec<(&str, &[usize], Vec<u8>)> = tensors
        .into_iter()
        .map(|(n, shape, data)| {
            (
                n,
                shape,
                data.iter().flat_map(|x| x.to_le_bytes()).collect(),
            )
        })
        .collect();
    let views = bytes
        .iter()
        .map(|(n, shape, b)| {
            TensorView::new(Dtype::F32, shape.to_vec(), b)
                .map(|v| (*n, v))
                .map_err(|e| format!("tensor `{n}`: {e}"))
        })
        .collect::<Result<Vec<_>, String>>()?;
    let meta = std::collections::HashMap::from([("format".to_string(), "pt".to_string())]);
    safetensors::serialize(views, Some(meta)).map_err(|e| e.to_string())
}

/// The values of `t` (named `name` in messages) as f32, refusing another
/// dtype and any non-finite value; the error says which and where.
pub fn finite_f32(name: &str, t: &TensorView<'_>) -> Result<Vec<f32>, String> {
    if t.dtype() != Dtype::F32 {
        return Err(format!("tensor `{name}` is {:?}, expected F32", t.dtype()));
    }
    let data: Vec<f32> = t
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    if let Some(i) = data.iter().position(|x| !x.is_finite()) {
        return Err(format!(
            "tensor `{name}` holds a non-finite value at flat index {i}"
        ));
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_and_refuses_by_name() {
        let bytes: Vec<u8> = [1.5f32, -2.0]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let t = TensorView::new(Dtype::F32, vec![2], &bytes).unwrap();
        assert_eq!(finite_f32("w", &t).unwrap(), vec![1.5, -2.0]);
        let nan: Vec<u8> = [0.0f32, f32::NAN]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let t = TensorView::new(Dtype::F32, vec![2], &nan).unwrap();
        assert_eq!(
            finite_f32("w", &t).unwrap_err(),
            "tensor `w` holds a non-finite value at flat index 1"
        );
        let t = TensorView::new(Dtype::F64, vec![1], &bytes).unwrap();
        assert!(finite_f32("w", &t).unwrap_err().contains("expected F32"));
    }
}
