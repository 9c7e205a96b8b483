-- Share of reachable candidates per session (the scene is tuned for 55–70 % overall), with the
-- kinematic and corridor failures apart.
-- Run: reachflow sql --run runs/orchard -f queries/label_by_session.sql
SELECT session,
       count(*) AS candidates,
       round(100.0 * avg(CASE WHEN reachable THEN 1.0 ELSE 0 END), 1) AS reachable_pct,
       round(100.0 * avg(CASE WHEN reason IN ('x_travel', 'out_of_reach', 'joint_limit') THEN 1.0 ELSE 0 END), 1)
         AS kinematic_fail_pct,
       round(100.0 * avg(CASE WHEN reason IN ('blocked_fruit', 'blocked_canopy') THEN 1.0 ELSE 0 END), 1)
         AS blocked_pct
FROM labels
GROUP BY session
ORDER BY session
