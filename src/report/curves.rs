//! Learning curves (paper Fig. 4 and Fig. 6): accuracy against labelled samples, the mean
//! over seeds with its 95 % Student-t band, one line per strategy, drawn as PNG and SVG.

use std::collections::BTreeMap;
use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::learn::stats;

/// One line of a figure: (labelled samples, mean, band low, band high), x increasing.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// The legend entry.
    pub label: String,
    /// The points.
    pub points: Vec<(f64, f64, f64, f64)>,
    /// Seeds behind each point (the fewest over the line).
    pub seeds: usize,
}

/// One evaluation of one loop: (labelled, accuracy), grouped by line.
pub type Evaluations = BTreeMap<String, BTreeMap<u32, Vec<f64>>>;

/// The mean and 95 % band of each line's accuracies at each labelled count.
pub fn series(evals: &Evaluations) -> Vec<Series> {
    evals
        .iter()
        .map(|(label, by_x)| {
            let mut seeds = usize::MAX;
            let points = by_x
                .iter()
                .map(|(&x, ys)| {
                    let s = stats::summary(ys);
                    seeds = seeds.min(s.n);
                    (x as f64, s.mean, s.ci_lo, s.ci_hi)
                })
                .collect();
            Series {
                label: label.clone(),
                points,
                seeds: if seeds == usize::MAX { 0 } else { seeds },
            }
        })
        .collect()
}

/// Lines with exactly the same points drawn once, their labels joined with " = " (for a binary
/// label uncertainty, margin and entropy give the same curves; three lines on top of each other
/// would show only the last).
pub fn merge_identical(lines: Vec<Series>) -> Vec<Series> {
    let mut out: Vec<Series> = Vec::new();
    for l in lines {
        match out.iter_mut().find(|o| o.points == l.points) {
            Some(o) => o.label = format!("{} = {}", o.label, l.label),
            None => out.push(l),
        }
    }
    out
}

/// A fixed colour per strategy, so every figure agrees; a cold start's line (its label ends in
/// "(cold)") is the strategy's colour lightened.
fn colour(label: &str) -> RGBColor {
    let c = strategy_colour(label);
    if label.ends_with("(cold)") {
        let mix = |v: u8| ((u16::from(v) + 2 * 255) / 3) as u8;
        RGBColor(mix(c.0), mix(c.1), mix(c.2))
    } else {
        c
    }
}

fn strategy_colour(label: &str) -> RGBColor {
    match label.split_whitespace().next().unwrap_or("") {
        "random" => RGBColor(110, 110, 110),
        "uncertainty" => RGBColor(31, 119, 180),
        "margin" => RGBColor(44, 160, 44),
        "entropy" => RGBColor(214, 39, 40),
        "qbc" => RGBColor(148, 103, 189),
        _ => RGBColor(255, 127, 14),
    }
}

/// The x axis of learning curves.
pub const LABELLED_AXIS: &str = "labelled samples (initial set + queries)";

/// Draw `lines` into `<stem>.png` and `<stem>.svg`, the x axis labelled [`LABELLED_AXIS`];
/// `marks` are x values drawn as dashed vertical lines (budgets), with their labels.
pub fn draw(
    lines: &[Series],
    title: &str,
    y_desc: &str,
    marks: &[(f64, String)],
    stem: &Path,
) -> Result<(), String> {
    draw_with_axis(lines, title, LABELLED_AXIS, y_desc, marks, stem)
}

/// [`draw`] with the x axis labelled `x_desc`.
pub fn draw_with_axis(
    lines: &[Series],
    title: &str,
    x_desc: &str,
    y_desc: &str,
    marks: &[(f64, String)],
    stem: &Path,
) -> Result<(), String> {
    crate::plot::ensure_font();
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    draw_on(
        BitMapBackend::new(&png, (1000, 650)).into_drawing_area(),
        lines,
        title,
        x_desc,
        y_desc,
        marks,
    )
    .map_err(|e| format!("{}: {e}", png.display()))?;
    draw_on(
        SVGBackend::new(&svg, (1000, 650)).into_drawing_area(),
        lines,
        title,
        x_desc,
        y_desc,
        marks,
    )
    .map_err(|e| format!("{}: {e}", svg.display()))
}

fn draw_on<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    lines: &[Series],
    title: &str,
    x_desc: &str,
    y_desc: &str,
    marks: &[(f64, String)],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let pts = lines.iter().flat_map(|l| l.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, m, lo, hi) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        for v in [m, lo, hi].into_iter().filter(|v| v.is_finite()) {
            y0 = y0.min(v);
            y1 = y1.max(v);
        }
    }
    if x0 >= x1 {
        (x0, x1) = (0.0, 1.0);
    }
    if y0 >= y1 {
        (y0, y1) = (0.0, 1.0);
    }
    // Accuracy in percent, the axis a little wider than the bands.
    let pad = (y1 - y0) * 0.08 + 0.005;
    let (ylo, yhi) = ((y0 - pad) * 100.0, (y1 + pad) * 100.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(14)
        .x_label_area_size(48)
        .y_label_area_size(62)
        .build_cartesian_2d(x0..x1, ylo..yhi)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .light_line_style(WHITE)
        .bold_line_style(RGBColor(225, 225, 225))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| {
            // Whole percent unless the axis spans only a few points.
            if yhi - ylo < 6.0 {
                format!("{y:.1}")
            } else {
                format!("{y:.0}")
            }
        })
        .draw()
        .map_err(e)?;
    for (x, label) in marks {
        chart
            .draw_series(DashedLineSeries::new(
                [(*x, ylo), (*x, yhi)],
                6,
                4,
                RGBColor(150, 150, 150).stroke_width(1),
            ))
            .map_err(e)?;
        // The label sits just left of its line, so the last one stays inside the plot.
        let style = ("sans-serif", 13)
            .into_font()
            .color(&RGBColor(90, 90, 90))
            .pos(plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Right,
                plotters::style::text_anchor::VPos::Top,
            ));
        chart
            .draw_series(std::iter::once(Text::new(
                format!("{label} "),
                (*x, yhi - (yhi - ylo) * 0.02),
                style,
            )))
            .map_err(e)?;
    }
    for l in lines {
        let c = colour(&l.label);
        let band: Vec<(f64, f64)> = l
            .points
            .iter()
            .filter(|p| p.2.is_finite() && p.3.is_finite())
            .map(|p| (p.0, p.3 * 100.0))
            .chain(
                l.points
                    .iter()
                    .rev()
                    .filter(|p| p.2.is_finite() && p.3.is_finite())
                    .map(|p| (p.0, p.2 * 100.0)),
            )
            .collect();
        if band.len() >= 3 {
            chart
                .draw_series(std::iter::once(Polygon::new(band, c.mix(0.15).filled())))
                .map_err(e)?;
        }
    }
    for l in lines {
        let c = colour(&l.label);
        chart
            .draw_series(LineSeries::new(
                l.points.iter().map(|p| (p.0, p.1 * 100.0)),
                c.stroke_width(2),
            ))
            .map_err(e)?
            .label(format!("{} (n = {})", l.label, l.seeds))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .draw()
        .map_err(e)?;
    root.present().map_err(e)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bands_hold_their_means_and_files_are_written() {
        let mut evals: Evaluations = BTreeMap::new();
        for (s, lift) in [("random", 0.0), ("entropy", 0.02)] {
            let m = evals.entry(s.to_string()).or_default();
            for x in [10u32, 20, 30] {
                m.insert(
                    x,
                    (0..5)
                        .map(|r| 0.6 + lift + x as f64 * 0.002 + r as f64 * 0.001)
                        .collect(),
                );
            }
        }
        let lines = series(&evals);
        assert_eq!(lines.len(), 2);
        for l in &lines {
            assert_eq!(l.seeds, 5);
            assert!(l.points.iter().all(|p| p.2 <= p.1 && p.1 <= p.3));
        }
        let d = tempfile::tempdir().unwrap();
        let stem = d.path().join("curves");
        draw(
            &lines,
            "test",
            "test accuracy (%)",
            &[(20.0, "20".into())],
            &stem,
        )
        .unwrap();
        assert!(std::fs::metadata(stem.with_extension("png")).unwrap().len() > 5_000);
        let svg = std::fs::read_to_string(stem.with_extension("svg")).unwrap();
        assert!(svg.contains("entropy (n = 5)") && svg.contains("test accuracy"));
    }
}
