//! A GraspingNet with its metadata: builds, scores batches of patches, saves and loads.

use crate::arch::{ModelSpec, Net, SIZE_SCALE};
use crate::fused::{FusedNet, Numeric};
use grasp_core::Grasp;
use grasp_core::patch::{PATCH, patch_len};
use grasp_core::refine::{CORRECTION_LEN, Correction};
use tch::{Device, Kind, Tensor, nn};

/// `n` HWC patches as an [n, c, s, s] tensor with channels-last strides (a permuted view, no
/// copy): libtorch's CPU convolutions run about 1.5x faster on that layout. The channels c
/// (3, or 6 with the context view) follow from the buffer's length.
pub fn patches_tensor(patches: &[f32], n: usize, s: i64) -> Tensor {
    let c = if n == 0 { 3 } else { patches.len() / (n * (s * s) as usize) };
    Tensor::from_slice(patches).view([n as i64, s, s, c as i64]).permute([0, 3, 1, 2])
}

/// Numeric precision of inference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    F32,
    /// Weights and activations in bfloat16 (CPU AMX/AVX-512 BF16, or CUDA).
    Bf16,
    /// conv2 onwards with int8 weights and activations (libtorch's fbgemm kernels), at the
    /// scales the model was calibrated with (`crate::calibrate`); conv1 and the
    /// one-pixel layers and head in f32. For x86 CPUs without bf16 units.
    Int8,
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::F32 => "f32",
            Self::Bf16 => "bf16",
            Self::Int8 => "int8",
        })
    }
}

/// What the user asks for: a precision, or `auto`: bf16 where the CPU has bf16 units; else
/// int8 on x86 for a calibrated model (emulated bf16 is ~10x slower than f32 on an AVX2-only
/// CPU, int8 faster: DESIGN.md, "Speed"); else f32.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PrecisionChoice {
    #[default]
    Auto,
    Fixed(Precision),
}

impl PrecisionChoice {
    /// The precision to run on `device`, for a model that is int8-calibrated or not. CUDA
    /// stays f32 under `auto`: not every card has bf16 units, and there the forward pass is
    /// not the bottleneck.
    pub fn resolve(self, device: Device, calibrated: bool) -> Precision {
        let cpu = device == Device::Cpu;
        match self {
            Self::Fixed(p) => p,
            Self::Auto if cpu && crate::cpu::native_bf16().is_some() => Precision::Bf16,
            // fbgemm exists only in x86 builds of libtorch; elsewhere selecting it fails.
            Self::Auto if cpu && calibrated && crate::quantized::use_fbgemm().is_ok() => Precision::Int8,
            Self::Auto => Precision::F32,
        }
    }
}

impl std::str::FromStr for PrecisionChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "f32" | "fp32" => Ok(Self::Fixed(Precision::F32)),
            "bf16" => Ok(Self::Fixed(Precision::Bf16)),
            "int8" => Ok(Self::Fixed(Precision::Int8)),
            _ => Err(format!("unknown precision {s:?}: expected auto, f32, bf16 or int8")),
        }
    }
}

/// What the int8 network needs from calibration (`crate::calibrate`), kept in the checkpoint.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Int8Calibration {
    /// Output scale of each convolution (activation per quint8 step), conv1 first.
    pub output_scales: Vec<f64>,
    /// How many patches it was measured on, from how many images.
    pub patches: usize,
    pub images: usize,
    pub quantile: f64,
}

/// Everything a checkpoint records besides the weights.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelMeta {
    pub spec: ModelSpec,
    /// The training configuration, as given.
    pub training: serde_json::Value,
    pub dataset_fingerprint: String,
    /// Validation figures (patch accuracy etc.).
    pub validation: serde_json::Value,
    pub created_unix: u64,
    /// The int8 network's activation scales, measured on the training images; `None` for
    /// models from before int8 (`grasp calibrate` adds them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub int8: Option<Int8Calibration>,
}

impl ModelMeta {
    pub fn untrained(spec: ModelSpec) -> Self {
        Self {
            spec,
            training: serde_json::Value::Null,
            dataset_fingerprint: String::new(),
            validation: serde_json::Value::Null,
            created_unix: 0,
            int8: None,
        }
    }
}

pub struct GraspNet {
    pub(crate) vs: nn::VarStore,
    pub(crate) net: Net,
    pub meta: ModelMeta,
    precision: Precision,
    /// A bf16 copy of the training network, for architectures without a fused form.
    half: Option<(nn::VarStore, Net)>,
    /// The inference network (BatchNorm folded) at the current precision; rebuilt whenever
    /// the weights or the precision change.
    pub(crate) fused: Option<FusedNet>,
    /// Test-time flips: [`GraspNet::score_frames`] also scores each patch mirrored across its
    /// long axis and averages the two (training mirrors patches the same way). 2x the
    /// forward-pass cost.
    pub(crate) flip_tta: bool,
    /// Further networks (an ensemble, e.g. trained with other seeds) whose scores of every
    /// patch are averaged with this one's: each is a full forward pass more.
    ensemble: Vec<GraspNet>,
    /// Another network whose refinement head moves this one's grasps (see
    /// [`GraspNet::set_refiner`]); it scores nothing.
    refiner: Option<Box<GraspNet>>,
}

impl std::fmt::Debug for GraspNet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "GraspNet({:?}, {:?}, {:?})", self.meta.spec, self.vs.device(), self.precision)
    }
}

/// What one forward pass computes.
#[derive(Debug, Clone, Copy)]
enum Output {
    Logits,
    Corrections,
}

/// The fewest patches one forward pass takes. Below 16 rows libtorch's f32 CPU kernels take
/// another path with another summation order (measured: a batch of 1-15 patches scored alone
/// differs in the last bits from the same patches merged with others; 16 and more agree), so
/// tiny passes (a lone re-ranking batch) are padded and a patch's score never depends on what
/// shares its pass.
const MIN_PASS: usize = 16;

impl GraspNet {
    /// A freshly initialised network on `device`.
    pub fn new(spec: ModelSpec, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let net = Net::new(&vs.root(), &spec);
        Self::from_parts(vs, net, ModelMeta::untrained(spec))
    }

    pub(crate) fn from_parts(vs: nn::VarStore, net: Net, meta: ModelMeta) -> Self {
        let mut n =
            GraspNet { vs, net, meta, precision: Precision::F32, half: None, fused: None, flip_tta: false, ensemble: Vec::new(), refiner: None };
        n.set_precision(Precision::F32).expect("f32 always builds");
        n
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Switches inference precision (training always runs in f32). int8 needs a calibrated
    /// model with a fused form and libtorch's fbgemm; the error says which is missing, and the
    /// precision stays what it was.
    pub fn set_precision(&mut self, p: Precision) -> Result<(), String> {
        let numeric = match p {
            Precision::F32 => Numeric::F32,
            Precision::Bf16 => Numeric::Bf16,
            Precision::Int8 => match &self.meta.int8 {
                Some(c) => Numeric::Int8(&c.output_scales),
                None => return Err("this model has no int8 calibration: add one with `grasp calibrate --model FILE`, or use --precision f32".into()),
            },
        };
        let fused = FusedNet::build(&self.vs, &self.meta.spec, numeric)?;
        if fused.is_none() && p == Precision::Int8 {
            return Err(format!("{} has no int8 form: use --precision f32", self.meta.spec.arch));
        }
        self.fused = fused;
        self.precision = p;
        if self.fused.is_none() && p == Precision::Bf16 && self.half.is_none() {
            let mut vs = nn::VarStore::new(self.vs.device());
            let net = Net::new(&vs.root(), &self.meta.spec);
            vs.copy(&self.vs).expect("same architecture");
            vs.bfloat16();
            self.half = Some((vs, net));
        }
        Ok(())
    }

    /// Resolves `choice` for this model on its device and switches to it.
    pub fn choose_precision(&mut self, choice: PrecisionChoice) -> Result<Precision, String> {
        let p = choice.resolve(self.device(), self.meta.int8.is_some());
        self.set_precision(p)?;
        for (i, m) in self.ensemble.iter_mut().enumerate() {
            // The first network decides; the others must run the same (int8 needs each
            // member's own calibration).
            m.set_precision(p).map_err(|e| format!("ensemble member {}: {e}", i + 2))?;
        }
        if let Some(r) = &mut self.refiner
            && r.set_precision(p).is_err()
        {
            r.set_precision(Precision::F32)?;
        }
        Ok(p)
    }

    /// Averages the scores of `other` with this network's from now on (an ensemble). It must
    /// read the same patches: the same input channels and size features.
    pub fn add_to_ensemble(&mut self, other: GraspNet) -> Result<(), String> {
        let (a, b) = (&self.meta.spec, &other.meta.spec);
        if (a.input, a.input_size, a.size_features) != (b.input, b.input_size, b.size_features) {
            return Err(format!(
                "an ensemble's networks must read the same patches: input {:?} / {:?}, size {} / {}, size features {} / {}",
                a.input, b.input, a.input_size, b.input_size, a.size_features, b.size_features
            ));
        }
        self.ensemble.push(other);
        Ok(())
    }

    /// Refines this network's grasps with `other`'s refinement head instead of its own (a head
    /// trained with its own classifier moves grasps better than one trained on a frozen
    /// network, but that classifier ranks worse: models/MODEL_CARD.md). It must read the same
    /// patches; its precision follows this network's where it can, else f32.
    pub fn set_refiner(&mut self, mut other: GraspNet) -> Result<(), String> {
        let (a, b) = (&self.meta.spec, &other.meta.spec);
        if !b.refine {
            return Err("the refiner has no refinement head".into());
        }
        if (a.input, a.input_size, a.size_features) != (b.input, b.input_size, b.size_features) {
            return Err(format!(
                "the refiner must read the same patches: input {:?} / {:?}, size {} / {}, size features {} / {}",
                a.input, b.input, a.input_size, b.input_size, a.size_features, b.size_features
            ));
        }
        if other.set_precision(self.precision).is_err() {
            other.set_precision(Precision::F32)?;
        }
        self.refiner = Some(Box::new(other));
        Ok(())
    }

    /// How many networks score each patch: 1, or more for an ensemble.
    pub fn ensemble_size(&self) -> usize {
        1 + self.ensemble.len()
    }

    /// Replaces the int8 calibration (the int8 network is rebuilt when it runs).
    pub fn set_int8_calibration(&mut self, c: Int8Calibration) -> Result<(), String> {
        self.meta.int8 = Some(c);
        self.set_precision(self.precision)
    }

    /// Adds an untrained refinement head (see [`crate::refine_train`]).
    pub(crate) fn add_refinement_head(&mut self) {
        self.net.add_refinement_head(&self.vs.root());
        self.meta.spec.refine = true;
        self.weights_changed();
    }

    /// Rebuilds the inference copies (after training changed the weights).
    pub(crate) fn weights_changed(&mut self) {
        self.half = None;
        // The calibration measured the old weights.
        self.meta.int8 = None;
        if self.precision == Precision::Int8 {
            self.precision = Precision::F32;
        }
        self.set_precision(self.precision).expect("f32 and bf16 always build");
    }

    /// The size features of grasps (frame pixels), scaled as the network expects.
    pub fn size_features(grasps: &[Grasp]) -> Vec<f32> {
        grasps.iter().flat_map(Self::size_feature).collect()
    }

    /// One grasp's size features.
    pub fn size_feature(g: &Grasp) -> [f32; 2] {
        [g.w as f32 / SIZE_SCALE[0], g.h as f32 / SIZE_SCALE[1]]
    }

    /// An independent copy (weights and precision) for another worker thread: libtorch
    /// modules are not shared between threads here, each worker owns its network.
    pub fn try_clone(&self) -> Result<Self, tch::TchError> {
        let mut vs = nn::VarStore::new(self.vs.device());
        let net = Net::new(&vs.root(), &self.meta.spec);
        vs.copy(&self.vs)?;
        let mut out = GraspNet::from_parts(vs, net, self.meta.clone());
        out.set_precision(self.precision).expect("the precision built for the original");
        out.flip_tta = self.flip_tta;
        out.ensemble = self.ensemble.iter().map(GraspNet::try_clone).collect::<Result<_, _>>()?;
        out.refiner = self.refiner.as_deref().map(GraspNet::try_clone).transpose()?.map(Box::new);
        Ok(out)
    }

    /// Turns test-time flips on or off (see `flip_tta`).
    pub fn set_flip_tta(&mut self, on: bool) {
        self.flip_tta = on;
    }

    pub fn flip_tta(&self) -> bool {
        self.flip_tta
    }

    /// Graspable probabilities of `n` patches (`n * PATCH_LEN` values, see grasp_core::patch)
    /// with their size features (`n * 2` values), in one forward pass (one per network of an
    /// ensemble, whose probabilities are averaged).
    pub fn score_patches(&self, patches: &[f32], sizes: &[f32]) -> Vec<f32> {
        let mut scores = self.score_patches_alone(patches, sizes);
        if !self.ensemble.is_empty() {
            for m in &self.ensemble {
                for (s, o) in scores.iter_mut().zip(m.score_patches_alone(patches, sizes)) {
                    *s += o;
                }
            }
            let k = self.ensemble_size() as f32;
            scores.iter_mut().for_each(|s| *s /= k);
        }
        scores
    }

    /// [`GraspNet::score_patches`] by this network alone.
    fn score_patches_alone(&self, patches: &[f32], sizes: &[f32]) -> Vec<f32> {
        let Some(logits) = self.pass_alone(patches, sizes, Output::Logits) else { return Vec::new() };
        let p = logits.softmax(-1, Kind::Float).select(1, 1);
        Vec::<f32>::try_from(&p).expect("1-D float tensor")
    }

    /// Whether the network regresses corrections beside its scores (see [`ModelSpec::refine`])
    /// or has a refiner; an ensemble refines when its first network does.
    ///
    /// [`ModelSpec::refine`]: crate::arch::ModelSpec::refine
    pub fn refines(&self) -> bool {
        self.meta.spec.refine || self.refiner.is_some()
    }

    /// f32 values per patch this network reads ([`patch_len`] of its input).
    pub fn patch_len(&self) -> usize {
        patch_len(self.meta.spec.input)
    }

    /// The corrections the refinement head reads from `n` patches (as [`GraspNet::score_patches`]
    /// takes them): the refiner's, or the mean over the ensemble's networks that have the head;
    /// `None` without one.
    pub fn correct_patches(&self, patches: &[f32], sizes: &[f32]) -> Option<Vec<Correction>> {
        if let Some(r) = &self.refiner {
            return r.correct_patches(patches, sizes);
        }
        if !self.refines() {
            return None;
        }
        let heads: Vec<&GraspNet> = std::iter::once(self).chain(self.ensemble.iter().filter(|m| m.refines())).collect();
        let mut sum = vec![[0f32; CORRECTION_LEN]; patches.len() / self.patch_len()];
        for m in &heads {
            let Some(out) = m.pass_alone(patches, sizes, Output::Corrections) else { return Some(Vec::new()) };
            let flat = Vec::<f32>::try_from(&out.contiguous().view([-1])).expect("float tensor");
            for (s, c) in sum.iter_mut().zip(flat.chunks_exact(CORRECTION_LEN)) {
                s.iter_mut().zip(c).for_each(|(a, b)| *a += b / heads.len() as f32);
            }
        }
        Some(sum)
    }

    /// One forward pass of this network alone over `n` patches: [n, 2] logits or [n, 5]
    /// corrections in f32 on the CPU; `None` for no patch.
    fn pass_alone(&self, patches: &[f32], sizes: &[f32], what: Output) -> Option<Tensor> {
        let len = self.patch_len();
        let n = patches.len() / len;
        assert_eq!(patches.len(), n * len, "patch buffer is not a whole number of patches");
        if n == 0 {
            return None;
        }
        if n < MIN_PASS {
            // Zero patches fill the pass up; their outputs are dropped.
            let mut p = patches.to_vec();
            p.resize(MIN_PASS * len, 0.0);
            let mut sz = sizes.to_vec();
            sz.resize(sizes.len() / n * MIN_PASS, 0.0);
            return self.pass_alone(&p, &sz, what).map(|t| t.narrow(0, 0, n as i64));
        }
        let dev = self.vs.device();
        let s = PATCH as i64;
        if let Some(f) = &self.fused {
            return tch::no_grad(|| {
                let x = patches_tensor(patches, n, s).to_device(dev).to_kind(f.kind());
                let sz = self.meta.spec.size_features.then(|| Tensor::from_slice(sizes).view([n as i64, 2]).to_device(dev));
                let out = match what {
                    Output::Logits => f.forward(&x, sz.as_ref()),
                    Output::Corrections => f.corrections(&x, sz.as_ref())?,
                };
                Some(out.to_kind(Kind::Float).to_device(Device::Cpu))
            });
        }
        let (net, kind) = match (&self.precision, &self.half) {
            (Precision::Bf16, Some((_, net))) => (net, Kind::BFloat16),
            _ => (&self.net, Kind::Float),
        };
        tch::no_grad(|| {
            let x = patches_tensor(patches, n, s).to_device(dev).to_kind(kind);
            let sz = self.meta.spec.size_features.then(|| Tensor::from_slice(sizes).view([n as i64, 2]).to_device(dev).to_kind(kind));
            let out = match what {
                Output::Logits => net.forward(&x, sz.as_ref(), false),
                Output::Corrections if self.meta.spec.refine => net.refine_from(&net.refine_input(&x, sz.as_ref(), false)),
                Output::Corrections => return None,
            };
            Some(out.to_kind(Kind::Float).to_device(Device::Cpu))
        })
    }

    /// Number of parameters (weights and BatchNorm statistics).
    pub fn parameter_count(&self) -> usize {
        self.vs.variables().values().map(|t| t.numel()).sum()
    }
}
