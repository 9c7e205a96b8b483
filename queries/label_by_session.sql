-- Share of reachable candidates per session under the paper's oracle (`labels`, collision:
-- margin): the arm alone decides, and 30–45 % of accepted candidates are kinematically
-- unreachable overall (x_travel, out_of_reach, joint_limit, joint_margin, arm_clearance).
-- Run: reachflow sql --run runs/orchard -f queries/label_by_session.sql
SELECT session,
       count(*) AS candidates,
       round(100.0 * avg(CASE WHEN reachable THEN 1.0 ELSE 0 END), 1) AS reachable_pct,
       round(100.0 * avg(CASE WHEN reason IN ('x_travel', 'out_of_reach', 'joint_limit') THEN 1.0 ELSE 0 END), 1)
         AS beyond_limits_pct,
       round(100.0 * avg(CASE WHEN reason IN ('joint_margin', 'arm_clearance') THEN 1.0 ELSE 0 END), 1)
         AS within_limits_not_margins_pct
FROM labels
GROUP BY session
ORDER BY session
