//! Learning which candidates are reachable (DESIGN.md §7).
//!
//! - [`forest`]: the Random Forest with scikit-learn's default semantics and `predict_proba`,
//!   deterministic for a seed whatever the thread count, saved to and loaded from JSON.
//! - [`rng`]: the seeded generator every learning component draws from.
//! - [`strategy`]: random, uncertainty, margin and entropy scores, and the seeded top-k pick.
//!
//! Query-by-committee, the pool-based loop and the paper's protocols build on these (issue 6).

pub mod forest;
pub mod rng;
pub mod strategy;
