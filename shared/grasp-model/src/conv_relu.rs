//! relu(conv2d(x, w, b)) as one oneDNN call: a convolution with its ReLU as a post-op, through
//! the C++ shim in `csrc/conv_relu.cpp` (tch does not wrap the op). Eager libtorch runs the
//! ReLU as a separate pass whose bf16 kernel is AVX2-only: 17% of in-process detection time on
//! an AMX Xeon (perf), gone when fused. The values are the same as conv2d + relu (tested).

use std::ffi::{CStr, c_char};
use tch::Tensor;
use torch_sys::C_tensor;

unsafe extern "C" {
    fn grasp_conv2d_relu(
        x: *const C_tensor,
        w: *const C_tensor,
        b: *const C_tensor,
        stride: i64,
        padding: i64,
        err: *mut c_char,
        err_len: usize,
    ) -> *mut C_tensor;
}

/// relu(conv2d(x, w, b)) with square `stride` and `padding`; an error when this libtorch
/// cannot (no oneDNN, a device other than the CPU, shapes that do not fit).
pub(crate) fn conv2d_relu(x: &Tensor, w: &Tensor, b: &Tensor, stride: i64, padding: i64) -> Result<Tensor, String> {
    let mut err = [0 as c_char; 512];
    // SAFETY: the three pointers are live tch tensors for the duration of the call; the shim
    // copies them into its argument stack and returns a new heap tensor (or null), which
    // `from_ptr` takes ownership of exactly as tch does with its own C API's results.
    let out = unsafe { grasp_conv2d_relu(x.as_ptr(), w.as_ptr(), b.as_ptr(), stride, padding, err.as_mut_ptr(), err.len()) };
    if out.is_null() {
        // SAFETY: the shim always NUL-terminates `err` when it returns null.
        return Err(unsafe { CStr::from_ptr(err.as_ptr()) }.to_string_lossy().into_owned());
    }
    // SAFETY: see above.
    Ok(unsafe { Tensor::from_ptr(out) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// In bf16 where this CPU lets oneDNN take it; elsewhere the bf16 call must be refused
    /// with libtorch's reason (the network then runs eager, `fused.rs`), never crash.
    #[test]
    fn fused_conv_relu_equals_conv_then_relu_in_f32_and_bf16() {
        tch::manual_seed(3);
        for kind in [Kind::Float, Kind::BFloat16] {
            for (n, stride, padding) in [(5, 1, 0), (40, 2, 1)] {
                let x = Tensor::rand([n, 8, 12, 12], (Kind::Float, Device::Cpu)).to_kind(kind);
                let w = (Tensor::randn([16, 8, 3, 3], (Kind::Float, Device::Cpu)) * 0.2).to_kind(kind);
                let b = Tensor::randn([16], (Kind::Float, Device::Cpu)).to_kind(kind);
                let eager = x.conv2d(&w, Some(&b), [stride, stride], [padding, padding], [1, 1], 1).relu();
                let fused = conv2d_relu(&x, &w, &b, stride, padding);
                if kind == Kind::BFloat16 && !crate::cpu::onednn_takes_bf16() {
                    let e = fused.expect_err("oneDNN has no bf16 convolution on this CPU");
                    assert!(e.contains("bf16"), "refused for another reason: {e}");
                    continue;
                }
                let fused = fused.expect("libtorch has oneDNN on x86-64");
                assert_eq!(fused.size(), eager.size());
                let diff = (fused.to_kind(Kind::Float) - eager.to_kind(Kind::Float)).abs().max().double_value(&[]);
                assert_eq!(diff, 0.0, "{kind:?}, {n} patches, stride {stride}");
            }
        }
    }

    #[test]
    fn a_call_libtorch_cannot_do_is_an_error_not_a_crash() {
        let x = Tensor::rand([2, 3, 8, 8], (Kind::Float, Device::Cpu));
        let w = Tensor::rand([4, 5, 3, 3], (Kind::Float, Device::Cpu));
        let b = Tensor::rand([4], (Kind::Float, Device::Cpu));
        let e = conv2d_relu(&x, &w, &b, 1, 0).expect_err("3 input channels against weights for 5");
        assert!(!e.is_empty());
    }
}
