//! The reachable workspace (paper Fig. 3): sampled over the joint space, drawn in three views
//! with a run's labelled candidates on top.
//!
//! For the PPRRR family with the gripper horizontal the tip is the planar two-link point plus
//! (d1, 0, d2) (see [`super::analytic`]), so the joint space is sampled as (θ3, θ4) on a fine grid
//! through the URDF's own forward kinematics at d1 = d2 = 0, θ5 = −(θ3 + θ4) (samples with θ5
//! beyond its limits dropped), and the prismatic travels are swept exactly: the side view (z
//! against height) fills each sample's z over the d2 travel, the top view (x against z) and the
//! front view (x against height) fill x over the d1 travel. Cells are `cell_m` squares; a cell is
//! in the envelope when some sample falls in it. Height is −y (the arm frame's y points down).

use std::collections::BTreeSet;
use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::analytic::Pprrr;
use super::{Oracle, Reason};

/// One of the three views.
#[derive(Debug, Clone)]
pub struct View {
    /// `top`, `side` or `front`.
    pub name: &'static str,
    /// Axis titles (horizontal, vertical).
    pub axes: (&'static str, &'static str),
    /// Occupied cells as (column, row) indices: the cell spans `[i·cell, (i+1)·cell)`.
    pub cells: BTreeSet<(i32, i32)>,
}

/// The sampled envelope.
#[derive(Debug, Clone)]
pub struct Envelope {
    /// Cell side, metres.
    pub cell_m: f64,
    /// Top (x, z), side (z, height), front (x, height).
    pub views: [View; 3],
    /// Joint samples kept (within all limits).
    pub samples: usize,
}

/// A labelled candidate to draw.
#[derive(Debug, Clone, Copy)]
pub struct Marker {
    /// Arm-frame point, metres.
    pub p: [f64; 3],
    /// The label's reason.
    pub reason: Reason,
}

impl View {
    fn coords(&self, p: [f64; 3]) -> (f64, f64) {
        match self.name {
            "top" => (p[0], p[2]),
            "side" => (p[2], -p[1]),
            _ => (p[0], -p[1]),
        }
    }
}

/// Sample the envelope of `arm` with `step_deg` between revolute samples and `cell_m` cells.
pub fn sample(arm: &Pprrr, step_deg: f64, cell_m: f64) -> Envelope {
    let chain = arm.chain();
    let lim: Vec<(f64, f64)> = chain.joints.iter().map(|j| (j.lower, j.upper)).collect();
    let step = step_deg.max(0.05).to_radians();
    let n3 = ((lim[2].1 - lim[2].0) / step).floor() as usize + 1;
    let n4 = ((lim[3].1 - lim[3].0) / step).floor() as usize + 1;
    let mut planar = Vec::new(); // (z, height) at d1 = d2 = 0, and x
    for i in 0..n3 {
        let t3 = (lim[2].0 + i as f64 * step).min(lim[2].1);
        for j in 0..n4 {
            let t4 = (lim[3].0 + j as f64 * step).min(lim[3].1);
            let t5 = -(t3 + t4);
            if t5 < lim[4].0 || t5 > lim[4].1 {
                continue;
            }
            let tip = chain
                .fk(&[lim[0].0, lim[1].0, t3, t4, t5])
                .translation
                .vector;
            planar.push([tip.x, tip.y, tip.z]);
        }
    }
    let cell = |v: f64| (v / cell_m).floor() as i32;
    let mut top = BTreeSet::new();
    let mut side = BTreeSet::new();
    let mut front = BTreeSet::new();
    let (d1_lo, d1_hi) = (lim[0].0, lim[0].1);
    let (d2_lo, d2_hi) = (lim[1].0, lim[1].1);
    // Samples are at d1 = d1_lo, d2 = d2_lo: the travels add [0, hi − lo] along x and z. In
    // this family x is d1 alone, so the top and front views are the x travel times the z and
    // height sets of the side view.
    let (mut xs_lo, mut xs_hi) = (i32::MAX, i32::MIN);
    for p in &planar {
        let hrow = cell(-p[1]);
        for zc in cell(p[2])..=cell(p[2] + d2_hi - d2_lo) {
            side.insert((zc, hrow));
        }
        xs_lo = xs_lo.min(cell(p[0]));
        xs_hi = xs_hi.max(cell(p[0] + d1_hi - d1_lo));
    }
    let zset: BTreeSet<i32> = side.iter().map(|c| c.0).collect();
    let hset: BTreeSet<i32> = side.iter().map(|c| c.1).collect();
    for xc in xs_lo..=xs_hi {
        top.extend(zset.iter().map(|&z| (xc, z)));
        front.extend(hset.iter().map(|&h| (xc, h)));
    }
    Envelope {
        cell_m,
        views: [
            View {
                name: "top",
                axes: ("x, along the aisle (m)", "z, toward the wall (m)"),
                cells: top,
            },
            View {
                name: "side",
                axes: (
                    "z, toward the wall (m)",
                    "height above the arm origin, −y (m)",
                ),
                cells: side,
            },
            View {
                name: "front",
                axes: (
                    "x, along the aisle (m)",
                    "height above the arm origin, −y (m)",
                ),
                cells: front,
            },
        ],
        samples: planar.len(),
    }
}

const ENVELOPE: RGBColor = RGBColor(205, 214, 228);
const REACHABLE: RGBColor = RGBColor(0, 170, 200);
const BLOCKED: RGBColor = RGBColor(235, 140, 20);
const UNREACHABLE: RGBColor = RGBColor(130, 40, 160);

fn class(r: Reason) -> usize {
    match r {
        Reason::Reachable => 0,
        Reason::BlockedFruit | Reason::BlockedCanopy => 1,
        _ => 2,
    }
}

fn draw_on<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    env: &Envelope,
    view: &View,
    markers: &[Marker],
    title: &str,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let c = env.cell_m;
    let (mut h0, mut h1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let mut grow = |h: f64, v: f64| {
        h0 = h0.min(h);
        h1 = h1.max(h);
        v0 = v0.min(v);
        v1 = v1.max(v);
    };
    for &(i, j) in &view.cells {
        grow(i as f64 * c, j as f64 * c);
        grow((i + 1) as f64 * c, (j + 1) as f64 * c);
    }
    if h0 > h1 {
        (h0, h1, v0, v1) = (0.0, 1.0, 0.0, 1.0);
    }
    // The view is the envelope with a margin: candidates far outside it (the next row, the
    // ground) would shrink the envelope to a corner; they are counted in the legend instead.
    let pad = 0.3;
    let inside = |h: f64, v: f64| {
        h.is_finite()
            && v.is_finite()
            && h >= h0 - pad
            && h <= h1 + pad
            && v >= v0 - pad
            && v <= v1 + pad
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d((h0 - pad)..(h1 + pad), (v0 - pad)..(v1 + pad))
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(view.axes.0)
        .y_desc(view.axes.1)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 15))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(e)?;
    chart
        .draw_series(view.cells.iter().map(|&(i, j)| {
            Rectangle::new(
                [
                    (i as f64 * c, j as f64 * c),
                    ((i + 1) as f64 * c, (j + 1) as f64 * c),
                ],
                ENVELOPE.filled(),
            )
        }))
        .map_err(e)?
        .label("reachable envelope (gripper horizontal)")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], ENVELOPE.filled()));
    let names = [
        "reachable",
        "blocked corridor (fruit / canopy)",
        "unreachable (travel / reach / limits)",
    ];
    let colours = [REACHABLE, BLOCKED, UNREACHABLE];
    for k in [2usize, 1, 0] {
        let of_class: Vec<(f64, f64)> = markers
            .iter()
            .filter(|m| class(m.reason) == k)
            .map(|m| view.coords(m.p))
            .collect();
        let shown: Vec<(f64, f64)> = of_class
            .iter()
            .copied()
            .filter(|&(h, v)| inside(h, v))
            .collect();
        let outside = of_class.len() - shown.len();
        let colour = colours[k];
        let label = if outside > 0 {
            format!(
                "{} ({}, {outside} beyond the view)",
                names[k],
                of_class.len()
            )
        } else {
            format!("{} ({})", names[k], of_class.len())
        };
        chart
            .draw_series(
                shown
                    .into_iter()
                    .map(|(h, v)| Circle::new((h, v), 2, colour.mix(0.6).filled())),
            )
            .map_err(e)?
            .label(label)
            .legend(move |(x, y)| Circle::new((x + 6, y), 4, colour.filled()));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

/// Draw `view` with `markers` as `<dir>/<view>.png` and `.svg`.
pub fn draw(
    env: &Envelope,
    view: &View,
    markers: &[Marker],
    title: &str,
    dir: &Path,
) -> Result<(), String> {
    crate::plot::ensure_font();
    let png = dir.join(format!("{}.png", view.name));
    let svg = dir.join(format!("{}.svg", view.name));
    draw_on(
        BitMapBackend::new(&png, (1000, 800)).into_drawing_area(),
        env,
        view,
        markers,
        title,
    )
    .map_err(|e| format!("{}: {e}", png.display()))?;
    draw_on(
        SVGBackend::new(&svg, (1000, 800)).into_drawing_area(),
        env,
        view,
        markers,
        title,
    )
    .map_err(|e| format!("{}: {e}", svg.display()))
}

#[cfg(test)]
mod tests {
    use super::super::chain::tests::reference;
    use super::*;

    #[test]
    fn envelope_agrees_with_the_analytic_oracle() {
        let arm = Pprrr::new(reference()).unwrap();
        let env = sample(&arm, 1.0, 0.02);
        assert!(env.samples > 1000);
        let side = &env.views[1];
        // Side view: a point inside a filled cell's centre is reachable at some d1 (x = 0.7),
        // and cells far outside are empty.
        let mut inside = 0;
        let mut agree = 0;
        for &(i, j) in side.cells.iter().step_by(7) {
            let (z, h) = ((i as f64 + 0.5) * 0.02, (j as f64 + 0.5) * 0.02);
            inside += 1;
            // The cell centre or a neighbour within half a cell is reachable.
            let ok = [
                (0.0, 0.0),
                (0.01, 0.0),
                (-0.01, 0.0),
                (0.0, 0.01),
                (0.0, -0.01),
            ]
            .iter()
            .any(|(dz, dh)| arm.solve([0.7, -(h + dh), z + dz]).is_ok());
            agree += ok as usize;
        }
        assert!(agree as f64 >= 0.97 * inside as f64, "{agree}/{inside}");
        // The other way round: reachable targets fall in a filled cell of every view.
        let mut st = 3u64;
        let mut next = || {
            st = st
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (st >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut checked = 0;
        while checked < 300 {
            let t = [-0.1 + 1.7 * next(), -0.8 + 1.6 * next(), 0.4 + 1.6 * next()];
            if arm.solve(t).is_err() {
                continue;
            }
            checked += 1;
            for v in &env.views {
                let (h, vv) = v.coords(t);
                let cell = ((h / 0.02).floor() as i32, (vv / 0.02).floor() as i32);
                let near = (-1..=1)
                    .any(|dx| (-1..=1).any(|dy| v.cells.contains(&(cell.0 + dx, cell.1 + dy))));
                assert!(near, "{t:?} reachable but outside the {} view", v.name);
            }
        }
        // The reach ends at 0.35 + 0.55 + 0.80 + 0.22 = 1.92 m.
        let zmax = side.cells.iter().map(|c| c.0).max().unwrap() as f64 * 0.02;
        assert!((1.88..1.94).contains(&zmax), "{zmax}");
    }

    #[test]
    fn views_are_drawn_as_png_and_svg() {
        let arm = Pprrr::new(reference()).unwrap();
        let env = sample(&arm, 3.0, 0.03);
        let dir = tempfile::tempdir().unwrap();
        let markers = [
            Marker {
                p: [0.7, 0.4, 1.5],
                reason: Reason::Reachable,
            },
            Marker {
                p: [f64::NAN, 0.4, 1.5],
                reason: Reason::OutOfReach,
            },
        ];
        for v in &env.views {
            draw(&env, v, &markers, "test", dir.path()).unwrap();
            let png = std::fs::read(dir.path().join(format!("{}.png", v.name))).unwrap();
            assert_eq!(&png[1..4], b"PNG");
            let svg = std::fs::read_to_string(dir.path().join(format!("{}.svg", v.name))).unwrap();
            assert!(svg.contains("reachable envelope"), "legend text in the SVG");
        }
    }
}
