//! A Random Forest classifier with scikit-learn's default semantics and `predict_proba`
//! (docs/design.md §7).
//!
//! smartcore 0.7's forest has no class probabilities, which uncertainty sampling needs, so the
//! forest is written here, following `sklearn.ensemble.RandomForestClassifier` with its defaults:
//! 100 trees; each tree grown on a bootstrap sample of n rows drawn with replacement (as
//! scikit-learn does, through per-row weights = draw counts); Gini impurity; unlimited depth,
//! `min_samples_split` 2 and `min_samples_leaf` 1 counted in distinct rows; at each node features
//! are drawn at random without replacement until ⌊√d⌋ non-constant ones have been tried; the best
//! split maximises the weighted impurity decrease (the first best wins), with the threshold at the
//! midpoint of two consecutive distinct values; a leaf holds its weighted class fractions, and
//! `predict_proba` is the mean of the trees' leaf fractions.
//!
//! Like scikit-learn, the forest works on `f32` features: inputs are rounded to `f32` (values that
//! become equal are one value), two values closer than 1e-7 are not split apart, and thresholds
//! are `f32` midpoints, chosen so that a training row goes left exactly when its rank is at most
//! the split's.
//!
//! Determinism: tree `i` draws only from the stream (seed, i) of [`super::rng::Rng`], and every
//! row's probabilities are summed the same way by every walk: over four fixed blocks of
//! consecutive trees, each in index order, then the blocks in order (the blocks are the tasks
//! of the pool walk; the row walk sums alike). So the forest and its predictions are the same
//! bit for bit whatever the number of threads (rayon).
//!
//! This file holds the public types, [`Forest::fit`], the prediction entry points and the JSON
//! model file. The work is done in:
//! - `prepared`: the training set ranked once per fit, and a pool prepared for prediction
//!   ([`Prepared`]: build it once, score it every round).
//! - `grow`: growing one tree, with its AVX2 and AVX-512 kernels in `grow_avx2` and
//!   `grow_avx512`.
//! - `walk`: pushing rows down the trees and summing their leaves, on the group steps of
//!   `group_ops`.
//! - `quick`: a frame's few rows of a two-class forest with small trees, scored QuickScorer's
//!   way (the same bits as the walks).
//! - `onnx`: the forest as an ONNX-ML model ([`Forest::to_onnx`]).

use std::path::Path;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use self::grow::grow_tree;
pub use self::prepared::Prepared;
use self::prepared::Ranked;
use self::quick::Quick;

mod group_ops;
mod grow;
mod grow_avx2;
mod grow_avx512;
mod onnx;
mod prepared;
mod quick;
mod walk;

/// What can go wrong fitting or loading a forest.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ForestError {
    /// The training data is unusable.
    #[error("cannot fit a forest: {0}")]
    Data(String),
    /// Prediction input does not match the model.
    #[error("cannot predict: {0}")]
    Predict(String),
    /// A model file could not be read or written.
    #[error("{path}: {what}")]
    File {
        /// The file.
        path: String,
        /// What went wrong.
        what: String,
    },
}

/// How many features each split considers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum MaxFeatures {
    /// ⌊√d⌋ (at least 1): scikit-learn's default for classifiers.
    Sqrt,
    /// All d features.
    All,
    /// A fixed number (clamped to 1..=d).
    Count(usize),
}

/// Forest settings (defaults: scikit-learn's).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ForestConfig {
    /// Number of trees.
    pub n_trees: usize,
    /// Features tried per split.
    pub max_features: MaxFeatures,
    /// A node with fewer distinct rows is a leaf.
    pub min_samples_split: usize,
    /// Each child keeps at least this many distinct rows.
    pub min_samples_leaf: usize,
    /// Depth limit (`None`: unlimited).
    pub max_depth: Option<usize>,
    /// Grow each tree on a bootstrap sample (else on all rows).
    pub bootstrap: bool,
    /// The seed: tree i draws from stream (seed, i).
    pub seed: u64,
}

impl Default for ForestConfig {
    fn default() -> Self {
        ForestConfig {
            n_trees: 100,
            max_features: MaxFeatures::Sqrt,
            min_samples_split: 2,
            min_samples_leaf: 1,
            max_depth: None,
            bootstrap: true,
            seed: 0,
        }
    }
}

/// `Node::feature` of a leaf.
const LEAF: u32 = u32::MAX;

/// One node, in depth-first order (a split's left child is the node after it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Node {
    /// The split's feature, or [`LEAF`].
    feature: u32,
    /// Rows with `x[feature] <= threshold` go left (NaN goes right).
    threshold: f32,
    /// A split's right child; a leaf's index into [`Tree::values`] (in units of `n_classes`).
    next: u32,
}

/// At most this many rows are predicted row by row (see [`Forest::predict_proba`]).
const SMALL_BATCH: usize = 64;

/// One fitted tree.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Tree {
    nodes: Vec<Node>,
    /// Leaf class fractions, `n_classes` per leaf.
    values: Vec<f64>,
}

/// A fitted forest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Forest {
    n_features: usize,
    n_classes: usize,
    config: ForestConfig,
    trees: Vec<Tree>,
    /// The QuickScorer layout for a frame's few rows, made on first use.
    #[serde(skip)]
    quick: QuickCache,
}

/// A forest's [`Quick`] layout (`None`: it does not fit one), made once on first use. Not part
/// of the model: a clone starts without it and any two compare equal.
#[derive(Default)]
struct QuickCache(std::sync::OnceLock<Option<Quick>>);

impl Clone for QuickCache {
    fn clone(&self) -> Self {
        QuickCache::default()
    }
}

impl PartialEq for QuickCache {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl std::fmt::Debug for QuickCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("QuickCache")
    }
}

/// Training rows: `x` row-major with `n_features` columns, `y` class indices.
#[derive(Debug, Clone, Copy)]
pub struct Dataset<'a> {
    /// Feature values, row-major.
    pub x: &'a [f64],
    /// Number of columns.
    pub n_features: usize,
    /// Class of each row, 0..n_classes.
    pub y: &'a [u32],
}

impl Forest {
    /// Fit on `data` with `n_classes` classes (rows' classes must be below it).
    pub fn fit(
        data: Dataset<'_>,
        n_classes: usize,
        cfg: &ForestConfig,
    ) -> Result<Self, ForestError> {
        let n = data.y.len();
        let d = data.n_features;
        let bad = |m: String| Err(ForestError::Data(m));
        if n == 0 || d == 0 {
            return bad(format!(
                "{n} rows × {d} features; at least one of each is needed"
            ));
        }
        if data.x.len() != n * d {
            return bad(format!(
                "{} feature values for {n} rows × {d} features",
                data.x.len()
            ));
        }
        if n > u32::MAX as usize {
            return bad(format!("{n} rows; at most {} are supported", u32::MAX));
        }
        if let Some(p) = data.x.iter().position(|v| !v.is_finite()) {
            return bad(format!(
                "row {}, feature {} is {} (features must be finite)",
                p / d,
                p % d,
                data.x[p]
            ));
        }
        if n_classes < 1 || data.y.iter().any(|&c| c as usize >= n_classes) {
            return bad(format!("classes must be below {n_classes}"));
        }
        if cfg.n_trees == 0 {
            return bad("n_trees must be at least 1".into());
        }
        let mtry = match cfg.max_features {
            MaxFeatures::Sqrt => ((d as f64).sqrt() as usize).max(1),
            MaxFeatures::All => d,
            MaxFeatures::Count(c) => c.clamp(1, d),
        };
        let ranked = Ranked::new(data);
        let trees = (0..cfg.n_trees)
            .into_par_iter()
            .map(|t| grow_tree(&ranked, n_classes, cfg, mtry, t))
            .collect();
        Ok(Forest {
            n_features: d,
            n_classes,
            config: *cfg,
            trees,
            quick: QuickCache::default(),
        })
    }

    /// Number of features the forest was fitted on.
    pub fn n_features(&self) -> usize {
        self.n_features
    }

    /// Number of classes.
    pub fn n_classes(&self) -> usize {
        self.n_classes
    }

    /// The number of rows of `x` (row-major), or why it is not whole rows of the forest's
    /// features.
    fn row_count(&self, x: &[f64]) -> Result<usize, ForestError> {
        if !x.len().is_multiple_of(self.n_features) {
            return Err(ForestError::Predict(format!(
                "{} values is not a whole number of {}-feature rows",
                x.len(),
                self.n_features
            )));
        }
        Ok(x.len() / self.n_features)
    }

    /// Class probabilities of every row of `x` (row-major), `n_classes` per row.
    pub fn predict_proba(&self, x: &[f64]) -> Result<Vec<f64>, ForestError> {
        let n = self.row_count(x)?;
        if n <= SMALL_BATCH {
            if self.votes_counted()
                && let Some(q) = self.quick.0.get_or_init(|| Quick::new(self))
            {
                return Ok(q.predict_proba(x, self.n_features, self.tree_block()));
            }
            return Ok(self.predict_proba_rows(x));
        }
        self.predict_proba_prepared(&Prepared::new(x, self.n_features)?)
    }

    /// [`Forest::predict_proba`] by the plain walk, one row and one node at a time, for any
    /// number of rows: the reference the faster walks are tested and benchmarked against (the
    /// same bits).
    pub fn predict_proba_row_by_row(&self, x: &[f64]) -> Result<Vec<f64>, ForestError> {
        self.row_count(x)?;
        Ok(self.predict_proba_rows(x))
    }

    /// The most probable class of each row (ties: the lower class).
    pub fn predict(&self, x: &[f64]) -> Result<Vec<u32>, ForestError> {
        let k = self.n_classes;
        Ok(self
            .predict_proba(x)?
            .chunks(k)
            .map(|p| {
                let mut best = 0;
                for c in 1..k {
                    if p[c] > p[best] {
                        best = c;
                    }
                }
                best as u32
            })
            .collect())
    }

    /// Write the model as JSON.
    pub fn save(&self, path: &Path) -> Result<(), ForestError> {
        let err = |what: String| ForestError::File {
            path: path.display().to_string(),
            what,
        };
        let text = serde_json::to_string(self).map_err(|e| err(e.to_string()))?;
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, text).map_err(|e| err(e.to_string()))?;
        std::fs::rename(&tmp, path).map_err(|e| err(e.to_string()))
    }

    /// Read a model written by [`Forest::save`], checking that its trees are well formed.
    pub fn load(path: &Path) -> Result<Self, ForestError> {
        let err = |what: String| ForestError::File {
            path: path.display().to_string(),
            what,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        let f: Forest = serde_json::from_str(&text)
            .map_err(|e| err(format!("not a reachflow forest model: {e}")))?;
        if f.trees.is_empty() || f.n_classes == 0 || f.n_features == 0 {
            return Err(err("the model has no trees, classes or features".into()));
        }
        for (ti, t) in f.trees.iter().enumerate() {
            if !t.well_formed(f.n_features, f.n_classes) {
                return Err(err(format!("tree {ti} is malformed")));
            }
            // Leaves hold class fractions: each in [0, 1], adding up to 1.
            if let Some(leaf) = t.values.chunks(f.n_classes).position(|v| {
                let sum: f64 = v.iter().sum();
                v.iter().any(|&x| !(0.0..=1.0).contains(&x)) || (sum - 1.0).abs() > 1e-3
            }) {
                return Err(err(format!(
                    "tree {ti}, leaf {leaf}: its values are not class fractions (each in [0, 1], \
                     adding up to 1)"
                )));
            }
        }
        Ok(f)
    }
}

impl Tree {
    /// Whether prediction can walk this tree without going out of bounds or looping: every
    /// split's children come after it, every leaf's values exist.
    fn well_formed(&self, n_features: usize, n_classes: usize) -> bool {
        let len = self.nodes.len();
        let leaves = self.values.len() / n_classes;
        len > 0
            && len <= u32::MAX as usize
            && self.values.len().is_multiple_of(n_classes)
            && self.nodes.iter().enumerate().all(|(i, n)| {
                if n.feature == LEAF {
                    (n.next as usize) < leaves
                } else {
                    (n.feature as usize) < n_features
                        && i + 1 < len
                        && (n.next as usize) > i + 1
                        && (n.next as usize) < len
                }
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::rng::Rng;

    /// Two noisy classes: inside or outside a circle in the first two of four features.
    pub(super) fn circle(n: usize, seed: u64) -> (Vec<f64>, Vec<u32>) {
        let mut r = Rng::new(seed, 99);
        let mut x = Vec::with_capacity(n * 4);
        let mut y = Vec::with_capacity(n);
        for _ in 0..n {
            let a = r.unit() * 2.0 - 1.0;
            let b = r.unit() * 2.0 - 1.0;
            x.extend([a, b, r.unit(), r.unit()]);
            let inside = a * a + b * b < 0.5;
            let flip = r.unit() < 0.03;
            y.push((inside ^ flip) as u32);
        }
        (x, y)
    }

    fn accuracy(f: &Forest, x: &[f64], y: &[u32]) -> f64 {
        let p = f.predict(x).unwrap();
        p.iter().zip(y).filter(|(a, b)| a == b).count() as f64 / y.len() as f64
    }

    /// The textbook prediction, one row and one node at a time, in `f64` sums over the trees.
    pub(super) fn row_by_row(f: &Forest, x: &[f64]) -> Vec<f64> {
        let (d, k) = (f.n_features, f.n_classes);
        let mut out = vec![0.0; x.len() / d * k];
        for (row, o) in x.chunks(d).zip(out.chunks_mut(k)) {
            for t in &f.trees {
                let mut at = 0;
                while t.nodes[at].feature != LEAF {
                    let nd = t.nodes[at];
                    at = if (row[nd.feature as usize] as f32) <= nd.threshold {
                        at + 1
                    } else {
                        nd.next as usize
                    };
                }
                let leaf = t.nodes[at].next as usize;
                for (c, o) in o.iter_mut().enumerate() {
                    *o += t.values[leaf * k + c];
                }
            }
            o.iter_mut().for_each(|p| *p /= f.trees.len() as f64);
        }
        out
    }

    #[test]
    fn learns_a_noisy_circle_and_probabilities_sum_to_one() {
        let (x, y) = circle(800, 1);
        let (xt, yt) = circle(2000, 2);
        let data = Dataset {
            x: &x,
            n_features: 4,
            y: &y,
        };
        let f = Forest::fit(data, 2, &ForestConfig::default()).unwrap();
        let acc = accuracy(&f, &xt, &yt);
        assert!(acc > 0.88, "test accuracy {acc}");
        // Fully grown trees on bootstrap samples fit the training rows almost perfectly.
        assert!(accuracy(&f, &x, &y) > 0.97);
        let p = f.predict_proba(&xt).unwrap();
        assert_eq!(p.len(), 2 * 2000);
        for pr in p.chunks(2) {
            assert!(
                (pr[0] + pr[1] - 1.0).abs() < 1e-9 && pr.iter().all(|v| (0.0..=1.0).contains(v))
            );
        }
        // Uncertain rows exist (near the circle), so the probabilities are not just 0/1.
        assert!(p.chunks(2).any(|pr| pr[1] > 0.2 && pr[1] < 0.8));
    }

    #[test]
    fn three_classes_get_probabilities_per_class() {
        // Class = which third of the circle the angle of (a, b) falls in.
        let make = |n: usize, seed: u64| {
            let mut r = Rng::new(seed, 7);
            let mut x = Vec::new();
            let mut y = Vec::new();
            for _ in 0..n {
                let (a, b) = (r.unit() * 2.0 - 1.0, r.unit() * 2.0 - 1.0);
                x.extend([a, b, r.unit()]);
                let angle = b.atan2(a) + std::f64::consts::PI;
                y.push(((angle / (2.0 * std::f64::consts::PI / 3.0)) as u32).min(2));
            }
            (x, y)
        };
        let (x, y) = make(600, 1);
        let (xt, yt) = make(1000, 2);
        let data = Dataset {
            x: &x,
            n_features: 3,
            y: &y,
        };
        let f = Forest::fit(data, 3, &ForestConfig::default()).unwrap();
        assert_eq!((f.n_features(), f.n_classes()), (3, 3));
        assert!(accuracy(&f, &xt, &yt) > 0.9);
        let p = f.predict_proba(&xt).unwrap();
        let want = row_by_row(&f, &xt);
        for (g, w) in p.chunks(3).zip(want.chunks(3)) {
            assert!((g.iter().sum::<f64>() - 1.0).abs() < 1e-9);
            assert!(g.iter().zip(w).all(|(a, b)| (a - b).abs() < 1e-12));
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_forest_on_any_number_of_threads() {
        let (x, y) = circle(300, 3);
        let (pool, _) = circle(5000, 4);
        let data = Dataset {
            x: &x,
            n_features: 4,
            y: &y,
        };
        let cfg = ForestConfig {
            n_trees: 20,
            seed: 42,
            ..ForestConfig::default()
        };
        let fit_on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| {
                    let f = Forest::fit(data, 2, &cfg).unwrap();
                    let p = f.predict_proba(&pool).unwrap();
                    (f, p)
                })
        };
        let one = fit_on(1);
        for threads in [2, 3] {
            let other = fit_on(threads);
            assert!(one.0 == other.0, "{threads} threads: another forest");
            assert!(one.1 == other.1, "{threads} threads: other probabilities");
        }
        let other = Forest::fit(data, 2, &ForestConfig { seed: 43, ..cfg }).unwrap();
        assert_ne!(one.0, other);
    }

    #[test]
    fn a_saved_model_loads_and_predicts_the_same() {
        let (x, y) = circle(200, 4);
        let data = Dataset {
            x: &x,
            n_features: 4,
            y: &y,
        };
        let f = Forest::fit(
            data,
            2,
            &ForestConfig {
                n_trees: 10,
                ..Default::default()
            },
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("forest.json");
        f.save(&path).unwrap();
        let g = Forest::load(&path).unwrap();
        assert_eq!(f, g);
        assert_eq!(f.predict_proba(&x).unwrap(), g.predict_proba(&x).unwrap());
    }

    #[test]
    fn a_corrupt_model_file_is_an_error_not_a_panic() {
        let (x, y) = circle(200, 4);
        let data = Dataset {
            x: &x,
            n_features: 4,
            y: &y,
        };
        let cfg = ForestConfig {
            n_trees: 3,
            ..Default::default()
        };
        let f = Forest::fit(data, 2, &cfg).unwrap();
        assert_ne!(f.trees[0].nodes[0].feature, LEAF);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("forest.json");
        let load_err = |text: String| {
            std::fs::write(&path, text).unwrap();
            Forest::load(&path).unwrap_err().to_string()
        };
        let e = load_err("{\"n_features\": 4".into());
        assert!(
            e.contains("forest.json: not a reachflow forest model"),
            "{e}"
        );
        let e = Forest::load(&dir.path().join("missing.json")).unwrap_err();
        assert!(e.to_string().contains("missing.json"), "{e}");
        let broken: [fn(&mut Forest); 5] = [
            |f| f.trees[0].nodes[0].next = 0, // a loop back to the root
            |f| f.trees[0].nodes[0].next = u32::MAX - 1, // past the end
            |f| f.trees[0].nodes[0].feature = 4, // no such feature
            |f| f.trees[1].values.truncate(3), // leaves without values
            |f| {
                let last = f.trees[2].nodes.len() - 1;
                f.trees[2].nodes[last].next = 10_000 // a leaf without values
            },
        ];
        for (i, breaks) in broken.iter().enumerate() {
            let mut bad = f.clone();
            breaks(&mut bad);
            let e = load_err(serde_json::to_string(&bad).unwrap());
            assert!(e.contains("is malformed"), "case {i}: {e}");
        }
        let mut empty = f.clone();
        empty.trees.clear();
        let e = load_err(serde_json::to_string(&empty).unwrap());
        assert!(e.contains("no trees"), "{e}");
        // Leaf values that are not class fractions would give p_reachable outside [0, 1].
        for v in [-1e28, 1e38, 0.7] {
            let mut bad = f.clone();
            bad.trees[1].values[0] = v;
            let e = load_err(serde_json::to_string(&bad).unwrap());
            assert!(
                e.contains("tree 1, leaf 0") && e.contains("class fractions"),
                "{v}: {e}"
            );
        }
    }

    #[test]
    fn bad_training_data_is_an_error_not_a_panic() {
        let x = [0.0, 1.0, f64::NAN, 2.0];
        let y = [0, 1];
        let e = Forest::fit(
            Dataset {
                x: &x,
                n_features: 2,
                y: &y,
            },
            2,
            &ForestConfig::default(),
        )
        .unwrap_err();
        assert_eq!(
            e,
            ForestError::Data("row 1, feature 0 is NaN (features must be finite)".into())
        );
        let fit = |x: &[f64], d: usize, y: &[u32], k: usize| {
            Forest::fit(
                Dataset {
                    x,
                    n_features: d,
                    y,
                },
                k,
                &ForestConfig::default(),
            )
        };
        assert!(fit(&[], 2, &[], 2).is_err());
        let e = fit(&[0.0, 1.0, 2.0], 2, &[0, 1], 2).unwrap_err();
        assert!(e.to_string().contains("3 feature values for 2 rows"), "{e}");
        let e = fit(&[0.0, 1.0], 1, &[0, 2], 2).unwrap_err();
        assert!(e.to_string().contains("classes must be below 2"), "{e}");
        let e = Forest::fit(
            Dataset {
                x: &[0.0],
                n_features: 1,
                y: &[0],
            },
            2,
            &ForestConfig {
                n_trees: 0,
                ..Default::default()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("n_trees"), "{e}");
        // One class only: every leaf says that class.
        let f = fit(&[0.0, 1.0, 2.0, 3.0], 1, &[1, 1, 1, 1], 2).unwrap();
        assert_eq!(f.predict(&[5.0, -1.0]).unwrap(), [1, 1]);
        // Constant features: a single leaf per tree, the class fractions of the sample.
        let f = fit(&[0.5; 6], 2, &[0, 1, 1], 2).unwrap();
        assert!(f.trees.iter().all(|t| t.nodes.len() == 1));
        // Rows of the wrong width are refused.
        let f2 = fit(&[0.0, 1.0, 2.0, 3.0], 2, &[0, 1], 2).unwrap();
        let e = f2.predict_proba(&[1.0, 2.0, 3.0]).unwrap_err().to_string();
        assert!(e.contains("not a whole number of 2-feature rows"), "{e}");
        let p = Prepared::new(&[1.0, 2.0, 3.0], 3).unwrap();
        let e = f2.predict_proba_prepared(&p).unwrap_err().to_string();
        assert!(e.contains("the pool has 3 features, the forest 2"), "{e}");
        assert!(Prepared::new(&[1.0], 0).is_err());
        // An empty pool has no probabilities.
        assert!(f2.predict_proba(&[]).unwrap().is_empty());
    }
}
