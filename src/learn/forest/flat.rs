//! Frame-sized batches (at most `SMALL_BATCH` rows) of a two-class forest, walked without a
//! branch that depends on the data.
//!
//! A filter in front of the IK check scores a frame's candidates (about 14) at a time. Walking
//! them one row and one node at a time costs a mispredicted branch at most nodes (left or right
//! is a coin toss) and one more at each leaf. Here the forest is laid out once ([`Flat`], cached
//! in the forest): every tree's nodes in one array, a split's left child right after it, and a
//! leaf that leads back to itself (its threshold is NaN, which no value is ≤, and its right
//! child is itself). A tree is then walked for all the batch's rows at once, each row one step a
//! round, for as many rounds as the tree is deep: the next node is a select, not a branch, and
//! the rows' walks are independent, so the processor overlaps them. A row that reached its leaf
//! early stays there.
//!
//! The sums are those of the row walk (`walk.rs`): per row, the pure class-1 leaves counted as
//! whole votes and the other leaves' fractions summed in tree order over the same blocks of
//! trees, so the probabilities are the same bits (tested).

use super::{Forest, LEAF, SMALL_BATCH};

/// One node of the flat layout.
#[derive(Debug, Clone, Copy)]
struct FlatNode {
    /// Rows with `x[feature] <= threshold` go to the next node; NaN at a leaf.
    threshold: f32,
    /// The split's feature (0 at a leaf).
    feature: u32,
    /// The split's right child; a leaf's own index.
    right: u32,
}

/// A two-class forest laid out for frame-sized batches.
#[derive(Debug, Clone)]
pub(super) struct Flat {
    nodes: Vec<FlatNode>,
    /// p(class 1) at each leaf node (0 at splits).
    value: Vec<f64>,
    /// Each tree's root and its depth (splits on the way to its deepest leaf).
    trees: Vec<(u32, u32)>,
}

impl Flat {
    /// The layout of `f`'s trees (two classes).
    pub(super) fn new(f: &Forest) -> Self {
        let total: usize = f.trees.iter().map(|t| t.nodes.len()).sum();
        let mut nodes = Vec::with_capacity(total);
        let mut value = Vec::with_capacity(total);
        let mut trees = Vec::with_capacity(f.trees.len());
        for t in &f.trees {
            let start = nodes.len() as u32;
            // Children come after their parent, so depths fill from the end.
            let mut depth = vec![0u32; t.nodes.len()];
            for (i, n) in t.nodes.iter().enumerate().rev() {
                if n.feature != LEAF {
                    depth[i] = 1 + depth[i + 1].max(depth[n.next as usize]);
                }
            }
            for (i, n) in t.nodes.iter().enumerate() {
                if n.feature == LEAF {
                    nodes.push(FlatNode {
                        threshold: f32::NAN,
                        feature: 0,
                        right: start + i as u32,
                    });
                    value.push(t.values[2 * n.next as usize + 1]);
                } else {
                    nodes.push(FlatNode {
                        threshold: n.threshold,
                        feature: n.feature,
                        right: start + n.next,
                    });
                    value.push(0.0);
                }
            }
            trees.push((start, depth[0]));
        }
        Flat {
            nodes,
            value,
            trees,
        }
    }

    /// Class probabilities (two per row) of the rows of `x` (row-major, `d` features, at most
    /// `SMALL_BATCH` rows), summed as [`Forest::predict_proba_rows`] sums them; `tree_block`
    /// trees a block.
    pub(super) fn predict_proba(&self, x: &[f64], d: usize, tree_block: usize) -> Vec<f64> {
        let n = x.len() / d;
        debug_assert!(n <= SMALL_BATCH);
        // The forest compares f32 values, as it was fitted.
        let xs: Vec<f32> = x.iter().map(|&v| v as f32).collect();
        let mut at = [0u32; SMALL_BATCH];
        let mut block = [0.0f64; SMALL_BATCH];
        let mut acc = [0.0f64; SMALL_BATCH];
        let mut votes = [0u32; SMALL_BATCH];
        let (at, block, acc, votes) = (
            &mut at[..n],
            &mut block[..n],
            &mut acc[..n],
            &mut votes[..n],
        );
        for (i, &(root, depth)) in self.trees.iter().enumerate() {
            if i > 0 && i % tree_block == 0 {
                acc.iter_mut()
                    .zip(block.iter_mut())
                    .for_each(|(a, b)| *a += std::mem::take(b));
            }
            at.fill(root);
            for _ in 0..depth {
                for (r, a) in at.iter_mut().enumerate() {
                    let nd = self.nodes[*a as usize];
                    // NaN goes right (it is not ≤ the threshold), as in the other walks.
                    let left = xs[r * d + nd.feature as usize] <= nd.threshold;
                    *a = if left { *a + 1 } else { nd.right };
                }
            }
            for r in 0..n {
                let v = self.value[at[r] as usize];
                if v == 1.0 {
                    votes[r] += 1;
                } else if v != 0.0 {
                    block[r] += v;
                }
            }
        }
        let scale = 1.0 / self.trees.len() as f64;
        let mut out = vec![0.0; n * 2];
        for r in 0..n {
            let p1 = (acc[r] + block[r] + votes[r] as f64) * scale;
            out[2 * r] = 1.0 - p1;
            out[2 * r + 1] = p1;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use crate::learn::forest::tests::circle;
    use crate::learn::forest::{Dataset, Forest, ForestConfig, SMALL_BATCH};

    #[test]
    fn the_flat_walk_gives_the_row_walks_bits_at_every_batch_size() {
        // 150 rows (the paper's filter model) and 2,000 (deep trees), 7 and 100 trees (blocks
        // of 2 and of 25).
        for (n, trees) in [(150, 100), (2000, 7)] {
            let (x, y) = circle(n, 21);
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
            let (mut rows, _) = circle(SMALL_BATCH, 22);
            rows[1] = f64::NAN;
            rows[6] = f64::NEG_INFINITY;
            rows[11] = f64::INFINITY;
            for batch in [1, 2, 14, SMALL_BATCH] {
                let x = &rows[..batch * 4];
                assert_eq!(
                    f.predict_proba(x).unwrap(),
                    f.predict_proba_rows(x),
                    "{n} rows, {trees} trees, batch {batch}"
                );
            }
        }
    }
}
