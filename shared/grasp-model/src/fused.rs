//! The inference form of the final architectures: each BatchNorm folded into its convolution
//! (w' = w g / sqrt(var + eps), b' = beta - mean g / sqrt(var + eps)) and the input scaling
//! x -> 2x - 1 folded into conv1 (exact there: conv1 has no padding, so every tap sees a real
//! pixel). Same function as the training network in eval mode, up to rounding, with two fewer
//! passes over memory per layer; in bf16 on AMX the forward pass is ~1.7x faster (DESIGN.md).
//!
//! A convolution whose output is a single pixel (conv6-8 of `final-s2`: 2x2 -> 1x1, then
//! 1x1 -> 1x1) is a matrix product of the taps that see real pixels; the rest see zero
//! padding. It runs as one: oneDNN's convolution on a 1x1 map took a quarter of the bf16
//! forward pass for a tenth of its FLOPs (DESIGN.md, Speed). That is done in bf16 only, and
//! there these products and the head run in f32: libtorch's bf16 matrix product gives a row
//! a result that depends on the other rows of its pass (scripts/forward_layers.py: a 130 -> 256
//! layer, 6 of 60 random sub-batches differed in the last bit), and a patch's score must not depend on what
//! shares its pass. f32 products agree from 16 rows on, and they cost little here. An f32
//! network keeps its convolutions and so its exact values (training mines with it).
//!
//! int8 (CPUs without bf16 units): conv2 onwards run as fbgemm's u8 x s8 convolutions with
//! their ReLU fused (`quantized.rs`), at the activation scales calibration measured
//! (`calibrate.rs`); conv1 stays f32 (its depth input is not confined to [0, 1]) and its
//! output is quantized once; the one-pixel layers and the head run as f32 products on the
//! dequantized features. Integer sums are exact, so int8 scores too are independent of what
//! shares their pass.

use crate::arch::{ModelSpec, conv_plan};
use crate::conv_relu::conv2d_relu;
use crate::quantized::PackedConv;
use std::collections::HashMap;
use tch::{Kind, Tensor, nn};

/// BatchNorm's epsilon as tch's `batch_norm2d` default config uses it.
const BN_EPS: f64 = 1e-5;

/// The arithmetic of an inference network.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Numeric<'a> {
    F32,
    Bf16,
    /// conv2 onwards in int8 with these calibrated output scales, one per convolution
    /// (`crate::calibrate`); conv1 stays f32 (its input, depth offsets included, is not
    /// confined to [0, 1], and it is 8% of the FLOPs).
    Int8(&'a [f64]),
}

enum Op {
    /// A convolution in the network's kind, its ReLU fused where oneDNN can.
    Conv { weight: Tensor, bias: Tensor },
    /// A one-pixel-output layer as an f32 matrix product: its input flattened in channels-last
    /// order and the weights [out, h * w * in] of the taps that fall on it.
    Product { weight: Tensor, bias: Tensor },
    /// An int8 convolution: quint8 in, quint8 out at `scale`. `input_scale` is set on the first
    /// one, where the f32 activations are quantized (with the previous layer's output scale).
    Int8 { packed: PackedConv, scale: f64, input_scale: Option<f64> },
}

struct Layer {
    op: Op,
    stride: i64,
    padding: i64,
}

/// For a layer with a one-pixel output: the weights of the taps that see the `side`x`side`
/// input (padded rows and columns `padding..padding + side`), laid out [out, h, w, in] to
/// match a channels-last input flattened per patch.
fn as_matrix(w: &Tensor, side: i64, padding: i64) -> Tensor {
    let o = w.size()[0];
    w.narrow(2, padding, side).narrow(3, padding, side).permute([0, 2, 3, 1]).contiguous().view([o, -1])
}

pub(crate) struct FusedNet {
    layers: Vec<Layer>,
    head_up: (Tensor, Tensor),
    head_down: (Tensor, Tensor),
    /// The refinement head's two layers (f32), with `spec.refine`, and how many layers run
    /// before it reads.
    refine: Option<((Tensor, Tensor), (Tensor, Tensor))>,
    refine_tap: usize,
    /// The kind of the patches it takes and of its f32/bf16 convolutions.
    kind: Kind,
    /// Whether each convolution runs with its ReLU fused ([`conv2d_relu`]): checked once when
    /// the network is built, since a libtorch without oneDNN (or another device) cannot.
    fused_relu: bool,
}

impl std::fmt::Debug for FusedNet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "FusedNet({} layers, {:?})", self.layers.len(), self.kind)
    }
}

/// NCHW shape with channels-last strides: the layout the patches arrive in.
fn channels_last(t: &Tensor) -> Tensor {
    t.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

impl FusedNet {
    /// Folds the trained variables of `vs`; `None` for architectures without BatchNorm
    /// (`alexnet` runs through the training network). An error where int8 is asked for and
    /// this libtorch cannot pack the weights.
    pub(crate) fn build(vs: &nn::VarStore, spec: &ModelSpec, numeric: Numeric<'_>) -> Result<Option<FusedNet>, String> {
        let plan = conv_plan(spec);
        if plan.is_empty() {
            return Ok(None);
        }
        if let Numeric::Int8(scales) = numeric
            && scales.len() != plan.len()
        {
            return Err(format!("the int8 calibration has {} scales for {} convolutions", scales.len(), plan.len()));
        }
        let kind = match numeric {
            Numeric::Bf16 => Kind::BFloat16,
            Numeric::F32 | Numeric::Int8(_) => Kind::Float,
        };
        let vars: HashMap<String, Tensor> = vs.variables();
        let get = |n: String| vars.get(&n).unwrap_or_else(|| panic!("the network has no variable {n}")).to_kind(Kind::Double);
        tch::no_grad(|| {
            let mut side = spec.input_size;
            let mut layers = Vec::with_capacity(plan.len());
            let mut quantized = false;
            for (k, l) in plan.iter().enumerate() {
                let input_side = side;
                side = l.output_side(side);
                // Only where every tap that sees input lies inside the 3x3 kernel, and not in
                // f32: there the products gained 2-8% (scripts/forward_layers.py), too little to
                // give up f32's values, which stay bit for bit those of the build before (an
                // AVX2 machine's f32 detections, training's hard-negative mining).
                let single_pixel = !matches!(numeric, Numeric::F32) && side == 1 && input_side + l.padding <= 3;
                let name = l.name();
                let w = get(format!("{name}_conv.weight"));
                let (g, beta) = (get(format!("{name}_bn.weight")), get(format!("{name}_bn.bias")));
                let (mean, var) = (get(format!("{name}_bn.running_mean")), get(format!("{name}_bn.running_var")));
                let scale = &g / (var + BN_EPS).sqrt();
                let mut weight = &w * scale.view([-1, 1, 1, 1]);
                let mut bias = beta - mean * &scale;
                if l.index == 1 {
                    // conv(2x - 1) = conv_{2w}(x) - sum(w) per output channel.
                    bias -= weight.sum_dim_intlist(&[1i64, 2, 3][..], false, Kind::Double);
                    weight *= 2.0;
                }
                let op = match numeric {
                    _ if single_pixel => {
                        Op::Product { weight: as_matrix(&weight, input_side, l.padding).to_kind(Kind::Float), bias: bias.to_kind(Kind::Float) }
                    }
                    Numeric::Int8(scales) if k > 0 => {
                        let input_scale = (!quantized).then(|| scales[k - 1]);
                        quantized = true;
                        Op::Int8 { packed: PackedConv::new(&weight, &bias, l.stride, l.padding)?, scale: scales[k], input_scale }
                    }
                    _ => Op::Conv { weight: channels_last(&weight.to_kind(kind)), bias: bias.to_kind(kind) },
                };
                layers.push(Layer { op, stride: l.stride, padding: l.padding });
            }
            let lin = |n: &str| (get(format!("{n}.weight")).to_kind(Kind::Float), get(format!("{n}.bias")).to_kind(Kind::Float));
            let refine = spec.refine.then(|| (lin("refine_up"), lin("refine_down")));
            let refine_tap = crate::arch::refine_tap(spec).map_or(0, |t| t.0);
            let mut net = FusedNet { layers, head_up: lin("head_up"), head_down: lin("head_down"), refine, refine_tap, kind, fused_relu: false };
            net.fused_relu = net.fused_relu_works();
            Ok(Some(net))
        })
    }

    pub(crate) fn kind(&self) -> Kind {
        self.kind
    }

    /// The fused convolution gives conv1's exact output on a batch of random patches.
    fn fused_relu_works(&self) -> bool {
        let Op::Conv { weight, bias } = &self.layers[0].op else { return false };
        let l = &self.layers[0];
        let x = channels_last(&Tensor::rand([16, weight.size()[1], 24, 24], (Kind::Float, weight.device())).to_kind(self.kind));
        let eager = x.conv2d(weight, Some(bias), [l.stride, l.stride], [l.padding, l.padding], [1, 1], 1).relu_();
        match conv2d_relu(&x, weight, bias, l.stride, l.padding) {
            Ok(fused) => fused.equal(&eager),
            Err(_) => false,
        }
    }

    /// One layer on `x`: f32/bf16 activations, or quint8 between int8 layers.
    fn layer(&self, l: &Layer, x: Tensor) -> Tensor {
        let quantized = x.kind() == Kind::QUInt8;
        match &l.op {
            Op::Product { weight, bias } => {
                let x = if quantized { x.dequantize() } else { x };
                // [n, c, h, w] with channels-last strides flattens to [n, h * w * c] without a copy.
                let flat = if x.dim() == 4 { x.permute([0, 2, 3, 1]).reshape([x.size()[0], -1]).to_kind(Kind::Float) } else { x };
                flat.linear(weight, Some(bias)).relu_()
            }
            Op::Conv { weight, bias } => {
                // Only conv1 runs as such in an int8 network, before anything is quantized.
                debug_assert!(!quantized, "an f32 convolution after an int8 one");
                match self.fused_relu.then(|| conv2d_relu(&x, weight, bias, l.stride, l.padding)) {
                    Some(Ok(y)) => y,
                    _ => x.conv2d(weight, Some(bias), [l.stride, l.stride], [l.padding, l.padding], [1, 1], 1).relu_(),
                }
            }
            Op::Int8 { packed, scale, input_scale } => {
                let q = match input_scale {
                    Some(s) if !quantized => x.quantize_per_tensor(*s, 0, Kind::QUInt8),
                    _ => x,
                };
                packed.conv_relu(&q, *scale).unwrap_or_else(|e| panic!("int8 convolution (packed and checked when built): {e}"))
            }
        }
    }

    /// Every convolution's output for patches [N, 3, S, S] in [0, 1] (already in `kind`): what
    /// int8 calibration measures, on the f32 network.
    pub(crate) fn activations(&self, patches: &Tensor) -> Vec<Tensor> {
        let mut x = patches.shallow_clone();
        let mut out = Vec::with_capacity(self.layers.len());
        for l in &self.layers {
            x = self.layer(l, x);
            out.push(x.shallow_clone());
        }
        out
    }

    /// Logits [N, 2] (f32) for patches [N, 3, S, S] in [0, 1] (already in `kind`) and sizes [N, 2].
    pub(crate) fn forward(&self, patches: &Tensor, sizes: Option<&Tensor>) -> Tensor {
        let mut x = self.run_layers(patches.shallow_clone(), 0..self.layers.len());
        // Global average pooling; a network that ends in single-pixel layers is pooled already.
        x = if x.dim() == 4 { x.mean_dim(&[2i64, 3][..], false, x.kind()).to_kind(Kind::Float) } else { x };
        with_sizes(x, sizes).linear(&self.head_up.0, Some(&self.head_up.1)).relu_().linear(&self.head_down.0, Some(&self.head_down.1))
    }

    /// The refinement head's corrections [N, 5] (f32) for the same inputs as [`FusedNet::forward`],
    /// read off the tapped map ([`crate::arch::refine_tap`]); `None` without the head.
    pub(crate) fn corrections(&self, patches: &Tensor, sizes: Option<&Tensor>) -> Option<Tensor> {
        let (up, down) = self.refine.as_ref()?;
        let x = self.run_layers(patches.shallow_clone(), 0..self.refine_tap).to_kind(Kind::Float).flatten(1, -1);
        Some(with_sizes(x, sizes).linear(&up.0, Some(&up.1)).relu_().linear(&down.0, Some(&down.1)))
    }

    /// `layers` on `x`, dequantized after the last int8 one.
    fn run_layers(&self, mut x: Tensor, layers: std::ops::Range<usize>) -> Tensor {
        for l in &self.layers[layers] {
            x = self.layer(l, x);
        }
        if x.kind() == Kind::QUInt8 { x.dequantize() } else { x }
    }
}

/// `x` with the size features (f32) beside it, when there are any.
fn with_sizes(x: Tensor, sizes: Option<&Tensor>) -> Tensor {
    match sizes {
        Some(s) => Tensor::cat(&[x, s.to_kind(Kind::Float)], 1),
        None => x,
    }
}

#[cfg(test)]
mod tests {
    use crate::arch::{Architecture, ModelSpec};
    use crate::net::{GraspNet, Precision, patches_tensor};
    use grasp_core::patch::{PATCH, PATCH_LEN};
    use tch::{Kind, Tensor};

    /// A network whose weights and BatchNorm statistics are all far from their initial values.
    fn scrambled(arch: Architecture, size_features: bool) -> GraspNet {
        tch::manual_seed(3);
        let mut net = GraspNet::new(ModelSpec { arch, size_features, width: 0.5, ..ModelSpec::default() }, tch::Device::Cpu);
        tch::no_grad(|| {
            for (name, mut v) in net.vs.variables() {
                let r = Tensor::rand_like(&v);
                // Convolutions and the head keep their (Kaiming) initialisation, so the signal
                // survives eight layers; every BatchNorm gets statistics of its own.
                if name.ends_with("running_var") {
                    v.copy_(&(r * 2.0 + 0.2));
                } else if name.ends_with("bn.weight") {
                    v.copy_(&(r + 0.5));
                } else if name.ends_with("bn.bias") || name.ends_with("running_mean") {
                    v.copy_(&((r - 0.5) * 0.2));
                }
            }
        });
        net.weights_changed();
        net
    }

    #[test]
    fn folded_network_equals_the_training_network_in_eval_mode() {
        let mut rng = grasp_core::rng::Rng::new(8);
        let n = 7;
        // Patch i is noise around brightness i / n, so the patches score apart.
        let patches: Vec<f32> = (0..n * PATCH_LEN).map(|j| ((j / PATCH_LEN) as f64 / n as f64 * 0.8 + 0.2 * rng.f64()) as f32).collect();
        let sizes: Vec<f32> = (0..n * 2).map(|_| rng.f64() as f32).collect();
        for arch in [Architecture::FinalS2, Architecture::FinalBlock] {
            for size_features in [true, false] {
                let net = scrambled(arch, size_features);
                assert!(net.fused.is_some(), "{arch} has a fused form");
                let fused = net.score_patches(&patches, &sizes);
                let want: Vec<f32> = tch::no_grad(|| {
                    let x = patches_tensor(&patches, n, PATCH as i64);
                    let s = Tensor::from_slice(&sizes).view([n as i64, 2]);
                    let p = net.net.forward(&x, size_features.then_some(&s), false).softmax(-1, Kind::Float).select(1, 1);
                    Vec::<f32>::try_from(&p).unwrap()
                });
                for (a, b) in fused.iter().zip(&want) {
                    assert!((a - b).abs() <= 1e-4 * b.abs().max(1e-3), "{arch} size features {size_features}: fused {a} vs {b}");
                }
                let (lo, hi) = want.iter().fold((f32::MAX, 0f32), |(l, h), &p| (l.min(p), h.max(p)));
                assert!(hi - lo > 1e-3, "the patches score differently (by 20x the tolerance or more): {want:?}");
            }
        }
    }

    #[test]
    fn a_one_pixel_convolution_equals_its_matrix_product() {
        use super::{as_matrix, channels_last};
        use crate::arch::conv_out;
        tch::manual_seed(5);
        for (side, stride, padding) in [(2, 2, 1), (1, 2, 1), (1, 1, 1)] {
            assert_eq!(conv_out(side, stride, padding), 1);
            let x = channels_last(&Tensor::randn([7, 6, side, side], (Kind::Double, tch::Device::Cpu)));
            let w = Tensor::randn([5, 6, 3, 3], (Kind::Double, tch::Device::Cpu));
            let conv = x.conv2d::<Tensor>(&w, None, [stride, stride], [padding, padding], [1, 1], 1).view([7, 5]);
            let flat = x.permute([0, 2, 3, 1]).reshape([7, -1]);
            let product = flat.matmul(&as_matrix(&w, side, padding).tr());
            let diff = (conv - product).abs().max().double_value(&[]);
            assert!(diff < 1e-12, "side {side}: {diff}");
        }
    }

    #[test]
    fn bf16_folded_scores_stay_close_to_f32() {
        let mut rng = grasp_core::rng::Rng::new(9);
        let n = 16;
        let patches: Vec<f32> = (0..n * PATCH_LEN).map(|_| rng.f64() as f32).collect();
        let sizes = vec![0.5f32; n * 2];
        let mut net = scrambled(Architecture::FinalS2, true);
        let f32s = net.score_patches(&patches, &sizes);
        net.set_precision(Precision::Bf16).unwrap();
        assert!(net.fused.as_ref().unwrap().layers.iter().any(|l| matches!(l.op, super::Op::Product { .. })), "bf16 runs conv6-8 as products");
        let bf16s = net.score_patches(&patches, &sizes);
        for (a, b) in f32s.iter().zip(&bf16s) {
            assert!((a - b).abs() < 0.05, "bf16 {b} vs f32 {a}");
        }
    }

    #[test]
    fn int8_folded_scores_stay_close_to_f32() {
        let mut rng = grasp_core::rng::Rng::new(10);
        let n = 64;
        let patches: Vec<f32> = (0..n * PATCH_LEN).map(|_| rng.f64() as f32).collect();
        let sizes = vec![0.5f32; n * 2];
        let mut net = scrambled(Architecture::FinalS2, true);
        let f32s = net.score_patches(&patches, &sizes);
        assert!(net.set_precision(Precision::Int8).is_err(), "no calibration yet");
        let calibration = crate::calibrate::calibrate(&net, &patches, 1).unwrap();
        assert_eq!(calibration.output_scales.len(), 8);
        net.set_int8_calibration(calibration).unwrap();
        net.set_precision(Precision::Int8).unwrap();
        let ops: Vec<&str> = net
            .fused
            .as_ref()
            .unwrap()
            .layers
            .iter()
            .map(|l| match l.op {
                super::Op::Conv { .. } => "f32",
                super::Op::Int8 { .. } => "int8",
                super::Op::Product { .. } => "product",
            })
            .collect();
        assert_eq!(ops, ["f32", "int8", "int8", "int8", "int8", "product", "product", "product"]);
        let int8s = net.score_patches(&patches, &sizes);
        for (a, b) in f32s.iter().zip(&int8s) {
            assert!((a - b).abs() < 0.05, "int8 {b} vs f32 {a}");
        }
        assert_ne!(f32s, int8s, "int8 really ran");
    }
}
