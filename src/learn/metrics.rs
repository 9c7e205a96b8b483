//! Binary classification metrics with reachable as the positive class (docs/design.md §7).
//!
//! Written here rather than taken from smartcore: smartcore 0.7's metrics take `Vec`s of its own
//! number traits and its ROC AUC has no tie handling; these are a few lines each, and the tests
//! pin them to hand-computed values (and scikit-learn's conventions: precision of a classifier
//! that predicts no positive is 0, the AUC of a one-class test set is undefined).

/// The metrics of one evaluation.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Metrics {
    /// Share of rows predicted right.
    pub accuracy: f64,
    /// TP / (TP + FP); 0 when nothing is predicted positive (scikit-learn's `zero_division=0`).
    pub precision: f64,
    /// TP / (TP + FN); 0 when there is no positive row.
    pub recall: f64,
    /// Harmonic mean of precision and recall (0 when both are 0).
    pub f1: f64,
    /// Area under the ROC curve of p(positive), ties counted half; NaN when the rows hold only
    /// one class.
    pub auc: f64,
    /// Share of rows predicted negative (p1 ≤ threshold): what a filter would reject.
    pub rejected: f64,
}

/// Metrics of `p1` (probability of class 1 per row) against `truth` (0 or 1), predicting
/// positive when p1 > `threshold`.
pub fn binary(p1: &[f64], truth: &[u32], threshold: f64) -> Metrics {
    let (mut tp, mut fp, mut tn, mut fne) = (0usize, 0usize, 0usize, 0usize);
    for (&p, &t) in p1.iter().zip(truth) {
        match (p > threshold, t == 1) {
            (true, true) => tp += 1,
            (true, false) => fp += 1,
            (false, false) => tn += 1,
            (false, true) => fne += 1,
        }
    }
    let n = (tp + fp + tn + fne).max(1) as f64;
    let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    let precision = ratio(tp, tp + fp);
    let recall = ratio(tp, tp + fne);
    let f1 = if precision + recall > 0.0 {
        2.0 * precision * recall / (precision + recall)
    } else {
        0.0
    };
    Metrics {
        accuracy: (tp + tn) as f64 / n,
        precision,
        recall,
        f1,
        auc: roc_auc(p1, truth),
        rejected: (tn + fne) as f64 / n,
    }
}

/// ROC AUC as the Mann–Whitney statistic: the chance that a random positive scores above a random
/// negative, ties counting one half. NaN when either class is missing.
pub fn roc_auc(p1: &[f64], truth: &[u32]) -> f64 {
    let mut rows: Vec<(f64, bool)> = p1.iter().zip(truth).map(|(&p, &t)| (p, t == 1)).collect();
    rows.sort_by(|a, b| a.0.total_cmp(&b.0));
    let pos = rows.iter().filter(|r| r.1).count();
    let neg = rows.len() - pos;
    if pos == 0 || neg == 0 {
        return f64::NAN;
    }
    // Sum of the positives' mid-ranks (1-based).
    let mut rank_sum = 0.0;
    let mut i = 0;
    while i < rows.len() {
        let mut j = i;
        while j + 1 < rows.len() && rows[j + 1].0 == rows[i].0 {
            j += 1;
        }
        let mid = (i + j) as f64 / 2.0 + 1.0;
        rank_sum += mid * rows[i..=j].iter().filter(|r| r.1).count() as f64;
        i = j + 1;
    }
    let u = rank_sum - (pos * (pos + 1)) as f64 / 2.0;
    u / (pos as f64 * neg as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_match_a_hand_counted_confusion_matrix() {
        // TP 2, FP 1, TN 1, FN 1.
        let p = [0.9, 0.8, 0.7, 0.2, 0.1];
        let t = [1, 1, 0, 0, 1];
        let m = binary(&p, &t, 0.5);
        assert_eq!(m.accuracy, 0.6);
        assert!((m.precision - 2.0 / 3.0).abs() < 1e-12);
        assert!((m.recall - 2.0 / 3.0).abs() < 1e-12);
        assert!((m.f1 - 2.0 / 3.0).abs() < 1e-12);
        // Positives 0.9, 0.8, 0.1 against negatives 0.7, 0.2: 4 of 6 pairs ordered right.
        assert!((m.auc - 4.0 / 6.0).abs() < 1e-12);
    }

    #[test]
    fn ties_count_half_and_one_class_has_no_auc() {
        assert_eq!(roc_auc(&[0.5, 0.5], &[1, 0]), 0.5);
        assert_eq!(roc_auc(&[0.1, 0.9], &[0, 1]), 1.0);
        assert!(roc_auc(&[0.1, 0.9], &[1, 1]).is_nan());
        let none_positive = binary(&[0.1, 0.2], &[1, 0], 0.5);
        assert_eq!(none_positive.precision, 0.0);
        assert_eq!(none_positive.f1, 0.0);
        assert_eq!(none_positive.accuracy, 0.5);
    }
}
