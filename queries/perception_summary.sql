-- Detection precision and recall against the simulator's ground truth, and the 3-D error of the
-- matched candidates, by depth mapping. Recall is for apples at least 50 % visible (the target
-- population), for those of the front row alone (the next row, 4.7–5.2 m away, shows apples of
-- 14–21 px), and for every visible apple; precision counts every detection.
-- Run: reachflow sql --run runs/orchard -f queries/perception_summary.sql
SELECT mapping,
       sum(CASE WHEN outcome = 'tp' THEN 1 ELSE 0 END) AS tp,
       sum(CASE WHEN outcome = 'fp' THEN 1 ELSE 0 END) AS fp,
       round(sum(CASE WHEN outcome = 'tp' THEN 1.0 ELSE 0 END)
             / nullif(sum(CASE WHEN outcome IN ('tp', 'fp') THEN 1 ELSE 0 END), 0), 3) AS precision,
       round(sum(CASE WHEN outcome = 'tp' AND visible_fraction >= 0.5 THEN 1.0 ELSE 0 END)
             / nullif(sum(CASE WHEN outcome IN ('tp', 'fn') AND visible_fraction >= 0.5 THEN 1 ELSE 0 END), 0), 3)
         AS recall_visible_50,
       round(sum(CASE WHEN outcome = 'tp' AND visible_fraction >= 0.5 AND NOT next_row THEN 1.0 ELSE 0 END)
             / nullif(sum(CASE WHEN outcome IN ('tp', 'fn') AND visible_fraction >= 0.5 AND NOT next_row THEN 1 ELSE 0 END), 0), 3)
         AS recall_front_row_50,
       round(sum(CASE WHEN outcome = 'tp' THEN 1.0 ELSE 0 END)
             / nullif(sum(CASE WHEN outcome IN ('tp', 'fn') AND visible_fraction > 0 THEN 1 ELSE 0 END), 0), 3)
         AS recall_any_visible,
       round(median(CASE WHEN visible_fraction >= 0.5 THEN err_mm END), 1) AS median_err_mm,
       round(approx_percentile_cont(CASE WHEN visible_fraction >= 0.5 THEN err_mm END, 0.9), 1) AS p90_err_mm,
       round(median(CASE WHEN visible_fraction >= 0.5 THEN err_centre_mm END), 1) AS median_err_centre_mm,
       count(err_mm) AS measured
FROM perception_eval
GROUP BY mapping
ORDER BY mapping
