//! The splits of the paper's protocols (DESIGN.md §7), drawn per repetition seed.
//!
//! Every candidate is shuffled with the seed's split stream; the first `labelled` form the
//! labelled set (its last `test_fraction` is the test set, the rest is train), the next `heldout`
//! the held-out set, and what remains (at most `pool`) is protocol B's pool. Train is kept in its
//! shuffled order with both classes among its first two rows, so the initial set of size k — the
//! first k train rows — holds both classes for every k ≥ 2 and the sets of different sizes are
//! nested. Protocol A's pool is the rest of train; protocol B starts from all of train.
//!
//! One split per seed serves every strategy and both protocols: that is the pairing.

use super::rng::Rng;

/// The sizes of a split.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SplitConfig {
    /// Candidates in the labelled set (train + test).
    pub labelled: usize,
    /// Share of the labelled set kept for testing.
    pub test_fraction: f64,
    /// Candidates outside the labelled set and the pool, evaluated at checkpoints.
    pub heldout: usize,
    /// At most this many of the remaining candidates form protocol B's pool (`None`: all).
    pub pool: Option<usize>,
}

/// One repetition's rows (indices into the candidate table).
#[derive(Debug, Clone, PartialEq)]
pub struct Split {
    /// Train rows in their shuffled order (both classes among the first two).
    pub train: Vec<usize>,
    /// Test rows.
    pub test: Vec<usize>,
    /// Held-out rows.
    pub heldout: Vec<usize>,
    /// Protocol B's pool.
    pub rest: Vec<usize>,
}

/// The split stream of a seed (the loop's streams are separate).
const SPLIT_STREAM: u64 = 0x5_9117;

/// Draw the split of repetition `seed` over candidates whose oracle labels are `truth` (used only
/// to guarantee both classes in the initial sets, which are labelled anyway).
pub fn draw(truth: &[u32], cfg: &SplitConfig, seed: u64) -> Result<Split, String> {
    let n = truth.len();
    let need = cfg.labelled + cfg.heldout;
    if need > n {
        return Err(format!(
            "the protocols need labelled {} + heldout {} = {need} candidates, but the inputs hold \
             {n}; lower `labelled` or `heldout`, or record more frames",
            cfg.labelled, cfg.heldout
        ));
    }
    let n_test = (cfg.labelled as f64 * cfg.test_fraction).round() as usize;
    if n_test == 0 || n_test + 2 > cfg.labelled {
        return Err(format!(
            "test_fraction {} of labelled {} leaves {n_test} test and {} train candidates; both \
             need at least one (train two)",
            cfg.test_fraction,
            cfg.labelled,
            cfg.labelled.saturating_sub(n_test)
        ));
    }
    let mut rng = Rng::new(seed, SPLIT_STREAM);
    let mut order: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = rng.below(i + 1);
        order.swap(i, j);
    }
    let n_train = cfg.labelled - n_test;
    let mut train = order[..n_train].to_vec();
    let test = order[n_train..cfg.labelled].to_vec();
    let heldout = order[cfg.labelled..need].to_vec();
    let mut rest = order[need..].to_vec();
    if let Some(p) = cfg.pool {
        rest.truncate(p);
    }
    let first = truth[train[0]];
    match train.iter().position(|&r| truth[r] != first) {
        Some(j) => train.swap(1, j),
        None => {
            return Err(format!(
                "all {n_train} train candidates of seed {seed} have label {first}; the initial \
                 sets need both classes (are the labels all the same?)"
            ));
        }
    }
    Ok(Split {
        train,
        test,
        heldout,
        rest,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> SplitConfig {
        SplitConfig {
            labelled: 100,
            test_fraction: 0.2,
            heldout: 50,
            pool: Some(60),
        }
    }

    #[test]
    fn sets_are_disjoint_sized_and_reproducible() {
        let truth: Vec<u32> = (0..400).map(|i| (i % 7 == 0) as u32).collect();
        let s = draw(&truth, &cfg(), 1).expect("split");
        assert_eq!(
            (s.train.len(), s.test.len(), s.heldout.len(), s.rest.len()),
            (80, 20, 50, 60)
        );
        let mut all: Vec<usize> = [&s.train, &s.test, &s.heldout, &s.rest]
            .iter()
            .flat_map(|v| v.iter().copied())
            .collect();
        all.sort_unstable();
        all.dedup();
        assert_eq!(all.len(), 210);
        assert_ne!(truth[s.train[0]], truth[s.train[1]], "both classes first");
        assert_eq!(s, draw(&truth, &cfg(), 1).expect("split"));
        assert_ne!(s.train, draw(&truth, &cfg(), 2).expect("split").train);
    }

    #[test]
    fn too_few_candidates_or_one_class_is_a_clear_error() {
        let truth = vec![1u32; 120];
        let e = draw(&truth, &cfg(), 1).unwrap_err();
        assert!(e.contains("150 candidates") && e.contains("120"), "{e}");
        let e = draw(&vec![1u32; 400], &cfg(), 1).unwrap_err();
        assert!(e.contains("both classes"), "{e}");
    }
}
