//! Training patches. Positives are the labelled rectangles, jittered (translation, scale,
//! rotation); negatives must cover what the swarm will visit: the dataset's cneg rectangles,
//! random rectangles over the whole frame (background too), perturbed positives that fail the
//! metric (angle off by > 30 deg, or IoU < 0.25), and mined hard negatives.

use crate::net::GraspNet;
use grasp_core::InputChannels;
use grasp_core::RgbImage;
use grasp_core::metric::Labels;
use grasp_core::patch::{PATCH, PATCH_LEN, cut_patch_as, patch_len};
use grasp_core::preprocess::{CenterSource, PreparedFrame, Threads, prepare_input};
use grasp_core::pso::SizeLimits;
use grasp_core::rng::Rng;
use grasp_core::{Grasp, wrap_angle};
use grasp_data::LoadedSample;
use std::f64::consts::{FRAC_PI_2, PI};
use std::sync::Arc;

/// A training image in frame coordinates.
pub struct TrainImage {
    pub id: String,
    pub frame: PreparedFrame,
    pub positives: Vec<Grasp>,
    pub negatives: Vec<Grasp>,
    /// Positive labels in frame coordinates, for the metric checks of generated negatives.
    pub labels: Labels,
    /// Negatives found by hard-negative mining.
    pub mined: Vec<Grasp>,
    /// What the model reads from the frame (how patches are cut for it).
    pub input: InputChannels,
    /// The image's background (its table without the object), shared with the other images
    /// of that background: where copy-paste augmentation finds the object (it crops it as the
    /// frame is, only when it runs). `None` for images without one, and for composites.
    pub background: Option<Arc<RgbImage>>,
}

impl TrainImage {
    /// The image as the model sees it (`input`: RG-D models need `s.depth`); the error names the
    /// image.
    pub fn new(s: &LoadedSample, center: CenterSource, use_background: bool, input: InputChannels) -> Result<Self, String> {
        let bg = if use_background { s.background.as_deref() } else { None };
        // Once per image before training starts: not a latency path.
        let frame = prepare_input(&s.image, s.depth.as_ref(), input, bg, center, Threads::One).map_err(|e| format!("{}: {e}", s.id))?;
        let to_frame = |r: &grasp_core::Rectangle| frame.transform.rect_to_frame(r);
        let pos_rects: Vec<_> = s.positives.iter().map(to_frame).collect();
        Ok(TrainImage {
            id: s.id.clone(),
            positives: pos_rects.iter().map(|r| r.to_grasp()).collect(),
            negatives: s.negatives.iter().map(|r| to_frame(r).to_grasp()).collect(),
            labels: Labels::new(&pos_rects),
            mined: Vec::new(),
            input,
            background: s.background.clone(),
            frame,
        })
    }

    /// Clearly not a grasp: fails the metric against every label with a margin.
    pub fn clearly_negative(&self, g: &Grasp) -> bool {
        self.labels.max_iou(g) < 0.15
    }
}

/// How many patches of each kind an epoch draws.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamplingConfig {
    /// Jittered copies of each positive per epoch.
    pub positive_copies: usize,
    /// Random rectangles per image per epoch.
    pub random_negatives: usize,
    /// Perturbed positives per image per epoch.
    pub perturbed_negatives: usize,
    /// Random rectangles near the object (where the swarm starts) per image per epoch.
    pub local_negatives: usize,
    pub translate_px: f64,
    pub scale_frac: f64,
    pub rotate_deg: f64,
    /// Limits the random and perturbed rectangles are kept in: where the swarm searches.
    pub limits: SizeLimits,
    /// Mirror training patches across their long and/or short axis at random: a mirrored
    /// rectangle is as graspable as the original, and new objects come in either handedness.
    pub flip: bool,
    /// Scale each colour channel of a training patch by a random factor in [1 - j, 1 + j]
    /// (0 = off): new objects come in colours the training objects did not have. Purely
    /// multiplicative, so the zero rows outside the jaw stay zero.
    pub colour_jitter: f64,
    /// Train toward graded targets instead of 1 for the jittered copies of the positives:
    /// 0.5 + 0.5 x the copy's best gated IoU with the image's labels, so a rectangle closer to
    /// what people label scores higher (the ranking top-1 needs), not only "graspable". (The
    /// IoU alone as the target, down to 0.25 for a passing copy, lost 2 points of top-1.)
    pub graded_positives: bool,
    /// Copy-paste augmentation: this many composites of each training image with a background,
    /// its object cut out and pasted at a new pose onto another training image's table, its
    /// labels moved with it (0 = off; [`crate::copy_paste`]). Off: one composite per image
    /// lost 1.0 and 5.4 points of top-1 in leave-category-out CV (models/MODEL_CARD.md).
    pub copy_paste: usize,
}

impl Default for SamplingConfig {
    fn default() -> Self {
        Self {
            positive_copies: 6,
            random_negatives: 6,
            perturbed_negatives: 10,
            local_negatives: 10,
            translate_px: 3.0,
            scale_frac: 0.12,
            rotate_deg: 12.0,
            limits: SizeLimits::default(),
            // Flips: object-wise CV 70.2% -> 76.0% top-1 over 6 PSO seeds, category-wise
            // 66.2% -> 66.4% (top-5 88.1% -> 89.9%); colour jitter did not add to it.
            flip: true,
            colour_jitter: 0.0,
            // Graded positives: leave-category-out CV 71.5% -> 75.7% top-1, 89.1% -> 92.5%
            // top-5 (two trainings x PSO seeds 1-6; models/MODEL_CARD.md).
            graded_positives: true,
            copy_paste: 0,
        }
    }
}

/// Patches with their size features, class labels (1 = graspable) and the probability of
/// "graspable" training aims at (the label, or a graded one: [`SamplingConfig::graded_positives`]).
#[derive(Debug, Default, Clone)]
pub struct PatchSet {
    pub patches: Vec<f32>,
    pub sizes: Vec<f32>,
    pub labels: Vec<i64>,
    pub targets: Vec<f32>,
    /// The index of the image each patch was cut from (for ranking within an image).
    pub images: Vec<u32>,
}

impl PatchSet {
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// f32 values per patch (3 or 6 channels of 24 x 24; see [`patch_len`]).
    pub fn patch_len(&self) -> usize {
        if self.is_empty() { PATCH_LEN } else { self.patches.len() / self.len() }
    }

    pub fn positives(&self) -> usize {
        self.labels.iter().filter(|&&l| l == 1).count()
    }

    fn push(&mut self, img: &TrainImage, g: &Grasp, label: i64) {
        self.push_with_target(img, g, label, label as f32);
    }

    fn push_with_target(&mut self, img: &TrainImage, g: &Grasp, label: i64, target: f32) {
        let at = self.patches.len();
        self.patches.resize(at + patch_len(img.input), 0.0);
        cut_patch_as(img.input, &img.frame.image, g, &mut self.patches[at..]);
        self.sizes.extend(GraspNet::size_features(std::slice::from_ref(g)));
        self.labels.push(label);
        self.targets.push(target);
    }
}

fn jitter(g: &Grasp, c: &SamplingConfig, rng: &mut Rng) -> Grasp {
    let t = c.translate_px;
    let s = 1.0 + rng.range(-c.scale_frac, c.scale_frac);
    Grasp::new(
        g.x + rng.range(-t, t),
        g.y + rng.range(-t, t),
        wrap_angle(g.theta + rng.range(-c.rotate_deg, c.rotate_deg).to_radians()),
        g.h * (1.0 + rng.range(-c.scale_frac, c.scale_frac)),
        g.w * s,
    )
}

fn random_rect(c: &SamplingConfig, rng: &mut Rng) -> Grasp {
    let l = &c.limits;
    let (h, w) = l.correct(rng.range(l.h_min, l.h_max), rng.range(l.w_min, l.w_max));
    Grasp::new(rng.range(0.0, 224.0), rng.range(0.0, 224.0), rng.range(-FRAC_PI_2, FRAC_PI_2), h, w)
}

/// A random rectangle within the swarm prior's disc: the region the search starts in.
fn local_rect(img: &TrainImage, c: &SamplingConfig, rng: &mut Rng) -> Grasp {
    let l = &c.limits;
    let pr = img.frame.prior;
    let (r, a) = (pr.radius * 1.3 * rng.f64().sqrt(), rng.range(0.0, 2.0 * PI));
    let (h, w) = l.correct(rng.range(l.h_min, l.h_max), rng.range(l.w_min, l.w_max));
    Grasp::new(pr.center.x + r * a.cos(), pr.center.y + r * a.sin(), rng.range(-FRAC_PI_2, FRAC_PI_2), h, w)
}

/// A positive moved so that it fails the metric: rotated by 35-90 deg, shifted off its place,
/// or with the opening or jaw far too large or small.
fn perturb(g: &Grasp, c: &SamplingConfig, rng: &mut Rng) -> Grasp {
    let mut p = *g;
    match rng.below(4) {
        0 => {
            let d = rng.range(35.0, 90.0).to_radians() * if rng.f64() < 0.5 { -1.0 } else { 1.0 };
            p.theta = wrap_angle(p.theta + d);
        }
        1 => {
            let a = rng.range(0.0, 2.0 * PI);
            let r = rng.range(0.6, 1.6) * g.w.max(g.h);
            p.x += r * a.cos();
            p.y += r * a.sin();
        }
        2 => p.w *= if rng.f64() < 0.5 { rng.range(1.8, 3.0) } else { rng.range(0.25, 0.5) },
        _ => p.h *= rng.range(2.0, 3.5),
    }
    let (h, w) = c.limits.correct(p.h, p.w);
    Grasp { h, w, ..p }
}

/// One epoch's patches (freshly jittered) from `images`.
pub fn epoch_set(images: &[TrainImage], c: &SamplingConfig, rng: &mut Rng) -> PatchSet {
    let mut set = PatchSet::default();
    for (i, img) in images.iter().enumerate() {
        for g in &img.positives {
            set.push(img, g, 1);
            for _ in 1..c.positive_copies.max(1) {
                let j = jitter(g, c, rng);
                let target = if c.graded_positives { 0.5 + 0.5 * img.labels.max_iou(&j).clamp(0.0, 1.0) as f32 } else { 1.0 };
                set.push_with_target(img, &j, 1, target);
            }
        }
        for g in &img.negatives {
            // cneg rectangles are sometimes near-positives; keep only the clear ones.
            let j = jitter(g, c, rng);
            if img.clearly_negative(&j) {
                set.push(img, &j, 0);
            }
        }
        for g in &img.mined {
            set.push(img, &jitter(g, c, rng), 0);
        }
        push_generated_negatives(&mut set, img, c, rng);
        set.images.resize(set.len(), i as u32);
    }
    augment(&mut set, c, rng);
    set
}

/// Reverses a patch's rows (`across`: mirrored across its long axis) and/or its columns
/// (`along`); `tmp` is a patch-sized scratch buffer. A context view shares the patch's axes
/// and centre, so its channels mirror with the patch's.
pub(crate) fn mirror_patch(p: &mut [f32], tmp: &mut [f32], across: bool, along: bool) {
    if !across && !along {
        return;
    }
    let c = p.len() / (PATCH * PATCH);
    tmp.copy_from_slice(p);
    for v in 0..PATCH {
        for u in 0..PATCH {
            let (sv, su) = (if across { PATCH - 1 - v } else { v }, if along { PATCH - 1 - u } else { u });
            p[(v * PATCH + u) * c..(v * PATCH + u) * c + c].copy_from_slice(&tmp[(sv * PATCH + su) * c..(sv * PATCH + su) * c + c]);
        }
    }
}

/// Flips and colour jitter of an epoch's patches (see [`SamplingConfig`]); validation patches
/// are never augmented.
fn augment(set: &mut PatchSet, c: &SamplingConfig, rng: &mut Rng) {
    if !c.flip && c.colour_jitter <= 0.0 {
        return;
    }
    let len = set.patch_len();
    let mut tmp = vec![0f32; len];
    for p in set.patches.chunks_exact_mut(len) {
        if c.flip {
            let (across, along) = (rng.f64() < 0.5, rng.f64() < 0.5);
            mirror_patch(p, &mut tmp, across, along);
        }
        if c.colour_jitter > 0.0 {
            let j = c.colour_jitter;
            let gains = [rng.range(1.0 - j, 1.0 + j) as f32, rng.range(1.0 - j, 1.0 + j) as f32, rng.range(1.0 - j, 1.0 + j) as f32];
            for px in p.chunks_exact_mut(3) {
                for (v, g) in px.iter_mut().zip(gains) {
                    *v = (*v * g).min(1.0);
                }
            }
        }
    }
}

#[derive(Clone, Copy)]
enum Generated {
    Random,
    Local,
    Perturbed,
}

/// Draws each kind of generated negative until its count is reached (or ten times the count
/// has been tried), keeping only rectangles that clearly fail the metric.
fn push_generated_negatives(set: &mut PatchSet, img: &TrainImage, c: &SamplingConfig, rng: &mut Rng) {
    for (count, kind) in
        [(c.random_negatives, Generated::Random), (c.local_negatives, Generated::Local), (c.perturbed_negatives, Generated::Perturbed)]
    {
        if matches!(kind, Generated::Perturbed) && img.positives.is_empty() {
            continue;
        }
        let (mut tries, mut added) = (0, 0);
        while added < count && tries < count * 10 {
            tries += 1;
            let g = match kind {
                Generated::Random => random_rect(c, rng),
                Generated::Local => local_rect(img, c, rng),
                Generated::Perturbed => perturb(&img.positives[rng.below(img.positives.len())], c, rng),
            };
            if img.clearly_negative(&g) {
                set.push(img, &g, 0);
                added += 1;
            }
        }
    }
}

/// A fixed validation set: the labelled positives unjittered, the cneg rectangles, and
/// generated negatives from a fixed seed.
pub fn validation_set(images: &[TrainImage], c: &SamplingConfig, seed: u64) -> PatchSet {
    let mut rng = Rng::new(seed ^ 0x005e_ed0f_5a11);
    let mut set = PatchSet::default();
    for (i, img) in images.iter().enumerate() {
        for g in &img.positives {
            set.push(img, g, 1);
        }
        for g in img.negatives.iter().filter(|g| img.clearly_negative(g)) {
            set.push(img, g, 0);
        }
        push_generated_negatives(&mut set, img, c, &mut rng);
        set.images.resize(set.len(), i as u32);
    }
    set
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flips_permute_pixels_and_colour_jitter_keeps_the_zero_rows() {
        let mut rng = Rng::new(4);
        let mut set = PatchSet::default();
        for _ in 0..20 {
            // Rows 0-5 and 18-23 zero (outside the jaw), the rest random.
            let mut p = vec![0f32; PATCH_LEN];
            for v in 6..18 {
                for x in &mut p[v * PATCH * 3..(v + 1) * PATCH * 3] {
                    *x = rng.f64() as f32;
                }
            }
            set.patches.extend(p);
            set.labels.push(1);
        }
        let before = set.patches.clone();
        let c = SamplingConfig { flip: true, colour_jitter: 0.3, ..SamplingConfig::default() };
        augment(&mut set, &c, &mut rng);
        assert_ne!(before, set.patches, "something was augmented");
        for (a, b) in before.chunks_exact(PATCH_LEN).zip(set.patches.chunks_exact(PATCH_LEN)) {
            let zero_rows = |p: &[f32]| (0..PATCH).filter(|v| p[v * PATCH * 3..(v + 1) * PATCH * 3].iter().all(|&x| x == 0.0)).count();
            // The band is symmetric, so a flip keeps the same rows zero.
            assert_eq!(zero_rows(a), zero_rows(b));
            assert!(b.iter().all(|&x| (0.0..=1.0).contains(&x)));
        }
        // Flips alone are permutations: the same multiset of values.
        let mut set2 = PatchSet { patches: before.clone(), ..PatchSet::default() };
        augment(&mut set2, &SamplingConfig { flip: true, ..SamplingConfig::default() }, &mut rng);
        for (a, b) in before.chunks_exact(PATCH_LEN).zip(set2.patches.chunks_exact(PATCH_LEN)) {
            let sorted = |p: &[f32]| {
                let mut v = p.to_vec();
                v.sort_by(f32::total_cmp);
                v
            };
            assert_eq!(sorted(a), sorted(b));
        }
    }
}
