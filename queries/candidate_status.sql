-- What the depth stage made of the detections, per session: accepted (ok) candidates — the pool
-- active learning draws from — and why the others have no point.
-- Run: reachflow sql --run runs/orchard -f queries/candidate_status.sql
SELECT session,
       count(*) AS detections,
       sum(CASE WHEN status = 'ok' THEN 1 ELSE 0 END) AS accepted,
       sum(CASE WHEN status = 'boundary' THEN 1 ELSE 0 END) AS boundary,
       sum(CASE WHEN status = 'no_depth' THEN 1 ELSE 0 END) AS no_depth,
       sum(CASE WHEN status = 'out_of_range' THEN 1 ELSE 0 END) AS out_of_range,
       sum(CASE WHEN status = 'too_small' THEN 1 ELSE 0 END) AS too_small,
       round(avg(CASE WHEN status = 'ok' THEN z_m END), 3) AS mean_z_m
FROM candidates
GROUP BY session
ORDER BY session
