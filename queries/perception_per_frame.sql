-- Per frame: true positives, false positives and missed apples (registered mapping; detection
-- counts are the same for every mapping), missed ones split by visibility.
-- Run: reachflow sql --run runs/orchard -f queries/perception_per_frame.sql --format csv
SELECT session, frame,
       sum(CASE WHEN outcome = 'tp' THEN 1 ELSE 0 END) AS tp,
       sum(CASE WHEN outcome = 'fp' THEN 1 ELSE 0 END) AS fp,
       sum(CASE WHEN outcome = 'fn' AND visible_fraction >= 0.5 THEN 1 ELSE 0 END) AS fn_visible_50,
       sum(CASE WHEN outcome = 'fn' AND visible_fraction > 0 AND visible_fraction < 0.5 THEN 1 ELSE 0 END) AS fn_partly_visible,
       sum(CASE WHEN outcome = 'fn' AND visible_fraction = 0 THEN 1 ELSE 0 END) AS fn_hidden
FROM perception_eval
WHERE mapping = 'registered'
GROUP BY session, frame
ORDER BY session, frame
