//! A frame's few rows scored QuickScorer's way (Lucchese et al., SIGIR 2015), all rows at
//! once (the "V-QuickScorer" variant, Lucchese et al., SIGIR 2016): no walk down the trees, so
//! no branch on the data at every node.
//!
//! A tree's leaves are numbered left to right (bit 0: its leftmost leaf). A row's test at a
//! split is false when its value is not ≤ the threshold (NaN included), and then none of the
//! split's left-subtree leaves can be the row's leaf. For every feature, the forest's splits on
//! it are kept sorted by threshold, each with the bit mask of the leaves it removes. Every row
//! starts with every leaf of every tree possible; for each feature, the splits whose thresholds
//! lie below the batch's largest value (a prefix of the sorted list, found by a binary search)
//! are applied to all rows together: each row's possible leaves of the split's tree keep the
//! mask where the row's test is false and stay as they are where it is true. That inner step
//! has no branch and works on [`LANES`] rows in one go, which the compiler turns into vector
//! instructions. A row's leaf in a tree is then its leftmost leaf still possible. Each tree's
//! state is one word a row (`u32` when every tree has at most 32 leaves, as the paper's filter
//! model has, else `u64`), so the forest (trees of at most 64 leaves) is scored without walking
//! it.
//!
//! The leaves are summed as the row walk (`walk.rs`) sums them, in tree order over the same
//! blocks with the pure class-1 leaves as whole votes, so the probabilities are the same bits
//! (tested).

use super::{Forest, LEAF};

/// Rows a step of the inner loop handles together (a batch is padded to a multiple).
const LANES: usize = 8;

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
        let n = x.len() / d;
        let n_trees = self.leaf_starts.len();
        let chunks = n.div_ceil(LANES);
        // possible[tree * chunks + c][k]: tree's possible leaves for row c·LANES + k.
        let mut possible = vec![[M::ALL; LANES]; n_trees * chunks];
        // A padding row is −∞: every test true, nothing cleared.
        let mut vals = vec![[f32::NEG_INFINITY; LANES]; chunks];
        for f in 0..d {
            // The forest compares f32 values, as it was fitted; NaN is ≤ nothing.
            let (mut top, mut nan) = (f32::NEG_INFINITY, false);
            for r in 0..n {
                let v = x[r * d + f] as f32;
                vals[r / LANES][r % LANES] = v;
                nan |= v.is_nan();
                top = top.max(v);
            }
            let (start, end) = (self.starts[f], self.starts[f + 1]);
            // The splits some row's test is false at: the thresholds below the largest value
            // (all of them when a value is NaN), a prefix of the sorted list.
            let count = if nan {
                end - start
            } else {
                self.thresholds[start..end].partition_point(|&t| top > t)
            };
            let range = start..start + count;
            for ((&t, &tree), &keep) in self.thresholds[range.clone()]
                .iter()
                .zip(&self.trees[range.clone()])
                .zip(&keeps[range])
            {
                let base = tree as usize * chunks;
                for (p, v) in possible[base..base + chunks].iter_mut().zip(&vals) {
                    for k in 0..LANES {
                        p[k] &= if v[k] <= t { M::ALL } else { keep };
                    }
                }
            }
        }
        let scale = 1.0 / n_trees as f64;
        let mut out = Vec::with_capacity(n * 2);
        for r in 0..n {
            let (c, k) = (r / LANES, r % LANES);
            let (mut acc, mut block, mut votes) = (0.0f64, 0.0f64, 0u32);
            for t in 0..n_trees {
                if t > 0 && t % tree_block == 0 {
                    acc += std::mem::take(&mut block);
                }
                let leaf = possible[t * chunks + c][k].lowest() as usize;
                let v = self.values[self.leaf_starts[t] + leaf];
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
        // Trees of at most 32 leaves (narrow masks) and of 33–64 (wide), with 100 and 7 trees
        // (blocks of 25 and of 2), at batches that fill the lanes and that leave them part
        // empty.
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
