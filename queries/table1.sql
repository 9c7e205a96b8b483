-- The paper's Table 1 from al_summary: protocol A test accuracy (%) after 50 and 100 queries for
-- each initial size, one column per strategy, as mean ± half-width of the 95 % CI over the paired
-- seeds. `*` marks a difference from random that survives Holm's correction (paired Wilcoxon,
-- p < 0.05); `(h*)` the same on the 2,000-candidate held-out set. For a binary label uncertainty,
-- margin and entropy rank the pool identically, so their columns agree.
-- Run: reachflow sql --run runs/orchard -f queries/table1.sql
SELECT init_size AS initial,
       budget AS queries,
       max(n_seeds) AS seeds,
       max(CASE WHEN strategy = 'random' THEN cell END) AS random,
       max(CASE WHEN strategy = 'uncertainty' THEN cell END) AS uncertainty,
       max(CASE WHEN strategy = 'margin' THEN cell END) AS margin,
       max(CASE WHEN strategy = 'entropy' THEN cell END) AS entropy,
       max(CASE WHEN strategy = 'qbc' THEN cell END) AS qbc
FROM (
  SELECT init_size, budget, n_seeds, strategy,
         concat(CAST(round(100 * accuracy_mean, 1) AS VARCHAR), ' ± ',
                CAST(round(100 * (accuracy_ci_hi - accuracy_mean), 1) AS VARCHAR),
                CASE WHEN significant THEN ' *' ELSE '' END,
                CASE WHEN heldout_significant THEN ' (h*)' ELSE '' END) AS cell
  FROM al_summary
  WHERE protocol = 'A'
) t
GROUP BY init_size, budget
ORDER BY init_size, budget
