-- Recall and 3-D error by how much of the apple is visible, per depth mapping, front row and
-- next row apart. Precision has no visibility (a false positive has no apple): see
-- perception_summary.sql.
-- Run: reachflow sql --run runs/orchard -f queries/perception_by_visibility.sql
SELECT mapping,
       next_row,
       CASE WHEN visible_fraction = 0 THEN '0 (hidden)'
            WHEN visible_fraction < 0.25 THEN '(0, 0.25)'
            WHEN visible_fraction < 0.5 THEN '[0.25, 0.5)'
            WHEN visible_fraction < 0.75 THEN '[0.5, 0.75)'
            ELSE '[0.75, 1]' END AS visible,
       sum(CASE WHEN outcome = 'tp' THEN 1 ELSE 0 END) AS tp,
       sum(CASE WHEN outcome = 'fn' THEN 1 ELSE 0 END) AS fn,
       round(avg(CASE WHEN outcome = 'tp' THEN 1.0 ELSE 0.0 END), 3) AS recall,
       round(median(err_mm), 1) AS median_err_mm,
       round(approx_percentile_cont(err_mm, 0.9), 1) AS p90_err_mm
FROM perception_eval
WHERE outcome IN ('tp', 'fn')
GROUP BY 1, 2, 3
ORDER BY 1, 2, 3
