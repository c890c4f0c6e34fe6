//! GraspingNet: learning on synthetic data, checkpoint round trips and rejection of bad files.

use grasp_core::patch::PATCH_LEN;
use grasp_core::preprocess::CenterSource;
use grasp_core::rng::Rng;
use grasp_data::Dataset;
use grasp_data::synthetic::{SyntheticSpec, generate};
use grasp_model::data::{SamplingConfig, TrainImage, validation_set};
use grasp_model::train::{TrainConfig, balanced_accuracy, distill_targets, score_set, train};
use grasp_model::{Architecture, CheckpointError, GraspNet, ModelSpec, Precision};

fn images(dir: &std::path::Path, n: usize, objects: usize, seed: u64) -> Vec<TrainImage> {
    generate(dir, &SyntheticSpec { images: n, objects, seed, first_number: 100 }).unwrap();
    let ds = Dataset::open(dir).unwrap();
    ds.samples.iter().map(|s| TrainImage::new(&s.load().unwrap(), CenterSource::Image, true, grasp_core::InputChannels::Rgb).unwrap()).collect()
}

fn tiny() -> TrainConfig {
    TrainConfig {
        spec: ModelSpec { width: 0.25, hidden: 32, ..ModelSpec::default() },
        epochs: 6,
        lr_step_epochs: 4,
        batch_size: 64,
        seed: 3,
        hard_negative_rounds: 0,
        ..TrainConfig::default()
    }
}

/// libtorch's default generator (weight init, dropout) is process-wide: tests that train in
/// parallel threads would draw from each other's stream. Every test that draws from it (a
/// training, a new or loaded network: building one initialises its weights) takes this lock.
static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn lock() -> std::sync::MutexGuard<'static, ()> {
    TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn a_tiny_model_trained_briefly_beats_a_random_scorer_on_unseen_objects() {
    let _g = lock();
    let d = tempfile::tempdir().unwrap();
    let mut train_imgs = images(&d.path().join("train"), 10, 5, 11);
    let val = images(&d.path().join("val"), 4, 4, 99);
    let (net, report) = train(&mut train_imgs, &val, &tiny(), &Default::default(), true);
    assert_eq!(report.epochs.len(), 6);
    assert!(report.epochs.last().unwrap().loss < report.epochs[0].loss, "loss falls: {:?}", report.epochs);
    let set = validation_set(&val, &SamplingConfig::default(), 7);
    let trained = balanced_accuracy(&score_set(&net, &set), &set.labels);
    let mut rng = Rng::new(1);
    let random: Vec<f32> = (0..set.len()).map(|_| rng.f64() as f32).collect();
    let chance = balanced_accuracy(&random, &set.labels);
    assert!(trained > 0.75, "trained balanced accuracy {trained}");
    assert!(trained > chance + 0.2, "trained {trained} vs random {chance}");
}

#[test]
fn save_load_round_trip_gives_identical_scores() {
    let _g = lock();
    let d = tempfile::tempdir().unwrap();
    let mut imgs = images(&d.path().join("data"), 3, 2, 5);
    let cfg = TrainConfig { epochs: 1, ..tiny() };
    let (net, _) = train(&mut imgs, &[], &cfg, &Default::default(), true);
    let path = d.path().join("m.gnet");
    net.save(&path).unwrap();
    let back = GraspNet::load(&path).unwrap();
    assert_eq!(back.meta, net.meta);
    let set = validation_set(&imgs, &SamplingConfig::default(), 1);
    assert_eq!(score_set(&net, &set), score_set(&back, &set), "bit-identical scores after the round trip");
    assert!(GraspNet::load_expecting(&path, &cfg.spec).is_ok());
    let other = ModelSpec { arch: Architecture::Alexnet, ..cfg.spec.clone() };
    match GraspNet::load_expecting(&path, &other) {
        Err(CheckpointError::Architecture { .. }) => {}
        other => panic!("expected an architecture error, got {other:?}"),
    }
}

#[test]
fn corrupt_truncated_and_foreign_files_are_rejected_clearly() {
    let _g = lock();
    let d = tempfile::tempdir().unwrap();
    let net = GraspNet::new(ModelSpec { width: 0.25, ..ModelSpec::default() }, tch::Device::Cpu);
    let path = d.path().join("m.gnet");
    net.save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();

    let flipped = d.path().join("flipped.gnet");
    let mut b = bytes.clone();
    let mid = b.len() / 2;
    b[mid] ^= 0x40;
    std::fs::write(&flipped, &b).unwrap();
    let e = GraspNet::load(&flipped).unwrap_err().to_string();
    assert!(e.contains("flipped.gnet") && e.contains("corrupt") && e.contains("checksum"), "{e}");

    let truncated = d.path().join("truncated.gnet");
    std::fs::write(&truncated, &bytes[..bytes.len() - 100]).unwrap();
    let e = GraspNet::load(&truncated).unwrap_err().to_string();
    assert!(e.contains("corrupt") && e.contains("truncated"), "{e}");

    let foreign = d.path().join("foreign.pt");
    std::fs::write(&foreign, b"PK\x03\x04 a zip file, not ours").unwrap();
    let e = GraspNet::load(&foreign).unwrap_err().to_string();
    assert!(e.contains("not a GraspNet checkpoint"), "{e}");
}

#[test]
fn every_architecture_scores_a_batch() {
    let _g = lock();
    let mut rng = Rng::new(2);
    let patches: Vec<f32> = (0..5 * grasp_core::patch::PATCH_LEN).map(|_| rng.f64() as f32).collect();
    let sizes = vec![0.5f32; 10];
    for arch in [Architecture::FinalS2, Architecture::FinalBlock, Architecture::Alexnet] {
        for size_features in [true, false] {
            let net = GraspNet::new(ModelSpec { arch, size_features, width: 0.5, ..ModelSpec::default() }, tch::Device::Cpu);
            let s = net.score_patches(&patches, &sizes);
            assert_eq!(s.len(), 5);
            assert!(s.iter().all(|p| (0.0..=1.0).contains(p)), "{arch}: {s:?}");
        }
    }
}

#[test]
fn training_is_deterministic_for_a_seed() {
    let _g = lock();
    let d = tempfile::tempdir().unwrap();
    let imgs = || images(&d.path().join("data"), 3, 2, 8);
    let mut a = imgs();
    let cfg = TrainConfig { epochs: 2, ..tiny() };
    let (n1, r1) = train(&mut a, &[], &cfg, &Default::default(), true);
    let mut b = imgs();
    let (n2, r2) = train(&mut b, &[], &cfg, &Default::default(), true);
    let set = validation_set(&a, &SamplingConfig::default(), 1);
    assert_eq!(r1.epochs.iter().map(|e| e.loss).collect::<Vec<_>>(), r2.epochs.iter().map(|e| e.loss).collect::<Vec<_>>());
    assert_eq!(score_set(&n1, &set), score_set(&n2, &set));
    let (n3, _) = train(&mut imgs(), &[], &TrainConfig { seed: 4, ..cfg }, &Default::default(), true);
    assert_ne!(score_set(&n1, &set), score_set(&n3, &set), "another seed trains another net");
}

#[test]
fn hard_negative_mining_adds_only_clear_negatives_and_trains_on() {
    let _g = lock();
    let d = tempfile::tempdir().unwrap();
    let mut imgs = images(&d.path().join("data"), 4, 2, 21);
    let cfg = TrainConfig { epochs: 2, hard_negative_rounds: 1, hard_negative_epochs: 1, hard_negative_min_score: 0.0, ..tiny() };
    let pso = grasp_core::pso::PsoConfig { swarm_size: 16, max_iter: 3, ..Default::default() };
    let (_, report) = train(&mut imgs, &[], &cfg, &pso, true);
    assert_eq!(report.epochs.len(), 3, "2 epochs + 1 after the mining round");
    let mined: usize = imgs.iter().map(|i| i.mined.len()).sum();
    assert_eq!(mined, report.mined_negatives);
    assert!(mined > 0, "with min score 0 the swarm's wrong rectangles are mined");
    assert!(imgs.iter().all(|i| i.mined.iter().all(|g| i.clearly_negative(g))));
    assert!(imgs.iter().all(|i| i.mined.len() <= cfg.hard_negatives_per_image));
}

/// The pipeline's scorer may merge the batches of several frames into one forward pass; the
/// swarm's results stay identical to the in-process detector only if a patch's score does not
/// depend on what else shares its pass, at any precision.
#[test]
fn a_patch_scores_the_same_alone_or_merged_with_other_frames_batches() {
    let _g = lock();
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/graspnet-default.gnet");
    let mut net = GraspNet::load(&model).unwrap();
    let d = tempfile::tempdir().unwrap();
    let imgs = images(d.path(), 2, 2, 5);
    let mut rng = Rng::new(9);
    let mut batch = |img: &TrainImage, n: usize| {
        let grasps: Vec<grasp_core::Grasp> = (0..n)
            .map(|_| {
                grasp_core::Grasp::new(
                    rng.range(40.0, 180.0),
                    rng.range(40.0, 180.0),
                    rng.range(-1.5, 1.5),
                    rng.range(8.0, 30.0),
                    rng.range(20.0, 80.0),
                )
            })
            .collect();
        (grasp_core::patch::cut_patches(&img.frame.image, &grasps), GraspNet::size_features(&grasps))
    };
    let (a, sa) = batch(&imgs[0], 48);
    let (b, sb) = batch(&imgs[1], 37);
    let small: Vec<_> = [1, 5, 15].into_iter().map(|n| batch(&imgs[1], n)).collect();
    // A pool to cut random sub-batches from: a bf16 matrix product gives some of them a last
    // bit of their own (scripts/forward_layers.py).
    let (pool, spool) = batch(&imgs[0], 400);
    let windows: Vec<(usize, usize)> = (0..24)
        .map(|_| {
            let n = 16 + rng.below(300);
            (rng.below(400 - n + 1), n)
        })
        .collect();
    // int8 at scales measured on the pool itself: the shipped model's own calibration may
    // be absent in a model under test.
    let calibration = grasp_model::calibrate::calibrate(&net, &pool, 2).unwrap();
    net.set_int8_calibration(calibration).unwrap();
    for precision in [Precision::F32, Precision::Bf16, Precision::Int8] {
        net.set_precision(precision).unwrap();
        let alone_a = net.score_patches(&a, &sa);
        let alone_b = net.score_patches(&b, &sb);
        let merged = net.score_patches(&[a.clone(), b.clone()].concat(), &[sa.clone(), sb.clone()].concat());
        assert_eq!(merged[..48], alone_a[..], "{precision}: frame A's scores changed when merged");
        assert_eq!(merged[48..], alone_b[..], "{precision}: frame B's scores changed when merged");
        // A tiny pass (a lone re-ranking batch) too: libtorch's f32 kernels change path below 16.
        for (c, sc) in &small {
            let n = sc.len() / 2;
            let alone_c = net.score_patches(c, sc);
            let merged = net.score_patches(&[c.clone(), a.clone()].concat(), &[sc.clone(), sa.clone()].concat());
            assert_eq!(merged[..n], alone_c[..], "{precision}: a pass of {n} patches scored differently alone");
        }
        let all = net.score_patches(&pool, &spool);
        for &(start, n) in &windows {
            let part = net.score_patches(&pool[start * PATCH_LEN..(start + n) * PATCH_LEN], &spool[start * 2..(start + n) * 2]);
            assert_eq!(part[..], all[start..start + n], "{precision}: patches {start}..{} scored alone differ from the whole pool", start + n);
        }
    }
}

#[test]
fn test_time_flips_average_each_patch_with_its_mirror_across_the_long_axis() {
    let _g = lock();
    use grasp_core::patch::{PATCH, PATCH_LEN};
    let mut rng = Rng::new(12);
    let mut frame = grasp_core::RgbImage::new(224, 224);
    for v in frame.data.iter_mut() {
        *v = rng.below(256) as u8;
    }
    let grasps: Vec<grasp_core::Grasp> =
        (0..9).map(|i| grasp_core::Grasp::new(80.0 + 5.0 * i as f64, 100.0, 0.3 * i as f64, 12.0 + i as f64, 40.0)).collect();
    // The shipped model (in the repository): an untrained net scores everything alike.
    let mut net = GraspNet::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/graspnet-default.gnet")).unwrap();
    let mut buf = grasp_model::ScoreBuffers::default();
    let plain = net.score_frames(&[(&frame, &grasps[..])], grasp_model::Cutting::Serial, &mut buf);
    net.set_flip_tta(true);
    let tta = net.score_frames(&[(&frame, &grasps[..])], grasp_model::Cutting::Serial, &mut buf);
    // The mirrors by hand: rows in reverse order, of the patches as this model reads them.
    let mut patches = vec![0f32; grasps.len() * PATCH_LEN];
    grasp_core::patch::cut_patches_into_as(net.meta.spec.input, &frame, &grasps, &mut patches);
    let mirrored: Vec<f32> = patches.chunks_exact(PATCH_LEN).flat_map(|p| p.chunks_exact(PATCH * 3).rev().flatten().copied()).collect();
    let m = net.score_patches(&mirrored, &GraspNet::size_features(&grasps));
    assert_eq!(tta.len(), grasps.len());
    for i in 0..grasps.len() {
        assert!((tta[i] - 0.5 * (plain[i] + m[i])).abs() < 1e-6, "patch {i}: {} vs ({} + {}) / 2", tta[i], plain[i], m[i]);
    }
    assert!(plain.iter().zip(&m).any(|(a, b)| (a - b).abs() > 1e-4), "mirrors score differently from the originals");
}

#[test]
fn an_ensemble_scores_each_patch_as_the_mean_of_its_networks_and_refuses_other_inputs() {
    let _g = lock();
    tch::manual_seed(11);
    let spec = ModelSpec { width: 0.25, hidden: 32, ..ModelSpec::default() };
    let (a, b) = (GraspNet::new(spec.clone(), tch::Device::Cpu), GraspNet::new(spec.clone(), tch::Device::Cpu));
    let mut rng = Rng::new(5);
    let n = 20;
    let patches: Vec<f32> = (0..n * PATCH_LEN).map(|_| rng.f64() as f32).collect();
    let sizes: Vec<f32> = (0..n * 2).map(|_| rng.f64() as f32).collect();
    let (sa, sb) = (a.score_patches(&patches, &sizes), b.score_patches(&patches, &sizes));
    assert_ne!(sa, sb, "two initialisations score differently");
    let mut both = a.try_clone().unwrap();
    both.add_to_ensemble(b.try_clone().unwrap()).unwrap();
    assert_eq!(both.ensemble_size(), 2);
    // A copy for another worker keeps its members.
    let copy = both.try_clone().unwrap();
    for scores in [both.score_patches(&patches, &sizes), copy.score_patches(&patches, &sizes)] {
        for ((s, x), y) in scores.iter().zip(&sa).zip(&sb) {
            assert!((s - 0.5 * (x + y)).abs() < 1e-6, "{s} is not the mean of {x} and {y}");
        }
    }
    let rgb = GraspNet::new(ModelSpec { input: grasp_core::InputChannels::Rgb, ..spec.clone() }, tch::Device::Cpu);
    let rgd = GraspNet::new(ModelSpec { input: grasp_core::InputChannels::Rgd, ..spec }, tch::Device::Cpu);
    let mut mixed = rgb;
    let e = mixed.add_to_ensemble(rgd).expect_err("RGB and RG-D read different patches");
    assert!(e.contains("same patches"), "{e}");
    assert_eq!(mixed.ensemble_size(), 1);
}

#[test]
fn distillation_trains_its_teachers_first_and_keeps_only_the_students_mined_negatives() {
    let _g = lock();
    let d = tempfile::tempdir().unwrap();
    let imgs = || images(&d.path().join("data"), 4, 2, 21);
    let plain = TrainConfig { epochs: 2, hard_negative_rounds: 1, hard_negative_epochs: 1, hard_negative_min_score: 0.0, ..tiny() };
    let pso = grasp_core::pso::PsoConfig { swarm_size: 16, max_iter: 3, ..Default::default() };
    let (alone, _) = train(&mut imgs(), &[], &plain, &pso, true);
    let mut student_imgs = imgs();
    let (student, report) = train(&mut student_imgs, &[], &TrainConfig { distill_teachers: 2, ..plain.clone() }, &pso, true);
    assert_eq!(report.epochs.len(), 3, "the report is the student's");
    let mined: usize = student_imgs.iter().map(|i| i.mined.len()).sum();
    assert_eq!(mined, report.mined_negatives, "the teachers' mined negatives are not left in the images");
    let set = validation_set(&student_imgs, &SamplingConfig::default(), 1);
    // The same seed and draws: only the teachers' targets make the student differ.
    assert_ne!(score_set(&alone, &set), score_set(&student, &set));
}

#[test]
fn distilled_targets_blend_the_own_target_with_the_teachers_mean() {
    let _g = lock();
    let spec = ModelSpec { width: 0.25, hidden: 16, ..ModelSpec::default() };
    let teachers: Vec<GraspNet> = (0..2)
        .map(|k| {
            tch::manual_seed(k);
            GraspNet::new(spec.clone(), tch::Device::Cpu)
        })
        .collect();
    let mut rng = Rng::new(3);
    let n = 5;
    let mut set = grasp_model::data::PatchSet {
        patches: (0..n * PATCH_LEN).map(|_| rng.f64() as f32).collect(),
        sizes: (0..n * 2).map(|_| rng.f64() as f32).collect(),
        labels: vec![1, 0, 1, 0, 0],
        targets: vec![1.0, 0.0, 0.75, 0.0, 0.0],
        images: vec![0; n],
    };
    let (a, b) = (score_set(&teachers[0], &set), score_set(&teachers[1], &set));
    assert_ne!(a, b, "two different teachers");
    let own = set.targets.clone();
    distill_targets(&mut set, &teachers, 0.25);
    for i in 0..n {
        let expected = 0.75 * own[i] + 0.25 * (a[i] + b[i]) / 2.0;
        assert!((set.targets[i] - expected).abs() < 1e-6, "patch {i}: {} against {expected}", set.targets[i]);
    }
    assert_eq!(set.labels, vec![1, 0, 1, 0, 0], "labels stay");
}

#[test]
fn a_refinement_head_learns_to_move_rectangles_onto_the_labels_and_leaves_the_scores_alone() {
    let _g = lock();
    let d = tempfile::tempdir().unwrap();
    let mut train_imgs = images(&d.path().join("train"), 12, 5, 11);
    let val = images(&d.path().join("val"), 4, 4, 99);
    let base = TrainConfig { epochs: 4, ..tiny() };
    let (plain, _) = train(&mut train_imgs, &val, &base, &Default::default(), true);
    let cfg = TrainConfig { spec: ModelSpec { refine: true, ..base.spec.clone() }, ..base };
    let (net, report) = train(&mut train_imgs, &val, &cfg, &Default::default(), true);
    assert!(net.refines() && !plain.refines());
    let set = validation_set(&val, &SamplingConfig::default(), 7);
    assert_eq!(score_set(&net, &set), score_set(&plain, &set), "the head is trained on the frozen classifier");
    let r = report.refine.expect("the head's training is reported");
    assert_eq!(r.losses.len(), cfg.refine.epochs);
    assert!(r.losses.last() < r.losses.first(), "the head's loss falls: {:?}", r.losses);
    // Each training label moved off its place as the swarm's near misses are (fresh draws, not
    // the head's training patches): the head's corrections should lie closer to the ones that
    // bring the rectangles back than no move does. Flipped patches with wrongly mirrored
    // targets would teach it contradictions, and it would not.
    let mut rng = Rng::new(5);
    let (mut head_err, mut still_err) = (0.0, 0.0);
    let mut buf = grasp_model::ScoreBuffers::default();
    for img in &train_imgs {
        for g in &img.positives {
            let mut s = |r: f64| rng.range(-r, r) as f32;
            let m = grasp_core::refine::apply(g, &[s(0.3), s(0.4), s(0.6), s(0.3), s(0.3)]);
            let want = grasp_core::refine::correction(&m, g);
            let mut p = vec![0f32; PATCH_LEN];
            grasp_core::patch::cut_patch_as(img.input, &img.frame.image, &m, &mut p);
            let got = net.correct_patches(&p, &GraspNet::size_features(&[m])).expect("the model has the head")[0];
            head_err += want.iter().zip(got).map(|(w, g)| f64::from((w - g).abs())).sum::<f64>();
            still_err += want.iter().map(|w| f64::from(w.abs())).sum::<f64>();
        }
    }
    assert!(head_err < 0.8 * still_err, "summed correction error: {head_err:.2} with the head, {still_err:.2} without a move");
    assert!(r.val_iou_before.is_some() && r.val_iou_after.is_some(), "measured on the validation images: {r:?}");
    assert!(plain.refine_frame(&val[0].frame.image, &[], 1, &mut buf).is_none(), "no head, no refinement");
    // The head survives a checkpoint.
    let path = d.path().join("r.gnet");
    net.save(&path).unwrap();
    let back = GraspNet::load(&path).unwrap();
    let g = val[0].positives[0];
    assert_eq!(back.refine_frame(&val[0].frame.image, &[g], 1, &mut buf), net.refine_frame(&val[0].frame.image, &[g], 1, &mut buf));
    // Another network's head can refine a model without one, and scores nothing.
    let mut hybrid = plain.try_clone().unwrap();
    assert!(hybrid.set_refiner(plain.try_clone().unwrap()).is_err(), "a refiner needs a head");
    hybrid.set_refiner(back).unwrap();
    assert!(hybrid.refines());
    assert_eq!(hybrid.refine_frame(&val[0].frame.image, &[g], 2, &mut buf), net.refine_frame(&val[0].frame.image, &[g], 2, &mut buf));
    assert_eq!(score_set(&hybrid, &set), score_set(&plain, &set), "the refiner scores nothing");
}

#[test]
fn a_context_model_reads_six_channels_trains_and_scores_in_every_precision() {
    let _g = lock();
    use grasp_core::InputChannels::RgdContext;
    let d = tempfile::tempdir().unwrap();
    generate(&d.path().join("data"), &SyntheticSpec { images: 6, objects: 3, seed: 21, first_number: 100 }).unwrap();
    let ds = Dataset::open(&d.path().join("data")).unwrap();
    let load = |s: &grasp_data::Sample| s.load_rgbd(&Default::default(), true).unwrap();
    let mut imgs: Vec<TrainImage> = ds.samples.iter().map(|s| TrainImage::new(&load(s), CenterSource::Image, true, RgdContext).unwrap()).collect();
    let cfg = TrainConfig { spec: ModelSpec { input: RgdContext, ..tiny().spec }, epochs: 3, ..tiny() };
    let (mut net, report) = train(&mut imgs, &[], &cfg, &Default::default(), true);
    assert!(report.epochs.last().unwrap().loss < report.epochs[0].loss, "loss falls: {:?}", report.epochs);
    let set = validation_set(&imgs, &SamplingConfig::default(), 3);
    assert_eq!(set.patch_len(), 2 * PATCH_LEN, "six channels per pixel");
    let f32_scores = score_set(&net, &set);
    // The context view is read: blanking its channels (3-5 of every pixel) moves the scores.
    let mut blind = set.patches.clone();
    for px in blind.chunks_exact_mut(6) {
        px[3..].fill(0.0);
    }
    let blinded = net.score_patches(&blind, &set.sizes);
    assert!(f32_scores.iter().zip(&blinded).any(|(a, b)| (a - b).abs() > 1e-3), "scores ignore the context view");
    // score_frames cuts the same six-channel patches the training set holds.
    let grasps = &imgs[0].positives;
    let mut buf = grasp_model::ScoreBuffers::default();
    let framed = net.score_frames(&[(&imgs[0].frame.image, &grasps[..])], grasp_model::Cutting::Parallel, &mut buf);
    let mut patches = vec![0f32; grasps.len() * 2 * PATCH_LEN];
    grasp_core::patch::cut_patches_into_as(RgdContext, &imgs[0].frame.image, grasps, &mut patches);
    assert_eq!(framed, net.score_patches(&patches, &GraspNet::size_features(grasps)));
    // Every precision runs the six-channel conv1, close to f32.
    let calibration = grasp_model::calibrate::calibrate(&net, &set.patches, imgs.len()).unwrap();
    net.set_int8_calibration(calibration).unwrap();
    for precision in [Precision::Bf16, Precision::Int8] {
        net.set_precision(precision).unwrap();
        let s = score_set(&net, &set);
        let worst = s.iter().zip(&f32_scores).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        assert!(worst < 0.1, "{precision}: scores differ from f32 by up to {worst}");
    }
    net.set_precision(Precision::F32).unwrap();
    let path = d.path().join("context.gnet");
    net.save(&path).unwrap();
    let back = GraspNet::load(&path).unwrap();
    assert_eq!(back.meta.spec.input, RgdContext);
    assert_eq!(score_set(&back, &set), f32_scores, "bit-identical scores after the round trip");
}
