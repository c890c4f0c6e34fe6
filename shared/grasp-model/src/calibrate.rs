//! int8 calibration: the output scale of every convolution, measured on the patches the swarm
//! actually scores on a set of images with the f32 network. A scale maps a layer's large
//! activations to 255; it is the `QUANTILE` of the per-patch maxima, not their maximum, so a
//! handful of outlier patches do not spend the 8 bits of every other patch (those few saturate).
//! The scales travel in the checkpoint's metadata: every model trained here is calibrated on
//! its own training images, and `grasp calibrate` adds them to an existing model.

use crate::data::TrainImage;
use crate::fused::{FusedNet, Numeric};
use crate::net::{GraspNet, patches_tensor};
use grasp_core::patch::{PATCH, cut_patch_as, patch_len};
use grasp_core::pso::{PsoConfig, run};
use grasp_core::rng::{Rng, frame_seed};
use tch::Kind;

/// Which per-patch maximum sets a layer's scale. On the shipped model and the sample, PSO
/// seeds 0-3, the top-1 verdicts of int8 and f32 agreed on 253 of 264 images at 0.99, 249 at
/// 0.999, 245 at 1.0 (the maximum) and 232-236 with 7-bit activations (weights at 127 levels;
/// at the 63 that ship, `quantized.rs`, 250 at 0.99). DESIGN.md, "Speed".
pub const QUANTILE: f64 = 0.99;

/// Particles kept per image (drawn at random from all the swarm scored there).
pub const PATCHES_PER_IMAGE: usize = 96;

/// What it measures lives with the checkpoint's metadata.
pub use crate::net::Int8Calibration;

/// The patches the f32 swarm scores on each image (`PATCHES_PER_IMAGE` of them, drawn with
/// `seed`), with the detector's search settings.
pub fn swarm_patches(net: &GraspNet, images: &[TrainImage], pso: &PsoConfig, seed: u64) -> Vec<f32> {
    let mut f32_net = net.try_clone().expect("a network on the CPU clones");
    f32_net.set_precision(crate::Precision::F32).expect("f32 always builds");
    let mut rng = Rng::new(seed);
    let mut patches = Vec::with_capacity(images.len() * PATCHES_PER_IMAGE * net.patch_len());
    for img in images {
        let mut seen = Vec::new();
        let mut scorer = crate::scorer::CnnScorer::new(&f32_net, &img.frame.image);
        run(pso, img.frame.prior, frame_seed(seed, &img.id), &mut scorer, |rec| seen.extend_from_slice(rec.particles))
            .expect("the in-process CNN scorer never fails");
        rng.shuffle(&mut seen);
        for g in seen.iter().take(PATCHES_PER_IMAGE) {
            let at = patches.len();
            patches.resize(at + patch_len(img.input), 0.0);
            cut_patch_as(img.input, &img.frame.image, g, &mut patches[at..]);
        }
    }
    patches
}

/// Measures the output scales of `net`'s convolutions on `patches` (see [`swarm_patches`]).
/// An error for architectures without a fused form (`alexnet` has no int8 path).
pub fn calibrate(net: &GraspNet, patches: &[f32], images: usize) -> Result<Int8Calibration, String> {
    let f32_net = FusedNet::build(&net.vs, &net.meta.spec, Numeric::F32)?.ok_or_else(|| format!("{} has no int8 form", net.meta.spec.arch))?;
    let len = net.patch_len();
    let n = patches.len() / len;
    if n == 0 {
        return Err("no calibration patches".into());
    }
    // Per-patch maxima of each layer, in chunks of 512 patches.
    let mut maxima: Vec<Vec<f32>> = Vec::new();
    tch::no_grad(|| {
        for lo in (0..n).step_by(512) {
            let hi = (lo + 512).min(n);
            let x = patches_tensor(&patches[lo * len..hi * len], hi - lo, PATCH as i64).to_device(net.device());
            for (k, a) in f32_net.activations(&x).into_iter().enumerate() {
                let m = a.flatten(1, -1).amax([1i64].as_slice(), false).to_kind(Kind::Float).to_device(tch::Device::Cpu);
                if maxima.len() <= k {
                    maxima.push(Vec::new());
                }
                maxima[k].extend(Vec::<f32>::try_from(&m).expect("1-D float tensor"));
            }
        }
    });
    let output_scales = maxima
        .into_iter()
        .map(|mut m| {
            m.sort_by(f32::total_cmp);
            let at = ((m.len() - 1) as f64 * QUANTILE).round() as usize;
            (f64::from(m[at]) / 255.0).max(1e-8)
        })
        .collect();
    Ok(Int8Calibration { output_scales, patches: n, images, quantile: QUANTILE })
}

/// [`swarm_patches`] then [`calibrate`]: what training does at its end and `grasp calibrate`
/// does to a model file.
pub fn calibrate_on(net: &GraspNet, images: &[TrainImage], pso: &PsoConfig, seed: u64) -> Result<Int8Calibration, String> {
    calibrate(net, &swarm_patches(net, images, pso, seed), images.len())
}
