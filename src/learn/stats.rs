//! The statistics the experiment tables report over repeated seeds (docs/design.md §7): mean, sample
//! standard deviation and a 95 % Student-t interval; the paired Wilcoxon signed-rank test; Holm's
//! step-down correction; the normalised area under a learning curve.
//!
//! The Wilcoxon test is two-sided with zero differences dropped (SciPy's `zero_method="wilcox"`);
//! it uses the exact null distribution when at most 50 differences remain and none tie, else the
//! normal approximation with the tie correction and no continuity correction (SciPy's
//! `method="approx"`, R's `wilcox.test(exact = FALSE, correct = FALSE)`): the exact distribution
//! is only exact without ties, and accuracies on a 200-row test set tie often. Distribution functions come from
//! `statrs`; the exact signed-rank distribution is a small dynamic programme written here, as no
//! kept crate offers it.

use statrs::distribution::{ContinuousCDF, Normal, StudentsT};

/// Mean, spread and 95 % confidence interval of one quantity over seeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// Number of finite values summarised.
    pub n: usize,
    /// Their mean (NaN when there are none).
    pub mean: f64,
    /// Sample standard deviation (n − 1; NaN for a single value).
    pub std: f64,
    /// Lower end of the 95 % Student-t interval of the mean.
    pub ci_lo: f64,
    /// Upper end.
    pub ci_hi: f64,
}

/// Summarise the finite values of `xs` (NaNs — an undefined AUC, say — are left out).
pub fn summary(xs: &[f64]) -> Summary {
    let v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    let n = v.len();
    if n == 0 {
        return Summary {
            n,
            mean: f64::NAN,
            std: f64::NAN,
            ci_lo: f64::NAN,
            ci_hi: f64::NAN,
        };
    }
    let mean = v.iter().sum::<f64>() / n as f64;
    if n == 1 {
        // One value has no spread to estimate: the interval is undefined, not zero-width.
        return Summary {
            n,
            mean,
            std: f64::NAN,
            ci_lo: f64::NAN,
            ci_hi: f64::NAN,
        };
    }
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let std = var.sqrt();
    let t = StudentsT::new(0.0, 1.0, (n - 1) as f64)
        .map(|d| d.inverse_cdf(0.975))
        .unwrap_or(1.96);
    let half = t * std / (n as f64).sqrt();
    Summary {
        n,
        mean,
        std,
        ci_lo: mean - half,
        ci_hi: mean + half,
    }
}

/// Two-sided p-value of the paired Wilcoxon signed-rank test of `a` against `b` (pairs with a NaN
/// are left out). 1 when no pair differs.
pub fn wilcoxon(a: &[f64], b: &[f64]) -> f64 {
    let mut d: Vec<f64> = a
        .iter()
        .zip(b)
        // Rounded to 1e-9 so that differences equal in exact arithmetic (accuracies are k/200)
        // tie as they should, whatever the last bit of the subtraction.
        .map(|(x, y)| ((x - y) * 1e9).round() / 1e9)
        .filter(|d| d.is_finite() && *d != 0.0)
        .collect();
    let n = d.len();
    if n == 0 {
        return 1.0;
    }
    d.sort_by(|x, y| x.abs().total_cmp(&y.abs()));
    // Mid-ranks of |d| (1-based), and the tie groups' sizes.
    let mut ranks = vec![0.0; n];
    let mut tie_term = 0.0;
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && d[j + 1].abs() == d[i].abs() {
            j += 1;
        }
        let mid = (i + j) as f64 / 2.0 + 1.0;
        ranks[i..=j].iter_mut().for_each(|r| *r = mid);
        let t = (j - i + 1) as f64;
        tie_term += t * t * t - t;
        i = j + 1;
    }
    let w_plus: f64 = d
        .iter()
        .zip(&ranks)
        .filter(|(d, _)| **d > 0.0)
        .map(|(_, r)| r)
        .sum();
    let total = (n * (n + 1)) as f64 / 2.0;
    if n <= 50 && tie_term == 0.0 {
        let t = w_plus.min(total - w_plus).round() as usize;
        return (2.0 * exact_lower_tail(n, t)).min(1.0);
    }
    let mean = total / 2.0;
    let var = (n * (n + 1) * (2 * n + 1)) as f64 / 24.0 - tie_term / 48.0;
    if var <= 0.0 {
        return 1.0;
    }
    let z = (w_plus - mean) / var.sqrt();
    let normal = Normal::standard();
    (2.0 * normal.cdf(-z.abs())).min(1.0)
}

/// P(W ≤ t) for the signed-rank statistic of `n` untied differences under the null: the number of
/// subsets of {1..n} with sum ≤ t, over 2ⁿ.
fn exact_lower_tail(n: usize, t: usize) -> f64 {
    let max = n * (n + 1) / 2;
    // ways[s] / 2^k: probabilities, kept normalised as ranks are added (no overflow at n = 50).
    let mut ways = vec![0.0f64; max + 1];
    ways[0] = 1.0;
    for k in 1..=n {
        for s in (k..=max).rev() {
            ways[s] = 0.5 * (ways[s] + ways[s - k]);
        }
        for w in ways[..k].iter_mut() {
            *w *= 0.5;
        }
    }
    ways[..=t.min(max)].iter().sum()
}

/// Holm's step-down adjustment of `p` (family-wise error), in the input order. NaNs stay NaN and
/// do not count toward the family.
pub fn holm(p: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..p.len()).filter(|&i| p[i].is_finite()).collect();
    idx.sort_by(|&a, &b| p[a].total_cmp(&p[b]));
    let m = idx.len();
    let mut out = vec![f64::NAN; p.len()];
    let mut running = 0.0f64;
    for (rank, &i) in idx.iter().enumerate() {
        let adj = ((m - rank) as f64 * p[i]).min(1.0);
        running = running.max(adj);
        out[i] = running;
    }
    out
}

/// The area under a learning curve (`y` against `x`, x increasing) by the trapezoid rule, divided
/// by the x range: the curve's mean height, in the units of `y` (accuracy stays in [0, 1]).
/// NaN for fewer than two points.
pub fn normalised_area(x: &[f64], y: &[f64]) -> f64 {
    if x.len() < 2 || x.len() != y.len() {
        return f64::NAN;
    }
    let range = x[x.len() - 1] - x[0];
    if range <= 0.0 {
        return f64::NAN;
    }
    let area: f64 = x
        .windows(2)
        .zip(y.windows(2))
        .map(|(xs, ys)| (xs[1] - xs[0]) * (ys[0] + ys[1]) / 2.0)
        .sum();
    area / range
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_of_known_values() {
        let s = summary(&[1.0, 2.0, 3.0, 4.0, f64::NAN]);
        assert_eq!(s.n, 4);
        assert_eq!(s.mean, 2.5);
        assert!((s.std - 1.290_994_448_7).abs() < 1e-9);
        // t(0.975, 3) = 3.182446305; half width = t · s / 2.
        assert!((s.ci_hi - 2.5 - 3.182_446_305 * 1.290_994_448_7 / 2.0).abs() < 1e-6);
        assert!(summary(&[]).mean.is_nan());
        assert!(summary(&[0.7]).ci_lo.is_nan() && summary(&[0.7]).mean == 0.7);
    }

    #[test]
    fn wilcoxon_matches_scipy() {
        // scipy.stats.wilcoxon(a, b) → p = 0.0625 (exact: all five differences positive, 2/32).
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        let b = [0.5, 1.4, 2.2, 2.9, 3.7];
        assert!((wilcoxon(&a, &b) - 0.0625).abs() < 1e-12);
        // Ten untied differences with W- = 5 (ranks 2, 3): exact two-sided p = 2·P(W ≤ 5) =
        // 2 · 10 / 1024 (subsets of 1..10 with sum ≤ 5: {}, 1, 2, 3, 4, 5, 12, 13, 14, 23).
        let d = [1.0, -2.0, -3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0];
        let zero = [0.0; 10];
        assert!((wilcoxon(&d, &zero) - 20.0 / 1024.0).abs() < 1e-12);
        // Ties → normal approximation with the tie correction:
        // scipy.stats.wilcoxon(t, method="approx") → p = 0.009747807.
        let t = [1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 2.0];
        let p = wilcoxon(&t, &[0.0; 8]);
        assert!((p - 0.009_747_807).abs() < 1e-8, "{p}");
        assert_eq!(wilcoxon(&[1.0, 2.0], &[1.0, 2.0]), 1.0);
    }

    #[test]
    fn holm_steps_down_and_stays_monotone() {
        let adj = holm(&[0.01, 0.04, 0.03, f64::NAN]);
        assert!((adj[0] - 0.03).abs() < 1e-12);
        assert!((adj[2] - 0.06).abs() < 1e-12);
        assert!((adj[1] - 0.06).abs() < 1e-12);
        assert!(adj[3].is_nan());
    }

    #[test]
    fn area_of_a_flat_and_a_rising_curve() {
        assert_eq!(normalised_area(&[0.0, 10.0], &[0.8, 0.8]), 0.8);
        assert!((normalised_area(&[0.0, 1.0, 2.0], &[0.0, 1.0, 1.0]) - 0.75).abs() < 1e-12);
        assert!(normalised_area(&[1.0], &[1.0]).is_nan());
    }
}
