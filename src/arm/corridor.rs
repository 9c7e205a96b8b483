//! The approach-corridor check (docs/design.md §5), with a per-frame grid index of depth points.
//!
//! The gripper approaches a target along +z (from the platform toward the wall), so its corridor
//! is the cylinder of radius `radius_m` around the axis through the target parallel to z, from
//! `length_m` in front of the target (smaller z) up to the target. It is blocked by
//! - another candidate apple whose point is closer than `fruit_axis_m` to the axis and in front
//!   of the target (`blocked_fruit`), or
//! - more than `max_blocking_points` of the frame's depth points inside the cylinder, not counting
//!   points within `exclude_radius_m` of the target (its own surface) (`blocked_canopy`).
//!
//! [`ObstacleGrid`] buckets the frame's depth points by (x, y) in square cells of side
//! `radius_m` (a counting sort, two passes), each cell's points sorted by z; a query visits the
//! 3 × 3 cells around the axis and, in each, only the points in the corridor's z range (binary
//! search). Built once per frame, it answers each candidate in about a microsecond.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The corridor's margins (config values, docs/design.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CorridorConfig {
    /// Radius of the approach cylinder, metres.
    #[schemars(range(min = 0.001, max = 1.0))]
    pub radius_m: f64,
    /// How far in front of the target the cylinder reaches, metres.
    #[schemars(range(min = 0.0, max = 5.0))]
    pub length_m: f64,
    /// Another candidate closer than this to the axis and in front of the target blocks it.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub fruit_axis_m: f64,
    /// Depth points within this distance of the target are its own surface, not obstacles.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub exclude_radius_m: f64,
    /// More depth points than this in the cylinder block the approach.
    pub max_blocking_points: u32,
}

impl Default for CorridorConfig {
    fn default() -> Self {
        CorridorConfig {
            radius_m: 0.045,
            length_m: 0.30,
            fruit_axis_m: 0.10,
            exclude_radius_m: 0.06,
            max_blocking_points: 25,
        }
    }
}

/// Largest grid side, in cells; a wider cloud gets larger cells (queries stay correct).
const MAX_CELLS_PER_SIDE: usize = 2048;

/// A frame's depth points bucketed by (x, y) for corridor queries.
#[derive(Debug, Clone, Default)]
pub struct ObstacleGrid {
    x0: f64,
    y0: f64,
    cell: f64,
    nx: usize,
    ny: usize,
    /// `start[c]..start[c + 1]` indexes `pts` for cell `c`.
    start: Vec<u32>,
    /// Points sorted by cell, then z.
    pts: Vec<[f32; 3]>,
}

impl ObstacleGrid {
    /// Bucket `points` (arm frame, metres; non-finite ones are skipped) in cells of `cell_m`.
    pub fn build(points: &[[f32; 3]], cell_m: f64) -> Self {
        let finite: Vec<[f32; 3]> = points
            .iter()
            .copied()
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .collect();
        if finite.is_empty() || !(cell_m.is_finite() && cell_m > 0.0) {
            return ObstacleGrid::default();
        }
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in &finite {
            x0 = x0.min(p[0] as f64);
            x1 = x1.max(p[0] as f64);
            y0 = y0.min(p[1] as f64);
            y1 = y1.max(p[1] as f64);
        }
        let span = (x1 - x0).max(y1 - y0);
        let cell = cell_m.max(span / (MAX_CELLS_PER_SIDE - 1) as f64);
        let nx = ((x1 - x0) / cell) as usize + 1;
        let ny = ((y1 - y0) / cell) as usize + 1;
        let mut grid = ObstacleGrid {
            x0,
            y0,
            cell,
            nx,
            ny,
            start: vec![0; nx * ny + 1],
            pts: vec![[0.0; 3]; finite.len()],
        };
        let cells: Vec<usize> = finite.iter().map(|p| grid.cell_of(p)).collect();
        for &c in &cells {
            grid.start[c + 1] += 1;
        }
        for c in 0..nx * ny {
            grid.start[c + 1] += grid.start[c];
        }
        let mut fill: Vec<u32> = grid.start[..nx * ny].to_vec();
        for (p, &c) in finite.iter().zip(&cells) {
            grid.pts[fill[c] as usize] = *p;
            fill[c] += 1;
        }
        for c in 0..nx * ny {
            let (a, b) = (grid.start[c] as usize, grid.start[c + 1] as usize);
            grid.pts[a..b].sort_unstable_by(|p, q| p[2].total_cmp(&q[2]));
        }
        grid
    }

    fn cell_of(&self, p: &[f32; 3]) -> usize {
        let cx = (((p[0] as f64 - self.x0) / self.cell) as usize).min(self.nx - 1);
        let cy = (((p[1] as f64 - self.y0) / self.cell) as usize).min(self.ny - 1);
        cy * self.nx + cx
    }

    /// How many points are in the corridor of `target` (see the module docs).
    pub fn count_in_corridor(&self, target: [f64; 3], c: &CorridorConfig) -> u32 {
        if self.pts.is_empty() || !target.iter().all(|v| v.is_finite()) {
            return 0;
        }
        let r2 = c.radius_m * c.radius_m;
        let ex2 = c.exclude_radius_m * c.exclude_radius_m;
        let (zlo, zhi) = ((target[2] - c.length_m) as f32, target[2] as f32);
        let cells = |lo: f64, hi: f64, o: f64, n: usize| {
            let a = ((lo - o) / self.cell).floor().max(0.0);
            let b = ((hi - o) / self.cell).floor();
            if b < 0.0 || a > (n - 1) as f64 {
                None
            } else {
                Some((a as usize, (b as usize).min(n - 1)))
            }
        };
        let (Some((ax, bx)), Some((ay, by))) = (
            cells(
                target[0] - c.radius_m,
                target[0] + c.radius_m,
                self.x0,
                self.nx,
            ),
            cells(
                target[1] - c.radius_m,
                target[1] + c.radius_m,
                self.y0,
                self.ny,
            ),
        ) else {
            return 0;
        };
        let mut n = 0u32;
        for cy in ay..=by {
            for cx in ax..=bx {
                let id = cy * self.nx + cx;
                let cell = &self.pts[self.start[id] as usize..self.start[id + 1] as usize];
                let from = cell.partition_point(|p| p[2] < zlo);
                for p in &cell[from..] {
                    if p[2] > zhi {
                        break;
                    }
                    let dx = p[0] as f64 - target[0];
                    let dy = p[1] as f64 - target[1];
                    let dz = p[2] as f64 - target[2];
                    let rr = dx * dx + dy * dy;
                    if rr < r2 && rr + dz * dz > ex2 {
                        n += 1;
                    }
                }
            }
        }
        n
    }

    /// Number of points indexed.
    pub fn len(&self) -> usize {
        self.pts.len()
    }

    /// Whether no point is indexed.
    pub fn is_empty(&self) -> bool {
        self.pts.is_empty()
    }
}

/// How many of `others` (candidate points of the same frame, the target itself excluded by
/// index `me`) block the corridor of `target`.
pub fn fruit_in_corridor(
    target: [f64; 3],
    others: &[[f64; 3]],
    me: usize,
    c: &CorridorConfig,
) -> u32 {
    let a2 = c.fruit_axis_m * c.fruit_axis_m;
    others
        .iter()
        .enumerate()
        .filter(|(i, o)| {
            *i != me && {
                let dx = o[0] - target[0];
                let dy = o[1] - target[1];
                dx * dx + dy * dy < a2 && o[2] < target[2] && o[2] >= target[2] - c.length_m
            }
        })
        .count() as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force over every point, the definition the grid must match.
    fn brute(points: &[[f32; 3]], t: [f64; 3], c: &CorridorConfig) -> u32 {
        points
            .iter()
            .filter(|p| {
                let d = [p[0] as f64 - t[0], p[1] as f64 - t[1], p[2] as f64 - t[2]];
                let rr = d[0] * d[0] + d[1] * d[1];
                let zp = p[2];
                rr < c.radius_m * c.radius_m
                    && zp >= (t[2] - c.length_m) as f32
                    && zp <= t[2] as f32
                    && rr + d[2] * d[2] > c.exclude_radius_m * c.exclude_radius_m
            })
            .count() as u32
    }

    #[test]
    fn grid_counts_match_brute_force() {
        let mut s = 7u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as f64 / (1u64 << 31) as f64) as f32
        };
        let pts: Vec<[f32; 3]> = (0..20_000)
            .map(|_| [next() * 1.5, next() * 1.0, 1.0 + next() * 0.8])
            .collect();
        let c = CorridorConfig::default();
        let g = ObstacleGrid::build(&pts, c.radius_m);
        assert_eq!(g.len(), 20_000);
        for k in 0..200 {
            let t = [
                -0.05 + 1.6 * (k as f64 / 200.0),
                ((k * 37) % 100) as f64 / 100.0,
                1.2 + ((k * 13) % 50) as f64 / 100.0,
            ];
            assert_eq!(g.count_in_corridor(t, &c), brute(&pts, t, &c), "{t:?}");
        }
    }

    #[test]
    fn a_leaf_in_front_blocks_and_the_target_surface_does_not() {
        let c = CorridorConfig::default();
        let t = [0.5, 0.3, 1.5];
        // The target apple's own front surface, around and just behind the target point.
        let mut pts: Vec<[f32; 3]> = (0..400)
            .map(|i| {
                let a = i as f32 * 0.1;
                [0.5 + 0.03 * a.cos(), 0.3 + 0.03 * a.sin(), 1.5 + 0.01]
            })
            .collect();
        let g = ObstacleGrid::build(&pts, c.radius_m);
        assert_eq!(g.count_in_corridor(t, &c), 0);
        // A leaf 15 cm in front, across the axis.
        for i in 0..100 {
            pts.push([0.48 + 0.0004 * i as f32, 0.31, 1.35]);
        }
        let g = ObstacleGrid::build(&pts, c.radius_m);
        assert_eq!(g.count_in_corridor(t, &c), 100);
        // Behind the target, or beyond the corridor's length, nothing counts.
        assert_eq!(g.count_in_corridor([0.5, 0.3, 1.30], &c), 0);
        assert_eq!(g.count_in_corridor([0.5, 0.3, 1.90], &c), 0);
        assert_eq!(ObstacleGrid::build(&[], 0.045).count_in_corridor(t, &c), 0);
        let nan = ObstacleGrid::build(&[[f32::NAN, 0.0, 1.0]], 0.045);
        assert!(nan.is_empty());
    }

    #[test]
    fn fruit_in_front_and_near_the_axis_blocks() {
        let c = CorridorConfig::default();
        let pts = [
            [0.5, 0.3, 1.5],
            [0.55, 0.3, 1.4],
            [0.7, 0.3, 1.4],
            [0.5, 0.3, 1.6],
        ];
        assert_eq!(fruit_in_corridor(pts[0], &pts, 0, &c), 1); // 5 cm off-axis, in front
        assert_eq!(fruit_in_corridor(pts[3], &pts, 3, &c), 2); // the first two are in front
        assert_eq!(fruit_in_corridor(pts[2], &pts, 2, &c), 0);
    }
}
