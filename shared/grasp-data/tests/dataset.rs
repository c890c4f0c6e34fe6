//! Loader, folds and generator on synthetic data, and the real sample's known anomalies.

use grasp_data::Dataset;
use grasp_data::folds::{SplitKind, complement, k_folds};
use grasp_data::synthetic::{SyntheticSpec, generate};
use std::collections::HashSet;
use std::path::PathBuf;

fn synthetic(images: usize, objects: usize) -> (tempfile::TempDir, Dataset) {
    let dir = tempfile::tempdir().unwrap();
    generate(dir.path(), &SyntheticSpec { images, objects, seed: 3, first_number: 100 }).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    (dir, ds)
}

#[test]
fn synthetic_data_loads_in_the_cornell_layout() {
    let (_d, ds) = synthetic(6, 3);
    assert_eq!(ds.samples.len(), 6);
    assert_eq!(ds.samples[0].id, "pcd0100");
    let s = ds.samples[2].load().unwrap();
    assert_eq!((s.image.width, s.image.height), (640, 480));
    assert!(s.positives.len() >= 3 && s.negatives.len() == 3);
    assert!(s.background.is_some(), "background found through the object map");
    assert_eq!(ds.samples[2].object.as_ref().unwrap().object_id, 3);
    // Files are written as Cornell writes them.
    let raw = std::fs::read_to_string(&ds.samples[0].positives).unwrap();
    assert!(raw.contains(" \r\n"));
}

#[test]
fn numbered_sub_folders_are_scanned() {
    let dir = tempfile::tempdir().unwrap();
    generate(&dir.path().join("01"), &SyntheticSpec { images: 2, objects: 1, seed: 1, first_number: 100 }).unwrap();
    generate(&dir.path().join("02"), &SyntheticSpec { images: 2, objects: 1, seed: 2, first_number: 200 }).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    let ids: Vec<&str> = ds.samples.iter().map(|s| s.id.as_str()).collect();
    assert_eq!(ids, ["pcd0100", "pcd0101", "pcd0200", "pcd0201"]);
    assert!(ds.samples.iter().all(|s| s.load().is_ok()));
}

#[test]
fn malformed_files_name_the_file_and_line() {
    let (_d, ds) = synthetic(2, 1);
    let s = &ds.samples[1];
    std::fs::write(&s.positives, "1 2 \r\n3 4 \r\n5 six \r\n7 8\r\n").unwrap();
    let e = s.load().unwrap_err().to_string();
    assert!(e.contains("pcd0101cpos.txt:3: not a number"), "{e}");
    std::fs::write(&s.image, b"not a png").unwrap();
    let e = s.load().unwrap_err().to_string();
    assert!(e.contains("pcd0101r.png") && e.contains("cannot decode"), "{e}");
    // The other sample is unaffected.
    assert!(ds.samples[0].load().is_ok());
}

#[test]
fn missing_folder_and_empty_folder_are_clear_errors() {
    let e = Dataset::open(std::path::Path::new("/nonexistent/cornell")).unwrap_err().to_string();
    assert!(e.contains("/nonexistent/cornell") && e.contains("does not exist"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let e = Dataset::open(dir.path()).unwrap_err().to_string();
    assert!(e.contains("no Cornell images"), "{e}");
}

#[test]
fn object_folds_never_split_an_object_and_cover_everything() {
    let (_d, ds) = synthetic(20, 7);
    let folds = k_folds(&ds.samples, 5, 9, SplitKind::Object).unwrap();
    let all: Vec<usize> = folds.iter().flatten().copied().collect();
    assert_eq!(all.len(), 20);
    assert_eq!(all.iter().copied().collect::<HashSet<_>>().len(), 20);
    for (i, f) in folds.iter().enumerate() {
        let objs: HashSet<u32> = f.iter().map(|&j| ds.samples[j].object.as_ref().unwrap().object_id).collect();
        let rest: HashSet<u32> = complement(&folds, i).iter().map(|&j| ds.samples[j].object.as_ref().unwrap().object_id).collect();
        assert!(objs.is_disjoint(&rest), "fold {i} shares an object with training");
    }
    assert_eq!(folds, k_folds(&ds.samples, 5, 9, SplitKind::Object).unwrap(), "same seed, same folds");
    let img = k_folds(&ds.samples, 4, 1, SplitKind::Image).unwrap();
    assert!(img.iter().all(|f| f.len() == 5));
    assert_ne!(img, k_folds(&ds.samples, 4, 2, SplitKind::Image).unwrap());
    assert!(k_folds(&ds.samples, 8, 1, SplitKind::Object).is_err(), "7 objects cannot fill 8 folds");
}

/// The real sample beside the repository; a missing sample fails the test, naming the folder.
#[test]
fn category_folds_keep_every_category_out_of_its_training_part() {
    let (d, _) = synthetic(20, 7);
    // Give objects 1-2 and 3-5 shared categories (spelled differently), as Cornell has three
    // sunglasses and two boxes; 6 and 7 stay alone.
    let meta = d.path().join("meta/cgd_objects.txt");
    let text = std::fs::read_to_string(&meta).unwrap();
    let renamed: String = text
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            let name = match f[1] {
                "1" => "Sun_Glasses",
                "2" => "sun-glasses",
                "3" | "4" | "5" => "Box",
                _ => f[2],
            };
            format!("{} {} {name} {}\n", f[0], f[1], f[3])
        })
        .collect();
    std::fs::write(&meta, renamed).unwrap();
    let ds = Dataset::open(d.path()).unwrap();
    let category = |j: usize| grasp_data::folds::category_of(&ds.samples[j].object.as_ref().unwrap().name);
    let folds = k_folds(&ds.samples, 4, 3, SplitKind::Category).unwrap();
    assert_eq!(folds.iter().map(Vec::len).sum::<usize>(), 20);
    for (i, f) in folds.iter().enumerate() {
        let cats: HashSet<String> = f.iter().map(|&j| category(j)).collect();
        let rest: HashSet<String> = complement(&folds, i).iter().map(|&j| category(j)).collect();
        assert!(cats.is_disjoint(&rest), "fold {i} shares a category with training: {cats:?} / {rest:?}");
    }
    assert_eq!(category(0), category(1), "Sun_Glasses and sun-glasses are one category");
    let e = k_folds(&ds.samples, 5, 3, SplitKind::Category).unwrap_err();
    assert!(e.contains("4 categories cannot fill 5 folds"), "{e}");
}

fn cornell_sample() -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/datasets/cornell-sample");
    assert!(p.is_dir(), "{} is missing: this test needs the Cornell sample handed to the project", p.display());
    p
}

#[test]
fn real_cornell_sample_anomalies() {
    let ds = Dataset::open(&cornell_sample()).unwrap();
    assert_eq!(ds.samples.len(), 66);
    let load = |id: &str| ds.get(id).unwrap().load().unwrap();
    assert_eq!(load("pcd0165").positives.len(), 2, "the NaN rectangle is dropped");
    assert_eq!(load("pcd0132").positives.len(), 3);
    assert!(load("pcd0154").negatives.is_empty(), "empty cneg accepted");
    let s = load("pcd0100");
    assert_eq!((s.positives.len(), s.negatives.len()), (4, 3));
    assert!(s.background.is_some());
    let objects: HashSet<u32> = ds.samples.iter().map(|s| s.object.as_ref().unwrap().object_id).collect();
    assert_eq!(objects.len(), 17);
    // Depth for every image: metres, registered to the 640x480 RGB image, holes inpainted.
    assert!(ds.samples.iter().all(|s| s.depth.is_some()), "every sample image has its d.tiff");
    let d = ds.get("pcd0100").unwrap().load_depth().unwrap();
    assert_eq!((d.width, d.height), (640, 480));
    assert!(d.data.iter().all(|&v| (0.02..2.5).contains(&v)), "depth in metres without holes");
    let (lo, hi) = d.data.iter().fold((f32::MAX, 0f32), |(l, h), &v| (l.min(v), h.max(v)));
    assert!(hi - lo > 0.05, "the object stands out of the table: {lo}..{hi}");
}
