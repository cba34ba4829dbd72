//! Shared by the parity tests: JSON arrays (any depth) as f32 tensors.
use tch::Tensor;

/// A nested JSON array of numbers as a tensor of the same shape.
pub fn tensor(v: &serde_json::Value) -> Tensor {
    fn flat(v: &serde_json::Value, out: &mut Vec<f32>, shape: &mut Vec<i64>, depth: usize) {
        match v {
            serde_json::Value::Array(a) => {
                if shape.len() == depth {
                    shape.push(a.len() as i64);
                }
                for x in a {
                    flat(x, out, shape, depth + 1);
                }
            }
            x => out.push(x.as_f64().unwrap() as f32),
        }
    }
    let (mut out, mut shape) = (Vec::new(), Vec::new());
    flat(v, &mut out, &mut shape, 0);
    Tensor::from_slice(&out).view(shape.as_slice())
}
