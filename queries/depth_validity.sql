-- Depth validity per session: the share of depth pixels within 0.5–4.5 m (sky, range and
-- sunlight dropouts make up the rest).
SELECT session,
       count(*)                               AS frames,
       round(avg(depth_valid_frac), 4)        AS mean_valid,
       round(1 - avg(depth_valid_frac), 4)    AS mean_invalid,
       round(min(depth_valid_frac), 4)        AS min_valid,
       round(avg(depth_median_m), 3)          AS mean_median_depth_m
FROM frame_quality
GROUP BY session
ORDER BY session;
