//! Growing one tree of a fit: [`grow_tree`] grows tree `t` from the shared [`Ranked`] training
//! set, drawing only from the stream (seed, t), so the trees of a fit can grow in any order on
//! any thread.
//!
//! No node sorts: a tree keeps, for every feature, its sampled rows in rank order, a node owns
//! the same range of every feature's list, and a split partitions those lists stably. Only a
//! child that may still be split gets its lists (with two classes each child's weights are
//! known, so a child that is pure or too small to split is skipped), and each side is written
//! to scratch rather than in place (stores into the list being read stall its loads). The split
//! search reads prefix weights off the lists (two-class fast path, no division) with the
//! running best in registers and the threshold computed once per feature.
//!
//! The builder is compiled three times, portable, AVX2 and AVX-512, chosen at run time; the
//! vector builds use the kernels of [`grow_avx2`] and [`grow_avx512`], which score 8 positions
//! of the split search at a time and split the lists 8 rows at a time by a table of
//! permutations or 16 at a time by masked compression. Every build grows the same trees
//! (tested).

use super::prepared::Ranked;
use super::{ForestConfig, LEAF, Node, Tree};
#[cfg(target_arch = "x86_64")]
use super::{grow_avx2, grow_avx512};
use crate::learn::rng::Rng;

/// Two values closer than this are one value (scikit-learn's `FEATURE_THRESHOLD`).
const FEATURE_THRESHOLD: f64 = 1e-7;

/// A node still to grow: its rows at `[start, end)` of every feature's list, its depth, and the
/// parent's child slot to patch (parent node, is the right child), and for two classes its
/// (total, class 1) weights, known from the parent's split.
type Pending = (usize, usize, usize, Option<(u32, bool)>, Option<(f64, f64)>);

/// The best split found so far at a node.
#[derive(Clone, Copy)]
struct Best {
    /// Impurity-decrease proxy as a fraction num / den (compared without dividing).
    num: f64,
    den: f64,
    feature: usize,
    /// Rows going left (a prefix of the feature's sorted list).
    left: usize,
    threshold: f32,
    /// For two classes: the (total, class 1) weights going left.
    left_weights: Option<(f64, f64)>,
}

/// Scratch of one tree's growth.
struct Grow<'r, 'a> {
    data: &'r Ranked<'a>,
    n_classes: usize,
    cfg: ForestConfig,
    mtry: usize,
    /// Bootstrap draw count of each row.
    weight: Vec<f64>,
    /// (`weight`, `weight` if the row is class 1 else 0): the binary fast path.
    pairs: Vec<[f64; 2]>,
    /// 2 × `weight` + 1 if the row is class 1: the same, packed for the AVX-512 search.
    wy: Vec<i32>,
    /// Distinct rows in the sample.
    m: usize,
    /// `lists[f * m ..][..m]`: the sampled rows sorted by feature f; a node owns the same range
    /// of every feature's list.
    lists: Vec<u32>,
    /// Whether each row goes left at the node being split (0 or 1; 3 bytes of slack for the
    /// AVX-512 partition's 4-byte gathers).
    goes_left: Vec<u8>,
    scratch: Vec<u32>,
    rng: Rng,
    tree: Tree,
    features: Vec<usize>,
    counts: Vec<f64>,
    left_counts: Vec<f64>,
}

impl Grow<'_, '_> {
    fn counts(&mut self, a: usize, b: usize) {
        self.counts.iter_mut().for_each(|v| *v = 0.0);
        for &i in &self.lists[a..b] {
            self.counts[self.data.y[i as usize] as usize] += self.weight[i as usize];
        }
    }

    fn leaf(&mut self) -> u32 {
        let total: f64 = self.counts.iter().sum();
        let value = (self.tree.values.len() / self.n_classes) as u32;
        self.tree.values.extend(
            self.counts
                .iter()
                .map(|c| if total > 0.0 { c / total } else { 0.0 }),
        );
        self.tree.nodes.push(Node {
            feature: LEAF,
            threshold: 0.0,
            next: value,
        });
        (self.tree.nodes.len() - 1) as u32
    }

    /// The split of `list` (rows sorted by `f`) between positions `p - 1` and `p`, if the two
    /// values are far enough apart: its `f32` threshold.
    fn threshold(&self, f: usize, r_prev: u32, r: u32) -> Option<f32> {
        let vals = &self.data.values[f];
        let (xv, xn) = (vals[r_prev as usize], vals[r as usize]);
        if (xn as f64) <= xv as f64 + FEATURE_THRESHOLD {
            return None;
        }
        let mid = (xv as f64 / 2.0 + xn as f64 / 2.0) as f32;
        Some(if mid >= xn || !mid.is_finite() {
            xv
        } else {
            mid
        })
    }

    /// Scan feature `f`'s list over `[a, b)` for a better split than `best` (two classes).
    ///
    /// The running best is kept in registers and its threshold computed once at the end: a
    /// candidate must still have values far enough apart to count, as in [`Grow::threshold`].
    #[inline(always)]
    fn scan_binary<const KERNELS: u8>(
        &self,
        f: usize,
        a: usize,
        b: usize,
        best: &mut Option<Best>,
    ) {
        let n = self.data.n;
        let list = &self.lists[f * self.m + a..f * self.m + b];
        let rank = &self.data.rank[f * n..(f + 1) * n];
        let vals = &self.data.values[f];
        let pairs = &self.pairs[..];
        let min_leaf = self.cfg.min_samples_leaf.max(1);
        let (pw, p1) = (self.counts[0] + self.counts[1], self.counts[1]);
        let len = list.len();
        #[cfg(target_arch = "x86_64")]
        if KERNELS != PORTABLE && len >= grow_avx512::SHORT && pw <= grow_avx512::EXACT_WEIGHT {
            let incoming = best.map_or((-1.0, 1.0), |bs| (bs.num, bs.den));
            let xv = &self.data.xv[f * n..(f + 1) * n];
            let node = (pw, p1);
            // SAFETY: `KERNELS` is only set by `grow_tree_avx2` and `grow_tree_avx512`, which
            // have the features; the list holds rows of this fit; the node's weight is small
            // enough.
            let found = unsafe {
                if KERNELS == AVX512 {
                    grow_avx512::scan_binary(
                        list,
                        &self.wy,
                        xv,
                        node,
                        min_leaf,
                        FEATURE_THRESHOLD,
                        incoming,
                    )
                } else {
                    grow_avx2::scan_binary(
                        list,
                        &self.wy,
                        xv,
                        node,
                        min_leaf,
                        FEATURE_THRESHOLD,
                        incoming,
                    )
                }
            };
            if let Some(s) = found
                && let Some(threshold) =
                    self.threshold(f, rank[list[s.p - 1] as usize], rank[list[s.p] as usize])
            {
                *best = Some(Best {
                    num: s.num,
                    den: s.den,
                    feature: f,
                    left: s.p,
                    threshold,
                    left_weights: Some((s.lw, s.l1)),
                });
            }
            return;
        }
        // Any candidate beats the sentinel -1 / 1 (its num is >= 0, its den > 0).
        let (mut bnum, mut bden) = best.map_or((-1.0, 1.0), |bs| (bs.num, bs.den));
        // The winner of this scan: its position (0: none), ranks either side, left weights.
        let (mut bp, mut brp, mut br, mut blw, mut bl1) = (0usize, 0u32, 0u32, 0.0, 0.0);
        let (mut lw, mut l1) = (0.0f64, 0.0f64);
        let mut r_prev = rank[list[0] as usize];
        for p in 1..len {
            let [w, w1] = pairs[list[p - 1] as usize];
            lw += w;
            l1 += w1;
            let r = rank[list[p] as usize];
            let rp = r_prev;
            r_prev = r;
            let wr = pw - lw;
            // A split between distinct values, each side at least `min_leaf` rows and some
            // weight (evaluated without branches: ties are frequent and unpredictable).
            let valid =
                (r != rp) & (p >= min_leaf) & (len - p >= min_leaf) & (lw > 0.0) & (wr > 0.0);
            let (l0, r1) = (lw - l1, p1 - l1);
            let r0 = wr - r1;
            // (l0² + l1²) / lw + (r0² + r1²) / wr, as a fraction.
            let num = (l0 * l0 + l1 * l1) * wr + (r0 * r0 + r1 * r1) * lw;
            let den = lw * wr;
            if valid
                && num * bden > bnum * den
                && (vals[r as usize] as f64) > vals[rp as usize] as f64 + FEATURE_THRESHOLD
            {
                (bnum, bden, bp, brp, br, blw, bl1) = (num, den, p, rp, r, lw, l1);
            }
        }
        if bp > 0
            && let Some(threshold) = self.threshold(f, brp, br)
        {
            *best = Some(Best {
                num: bnum,
                den: bden,
                feature: f,
                left: bp,
                threshold,
                left_weights: Some((blw, bl1)),
            });
        }
    }

    /// Scan feature `f`'s list over `[a, b)` for a better split than `best` (any classes).
    #[inline(always)]
    fn scan_general(&mut self, f: usize, a: usize, b: usize, best: &mut Option<Best>) {
        let n = self.data.n;
        let min_leaf = self.cfg.min_samples_leaf.max(1);
        let parent_w: f64 = self.counts.iter().sum();
        let len = b - a;
        self.left_counts.iter_mut().for_each(|v| *v = 0.0);
        let mut lw = 0.0;
        let at = |g: &Self, p: usize| g.lists[f * g.m + a + p] as usize;
        let mut r_prev = self.data.rank[f * n + at(self, 0)];
        for p in 1..len {
            let i = at(self, p - 1);
            let w = self.weight[i];
            self.left_counts[self.data.y[i] as usize] += w;
            lw += w;
            let r = self.data.rank[f * n + at(self, p)];
            if r == r_prev {
                continue;
            }
            let rp = r_prev;
            r_prev = r;
            if p < min_leaf || len - p < min_leaf {
                continue;
            }
            let wr = parent_w - lw;
            if lw <= 0.0 || wr <= 0.0 {
                continue;
            }
            let (mut sl, mut sr) = (0.0, 0.0);
            for (cl, cp) in self.left_counts.iter().zip(&self.counts) {
                sl += cl * cl;
                let cr = cp - cl;
                sr += cr * cr;
            }
            let (num, den) = (sl * wr + sr * lw, lw * wr);
            if best.is_none_or(|bs| num * bs.den > bs.num * den)
                && let Some(threshold) = self.threshold(f, rp, r)
            {
                *best = Some(Best {
                    num,
                    den,
                    feature: f,
                    left: p,
                    threshold,
                    left_weights: None,
                });
            }
        }
    }

    /// The best split of the node at `[a, b)`, or `None`.
    #[inline(always)]
    fn best_split<const KERNELS: u8>(&mut self, a: usize, b: usize) -> Option<Best> {
        let d = self.data.d;
        let n = self.data.n;
        let mut best = None;
        let mut tried = 0usize;
        // Features in a random order (Fisher–Yates as we go), until `mtry` non-constant ones.
        self.features.clear();
        self.features.extend(0..d);
        for drawn in 0..d {
            if tried >= self.mtry {
                break;
            }
            let j = drawn + self.rng.below(d - drawn);
            self.features.swap(drawn, j);
            let f = self.features[drawn];
            let list = &self.lists[f * self.m + a..f * self.m + b];
            let vals = &self.data.values[f];
            let lo = vals[self.data.rank[f * n + list[0] as usize] as usize];
            let hi = vals[self.data.rank[f * n + list[list.len() - 1] as usize] as usize];
            if hi as f64 <= lo as f64 + FEATURE_THRESHOLD {
                continue; // constant here: does not count toward mtry
            }
            tried += 1;
            if self.n_classes == 2 {
                self.scan_binary::<KERNELS>(f, a, b, &mut best);
            } else {
                self.scan_general(f, a, b, &mut best);
            }
        }
        best
    }

    /// Whether a two-class node of `rows` distinct rows at `depth`, with (total, class 1)
    /// weights `known`, may be split: the leaf test of [`Grow::grow`].
    fn may_split(&self, rows: usize, depth: usize, (w, w1): (f64, f64)) -> bool {
        let pure = ((w - w1 > 0.0) as u8 + (w1 > 0.0) as u8) <= 1;
        !(pure
            || self.cfg.max_depth.is_some_and(|m| depth >= m)
            || rows < self.cfg.min_samples_split.max(2)
            || rows < 2 * self.cfg.min_samples_leaf.max(1))
    }

    /// Split every feature's list over `[a, b)` stably: the rows of `best` going left first.
    /// Only the children that may still be split need their lists (`need`: left, right); a
    /// child that will be a leaf never reads them.
    #[inline(always)]
    fn partition<const KERNELS: u8>(
        &mut self,
        a: usize,
        b: usize,
        best: &Best,
        need: (bool, bool),
    ) {
        let m = self.m;
        let f = best.feature;
        if !need.0 && !need.1 {
            return;
        }
        let chosen = &self.lists[f * m + a..f * m + b];
        for (p, &i) in chosen.iter().enumerate() {
            self.goes_left[i as usize] = (p < best.left) as u8;
        }
        let goes_left = &self.goes_left;
        let split = best.left;
        for g in (0..self.data.d).filter(|&g| g != f) {
            let list = &mut self.lists[g * m + a..g * m + b];
            #[cfg(target_arch = "x86_64")]
            if KERNELS != PORTABLE {
                // SAFETY: `KERNELS` is only set by `grow_tree_avx2` and `grow_tree_avx512`,
                // which have the features; `goes_left` has a byte per row and 3 of slack; the
                // scratch is long enough.
                unsafe {
                    if KERNELS == AVX512 {
                        grow_avx512::partition(list, goes_left, &mut self.scratch, split, need)
                    } else {
                        grow_avx2::partition(list, goes_left, &mut self.scratch, split, need)
                    }
                };
                continue;
            }
            match need {
                (true, false) => {
                    // The left rows, kept in order at the front; the rest is never read.
                    let mut l = 0;
                    for p in 0..list.len() {
                        let i = list[p];
                        list[l] = i;
                        l += goes_left[i as usize] as usize;
                    }
                }
                (false, true) => {
                    // The right rows, kept in order at the back (written from the end).
                    // Writes stay at or after the read position, so nothing unread is lost.
                    let mut r = list.len();
                    for p in (0..list.len()).rev() {
                        let i = list[p];
                        list[r - 1] = i;
                        r -= (goes_left[i as usize] ^ 1) as usize;
                        if r == split {
                            break;
                        }
                    }
                }
                _ => {
                    // Both sides into scratch (not in place: stores into the list being read
                    // stall its loads), then back.
                    let (left, right) = self.scratch.split_at_mut(m + 1);
                    let (left, right) = (&mut left[..b - a + 1], &mut right[..b - a + 1]);
                    let (mut l, mut r) = (0, 0);
                    for &i in list.iter() {
                        let go = goes_left[i as usize] as usize;
                        left[l] = i;
                        right[r] = i;
                        l += go;
                        r += 1 - go;
                    }
                    list[..l].copy_from_slice(&left[..l]);
                    list[l..].copy_from_slice(&right[..r]);
                }
            }
        }
    }

    #[inline(always)]
    fn grow<const KERNELS: u8>(&mut self) {
        let mut stack: Vec<Pending> = vec![(0, self.m, 0, None, None)];
        while let Some((a, b, depth, parent, known)) = stack.pop() {
            match known {
                Some((w, w1)) => self.counts.copy_from_slice(&[w - w1, w1]),
                None => self.counts(a, b),
            }
            let n = b - a;
            let pure = self.counts.iter().filter(|&&c| c > 0.0).count() <= 1;
            let deep = self.cfg.max_depth.is_some_and(|m| depth >= m);
            let split = if pure
                || deep
                || n < self.cfg.min_samples_split.max(2)
                || n < 2 * self.cfg.min_samples_leaf.max(1)
            {
                None
            } else {
                self.best_split::<KERNELS>(a, b)
            };
            let node = match split {
                None => self.leaf(),
                Some(best) => {
                    let known_children = best.left_weights.map(|(lw, l1)| {
                        let (pw, p1) = (self.counts[0] + self.counts[1], self.counts[1]);
                        ((lw, l1), (pw - lw, p1 - l1))
                    });
                    // Without known weights (more than two classes) a leaf counts its rows
                    // from the lists, so both children need them.
                    let need = match known_children {
                        Some((l, r)) => (
                            self.may_split(best.left, depth + 1, l),
                            self.may_split(n - best.left, depth + 1, r),
                        ),
                        None => (true, true),
                    };
                    self.partition::<KERNELS>(a, b, &best, need);
                    self.tree.nodes.push(Node {
                        feature: best.feature as u32,
                        threshold: best.threshold,
                        next: 0,
                    });
                    let id = (self.tree.nodes.len() - 1) as u32;
                    // Right pushed first so the left subtree is numbered first.
                    let m = a + best.left;
                    let (right, left) = match best.left_weights {
                        Some((lw, l1)) => {
                            let (pw, p1) = (self.counts[0] + self.counts[1], self.counts[1]);
                            (Some((pw - lw, p1 - l1)), Some((lw, l1)))
                        }
                        None => (None, None),
                    };
                    stack.push((m, b, depth + 1, Some((id, true)), right));
                    stack.push((a, m, depth + 1, Some((id, false)), left));
                    id
                }
            };
            if let Some((p, true)) = parent {
                self.tree.nodes[p as usize].next = node;
            }
        }
    }
}

/// Which kernels [`grow_tree_any`] is built with: the portable loops, or those of
/// [`grow_avx2`] or [`grow_avx512`] (each only from the wrapper compiled for its features).
const PORTABLE: u8 = 0;
const AVX2: u8 = 1;
const AVX512: u8 = 2;

/// Grow tree `t` of the forest: [`grow_tree_any`], compiled for AVX-512 or AVX2 where the CPU
/// has them (the same trees).
pub(super) fn grow_tree(
    ranked: &Ranked<'_>,
    n_classes: usize,
    cfg: &ForestConfig,
    mtry: usize,
    t: usize,
) -> Tree {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512dq")
        && std::arch::is_x86_feature_detected!("avx512vl")
        && std::arch::is_x86_feature_detected!("popcnt")
    {
        // SAFETY: `grow_tree_avx512` only requires these features, which the CPU has reported.
        return unsafe { grow_tree_avx512(ranked, n_classes, cfg, mtry, t) };
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("popcnt")
    {
        // SAFETY: `grow_tree_avx2` only requires these features, which the CPU has reported.
        return unsafe { grow_tree_avx2(ranked, n_classes, cfg, mtry, t) };
    }
    grow_tree_any::<PORTABLE>(ranked, n_classes, cfg, mtry, t)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
fn grow_tree_avx2(
    ranked: &Ranked<'_>,
    n_classes: usize,
    cfg: &ForestConfig,
    mtry: usize,
    t: usize,
) -> Tree {
    grow_tree_any::<AVX2>(ranked, n_classes, cfg, mtry, t)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,popcnt")]
fn grow_tree_avx512(
    ranked: &Ranked<'_>,
    n_classes: usize,
    cfg: &ForestConfig,
    mtry: usize,
    t: usize,
) -> Tree {
    grow_tree_any::<AVX512>(ranked, n_classes, cfg, mtry, t)
}

/// `KERNELS`: [`PORTABLE`], or the vector kernels of [`AVX2`] or [`AVX512`] (only from
/// [`grow_tree_avx2`] and [`grow_tree_avx512`]).
#[inline(always)]
fn grow_tree_any<const KERNELS: u8>(
    ranked: &Ranked<'_>,
    n_classes: usize,
    cfg: &ForestConfig,
    mtry: usize,
    t: usize,
) -> Tree {
    let (n, d) = (ranked.n, ranked.d);
    let mut rng = Rng::new(cfg.seed, t as u64);
    let mut weight = vec![0.0; n];
    if cfg.bootstrap {
        for _ in 0..n {
            weight[rng.below(n)] += 1.0;
        }
    } else {
        weight.iter_mut().for_each(|w| *w = 1.0);
    }
    let pairs: Vec<[f64; 2]> = weight
        .iter()
        .zip(ranked.y)
        .map(|(&w, &c)| [w, if c == 1 { w } else { 0.0 }])
        .collect();
    let wy: Vec<i32> = weight
        .iter()
        .zip(ranked.y)
        .map(|(&w, &c)| 2 * w as i32 + (c == 1) as i32)
        .collect();
    let m = weight.iter().filter(|&&w| w > 0.0).count();
    // Each feature's order restricted to the sample, compacted without branches (16 slots of
    // slack for the last writes: one in the scalar loop, a full vector in the vector ones).
    let mut lists = vec![0u32; d * m + 16];
    #[cfg(target_arch = "x86_64")]
    if KERNELS != PORTABLE {
        let mut keep: Vec<u8> = weight.iter().map(|&w| (w > 0.0) as u8).collect();
        keep.extend([0; 3]);
        for f in 0..d {
            let (src, dst) = (&ranked.order[f * n..(f + 1) * n], &mut lists[f * m..]);
            // SAFETY: `KERNELS` is only set by `grow_tree_avx2` and `grow_tree_avx512`, which
            // have the features; the order holds rows below n, `keep` has 3 bytes of slack and
            // `lists` 16 slots.
            let k = unsafe {
                if KERNELS == AVX512 {
                    grow_avx512::compact(src, &keep, dst)
                } else {
                    grow_avx2::compact(src, &keep, dst)
                }
            };
            debug_assert_eq!(k, m);
        }
    }
    for f in (0..d).filter(|_| KERNELS == PORTABLE) {
        let out = &mut lists[f * m..f * m + m + 1];
        let mut k = 0;
        for &i in &ranked.order[f * n..(f + 1) * n] {
            out[k] = i;
            k += (weight[i as usize] > 0.0) as usize;
        }
    }
    lists.truncate(d * m);
    let mut g = Grow {
        data: ranked,
        n_classes,
        cfg: *cfg,
        mtry,
        weight,
        pairs,
        wy,
        m,
        lists,
        goes_left: vec![0; n + 3],
        scratch: vec![0; 2 * (m + 1) + 16],
        rng,
        tree: Tree {
            nodes: Vec::new(),
            values: Vec::new(),
        },
        features: Vec::with_capacity(d),
        counts: vec![0.0; n_classes],
        left_counts: vec![0.0; n_classes],
    };
    g.grow::<KERNELS>();
    g.tree
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::forest::tests::circle;
    use crate::learn::forest::{Dataset, Forest};

    #[test]
    fn the_portable_tree_builder_grows_the_dispatched_ones_trees() {
        // Continuous features; many ties (values on a coarse grid); and a root heavier than
        // the AVX-512 search's exact range, so that both searches run within one tree.
        let (x, y) = circle(600, 11);
        let ties: Vec<f64> = x.iter().map(|v| (v * 8.0).round() / 8.0).collect();
        let (big, big_y) = circle(2600, 12);
        for (x, y) in [(&x, &y), (&ties, &y), (&big, &big_y)] {
            same_trees_both_ways(x, y.clone());
        }
    }

    fn same_trees_both_ways(x: &[f64], mut y: Vec<u32>) {
        for k in [2, 3] {
            if k == 3 {
                y.iter_mut().step_by(4).for_each(|c| *c = 2);
            }
            let data = Dataset {
                x,
                n_features: 4,
                y: &y,
            };
            let ranked = Ranked::new(data);
            for cfg in [
                ForestConfig::default(),
                ForestConfig {
                    min_samples_leaf: 3,
                    max_depth: Some(6),
                    ..ForestConfig::default()
                },
                ForestConfig {
                    bootstrap: false,
                    ..ForestConfig::default()
                },
            ] {
                for t in 0..5 {
                    let portable = grow_tree_any::<PORTABLE>(&ranked, k, &cfg, 2, t);
                    assert_eq!(
                        portable,
                        grow_tree(&ranked, k, &cfg, 2, t),
                        "{k} classes, tree {t}"
                    );
                    // Each vector build on its own, where this CPU has it (the dispatch above
                    // takes only the widest).
                    #[cfg(target_arch = "x86_64")]
                    {
                        if std::arch::is_x86_feature_detected!("avx2")
                            && std::arch::is_x86_feature_detected!("popcnt")
                        {
                            // SAFETY: the CPU has reported the features.
                            let t2 = unsafe { grow_tree_avx2(&ranked, k, &cfg, 2, t) };
                            assert_eq!(portable, t2, "AVX2: {k} classes, tree {t}");
                        }
                        if std::arch::is_x86_feature_detected!("avx512f")
                            && std::arch::is_x86_feature_detected!("avx512dq")
                            && std::arch::is_x86_feature_detected!("avx512vl")
                            && std::arch::is_x86_feature_detected!("popcnt")
                        {
                            // SAFETY: the CPU has reported the features.
                            let t5 = unsafe { grow_tree_avx512(&ranked, k, &cfg, 2, t) };
                            assert_eq!(portable, t5, "AVX-512: {k} classes, tree {t}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn values_closer_than_the_feature_threshold_are_not_split_apart() {
        // Two classes that differ only by 1e-8 in their one feature: scikit-learn makes no
        // split there, so every tree is a single leaf.
        let x = [1.0, 1.0 + 1e-8, 1.0, 1.0 + 1e-8];
        let f = Forest::fit(
            Dataset {
                x: &x,
                n_features: 1,
                y: &[0, 1, 0, 1],
            },
            2,
            &ForestConfig::default(),
        )
        .unwrap();
        assert!(f.trees.iter().all(|t| t.nodes.len() == 1));
    }
}
