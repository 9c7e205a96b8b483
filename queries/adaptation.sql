-- Protocol C (pipelines/adaptation.yaml): target labels needed to come within `within_points`
-- (1 point) of a forest trained on all of the target's train labels, per (source, target) pair,
-- strategy and start, at the largest budget: the median and the mean with its 95 % CI over the
-- paired seeds. A seed that did not get there within the budget counts the labels at the budget
-- (the mean is then a lower bound: see `reached`, the share of seeds that got there). `warm`
-- starts from the source's labelled train set, `cold` from 10 target labels (counted).
-- Run: reachflow sql --run runs/adaptation -f queries/adaptation.sql
SELECT source, target, start, strategy,
       max(n_seeds) AS seeds,
       round(100 * max(reference_heldout_accuracy_mean), 1) AS reference_pct,
       max(labels_to_reference_median) AS median_labels,
       concat(CAST(round(max(labels_to_reference_mean), 0) AS VARCHAR), ' [',
              CAST(round(max(labels_to_reference_ci_lo), 0) AS VARCHAR), ', ',
              CAST(round(max(labels_to_reference_ci_hi), 0) AS VARCHAR), ']') AS mean_labels_ci,
       round(max(reference_reached_frac), 2) AS reached,
       round(100 * max(heldout_accuracy_mean), 1) AS heldout_pct_at_budget
FROM al_summary
WHERE protocol = 'C'
  AND budget = (SELECT max(budget) FROM al_summary WHERE protocol = 'C')
GROUP BY source, target, start, strategy
ORDER BY source, target, start, strategy
