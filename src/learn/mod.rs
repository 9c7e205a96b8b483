//! Learning which candidates are reachable (docs/design.md §7).
//!
//! - [`forest`]: the Random Forest with scikit-learn's default semantics and `predict_proba`,
//!   deterministic for a seed whatever the thread count, saved to and loaded from JSON.
//! - [`rng`]: the seeded generator every learning component draws from.
//! - [`strategy`]: random, uncertainty, margin and entropy scores, and the seeded top-k pick.
//! - [`committee`]: query by committee (vote entropy, KL max-disagreement).
//! - [`pool`]: the pool-based loop with its counting oracle.
//! - [`protocol`]: the paper's splits per repetition seed.
//! - [`metrics`], [`stats`]: what the experiment tables report.

pub mod committee;
pub mod forest;
pub mod metrics;
pub mod pool;
pub mod protocol;
pub mod rng;
pub mod stats;
pub mod strategy;
