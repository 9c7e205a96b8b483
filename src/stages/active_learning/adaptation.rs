//! Protocol C: adapting a forest to a new orchard configuration (the abstract's "label-efficient
//! adaptation to new orchard configurations", which the paper's experiments do not show).
//!
//! The candidates carry their session's orchard configuration (the experiment's third input, a
//! source's sessions table). For every ordered pair (source S, target T) and repetition r, S's
//! and T's candidates are each split as protocol A splits the whole pool (seed `seed + r`,
//! `labelled` = train + test, `heldout`). Then, querying T's train rows with T's oracle and
//! measuring on T's test and held-out rows:
//!
//! * **warm** starts from S's whole train set (labelled on S, as protocol A labels it): the
//!   forest the robot brings from the last orchard;
//! * **cold** starts from the first `cold_initial` rows of T's train set (both classes), as a
//!   new model on T would: training on T from scratch, by active learning;
//!
//! for every strategy (random is the baseline). The **reference** is a forest fit on all of T's
//! train rows (every label of T's pool): `labels_to_reference` is the number of T labels a loop
//! needs before its held-out accuracy is within `within_points` of the reference's, per seed.
//! Labels on T count the queries for a warm start and the initial set plus the queries for a
//! cold one.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Where an adaptation loop starts.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum StartName {
    /// From the source's labelled train set.
    Warm,
    /// From a few target labels.
    Cold,
}

impl StartName {
    /// The name in pipeline files and tables.
    pub fn as_str(self) -> &'static str {
        match self {
            StartName::Warm => "warm",
            StartName::Cold => "cold",
        }
    }
}

/// Protocol C's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ProtocolC {
    /// The orchard configurations (names as in the sessions table's `config` column): every
    /// ordered pair of them is a (source, target) pair, unless `pairs` lists them.
    pub configs: Vec<String>,
    /// The (source, target) pairs, instead of every ordered pair of `configs`.
    pub pairs: Vec<[String; 2]>,
    /// The starts to run.
    #[schemars(length(min = 1))]
    pub starts: Vec<StartName>,
    /// Target labels a cold start begins with (both classes guaranteed).
    #[schemars(range(min = 2))]
    pub cold_initial: u32,
    /// Query budgets on the target; each is read off one loop run to the largest.
    #[schemars(length(min = 1))]
    pub budgets: Vec<u32>,
    /// Queries per round.
    #[schemars(range(min = 1))]
    pub batch: u32,
    /// Evaluate the held-out set every this many queries (and at every budget).
    #[schemars(range(min = 1))]
    pub heldout_every: u32,
    /// A loop has reached the reference when its held-out accuracy is at most this many points
    /// below the reference forest's (fit on all of the target's train rows).
    #[schemars(range(min = 0.0, max = 100.0))]
    pub within_points: f64,
}

impl Default for ProtocolC {
    fn default() -> Self {
        ProtocolC {
            configs: Vec::new(),
            pairs: Vec::new(),
            starts: vec![StartName::Warm, StartName::Cold],
            cold_initial: 10,
            budgets: vec![50, 100, 200],
            batch: 10,
            heldout_every: 10,
            within_points: 1.0,
        }
    }
}

impl ProtocolC {
    /// The (source, target) pairs, in order.
    pub fn pair_list(&self) -> Vec<(String, String)> {
        if !self.pairs.is_empty() {
            return self
                .pairs
                .iter()
                .map(|[s, t]| (s.clone(), t.clone()))
                .collect();
        }
        let mut v = Vec::new();
        for s in &self.configs {
            for t in &self.configs {
                if s != t {
                    v.push((s.clone(), t.clone()));
                }
            }
        }
        v
    }

    /// The configurations the pairs name, sorted, once each.
    pub fn named_configs(&self) -> Vec<String> {
        let mut v: Vec<String> = self
            .pair_list()
            .into_iter()
            .flat_map(|(s, t)| [s, t])
            .collect();
        v.sort();
        v.dedup();
        v
    }

    /// Config checks that need no data: a message for `protocol_c`.
    pub fn check(&self, train: usize) -> Result<(), String> {
        let pairs = self.pair_list();
        if pairs.is_empty() {
            return Err(
                "names no (source, target) pair: list two or more `configs`, or `pairs`".into(),
            );
        }
        if let Some((s, _)) = pairs.iter().find(|(s, t)| s == t) {
            return Err(format!("the pair ({s}, {s}) adapts a configuration to itself"));
        }
        let mut seen = pairs.clone();
        seen.sort();
        seen.dedup();
        if seen.len() != pairs.len() {
            return Err("lists a (source, target) pair twice".into());
        }
        if self.cold_initial < 2 {
            return Err(format!(
                "cold_initial {} cannot hold both classes; use 2 or more",
                self.cold_initial
            ));
        }
        let budget = self.budgets.iter().copied().max().unwrap_or(0) as usize;
        if self.budgets.contains(&0) {
            return Err("a budget of 0 asks nothing".into());
        }
        if self.cold_initial as usize + budget > train {
            return Err(format!(
                "cold_initial {} + budget {budget} exceeds the target's {train} train candidates",
                self.cold_initial
            ));
        }
        if let Some(b) = self.budgets.iter().find(|&&b| b % self.batch.max(1) != 0) {
            return Err(format!(
                "budget {b} is not a multiple of the batch {}; a curve has points only after \
                 whole batches",
                self.batch
            ));
        }
        let mut b = self.budgets.clone();
        b.sort_unstable();
        b.dedup();
        if b.len() != self.budgets.len() {
            return Err("`budgets` lists a value twice".into());
        }
        let mut s = self.starts.clone();
        s.sort();
        s.dedup();
        if s.len() != self.starts.len() {
            return Err("`starts` lists a start twice".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_ordered_pair_of_the_configurations_is_a_pair() {
        let c = ProtocolC {
            configs: vec!["a".into(), "b".into(), "c".into()],
            ..ProtocolC::default()
        };
        let p = c.pair_list();
        assert_eq!(p.len(), 6);
        assert!(p.contains(&("c".into(), "a".into())));
        assert_eq!(c.named_configs(), vec!["a", "b", "c"]);
        assert!(c.check(800).is_ok());
        let e = ProtocolC::default().check(800).unwrap_err();
        assert!(e.contains("names no (source, target) pair"), "{e}");
        let twice = ProtocolC {
            pairs: vec![["a".into(), "b".into()], ["a".into(), "b".into()]],
            ..ProtocolC::default()
        };
        assert_eq!(twice.check(800).unwrap_err(), "lists a (source, target) pair twice");
        assert!(c.check(100).unwrap_err().contains("exceeds the target's 100 train"));
    }
}
