//! Prediction: every row's leaves summed over the trees, by two walks that give the same bits.
//!
//! - [`Forest::predict_proba_prepared`] pushes a whole [`Prepared`] pool down each tree at once,
//!   in groups of 64 rows: a node tests a group's values of its feature in one go (ranks
//!   against the node's cut, computed once per tree for each scoring, or `f32` values against
//!   its threshold) and passes each child a bit mask of the rows going there; a leaf adds its
//!   value to the rows of its mask. The group steps are those of `group_ops`, in the widest
//!   build the CPU has.
//! - A few rows (at most `SMALL_BATCH`) are walked one row and one node at a time, which is
//!   cheaper than preparing them (two classes with trees of at most 64 leaves are scored by
//!   `quick` instead, with the same sums).
//!
//! Both sum a row's leaves over [`TREE_BLOCKS`] blocks of consecutive trees, each in tree order,
//! then the blocks in order (the blocks are the tasks of the pool walk); with two classes (and
//! at most 65,535 trees), p(class 1) is the whole votes of the pure class-1 leaves plus the
//! other leaves' fractions.

use rayon::prelude::*;

use super::group_ops::GroupOps;
use super::group_ops::Portable;
#[cfg(target_arch = "x86_64")]
use super::group_ops::{Avx2, Avx512};
use super::prepared::{GROUP, Mask};
use super::{Forest, ForestError, LEAF, Prepared, Tree};

/// The forest's trees are summed in this many blocks (see [`Forest::tree_block`]): enough for
/// two threads to share four tasks.
const TREE_BLOCKS: usize = 4;

impl Forest {
    /// A few rows (a frame's candidates): walked one row and one node at a time, which is
    /// cheaper than preparing them for the group-wise walk. The sums run over the trees in index
    /// order exactly as in [`Forest::predict_proba_prepared`], so the bits are the same (tested).
    pub(super) fn predict_proba_rows(&self, x: &[f64]) -> Vec<f64> {
        let (d, k) = (self.n_features, self.n_classes);
        let scale = 1.0 / self.trees.len() as f64;
        let mut out = vec![0.0; x.len() / d * k];
        let mut acc = vec![0.0; k];
        let mut block = vec![0.0; k];
        let counted = self.votes_counted();
        for (row, o) in x.chunks(d).zip(out.chunks_mut(k)) {
            acc.iter_mut().for_each(|a| *a = 0.0);
            let mut votes = 0u32;
            let tree_block = self.tree_block();
            for (i, t) in self.trees.iter().enumerate() {
                if i > 0 && i % tree_block == 0 {
                    acc.iter_mut()
                        .zip(&mut block)
                        .for_each(|(a, b)| *a += std::mem::take(b));
                }
                let acc = &mut block;
                let mut at = 0usize;
                loop {
                    let nd = t.nodes[at];
                    if nd.feature == LEAF {
                        let leaf = nd.next as usize;
                        if k == 2 {
                            let v = t.values[2 * leaf + 1];
                            if counted && v == 1.0 {
                                votes += 1;
                            } else if v != 0.0 {
                                acc[1] += v;
                            }
                        } else {
                            acc.iter_mut()
                                .zip(&t.values[leaf * k..(leaf + 1) * k])
                                .for_each(|(a, v)| *a += v);
                        }
                        break;
                    }
                    // NaN goes right (it is not ≤ the threshold), as in the group walk.
                    at = if (row[nd.feature as usize] as f32) <= nd.threshold {
                        at + 1
                    } else {
                        nd.next as usize
                    };
                }
            }
            acc.iter_mut()
                .zip(&mut block)
                .for_each(|(a, b)| *a += std::mem::take(b));
            if k == 2 {
                let p1 = (acc[1] + votes as f64) * scale;
                o[0] = 1.0 - p1;
                o[1] = p1;
            } else {
                o.iter_mut().zip(&acc).for_each(|(o, a)| *o = a * scale);
            }
        }
        out
    }

    /// Trees per block of the sums: p(class 1) is the sum over blocks of [`TREE_BLOCKS`]
    /// consecutive parts of the forest, each summed in tree order, whatever the walk and the
    /// number of threads.
    pub(super) fn tree_block(&self) -> usize {
        self.trees.len().div_ceil(TREE_BLOCKS).max(1)
    }

    /// Whether p(class 1) of two classes is summed as whole votes of the pure class-1 leaves
    /// (counted in 16 bits, so at most 65,535 trees) plus the other leaves' fractions in tree
    /// order. Both walks sum that way, so they give the same bits.
    pub(super) fn votes_counted(&self) -> bool {
        self.n_classes == 2 && self.trees.len() <= u16::MAX as usize
    }

    /// Class probabilities of every row of `pool`, `n_classes` per row: the same numbers as
    /// [`Forest::predict_proba`] on the rows `pool` was built from.
    pub fn predict_proba_prepared(&self, pool: &Prepared) -> Result<Vec<f64>, ForestError> {
        if pool.n_features != self.n_features {
            return Err(ForestError::Predict(format!(
                "the pool has {} features, the forest {}",
                pool.n_features, self.n_features
            )));
        }
        let k = self.n_classes;
        // Two classes: sum p(class 1) only, p(class 0) is its complement.
        let per_row = if k == 2 { 1 } else { k };
        let groups = pool.stride / GROUP;
        let counted = self.votes_counted();
        // One task per block of trees, each over the whole pool (a node is visited once per
        // tree, not once per part of the pool); the blocks' sums are added in block order.
        let partials: Vec<(Vec<f64>, Vec<u16>)> = self
            .trees
            .par_chunks(self.tree_block())
            .map(|trees| {
                // Two classes: fractions only from leaves that are not pure, so allocated
                // when one is met (see `add_to_any`).
                let mut acc = if k == 2 {
                    Vec::new()
                } else {
                    vec![0.0; pool.stride * per_row]
                };
                // Whole votes per row (unused, and passed empty, unless `counted`).
                let mut votes = vec![0u16; if counted { pool.stride } else { 0 }];
                let mut scratch = Scratch::default();
                for t in trees {
                    let cuts = t.cuts(pool);
                    t.add_to(
                        pool,
                        &cuts,
                        (0, groups),
                        k,
                        (&mut acc, &mut votes),
                        &mut scratch,
                    );
                }
                (acc, votes)
            })
            .collect();
        // Blocks in order; an empty block adds zeros, which changes no sum (all are ≥ +0).
        let mut acc: Vec<f64> = Vec::new();
        let mut votes = vec![0u16; pool.stride];
        for (a, v) in partials {
            if !a.is_empty() {
                if acc.is_empty() {
                    acc = vec![0.0; pool.stride * per_row];
                }
                acc.iter_mut().zip(&a).for_each(|(s, a)| *s += a);
            }
            votes.iter_mut().zip(&v).for_each(|(s, v)| *s += v);
        }
        let scale = 1.0 / self.trees.len() as f64;
        let mut out = vec![0.0; pool.n_rows * k];
        for (i, &r) in pool.order.iter().enumerate() {
            let o = &mut out[r as usize * k..(r as usize + 1) * k];
            if k == 2 {
                let p1 = (acc.get(i).copied().unwrap_or(0.0) + votes[i] as f64) * scale;
                o[0] = 1.0 - p1;
                o[1] = p1;
            } else {
                o.iter_mut()
                    .zip(&acc[i * k..(i + 1) * k])
                    .for_each(|(o, a)| *o = a * scale);
            }
        }
        Ok(out)
    }
}

/// A group's rows at a node: the group and a mask of its rows (bit j: the group's row j).
type Rows = (u32, Mask);

/// Reusable buffers of one prediction task.
#[derive(Default)]
struct Scratch {
    /// The row lists of the nodes pending on `stack`, one after another (a node's children are
    /// written after its list; popping a node drops every list after its own).
    lists: Vec<Rows>,
    /// Pending nodes: (node, start, end) of their lists.
    stack: Vec<(u32, usize, usize)>,
}

/// Pass the groups `rows` down a node whose test is `goes_left` on a group's values of `col`:
/// the groups with rows going left into `left`, those with rows going right into `right`, and
/// how many of each.
#[inline(always)]
fn split_groups<T>(
    col: &[T],
    goes_left: impl Fn(&[T; GROUP]) -> Mask,
    rows: &[Rows],
    (left, right): (&mut [Rows], &mut [Rows]),
) -> (usize, usize) {
    let (groups, _) = col.as_chunks::<GROUP>();
    let n = rows.len();
    assert!(left.len() >= n && right.len() >= n);
    let (mut nl, mut nr) = (0, 0);
    for &(g, m) in rows {
        let go = goes_left(&groups[g as usize]) & m;
        let stay = m & !go;
        // SAFETY: nl and nr count rows seen before this one, so both are below n, which
        // neither side's length is below (asserted).
        unsafe {
            *left.get_unchecked_mut(nl) = (g, go);
            *right.get_unchecked_mut(nr) = (g, stay);
        }
        nl += (go != 0) as usize;
        nr += (stay != 0) as usize;
    }
    (nl, nr)
}

impl Tree {
    /// The [`Ranks::cut`] of each node of this tree for `pool` (empty unless it is rank-coded).
    ///
    /// [`Ranks::cut`]: super::prepared::Ranks::cut
    fn cuts(&self, pool: &Prepared) -> Vec<u16> {
        match &pool.ranks {
            Some(r) => self
                .nodes
                .iter()
                .map(|nd| {
                    if nd.feature == LEAF {
                        0
                    } else {
                        r.cut(nd.feature as usize, nd.threshold)
                    }
                })
                .collect(),
            None => Vec::new(),
        }
    }

    /// [`Tree::add_to_any`], compiled for AVX2 where the CPU has it (the same code and the same
    /// results; the group-wide comparisons and masked sums become a few vector instructions).
    fn add_to(
        &self,
        pool: &Prepared,
        cuts: &[u16],
        groups: (usize, usize),
        k: usize,
        (acc, votes): (&mut Vec<f64>, &mut [u16]),
        s: &mut Scratch,
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vl")
        {
            // SAFETY: `add_to_avx512` only requires these features, which the CPU has reported.
            return unsafe { self.add_to_avx512(pool, cuts, groups, k, (acc, votes), s) };
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `add_to_avx2` only requires AVX2, which the CPU has just reported.
            return unsafe { self.add_to_avx2(pool, cuts, groups, k, (acc, votes), s) };
        }
        self.add_to_any::<Portable>(pool, cuts, groups, k, (acc, votes), s)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bw,avx512vl")]
    fn add_to_avx512(
        &self,
        pool: &Prepared,
        cuts: &[u16],
        groups: (usize, usize),
        k: usize,
        (acc, votes): (&mut Vec<f64>, &mut [u16]),
        s: &mut Scratch,
    ) {
        self.add_to_any::<Avx512>(pool, cuts, groups, k, (acc, votes), s)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn add_to_avx2(
        &self,
        pool: &Prepared,
        cuts: &[u16],
        groups: (usize, usize),
        k: usize,
        (acc, votes): (&mut Vec<f64>, &mut [u16]),
        s: &mut Scratch,
    ) {
        self.add_to_any::<Avx2>(pool, cuts, groups, k, (acc, votes), s)
    }

    /// Add this tree's leaf fractions to `acc` for groups `[g0, g1)` of `pool`: row-major, local
    /// to the first group, `k` per row, or for two classes p(class 1) only, one per row.
    /// `cuts`: each node's [`Ranks::cut`] when the pool is rank-coded (else unused).
    ///
    /// [`Ranks::cut`]: super::prepared::Ranks::cut
    #[inline(always)]
    fn add_to_any<O: GroupOps>(
        &self,
        pool: &Prepared,
        cuts: &[u16],
        (g0, g1): (usize, usize),
        k: usize,
        (acc, votes): (&mut Vec<f64>, &mut [u16]),
        s: &mut Scratch,
    ) {
        let stride = pool.stride;
        s.lists.clear();
        s.lists.extend((g0..g1).map(|g| {
            let real = pool.n_rows.saturating_sub(g * GROUP).min(GROUP);
            (g as u32, (u64::MAX >> (64 - real.max(1))) as Mask)
        }));
        s.stack.clear();
        s.stack.push((0, 0, s.lists.len()));
        while let Some((at, a, b)) = s.stack.pop() {
            let nd = self.nodes[at as usize];
            if nd.feature == LEAF {
                let leaf = nd.next as usize;
                let v = if k == 2 {
                    self.values[2 * leaf + 1]
                } else {
                    0.0
                };
                // Two classes: nothing to add for a leaf of class 0 only; a vote for one of
                // class 1 only (nearly every leaf of a full-depth tree is pure).
                if k == 2 && v == 0.0 {
                    continue;
                }
                let vote = k == 2 && v == 1.0 && !votes.is_empty();
                for &(g, m) in &s.lists[a..b] {
                    let base = (g as usize - g0) * GROUP;
                    if vote {
                        let out: &mut [u16; GROUP] = (&mut votes[base..base + GROUP])
                            .try_into()
                            .expect("whole groups");
                        O::count_masked(out, m);
                    } else if k == 2 {
                        if acc.is_empty() {
                            // Allocated at the first leaf that is not pure (often never).
                            acc.resize((g1 - g0) * GROUP, 0.0);
                        }
                        let out: &mut [f64; GROUP] = (&mut acc[base..base + GROUP])
                            .try_into()
                            .expect("whole groups");
                        O::add_masked(out, m, v);
                    } else {
                        let v = &self.values[leaf * k..(leaf + 1) * k];
                        let mut m = m;
                        while m != 0 {
                            let j = m.trailing_zeros() as usize;
                            m &= m - 1;
                            let o = &mut acc[(base + j) * k..(base + j + 1) * k];
                            o.iter_mut().zip(v).for_each(|(o, v)| *o += v);
                        }
                    }
                }
                continue;
            }
            let f = nd.feature as usize;
            let n = b - a;
            if s.lists.len() < b + 2 * n {
                s.lists.resize(2 * (b + 2 * n), (0, 0));
            }
            // The right child's list at [b, b + nr), the left one's at [b + n, b + n + nl):
            // no copy to close the gap, since the left subtree (popped first) is done before
            // the right child's children overwrite it.
            let (head, tail) = s.lists.split_at_mut(b);
            let (right, left) = tail[..2 * n].split_at_mut(n);
            let (nl, nr) = match &pool.ranks {
                Some(ranks) => {
                    let cut = cuts[at as usize];
                    split_groups(
                        &ranks.cols[f * stride..(f + 1) * stride],
                        |v| O::mask_lt(v, cut),
                        &head[a..b],
                        (left, right),
                    )
                }
                None => split_groups(
                    &pool.cols[f * stride..(f + 1) * stride],
                    |v| O::mask_le(v, nd.threshold),
                    &head[a..b],
                    (left, right),
                ),
            };
            if nr > 0 {
                s.stack.push((nd.next, b, b + nr));
            }
            if nl > 0 {
                s.stack.push((at + 1, b + n, b + n + nl));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::forest::tests::{circle, row_by_row};
    use crate::learn::forest::{Dataset, ForestConfig, SMALL_BATCH};

    #[test]
    fn small_batches_walked_row_by_row_give_the_pool_walks_bits() {
        for k in [2u32, 3] {
            let (x, y) = circle(400, 11);
            let y: Vec<u32> = y
                .iter()
                .zip(x.chunks(4))
                .map(|(&c, r)| if k == 3 && r[0] > 0.5 { 2 } else { c })
                .collect();
            let data = Dataset {
                x: &x,
                n_features: 4,
                y: &y,
            };
            let f = Forest::fit(data, k as usize, &ForestConfig::default()).unwrap();
            let (mut rows, _) = circle(SMALL_BATCH, 12);
            rows[3] = f64::NAN;
            rows[9] = f64::INFINITY;
            let small = f.predict_proba(&rows).unwrap();
            let pooled = f
                .predict_proba_prepared(&Prepared::new(&rows, 4).unwrap())
                .unwrap();
            assert_eq!(small, pooled, "{k} classes");
            // One row, and an empty batch.
            assert_eq!(f.predict_proba(&rows[..4]).unwrap(), pooled[..k as usize]);
            assert!(f.predict_proba(&[]).unwrap().is_empty());
        }
    }

    #[test]
    fn pool_predictions_match_a_row_by_row_walk_of_the_trees() {
        let (x, y) = circle(500, 5);
        // An odd pool size (not whole groups), NaN and infinities included.
        let (mut pool, _) = circle(1001, 6);
        pool[0] = f64::NAN;
        pool[5] = f64::INFINITY;
        pool[10] = f64::NEG_INFINITY;
        let data = Dataset {
            x: &x,
            n_features: 4,
            y: &y,
        };
        let f = Forest::fit(data, 2, &ForestConfig::default()).unwrap();
        let want = row_by_row(&f, &pool);
        let got = f.predict_proba(&pool).unwrap();
        let prepared = Prepared::new(&pool, 4).unwrap();
        assert_eq!((prepared.n_rows(), prepared.n_features()), (1001, 4));
        assert_eq!(f.predict_proba_prepared(&prepared).unwrap(), got);
        for (i, (g, w)) in got.chunks(2).zip(want.chunks(2)).enumerate() {
            assert!((g[1] - w[1]).abs() < 1e-12, "row {i}: {g:?} vs {w:?}");
        }
        // The portable build of the pool walk gives the same bits as the dispatched one.
        // (In blocks of trees, each summed in tree order, as the forest sums them.)
        let mut acc = vec![0.0; prepared.stride];
        let mut votes = vec![0u16; prepared.stride];
        let mut s = Scratch::default();
        let groups = (0, prepared.stride / GROUP);
        for block in f.trees.chunks(f.tree_block()) {
            let mut part = vec![0.0; prepared.stride];
            for t in block {
                let cuts = t.cuts(&prepared);
                t.add_to_any::<Portable>(
                    &prepared,
                    &cuts,
                    groups,
                    2,
                    (&mut part, &mut votes),
                    &mut s,
                );
            }
            acc.iter_mut().zip(&part).for_each(|(a, p)| *a += p);
        }
        let scale = 1.0 / f.trees.len() as f64;
        let portable: Vec<f64> = (0..1001)
            .map(|i| (acc[i] + votes[i] as f64) * scale)
            .collect();
        // Nearly every leaf is pure: most of the sum is whole votes.
        assert!(votes.iter().map(|&v| v as usize).sum::<usize>() > 1001 * 10);
        let dispatched: Vec<f64> = prepared
            .order
            .iter()
            .map(|&r| got[2 * r as usize + 1])
            .collect();
        assert_eq!(portable, dispatched);
    }
}
