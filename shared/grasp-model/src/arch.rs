//! Network architectures.
//!
//! "Final GraspingNet" as the paper describes it cannot run on a 24x24 input (seven stride-2
//! valid convolutions shrink 24 -> 22 -> 10 -> 4 -> 1 -> nothing), so two readings are built:
//! - `final-s2`: stride 2 with padding 1 on conv2-8 (22 -> 11 -> 6 -> 3 -> 2 -> 1 -> 1 -> 1);
//! - `final-block`: stride 2 only on the first conv of each block (conv2, conv5), padding 1
//!   everywhere after conv1 (22 -> 11 -> 11 -> 11 -> 6 -> 6 -> 6 -> 6), 2-3x the compute.
//!
//! Both end in global average pooling, dropout, a 1x1 "ascending" conv (written as a linear
//! layer: on a 1x1 map they are the same), ReLU, dropout and a 1x1 "reducing" conv to 2
//! classes. `alexnet` is the paper's "Simplified AlexNet" baseline (3 conv + 3 max-pool +
//! 2 FC). With `size_features`, the rectangle's opening and jaw (frame pixels, scaled) join
//! the pooled features: resizing every patch to 24x24 throws the scale away, and the
//! prototype's failures were mostly rectangles of the right angle but the wrong size.
//! DESIGN.md records which one ships and why.

use grasp_core::refine::CORRECTION_LEN;
use tch::Tensor;
use tch::nn;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Architecture {
    FinalS2,
    FinalBlock,
    Alexnet,
}

impl std::str::FromStr for Architecture {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "final-s2" => Ok(Self::FinalS2),
            "final-block" => Ok(Self::FinalBlock),
            "alexnet" => Ok(Self::Alexnet),
            _ => Err(format!("unknown architecture {s:?}: expected final-s2, final-block or alexnet")),
        }
    }
}

impl std::fmt::Display for Architecture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::FinalS2 => "final-s2",
            Self::FinalBlock => "final-block",
            Self::Alexnet => "alexnet",
        })
    }
}

/// Everything needed to rebuild the network before loading weights.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelSpec {
    pub arch: Architecture,
    /// Width of the 1x1 ascending layer.
    pub hidden: i64,
    pub dropout: f64,
    /// Feed (w / 72, h / 32) of the rectangle (frame pixels) beside the pooled features.
    pub size_features: bool,
    /// Patch side (24 in the paper).
    pub input_size: i64,
    /// Channel multiplier (1.0 = the paper's 32/64/128 filters; 0.5 = 16/32/64, ~4x cheaper).
    #[serde(default = "one")]
    pub width: f64,
    /// What the patch's channels hold: colour, or red, green and depth (`rgd`, the default; it
    /// needs depth maps), and with `rgd-context` the same three of a view twice the size
    /// beside them (conv1 then reads six). Checkpoints from before RG-D read as `rgb`.
    #[serde(default)]
    pub input: grasp_core::InputChannels,
    /// A refinement head beside the classifier: two layers of its own on a convolution's map
    /// ([`refine_tap`]) regress the correction ([`grasp_core::refine`]) that would move the patch's rectangle
    /// onto the nearest labelled grasp. Trained after the classifier, on its frozen features
    /// ([`crate::refine_train`]); scoring never runs it. Checkpoints from before it read as
    /// `false`.
    #[serde(default)]
    pub refine: bool,
}

fn one() -> f64 {
    1.0
}

impl Default for ModelSpec {
    fn default() -> Self {
        Self {
            arch: Architecture::FinalS2,
            hidden: 256,
            dropout: 0.5,
            size_features: true,
            input_size: 24,
            width: 1.0,
            input: grasp_core::InputChannels::Rgd,
            refine: false,
        }
    }
}

/// Scale of the size features: the upper ends of the default search limits.
pub const SIZE_SCALE: [f32; 2] = [72.0, 32.0];

pub struct Net {
    /// The convolutions up to the refinement head's tap ([`refine_tap`]; all of `alexnet`),
    /// one entry per layer, so that a jointly trained head's gradient can stop below any of them.
    features: Vec<nn::SequentialT>,
    /// The rest, and the pooling.
    tail: nn::SequentialT,
    head_up: nn::Linear,
    head_down: nn::Linear,
    /// The refinement head's two layers (`refine_up`, `refine_down`), with `spec.refine`.
    refine: Option<(nn::Linear, nn::Linear)>,
    spec: ModelSpec,
    pooled: i64,
}

/// One conv3x3+BN+ReLU layer of the final architectures: name prefix, channels, stride, padding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvLayer {
    pub index: usize,
    pub input: i64,
    pub output: i64,
    pub stride: i64,
    pub padding: i64,
}

impl ConvLayer {
    /// Variable-name prefix: `conv{index}` (its weights are `conv{index}_conv.weight`, its
    /// BatchNorm `conv{index}_bn.*`).
    pub fn name(&self) -> String {
        format!("conv{}", self.index)
    }

    /// The side of its output map for an input map of side `side`.
    pub fn output_side(&self, side: i64) -> i64 {
        conv_out(side, self.stride, self.padding)
    }
}

/// Output side of a 3x3 convolution.
pub(crate) fn conv_out(side: i64, stride: i64, padding: i64) -> i64 {
    (side + 2 * padding - 3) / stride + 1
}

/// The conv layers of `final-s2` / `final-block` (none for `alexnet`): one plan for the
/// training network and the fused inference network.
pub fn conv_plan(spec: &ModelSpec) -> Vec<ConvLayer> {
    let c = |n: i64| ((n as f64 * spec.width).round() as i64).max(4);
    let rest: [(i64, i64); 7] = match spec.arch {
        Architecture::Alexnet => return Vec::new(),
        Architecture::FinalBlock => [(c(64), 2), (c(64), 1), (c(64), 1), (c(128), 2), (c(128), 1), (c(128), 1), (c(128), 1)],
        Architecture::FinalS2 => [(c(64), 2), (c(64), 2), (c(64), 2), (c(128), 2), (c(128), 2), (c(128), 2), (c(128), 2)],
    };
    let mut plan = vec![ConvLayer { index: 1, input: spec.input.channels() as i64, output: c(32), stride: 1, padding: 0 }];
    for (k, (o, st)) in rest.into_iter().enumerate() {
        let input = plan[k].output;
        plan.push(ConvLayer { index: k + 2, input, output: o, stride: st, padding: 1 });
    }
    plan
}

/// Multiply-adds x 2 of one patch's forward pass (convolutions at their full 3x3 taps and the
/// head; BatchNorm is folded away): what the bench's roofline divides by. `final-s2` at the
/// defaults: about 10.6 MFLOP. `alexnet` counts its convolutions and head the same way.
pub fn flop_per_patch(spec: &ModelSpec) -> f64 {
    let c = |n: i64| ((n as f64 * spec.width).round() as i64).max(4) as f64;
    let mut side = spec.input_size;
    let mut flop = 0.0;
    let pooled = match spec.arch {
        Architecture::Alexnet => {
            // 5x5 then two 3x3 convolutions at full size, each followed by a 2x2 pool.
            let s = side as f64;
            flop += 2.0 * s * s * c(32) * 3.0 * 25.0;
            flop += 2.0 * (s / 2.0).powi(2) * c(64) * c(32) * 9.0;
            flop += 2.0 * (s / 4.0).powi(2) * c(128) * c(64) * 9.0;
            c(128) * (spec.input_size / 8).pow(2) as f64
        }
        _ => {
            let plan = conv_plan(spec);
            for l in &plan {
                side = l.output_side(side);
                flop += 2.0 * (side * side * l.output * l.input * 9) as f64;
            }
            plan.last().map_or(0.0, |l| l.output as f64)
        }
    };
    let extra = if spec.size_features { 2.0 } else { 0.0 };
    flop + 2.0 * ((pooled + extra) * spec.hidden as f64 + spec.hidden as f64 * 2.0)
}

/// Where the refinement head reads, for `final-*`: the output of the last convolution whose map
/// is larger than one pixel, as (the convolutions up to it, its flattened size). Its layout
/// still says where in the patch things lie, which the pooled features no longer do: a head on
/// those, trained on the frozen network, moved grasps no closer to the labels
/// (models/MODEL_CARD.md). `None` for `alexnet`, which has no refinement head.
pub fn refine_tap(spec: &ModelSpec) -> Option<(usize, i64)> {
    let mut side = spec.input_size;
    let mut tap = None;
    for (k, l) in conv_plan(spec).iter().enumerate() {
        side = l.output_side(side);
        if side > 1 {
            tap = Some((k + 1, l.output * side * side));
        }
    }
    tap
}

/// The refinement head's input width: the tapped map and the size features.
fn refine_input_width(spec: &ModelSpec) -> i64 {
    let (_, map) = refine_tap(spec).expect("the refinement head needs final-s2 or final-block");
    map + if spec.size_features { 2 } else { 0 }
}

/// The refinement head's layers: `refine_up` on the tapped map (and the size features), ReLU,
/// then `refine_down` to the correction.
fn refine_layers(p: &nn::Path, input: i64, hidden: i64) -> (nn::Linear, nn::Linear) {
    (nn::linear(p / "refine_up", input, hidden, Default::default()), nn::linear(p / "refine_down", hidden, CORRECTION_LEN as i64, Default::default()))
}

fn conv_bn(p: &nn::Path, name: &str, i: i64, o: i64, stride: i64, padding: i64) -> nn::SequentialT {
    let c = nn::ConvConfig { stride, padding, bias: false, ..Default::default() };
    nn::seq_t()
        .add(nn::conv2d(p / format!("{name}_conv"), i, o, 3, c))
        .add(nn::batch_norm2d(p / format!("{name}_bn"), o, Default::default()))
        .add_fn(|x| x.relu())
}

impl Net {
    pub fn new(p: &nn::Path, spec: &ModelSpec) -> Net {
        let c = |n: i64| ((n as f64 * spec.width).round() as i64).max(4);
        let (features, tail, pooled) = match spec.arch {
            Architecture::FinalS2 | Architecture::FinalBlock => {
                let plan = conv_plan(spec);
                let tap = refine_tap(spec).map_or(plan.len(), |t| t.0);
                let (mut s, mut t) = (Vec::new(), nn::seq_t());
                for (k, l) in plan.iter().enumerate() {
                    let layer = conv_bn(p, &l.name(), l.input, l.output, l.stride, l.padding);
                    if k < tap {
                        s.push(layer);
                    } else {
                        t = t.add(layer);
                    }
                }
                let pooled = plan.last().expect("eight layers").output;
                (s, t.add_fn(|x| x.mean_dim(&[2i64, 3][..], false, x.kind())), pooled)
            }
            Architecture::Alexnet => {
                let pad = |pad: i64| nn::ConvConfig { padding: pad, ..Default::default() };
                let s = nn::seq_t()
                    .add(nn::conv2d(p / "conv1", spec.input.channels() as i64, c(32), 5, pad(2)))
                    .add_fn(|x| x.relu().max_pool2d_default(2))
                    .add(nn::conv2d(p / "conv2", c(32), c(64), 3, pad(1)))
                    .add_fn(|x| x.relu().max_pool2d_default(2))
                    .add(nn::conv2d(p / "conv3", c(64), c(128), 3, pad(1)))
                    .add_fn(|x| x.relu().max_pool2d_default(2).flatten(1, -1));
                let side = spec.input_size / 8;
                (vec![s], nn::seq_t(), c(128) * side * side)
            }
        };
        let extra = if spec.size_features { 2 } else { 0 };
        Net {
            head_up: nn::linear(p / "head_up", pooled + extra, spec.hidden, Default::default()),
            head_down: nn::linear(p / "head_down", spec.hidden, 2, Default::default()),
            refine: spec.refine.then(|| refine_layers(p, refine_input_width(spec), spec.hidden)),
            features,
            tail,
            spec: spec.clone(),
            pooled,
        }
    }

    /// Logits [N, 2] for patches [N, 3, S, S] in [0, 1] and sizes [N, 2] (already scaled).
    pub fn forward(&self, patches: &Tensor, sizes: Option<&Tensor>, train: bool) -> Tensor {
        self.classify(&self.pooled_features(patches, sizes, train), train)
    }

    /// Adds an untrained refinement head (see [`ModelSpec::refine`]) under `p`, the path the
    /// network was built on; panics for `alexnet`.
    pub fn add_refinement_head(&mut self, p: &nn::Path) {
        self.refine = Some(refine_layers(p, refine_input_width(&self.spec), self.spec.hidden));
        self.spec.refine = true;
    }

    /// What the refinement head reads ([`refine_tap`]), flattened, with the size features.
    pub fn refine_input(&self, patches: &Tensor, sizes: Option<&Tensor>, train: bool) -> Tensor {
        self.refine_input_training(patches, sizes, train, None)
    }

    /// [`Net::refine_input`] whose gradient reaches only the last `trained_layers` convolutions
    /// up to the tap (`None`: all of them): the rest run on a detached input.
    pub fn refine_input_training(&self, patches: &Tensor, sizes: Option<&Tensor>, train: bool, trained_layers: Option<usize>) -> Tensor {
        let first_trained = trained_layers.map_or(0, |n| self.features.len().saturating_sub(n));
        let x = self.run_features(patches * 2.0 - 1.0, train, first_trained).flatten(1, -1);
        self.with_sizes(x, sizes, patches.kind())
    }

    /// The convolutions up to the tap; the input of layer `first_trained` is detached (0: none is).
    fn run_features(&self, mut x: Tensor, train: bool, first_trained: usize) -> Tensor {
        for (k, layer) in self.features.iter().enumerate() {
            if k == first_trained && k > 0 {
                x = x.detach();
            }
            x = x.apply_t(layer, train);
        }
        x
    }

    /// The refinement head's corrections [N, 5] from [`Net::refine_input`]; panics for a network
    /// without the head.
    pub fn refine_from(&self, input: &Tensor) -> Tensor {
        let (up, down) = self.refine.as_ref().expect("this network has no refinement head");
        input.apply(up).relu().apply(down)
    }

    /// The pooled convolution features, with the size features beside them.
    fn pooled_features(&self, patches: &Tensor, sizes: Option<&Tensor>, train: bool) -> Tensor {
        let x = self.run_features(patches * 2.0 - 1.0, train, 0).apply_t(&self.tail, train);
        debug_assert_eq!(x.size()[1], self.pooled);
        self.with_sizes(x, sizes, patches.kind())
    }

    fn with_sizes(&self, x: Tensor, sizes: Option<&Tensor>, kind: tch::Kind) -> Tensor {
        match (self.spec.size_features, sizes) {
            (true, Some(s)) => Tensor::cat(&[x, s.to_kind(kind)], 1),
            (true, None) => panic!("this model needs the rectangle sizes"),
            (false, _) => x,
        }
    }

    fn classify(&self, x: &Tensor, train: bool) -> Tensor {
        x.dropout(self.spec.dropout, train).apply(&self.head_up).relu().dropout(self.spec.dropout, train).apply(&self.head_down)
    }
}

impl std::fmt::Debug for Net {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Net({:?})", self.spec)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind, Tensor};

    #[test]
    fn a_joint_heads_gradient_reaches_only_the_layers_it_may_train() {
        let spec = ModelSpec { width: 0.25, hidden: 16, refine: true, ..ModelSpec::default() };
        assert_eq!(refine_tap(&spec).map(|t| t.0), Some(5), "final-s2's head reads conv5");
        // (trained layers, conv1-4 get a gradient, conv5 gets one)
        for (layers, lower, tapped) in [(None, true, true), (Some(1), false, true), (Some(2), false, true)] {
            let vs = nn::VarStore::new(Device::Cpu);
            let net = Net::new(&vs.root(), &spec);
            let x = Tensor::rand([4, 3, 24, 24], (Kind::Float, Device::Cpu));
            let s = Tensor::rand([4, 2], (Kind::Float, Device::Cpu));
            net.refine_from(&net.refine_input_training(&x, Some(&s), true, layers)).sum(Kind::Float).backward();
            let vars = vs.variables();
            let moved = |n: &str| {
                let g = vars[n].grad();
                g.defined() && g.abs().sum(Kind::Float).double_value(&[]) > 0.0
            };
            assert_eq!(moved("conv1_conv.weight"), lower, "conv1 with {layers:?}");
            assert_eq!(moved("conv3_conv.weight"), lower, "conv3 with {layers:?}");
            assert_eq!(moved("conv4_conv.weight"), lower || layers == Some(2), "conv4 with {layers:?}");
            assert_eq!(moved("conv5_conv.weight"), tapped, "conv5 with {layers:?}");
        }
    }

    #[test]
    fn a_head_pass_on_the_running_statistics_trains_the_convolutions_and_leaves_the_statistics_alone() {
        let spec = ModelSpec { width: 0.25, hidden: 16, refine: true, ..ModelSpec::default() };
        let vs = nn::VarStore::new(Device::Cpu);
        let net = Net::new(&vs.root(), &spec);
        let x = Tensor::rand([4, 3, 24, 24], (Kind::Float, Device::Cpu));
        let s = Tensor::rand([4, 2], (Kind::Float, Device::Cpu));
        let stats = || vs.variables()["conv3_bn.running_mean"].copy();
        let before = stats();
        net.refine_from(&net.refine_input_training(&x, Some(&s), false, None)).sum(Kind::Float).backward();
        assert!(stats().equal(&before), "the running statistics moved");
        assert!(vs.variables()["conv1_conv.weight"].grad().abs().sum(Kind::Float).double_value(&[]) > 0.0, "conv1 got no gradient");
        let _ = net.refine_input_training(&x, Some(&s), true, None);
        assert!(!stats().equal(&before), "a training-mode pass updates them");
    }
}
