//! A frame's few rows scored QuickScorer's way (Lucchese et al., SIGIR 2015): no walk down the
//! trees, so no branch on the data at every node.
//!
//! A tree's leaves are numbered left to right (bit 0: its leftmost leaf). A row's test at a
//! split is false when its value is not ≤ the threshold (NaN included), and then none of the
//! split's left-subtree leaves can be the row's leaf. For every feature, the forest's splits on
//! it are kept sorted by threshold, each with the bit mask of the leaves it removes. A row starts
//! with every leaf of every tree possible, and for each feature clears, tree by tree, the masks
//! of the splits whose thresholds are below its value: a run from the start of the sorted list,
//! found by a binary search. The row's leaf in a tree is then its leftmost leaf still
//! possible. Memory is read in order and each tree's state is one `u64`, so the forest (trees of
//! at most 64 leaves, as the paper's filter model is) is scored without walking it.
//!
//! The leaves are summed as the row walk (`walk.rs`) sums them, in tree order over the same
//! blocks with the pure class-1 leaves as whole votes, so the probabilities are the same bits
//! (tested).

use super::{Forest, LEAF};

/// A split, in its feature's list.
#[derive(Debug, Clone, Copy)]
struct Split {
    threshold: f32,
    tree: u32,
    /// The leaves still possible when the test is false: every leaf but the left subtree's.
    keep: u64,
}

/// What a false test does: clear all but `keep` of tree `tree`'s possible leaves.
#[derive(Debug, Clone, Copy)]
struct Clear {
    tree: u32,
    keep: u64,
}

/// A two-class forest of trees with at most 64 leaves, laid out for QuickScorer.
#[derive(Debug, Clone)]
pub(super) struct Quick {
    /// `thresholds[starts[f]..starts[f + 1]]`: the thresholds of the splits on feature `f`,
    /// ascending, and `clears[..]` at the same places what each split's false test clears.
    thresholds: Vec<f32>,
    clears: Vec<Clear>,
    starts: Vec<usize>,
    /// `values[leaf_starts[t] + j]`: p(class 1) of tree `t`'s leaf `j` (left to right).
    values: Vec<f64>,
    leaf_starts: Vec<usize>,
}

impl Quick {
    /// The layout of `f` (two classes), or `None` when a tree has more than 64 leaves.
    pub(super) fn new(f: &Forest) -> Option<Self> {
        let mut per_feature: Vec<Vec<Split>> = vec![Vec::new(); f.n_features];
        let mut values = Vec::new();
        let mut leaf_starts = Vec::with_capacity(f.trees.len());
        for (ti, t) in f.trees.iter().enumerate() {
            leaf_starts.push(values.len());
            // Leaves in node order are leaves left to right (nodes are depth-first, a split's
            // left child right after it).
            let mut number = vec![0u32; t.nodes.len()];
            let mut leaves = 0u32;
            for (i, n) in t.nodes.iter().enumerate() {
                if n.feature == LEAF {
                    number[i] = leaves;
                    leaves += 1;
                    values.push(t.values[2 * n.next as usize + 1]);
                }
            }
            if leaves > 64 {
                return None;
            }
            // Each node's leaves: the range [first, end), filled from the end (children come
            // after their parent).
            let mut range = vec![(0u32, 0u32); t.nodes.len()];
            for (i, n) in t.nodes.iter().enumerate().rev() {
                range[i] = if n.feature == LEAF {
                    (number[i], number[i] + 1)
                } else {
                    (range[i + 1].0, range[n.next as usize].1)
                };
            }
            for (i, n) in t.nodes.iter().enumerate() {
                if n.feature != LEAF {
                    let (first, end) = range[i + 1];
                    let left = bits(first, end);
                    per_feature[n.feature as usize].push(Split {
                        threshold: n.threshold,
                        tree: ti as u32,
                        keep: !left,
                    });
                }
            }
        }
        let (mut thresholds, mut clears) = (Vec::new(), Vec::new());
        let mut starts = vec![0];
        for mut s in per_feature {
            // Thresholds are finite (fitted midpoints); the sort is by value, ties by tree.
            s.sort_by(|a, b| a.threshold.total_cmp(&b.threshold));
            thresholds.extend(s.iter().map(|s| s.threshold));
            clears.extend(s.iter().map(|s| Clear {
                tree: s.tree,
                keep: s.keep,
            }));
            starts.push(thresholds.len());
        }
        Some(Quick {
            thresholds,
            clears,
            starts,
            values,
            leaf_starts,
        })
    }

    /// Class probabilities (two per row) of the rows of `x` (row-major, `d` features), summed as
    /// [`Forest::predict_proba_rows`] sums them; `tree_block` trees a block.
    pub(super) fn predict_proba(&self, x: &[f64], d: usize, tree_block: usize) -> Vec<f64> {
        let n_trees = self.leaf_starts.len();
        let scale = 1.0 / n_trees as f64;
        let mut possible = vec![u64::MAX; n_trees];
        let mut out = Vec::with_capacity(x.len() / d * 2);
        for row in x.chunks(d) {
            possible.fill(u64::MAX);
            for (f, &v) in row.iter().enumerate() {
                // The forest compares f32 values, as it was fitted; NaN is ≤ nothing.
                let v = v as f32;
                let (start, end) = (self.starts[f], self.starts[f + 1]);
                // The false tests: the thresholds below v, a prefix of the sorted list.
                let false_tests =
                    self.thresholds[start..end].partition_point(|&t| v > t || v.is_nan());
                for c in &self.clears[start..start + false_tests] {
                    possible[c.tree as usize] &= c.keep;
                }
            }
            let (mut acc, mut block, mut votes) = (0.0f64, 0.0f64, 0u32);
            for (t, p) in possible.iter().enumerate() {
                if t > 0 && t % tree_block == 0 {
                    acc += std::mem::take(&mut block);
                }
                let v = self.values[self.leaf_starts[t] + p.trailing_zeros() as usize];
                if v == 1.0 {
                    votes += 1;
                } else if v != 0.0 {
                    block += v;
                }
            }
            let p1 = (acc + block + votes as f64) * scale;
            out.push(1.0 - p1);
            out.push(p1);
        }
        out
    }
}

/// The bits `first..end` of a `u64` (`end` ≤ 64).
fn bits(first: u32, end: u32) -> u64 {
    let upto = |n: u32| if n >= 64 { u64::MAX } else { (1u64 << n) - 1 };
    upto(end) & !upto(first)
}

#[cfg(test)]
mod tests {
    use crate::learn::forest::tests::circle;
    use crate::learn::forest::{Dataset, Forest, ForestConfig, SMALL_BATCH};

    #[test]
    fn quickscorer_gives_the_row_walks_bits() {
        // 150 rows (the paper's filter model: trees of at most 64 leaves) with 100 and 7
        // trees (blocks of 25 and of 2).
        for trees in [100, 7] {
            let (x, y) = circle(150, 21);
            let data = Dataset {
                x: &x,
                n_features: 4,
                y: &y,
            };
            let cfg = ForestConfig {
                n_trees: trees,
                ..ForestConfig::default()
            };
            let f = Forest::fit(data, 2, &cfg).unwrap();
            assert!(super::Quick::new(&f).is_some(), "small trees");
            let (mut rows, _) = circle(SMALL_BATCH, 22);
            rows[1] = f64::NAN;
            rows[6] = f64::NEG_INFINITY;
            rows[11] = f64::INFINITY;
            for batch in [1, 2, 14, SMALL_BATCH] {
                let x = &rows[..batch * 4];
                assert_eq!(
                    f.predict_proba(x).unwrap(),
                    f.predict_proba_rows(x),
                    "{trees} trees, batch {batch}"
                );
            }
        }
        // Trees with more than 64 leaves are walked row by row.
        let (x, y) = circle(3000, 23);
        let data = Dataset {
            x: &x,
            n_features: 4,
            y: &y,
        };
        let f = Forest::fit(data, 2, &ForestConfig::default()).unwrap();
        assert!(super::Quick::new(&f).is_none());
    }

    #[test]
    fn a_leaf_range_is_its_bits() {
        assert_eq!(super::bits(0, 1), 1);
        assert_eq!(super::bits(2, 5), 0b11100);
        assert_eq!(super::bits(0, 64), u64::MAX);
        assert_eq!(super::bits(63, 64), 1 << 63);
    }
}
