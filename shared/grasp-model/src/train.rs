//! Training: SGD with momentum, step learning-rate decay, freshly augmented patches every
//! epoch, validation each epoch, and optional rounds of hard-negative mining (run the swarm
//! with the current model on the training images, add its high-scoring rectangles that are
//! clearly not grasps, train on).

use crate::arch::ModelSpec;
use crate::data::{PatchSet, SamplingConfig, TrainImage, epoch_set, validation_set};
use crate::net::GraspNet;
use crate::refine_train::{JointBatches, RefineConfig, RefineReport, train_refinement_head};
use crate::scorer::CnnScorer;
use grasp_core::patch::PATCH;
use grasp_core::pso::{PsoConfig, run};
use grasp_core::rng::{Rng, frame_seed};
use indicatif::{ProgressBar, ProgressStyle};
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    pub spec: ModelSpec,
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f64,
    pub momentum: f64,
    pub weight_decay: f64,
    /// Learning rate x `lr_decay` every this many epochs (paper: 60).
    pub lr_step_epochs: usize,
    pub lr_decay: f64,
    pub seed: u64,
    pub label_smoothing: f64,
    pub sampling: SamplingConfig,
    /// Hard-negative mining rounds after the main training (0 = off).
    pub hard_negative_rounds: usize,
    /// Epochs trained after each mining round.
    pub hard_negative_epochs: usize,
    /// Mined rectangles kept per image and round (highest scores first).
    pub hard_negatives_per_image: usize,
    /// Only rectangles scoring above this are mined.
    pub hard_negative_min_score: f32,
    /// Stochastic weight averaging: the model is the mean of the weights at the end of each of
    /// the last this many epochs (0 = off, the last epoch's weights), with BatchNorm's
    /// statistics then measured afresh for the mean weights on one more epoch of patches.
    /// Off: the last 8 epochs' mean was level with the last epoch's weights in
    /// leave-category-out CV (models/MODEL_CARD.md, "Levers tried after graded positives").
    pub average_epochs: usize,
    /// Weight of a pairwise ranking term added to the loss (0 = off): for every two patches of
    /// one image in a batch whose targets differ by more than [`PAIR_MARGIN`], the logistic
    /// loss of the better one not outscoring the other. Top-1 is a ranking within an image:
    /// the cross-entropy alone judges each patch on its own.
    pub pairwise_weight: f64,
    /// Distillation (0 = off): first train this many teachers by the same recipe with the
    /// training seeds `seed + 1 ..= seed + N`, then train the model toward a blend of each
    /// patch's own target and the teachers' mean score ([`TrainConfig::distill_weight`]). An
    /// ensemble of two trainings beats each of them by about 3 points of top-1 at twice the
    /// forward pass; a student would pay that price once, in training. Off: two teachers lost
    /// 3.3 and 8.4 points of top-1 in leave-category-out CV (models/MODEL_CARD.md).
    pub distill_teachers: usize,
    /// The teachers' share of a patch's target in distillation (the rest is its own target).
    pub distill_weight: f64,
    /// How the refinement head is trained, with `spec.refine` (see [`crate::refine_train`]).
    pub refine: RefineConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            spec: ModelSpec::default(),
            epochs: 20,
            batch_size: 128,
            lr: 0.02,
            momentum: 0.9,
            weight_decay: 5e-4,
            lr_step_epochs: 15,
            lr_decay: 0.2,
            seed: 0,
            label_smoothing: 0.1,
            sampling: SamplingConfig::default(),
            hard_negative_rounds: 1,
            hard_negative_epochs: 8,
            hard_negatives_per_image: 8,
            hard_negative_min_score: 0.5,
            average_epochs: 0,
            pairwise_weight: 0.0,
            distill_teachers: 0,
            distill_weight: 0.5,
            refine: RefineConfig::default(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpochStats {
    pub epoch: usize,
    pub lr: f64,
    pub loss: f64,
    pub train_accuracy: f64,
    /// Balanced accuracy on the validation patches.
    pub val_accuracy: Option<f64>,
    pub patches: usize,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainReport {
    pub epochs: Vec<EpochStats>,
    pub train_images: usize,
    pub val_images: usize,
    pub mined_negatives: usize,
    pub seconds: f64,
    /// The refinement head's training, when the model has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refine: Option<RefineReport>,
}

/// A batch's patches, size features, labels, targets and image indices as tensors.
fn batch_tensors(set: &PatchSet, idx: &[usize], dev: Device) -> (Tensor, Tensor, Tensor, Tensor, Tensor) {
    let (s, len) = (PATCH as i64, set.patch_len());
    let mut p = Vec::with_capacity(idx.len() * len);
    let mut sz = Vec::with_capacity(idx.len() * 2);
    let mut l = Vec::with_capacity(idx.len());
    let mut t = Vec::with_capacity(idx.len());
    for &i in idx {
        p.extend_from_slice(&set.patches[i * len..(i + 1) * len]);
        sz.extend_from_slice(&set.sizes[i * 2..i * 2 + 2]);
        l.push(set.labels[i]);
        t.push(set.targets[i]);
    }
    let images: Vec<i64> = idx.iter().map(|&i| set.images.get(i).map_or(-1, |&g| i64::from(g))).collect();
    let n = idx.len() as i64;
    (
        crate::net::patches_tensor(&p, idx.len(), s).to_device(dev),
        Tensor::from_slice(&sz).view([n, 2]).to_device(dev),
        Tensor::from_slice(&l).to_device(dev),
        Tensor::from_slice(&t).to_device(dev),
        Tensor::from_slice(&images).to_device(dev),
    )
}

/// Cross-entropy toward graded targets `t` (the probability of "graspable"), label-smoothed as
/// `cross_entropy_loss` smooths hard labels: with 0/1 targets the two are the same loss.
fn graded_loss(logits: &Tensor, t: &Tensor, smoothing: f64) -> Tensor {
    let t = t.to_kind(Kind::Float) * (1.0 - smoothing) + smoothing / 2.0;
    let logp = logits.log_softmax(-1, Kind::Float);
    let (neg, pos) = (logp.select(1, 0), logp.select(1, 1));
    let per_patch: Tensor = &t * &pos + (1.0 - &t) * &neg;
    -per_patch.mean(Kind::Float)
}

/// Targets closer than this make no pair for [`pairwise_loss`]: two jittered copies of one
/// label differ by a few hundredths of IoU, which says nothing about which is the better grasp.
pub const PAIR_MARGIN: f64 = 0.1;

/// The mean, over the pairs (i, j) of a batch from one image (`images[i] == images[j]`) with
/// `t[i] > t[j] + PAIR_MARGIN`, of log(1 + exp(-(z[i] - z[j]))), where z is a patch's logit
/// margin (graspable minus not): a RankNet loss, near zero only when every better patch
/// outscores every worse one of its image by far. 0 when the batch has no such pair.
fn pairwise_loss(logits: &Tensor, t: &Tensor, images: &Tensor) -> Tensor {
    let z = logits.select(1, 1) - logits.select(1, 0);
    let t = t.to_kind(Kind::Float);
    let same = images.unsqueeze(1).eq_tensor(&images.unsqueeze(0));
    let better = ((t.unsqueeze(1) - t.unsqueeze(0)).gt(PAIR_MARGIN).logical_and(&same)).to_kind(Kind::Float);
    // No pair: a zero sum over at least one, without reading the count back every batch.
    let pairs = better.sum(Kind::Float).clamp_min(1.0);
    let per_pair = (z.unsqueeze(0) - z.unsqueeze(1)).softplus();
    (per_pair * better).sum(Kind::Float) / pairs
}

/// Scores of every patch of a set (eval mode), in chunks of 512.
pub fn score_set(net: &GraspNet, set: &PatchSet) -> Vec<f32> {
    let mut out = Vec::with_capacity(set.len());
    for lo in (0..set.len()).step_by(512) {
        let hi = (lo + 512).min(set.len());
        out.extend(net.score_patches(&set.patches[lo * set.patch_len()..hi * set.patch_len()], &set.sizes[lo * 2..hi * 2]));
    }
    out
}

/// Balanced accuracy (mean of the true-positive and true-negative rates at 0.5): validation
/// sets hold far more negatives than positives, where plain accuracy flatters a net that
/// rejects everything.
pub fn balanced_accuracy(scores: &[f32], labels: &[i64]) -> f64 {
    let (mut tp, mut p, mut tn, mut n) = (0usize, 0usize, 0usize, 0usize);
    for (&s, &l) in scores.iter().zip(labels) {
        if l == 1 {
            p += 1;
            tp += usize::from(s >= 0.5);
        } else {
            n += 1;
            tn += usize::from(s < 0.5);
        }
    }
    if p == 0 || n == 0 {
        return f64::NAN;
    }
    0.5 * (tp as f64 / p as f64 + tn as f64 / n as f64)
}

/// Balanced patch accuracy of the network on a set.
pub fn accuracy(net: &GraspNet, set: &PatchSet) -> f64 {
    if set.is_empty() {
        return f64::NAN;
    }
    balanced_accuracy(&score_set(net, set), &set.labels)
}

fn style(what: &str) -> ProgressStyle {
    ProgressStyle::with_template(&format!("{what} [{{elapsed_precise}}] {{bar:30}} {{pos}}/{{len}} {{msg}}")).expect("valid template")
}

/// Trains a network on `train` images, validating on `val` (may be empty); with
/// [`TrainConfig::distill_teachers`], its teachers first.
pub fn train(train: &mut [TrainImage], val: &[TrainImage], cfg: &TrainConfig, pso: &PsoConfig, quiet: bool) -> (GraspNet, TrainReport) {
    let t0 = std::time::Instant::now();
    let mut teachers = Vec::with_capacity(cfg.distill_teachers);
    for k in 1..=cfg.distill_teachers as u64 {
        // Each teacher mines its own hard negatives; the student starts from the images as
        // they were given.
        let given: Vec<Vec<grasp_core::Grasp>> = train.iter().map(|i| i.mined.clone()).collect();
        let teacher_cfg =
            TrainConfig { seed: cfg.seed.wrapping_add(k), distill_teachers: 0, spec: ModelSpec { refine: false, ..cfg.spec.clone() }, ..cfg.clone() };
        teachers.push(train_one(train, val, &teacher_cfg, pso, quiet, &[]).0);
        train.iter_mut().zip(given).for_each(|(i, m)| i.mined = m);
    }
    let (net, mut report) = train_one(train, val, cfg, pso, quiet, &teachers);
    report.seconds = t0.elapsed().as_secs_f64();
    (net, report)
}

/// Blends each patch's target with the teachers' mean score of it (see
/// [`TrainConfig::distill_weight`]).
pub fn distill_targets(set: &mut PatchSet, teachers: &[GraspNet], weight: f64) {
    let mut mean = vec![0f32; set.len()];
    for t in teachers {
        mean.iter_mut().zip(score_set(t, set)).for_each(|(m, s)| *m += s / teachers.len() as f32);
    }
    let w = weight.clamp(0.0, 1.0) as f32;
    set.targets.iter_mut().zip(mean).for_each(|(t, m)| *t = (1.0 - w) * *t + w * m);
}

/// One training: the model itself, toward its teachers' scores where there are any.
fn train_one(
    train: &mut [TrainImage],
    val: &[TrainImage],
    cfg: &TrainConfig,
    pso: &PsoConfig,
    quiet: bool,
    teachers: &[GraspNet],
) -> (GraspNet, TrainReport) {
    let t0 = std::time::Instant::now();
    tch::manual_seed(cfg.seed as i64);
    let dev = Device::cuda_if_available();
    // The refinement head is added and trained once the classifier is done, unless it trains
    // with it (`refine.joint`).
    let joint = cfg.spec.refine && cfg.refine.joint;
    let mut net = GraspNet::new(ModelSpec { refine: joint, ..cfg.spec.clone() }, dev);
    let mut refine_rng = Rng::new(cfg.seed ^ 0x10_1e7);
    let val_set = validation_set(val, &cfg.sampling, cfg.seed);
    let mut rng = Rng::new(cfg.seed);
    let mut opt = nn::Sgd { momentum: cfg.momentum, dampening: 0.0, wd: cfg.weight_decay, nesterov: true }.build(&net.vs, cfg.lr).expect("optimizer");
    let total = cfg.epochs + cfg.hard_negative_rounds * cfg.hard_negative_epochs;
    let pb = if quiet { ProgressBar::hidden() } else { ProgressBar::new(total as u64).with_style(style("train")) };
    let mut stats = Vec::new();
    let mut mined_total = 0;
    let mut epoch = 0;
    let mut average = WeightAverage::default();
    for round in 0..=cfg.hard_negative_rounds {
        if round > 0 {
            pb.set_message(format!("mining hard negatives (round {round})"));
            mined_total += mine_hard_negatives(&net, train, cfg, pso, round);
        }
        let epochs = if round == 0 { cfg.epochs } else { cfg.hard_negative_epochs };
        for _ in 0..epochs {
            let lr = cfg.lr * cfg.lr_decay.powi((epoch / cfg.lr_step_epochs.max(1)) as i32);
            opt.set_lr(lr);
            let mut set = epoch_set(train, &cfg.sampling, &mut rng);
            if !teachers.is_empty() {
                distill_targets(&mut set, teachers, cfg.distill_weight);
            }
            let mut order: Vec<usize> = (0..set.len()).collect();
            rng.shuffle(&mut order);
            let (mut loss_sum, mut correct, mut seen) = (0.0, 0i64, 0usize);
            // With a jointly trained head, each batch of the classifier's comes with a batch of
            // the head's, the same share of an epoch of near copies.
            let near =
                joint.then(|| JointBatches::new(train, &cfg.sampling, &cfg.refine, set.len().div_ceil(cfg.batch_size.max(2)), &mut refine_rng));
            for (b, idx) in order.chunks(cfg.batch_size.max(2)).enumerate() {
                if idx.len() < 2 {
                    continue; // BatchNorm needs two samples
                }
                let (x, s, y, t, images) = batch_tensors(&set, idx, dev);
                let logits = net.net.forward(&x, Some(&s), true);
                // Label smoothing keeps the logits bounded, so good rectangles do not all
                // saturate at p = 1.0 and the swarm can still rank them.
                let mut loss = if cfg.sampling.graded_positives || !teachers.is_empty() {
                    graded_loss(&logits, &t, cfg.label_smoothing)
                } else {
                    logits.cross_entropy_loss(&y, None::<Tensor>, tch::Reduction::Mean, -100, cfg.label_smoothing)
                };
                if cfg.pairwise_weight > 0.0 {
                    loss += pairwise_loss(&logits, &t, &images) * cfg.pairwise_weight;
                }
                if let Some(n) = &near {
                    loss += n.loss(&net, b, dev) * cfg.refine.joint_weight;
                }
                opt.backward_step(&loss);
                loss_sum += loss.double_value(&[]) * idx.len() as f64;
                correct += logits.argmax(-1, false).eq_tensor(&y).sum(Kind::Int64).int64_value(&[]);
                seen += idx.len();
            }
            if cfg.average_epochs > 0 && epoch + cfg.average_epochs >= total {
                average.add(&net.vs);
            }
            net.weights_changed();
            let val_accuracy = (!val_set.is_empty()).then(|| accuracy(&net, &val_set));
            let st = EpochStats {
                epoch,
                lr,
                loss: loss_sum / seen.max(1) as f64,
                train_accuracy: correct as f64 / seen.max(1) as f64,
                val_accuracy,
                patches: set.len(),
            };
            pb.set_message(format!(
                "loss {:.3} acc {:.3} val {}",
                st.loss,
                st.train_accuracy,
                val_accuracy.map_or("-".into(), |v| format!("{v:.3}"))
            ));
            pb.inc(1);
            stats.push(st);
            epoch += 1;
        }
    }
    if average.count > 1 {
        average.load_into(&mut net.vs);
        refresh_batch_norm(&net, &epoch_set(train, &cfg.sampling, &mut rng), cfg.batch_size, dev);
        net.weights_changed();
    }
    let refine = (cfg.spec.refine && !joint).then(|| {
        pb.set_message("training the refinement head");
        train_refinement_head(&mut net, train, val, &cfg.sampling, &cfg.refine, cfg.seed)
    });
    pb.finish_and_clear();
    let report = TrainReport {
        epochs: stats,
        train_images: train.len(),
        val_images: val.len(),
        mined_negatives: mined_total,
        seconds: t0.elapsed().as_secs_f64(),
        refine,
    };
    (net, report)
}

/// The running sum of a network's trainable weights over the epochs averaged.
#[derive(Default)]
struct WeightAverage {
    sums: Vec<(String, Tensor)>,
    count: usize,
}

impl WeightAverage {
    fn add(&mut self, vs: &nn::VarStore) {
        let _guard = tch::no_grad_guard();
        let vars = vs.variables();
        if self.sums.is_empty() {
            // BatchNorm's running statistics do not train; they are measured afresh instead.
            self.sums = vars.into_iter().filter(|(_, t)| t.requires_grad()).map(|(n, t)| (n, t.detach().copy())).collect();
        } else {
            for (name, sum) in &mut self.sums {
                *sum += &vars[name];
            }
        }
        self.count += 1;
    }

    /// Writes the mean weights into `vs`.
    fn load_into(&self, vs: &mut nn::VarStore) {
        let _guard = tch::no_grad_guard();
        let vars = vs.variables();
        for (name, sum) in &self.sums {
            vars[name].shallow_clone().copy_(&(sum / self.count as f64));
        }
    }
}

/// BatchNorm's running statistics belong to the weights they were measured with: after
/// averaging, they are measured again by forward passes in training mode (no gradients,
/// nothing else changes) over `set`.
fn refresh_batch_norm(net: &GraspNet, set: &PatchSet, batch_size: usize, dev: Device) {
    let _guard = tch::no_grad_guard();
    let order: Vec<usize> = (0..set.len()).collect();
    for idx in order.chunks(batch_size.max(2)).filter(|idx| idx.len() >= 2) {
        let (x, s, ..) = batch_tensors(set, idx, dev);
        let _ = net.net.forward(&x, Some(&s), true);
    }
}

/// Runs the swarm with the current model on each training image and keeps its high-scoring
/// rectangles that clearly fail the metric (IoU < 0.15 against every label after the angle
/// gate): many high-scoring "wrong" rectangles near the object are plausible unlabelled grasps,
/// and mining those makes the net conservative.
fn mine_hard_negatives(net: &GraspNet, images: &mut [TrainImage], cfg: &TrainConfig, pso: &PsoConfig, round: usize) -> usize {
    // Mining wants every high-scoring wrong rectangle the swarm visits, not just the best
    // grasp: it always runs the whole budget, whatever early stop the detector uses, and
    // skips re-ranking (its batch only re-scores rectangles the search already visited).
    let pso = &PsoConfig { patience: 0, rerank: 0, ..pso.clone() };
    let mut added = 0;
    for img in images.iter_mut() {
        let mut found: Vec<(f32, grasp_core::Grasp)> = Vec::new();
        let mut scorer = CnnScorer::new(net, &img.frame.image);
        let seed = frame_seed(cfg.seed.wrapping_add(round as u64), &img.id);
        run(pso, img.frame.prior, seed, &mut scorer, |rec| {
            for (g, &s) in rec.particles.iter().zip(rec.scores) {
                if s >= cfg.hard_negative_min_score {
                    found.push((s, *g));
                }
            }
        })
        .expect("the in-process CNN scorer never fails");
        found.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut kept = 0;
        for (_, g) in found {
            if kept >= cfg.hard_negatives_per_image {
                break;
            }
            // Far from every label: not merely an unlabelled variant of a labelled grasp.
            let far = img
                .positives
                .iter()
                .all(|p| (p.x - g.x).hypot(p.y - g.y) > 0.5 * p.w.max(p.h) || grasp_core::wrap_angle(p.theta - g.theta).abs() > 50f64.to_radians());
            if far && img.clearly_negative(&g) {
                img.mined.push(g);
                kept += 1;
            }
        }
        added += kept;
    }
    added
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weight_averaging_loads_the_mean_of_the_snapshots_and_leaves_batch_norm_to_the_refresh() {
        let mut vs = nn::VarStore::new(Device::Cpu);
        let w = vs.root().var("w", &[2], nn::Init::Const(1.0));
        let stat = vs.root().zeros_no_train("running_mean", &[2]);
        let mut average = WeightAverage::default();
        average.add(&vs);
        tch::no_grad(|| {
            w.shallow_clone().copy_(&Tensor::from_slice(&[3f32, 5.0]));
            let _ = stat.shallow_clone().fill_(7.0);
        });
        average.add(&vs);
        average.load_into(&mut vs);
        assert_eq!(Vec::<f32>::try_from(&w).unwrap(), vec![2.0, 3.0]);
        assert_eq!(Vec::<f32>::try_from(&stat).unwrap(), vec![7.0, 7.0], "statistics are not averaged");
    }

    #[test]
    fn the_pairwise_loss_counts_only_pairs_in_the_wrong_order_or_close() {
        // Targets 1, 0.95 and 0 on one image, and a 0 of another image: the first two are too
        // close to make a pair, and the last is of another image, so the pairs are (0, 2) and
        // (1, 2).
        let t = Tensor::from_slice(&[1f32, 0.95, 0.0, 0.0]);
        let images = Tensor::from_slice(&[3i64, 3, 3, 4]);
        let margins = |z: [f32; 3]| Tensor::from_slice(&[0.0, z[0], 0.0, z[1], 0.0, z[2], 0.0, 9.0]).view([4, 2]);
        let loss = |z| pairwise_loss(&margins(z), &t, &images).double_value(&[]);
        let softplus = |x: f64| (1.0 + x.exp()).ln();
        let expected = 0.5 * (softplus(-(2.0 - -1.0)) + softplus(-(0.5 - -1.0)));
        assert!((loss([2.0, 0.5, -1.0]) - expected).abs() < 1e-6, "{} against {expected}", loss([2.0, 0.5, -1.0]));
        // The order of the two close patches does not matter; a worse patch on top does.
        assert!((loss([0.5, 2.0, -1.0]) - expected).abs() < 1e-6);
        assert!(loss([-1.0, 0.5, 2.0]) > 1.0);
        let flat = pairwise_loss(&margins([1.0, 1.0, 1.0]), &Tensor::from_slice(&[0.5f32, 0.5, 0.5, 0.0]), &images).double_value(&[]);
        assert_eq!(flat, 0.0, "no pair, no loss");
    }

    #[test]
    fn the_graded_loss_with_hard_targets_is_label_smoothed_cross_entropy() {
        let logits = Tensor::from_slice(&[0.3f32, -1.2, 2.0, 0.5, -0.7, 0.1]).view([3, 2]);
        let labels = Tensor::from_slice(&[1i64, 0, 1]);
        let ce = logits.cross_entropy_loss(&labels, None::<Tensor>, tch::Reduction::Mean, -100, 0.1).double_value(&[]);
        let graded = graded_loss(&logits, &Tensor::from_slice(&[1f32, 0.0, 1.0]), 0.1).double_value(&[]);
        assert!((ce - graded).abs() < 1e-6, "{ce} against {graded}");
        // The first patch scores p = 0.18: a target of 0.4 is nearer than 1, so the loss is lower.
        let soft = graded_loss(&logits, &Tensor::from_slice(&[0.4f32, 0.0, 1.0]), 0.1).double_value(&[]);
        assert!(soft < graded, "{soft} against {graded}");
    }
}
