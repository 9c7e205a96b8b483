-- Colour or depth messages left without a partner, per session and role, with how far the
-- nearest message of the other role was (beyond sync_tolerance_ms, or already taken).
SELECT session,
       role,
       count(*)                          AS unpaired,
       round(min(abs(nearest_dt_ms)), 3) AS nearest_dt_ms_min,
       round(max(abs(nearest_dt_ms)), 3) AS nearest_dt_ms_max
FROM frames_unpaired
GROUP BY session, role
ORDER BY session, role;
