//! A frame's few rows scored QuickScorer's way (Lucchese et al., SIGIR 2015): no walk down the
//! trees, so no branch on the data at every node.
//!
//! A tree's leaves are numbered left to right (bit 0: its leftmost leaf). A row's test at a
//! split is false when its value is not ≤ the threshold (NaN included), and then none of the
//! split's left-subtree leaves can be the row's leaf; when it is true, none of its right
//! subtree's. The row's leaf in a tree is the leftmost leaf left once its false tests have
//! cleared their left subtrees, and equally the rightmost left once its true tests have cleared
//! their right subtrees. Each tree's state is one word (`u32` when every tree has at most 32
//! leaves, as the paper's filter model has, else `u64`), so the forest (trees of at most 64
//! leaves) is scored without walking it. For every feature, the forest's splits on it are kept
//! sorted by threshold, each with its tree and the leaves each outcome keeps; a row's false tests
//! on a feature are the prefix of that list below its value (a binary search), its true tests
//! the rest.
//!
//! Two ways to apply them:
//! - **The table** ([`Prefix`]), when it fits in 4 MiB: a forest fitted on a few hundred labels
//!   has at most that many distinct thresholds a feature, so for every feature and distinct
//!   threshold the words that the false tests below it leave are tabled. A row does one binary
//!   search a feature and ANDs one table row (`n_trees` words, a vectorised loop) into its words.
//! - **The walk**, otherwise: a row walks whichever kind of test it has fewer of (the same kind in
//!   every tree: the two cannot be mixed within a tree), clearing bits in its trees' words one
//!   split at a time.
//!
//! On `filter_eval`'s orchard model (100 trees, 2,196 splits, 150 labels) a frame's 14 rows took
//! 1.69 µs a row with the walk of the false tests alone, 1.37 with the shorter side and about
//! 1.0 with the table (benches/README.md). Applying a split to all of a frame's rows at once (the
//! vectorised variant, SIGIR 2016) was measured slower: a batch walks each list up to its largest
//! value, a row only to its own; so were the 9 searches run in lockstep. The table's search is
//! branch-free ([`below`], the walk's too): a branching one is faster only on rows the predictor
//! has seen many times, as a benchmark replays them and a robot does not.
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
    /// The number of the highest leaf still possible.
    fn highest(self) -> u32;
}

impl Mask for u32 {
    const ALL: Self = u32::MAX;
    fn lowest(self) -> u32 {
        self.trailing_zeros()
    }
    fn highest(self) -> u32 {
        31 - self.leading_zeros()
    }
}

impl Mask for u64 {
    const ALL: Self = u64::MAX;
    fn lowest(self) -> u32 {
        self.trailing_zeros()
    }
    fn highest(self) -> u32 {
        63 - self.leading_zeros()
    }
}

/// What the splits' tests keep and each tree's leaves, in the width the trees need.
#[derive(Debug, Clone)]
enum Keeps {
    /// Every tree has at most 32 leaves.
    Narrow(Masks<u32>),
    /// Some tree has 33 to 64 leaves.
    Wide(Masks<u64>),
}

/// At most this many tree words in a [`Prefix`] table (4 MiB of `u32`); a forest whose table
/// would be larger walks its splits.
const PREFIX_WORDS: usize = 1 << 20;

/// The tree words a row's false tests on one feature leave, for every place its value can take
/// among that feature's distinct thresholds: a forest fitted on a few hundred labels has at most
/// that many distinct thresholds a feature (midpoints between the labels' values), so the table
/// is small, and a row ANDs 9 rows of it (one a feature, each `n_trees` words, a loop the
/// compiler vectorises) instead of clearing its splits one by one.
#[derive(Debug, Clone)]
struct Prefix<M> {
    /// `cuts[cut_starts[f]..cut_starts[f + 1]]`: feature `f`'s distinct thresholds, ascending.
    cuts: Vec<f32>,
    cut_starts: Vec<usize>,
    /// Row `cut_starts[f] + f + k` (`n_trees` words from `(cut_starts[f] + f + k) * n_trees`):
    /// the words after the false tests of every split on `f` whose threshold is below the
    /// `k`-th distinct one (all of them when `k` is their count; none when 0).
    masks: Vec<M>,
}

impl Prefix<u64> {
    /// The table of the sorted splits (`thresholds`, `on_false`, `starts` as in [`Quick`]), or
    /// `None` when it would hold more than `cap` words.
    fn new(
        thresholds: &[f32],
        on_false: &[(u32, u64)],
        starts: &[usize],
        n_trees: usize,
        cap: usize,
    ) -> Option<Self> {
        let (mut cuts, mut cut_starts, mut masks) = (Vec::new(), vec![0], Vec::new());
        for f in 0..starts.len() - 1 {
            let mut words = vec![u64::MAX; n_trees];
            masks.extend_from_slice(&words);
            let (mut i, end) = (starts[f], starts[f + 1]);
            while i < end {
                let cut = thresholds[i];
                while i < end && thresholds[i] == cut {
                    let (tree, keep) = on_false[i];
                    words[tree as usize] &= keep;
                    i += 1;
                }
                cuts.push(cut);
                if masks.len() + n_trees > cap {
                    return None;
                }
                masks.extend_from_slice(&words);
            }
            cut_starts.push(cuts.len());
        }
        Some(Prefix {
            cuts,
            cut_starts,
            masks,
        })
    }

    fn narrow(&self) -> Prefix<u32> {
        Prefix {
            cuts: self.cuts.clone(),
            cut_starts: self.cut_starts.clone(),
            masks: self.masks.iter().map(|&k| k as u32).collect(),
        }
    }
}

/// The masks of one width. `on_false[i]` and `on_true[i]` belong to the split at
/// `thresholds[i]`: its tree and the leaves its test keeps, one load for both (the pair is what a
/// walk reads at each split).
#[derive(Debug, Clone)]
struct Masks<M> {
    /// A split's false test keeps every leaf but its left subtree's.
    on_false: Vec<(u32, M)>,
    /// A split's true test keeps every leaf but its right subtree's.
    on_true: Vec<(u32, M)>,
    /// A tree's leaves: its bits `0..leaves`.
    leaves: Vec<M>,
    /// The false tests' table, when it fits [`PREFIX_WORDS`].
    prefix: Option<Prefix<M>>,
}

impl Masks<u64> {
    fn narrow(&self) -> Masks<u32> {
        // The high half of a narrow tree's mask is all ones or all zeros (no leaf there): drop it.
        let cut = |v: &[(u32, u64)]| v.iter().map(|&(t, k)| (t, k as u32)).collect();
        Masks {
            on_false: cut(&self.on_false),
            on_true: cut(&self.on_true),
            leaves: self.leaves.iter().map(|&k| k as u32).collect(),
            prefix: self.prefix.as_ref().map(Prefix::narrow),
        }
    }
}

/// A split, in its feature's list.
#[derive(Debug, Clone, Copy)]
struct Split {
    threshold: f32,
    tree: u32,
    /// The leaves still possible when the test is false: every leaf but the left subtree's.
    keep: u64,
    /// The leaves still possible when the test is true: every leaf but the right subtree's.
    keep_true: u64,
}

/// A two-class forest of trees with at most 64 leaves, laid out for QuickScorer.
#[derive(Debug, Clone)]
pub(super) struct Quick {
    /// `thresholds[starts[f]..starts[f + 1]]`: the thresholds of the splits on feature `f`,
    /// ascending; `keeps`' masks at the same places.
    thresholds: Vec<f32>,
    keeps: Keeps,
    starts: Vec<usize>,
    /// `values[leaf_starts[t] + j]`: p(class 1) of tree `t`'s leaf `j` (left to right).
    values: Vec<f64>,
    leaf_starts: Vec<usize>,
}

impl Quick {
    /// The layout of `f` (two classes), or `None` when a tree has more than 64 leaves.
    pub(super) fn new(f: &Forest) -> Option<Self> {
        Self::with_table_cap(f, PREFIX_WORDS)
    }

    /// [`Quick::new`] with a table of at most `cap` words (0: rows always walk the splits).
    fn with_table_cap(f: &Forest, cap: usize) -> Option<Self> {
        let mut per_feature: Vec<Vec<Split>> = vec![Vec::new(); f.n_features];
        let mut values = Vec::new();
        let mut leaf_starts = Vec::with_capacity(f.trees.len());
        let mut tree_leaves = Vec::with_capacity(f.trees.len());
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
            tree_leaves.push(bits(0, leaves));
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
                    let (right_first, right_end) = range[n.next as usize];
                    per_feature[n.feature as usize].push(Split {
                        threshold: n.threshold,
                        tree: ti as u32,
                        keep: !bits(first, end),
                        keep_true: !bits(right_first, right_end),
                    });
                }
            }
        }
        let mut thresholds = Vec::new();
        let (mut on_false, mut on_true) = (Vec::new(), Vec::new());
        let mut starts = vec![0];
        for mut s in per_feature {
            // Thresholds are finite (fitted midpoints); the sort is by value, ties by tree.
            s.sort_by(|a, b| a.threshold.total_cmp(&b.threshold));
            thresholds.extend(s.iter().map(|s| s.threshold));
            on_false.extend(s.iter().map(|s| (s.tree, s.keep)));
            on_true.extend(s.iter().map(|s| (s.tree, s.keep_true)));
            starts.push(thresholds.len());
        }
        let prefix = Prefix::new(&thresholds, &on_false, &starts, f.trees.len(), cap);
        let masks = Masks {
            on_false,
            on_true,
            leaves: tree_leaves,
            prefix,
        };
        let keeps = if most_leaves <= 32 {
            Keeps::Narrow(masks.narrow())
        } else {
            Keeps::Wide(masks)
        };
        Some(Quick {
            thresholds,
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

    fn score<M: Mask>(&self, m: &Masks<M>, x: &[f64], d: usize, tree_block: usize) -> Vec<f64> {
        if let Some(p) = &m.prefix {
            return self.score_table(p, x, d, tree_block);
        }
        let n_trees = self.leaf_starts.len();
        let mut possible = vec![M::ALL; n_trees];
        let mut split_at = vec![0usize; d];
        let mut out = Vec::with_capacity(x.len() / d * 2);
        for row in x.chunks(d) {
            // For every feature, its false tests (the thresholds below the value) are a prefix
            // of the sorted list and its true tests the rest. A row's leaf in a tree is the
            // leftmost leaf its false tests leave, and also the rightmost its true tests leave:
            // the row walks whichever kind it has fewer of, the same kind in every tree.
            let mut false_tests = 0;
            for (f, &v) in row.iter().enumerate() {
                let list = &self.thresholds[self.starts[f]..self.starts[f + 1]];
                split_at[f] = below(list, compared(v));
                false_tests += split_at[f];
            }
            let walk_false = 2 * false_tests <= self.thresholds.len();
            let keeps = if walk_false {
                possible.fill(M::ALL);
                &m.on_false
            } else {
                possible.copy_from_slice(&m.leaves);
                &m.on_true
            };
            for (f, &at) in split_at.iter().enumerate() {
                let (start, end) = (self.starts[f], self.starts[f + 1]);
                let tests = if walk_false {
                    start..start + at
                } else {
                    start + at..end
                };
                for &(tree, keep) in &keeps[tests] {
                    possible[tree as usize] &= keep;
                }
            }
            let p1 = self.sum_leaves(&possible, walk_false, tree_block);
            out.push(1.0 - p1);
            out.push(p1);
        }
        out
    }

    /// [`Quick::score`] with the false tests' table: per row and feature, a binary search among
    /// the feature's distinct thresholds and one AND of a table row into the trees' words.
    fn score_table<M: Mask>(
        &self,
        p: &Prefix<M>,
        x: &[f64],
        d: usize,
        tree_block: usize,
    ) -> Vec<f64> {
        let n_trees = self.leaf_starts.len();
        let mut words = vec![M::ALL; n_trees];
        let mut out = Vec::with_capacity(x.len() / d * 2);
        for row in x.chunks(d) {
            words.fill(M::ALL);
            for (f, &v) in row.iter().enumerate() {
                let (first, end) = (p.cut_starts[f], p.cut_starts[f + 1]);
                let k = below(&p.cuts[first..end], compared(v));
                let at = (first + f + k) * n_trees;
                for (w, &m) in words.iter_mut().zip(&p.masks[at..at + n_trees]) {
                    *w &= m;
                }
            }
            let p1 = self.sum_leaves(&words, true, tree_block);
            out.push(1.0 - p1);
            out.push(p1);
        }
        out
    }

    /// p(class 1) of a row whose trees' possible leaves are `words`: each tree's lowest leaf
    /// left (`lowest`) or its highest, summed as the row walk sums them.
    fn sum_leaves<M: Mask>(&self, words: &[M], lowest: bool, tree_block: usize) -> f64 {
        let (mut acc, mut block, mut votes) = (0.0f64, 0.0f64, 0u32);
        // Block by block (a chunk, not `t % tree_block`: no division a tree).
        let blocks = words
            .chunks(tree_block)
            .zip(self.leaf_starts.chunks(tree_block));
        for (i, (words, starts)) in blocks.enumerate() {
            if i > 0 {
                acc += std::mem::take(&mut block);
            }
            for (&p, &first) in words.iter().zip(starts) {
                let leaf = if lowest { p.lowest() } else { p.highest() };
                let v = self.values[first + leaf as usize];
                // Pure class-1 leaves are whole votes; the others add to the block (adding a
                // pure class-0 leaf's +0 changes no bit), without a branch on the leaf.
                let one = v == 1.0;
                votes += u32::from(one);
                block += if one { 0.0 } else { v };
            }
        }
        (acc + block + votes as f64) * (1.0 / self.leaf_starts.len() as f64)
    }
}

/// A row's value as the forest compares it: f32, as it was fitted; NaN is ≤ nothing, so it
/// counts as above every (finite) threshold.
fn compared(v: f64) -> f32 {
    let v = v as f32;
    if v.is_nan() { f32::INFINITY } else { v }
}

/// How many of the ascending `list` lie below `v`: a binary search whose steps pick the next
/// half by a select, not a branch. A frame's values are new to the branch predictor, and a
/// branching search mispredicts about every other step: on `filter_eval`'s model it cost 1.22–1.41
/// µs a row on rows seen a few times against 0.87 on rows replayed hundreds of times, this search
/// 1.01–1.04 µs on both.
fn below(list: &[f32], v: f32) -> usize {
    if list.is_empty() {
        return 0;
    }
    let (mut base, mut size) = (0, list.len());
    while size > 1 {
        let half = size / 2;
        let mid = base + half;
        base = if list[mid] < v { mid } else { base };
        size -= half;
    }
    base + usize::from(list[base] < v)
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
        // (blocks of 25 and of 2), at several batch sizes; the table and the walk of the splits.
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
            let narrow = matches!(&q.keeps, super::Keeps::Narrow(m) if m.prefix.is_some());
            let wide = matches!(&q.keeps, super::Keeps::Wide(m) if m.prefix.is_some());
            assert!(
                narrow || wide,
                "{train} rows, {trees} trees: the table fits"
            );
            widths.push(narrow);
            // Walking the splits instead of the table (a cap of 0 words).
            let walk = super::Quick::with_table_cap(&f, 0).unwrap();
            assert!(match &walk.keeps {
                super::Keeps::Narrow(m) => m.prefix.is_none(),
                super::Keeps::Wide(m) => m.prefix.is_none(),
            });
            let (mut rows, _) = circle(SMALL_BATCH, 22);
            rows[1] = f64::NAN;
            rows[6] = f64::NEG_INFINITY;
            rows[11] = f64::INFINITY;
            // Values on a threshold (the test `≤` is true there), on every feature.
            for (i, v) in rows[16..40].iter_mut().enumerate() {
                *v = f64::from(q.thresholds[(i * 37) % q.thresholds.len()]);
            }
            for batch in [1, 2, 8, 14, SMALL_BATCH] {
                let x = &rows[..batch * 4];
                let want = f.predict_proba_rows(x);
                let at = format!("{train} rows, {trees} trees, batch {batch}");
                assert_eq!(f.predict_proba(x).unwrap(), want, "{at}");
                assert_eq!(walk.predict_proba(x, 4, f.tree_block()), want, "{at}, walk");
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
    fn below_counts_the_thresholds_under_a_value() {
        let list = [-1.0f32, 0.0, 0.0, 2.5, 7.0];
        for v in [
            -2.0f32,
            -1.0,
            -0.5,
            0.0,
            1.0,
            2.5,
            3.0,
            7.0,
            8.0,
            f32::INFINITY,
        ] {
            for n in 0..=list.len() {
                let want = list[..n].iter().filter(|&&t| t < v).count();
                assert_eq!(super::below(&list[..n], v), want, "v = {v}, {n} thresholds");
            }
        }
    }

    #[test]
    fn a_leaf_range_is_its_bits() {
        assert_eq!(super::bits(0, 1), 1);
        assert_eq!(super::bits(2, 5), 0b11100);
        assert_eq!(super::bits(0, 64), u64::MAX);
        assert_eq!(super::bits(63, 64), 1 << 63);
    }
}
