-- The paper's claims tested one by one, for both oracles: our mean with its 95 % CI over the
-- paired seeds, the paired Wilcoxon p with Holm's adjustment, and the verdict.
-- Run: reachflow sql --run runs/orchard -f queries/claims.sql
SELECT 'labels (margin)' AS oracle, claim, paper, round(ours_mean, 1) AS ours,
       round(ours_ci_lo, 1) AS ci_lo, round(ours_ci_hi, 1) AS ci_hi, holm_p, verdict
FROM al_claims
UNION ALL
SELECT 'labels_corridor' AS oracle, claim, paper, round(ours_mean, 1), round(ours_ci_lo, 1),
       round(ours_ci_hi, 1), holm_p, verdict
FROM al_corridor_claims
ORDER BY claim, oracle
