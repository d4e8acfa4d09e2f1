//! The two wire forms of the proto's tensors: one field per value (`data`) or the values'
//! little-endian bytes (`raw`, as Triton's raw contents). Encoding `raw` lends prost the values'
//! own memory, and decoding it is one copy (prost slices the received buffer); packed `data`
//! costs prost a few ns per value, most of a 1024-instance step's gRPC overhead. Server and the
//! Python package's native client both use these, so the forms agree.

use prost::bytes::Bytes;

use crate::proto as pb;

/// A row-major float32 tensor of `rows × cols`, in `raw` form if `raw`.
pub fn f32_tensor(data: Vec<f32>, rows: usize, cols: usize, raw: bool) -> pb::Tensor {
    let (data, raw) = encode(data, raw, f32::to_le_bytes);
    pb::Tensor { shape: vec![rows as u32, cols as u32], data, raw }
}

/// A row-major float64 tensor of `rows × cols`, in `raw` form if `raw`.
pub fn f64_tensor(data: Vec<f64>, rows: usize, cols: usize, raw: bool) -> pb::DoubleTensor {
    let (data, raw) = encode(data, raw, f64::to_le_bytes);
    pb::DoubleTensor { shape: vec![rows as u32, cols as u32], data, raw }
}

/// A tensor's values, whichever form it came in; an error names what is wrong (both forms set,
/// or raw bytes that are not whole values).
pub fn f32_values(t: pb::Tensor) -> Result<Vec<f32>, String> {
    decode(t.data, &t.raw, f32::from_le_bytes)
}

/// A float64 tensor's values, whichever form it came in (see [`f32_values`]).
pub fn f64_values(t: pb::DoubleTensor) -> Result<Vec<f64>, String> {
    decode(t.data, &t.raw, f64::from_le_bytes)
}

/// Floats whose in-memory bytes are their little-endian wire form.
trait LeFloat: Copy + Send + 'static {}
impl LeFloat for f32 {}
impl LeFloat for f64 {}

/// A vector of floats lent to [`Bytes::from_owner`] as its bytes (little-endian hosts only).
struct LeBytes<T>(Vec<T>);

impl<T: LeFloat> AsRef<[u8]> for LeBytes<T> {
    fn as_ref(&self) -> &[u8] {
        // SAFETY: f32 and f64 have no padding and every byte pattern is a valid u8; the slice
        // covers exactly the vector's initialised elements and lives as long as `self`.
        unsafe { std::slice::from_raw_parts(self.0.as_ptr().cast::<u8>(), std::mem::size_of_val(self.0.as_slice())) }
    }
}

/// The `(data, raw)` fields of `values`: one of them filled, as `raw` asks.
fn encode<T: LeFloat, const W: usize>(values: Vec<T>, raw: bool, f: fn(T) -> [u8; W]) -> (Vec<T>, Bytes) {
    if !raw {
        return (values, Bytes::new());
    }
    if cfg!(target_endian = "little") {
        // The values' own memory is their wire form: no copy until prost writes the message.
        return (Vec::new(), Bytes::from_owner(LeBytes(values)));
    }
    let mut out = vec![0u8; values.len() * W];
    for (c, &v) in out.chunks_exact_mut(W).zip(&values) {
        c.copy_from_slice(&f(v));
    }
    (Vec::new(), Bytes::from(out))
}

/// The values of the `(data, raw)` fields, whichever is set.
fn decode<T, const W: usize>(data: Vec<T>, raw: &[u8], f: fn([u8; W]) -> T) -> Result<Vec<T>, String> {
    if raw.is_empty() {
        return Ok(data);
    }
    if !data.is_empty() {
        return Err("both data and raw are set (send one)".into());
    }
    if raw.len() % W != 0 {
        return Err(format!("raw holds {} bytes, not a whole number of {W}-byte values", raw.len()));
    }
    // `chunks_exact` of a length that is a multiple of W: every chunk converts.
    Ok(raw.chunks_exact(W).map(|c| f(c.try_into().unwrap_or([0; W]))).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_forms_carry_the_same_bits() {
        let f = vec![1.5f32, -0.0, f32::MIN_POSITIVE, 3.0e38, -7.25];
        let d = vec![1.5f64, -0.0, f64::MIN_POSITIVE, 1e300, -7.25e-300, 0.1];
        for raw in [false, true] {
            let t = f32_tensor(f.clone(), 5, 1, raw);
            assert_eq!(t.raw.is_empty(), !raw);
            let back = f32_values(t).unwrap();
            assert!(back.iter().zip(&f).all(|(a, b)| a.to_bits() == b.to_bits()));
            let t = f64_tensor(d.clone(), 2, 3, raw);
            assert_eq!(t.shape, vec![2, 3]);
            let back = f64_values(t).unwrap();
            assert!(back.iter().zip(&d).all(|(a, b)| a.to_bits() == b.to_bits()));
        }
        // Little-endian on the wire whatever the host.
        assert_eq!(f32_tensor(vec![1.0], 1, 1, true).raw, vec![0, 0, 0x80, 0x3f]);
    }

    #[test]
    fn malformed_tensors_are_errors() {
        let both = pb::Tensor { shape: vec![1], data: vec![1.0], raw: vec![0; 4].into() };
        assert!(f32_values(both).unwrap_err().contains("both"));
        let ragged = pb::DoubleTensor { shape: vec![1], data: vec![], raw: vec![0; 12].into() };
        assert!(f64_values(ragged).unwrap_err().contains("12 bytes"));
        assert_eq!(f32_values(pb::Tensor::default()).unwrap(), Vec::<f32>::new());
    }
}
