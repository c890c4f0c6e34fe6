//! Training the refinement head ([`crate::arch::ModelSpec::refine`]) once the classifier is
//! trained: the network's convolutions, BatchNorm and classifier stay frozen and only the
//! head's two layers learn, on patches of rectangles near the labels with the correction back
//! to the nearest label as the target.
//!
//! Frozen, the classifier is bit for bit the one trained without a head, so the head can only
//! move grasps, never change what the swarm finds. [`RefineConfig::joint`] trains the head
//! with the classifier instead.

use crate::data::{SamplingConfig, TrainImage, mirror_patch};
use crate::net::{GraspNet, patches_tensor};
use grasp_core::Grasp;
use grasp_core::metric::gated_iou;
use grasp_core::patch::{PATCH, cut_patch_as, patch_len};
use grasp_core::refine::{self, ANGLE_UNIT, CORRECTION_LEN, Correction};
use grasp_core::rng::Rng;
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

/// How the head is trained.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineConfig {
    pub epochs: usize,
    pub lr: f64,
    /// Rectangles drawn near each label per epoch (see [`near_copy`]).
    pub copies: usize,
    /// Train the head with the classifier instead (its loss, times `joint_weight`, beside the
    /// classifier's in every batch; `epochs` and `lr` unused): the regression then shapes the
    /// convolutions too, and the classifier is no longer the one trained without a head.
    pub joint: bool,
    pub joint_weight: f64,
    /// With `joint`, how many convolutions up to the head's tap its loss trains, counted down
    /// from the tap (1: the tapped one alone); absent: all of them.
    pub joint_layers: Option<usize>,
    /// With `joint`, the head's batches run BatchNorm on its running statistics, and leave
    /// those to the classifier's batches: otherwise the statistics the classifier is scored
    /// with are a blend of its own batches' and the near copies'.
    pub joint_frozen_statistics: bool,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self { epochs: 12, lr: 0.01, copies: 12, joint: false, joint_weight: 1.0, joint_layers: None, joint_frozen_statistics: false }
    }
}

/// One epoch of near copies for a head trained with the classifier, split into as many batches
/// as the classifier's epoch has.
pub(crate) struct JointBatches {
    set: RefineSet,
    order: Vec<usize>,
    per_batch: usize,
    trained_layers: Option<usize>,
    frozen_statistics: bool,
}

impl JointBatches {
    pub(crate) fn new(images: &[TrainImage], sampling: &SamplingConfig, cfg: &RefineConfig, batches: usize, rng: &mut Rng) -> Self {
        let set = refine_set(images, sampling, cfg.copies, sampling.flip, rng);
        let mut order: Vec<usize> = (0..set.len()).collect();
        rng.shuffle(&mut order);
        let per_batch = set.len().div_ceil(batches.max(1)).max(1);
        Self { set, order, per_batch, trained_layers: cfg.joint_layers, frozen_statistics: cfg.joint_frozen_statistics }
    }

    /// The head's loss on batch `b` (0 past the epoch's last near copy), the network in training
    /// mode (BatchNorm on the running statistics with `joint_frozen_statistics`).
    pub(crate) fn loss(&self, net: &GraspNet, b: usize, dev: Device) -> Tensor {
        let lo = (b * self.per_batch).min(self.order.len());
        let idx = &self.order[lo..(lo + self.per_batch).min(self.order.len())];
        if idx.len() < 2 {
            return Tensor::from(0f32).to_device(dev);
        }
        let (x, s, t) = batch(&self.set, idx, dev);
        refine_loss(&net.net.refine_from(&net.net.refine_input_training(&x, Some(&s), !self.frozen_statistics, self.trained_layers)), &t)
    }
}

/// What the head's training measured: its loss per epoch and, on the validation images' near
/// copies, the mean gated IoU with the labels before and after one refinement step.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RefineReport {
    pub losses: Vec<f64>,
    pub val_iou_before: Option<f64>,
    pub val_iou_after: Option<f64>,
}

/// Patches of rectangles near the labels, each with its correction to its nearest label.
#[derive(Debug, Default)]
struct RefineSet {
    patches: Vec<f32>,
    sizes: Vec<f32>,
    corrections: Vec<Correction>,
}

impl RefineSet {
    fn len(&self) -> usize {
        self.corrections.len()
    }

    /// f32 values per patch (3 or 6 channels of 24 x 24).
    fn patch_len(&self) -> usize {
        self.patches.len() / self.len().max(1)
    }
}

/// A label moved about as far as the swarm's near misses lie from the labels: up to 0.35 of
/// the opening along it and half the jaw across it, turned by up to 25 degrees, and each side
/// scaled by up to e^0.4 (1.5x) either way; kept within the search limits.
fn near_copy(g: &Grasp, c: &SamplingConfig, rng: &mut Rng) -> Grasp {
    let shift = [rng.range(-0.35, 0.35) as f32, rng.range(-0.5, 0.5) as f32];
    let turn = (rng.range(-25.0f64, 25.0).to_radians() / ANGLE_UNIT) as f32;
    let moved = refine::apply(g, &[shift[0], shift[1], turn, rng.range(-0.4, 0.4) as f32, rng.range(-0.4, 0.4) as f32]);
    let (h, w) = c.limits.correct(moved.h, moved.w);
    Grasp { h, w, ..moved }
}

/// The label a refinement of `g` should land on: the one it overlaps best under the metric's
/// angle gate, or `source` (the label it was drawn from) when it overlaps none.
fn nearest_label<'a>(img: &'a TrainImage, g: &Grasp, source: &'a Grasp) -> &'a Grasp {
    let p = g.rectangle();
    let best = img.positives.iter().zip(img.labels.rectangles()).map(|(l, r)| (gated_iou(&p, r), l)).max_by(|a, b| a.0.total_cmp(&b.0));
    match best {
        Some((iou, l)) if iou > 0.0 => l,
        _ => source,
    }
}

/// `copies` near copies of every label of `images`; with `flip`, each patch mirrored at
/// random (its correction with it), as the classifier's patches are.
fn refine_set(images: &[TrainImage], c: &SamplingConfig, copies: usize, flip: bool, rng: &mut Rng) -> RefineSet {
    let mut set = RefineSet::default();
    let (mut patch, mut tmp) = (Vec::new(), Vec::new());
    for img in images {
        patch.resize(patch_len(img.input), 0.0);
        tmp.resize(patch.len(), 0.0);
        for g in &img.positives {
            for _ in 0..copies {
                let n = near_copy(g, c, rng);
                cut_patch_as(img.input, &img.frame.image, &n, &mut patch);
                let mut corr = refine::correction(&n, nearest_label(img, &n, g));
                if flip {
                    let (across, along) = (rng.f64() < 0.5, rng.f64() < 0.5);
                    mirror_patch(&mut patch, &mut tmp, across, along);
                    corr = refine::mirrored(&corr, across, along, refine::jaw_is_long(&n));
                }
                set.patches.extend_from_slice(&patch);
                set.sizes.extend(GraspNet::size_feature(&n));
                set.corrections.push(corr);
            }
        }
    }
    set
}

/// The mean over a batch of the smooth L1 distance (beta 0.05: about 1 px on a 20 px side),
/// summed over the five components, from the predicted corrections to the targets.
fn refine_loss(predicted: &Tensor, target: &Tensor) -> Tensor {
    predicted.smooth_l1_loss(target, tch::Reduction::None, 0.05).sum_dim_intlist(1, false, Kind::Float).mean(Kind::Float)
}

/// Adds a refinement head to `net` and trains it on `train`'s labels, the rest of the network
/// frozen; `val` (may be empty) measures it. Seeded by `seed` alone: the classifier's training
/// draws nothing from it.
pub fn train_refinement_head(
    net: &mut GraspNet,
    train: &[TrainImage],
    val: &[TrainImage],
    sampling: &SamplingConfig,
    cfg: &RefineConfig,
    seed: u64,
) -> RefineReport {
    let dev = net.device();
    net.vs.freeze();
    // The head's initial weights come from libtorch's generator: seeded here, so a head does
    // not depend on what drew from it before.
    tch::manual_seed(seed as i64 ^ 0x7e_f1e5);
    net.add_refinement_head();
    let mut opt = nn::Adam::default().build(&net.vs, cfg.lr).expect("optimizer");
    let mut rng = Rng::new(seed ^ 0x5e_f1e5);
    let mut losses = Vec::with_capacity(cfg.epochs);
    for _ in 0..cfg.epochs {
        let set = refine_set(train, sampling, cfg.copies, sampling.flip, &mut rng);
        let mut order: Vec<usize> = (0..set.len()).collect();
        rng.shuffle(&mut order);
        let (mut sum, mut seen) = (0.0, 0usize);
        for idx in order.chunks(128) {
            let (x, s, t) = batch(&set, idx, dev);
            // The frozen network in evaluation mode: BatchNorm keeps its statistics.
            let input = tch::no_grad(|| net.net.refine_input(&x, Some(&s), false));
            let loss = refine_loss(&net.net.refine_from(&input), &t);
            opt.backward_step(&loss);
            sum += loss.double_value(&[]) * idx.len() as f64;
            seen += idx.len();
        }
        losses.push(sum / seen.max(1) as f64);
    }
    net.vs.unfreeze();
    net.weights_changed();
    let (val_iou_before, val_iou_after) = match validate(net, val, sampling, seed) {
        Some((b, a)) => (Some(b), Some(a)),
        None => (None, None),
    };
    RefineReport { losses, val_iou_before, val_iou_after }
}

/// The batch `idx` of `set`: patches, size features, corrections.
fn batch(set: &RefineSet, idx: &[usize], dev: Device) -> (Tensor, Tensor, Tensor) {
    let len = set.patch_len();
    let (mut p, mut s, mut c) = (Vec::with_capacity(idx.len() * len), Vec::new(), Vec::new());
    for &i in idx {
        p.extend_from_slice(&set.patches[i * len..(i + 1) * len]);
        s.extend_from_slice(&set.sizes[i * 2..i * 2 + 2]);
        c.extend_from_slice(&set.corrections[i]);
    }
    let n = idx.len() as i64;
    (
        patches_tensor(&p, idx.len(), PATCH as i64).to_device(dev),
        Tensor::from_slice(&s).view([n, 2]).to_device(dev),
        Tensor::from_slice(&c).view([n, CORRECTION_LEN as i64]).to_device(dev),
    )
}

/// The mean gated IoU with the labels of `val`'s near copies (two per label), before and
/// after one refinement step; `None` without validation labels.
fn validate(net: &GraspNet, val: &[TrainImage], sampling: &SamplingConfig, seed: u64) -> Option<(f64, f64)> {
    let mut rng = Rng::new(seed ^ 0xa11d);
    let mut buf = crate::ScoreBuffers::default();
    let (mut before, mut after, mut n) = (0.0, 0.0, 0usize);
    for img in val {
        let grasps: Vec<Grasp> = img.positives.iter().flat_map(|g| [near_copy(g, sampling, &mut rng), near_copy(g, sampling, &mut rng)]).collect();
        let moved = net.refine_frame(&img.frame.image, &grasps, 1, &mut buf)?;
        before += grasps.iter().map(|g| img.labels.max_iou(g)).sum::<f64>();
        after += moved.iter().map(|g| img.labels.max_iou(g)).sum::<f64>();
        n += grasps.len();
    }
    (n > 0).then(|| (before / n as f64, after / n as f64))
}

#[cfg(test)]
mod tests {
    use super::*;
    use grasp_core::patch::PATCH_LEN;

    #[test]
    fn a_mirrored_patch_is_its_rows_or_columns_reversed() {
        let mut p: Vec<f32> = (0..PATCH_LEN).map(|i| i as f32).collect();
        let orig = p.clone();
        let mut tmp = vec![0f32; PATCH_LEN];
        mirror_patch(&mut p, &mut tmp, true, false);
        // Row 0 of the mirror is the last row of the original.
        assert_eq!(p[..PATCH * 3], orig[(PATCH - 1) * PATCH * 3..]);
        mirror_patch(&mut p, &mut tmp, true, false);
        assert_eq!(p, orig, "a mirror twice is no mirror");
        mirror_patch(&mut p, &mut tmp, false, true);
        assert_eq!(p[..3], orig[(PATCH - 1) * 3..PATCH * 3], "column 0 is the last column");
    }

    #[test]
    fn near_copies_stay_in_the_search_limits_and_near_their_label() {
        let c = SamplingConfig::default();
        let mut rng = Rng::new(1);
        let g = Grasp::new(100.0, 100.0, 0.3, 14.0, 40.0);
        for _ in 0..200 {
            let n = near_copy(&g, &c, &mut rng);
            let l = &c.limits;
            assert!((l.h_min..=l.h_max).contains(&n.h) && (l.w_min..=l.w_max).contains(&n.w), "{n:?}");
            assert!((n.x - g.x).hypot(n.y - g.y) <= 0.35 * 40.0 + 0.5 * 14.0 + 1e-9, "{n:?}");
            assert!(grasp_core::wrap_angle(n.theta - g.theta).abs() <= 25f64.to_radians() + 1e-9);
        }
    }
}
