//! int8 convolutions: packed weights and the fused conv+ReLU of libtorch's quantized CPU
//! kernels (fbgemm), through the C++ shim in `csrc/quantized_conv.cpp` (tch wraps neither).
//! Activations are quint8 with zero point 0 (every one follows a ReLU), weights qint8 per
//! output channel; the sums are exact int32, so a patch's result never depends on what
//! shares its pass.

use std::ffi::{CStr, c_char, c_void};
use std::ptr::NonNull;
use tch::Tensor;
use torch_sys::C_tensor;

unsafe extern "C" {
    fn grasp_use_fbgemm(err: *mut c_char, err_len: usize) -> bool;
    fn grasp_packed_conv_new(
        qweight: *const C_tensor,
        bias: *const C_tensor,
        stride: i64,
        padding: i64,
        err: *mut c_char,
        err_len: usize,
    ) -> *mut c_void;
    fn grasp_packed_conv_free(packed: *mut c_void);
    fn grasp_quantized_conv2d_relu(qx: *const C_tensor, packed: *const c_void, scale: f64, err: *mut c_char, err_len: usize) -> *mut C_tensor;
}

/// Runs a shim call that reports failure as null plus a NUL-terminated message in a buffer.
fn checked<T>(call: impl FnOnce(*mut c_char, usize) -> Option<T>) -> Result<T, String> {
    let mut err = [0 as c_char; 512];
    call(err.as_mut_ptr(), err.len()).ok_or_else(|| {
        // SAFETY: the shim NUL-terminates `err` whenever it reports a failure.
        unsafe { CStr::from_ptr(err.as_ptr()) }.to_string_lossy().into_owned()
    })
}

/// Selects fbgemm for this process's int8 kernels (libtorch's default engine on x86 may pick
/// oneDNN, whose small-batch kernels were slower here); an error where this libtorch has none.
pub(crate) fn use_fbgemm() -> Result<(), String> {
    static RESULT: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    // SAFETY: the shim only writes within `err`'s length.
    RESULT.get_or_init(|| checked(|e, n| unsafe { grasp_use_fbgemm(e, n) }.then_some(()))).clone()
}

/// The largest quantized weight. AVX2 has no int8 dot product: fbgemm multiplies u8 by s8 in
/// pairs summed into a saturating int16 (vpmaddubsw), where 255 x 127 x 2 overflows and a
/// bright patch gets a wrong sum (the test below fails at 127). At 63, 255 x 63 x 2 = 32130 always fits; the
/// weights lose a bit of resolution, which moved int8-f32 agreement within its noise on the
/// sample (250 against 253 of 264 top-1 verdicts, PSO seeds 0-3).
const WEIGHT_LEVELS: f64 = 63.0;

/// One convolution's weights packed for fbgemm, with its square stride and padding.
pub(crate) struct PackedConv(NonNull<c_void>);

// SAFETY: the packed parameters are written once, when packed, and only read after that; a
// network (and so its packed layers) is used by one thread at a time.
unsafe impl Send for PackedConv {}

impl Drop for PackedConv {
    fn drop(&mut self) {
        // SAFETY: the pointer came from grasp_packed_conv_new and is freed once, here.
        unsafe { grasp_packed_conv_free(self.0.as_ptr()) }
    }
}

impl PackedConv {
    /// Packs `weight` [out, in, 3, 3] (f32, quantized here per output channel to qint8) with
    /// its f32 `bias`.
    pub(crate) fn new(weight: &Tensor, bias: &Tensor, stride: i64, padding: i64) -> Result<Self, String> {
        use_fbgemm()?;
        let out = weight.size()[0];
        let w = weight.to_kind(tch::Kind::Float).contiguous();
        // Symmetric per-channel scales: the largest weight of each output channel maps to
        // WEIGHT_LEVELS.
        let scales = (w.abs().amax([1i64, 2, 3].as_slice(), false) / WEIGHT_LEVELS).clamp_min(1e-12).to_kind(tch::Kind::Double);
        let zeros = Tensor::zeros([out], (tch::Kind::Int64, w.device()));
        let q = w.quantize_per_channel(&scales, &zeros, 0, tch::Kind::QInt8);
        let bias = bias.to_kind(tch::Kind::Float).contiguous();
        // SAFETY: both tensors are live for the call; the shim copies what it keeps.
        let ptr = checked(|e, n| NonNull::new(unsafe { grasp_packed_conv_new(q.as_ptr(), bias.as_ptr(), stride, padding, e, n) }))?;
        Ok(Self(ptr))
    }

    /// relu(conv(qx)) requantized to quint8 with `scale` (zero point 0).
    pub(crate) fn conv_relu(&self, qx: &Tensor, scale: f64) -> Result<Tensor, String> {
        // SAFETY: `qx` and the packed parameters are live for the call; the result is a new
        // heap tensor that `from_ptr` takes ownership of, as tch does with its own results.
        checked(|e, n| NonNull::new(unsafe { grasp_quantized_conv2d_relu(qx.as_ptr(), self.0.as_ptr(), scale, e, n) }))
            .map(|p| unsafe { Tensor::from_ptr(p.as_ptr()) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// Uniform values in [lo, hi) from a generator of the test's own: libtorch's is
    /// process-wide, and tests that draw from it in parallel threads change each other's data.
    fn uniform(shape: &[i64], lo: f64, hi: f64, rng: &mut grasp_core::rng::Rng) -> Tensor {
        let n: i64 = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| rng.range(lo, hi) as f32).collect();
        Tensor::from_slice(&v).view(shape)
    }

    #[test]
    fn an_int8_convolution_stays_close_to_f32_and_ignores_its_batch() {
        let mut rng = grasp_core::rng::Rng::new(4);
        let x = uniform(&[40, 12, 12, 8], 0.0, 1.0, &mut rng).permute([0, 3, 1, 2]);
        // Spreads of 0.2 and 0.1, as randn x 0.2 and x 0.1 would give.
        let w = uniform(&[16, 8, 3, 3], -0.35, 0.35, &mut rng);
        let b = uniform(&[16], -0.17, 0.17, &mut rng);
        let f32s = x.conv2d(&w, Some(&b), [2, 2], [1, 1], [1, 1], 1).relu();
        let scale = f32s.max().double_value(&[]) / 255.0;
        let packed = PackedConv::new(&w, &b, 2, 1).expect("libtorch ships fbgemm on x86-64");
        let qx = x.quantize_per_tensor(1.0 / 255.0, 0, Kind::QUInt8);
        let q = packed.conv_relu(&qx, scale).expect("shapes fit");
        assert_eq!(q.size(), f32s.size());
        let err = (q.dequantize() - &f32s).abs().max().double_value(&[]);
        assert!(err < 4.0 * scale, "int8 is off by {err}, {:.1} steps", err / scale);
        // A patch's result alone equals its result among 39 others, bit for bit.
        let alone = packed.conv_relu(&qx.narrow(0, 7, 1), scale).unwrap();
        assert!(alone.int_repr().equal(&q.narrow(0, 7, 1).int_repr()));
    }

    #[test]
    fn a_call_the_kernels_cannot_do_is_an_error_not_a_crash() {
        let w = Tensor::randn([4, 5, 3, 3], (Kind::Float, Device::Cpu));
        let packed = PackedConv::new(&w, &Tensor::zeros([4], (Kind::Float, Device::Cpu)), 1, 0).unwrap();
        let qx = Tensor::rand([2, 3, 8, 8], (Kind::Float, Device::Cpu)).quantize_per_tensor(0.01, 0, Kind::QUInt8);
        assert!(!packed.conv_relu(&qx, 0.1).expect_err("3 input channels against weights for 5").is_empty());
    }
}
