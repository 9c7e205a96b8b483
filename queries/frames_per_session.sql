-- Frames per session: paired colour+depth frames, the session's duration and the worst
-- colour–depth stamp difference that still paired.
SELECT session,
       count(*)                                             AS frames,
       round((max(stamp_ns) - min(stamp_ns)) / 1e9, 3)     AS duration_s,
       round(max(abs(sync_dt_ms)), 3)                       AS max_abs_sync_dt_ms
FROM frames
GROUP BY session
ORDER BY session;
