//! The two wire forms of the proto's tensors and of a step's per-instance values: one field per
//! value (`data`, `rewards`, the flags) or the values' little-endian bytes (`raw`, as Triton's raw
//! contents, and `rewards_raw`, `flags_raw`). Encoding `raw` lends prost the values' own memory,
//! and decoding it is one copy (prost slices the received buffer); packed fields cost prost a few
//! ns per value, most of a 1024-instance step's gRPC overhead. Server and the Python package's
//! native client both use these, so the forms agree.

use prost::bytes::Bytes;

use crate::batch::StepBuffers;
use crate::proto as pb;

/// Bits of a step response's `flags_raw` byte.
const TERMINATED: u8 = 1;
const TRUNCATED: u8 = 2;
const FINAL: u8 = 4;

/// A step's outputs for a batch of `n` instances with `d` observation channels and `k` info
/// columns (`b.info` is `n × k`: all [`INFO_LEN`](crate::batch::INFO_LEN), or a selection's)
/// as a `StepResponse`: tensors and per-instance values in their `raw` forms if `raw`. Final
/// observations and their mask are sent when the buffers hold one (same-step autoreset, a step
/// in which an instance ended): on the other steps they would be zeros and a mask of `false`,
/// as many bytes as the observations.
pub fn step_response(mut b: StepBuffers, n: usize, d: usize, k: usize, raw: bool) -> pb::StepResponse {
    if !b.final_mask.contains(&true) {
        b.final_mask = Vec::new();
    }
    let mut r = pb::StepResponse {
        observations: Some(f32_tensor(b.obs, n, d, raw)),
        info: Some(f64_tensor(b.info, n, k, raw)),
        final_observations: (!b.final_mask.is_empty()).then(|| f32_tensor(b.final_obs, n, d, raw)),
        ..Default::default()
    };
    if raw {
        let ended = |i: usize| b.final_mask.get(i).is_some_and(|&f| f);
        let flags: Vec<u8> = (b.terminated.iter().zip(&b.truncated).enumerate())
            .map(|(i, (&te, &tr))| {
                (u8::from(te) * TERMINATED) | (u8::from(tr) * TRUNCATED) | (u8::from(ended(i)) * FINAL)
            })
            .collect();
        r.flags_raw = flags.into();
        (r.rewards, r.rewards_raw) = encode(b.reward, true, f64::to_le_bytes);
    } else {
        (r.rewards, r.terminated, r.truncated, r.final_mask) = (b.reward, b.terminated, b.truncated, b.final_mask);
    }
    r
}

/// The outputs a `StepResponse` carries for a batch of `n` instances with `d` observation
/// channels and `k` info columns, whichever form each came in; an error says what is malformed
/// or does not match the batch. `final_obs` and `final_mask` are empty when the response has no
/// final observations.
pub fn step_outputs(r: pb::StepResponse, n: usize, d: usize, k: usize) -> Result<StepBuffers, String> {
    let obs = f32_values(r.observations.ok_or("no observations")?).map_err(|e| format!("observations: {e}"))?;
    let info = f64_values(r.info.ok_or("no info")?).map_err(|e| format!("info: {e}"))?;
    let reward = decode(r.rewards, &r.rewards_raw, f64::from_le_bytes).map_err(|e| format!("rewards: {e}"))?;
    let finals = r.final_observations.map(f32_values).transpose().map_err(|e| format!("final observations: {e}"))?;
    let (terminated, truncated, final_mask) = if r.flags_raw.is_empty() {
        (r.terminated, r.truncated, r.final_mask)
    } else {
        if !(r.terminated.is_empty() && r.truncated.is_empty() && r.final_mask.is_empty()) {
            return Err("both flags_raw and the flag fields are set (send one)".into());
        }
        let known = if finals.is_some() { TERMINATED | TRUNCATED | FINAL } else { TERMINATED | TRUNCATED };
        if let Some(f) = r.flags_raw.iter().find(|&&f| f & !known != 0) {
            return Err(format!("flags_raw: byte {f:#04x} has bits outside {known:#04x}"));
        }
        let bits = |bit: u8| r.flags_raw.iter().map(|&f| f & bit != 0).collect::<Vec<bool>>();
        (bits(TERMINATED), bits(TRUNCATED), if finals.is_some() { bits(FINAL) } else { Vec::new() })
    };
    let finals_fit = match &finals {
        Some(f) => f.len() == n * d && final_mask.len() == n,
        None => final_mask.is_empty(),
    };
    let fit = obs.len() == n * d
        && reward.len() == n
        && terminated.len() == n
        && truncated.len() == n
        && info.len() == n * k
        && finals_fit;
    if !fit {
        return Err(format!("sizes do not match a batch of {n} with {d} observation channels and {k} info columns"));
    }
    Ok(StepBuffers { obs, reward, terminated, truncated, info, final_obs: finals.unwrap_or_default(), final_mask })
}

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
    use crate::batch::INFO_LEN;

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

    /// Buffers of 3 instances with 2 observation channels, every flag combination among them.
    fn buffers(same_step: bool) -> StepBuffers {
        let (n, d) = (3, 2);
        StepBuffers {
            obs: (0..n * d).map(|i| i as f32 - 2.5).collect(),
            reward: vec![-0.0, 1e-300, -7.5],
            terminated: vec![true, false, true],
            truncated: vec![false, true, true],
            info: (0..n * INFO_LEN).map(|i| (i as f64).sqrt()).collect(),
            final_obs: if same_step { vec![0.5; n * d] } else { vec![] },
            final_mask: if same_step { vec![true, false, true] } else { vec![] },
        }
    }

    #[test]
    fn step_responses_carry_the_same_outputs_in_both_forms() {
        for same_step in [false, true] {
            for raw in [false, true] {
                let b = buffers(same_step);
                let r = step_response(b.clone(), 3, 2, INFO_LEN, raw);
                assert_eq!(r.rewards.is_empty(), raw);
                assert_eq!(r.rewards_raw.len(), if raw { 24 } else { 0 });
                assert_eq!((r.flags_raw.is_empty(), r.terminated.is_empty()), (!raw, raw));
                assert_eq!(r.final_observations.is_some(), same_step);
                if raw {
                    let fin = if same_step { FINAL } else { 0 };
                    assert_eq!(&r.flags_raw[..], &[TERMINATED | fin, TRUNCATED, TERMINATED | TRUNCATED | fin]);
                }
                let got = step_outputs(r, 3, 2, INFO_LEN).unwrap();
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&got.reward), bits(&b.reward), "same_step={same_step} raw={raw}");
                assert_eq!(bits(&got.info), bits(&b.info));
                assert_eq!((got.obs, got.final_obs), (b.obs, b.final_obs));
                assert_eq!((got.terminated, got.truncated, got.final_mask), (b.terminated, b.truncated, b.final_mask));
            }
        }
    }

    #[test]
    fn final_observations_are_sent_on_steps_where_an_instance_ended() {
        for raw in [false, true] {
            let mut b = buffers(true);
            b.final_mask = vec![false; 3];
            b.final_obs = vec![0.0; 6];
            let r = step_response(b.clone(), 3, 2, INFO_LEN, raw);
            assert!(r.final_observations.is_none() && r.final_mask.is_empty(), "raw={raw}");
            let got = step_outputs(r, 3, 2, INFO_LEN).unwrap();
            assert!(got.final_obs.is_empty() && got.final_mask.is_empty());
            assert_eq!((got.obs, got.terminated), (b.obs, b.terminated));
        }
    }

    #[test]
    fn a_selection_of_info_columns_makes_the_round_trip() {
        for raw in [false, true] {
            for k in [0, 2] {
                let mut b = buffers(false);
                b.info = (0..3 * k).map(|i| i as f64 + 0.5).collect();
                let r = step_response(b.clone(), 3, 2, k, raw);
                assert_eq!(r.info.as_ref().unwrap().shape, vec![3, k as u32]);
                assert_eq!(step_outputs(r, 3, 2, k).unwrap(), b, "k={k} raw={raw}");
            }
        }
    }

    #[test]
    fn malformed_step_responses_are_errors() {
        let raw = || step_response(buffers(false), 3, 2, INFO_LEN, true);
        let err = |r: pb::StepResponse| step_outputs(r, 3, 2, INFO_LEN).unwrap_err();
        assert!(step_outputs(raw(), 3, 2, INFO_LEN).is_ok());
        let mut r = raw();
        r.rewards = vec![1.0; 3];
        assert!(err(r).contains("rewards: both"));
        let mut r = raw();
        r.truncated = vec![true; 3];
        assert!(err(r).contains("both flags_raw and the flag fields"));
        let mut r = raw();
        r.flags_raw = vec![FINAL, 0, 0].into();
        assert!(err(r).contains("bits outside"), "a final bit without final observations");
        let mut r = raw();
        r.flags_raw = vec![0x80, 0, 0].into();
        assert!(err(r).contains("0x80"));
        let mut r = raw();
        r.flags_raw = vec![0; 2].into();
        assert!(err(r).contains("do not match a batch of 3"));
        let mut r = raw();
        r.rewards_raw = vec![0; 20].into();
        assert!(err(r).contains("rewards: raw holds 20 bytes"));
        assert!(step_outputs(raw(), 4, 2, INFO_LEN).unwrap_err().contains("batch of 4"));
        assert!(step_outputs(raw(), 3, 2, 2).unwrap_err().contains("and 2 info columns"));
        assert!(err(pb::StepResponse::default()).contains("no observations"));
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
