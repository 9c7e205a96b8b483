//! The report's two chart shapes besides the learning curves: grouped bars (perception by
//! visibility, label reasons) and lines with marked points (error distributions, the filter's
//! threshold sweep). Both are drawn as PNG and SVG from the same code.

use std::path::Path;

use plotters::coord::Shift;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// The size of every chart, pixels.
const SIZE: (u32, u32) = (1000, 620);

/// Colours for groups and lines, in order (matplotlib's first five, readable in print).
pub const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(110, 110, 110),
];

/// A grouped bar chart: one cluster per category, one bar per group.
#[derive(Debug, Clone)]
pub struct Bars {
    /// Title over the chart.
    pub title: String,
    /// The x axis' description.
    pub x_desc: String,
    /// The y axis' description (with its unit).
    pub y_desc: String,
    /// Category names along x.
    pub categories: Vec<String>,
    /// (legend entry, one value per category; NaN draws no bar).
    pub groups: Vec<(String, Vec<f64>)>,
    /// The y axis' range; `None` fits the values.
    pub y_range: Option<(f64, f64)>,
    /// Decimals of the value written over each bar.
    pub decimals: usize,
}

/// One line of a [`Lines`] chart.
#[derive(Debug, Clone)]
pub struct Line {
    /// Legend entry.
    pub label: String,
    /// Points, x increasing.
    pub points: Vec<(f64, f64)>,
    /// Dashed instead of solid.
    pub dashed: bool,
}

/// A line chart with optional labelled points on top.
#[derive(Debug, Clone)]
pub struct Lines {
    /// Title over the chart.
    pub title: String,
    /// The x axis' description (with its unit).
    pub x_desc: String,
    /// The y axis' description (with its unit).
    pub y_desc: String,
    /// The lines, coloured by [`PALETTE`] in order.
    pub lines: Vec<Line>,
    /// (label, point) drawn as black dots with their labels.
    pub marks: Vec<(String, (f64, f64))>,
    /// Horizontal reference lines: (y, label), dashed grey.
    pub h_refs: Vec<(f64, String)>,
    /// Axis ranges; `None` fits the data.
    pub x_range: Option<(f64, f64)>,
    /// See `x_range`.
    pub y_range: Option<(f64, f64)>,
    /// Where the legend goes.
    pub legend: SeriesLabelPosition,
    /// A logarithmic x axis (values ≤ 0 are not drawn).
    pub x_log: bool,
}

/// Draw a bar chart into `<stem>.png` and `<stem>.svg`.
pub fn bars(stem: &Path, chart: &Bars) -> Result<(), String> {
    super::ensure_font();
    let (png, svg) = (stem.with_extension("png"), stem.with_extension("svg"));
    bars_on(BitMapBackend::new(&png, SIZE).into_drawing_area(), chart)
        .map_err(|e| format!("{}: {e}", png.display()))?;
    bars_on(SVGBackend::new(&svg, SIZE).into_drawing_area(), chart)
        .map_err(|e| format!("{}: {e}", svg.display()))
}

/// Draw a line chart into `<stem>.png` and `<stem>.svg`.
pub fn lines(stem: &Path, chart: &Lines) -> Result<(), String> {
    super::ensure_font();
    let (png, svg) = (stem.with_extension("png"), stem.with_extension("svg"));
    lines_on(BitMapBackend::new(&png, SIZE).into_drawing_area(), chart)
        .map_err(|e| format!("{}: {e}", png.display()))?;
    lines_on(SVGBackend::new(&svg, SIZE).into_drawing_area(), chart)
        .map_err(|e| format!("{}: {e}", svg.display()))
}

fn fit(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::MAX, f64::MIN);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    (lo <= hi).then_some((lo, hi))
}

fn bars_on<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, c: &Bars) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let (ylo, yhi) = c.y_range.unwrap_or_else(|| {
        let hi =
            fit(c.groups.iter().flat_map(|g| g.1.iter().copied())).map_or(1.0, |(_, h)| h.max(0.0));
        (0.0, if hi > 0.0 { hi * 1.15 } else { 1.0 })
    });
    let n = c.categories.len().max(1);
    let mut chart = ChartBuilder::on(&root)
        .caption(&c.title, ("sans-serif", 22))
        .margin(14)
        .x_label_area_size(48)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..n as f64, ylo..yhi)
        .map_err(e)?;
    let cats = c.categories.clone();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_desc(&c.x_desc)
        .y_desc(&c.y_desc)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .light_line_style(WHITE)
        .bold_line_style(RGBColor(225, 225, 225))
        .x_labels(n * 2 + 1)
        .y_label_formatter(&|v| tick(*v, yhi - ylo))
        .x_label_formatter(&move |x: &f64| {
            // Labels only at the cluster centres (k + 0.5).
            let k = (x - 0.5).round();
            if (x - 0.5 - k).abs() < 1e-6 && k >= 0.0 {
                cats.get(k as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .draw()
        .map_err(e)?;
    let g = c.groups.len().max(1) as f64;
    let width = 0.8 / g;
    for (gi, (label, values)) in c.groups.iter().enumerate() {
        let colour = PALETTE[gi % PALETTE.len()];
        let rects = values
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .map(|(k, &v)| {
                let x0 = k as f64 + 0.1 + gi as f64 * width;
                Rectangle::new([(x0, ylo), (x0 + width * 0.92, v)], colour.filled())
            });
        chart
            .draw_series(rects)
            .map_err(e)?
            .label(label.clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], colour.filled()));
        let style = ("sans-serif", 13)
            .into_font()
            .color(&RGBColor(40, 40, 40))
            .pos(Pos::new(HPos::Center, VPos::Bottom));
        let texts = values
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .map(|(k, &v)| {
                let x = k as f64 + 0.1 + (gi as f64 + 0.46) * width;
                Text::new(
                    format!("{v:.*}", c.decimals),
                    (x, v + (yhi - ylo) * 0.005),
                    style.clone(),
                )
            });
        chart.draw_series(texts).map_err(e)?;
    }
    if c.groups.len() > 1 || !c.groups.iter().all(|g| g.0.is_empty()) {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font(("sans-serif", 14))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .draw()
            .map_err(e)?;
    }
    root.present().map_err(e)
}

fn lines_on<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, c: &Lines) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let xs = c
        .lines
        .iter()
        .flat_map(|l| l.points.iter().map(|p| p.0))
        .chain(c.marks.iter().map(|m| m.1.0));
    let ys = c
        .lines
        .iter()
        .flat_map(|l| l.points.iter().map(|p| p.1))
        .chain(c.marks.iter().map(|m| m.1.1))
        .chain(c.h_refs.iter().map(|r| r.0));
    let pad = |(lo, hi): (f64, f64)| {
        let d = if hi > lo { (hi - lo) * 0.05 } else { 1.0 };
        (lo - d, hi + d)
    };
    let (x0, x1) = c.x_range.unwrap_or_else(|| fit(xs).map_or((0.0, 1.0), pad));
    let (y0, y1) = c.y_range.unwrap_or_else(|| fit(ys).map_or((0.0, 1.0), pad));
    let mut builder = ChartBuilder::on(&root);
    builder
        .caption(&c.title, ("sans-serif", 22))
        .margin(14)
        .x_label_area_size(48)
        .y_label_area_size(70);
    if c.x_log {
        let x0 = x0.max(1e-3);
        let x1 = x1.max(x0 * 10.0);
        let chart = builder
            .build_cartesian_2d((x0..x1).log_scale(), y0..y1)
            .map_err(e)?;
        lines_body(chart, c, (x0, x1), (y0, y1))?;
    } else {
        let chart = builder.build_cartesian_2d(x0..x1, y0..y1).map_err(e)?;
        lines_body(chart, c, (x0, x1), (y0, y1))?;
    }
    root.present().map_err(e)
}

/// Tick labels: whole numbers on wide axes, one or two decimals on narrow ones.
fn tick(v: f64, span: f64) -> String {
    if span >= 10.0 {
        format!("{v:.0}")
    } else if span >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// The mesh, lines, marks and legend of a [`Lines`] chart on either kind of x axis.
fn lines_body<'a, DB, X>(
    mut chart: ChartContext<'a, DB, Cartesian2d<X, plotters::coord::types::RangedCoordf64>>,
    c: &Lines,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
) -> Result<(), String>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    let x_fmt = |v: &f64| {
        if c.x_log {
            // Log ticks fall on 1, 2, 5 × 10^k; print them as plain numbers.
            float_tick(*v)
        } else {
            tick(*v, x1 - x0)
        }
    };
    let y_fmt = |v: &f64| tick(*v, y1 - y0);
    chart
        .configure_mesh()
        .x_desc(&c.x_desc)
        .y_desc(&c.y_desc)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .light_line_style(WHITE)
        .bold_line_style(RGBColor(225, 225, 225))
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .draw()
        .map_err(e)?;
    for (y, label) in &c.h_refs {
        chart
            .draw_series(DashedLineSeries::new(
                [(x0, *y), (x1, *y)],
                6,
                4,
                RGBColor(150, 150, 150).stroke_width(1),
            ))
            .map_err(e)?;
        let style = ("sans-serif", 13)
            .into_font()
            .color(&RGBColor(90, 90, 90))
            .pos(Pos::new(HPos::Right, VPos::Bottom));
        chart
            .draw_series(std::iter::once(Text::new(
                format!("{label} "),
                (x1, *y),
                style,
            )))
            .map_err(e)?;
    }
    for (i, l) in c.lines.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let pts = l
            .points
            .iter()
            .copied()
            .filter(|p| p.0.is_finite() && p.1.is_finite());
        let drawn = if l.dashed {
            chart
                .draw_series(DashedLineSeries::new(pts, 8, 5, colour.stroke_width(2)))
                .map_err(e)?
        } else {
            chart
                .draw_series(LineSeries::new(pts, colour.stroke_width(2)))
                .map_err(e)?
        };
        drawn
            .label(l.label.clone())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(3)));
    }
    for (label, (x, y)) in &c.marks {
        chart
            .draw_series(std::iter::once(Circle::new((*x, *y), 5, BLACK.filled())))
            .map_err(e)?;
        let style = ("sans-serif", 14)
            .into_font()
            .color(&BLACK)
            .pos(Pos::new(HPos::Left, VPos::Top));
        chart
            .draw_series(std::iter::once(Text::new(
                format!("  {label}"),
                (*x, *y),
                style,
            )))
            .map_err(e)?;
    }
    if !c.lines.is_empty() {
        chart
            .configure_series_labels()
            .position(c.legend.clone())
            .label_font(("sans-serif", 14))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .draw()
            .map_err(e)?;
    }
    Ok(())
}

/// A log-axis tick as a plain number (1, 20, 500, 0.5).
fn float_tick(v: f64) -> String {
    if v >= 1.0 {
        format!("{v:.0}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bar_and_line_charts_write_png_and_svg_with_their_text() {
        let d = tempfile::tempdir().unwrap();
        let stem = d.path().join("bars");
        bars(
            &stem,
            &Bars {
                title: "Recall by visible fraction".into(),
                x_desc: "visible fraction".into(),
                y_desc: "recall (%)".into(),
                categories: vec!["< 50 %".into(), "≥ 50 %".into()],
                groups: vec![("colour detector".into(), vec![41.0, f64::NAN])],
                y_range: Some((0.0, 100.0)),
                decimals: 1,
            },
        )
        .unwrap();
        let svg = std::fs::read_to_string(stem.with_extension("svg")).unwrap();
        assert!(svg.contains("41.0") && svg.contains("recall (%)") && svg.contains("&lt; 50 %"));
        assert!(std::fs::metadata(stem.with_extension("png")).unwrap().len() > 5_000);
        let stem = d.path().join("lines");
        lines(
            &stem,
            &Lines {
                title: "sweep".into(),
                x_desc: "lost (%)".into(),
                y_desc: "saved (%)".into(),
                lines: vec![Line {
                    label: "filter".into(),
                    points: vec![(0.0, 0.0), (10.0, 30.0), (20.0, 45.0)],
                    dashed: false,
                }],
                marks: vec![("p < 0.5".into(), (10.0, 30.0))],
                h_refs: vec![(38.0, "paper: 38 %".into())],
                x_range: None,
                y_range: None,
                legend: SeriesLabelPosition::LowerRight,
                x_log: false,
            },
        )
        .unwrap();
        let svg = std::fs::read_to_string(stem.with_extension("svg")).unwrap();
        assert!(
            svg.contains("p &lt; 0.5") && svg.contains("paper: 38 %") && svg.contains("filter")
        );
    }
}
