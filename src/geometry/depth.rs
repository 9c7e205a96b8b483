//! Depth at a detection: from a colour pixel to a depth pixel, and the statistics of the depth
//! patch there (docs/design.md §4, §6).
//!
//! Pixel coordinates here are pixel-centre coordinates (pixel `i` spans `[i − 0.5, i + 0.5)`),
//! the convention of CameraInfo's `cx`, `cy`.

use super::{Intrinsics, Pose};
use crate::image::DepthImage;

/// How a colour pixel is mapped to a depth pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mapping {
    /// The paper's: scale by the image sizes (u·512/1920, v·424/1080), as if both cameras
    /// shared one optical centre and field of view.
    Scale,
    /// Correct: the colour ray at the measured depth, moved into the depth camera by the
    /// colour–depth extrinsic and projected with the depth intrinsics (iterated to a fixed point,
    /// since the depth that places the ray is the one being looked up).
    Registered {
        /// Colour intrinsics.
        rgb: Intrinsics,
        /// Depth intrinsics.
        depth: Intrinsics,
        /// Colour optical ← depth optical frame.
        rgb_from_depth: Pose,
    },
}

/// The patch sizes and limits of the lookup.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatchParams {
    /// Side of the square patch whose valid values give the median depth (paper: 5).
    pub patch_px: u32,
    /// Side of the window for D_local (15).
    pub window_px: u32,
    /// Radius around the candidate point for D_local, metres (0.05).
    pub local_radius_m: f64,
    /// Fewest valid patch values for a depth (13: more than half of the 5×5 patch).
    pub min_valid: u32,
    /// Mapped pixels nearer than this to the depth image edge are `boundary`.
    pub border_px: u32,
    /// Depths outside `[min_range_m, max_range_m]` are `out_of_range`.
    pub min_range_m: f64,
    /// See `min_range_m`.
    pub max_range_m: f64,
}

impl Default for PatchParams {
    fn default() -> Self {
        PatchParams {
            patch_px: 5,
            window_px: 15,
            local_radius_m: 0.05,
            min_valid: 13,
            border_px: 7,
            min_range_m: 0.5,
            max_range_m: 4.5,
        }
    }
}

/// What the lookup found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// A depth in range.
    Ok,
    /// The mapped pixel is within `border_px` of the depth image edge (or outside it).
    Boundary,
    /// Fewer than `min_valid` valid values in the patch.
    NoDepth,
    /// The median is outside the configured range.
    OutOfRange,
    /// The box is far smaller than the object would look at that depth: the depth belongs to
    /// something in front of it (a leaf around the gap a far apple shows through).
    TooSmall,
}

impl Status {
    /// The name stored in tables.
    pub fn name(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Boundary => "boundary",
            Status::NoDepth => "no_depth",
            Status::OutOfRange => "out_of_range",
            Status::TooSmall => "too_small",
        }
    }
}

/// The depth at one detection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthSample {
    /// Mapped depth pixel (pixel-centre coordinates, before rounding).
    pub du: f64,
    /// See `du`.
    pub dv: f64,
    /// Valid values in the patch.
    pub valid: u32,
    /// Z of the candidate in the colour camera frame, metres (`None` unless a median exists).
    pub z_m: Option<f64>,
    /// Median of the patch's valid depth values (depth camera Z), metres.
    pub median_m: Option<f64>,
    /// Population variance of the valid patch depths, m².
    pub sigma_z_m2: Option<f64>,
    /// Share of the window whose 3-D points lie within `local_radius_m` of the candidate.
    pub d_local: Option<f64>,
    /// What was found.
    pub status: Status,
}

/// Median and population variance of the valid (positive, finite) values of the `side`² patch
/// centred on pixel `(cu, cv)`, with their count. Pixels outside the image are skipped.
fn patch_stats(img: &DepthImage, cu: i64, cv: i64, side: u32) -> (u32, Option<f64>, Option<f64>) {
    let half = side as i64 / 2;
    let mut vals = [0f32; 81];
    let mut n = 0usize;
    for y in cv - half..=cv + half {
        for x in cu - half..=cu + half {
            if x < 0 || y < 0 || x >= img.width as i64 || y >= img.height as i64 {
                continue;
            }
            let z = img.m[(y * img.width as i64 + x) as usize];
            if z > 0.0 && z.is_finite() && n < vals.len() {
                vals[n] = z;
                n += 1;
            }
        }
    }
    if n == 0 {
        return (0, None, None);
    }
    let v = &mut vals[..n];
    v.sort_unstable_by(f32::total_cmp);
    let median = if n % 2 == 1 {
        v[n / 2] as f64
    } else {
        (v[n / 2 - 1] as f64 + v[n / 2] as f64) / 2.0
    };
    let mean = v.iter().map(|&z| z as f64).sum::<f64>() / n as f64;
    let var = v.iter().map(|&z| (z as f64 - mean).powi(2)).sum::<f64>() / n as f64;
    (n as u32, Some(median), Some(var))
}

/// The depth pixel for colour pixel `(u, v)` under the scale mapping.
fn scale_pixel(u: f64, v: f64, rgb_size: (u32, u32), img: &DepthImage) -> (f64, f64) {
    // Pixel centres: pixel i of the colour image covers [i, i+1) in edge coordinates.
    let su = img.width as f64 / rgb_size.0.max(1) as f64;
    let sv = img.height as f64 / rgb_size.1.max(1) as f64;
    ((u + 0.5) * su - 0.5, (v + 0.5) * sv - 0.5)
}

/// Look up the depth of the detection whose box centre is colour pixel `(u, v)`.
///
/// `rgb_size` is the colour image's width and height (for the scale mapping).
pub fn sample(
    u: f64,
    v: f64,
    rgb_size: (u32, u32),
    img: &DepthImage,
    mapping: &Mapping,
    p: &PatchParams,
) -> DepthSample {
    let mut out = DepthSample {
        du: f64::NAN,
        dv: f64::NAN,
        valid: 0,
        z_m: None,
        median_m: None,
        sigma_z_m2: None,
        d_local: None,
        status: Status::NoDepth,
    };
    let (w, h) = (img.width as f64, img.height as f64);
    let border = p.border_px as f64;
    let inside = |du: f64, dv: f64| {
        du.is_finite()
            && dv.is_finite()
            && du.round() >= border
            && dv.round() >= border
            && du.round() <= w - 1.0 - border
            && dv.round() <= h - 1.0 - border
    };
    // Start from the scale mapping (also the whole answer for `Scale`).
    let (mut du, mut dv) = scale_pixel(u, v, rgb_size, img);
    let (mut valid, mut median, mut var) = (0, None, None);
    if inside(du, dv) {
        (valid, median, var) = patch_stats(img, du.round() as i64, dv.round() as i64, p.patch_px);
    }
    let mut z_rgb = median;
    if let Mapping::Registered {
        rgb,
        depth,
        rgb_from_depth,
    } = mapping
    {
        let depth_from_rgb = rgb_from_depth.inverse();
        // The colour ray crosses the depth image along an epipolar segment. Walk it from near to
        // far and start from the first depth that agrees with the ray (the surface the colour
        // camera sees; a farther agreement would be hidden behind it); without one, start at
        // the scale guess, or mid-range.
        let mut z = median
            .filter(|_| valid >= p.min_valid)
            .unwrap_or((p.min_range_m + p.max_range_m) / 2.0);
        let steps = 96;
        let ratio = (p.max_range_m / p.min_range_m.max(0.05)).max(1.0);
        for k in 0..steps {
            let zr = p.min_range_m.max(0.05) * ratio.powf(k as f64 / (steps - 1) as f64);
            let p_rgb = rgb.back_project(u, v, zr);
            let Some((pu, pv)) = depth.project(depth_from_rgb.apply(p_rgb)) else {
                continue;
            };
            if !inside(pu, pv) {
                continue;
            }
            let (x, y) = (pu.round() as i64, pv.round() as i64);
            let zd = img.m[(y * img.width as i64 + x) as usize] as f64;
            if !(zd > 0.0 && zd.is_finite()) {
                continue;
            }
            let zm = rgb_from_depth.apply(depth.back_project(pu, pv, zd))[2];
            if (zm - zr).abs() <= 0.02 + 0.02 * zr {
                z = zm;
                break;
            }
        }
        let mut last: Option<(i64, i64)> = None;
        (valid, median, var, z_rgb) = (0, None, None, None);
        for _ in 0..8 {
            let p_rgb = rgb.back_project(u, v, z);
            let Some((pu, pv)) = depth.project(depth_from_rgb.apply(p_rgb)) else {
                // Behind the depth camera: no pixel (reported as boundary).
                (du, dv) = (f64::NAN, f64::NAN);
                break;
            };
            (du, dv) = (pu, pv);
            if !inside(du, dv) {
                (valid, median, var, z_rgb) = (0, None, None, None);
                break;
            }
            let px = (du.round() as i64, dv.round() as i64);
            (valid, median, var) = patch_stats(img, px.0, px.1, p.patch_px);
            let (Some(m), true) = (median, valid >= p.min_valid) else {
                z_rgb = None;
                break;
            };
            let q = rgb_from_depth.apply(depth.back_project(du, dv, m));
            z_rgb = Some(q[2]);
            if last == Some(px) {
                break;
            }
            last = Some(px);
            z = q[2];
        }
    }
    out.du = du;
    out.dv = dv;
    if !inside(du, dv) {
        out.status = Status::Boundary;
        return out;
    }
    out.valid = valid;
    if valid < p.min_valid || median.is_none() {
        out.status = Status::NoDepth;
        return out;
    }
    out.median_m = median;
    out.sigma_z_m2 = var;
    out.z_m = z_rgb;
    let m = median.unwrap_or(0.0);
    if !(m >= p.min_range_m && m <= p.max_range_m) {
        out.status = Status::OutOfRange;
        return out;
    }
    out.d_local = Some(d_local(img, du, dv, m, mapping, p));
    out.status = Status::Ok;
    out
}

/// The size check of a sample with status `ok`: a box whose longer side (colour pixels) is
/// below `min_ratio` × the diameter a sphere of `radius_m` has at the sample's depth, for
/// colour focal length `fx`, becomes [`Status::TooSmall`]. `min_ratio` 0 (or a non-positive
/// `fx` or radius) turns the check off.
pub fn check_size(s: &mut DepthSample, long_side_px: f64, fx: f64, radius_m: f64, min_ratio: f64) {
    if s.status != Status::Ok || !(min_ratio > 0.0 && fx > 0.0 && radius_m > 0.0) {
        return;
    }
    let Some(z) = s.z_m.or(s.median_m).filter(|z| *z > 0.0) else {
        return;
    };
    let expected = 2.0 * fx * radius_m / z;
    if long_side_px < min_ratio * expected {
        s.status = Status::TooSmall;
    }
}

/// D_local: the share of the `window_px`² window around the mapped pixel whose back-projected
/// points lie within `local_radius_m` of the candidate point (both in the depth camera frame;
/// invalid pixels count as not near). Under the scale mapping the depth intrinsics are not
/// needed by the paper's method, so the window is back-projected with the depth camera's
/// nominal Kinect v2 intrinsics when none are given.
fn d_local(img: &DepthImage, du: f64, dv: f64, z: f64, mapping: &Mapping, p: &PatchParams) -> f64 {
    let k = match mapping {
        Mapping::Registered { depth, .. } => *depth,
        Mapping::Scale => KINECT_DEPTH,
    };
    let centre = k.back_project(du.round(), dv.round(), z);
    let half = p.window_px as i64 / 2;
    let (cu, cv) = (du.round() as i64, dv.round() as i64);
    let r2 = p.local_radius_m * p.local_radius_m;
    let mut near = 0u32;
    for y in cv - half..=cv + half {
        for x in cu - half..=cu + half {
            if x < 0 || y < 0 || x >= img.width as i64 || y >= img.height as i64 {
                continue;
            }
            let zz = img.m[(y * img.width as i64 + x) as usize] as f64;
            if !(zz > 0.0 && zz.is_finite()) {
                continue;
            }
            let q = k.back_project(x as f64, y as f64, zz);
            let d2 = (q[0] - centre[0]).powi(2)
                + (q[1] - centre[1]).powi(2)
                + (q[2] - centre[2]).powi(2);
            if d2 <= r2 {
                near += 1;
            }
        }
    }
    let side = p.window_px as f64;
    near as f64 / (side * side)
}

/// Kinect v2 depth intrinsics (docs/design.md §3.3), for D_local under the scale mapping when the
/// bag has no depth CameraInfo.
pub const KINECT_DEPTH: Intrinsics = Intrinsics {
    width: 512,
    height: 424,
    fx: 365.5,
    fy: 365.5,
    cx: 257.0,
    cy: 205.0,
};

#[cfg(test)]
mod tests {
    use super::*;

    const RGB: Intrinsics = Intrinsics {
        width: 1920,
        height: 1080,
        fx: 1081.37,
        fy: 1081.37,
        cx: 959.5,
        cy: 539.5,
    };

    /// A depth image of a flat wall at `z` metres with a box of `z_near` (an apple) rendered
    /// from the depth camera placed at `t` in the colour frame.
    fn wall(z: f32) -> DepthImage {
        DepthImage {
            width: 512,
            height: 424,
            m: vec![z; 512 * 424],
        }
    }

    fn registered() -> Mapping {
        Mapping::Registered {
            rgb: RGB,
            depth: KINECT_DEPTH,
            rgb_from_depth: Pose::from_translation([-0.052, 0.0, 0.0]),
        }
    }

    #[test]
    fn registered_mapping_finds_the_pixel_the_point_projects_to() {
        // A small square of nearer depth where the colour ray at 1.0 m hits the depth image.
        let mut img = wall(2.0);
        let (u, v) = (1300.0, 400.0);
        let p_rgb = RGB.back_project(u, v, 1.0);
        let p_d = [p_rgb[0] + 0.052, p_rgb[1], p_rgb[2]];
        let (pu, pv) = KINECT_DEPTH.project(p_d).unwrap();
        for y in (pv.round() as i64 - 4)..=(pv.round() as i64 + 4) {
            for x in (pu.round() as i64 - 4)..=(pu.round() as i64 + 4) {
                img.m[(y * 512 + x) as usize] = 1.0;
            }
        }
        let s = sample(
            u,
            v,
            (1920, 1080),
            &img,
            &registered(),
            &PatchParams::default(),
        );
        assert_eq!(s.status, Status::Ok, "{s:?}");
        assert!(
            (s.du - pu).abs() < 0.5 && (s.dv - pv).abs() < 0.5,
            "{s:?} vs {pu},{pv}"
        );
        assert!((s.z_m.unwrap() - 1.0).abs() < 1e-6);
        assert_eq!(s.sigma_z_m2, Some(0.0));
        // The scale mapping looks elsewhere and sees the wall.
        let s = sample(
            u,
            v,
            (1920, 1080),
            &img,
            &Mapping::Scale,
            &PatchParams::default(),
        );
        assert_eq!(s.status, Status::Ok);
        assert!((s.z_m.unwrap() - 2.0).abs() < 1e-6, "{s:?}");
    }

    #[test]
    fn statuses_are_reported_not_dropped() {
        let p = PatchParams::default();
        // The corner of the colour image maps to the depth image's border.
        let s = sample(2.0, 2.0, (1920, 1080), &wall(1.0), &Mapping::Scale, &p);
        assert_eq!(s.status, Status::Boundary);
        let s = sample(960.0, 540.0, (1920, 1080), &wall(0.0), &Mapping::Scale, &p);
        assert_eq!((s.status, s.valid), (Status::NoDepth, 0));
        let s = sample(
            960.0,
            540.0,
            (1920, 1080),
            &wall(f32::NAN),
            &registered(),
            &p,
        );
        assert_eq!(s.status, Status::NoDepth);
        let s = sample(960.0, 540.0, (1920, 1080), &wall(6.0), &Mapping::Scale, &p);
        assert_eq!(s.status, Status::OutOfRange);
        assert_eq!(s.median_m, Some(6.0));
    }

    #[test]
    fn boxes_far_too_small_for_their_depth_are_too_small() {
        let p = PatchParams::default();
        let ok = sample(960.0, 540.0, (1920, 1080), &wall(1.0), &Mapping::Scale, &p);
        assert_eq!(ok.status, Status::Ok);
        // An apple of 40 mm at 1 m is 86.5 px across at fx 1081.37.
        let check = |long: f64, ratio: f64| {
            let mut s = ok;
            check_size(&mut s, long, 1081.37, 0.04, ratio);
            s.status
        };
        assert_eq!(check(17.0, 0.4), Status::TooSmall);
        assert_eq!(check(40.0, 0.4), Status::Ok);
        // Off, or without a focal length: unchanged.
        assert_eq!(check(17.0, 0.0), Status::Ok);
        let mut s = ok;
        check_size(&mut s, 17.0, f64::NAN, 0.04, 0.4);
        assert_eq!(s.status, Status::Ok);
        // Only an `ok` sample is checked; the depth stays in the row.
        let mut s = sample(960.0, 540.0, (1920, 1080), &wall(0.0), &Mapping::Scale, &p);
        check_size(&mut s, 1.0, 1081.37, 0.04, 0.4);
        assert_eq!(s.status, Status::NoDepth);
        let mut s = ok;
        check_size(&mut s, 17.0, 1081.37, 0.04, 0.4);
        assert_eq!(s.z_m, ok.z_m);
    }

    #[test]
    fn patch_median_ignores_invalid_values_and_variance_is_population() {
        let mut img = wall(0.0);
        let (cu, cv) = (100i64, 100i64);
        let vals = [1.0f32, 1.2, 1.1, 0.9];
        for (k, z) in vals.iter().enumerate() {
            img.m[((cv) * 512 + cu - 1 + k as i64) as usize] = *z;
        }
        let (n, med, var) = patch_stats(&img, cu, cv, 5);
        assert_eq!(n, 4);
        assert!((med.unwrap() - 1.05).abs() < 1e-6);
        // mean 1.05; deviations² 0.0025, 0.0225, 0.0025, 0.0225 → 0.0125
        assert!((var.unwrap() - 0.0125).abs() < 1e-6);
    }

    #[test]
    fn d_local_of_a_flat_wall_and_of_a_lone_point() {
        let p = PatchParams::default();
        let s = sample(960.0, 540.0, (1920, 1080), &wall(1.0), &registered(), &p);
        // A wall at 1 m: 15 px ≈ 41 mm across at 1 m, so every window point is within 50 mm.
        assert_eq!(s.d_local, Some(1.0));
        let mut img = wall(0.0);
        let (du, dv) = (s.du.round() as i64, s.dv.round() as i64);
        for y in dv - 2..=dv + 2 {
            for x in du - 2..=du + 2 {
                img.m[(y * 512 + x) as usize] = 1.0;
            }
        }
        let s2 = sample(960.0, 540.0, (1920, 1080), &img, &registered(), &p);
        assert!((s2.d_local.unwrap() - 25.0 / 225.0).abs() < 1e-9, "{s2:?}");
    }
}
