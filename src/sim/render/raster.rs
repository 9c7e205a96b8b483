//! Visibility: gathering the primitives that may meet a camera's view and rasterising their
//! exact silhouettes into an inverse-depth buffer plus id buffer, as [`super`] describes.

use super::{Cam, Kind, Ref, Renderer};
use crate::sim::scene::{self, COLOR_INTRINSICS, Scene, V3, add, dot, norm, scale, sub};

/// `x.floor()` without a libm call (baseline x86-64 has no rounding instruction); saturates.
#[inline(always)]
fn ffloor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

/// `x.ceil()` without a libm call; saturates.
#[inline(always)]
fn fceil(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t < x { t + 1.0 } else { t }
}

/// Nearest depth at which primitives are rasterised (m).
const NEAR_M: f64 = 0.05;

/// Pixel bounding box `[i0, i1] × [j0, j1]` (inclusive) of an axis-aligned box relative to the
/// camera, or `None` when it is off-image or crosses the near plane.
fn bbox_of(cam: &Cam, lo: V3, hi: V3) -> Option<[usize; 4]> {
    if lo[2] <= NEAR_M || !lo.iter().chain(hi.iter()).all(|v| v.is_finite()) {
        return None;
    }
    let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &z in &[lo[2], hi[2]] {
        for &x in &[lo[0], hi[0]] {
            let u = cam.k.fx * x / z + cam.k.cx;
            u0 = u0.min(u);
            u1 = u1.max(u);
        }
        for &y in &[lo[1], hi[1]] {
            let v = cam.k.fy * y / z + cam.k.cy;
            v0 = v0.min(v);
            v1 = v1.max(v);
        }
    }
    let (w, h) = (cam.w() as f64, cam.h() as f64);
    if u1 < 0.0 || v1 < 0.0 || u0 > w - 1.0 || v0 > h - 1.0 {
        return None;
    }
    let i0 = u0.floor().max(0.0) as usize;
    let i1 = u1.ceil().min(w - 1.0) as usize;
    let j0 = v0.floor().max(0.0) as usize;
    let j1 = v1.ceil().min(h - 1.0) as usize;
    Some([i0, i1, j0, j1])
}

/// Symmetric 3×3 quadratic form: a ray d = (x, y, 1) is inside where dᵀ M d ≤ 0.
type Quad = [[f64; 3]; 3];

fn outer(a: V3, b: V3, s: f64) -> Quad {
    let mut m = [[0.0; 3]; 3];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = s * a[r] * b[c];
        }
    }
    m
}

fn qadd(a: Quad, b: Quad) -> Quad {
    let mut m = a;
    for r in 0..3 {
        for c in 0..3 {
            m[r][c] += b[r][c];
        }
    }
    m
}

/// Calls `f(j, y, i_lo, i_hi)` for every pixel run of rows `j0..=j1` where the quadratic form
/// is ≤ 0, clipped to columns `i0..=i1`.
#[inline(always)]
fn for_spans(cam: &Cam, m: &Quad, bb: [usize; 4], mut f: impl FnMut(usize, f64, usize, usize)) {
    let [i0, i1, j0, j1] = bb;
    let sc = m
        .iter()
        .flat_map(|r| r.iter())
        .fold(0.0f64, |a, v| a.max(v.abs()));
    if sc == 0.0 || !sc.is_finite() {
        return;
    }
    let eps = sc * 1e-12;
    let (fx, cx) = (cam.k.fx, cam.k.cx);
    let lo = (i0 as f64 - cx) / fx;
    let hi = (i1 as f64 - cx) / fx;
    let a = m[0][0];
    for j in j0..=j1 {
        let y = cam.y_of(j);
        let b = 2.0 * (m[0][1] * y + m[0][2]);
        let c = m[1][1] * y * y + 2.0 * m[1][2] * y + m[2][2];
        let mut runs = [(1.0, 0.0); 2];
        if a.abs() <= eps {
            if b.abs() <= eps {
                if c <= 0.0 {
                    runs[0] = (lo, hi);
                }
            } else {
                let r = -c / b;
                runs[0] = if b > 0.0 {
                    (lo, hi.min(r))
                } else {
                    (lo.max(r), hi)
                };
            }
        } else {
            let disc = b * b - 4.0 * a * c;
            if a > 0.0 {
                if disc >= 0.0 {
                    let s = disc.sqrt();
                    let ia = 0.5 / a;
                    runs[0] = (lo.max((-b - s) * ia), hi.min((-b + s) * ia));
                }
            } else if disc < 0.0 {
                runs[0] = (lo, hi);
            } else {
                let s = disc.sqrt();
                let (r1, r2) = ((-b - s) / (2.0 * a), (-b + s) / (2.0 * a));
                runs[0] = (lo, hi.min(r1.min(r2)));
                runs[1] = (lo.max(r1.max(r2)), hi);
            }
        }
        for &(x0, x1) in &runs {
            // Also skips NaN bounds.
            if x0
                .partial_cmp(&x1)
                .is_none_or(|o| o == std::cmp::Ordering::Greater)
            {
                continue;
            }
            let a0 = fceil(cx + fx * x0).max(i0 as f64);
            let a1 = ffloor(cx + fx * x1).min(i1 as f64);
            if a0 <= a1 {
                f(j, y, a0 as usize, a1 as usize);
            }
        }
    }
}

/// Rasterises `refs` (ids `k + 1`) into an inverse-depth and id buffer. When `full` is given,
/// adds each apple's full silhouette pixel count to `full[k]`.
pub(super) fn raster(
    scene: &Scene,
    cam: &Cam,
    refs: &[Ref],
    wbuf: &mut [f32],
    idbuf: &mut [u32],
    mut full: Option<&mut [u32]>,
) {
    let w = cam.w();
    for (k, r) in refs.iter().enumerate() {
        let id = k as u32 + 1;
        match r.kind {
            Kind::Leaf => {
                let l = &scene.leaves[r.idx as usize];
                let c = sub(l.centre, cam.pos);
                let (u, v, n) = (l.axis_u, l.axis_v, l.normal);
                let (a, b) = (l.half_length, l.half_width);
                let ext = [0, 1, 2].map(|i| ((a * u[i]).powi(2) + (b * v[i]).powi(2)).sqrt());
                let Some(bb) = bbox_of(cam, sub(c, ext), add(c, ext)) else {
                    continue;
                };
                let nc = dot(n, c);
                if nc.abs() < 1e-9 {
                    continue;
                }
                let l1 = sub(scale(u, nc), scale(n, dot(c, u)));
                let l2 = sub(scale(v, nc), scale(n, dot(c, v)));
                let m = qadd(
                    qadd(outer(l1, l1, 1.0 / (a * a)), outer(l2, l2, 1.0 / (b * b))),
                    outer(n, n, -1.0),
                );
                let (wx, wy, wz) = (n[0] / nc, n[1] / nc, n[2] / nc);
                let dw = (wx / cam.k.fx) as f32;
                for_spans(cam, &m, bb, |j, y, i_lo, i_hi| {
                    let mut wv = (wx * cam.x_of(i_lo) + wy * y + wz) as f32;
                    let row = j * w;
                    let ws = &mut wbuf[row + i_lo..=row + i_hi];
                    let ids = &mut idbuf[row + i_lo..=row + i_hi];
                    for (wp, ip) in ws.iter_mut().zip(ids.iter_mut()) {
                        // The buffer starts at 0 and only holds positive values.
                        if wv > *wp {
                            *wp = wv;
                            *ip = id;
                        }
                        wv += dw;
                    }
                });
            }
            Kind::Apple => {
                let ap = &scene.apples[r.idx as usize];
                let c = sub(ap.centre, cam.pos);
                let rr = ap.radius;
                let e = [rr; 3];
                let Some(bb) = bbox_of(cam, sub(c, e), add(c, e)) else {
                    continue;
                };
                let k2 = dot(c, c) - rr * rr;
                if k2 <= 0.0 {
                    continue;
                }
                let m = qadd(
                    [[k2, 0.0, 0.0], [0.0, k2, 0.0], [0.0, 0.0, k2]],
                    outer(c, c, -1.0),
                );
                let mut count = 0u32;
                for_spans(cam, &m, bb, |j, y, i_lo, i_hi| {
                    count += (i_hi - i_lo + 1) as u32;
                    let row = j * w;
                    let dx = 1.0 / cam.k.fx;
                    let mut x = cam.x_of(i_lo);
                    let (by, yy) = (y * c[1] + c[2], y * y + 1.0);
                    let ws = &mut wbuf[row + i_lo..=row + i_hi];
                    let ids = &mut idbuf[row + i_lo..=row + i_hi];
                    for (wp, ip) in ws.iter_mut().zip(ids.iter_mut()) {
                        let bd = x * c[0] + by;
                        let dd = x * x + yy;
                        x += dx;
                        let disc = (bd * bd - dd * k2).max(0.0);
                        // t = den / dd; keep when 1/t > w, i.e. dd > w · den.
                        let den = bd - disc.sqrt();
                        if den > NEAR_M * dd && dd > f64::from(*wp) * den {
                            *wp = (dd / den) as f32;
                            *ip = id;
                        }
                    }
                });
                if let Some(f) = full.as_deref_mut() {
                    f[k] += count;
                }
            }
            Kind::Cyl => {
                let cy = &scene.cylinders[r.idx as usize];
                let p0 = sub(cy.p0, cam.pos);
                let p1 = sub(cy.p1, cam.pos);
                let axis = sub(p1, p0);
                let len = norm(axis);
                if len < 1e-6 {
                    continue;
                }
                let ax = scale(axis, 1.0 / len);
                let rr = cy.radius;
                let ext = [0, 1, 2].map(|i| rr * (1.0 - ax[i] * ax[i]).max(0.0).sqrt() + 1e-4);
                let lo = [0, 1, 2].map(|i| p0[i].min(p1[i]) - ext[i]);
                let hi = [0, 1, 2].map(|i| p0[i].max(p1[i]) + ext[i]);
                let Some(bb) = bbox_of(cam, lo, hi) else {
                    continue;
                };
                let q = sub(p0, scale(ax, dot(p0, ax)));
                let kq = dot(q, q) - rr * rr;
                if kq <= 0.0 {
                    continue;
                }
                // (|q|² − r²)(I − a aᵀ) − q qᵀ
                let id3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
                let mut m = qadd(id3, outer(ax, ax, -1.0));
                for row in m.iter_mut() {
                    for v in row.iter_mut() {
                        *v *= kq;
                    }
                }
                let m = qadd(m, outer(q, q, -1.0));
                let p0a = dot(p0, ax);
                for_spans(cam, &m, bb, |j, y, i_lo, i_hi| {
                    let row = j * w;
                    let dx = 1.0 / cam.k.fx;
                    let mut x = cam.x_of(i_lo);
                    let (ay, qy, yy) = (y * ax[1] + ax[2], y * q[1] + q[2], y * y + 1.0);
                    let ws = &mut wbuf[row + i_lo..=row + i_hi];
                    let ids = &mut idbuf[row + i_lo..=row + i_hi];
                    for (wp, ip) in ws.iter_mut().zip(ids.iter_mut()) {
                        let da = x * ax[0] + ay;
                        let pa = x * x + yy - da * da;
                        let pb = x * q[0] + qy;
                        x += dx;
                        let disc = pb * pb - pa * kq;
                        if disc < 0.0 || pa <= 1e-12 {
                            continue;
                        }
                        // t = den / pa; axial position s = t·da − p0a must lie in [0, len].
                        let den = pb - disc.sqrt();
                        let sd = den * da;
                        if den > NEAR_M * pa
                            && sd >= p0a * pa
                            && sd <= (len + p0a) * pa
                            && pa > f64::from(*wp) * den
                        {
                            *wp = (pa / den) as f32;
                            *ip = id;
                        }
                    }
                });
            }
        }
    }
}

impl Renderer {
    /// Gathers the primitives whose x range can meet the view of a camera at `cam_x`.
    pub(super) fn gather(&mut self, scene: &Scene, cam_x: f64) {
        self.refs.clear();
        let half = |z: f64| z * (COLOR_INTRINSICS.cx + 1.0) / COLOR_INTRINSICS.fx + 0.06;
        let (fz, nz) = (
            scene.wall_z_m + scene.wall_drift_m + 0.45,
            scene.next_row_z_m + 0.45,
        );
        let ext = scene.half_extent_x;
        let front = (cam_x - half(fz), cam_x + half(fz));
        let back = (cam_x - half(nz) - 0.06, cam_x + half(nz) + 0.06);
        let r = Scene::x_range(&scene.leaves, |l| l.centre[0], ext[0], back.0, back.1);
        for i in r {
            let l = &scene.leaves[i];
            let (a, b) = if l.next_row { back } else { front };
            let x = l.centre[0];
            if x + ext[0] >= a && x - ext[0] <= b {
                self.refs.push(Ref {
                    kind: Kind::Leaf,
                    idx: i as u32,
                });
            }
        }
        let r = Scene::x_range(&scene.apples, |a| a.centre[0], ext[1], back.0, back.1);
        for i in r {
            self.refs.push(Ref {
                kind: Kind::Apple,
                idx: i as u32,
            });
        }
        let mid = |c: &scene::Cylinder| 0.5 * (c.p0[0] + c.p1[0]);
        let r = Scene::x_range(&scene.cylinders, mid, ext[2], back.0, back.1);
        for i in r {
            self.refs.push(Ref {
                kind: Kind::Cyl,
                idx: i as u32,
            });
        }
    }
}
