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

use crate::arch::{ModelSpec, conv_plan};
use crate::conv_relu::conv2d_relu;
use std::collections::HashMap;
use tch::{Kind, Tensor, nn};

/// BatchNorm's epsilon as tch's `batch_norm2d` default config uses it.
const BN_EPS: f64 = 1e-5;

struct Layer {
    weight: Tensor,
    bias: Tensor,
    stride: i64,
    padding: i64,
    /// The layer as an f32 matrix product: its input flattened in channels-last order and
    /// the weights [out, h * w * in] of the taps that fall on it.
    single_pixel: bool,
}

/// Output side of a 3x3 convolution.
fn conv_out(side: i64, stride: i64, padding: i64) -> i64 {
    (side + 2 * padding - 3) / stride + 1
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
    /// (`alexnet` runs through the training network).
    pub(crate) fn build(vs: &nn::VarStore, spec: &ModelSpec, kind: Kind) -> Option<FusedNet> {
        let plan = conv_plan(spec);
        if plan.is_empty() {
            return None;
        }
        let vars: HashMap<String, Tensor> = vs.variables();
        let get = |n: String| vars.get(&n).unwrap_or_else(|| panic!("the network has no variable {n}")).to_kind(Kind::Double);
        tch::no_grad(|| {
            let mut side = spec.input_size;
            let layers = plan
                .iter()
                .map(|l| {
                    let input_side = side;
                    side = conv_out(side, l.stride, l.padding);
                    // Only where every tap that sees input lies inside the 3x3 kernel, and only
                    // in bf16: in f32 the products gained 2-8% (scripts/forward_layers.py), too little
                    // to give up f32's values, which stay bit for bit those of the build
                    // before (an AVX2 machine's detections, training's hard-negative mining).
                    let single_pixel = kind == Kind::BFloat16 && side == 1 && input_side + l.padding <= 3;
                    let name = l.name();
                    let w = get(format!("{name}_conv.weight"));
                    let (g, beta) = (get(format!("{name}_bn.weight")), get(format!("{name}_bn.bias")));
                    let (mean, var) = (get(format!("{name}_bn.running_mean")), get(format!("{name}_bn.running_var")));
                    let k = &g / (var + BN_EPS).sqrt();
                    let mut weight = &w * k.view([-1, 1, 1, 1]);
                    let mut bias = beta - mean * &k;
                    if l.index == 1 {
                        // conv(2x - 1) = conv_{2w}(x) - sum(w) per output channel.
                        bias -= weight.sum_dim_intlist(&[1i64, 2, 3][..], false, Kind::Double);
                        weight *= 2.0;
                    }
                    let weight = match single_pixel {
                        true => as_matrix(&weight, input_side, l.padding).to_kind(Kind::Float),
                        false => channels_last(&weight.to_kind(kind)),
                    };
                    let bias = bias.to_kind(if single_pixel { Kind::Float } else { kind });
                    Layer { weight, bias, stride: l.stride, padding: l.padding, single_pixel }
                })
                .collect();
            let lin = |n: &str| (get(format!("{n}.weight")).to_kind(Kind::Float), get(format!("{n}.bias")).to_kind(Kind::Float));
            let mut net = FusedNet { layers, head_up: lin("head_up"), head_down: lin("head_down"), kind, fused_relu: false };
            net.fused_relu = net.fused_relu_works();
            Some(net)
        })
    }

    pub(crate) fn kind(&self) -> Kind {
        self.kind
    }

    /// The fused convolution gives conv1's exact output on a batch of random patches.
    fn fused_relu_works(&self) -> bool {
        let l = &self.layers[0];
        let x = channels_last(&Tensor::rand([16, l.weight.size()[1], 24, 24], (Kind::Float, l.weight.device())).to_kind(self.kind));
        let eager = x.conv2d(&l.weight, Some(&l.bias), [l.stride, l.stride], [l.padding, l.padding], [1, 1], 1).relu_();
        match conv2d_relu(&x, &l.weight, &l.bias, l.stride, l.padding) {
            Ok(fused) => fused.equal(&eager),
            Err(_) => false,
        }
    }

    /// Logits [N, 2] (f32) for patches [N, 3, S, S] in [0, 1] (already in `kind`) and sizes [N, 2].
    pub(crate) fn forward(&self, patches: &Tensor, sizes: Option<&Tensor>) -> Tensor {
        let mut x = patches.shallow_clone();
        for l in &self.layers {
            x = if l.single_pixel {
                // [n, c, h, w] with channels-last strides flattens to [n, h * w * c] without a copy.
                let flat = if x.dim() == 4 { x.permute([0, 2, 3, 1]).reshape([x.size()[0], -1]).to_kind(Kind::Float) } else { x };
                flat.linear(&l.weight, Some(&l.bias)).relu_()
            } else {
                match self.fused_relu.then(|| conv2d_relu(&x, &l.weight, &l.bias, l.stride, l.padding)) {
                    Some(Ok(y)) => y,
                    _ => x.conv2d(&l.weight, Some(&l.bias), [l.stride, l.stride], [l.padding, l.padding], [1, 1], 1).relu_(),
                }
            };
        }
        // Global average pooling; a network that ends in single-pixel layers is pooled already.
        let mut x = if x.dim() == 4 { x.mean_dim(&[2i64, 3][..], false, self.kind).to_kind(Kind::Float) } else { x };
        if let Some(s) = sizes {
            x = Tensor::cat(&[x, s.to_kind(Kind::Float)], 1);
        }
        x.linear(&self.head_up.0, Some(&self.head_up.1)).relu_().linear(&self.head_down.0, Some(&self.head_down.1))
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
        use super::{as_matrix, channels_last, conv_out};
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
        net.set_precision(Precision::Bf16);
        assert!(net.fused.as_ref().unwrap().layers.iter().any(|l| l.single_pixel), "bf16 runs conv6-8 as products");
        let bf16s = net.score_patches(&patches, &sizes);
        for (a, b) in f32s.iter().zip(&bf16s) {
            assert!((a - b).abs() < 0.05, "bf16 {b} vs f32 {a}");
        }
    }
}
