//! The circle fits of steps 3 and 4 of the refinement (see [`super`]): a circle fitted to a
//! component's boundary with its radius kept in range, and the box of its disc limited to the
//! component.

use super::{Grid, RefineParams};

/// A fitted circle in reduced cells: centre and radius.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    pub cx: f64,
    pub cy: f64,
    pub r: f64,
}

/// Fit a circle to boundary points, with the radius kept within `[r_lo, r_hi]`: six rounds of
/// a least-squares (Kåsa) fit on the inliers; when its radius is out of range, the radius is
/// clamped and the centre moved by five Gauss–Newton steps; inliers are the points within
/// `[r − tol, r + 2·tol]` of the centre (`tol` = max(1, 0.08 r)), so that the outer envelope
/// wins over inner edges. `None` with fewer than 8 points.
pub fn fit_circle(px: &[f64], py: &[f64], r_lo: f64, r_hi: f64) -> Option<Circle> {
    if px.len() < 8 || px.len() != py.len() {
        return None;
    }
    let mut inl = vec![true; px.len()];
    let mut res = None;
    for _ in 0..6 {
        let pts = || {
            px.iter()
                .zip(py)
                .zip(&inl)
                .filter(|(_, k)| **k)
                .map(|(p, _)| p)
        };
        let n = pts().count();
        if n < 8 {
            break;
        }
        // Normal equations of [2x 2y 1]·(cx, cy, c) = x² + y².
        let mut a = [[0.0f64; 3]; 3];
        let mut b = [0.0f64; 3];
        for (&x, &y) in pts() {
            let row = [2.0 * x, 2.0 * y, 1.0];
            let rhs = x * x + y * y;
            for i in 0..3 {
                for j in 0..3 {
                    a[i][j] += row[i] * row[j];
                }
                b[i] += row[i] * rhs;
            }
        }
        let m = nalgebra::Matrix3::from_fn(|i, j| a[i][j]);
        let Some(sol) = m.lu().solve(&nalgebra::Vector3::new(b[0], b[1], b[2])) else {
            break;
        };
        let (mut cx, mut cy) = (sol[0], sol[1]);
        let mut r = (sol[2] + cx * cx + cy * cy).max(1e-6).sqrt();
        if !(r_lo..=r_hi).contains(&r) {
            r = r.clamp(r_lo.min(r_hi), r_hi.max(r_lo));
            for _ in 0..5 {
                let (mut jj, mut jr) = ([0.0f64; 3], [0.0f64; 2]);
                for (&x, &y) in pts() {
                    let (dx, dy) = (x - cx, y - cy);
                    let d = (dx * dx + dy * dy).sqrt() + 1e-9;
                    let (gx, gy) = (dx / d, dy / d);
                    jj[0] += gx * gx;
                    jj[1] += gx * gy;
                    jj[2] += gy * gy;
                    jr[0] += gx * (d - r);
                    jr[1] += gy * (d - r);
                }
                let det = jj[0] * jj[2] - jj[1] * jj[1];
                if det.abs() < 1e-12 {
                    break;
                }
                cx += (jj[2] * jr[0] - jj[1] * jr[1]) / det;
                cy += (jj[0] * jr[1] - jj[1] * jr[0]) / det;
            }
        }
        if !(cx.is_finite() && cy.is_finite() && r.is_finite()) {
            break;
        }
        res = Some(Circle { cx, cy, r });
        let tol = (0.08 * r).max(1.0);
        for ((k, &x), &y) in inl.iter_mut().zip(px).zip(py) {
            let d = ((x - cx).powi(2) + (y - cy).powi(2)).sqrt();
            *k = d >= r - tol && d <= r + 2.0 * tol;
        }
    }
    res
}

/// A component on a sub-rectangle of the grid: `mask[(y - oy) * w + (x - ox)]`.
pub(super) struct Patch<'a> {
    pub(super) mask: &'a [u8],
    pub(super) w: usize,
    pub(super) h: usize,
    /// Grid coordinates of the patch's cell (0, 0) (−1 for a padded patch at the image edge).
    pub(super) ox: isize,
    pub(super) oy: isize,
}

impl Patch<'_> {
    pub(super) fn at(&self, x: usize, y: usize) -> bool {
        self.mask[y * self.w + x] != 0
    }

    /// Boundary points (grid coordinates): cells with a 4-neighbour inside the patch that is
    /// not in it. Cells on the patch's own border are not used when `skip_border`.
    pub(super) fn boundary(&self, skip_border: bool, px: &mut Vec<f64>, py: &mut Vec<f64>) {
        px.clear();
        py.clear();
        for y in 0..self.h {
            for x in 0..self.w {
                if !self.at(x, y) {
                    continue;
                }
                let border = x == 0 || y == 0 || x + 1 == self.w || y + 1 == self.h;
                if border && skip_border {
                    continue;
                }
                let out = (x > 0 && !self.at(x - 1, y))
                    || (x + 1 < self.w && !self.at(x + 1, y))
                    || (y > 0 && !self.at(x, y - 1))
                    || (y + 1 < self.h && !self.at(x, y + 1));
                if out {
                    px.push((x as isize + self.ox) as f64);
                    py.push((y as isize + self.oy) as f64);
                }
            }
        }
    }
}

/// The box of a fitted disc limited to the component's extent inside it (full-resolution
/// pixel edges, clipped to the image), the disc's coverage by the component and the component's
/// share inside the disc.
pub(super) fn disc_box(
    patch: &Patch<'_>,
    c: Circle,
    g: &Grid<'_>,
    p: &RefineParams,
) -> Option<([f32; 4], f64, f64)> {
    let (mut n, mut inside) = (0usize, 0usize);
    let (mut x0, mut y0, mut x1, mut y1) = (isize::MAX, isize::MAX, isize::MIN, isize::MIN);
    for y in 0..patch.h {
        for x in 0..patch.w {
            if !patch.at(x, y) {
                continue;
            }
            n += 1;
            let (gx, gy) = (x as isize + patch.ox, y as isize + patch.oy);
            let d = ((gx as f64 - c.cx).powi(2) + (gy as f64 - c.cy).powi(2)).sqrt();
            if d <= c.r {
                inside += 1;
                x0 = x0.min(gx);
                y0 = y0.min(gy);
                x1 = x1.max(gx);
                y1 = y1.max(gy);
            }
        }
    }
    if inside == 0 {
        return None;
    }
    let f = g.factor as f64;
    let (cxf, cyf, rf) = (f * c.cx + f / 2.0, f * c.cy + f / 2.0, f * c.r + f / 2.0);
    let m = p.margin;
    let (w, h) = (g.width as f64, g.height as f64);
    let b = [
        (cxf - rf).max(f * x0 as f64 - m).clamp(0.0, w),
        (cyf - rf).max(f * y0 as f64 - m).clamp(0.0, h),
        (cxf + rf).min(f * x1 as f64 + f + m).clamp(0.0, w),
        (cyf + rf).min(f * y1 as f64 + f + m).clamp(0.0, h),
    ];
    let support = inside as f64 / (std::f64::consts::PI * c.r * c.r);
    Some((b.map(|v| v as f32), support, inside as f64 / n as f64))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_circle_is_recovered_from_its_boundary_and_its_radius_kept_in_range() {
        let (px, py): (Vec<f64>, Vec<f64>) = (0..40)
            .map(|k| {
                let a = k as f64 / 40.0 * std::f64::consts::TAU;
                (30.0 + 12.0 * a.cos(), 20.0 + 12.0 * a.sin())
            })
            .unzip();
        let c = fit_circle(&px, &py, 5.0, 20.0).expect("a fit");
        assert!(
            (c.cx - 30.0).abs() < 0.01 && (c.cy - 20.0).abs() < 0.01,
            "{c:?}"
        );
        assert!((c.r - 12.0).abs() < 0.01, "{c:?}");
        let clamped = fit_circle(&px, &py, 5.0, 10.0).expect("a fit");
        assert!(clamped.r <= 10.0 + 1e-9, "{clamped:?}");
        assert!((clamped.cx - 30.0).abs() < 0.5, "{clamped:?}");
        assert_eq!(fit_circle(&px[..7], &py[..7], 5.0, 20.0), None);
    }
}
