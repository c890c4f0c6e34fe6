//! k-fold splits with a seed: image-wise (images shuffled), object-wise (all images of an
//! object instance stay in one fold, so a held-out fold shows only unseen objects) and
//! category-wise (all instances of a category, by the object map's name, stay in one fold, so
//! a held-out fold shows only objects of categories never seen in training). Object-wise folds
//! share categories (three sunglasses, two boxes, ...) and flatter the model by ~17 points on
//! new objects; category-wise folds are the honest internal proxy for them.

use crate::dataset::Sample;
use grasp_core::rng::Rng;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SplitKind {
    Image,
    Object,
    Category,
}

impl std::str::FromStr for SplitKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "image" => Ok(SplitKind::Image),
            "object" => Ok(SplitKind::Object),
            "category" => Ok(SplitKind::Category),
            _ => Err(format!("unknown split {s:?}: expected \"image\", \"object\" or \"category\"")),
        }
    }
}

/// Splits sample indices into `k` folds. Object-wise, samples without object info form groups
/// of their own. Groups are dealt largest-first to the currently smallest fold so the folds
/// stay balanced.
pub fn k_folds(samples: &[Sample], k: usize, seed: u64, kind: SplitKind) -> Result<Vec<Vec<usize>>, String> {
    if k < 2 {
        return Err(format!("need at least 2 folds, got {k}"));
    }
    let mut groups: Vec<Vec<usize>> = match kind {
        SplitKind::Image => (0..samples.len()).map(|i| vec![i]).collect(),
        SplitKind::Object | SplitKind::Category => {
            let mut by: std::collections::BTreeMap<String, Vec<usize>> = Default::default();
            for (i, s) in samples.iter().enumerate() {
                let key = match (&s.object, kind) {
                    (None, _) => format!("image:{}", s.id),
                    (Some(o), SplitKind::Category) => format!("category:{}", category_of(&o.name)),
                    (Some(o), _) => format!("object:{}", o.object_id),
                };
                by.entry(key).or_default().push(i);
            }
            by.into_values().collect()
        }
    };
    if groups.len() < k {
        let what = match kind {
            SplitKind::Image => "images",
            SplitKind::Object => "objects",
            SplitKind::Category => "categories",
        };
        return Err(format!("{} {what} cannot fill {k} folds", groups.len()));
    }
    let mut rng = Rng::new(seed);
    rng.shuffle(&mut groups);
    // Stable sort keeps the shuffled order among equal sizes.
    groups.sort_by_key(|g| std::cmp::Reverse(g.len()));
    let mut folds: Vec<Vec<usize>> = vec![Vec::new(); k];
    for g in groups {
        let smallest = (0..k).min_by_key(|&f| folds[f].len()).expect("k >= 2");
        folds[smallest].extend(g);
    }
    for f in &mut folds {
        f.sort_unstable();
    }
    Ok(folds)
}

/// The category of an object map name: case and separators folded, so `Sun_Glasses`,
/// `sun glasses` and `Sun-Glasses` are one category.
pub fn category_of(name: &str) -> String {
    name.chars().filter(|c| c.is_alphanumeric()).flat_map(char::to_lowercase).collect()
}

/// Indices not in fold `i` (the training part).
pub fn complement(folds: &[Vec<usize>], i: usize) -> Vec<usize> {
    let mut v: Vec<usize> = folds.iter().enumerate().filter(|(j, _)| *j != i).flat_map(|(_, f)| f.iter().copied()).collect();
    v.sort_unstable();
    v
}
