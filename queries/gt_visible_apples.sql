-- Ground truth (simulated sessions): apples per frame by row, how many are at least half
-- visible, and how many are partly hidden by leaves.
SELECT g.session,
       g.next_row,
       round(count(*) * 1.0 / count(DISTINCT g.frame), 1)                                    AS apples_per_frame,
       round(sum(CASE WHEN g.visible_fraction >= 0.5 THEN 1 ELSE 0 END) * 1.0
             / count(DISTINCT g.frame), 1)                                                    AS visible_50_per_frame,
       round(avg(CASE WHEN g.visible_fraction > 0 AND g.visible_fraction < 0.7 THEN 1.0 ELSE 0.0 END), 3)
                                                                                              AS share_partly_occluded,
       round(min(g.z_m), 2) AS min_z_m,
       round(max(g.z_m), 2) AS max_z_m
FROM gt_apples g
GROUP BY g.session, g.next_row
ORDER BY g.session, g.next_row;
