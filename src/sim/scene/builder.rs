//! Planting a session's scene: the session's draws (light, walls, row layouts), the trees,
//! leaves, apples, posts and wires of each row, and the ground texture.

use super::draw::{
    Draw, K_APPLE_ID, K_FIELD, K_GROUND, K_POST, K_ROW, K_SESSION, K_TREE, hash_words,
    unit_from_hash,
};
use crate::sim::config::OrchardConfig;

use super::{
    Apple, Cylinder, CylinderKind, GROUND_TEX, Leaf, Light, MAX_ROW_LENGTH_M, Scene, V3, add,
    cross, norm, normalize, scale, srgb, sub,
};

fn lerp3(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Per-row layout parameters.
struct RowSpec {
    row: u64,
    z0: f64,
    undulation_amp: f64,
    undulation_len: f64,
    undulation_phase: f64,
    drift_amp: f64,
    drift_len: f64,
    drift_phase: f64,
    lean: f64,
    spacing: f64,
    top_y: f64,
    leaf_scale: f64,
    leaf_density: f64,
    apples_per_tree: f64,
    next_row: bool,
}

impl RowSpec {
    fn wall_z(&self, x: f64, y: f64) -> f64 {
        self.z0
            + self.undulation_amp
                * (std::f64::consts::TAU * x / self.undulation_len + self.undulation_phase).sin()
            + self.drift_amp * (std::f64::consts::TAU * x / self.drift_len + self.drift_phase).sin()
            + self.lean * y
    }
}

/// Smooth value noise in [0, 1] at (x, y) with lattice spacing `cell`.
fn value_noise(key: u64, x: f64, y: f64, cell: f64) -> f64 {
    let (fx, fy) = (x / cell, y / cell);
    let (ix, iy) = (fx.floor(), fy.floor());
    let (tx, ty) = (fx - ix, fy - iy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let (ix, iy) = (ix as i64, iy as i64);
    let h = |a: i64, b: i64| unit_from_hash(hash_words(&[key, a as u64, b as u64]));
    let v00 = h(ix, iy);
    let v10 = h(ix + 1, iy);
    let v01 = h(ix, iy + 1);
    let v11 = h(ix + 1, iy + 1);
    let a = v00 + (v10 - v00) * sx;
    let b = v01 + (v11 - v01) * sx;
    a + (b - a) * sy
}

struct Builder<'a> {
    seed: u64,
    session: u32,
    light: &'a Light,
    leaves: Vec<Leaf>,
    apples: Vec<Apple>,
    cylinders: Vec<Cylinder>,
    red_share: f64,
    ground_y: f64,
}

impl Builder<'_> {
    /// Sun visibility of a point of row `spec`: the seeded shade field times a fall-off into
    /// the canopy away from the sun.
    fn sun_vis(&self, spec: &RowSpec, p: V3) -> f32 {
        let key = hash_words(&[self.seed, u64::from(self.session), K_FIELD, spec.row]);
        let n = 0.65 * value_noise(key, p[0], p[1], 0.55)
            + 0.35 * value_noise(key ^ 0x55, p[0], p[1], 0.18);
        let field = smoothstep(0.32, 0.62, n);
        let depth = ((p[2] - (spec.wall_z(p[0], p[1]) - 0.22)) / 0.44).clamp(0.0, 1.0);
        let toward_sun = if self.light.sun_dir[2] < 0.0 {
            depth
        } else {
            1.0 - depth
        };
        let top = (0.5 - p[1]).clamp(0.0, 1.5) / 1.5; // higher canopy sees more sun
        (field * (1.0 - 0.65 * toward_sun) * (0.8 + 0.2 * top)).clamp(0.0, 1.0) as f32
    }

    fn leaf(&mut self, spec: &RowSpec, d: &mut Draw, centre: V3) {
        // Normal biased toward the camera (−z) and a little toward the sky (−y).
        let g = [d.normal(), d.normal(), d.normal()];
        let n = normalize(add(g, [0.0, -0.35, -1.3]));
        let r = normalize([d.normal(), d.normal() + 0.8, d.normal()]);
        let u = normalize(cross(n, r));
        let u = if norm(cross(n, r)) < 1e-6 {
            normalize(cross(n, [1.0, 0.0, 0.0]))
        } else {
            u
        };
        let v = cross(n, u);
        let len = d.range(0.05, 0.10) * spec.leaf_scale;
        let half_length = 0.5 * len;
        let half_width = half_length * d.range(0.42, 0.62);
        let t = d.unit();
        let base = if d.chance(0.04) {
            lerp3([100.0, 115.0, 45.0], [135.0, 140.0, 60.0], d.unit())
        } else {
            lerp3([30.0, 58.0, 22.0], [92.0, 128.0, 42.0], t * t)
        };
        let albedo = srgb(base);
        let sun_vis = self.sun_vis(spec, centre);
        self.leaves.push(Leaf {
            centre,
            normal: n,
            axis_u: u,
            axis_v: v,
            half_length,
            half_width,
            albedo,
            sun_vis,
            next_row: spec.next_row,
        });
    }

    fn leaves_around(&mut self, spec: &RowSpec, d: &mut Draw, p: V3, n: usize, spread: f64) {
        for _ in 0..n {
            let c = add(
                p,
                [
                    d.normal() * spread,
                    d.normal() * spread * 0.8,
                    // Leaves sit a little behind what they grow around (toward the wall).
                    d.normal() * spread + 0.05,
                ],
            );
            self.leaf(spec, d, c);
        }
    }

    fn apple_colour(&self, d: &mut Draw) -> ([f32; 3], [f32; 3], f32) {
        if d.chance(self.red_share) {
            let base = [
                d.range(150.0, 195.0),
                d.range(28.0, 55.0),
                d.range(22.0, 38.0),
            ];
            let blush = [
                d.range(105.0, 140.0),
                d.range(12.0, 24.0),
                d.range(18.0, 30.0),
            ];
            (srgb(base), srgb(blush), d.range(0.5, 1.0) as f32)
        } else {
            let base = [
                d.range(195.0, 225.0),
                d.range(150.0, 185.0),
                d.range(45.0, 80.0),
            ];
            let blush = [
                d.range(175.0, 205.0),
                d.range(35.0, 60.0),
                d.range(25.0, 40.0),
            ];
            (srgb(base), srgb(blush), d.range(0.2, 0.75) as f32)
        }
    }

    fn tree(&mut self, spec: &RowSpec, index: u64, x: f64) {
        let mut d = Draw::new(&[self.seed, u64::from(self.session), K_TREE, spec.row, index]);
        let bark = |d: &mut Draw| {
            srgb([
                d.range(70.0, 95.0),
                d.range(58.0, 75.0),
                d.range(45.0, 58.0),
            ])
        };
        let zt = spec.wall_z(x, 0.0) + d.range(-0.03, 0.03);
        let ground = self.ground_y;
        let mid_y = d.range(-0.35, -0.1);
        let top = spec.top_y + d.range(-0.08, 0.08);
        let lean = [d.range(-0.03, 0.03), 0.0, d.range(-0.03, 0.03)];
        let base = [x, ground + 0.05, spec.wall_z(x, ground)];
        let mid = add([x, mid_y, zt], lean);
        let tip = add([x, top, spec.wall_z(x, top)], scale(lean, 1.6));
        let trunk_r = d.range(0.04, 0.06);
        let albedo = bark(&mut d);
        let sv = self.sun_vis(spec, mid);
        self.cylinders.push(Cylinder {
            p0: base,
            p1: mid,
            radius: trunk_r,
            kind: CylinderKind::Trunk,
            albedo,
            sun_vis: sv,
            next_row: spec.next_row,
        });
        self.cylinders.push(Cylinder {
            p0: mid,
            p1: tip,
            radius: trunk_r * d.range(0.45, 0.6),
            kind: CylinderKind::Trunk,
            albedo,
            sun_vis: sv,
            next_row: spec.next_row,
        });
        let axis_at = |y: f64| -> V3 {
            if y > mid_y {
                let t = ((y - base[1]) / (mid_y - base[1])).clamp(0.0, 1.0);
                add(base, scale(sub(mid, base), t))
            } else {
                let t = ((y - mid_y) / (top - mid_y)).clamp(0.0, 1.0);
                add(mid, scale(sub(tip, mid), t))
            }
        };
        // Branches from the first wire height up to the top.
        let mut branches: Vec<(V3, V3)> = Vec::new();
        let first = ground - d.range(0.45, 0.6);
        let mut y = first;
        let mut side = if d.chance(0.5) { 1.0 } else { -1.0 };
        while y > top + 0.12 {
            let h = ((first - y) / (first - top)).clamp(0.0, 1.0);
            let n_here = if d.chance(0.3) { 2 } else { 1 };
            for _ in 0..n_here {
                let len = (0.55 - 0.3 * h) * d.range(0.65, 1.1) * spec.leaf_scale.sqrt();
                let start = axis_at(y);
                let ang: f64 = d.range(-0.45, 0.45);
                let dir = [side * ang.cos(), 0.0, ang.sin()];
                let dz = (dir[2] * len).clamp(-0.2, 0.2);
                let end = [
                    start[0] + dir[0] * len,
                    start[1] + d.range(-0.08, 0.16),
                    spec.wall_z(start[0] + dir[0] * len, y) + dz + d.range(-0.04, 0.04),
                ];
                let r = 0.02 - 0.008 * h + d.range(-0.002, 0.002);
                self.cylinders.push(Cylinder {
                    p0: start,
                    p1: end,
                    radius: r.max(0.01),
                    kind: CylinderKind::Branch,
                    albedo: bark(&mut d),
                    sun_vis: self.sun_vis(spec, end),
                    next_row: spec.next_row,
                });
                branches.push((start, end));
                side = -side;
            }
            y -= d.range(0.1, 0.17);
        }
        // Leaves along branches and the leader.
        let density = spec.leaf_density;
        for &(a, b) in &branches {
            let len = norm(sub(b, a));
            let steps = ((len / 0.06).ceil() as usize).max(1);
            for s in 0..=steps + 1 {
                let t = 0.1 + (s as f64 / steps as f64) * 1.0;
                let p = add(a, scale(sub(b, a), t));
                let n = (density * d.range(1.2, 4.2)).round() as usize;
                self.leaves_around(spec, &mut d, p, n, 0.06 * spec.leaf_scale.sqrt());
            }
        }
        let mut y = first;
        while y > top - 0.1 {
            let p = axis_at(y.max(top));
            let n = (density * d.range(1.5, 4.0)).round() as usize;
            self.leaves_around(spec, &mut d, p, n, 0.09);
            y -= 0.07;
        }
        // Fill leaves scattered through the canopy volume of this tree.
        // The next row is seen only through gaps, small: fewer fill leaves (render time).
        let per_m = if spec.next_row { 60.0 } else { 120.0 };
        let fill = (density * per_m * spec.spacing) as usize;
        for _ in 0..fill {
            let yy = d.range(top, first + 0.05);
            let xx = x + d.range(-0.55, 0.55) * spec.spacing;
            // Behind the fruiting face: the fruit stays approachable and the canopy hides most of
            // the next row, as in a dense fruiting wall.
            let zz = spec.wall_z(xx, yy) + 0.17 + d.range(-0.09, 0.09);
            self.leaf(spec, &mut d, [xx, yy, zz]);
        }
        // Apple clusters hanging below branches.
        if branches.is_empty() {
            return;
        }
        let total_len: f64 = branches.iter().map(|(a, b)| norm(sub(*b, *a))).sum();
        let n_apples = (spec.apples_per_tree * d.range(0.6, 1.4)).round() as usize;
        let mut placed: Vec<(V3, f64)> = Vec::new();
        let mut k = 0u64;
        let mut attempts = 0;
        while placed.len() < n_apples && attempts < n_apples * 4 + 8 {
            attempts += 1;
            let mut pick = d.unit() * total_len;
            let mut br = branches[0];
            for &(a, b) in &branches {
                let l = norm(sub(b, a));
                if pick <= l {
                    br = (a, b);
                    break;
                }
                pick -= l;
            }
            // Thinned fruit: singles, and a pair one time in four.
            let size = if d.unit() < 0.25 { 2 } else { 1 };
            let t = d.range(0.2, 0.95);
            let on = add(br.0, scale(sub(br.1, br.0), t));
            let r0 = d.range(0.035, 0.045);
            let mut prev = add(
                on,
                [
                    d.range(-0.02, 0.02),
                    r0 + d.range(0.015, 0.04),
                    d.range(-0.04, 0.02),
                ],
            );
            let mut prev_r = r0;
            for m in 0..size {
                let r = if m == 0 { r0 } else { d.range(0.035, 0.045) };
                let mut ok = None;
                for _ in 0..8 {
                    let c = if m == 0 {
                        prev
                    } else {
                        let dir = normalize([d.normal(), d.normal() * 0.8 + 0.3, d.normal() * 0.7]);
                        add(prev, scale(dir, prev_r + r + 0.002))
                    };
                    // A new cluster keeps 12 cm from other fruit; a pair touches.
                    let gap = if m == 0 { 0.12 } else { 0.001 };
                    let free = placed
                        .iter()
                        .all(|(q, rq)| norm(sub(c, *q)) >= r + rq + gap);
                    let in_canopy = c[1] > spec.top_y
                        && c[1] < ground - 0.35
                        && (c[2] - spec.wall_z(c[0], c[1])).abs() <= 0.2;
                    if free && in_canopy {
                        ok = Some(c);
                        break;
                    }
                }
                let Some(c) = ok else { break };
                placed.push((c, r));
                prev = c;
                prev_r = r;
                let (base_c, blush, amount) = self.apple_colour(&mut d);
                let bdir = normalize([d.normal(), d.normal() - 0.8, d.normal() - 0.6]);
                let id = hash_words(&[
                    self.seed,
                    u64::from(self.session),
                    K_APPLE_ID,
                    spec.row,
                    index,
                    k,
                ]);
                k += 1;
                let sun_vis = self.sun_vis(spec, c);
                self.apples.push(Apple {
                    id,
                    centre: c,
                    radius: r,
                    base: base_c,
                    blush,
                    blush_dir: bdir,
                    blush_amount: amount,
                    sun_vis,
                    next_row: spec.next_row,
                });
                if placed.len() >= n_apples {
                    break;
                }
            }
            // A few leaves around each cluster.
            let nl = (density * d.range(2.0, 5.0)).round() as usize;
            self.leaves_around(spec, &mut d, add(prev, [0.0, -0.03, 0.04]), nl, 0.06);
        }
    }

    fn row(&mut self, spec: &RowSpec, x0: f64, x1: f64) {
        // Trees.
        let mut d = Draw::new(&[self.seed, u64::from(self.session), K_ROW, spec.row]);
        let phase = d.range(0.0, spec.spacing);
        let n = ((x1 - x0) / spec.spacing).ceil().max(0.0) as u64;
        for i in 0..=n {
            let mut j = Draw::new(&[self.seed, u64::from(self.session), K_TREE, spec.row, i, 1]);
            let x = x0 + phase + i as f64 * spec.spacing + j.range(-0.06, 0.06);
            if x <= x1 {
                self.tree(spec, i, x);
            }
        }
        // Posts and wires.
        let mut d = Draw::new(&[self.seed, u64::from(self.session), K_POST, spec.row]);
        let wire_ys: Vec<f64> = if d.chance(0.5) {
            vec![0.45, -0.2]
        } else {
            vec![0.5, 0.0, -0.55]
        };
        let wire_ys: Vec<f64> = wire_ys.iter().map(|y| y + d.range(-0.05, 0.05)).collect();
        let post_albedo = srgb([
            d.range(95.0, 125.0),
            d.range(85.0, 105.0),
            d.range(70.0, 85.0),
        ]);
        let wire_albedo = srgb([165.0, 165.0, 170.0]);
        let mut x = x0 - d.range(0.0, 2.0);
        let mut prev: Option<f64> = None;
        let top = spec.top_y - 0.15;
        while x <= x1 + 10.0 {
            let z = spec.wall_z(x, 0.0) + 0.06;
            let c = Cylinder {
                p0: [x, self.ground_y + 0.05, z],
                p1: [x, top, z],
                radius: 0.05,
                kind: CylinderKind::Post,
                albedo: post_albedo,
                sun_vis: self.sun_vis(spec, [x, 0.0, z - 0.2]),
                next_row: spec.next_row,
            };
            self.cylinders.push(c);
            if let Some(px) = prev {
                let pz = spec.wall_z(px, 0.0) + 0.06;
                for &wy in &wire_ys {
                    self.cylinders.push(Cylinder {
                        p0: [px, wy, pz],
                        p1: [x, wy, z],
                        radius: 0.002,
                        kind: CylinderKind::Wire,
                        albedo: wire_albedo,
                        sun_vis: self.sun_vis(spec, [0.5 * (px + x), wy, z - 0.2]),
                        next_row: spec.next_row,
                    });
                }
            }
            prev = Some(x);
            x += d.range(8.0, 10.0);
        }
    }
}

/// Builds session `session`'s scene of orchard configuration `config`: a row `row_length_m` long
/// (clamped to 1 m … [`MAX_ROW_LENGTH_M`]) starting at x = 0, planted from 2.5 m before its start
/// to 2.5 m after its end, and the next row behind. The session draws each of `config`'s
/// quantities from its range; `seed` is used as given (see
/// [`OrchardConfig::scene_seed`](crate::sim::config::OrchardConfig::scene_seed)).
pub fn session_scene(seed: u64, session: u32, row_length_m: f64, config: &OrchardConfig) -> Scene {
    let c = config;
    let range = |d: &mut Draw, r: [f64; 2]| d.range(r[0], r[1]);
    let row_length_m = if row_length_m.is_finite() {
        row_length_m.clamp(1.0, MAX_ROW_LENGTH_M)
    } else {
        1.0
    };
    let mut d = Draw::new(&[seed, u64::from(session), K_SESSION]);
    let elevation = d.range(20.0, 70.0);
    let azimuth = d.range(0.0, 360.0);
    let (el, az) = (elevation.to_radians(), azimuth.to_radians());
    let sun_dir = normalize([el.cos() * az.sin(), -el.sin(), -el.cos() * az.cos()]);
    let strength = d.range(0.3, 1.0);
    let light = Light {
        sun_dir,
        sun_elevation_deg: elevation,
        sun_azimuth_deg: azimuth,
        sun_strength: strength,
        ambient: 0.3 + 0.35 * (1.0 - strength),
        exposure_ev: d.range(-0.3, 0.3),
    };
    let wall_z = range(&mut d, c.wall_distance_m);
    // Rows 3.5–4.35 m apart: the next row's wall lies beyond the Kinect's 4.5 m depth range (its
    // apples are seen in colour, without depth).
    let next_z = range(&mut d, c.next_row_distance_m);
    let ground_y = d.range(1.0, 1.2);
    let front = RowSpec {
        row: 0,
        z0: wall_z,
        undulation_amp: range(&mut d, c.wall_undulation_m),
        undulation_len: d.range(6.0, 15.0),
        undulation_phase: d.range(0.0, std::f64::consts::TAU),
        drift_amp: 0.0,
        drift_len: 1.0,
        drift_phase: 0.0,
        lean: range(&mut d, c.wall_lean),
        spacing: range(&mut d, c.tree_spacing_m),
        // y points down: the canopy's top lies `canopy_top_m` above the camera.
        top_y: d.range(-c.canopy_top_m[1], -c.canopy_top_m[0]),
        leaf_scale: 1.0,
        leaf_density: range(&mut d, c.leaf_density),
        apples_per_tree: range(&mut d, c.apples_per_tree),
        next_row: false,
    };
    let next = RowSpec {
        row: 1,
        z0: next_z,
        undulation_amp: d.range(0.0, 0.03),
        undulation_len: d.range(6.0, 15.0),
        undulation_phase: d.range(0.0, std::f64::consts::TAU),
        drift_amp: 0.0,
        drift_len: 1.0,
        drift_phase: 0.0,
        lean: d.range(-0.03, 0.03),
        spacing: d.range(0.8, 1.0),
        top_y: d.range(-1.25, -1.0),
        leaf_scale: 2.2,
        leaf_density: d.range(1.7, 2.3) / 2.5,
        apples_per_tree: d.range(14.0, 20.0),
        next_row: true,
    };
    let red_share = range(&mut d, c.red_share);
    // The platform's distance to the wall drifts along the row (simulator v5).
    let mut front = front;
    front.drift_amp = range(&mut d, c.wall_drift_m);
    front.drift_len = range(&mut d, c.wall_drift_period_m);
    front.drift_phase = d.range(0.0, std::f64::consts::TAU);
    let mut b = Builder {
        seed,
        session,
        light: &light,
        leaves: Vec::new(),
        apples: Vec::new(),
        cylinders: Vec::new(),
        red_share,
        ground_y,
    };
    b.row(&front, -2.5, row_length_m + 2.5);
    // The next row is seen over a wider angle: plant it 4 m further on both sides.
    b.row(&next, -6.5, row_length_m + 6.5);
    let Builder {
        mut leaves,
        mut apples,
        mut cylinders,
        ..
    } = b;
    leaves.sort_by(|a, b| a.centre[0].total_cmp(&b.centre[0]));
    apples.sort_by(|a, b| a.centre[0].total_cmp(&b.centre[0]));
    let mid = |c: &Cylinder| 0.5 * (c.p0[0] + c.p1[0]);
    cylinders.sort_by(|a, b| mid(a).total_cmp(&mid(b)));
    let ext_leaf = leaves.iter().map(|l| l.half_length).fold(0.0, f64::max);
    let ext_apple = apples.iter().map(|a| a.radius).fold(0.0, f64::max);
    let ext_cyl = cylinders
        .iter()
        .map(|c| 0.5 * (c.p1[0] - c.p0[0]).abs() + c.radius)
        .fold(0.0, f64::max);
    // Ground texture: two octaves of tileable value noise plus grain.
    let key = hash_words(&[seed, u64::from(session), K_GROUND]);
    let mut ground_tex = vec![0f32; GROUND_TEX * GROUND_TEX];
    let period = GROUND_TEX as i64;
    let tile_noise = |cell: i64, x: i64, y: i64, k: u64| -> f64 {
        let cells = period / cell;
        let (cx, cy) = (x / cell, y / cell);
        let (tx, ty) = (
            (x % cell) as f64 / cell as f64,
            (y % cell) as f64 / cell as f64,
        );
        let h = |a: i64, b: i64| {
            unit_from_hash(hash_words(&[
                key,
                k,
                a.rem_euclid(cells) as u64,
                b.rem_euclid(cells) as u64,
            ]))
        };
        let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
        let a = h(cx, cy) + (h(cx + 1, cy) - h(cx, cy)) * sx;
        let b2 = h(cx, cy + 1) + (h(cx + 1, cy + 1) - h(cx, cy + 1)) * sx;
        a + (b2 - a) * sy
    };
    for y in 0..GROUND_TEX {
        for x in 0..GROUND_TEX {
            let (xi, yi) = (x as i64, y as i64);
            let v = 0.55 * tile_noise(32, xi, yi, 1)
                + 0.3 * tile_noise(8, xi, yi, 2)
                + 0.15 * unit_from_hash(hash_words(&[key, 3, x as u64, y as u64]));
            ground_tex[y * GROUND_TEX + x] = v as f32;
        }
    }
    Scene {
        seed,
        session,
        row_length_m,
        station_step_m: c.station_step_m,
        wobble_m: 0.01,
        wall_z_m: wall_z,
        wall_drift_m: front.drift_amp,
        next_row_z_m: next_z,
        ground_y_m: ground_y,
        light,
        leaves,
        apples,
        cylinders,
        half_extent_x: [ext_leaf, ext_apple, ext_cyl],
        ground_tex,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_is_deterministic_and_in_spec() {
        let a = session_scene(7, 3, 12.0, &OrchardConfig::standard());
        let b = session_scene(7, 3, 12.0, &OrchardConfig::standard());
        assert_eq!(a.leaves, b.leaves);
        assert_eq!(a.apples, b.apples);
        assert_eq!(a.cylinders, b.cylinders);
        assert!((1.19..=1.31).contains(&a.wall_z_m));
        assert!((0.14..=0.24).contains(&a.wall_drift_m));
        assert!((4.7..=5.2).contains(&a.next_row_z_m));
        let el = a.light.sun_elevation_deg;
        assert!((20.0..=70.0).contains(&el));
        for ap in &a.apples {
            assert!((0.035..=0.045).contains(&ap.radius));
            if ap.next_row {
                assert!((4.48..5.42).contains(&ap.centre[2]), "{:?}", ap.centre);
            } else {
                assert!((0.6..2.1).contains(&ap.centre[2]), "{:?}", ap.centre);
            }
        }
        let mut ids: Vec<u64> = a.apples.iter().map(|a| a.id).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), a.apples.len());
        let c = session_scene(7, 4, 12.0, &OrchardConfig::standard());
        assert_ne!(a.wall_z_m, c.wall_z_m);
    }

    #[test]
    fn configurations_plant_the_rows_they_describe() {
        let scene = |name: &str, session: u32| {
            let c = OrchardConfig::named(name).unwrap();
            session_scene(c.scene_seed(7), session, 12.0, &c)
        };
        let front = |s: &Scene| -> Vec<Apple> {
            s.apples.iter().filter(|a| !a.next_row).copied().collect()
        };
        let top = |s: &Scene| {
            front(s)
                .iter()
                .map(|a| -a.centre[1])
                .fold(f64::MIN, f64::max)
        };
        for session in 0..3 {
            let (young, tall) = (scene("young_narrow", session), scene("tall_dense", session));
            let standard = scene("standard", session);
            // Canopy tops: young 0.6–0.8 m above the camera, tall 1.45–1.7 m.
            assert!(
                top(&young) < 0.8 && top(&tall) > 1.0,
                "{} {}",
                top(&young),
                top(&tall)
            );
            let (nt, ny) = (front(&tall).len(), front(&young).len());
            assert!(2 * nt > 3 * ny, "apples: tall {nt}, young {ny}");
            let leaves = |s: &Scene| s.leaves.iter().filter(|l| !l.next_row).count();
            assert!(leaves(&tall) > leaves(&standard) && leaves(&standard) > leaves(&young));
            let varying = scene("varying_distance", session);
            assert!((0.30..=0.42).contains(&varying.wall_drift_m));
            assert!((1.15..=1.40).contains(&varying.wall_z_m));
        }
        assert_eq!(
            scene("standard", 1).apples,
            session_scene(7, 1, 12.0, &OrchardConfig::standard()).apples
        );
    }

    #[test]
    fn odd_arguments_do_not_panic() {
        for len in [f64::NAN, -5.0, 0.0, f64::INFINITY, 1e12] {
            let s = session_scene(u64::MAX, u32::MAX, len, &OrchardConfig::standard());
            assert!(s.row_length_m >= 1.0);
            let _ = s.camera_position(u32::MAX);
            let _ = s.frames_on_row();
        }
    }
}
