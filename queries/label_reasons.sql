-- Why candidates are (not) reachable: the labels table's reasons with their shares, the mean
-- corridor counts and the mean cost of the IK call, per oracle.
-- Run: reachflow sql --run runs/orchard -f queries/label_reasons.sql
SELECT oracle,
       reason,
       count(*) AS candidates,
       round(100.0 * count(*) / sum(count(*)) OVER (PARTITION BY oracle), 1) AS pct,
       round(avg(blocking_fruit), 2) AS mean_blocking_fruit,
       round(avg(blocking_points), 1) AS mean_blocking_points,
       round(avg(oracle_ns) / 1000.0, 2) AS mean_oracle_us
FROM labels
GROUP BY oracle, reason
ORDER BY oracle, candidates DESC
