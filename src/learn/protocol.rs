//! The splits of the paper's protocols (docs/design.md §7), drawn per repetition seed.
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
#[derive(Debug, Clone, Default, PartialEq)]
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

/// Why a split cannot be drawn: what it lacks, with the numbers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SplitError {
    /// The labelled and held-out sets together need more candidates than there are.
    #[error(
        "the protocols need labelled {labelled} + heldout {heldout} = {} candidates, but the \
         inputs hold {candidates}; lower `labelled` or `heldout`, or record more frames",
        labelled + heldout
    )]
    TooFewCandidates {
        /// Candidates asked for in the labelled set.
        labelled: usize,
        /// Candidates asked for in the held-out set.
        heldout: usize,
        /// Candidates there are.
        candidates: usize,
    },
    /// `test_fraction` leaves no test candidate or fewer than two train candidates.
    #[error(
        "test_fraction {test_fraction} of labelled {labelled} leaves {test} test and {train} \
         train candidates; both need at least one (train two)"
    )]
    TestOrTrainEmpty {
        /// The share of the labelled set kept for testing.
        test_fraction: f64,
        /// Candidates in the labelled set.
        labelled: usize,
        /// Test candidates it leaves.
        test: usize,
        /// Train candidates it leaves.
        train: usize,
    },
    /// Every train candidate has the same label, so no initial set holds both classes.
    #[error(
        "all {train} train candidates of seed {seed} have label {label}; the initial sets need \
         both classes (are the labels all the same?)"
    )]
    OneClass {
        /// Train candidates.
        train: usize,
        /// The repetition's seed.
        seed: u64,
        /// The one label they all have.
        label: u32,
    },
}

/// Draw the split of repetition `seed` over candidates whose oracle labels are `truth` (used only
/// to guarantee both classes in the initial sets, which are labelled anyway).
pub fn draw(truth: &[u32], cfg: &SplitConfig, seed: u64) -> Result<Split, SplitError> {
    let n = truth.len();
    let need = cfg.labelled + cfg.heldout;
    if need > n {
        return Err(SplitError::TooFewCandidates {
            labelled: cfg.labelled,
            heldout: cfg.heldout,
            candidates: n,
        });
    }
    let n_test = (cfg.labelled as f64 * cfg.test_fraction).round() as usize;
    if n_test == 0 || n_test + 2 > cfg.labelled {
        return Err(SplitError::TestOrTrainEmpty {
            test_fraction: cfg.test_fraction,
            labelled: cfg.labelled,
            test: n_test,
            train: cfg.labelled.saturating_sub(n_test),
        });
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
            return Err(SplitError::OneClass {
                train: n_train,
                seed,
                label: first,
            });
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
        assert_eq!(
            e,
            SplitError::TooFewCandidates {
                labelled: 100,
                heldout: 50,
                candidates: 120
            }
        );
        assert_eq!(
            e.to_string(),
            "the protocols need labelled 100 + heldout 50 = 150 candidates, but the inputs hold \
             120; lower `labelled` or `heldout`, or record more frames"
        );
        let e = draw(&vec![1u32; 400], &cfg(), 1).unwrap_err();
        assert!(
            matches!(
                e,
                SplitError::OneClass {
                    train: 80,
                    seed: 1,
                    label: 1
                }
            ),
            "{e:?}"
        );
        assert!(e.to_string().contains("both classes"), "{e}");
        let few_test = SplitConfig {
            test_fraction: 0.001,
            ..cfg()
        };
        let e = draw(&vec![1u32; 400], &few_test, 1).unwrap_err();
        assert_eq!(
            e.to_string(),
            "test_fraction 0.001 of labelled 100 leaves 0 test and 100 train candidates; both \
             need at least one (train two)"
        );
    }
}
