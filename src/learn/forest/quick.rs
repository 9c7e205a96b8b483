//! A frame's few rows scored QuickScorer's way (Lucchese et al., SIGIR 2015): no walk down the
//! trees, so no branch on the data at every node.
//!
//! A tree's leaves are numbered left to right (bit 0: its leftmost leaf). A row's test at a
//! split is false when its value is not ≤ the threshold (NaN included), and then none of the
//! split's left-subtree leaves can be the row's leaf. For every feature, the forest's splits on
//! it are kept sorted by threshold, each with its tree and the bit mask of the leaves it keeps
//! (arrays apart, so the forest's splits of the paper's filter model fit in the L1 cache). A row
//! starts with every leaf of every tree possible, and for each feature walks the sorted list
//! from its start while the thresholds lie below its value, clearing the split's leaves in its
//! tree's word. The row's leaf in a tree is then its leftmost leaf still possible. Each tree's
//! state is one word (`u32` when every tree has at most 32 leaves, as the paper's filter model
//! has, else `u64`), so the forest (trees of at most 64 leaves) is scored without walking it.
//! Applying a split to all of a frame's rows at once (the vectorised variant, SIGIR 2016) was
//! measured slower here: a batch walks each list up to its largest value, a row only to its own.
//!
//! The leaves are summed as the row walk (`walk.rs`) sums them, in tree order over the same
//! blocks with the pure class-1 leaves as whole votes, so the probabilities are the same bits
//! (tested).

use super::{Forest, LEAF};

/// A tree's possible leaves: one bit a leaf.
trait Mask: Copy + std::ops::BitAndAssign {
    /// Every leaf possible.
    const ALL: Self;
    /// The number of the lowest leaf still possible.
    fn lowest(self) -> u32;
}

impl Mask for u32 {
    const ALL: Self = u32::MAX;
    fn lowest(self) -> u32 {
        self.trailing_zeros()
    }
}

impl Mask for u64 {
    const ALL: Self = u64::MAX;
    fn lowest(self) -> u32 {
        self.trailing_zeros()
    }
}

/// What the splits' false tests keep, in the width the trees need.
#[derive(Debug, Clone)]
enum Keeps {
    /// Every tree has at most 32 leaves.
    Narrow(Vec<u32>),
    /// Some tree has 33 to 64 leaves.
    Wide(Vec<u64>),
}

/// A split, in its feature's list.
#[derive(Debug, Clone, Copy)]
struct Split {
    threshold: f32,
    tree: u32,
    /// The leaves still possible when the test is false: every leaf but the left subtree's.
    keep: u64,
}

/// A two-class forest of trees with at most 64 leaves, laid out for QuickScorer.
#[derive(Debug, Clone)]
pub(super) struct Quick {
    /// `thresholds[starts[f]..starts[f + 1]]`: the thresholds of the splits on feature `f`,
    /// ascending; `trees[..]` and `keeps[..]` at the same places: each split's tree and what
    /// its false test keeps.
    thresholds: Vec<f32>,
    trees: Vec<u32>,
    keeps: Keeps,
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
        let mut most_leaves = 0;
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
            most_leaves = most_leaves.max(leaves);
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
        let (mut thresholds, mut trees, mut keeps) = (Vec::new(), Vec::new(), Vec::new());
        let mut starts = vec![0];
        for mut s in per_feature {
            // Thresholds are finite (fitted midpoints); the sort is by value, ties by tree.
            s.sort_by(|a, b| a.threshold.total_cmp(&b.threshold));
            thresholds.extend(s.iter().map(|s| s.threshold));
            trees.extend(s.iter().map(|s| s.tree));
            keeps.extend(s.iter().map(|s| s.keep));
            starts.push(thresholds.len());
        }
        let keeps = if most_leaves <= 32 {
            // The high half of a narrow tree's mask is all ones (no leaf there): drop it.
            Keeps::Narrow(keeps.iter().map(|&k| k as u32).collect())
        } else {
            Keeps::Wide(keeps)
        };
        Some(Quick {
            thresholds,
            trees,
            keeps,
            starts,
            values,
            leaf_starts,
        })
    }

    /// Class probabilities (two per row) of the rows of `x` (row-major, `d` features), summed as
    /// [`Forest::predict_proba_rows`] sums them; `tree_block` trees a block.
    pub(super) fn predict_proba(&self, x: &[f64], d: usize, tree_block: usize) -> Vec<f64> {
        match &self.keeps {
            Keeps::Narrow(k) => self.score(k, x, d, tree_block),
            Keeps::Wide(k) => self.score(k, x, d, tree_block),
        }
    }

    fn score<M: Mask>(&self, keeps: &[M], x: &[f64], d: usize, tree_block: usize) -> Vec<f64> {
        let n_trees = self.leaf_starts.len();
        let scale = 1.0 / n_trees as f64;
        let mut possible = vec![M::ALL; n_trees];
        let mut out = Vec::with_capacity(x.len() / d * 2);
        for row in x.chunks(d) {
            possible.fill(M::ALL);
            for (f, &v) in row.iter().enumerate() {
                // The forest compares f32 values, as it was fitted; NaN is ≤ nothing.
                let v = v as f32;
                let v = if v.is_nan() { f32::INFINITY } else { v };
                let (start, end) = (self.starts[f], self.starts[f + 1]);
                // The false tests: the thresholds below v, a prefix of the sorted list, walked
                // in order (one mispredicted branch a feature, where a binary search has
                // several). +∞ (or NaN) is above every threshold: thresholds are finite.
                for ((&t, &tree), &keep) in self.thresholds[start..end]
                    .iter()
                    .zip(&self.trees[start..end])
                    .zip(&keeps[start..end])
                {
                    if v <= t {
                        break;
                    }
                    possible[tree as usize] &= keep;
                }
            }
            let (mut acc, mut block, mut votes) = (0.0f64, 0.0f64, 0u32);
            for (t, p) in possible.iter().enumerate() {
                if t > 0 && t % tree_block == 0 {
                    acc += std::mem::take(&mut block);
                }
                let v = self.values[self.leaf_starts[t] + p.lowest() as usize];
                // Pure class-1 leaves are whole votes; the others add to the block (adding a
                // pure class-0 leaf's +0 changes no bit), without a branch on the leaf.
                let one = v == 1.0;
                votes += u32::from(one);
                block += if one { 0.0 } else { v };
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
        // Trees of at most 32 leaves (narrow masks) and of 33–64 (wide), with 100 and 7 trees
        // (blocks of 25 and of 2), at several batch sizes.
        let mut widths = Vec::new();
        for (train, trees) in [(150, 100), (150, 7), (600, 100), (600, 7)] {
            let (x, y) = circle(train, 21);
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
            let Some(q) = super::Quick::new(&f) else {
                continue;
            };
            widths.push(matches!(q.keeps, super::Keeps::Narrow(_)));
            let (mut rows, _) = circle(SMALL_BATCH, 22);
            rows[1] = f64::NAN;
            rows[6] = f64::NEG_INFINITY;
            rows[11] = f64::INFINITY;
            for batch in [1, 2, 8, 14, SMALL_BATCH] {
                let x = &rows[..batch * 4];
                assert_eq!(
                    f.predict_proba(x).unwrap(),
                    f.predict_proba_rows(x),
                    "{train} rows, {trees} trees, batch {batch}"
                );
            }
        }
        assert!(
            widths.contains(&true) && widths.contains(&false),
            "both mask widths tested: {widths:?}"
        );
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
