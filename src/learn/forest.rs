//! A Random Forest classifier with scikit-learn's default semantics and `predict_proba`
//! (DESIGN.md §7).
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
//! Determinism: tree `i` draws only from the stream (seed, i) of [`super::rng::Rng`], and trees are
//! combined in index order, so the forest is the same whatever the number of threads (rayon).

use std::path::Path;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::rng::Rng;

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

/// One node: a split (`feature < u32::MAX`) or a leaf (its class fractions at `value`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Node {
    feature: u32,
    threshold: f64,
    left: u32,
    right: u32,
    value: u32,
}

const LEAF: u32 = u32::MAX;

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

impl Dataset<'_> {
    fn rows(&self) -> usize {
        self.y.len()
    }
    fn at(&self, row: usize, f: usize) -> f64 {
        self.x[row * self.n_features + f]
    }
}

/// A node still to grow: its rows `all[start..end]`, depth, and the parent's child slot to
/// patch (parent node, is the right child).
type Pending = (usize, usize, usize, Option<(u32, bool)>);

/// Scratch of one tree's growth.
struct Grow<'a> {
    data: Dataset<'a>,
    n_classes: usize,
    cfg: ForestConfig,
    mtry: usize,
    weight: Vec<f64>,
    rng: Rng,
    tree: Tree,
    features: Vec<usize>,
    order: Vec<(f64, u32)>,
}

impl Grow<'_> {
    fn counts(&self, idx: &[u32], out: &mut [f64]) {
        out.iter_mut().for_each(|v| *v = 0.0);
        for &i in idx {
            out[self.data.y[i as usize] as usize] += self.weight[i as usize];
        }
    }

    fn leaf(&mut self, counts: &[f64]) -> u32 {
        let total: f64 = counts.iter().sum();
        let value = (self.tree.values.len() / self.n_classes) as u32;
        self.tree.values.extend(
            counts
                .iter()
                .map(|c| if total > 0.0 { c / total } else { 0.0 }),
        );
        self.tree.nodes.push(Node {
            feature: LEAF,
            threshold: 0.0,
            left: 0,
            right: 0,
            value,
        });
        (self.tree.nodes.len() - 1) as u32
    }

    /// The best split of `idx`: (feature, threshold, rows going left) or `None`.
    fn best_split(&mut self, idx: &[u32], parent: &[f64]) -> Option<(usize, f64)> {
        let k = self.n_classes;
        let d = self.data.n_features;
        let min_leaf = self.cfg.min_samples_leaf.max(1);
        let parent_w: f64 = parent.iter().sum();
        let mut best: Option<(f64, usize, f64)> = None; // (proxy, feature, threshold)
        let mut tried = 0usize;
        // Features in a random order (Fisher–Yates as we go), until `mtry` non-constant ones.
        self.features.clear();
        self.features.extend(0..d);
        let mut left = vec![0.0; k];
        for drawn in 0..d {
            if tried >= self.mtry {
                break;
            }
            let j = drawn + self.rng.below(d - drawn);
            self.features.swap(drawn, j);
            let f = self.features[drawn];
            self.order.clear();
            self.order
                .extend(idx.iter().map(|&i| (self.data.at(i as usize, f), i)));
            self.order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
            let (lo, hi) = (self.order[0].0, self.order[self.order.len() - 1].0);
            if hi <= lo + 1e-7 {
                continue; // constant here: does not count toward mtry
            }
            tried += 1;
            left.iter_mut().for_each(|v| *v = 0.0);
            let mut wl = 0.0;
            let n = self.order.len();
            for p in 1..n {
                let (xv, i) = self.order[p - 1];
                let c = self.data.y[i as usize] as usize;
                let w = self.weight[i as usize];
                left[c] += w;
                wl += w;
                let xn = self.order[p].0;
                if xn <= xv + 1e-7 || p < min_leaf || n - p < min_leaf {
                    continue;
                }
                let wr = parent_w - wl;
                if wl <= 0.0 || wr <= 0.0 {
                    continue;
                }
                let mut sl = 0.0;
                let mut sr = 0.0;
                for (cl, cp) in left.iter().zip(parent) {
                    sl += cl * cl;
                    let cr = cp - cl;
                    sr += cr * cr;
                }
                let proxy = sl / wl + sr / wr;
                if best.is_none_or(|(b, _, _)| proxy > b) {
                    let mut thr = 0.5 * (xv + xn);
                    if thr >= xn || !thr.is_finite() {
                        thr = xv;
                    }
                    best = Some((proxy, f, thr));
                }
            }
        }
        best.map(|(_, f, t)| (f, t))
    }

    fn grow(&mut self, all: &mut [u32]) {
        let k = self.n_classes;
        let mut stack: Vec<Pending> = vec![(0, all.len(), 0, None)];
        let mut counts = vec![0.0; k];
        while let Some((a, b, depth, parent)) = stack.pop() {
            let idx = &all[a..b];
            self.counts(idx, &mut counts);
            let n = b - a;
            let pure = counts.iter().filter(|&&c| c > 0.0).count() <= 1;
            let deep = self.cfg.max_depth.is_some_and(|m| depth >= m);
            let split = if pure
                || deep
                || n < self.cfg.min_samples_split.max(2)
                || n < 2 * self.cfg.min_samples_leaf.max(1)
            {
                None
            } else {
                let parent_counts = counts.clone();
                self.best_split(idx, &parent_counts)
            };
            let node = match split {
                None => self.leaf(&counts.clone()),
                Some((f, thr)) => {
                    let slice = &mut all[a..b];
                    // Partition: rows with x ≤ thr first.
                    let mut m = 0;
                    for p in 0..slice.len() {
                        if self.data.at(slice[p] as usize, f) <= thr {
                            slice.swap(m, p);
                            m += 1;
                        }
                    }
                    self.tree.nodes.push(Node {
                        feature: f as u32,
                        threshold: thr,
                        left: 0,
                        right: 0,
                        value: 0,
                    });
                    let id = (self.tree.nodes.len() - 1) as u32;
                    // Right pushed first so the left subtree is numbered first.
                    stack.push((a + m, b, depth + 1, Some((id, true))));
                    stack.push((a, a + m, depth + 1, Some((id, false))));
                    id
                }
            };
            if let Some((p, right)) = parent {
                let pn = &mut self.tree.nodes[p as usize];
                if right {
                    pn.right = node;
                } else {
                    pn.left = node;
                }
            }
        }
    }
}

impl Forest {
    /// Fit on `data` with `n_classes` classes (rows' classes must be below it).
    pub fn fit(
        data: Dataset<'_>,
        n_classes: usize,
        cfg: &ForestConfig,
    ) -> Result<Self, ForestError> {
        let n = data.rows();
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
        let trees = (0..cfg.n_trees)
            .into_par_iter()
            .map(|t| {
                let mut rng = Rng::new(cfg.seed, t as u64);
                let mut weight = vec![0.0; n];
                if cfg.bootstrap {
                    for _ in 0..n {
                        weight[rng.below(n)] += 1.0;
                    }
                } else {
                    weight.iter_mut().for_each(|w| *w = 1.0);
                }
                let mut rows: Vec<u32> = (0..n as u32)
                    .filter(|&i| weight[i as usize] > 0.0)
                    .collect();
                let mut g = Grow {
                    data,
                    n_classes,
                    cfg: *cfg,
                    mtry,
                    weight,
                    rng,
                    tree: Tree {
                        nodes: Vec::new(),
                        values: Vec::new(),
                    },
                    features: Vec::with_capacity(d),
                    order: Vec::with_capacity(n),
                };
                g.grow(&mut rows);
                g.tree
            })
            .collect();
        Ok(Forest {
            n_features: d,
            n_classes,
            config: *cfg,
            trees,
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

    /// Class probabilities of every row of `x` (row-major), `n_classes` per row.
    pub fn predict_proba(&self, x: &[f64]) -> Result<Vec<f64>, ForestError> {
        let d = self.n_features;
        if !x.len().is_multiple_of(d) {
            return Err(ForestError::Predict(format!(
                "{} values is not a whole number of {d}-feature rows",
                x.len()
            )));
        }
        let k = self.n_classes;
        let n = x.len() / d;
        let mut out = vec![0.0; n * k];
        let scale = 1.0 / self.trees.len() as f64;
        // Rows in blocks of 256, and within a block tree by tree, so each tree's nodes stay in
        // cache while the block's rows walk it.
        const BLOCK: usize = 256;
        out.par_chunks_mut(k * BLOCK)
            .enumerate()
            .for_each(|(chunk, o)| {
                let rows = o.len() / k;
                let base = chunk * BLOCK;
                for t in &self.trees {
                    for r in 0..rows {
                        let row = &x[(base + r) * d..(base + r + 1) * d];
                        let mut i = 0usize;
                        let nd = loop {
                            let nd = t.nodes[i];
                            if nd.feature == LEAF {
                                break nd;
                            }
                            // NaN goes right (it is not ≤ the threshold).
                            i = if row[nd.feature as usize] <= nd.threshold {
                                nd.left
                            } else {
                                nd.right
                            } as usize;
                        };
                        let v = &t.values[nd.value as usize * k..(nd.value as usize + 1) * k];
                        for (p, q) in o[r * k..(r + 1) * k].iter_mut().zip(v) {
                            *p += q;
                        }
                    }
                }
                o.iter_mut().for_each(|p| *p *= scale);
            });
        Ok(out)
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
            let leaves = t.values.len() / f.n_classes;
            let ok = !t.nodes.is_empty()
                && t.values.len() % f.n_classes == 0
                && t.nodes.iter().enumerate().all(|(i, n)| {
                    if n.feature == LEAF {
                        (n.value as usize) < leaves
                    } else {
                        (n.feature as usize) < f.n_features
                            && (n.left as usize) > i
                            && (n.right as usize) > i
                            && (n.left as usize) < t.nodes.len()
                            && (n.right as usize) < t.nodes.len()
                    }
                });
            if !ok {
                return Err(err(format!("tree {ti} is malformed")));
            }
        }
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two noisy classes: inside or outside a circle in the first two of four features.
    fn circle(n: usize, seed: u64) -> (Vec<f64>, Vec<u32>) {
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
        for pr in p.chunks(2) {
            assert!(
                (pr[0] + pr[1] - 1.0).abs() < 1e-9 && pr.iter().all(|v| (0.0..=1.0).contains(v))
            );
        }
        // Uncertain rows exist (near the circle), so the probabilities are not just 0/1.
        assert!(p.chunks(2).any(|pr| pr[1] > 0.2 && pr[1] < 0.8));
    }

    #[test]
    fn the_same_seed_gives_the_same_forest_on_any_number_of_threads() {
        let (x, y) = circle(300, 3);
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
                .install(|| Forest::fit(data, 2, &cfg).unwrap())
        };
        let one = fit_on(1);
        assert_eq!(one, fit_on(2));
        assert_eq!(one, fit_on(3));
        let other = Forest::fit(data, 2, &ForestConfig { seed: 43, ..cfg }).unwrap();
        assert_ne!(one, other);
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
        assert_eq!(f.predict_proba(&x).unwrap(), g.predict_proba(&x).unwrap());
        std::fs::write(&path, "{\"n_features\": 4").unwrap();
        let e = Forest::load(&path).unwrap_err().to_string();
        assert!(
            e.contains("forest.json: not a reachflow forest model"),
            "{e}"
        );
        let mut bad = f.clone();
        bad.trees[0].nodes[0].left = 0;
        if bad.trees[0].nodes[0].feature != LEAF {
            std::fs::write(&path, serde_json::to_string(&bad).unwrap()).unwrap();
            let e = Forest::load(&path).unwrap_err().to_string();
            assert!(e.contains("tree 0 is malformed"), "{e}");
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
        let e = Forest::fit(
            Dataset {
                x: &[],
                n_features: 2,
                y: &[],
            },
            2,
            &ForestConfig::default(),
        );
        assert!(e.is_err());
        // One class only: every leaf says that class.
        let x = [0.0, 1.0, 2.0, 3.0];
        let f = Forest::fit(
            Dataset {
                x: &x,
                n_features: 1,
                y: &[1, 1, 1, 1],
            },
            2,
            &ForestConfig::default(),
        )
        .unwrap();
        assert_eq!(f.predict(&[5.0, -1.0]).unwrap(), [1, 1]);
        // Rows of the wrong width are refused.
        let x2 = [0.0, 1.0, 2.0, 3.0];
        let f2 = Forest::fit(
            Dataset {
                x: &x2,
                n_features: 2,
                y: &[0, 1],
            },
            2,
            &ForestConfig::default(),
        )
        .unwrap();
        let e = f2.predict_proba(&[1.0, 2.0, 3.0]).unwrap_err().to_string();
        assert!(e.contains("not a whole number of 2-feature rows"), "{e}");
    }
}
