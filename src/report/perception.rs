//! The perception section: detection recall by visible fraction (front and next row), the
//! distribution of the 3-D error by depth mapping, and the summary of
//! queries/perception_summary.sql, from a `perception_eval` table.

use std::path::Path;

use datafusion::arrow::array::{Array, Float64Array, Int64Array, StringArray};
use datafusion::arrow::compute::cast;
use datafusion::arrow::datatypes::DataType;
use plotters::prelude::SeriesLabelPosition;

use super::data::RunData;
use super::{Figure, Item, Section};
use crate::plot::charts::{self, Bars, Line, Lines};

/// The shipped summary query; its `FROM perception_eval` is pointed at the stage's table.
const SUMMARY_SQL: &str = include_str!("../../queries/perception_summary.sql");

/// Visible-fraction bins of the recall chart: (label, low, high).
const BINS: [(&str, f64, f64); 4] = [
    ("0–25 %", 0.0, 0.25),
    ("25–50 %", 0.25, 0.5),
    ("50–75 %", 0.5, 0.75),
    ("75–100 %", 0.75, 1.01),
];

fn f64s(b: &datafusion::arrow::array::RecordBatch, name: &str) -> Result<Float64Array, String> {
    let a = b
        .column_by_name(name)
        .ok_or(format!("no column `{name}`"))?;
    let a = cast(a, &DataType::Float64).map_err(|e| e.to_string())?;
    a.as_any()
        .downcast_ref::<Float64Array>()
        .cloned()
        .ok_or(format!("`{name}` is not numeric"))
}

/// The section for perception_eval table `id`, figures written into `out`.
pub fn section(data: &RunData<'_>, id: &str, out: &Path) -> Result<Section, String> {
    let mut items = Vec::new();
    let summary = data.text_table(
        &format!("perception summary of `{id}`"),
        &SUMMARY_SQL.replace("FROM perception_eval", &format!("FROM \"{id}\"")),
    )?;
    items.push(Item::Table {
        caption: format!(
            "Detection against the simulator's ground truth (`{id}`, IoU ≥ 0.5) and the 3-D \
             error of matched candidates, by depth mapping (queries/perception_summary.sql). \
             Errors are for apples at least 50 % visible."
        ),
        table: summary,
    });

    // Recall by visible fraction, front row and next row apart (one mapping: detection does not
    // depend on it).
    let rows = data.query(
        &format!("recall by visible fraction (`{id}`)"),
        &format!(
            "SELECT CASE WHEN next_row THEN 'next row' ELSE 'front row' END AS row_kind, \
                    visible_fraction AS v, \
                    CASE WHEN outcome = 'tp' THEN 1 ELSE 0 END AS found \
             FROM \"{id}\" \
             WHERE mapping = (SELECT min(mapping) FROM \"{id}\") \
               AND outcome IN ('tp', 'fn') AND visible_fraction > 0"
        ),
    )?;
    let mut counts = [[(0u64, 0u64); BINS.len()]; 2];
    for b in &rows {
        let kind = cast(b.column(0), &DataType::Utf8).map_err(|e| e.to_string())?;
        let kind = kind
            .as_any()
            .downcast_ref::<StringArray>()
            .ok_or("row_kind is not text")?;
        let v = f64s(b, "v")?;
        let found = cast(b.column(2), &DataType::Int64).map_err(|e| e.to_string())?;
        let found = found
            .as_any()
            .downcast_ref::<Int64Array>()
            .ok_or("found is not an integer")?;
        for i in 0..b.num_rows() {
            if v.is_null(i) {
                continue;
            }
            let g = usize::from(kind.value(i) == "next row");
            if let Some(k) = BINS
                .iter()
                .position(|(_, lo, hi)| v.value(i) >= *lo && v.value(i) < *hi)
            {
                counts[g][k].0 += found.value(i) as u64;
                counts[g][k].1 += 1;
            }
        }
    }
    let pct = |(tp, n): (u64, u64)| {
        if n == 0 {
            f64::NAN
        } else {
            100.0 * tp as f64 / n as f64
        }
    };
    let stem = out.join(format!("{id}_recall_by_visibility"));
    charts::bars(
        &stem,
        &Bars {
            title: "Detection recall by visible fraction of the apple".into(),
            x_desc: "visible fraction of the ground-truth apple".into(),
            y_desc: "recall (%)".into(),
            categories: BINS.iter().map(|b| b.0.to_string()).collect(),
            groups: vec![
                (
                    format!(
                        "front row (n = {})",
                        counts[0].iter().map(|c| c.1).sum::<u64>()
                    ),
                    counts[0].iter().map(|&c| pct(c)).collect(),
                ),
                (
                    format!(
                        "next row, 4.7–5.2 m (n = {})",
                        counts[1].iter().map(|c| c.1).sum::<u64>()
                    ),
                    counts[1].iter().map(|&c| pct(c)).collect(),
                ),
            ],
            y_range: Some((0.0, 110.0)),
            decimals: 1,
        },
    )?;
    items.push(Item::Figure(Figure::new(
        &stem,
        out,
        "Share of ground-truth apples found (IoU ≥ 0.5) by how much of the apple is visible; \
         the target population is the apples at least 50 % visible.",
    )));

    // The 3-D error's distribution per mapping.
    let rows = data.query(
        &format!("3-D error by mapping (`{id}`)"),
        &format!(
            "SELECT mapping, err_mm FROM \"{id}\" \
             WHERE outcome = 'tp' AND err_mm IS NOT NULL AND visible_fraction >= 0.5 \
             ORDER BY mapping, err_mm"
        ),
    )?;
    let mut by_mapping: std::collections::BTreeMap<String, Vec<f64>> = Default::default();
    for b in &rows {
        let m = cast(b.column(0), &DataType::Utf8).map_err(|e| e.to_string())?;
        let m = m
            .as_any()
            .downcast_ref::<StringArray>()
            .ok_or("mapping is not text")?;
        let e = f64s(b, "err_mm")?;
        for i in 0..b.num_rows() {
            if e.value(i).is_finite() {
                by_mapping
                    .entry(m.value(i).to_string())
                    .or_default()
                    .push(e.value(i));
            }
        }
    }
    if !by_mapping.is_empty() {
        // A log axis: the registered mapping's millimetres and the scale mapping's metres (it
        // takes depth from the background when the box centre misses the apple) both read.
        let mut x_max: f64 = 10.0;
        let mut x_min: f64 = 1.0;
        let lines: Vec<Line> = by_mapping
            .iter()
            .map(|(m, errs)| {
                let q = |p: f64| errs[((errs.len() - 1) as f64 * p).round() as usize];
                x_max = x_max.max(q(1.0) * 1.2);
                x_min = x_min.min(q(0.0).max(0.1));
                let step = (errs.len() / 400).max(1);
                let mut points: Vec<(f64, f64)> = errs
                    .iter()
                    .enumerate()
                    .step_by(step)
                    .map(|(i, e)| (e.max(0.1), 100.0 * (i + 1) as f64 / errs.len() as f64))
                    .collect();
                points.push((errs.last().map_or(0.1, |e| e.max(0.1)), 100.0));
                Line {
                    label: format!(
                        "{m}: median {:.1} mm, 90th pct. {:.1} mm (n = {})",
                        q(0.5),
                        q(0.9),
                        errs.len()
                    ),
                    points,
                    dashed: m == "scale",
                }
            })
            .collect();
        let stem = out.join(format!("{id}_error_by_mapping"));
        charts::lines(
            &stem,
            &Lines {
                title: "3-D error of matched candidates by depth mapping".into(),
                x_desc: "distance from the ground-truth apple centre (mm)".into(),
                y_desc: "matched candidates within (%)".into(),
                lines,
                marks: Vec::new(),
                h_refs: vec![(50.0, "median".into()), (90.0, "90th percentile".into())],
                x_range: Some((x_min, x_max)),
                y_range: Some((0.0, 102.0)),
                legend: SeriesLabelPosition::LowerRight,
                x_log: true,
            },
        )?;
        items.push(Item::Figure(Figure::new(
            &stem,
            out,
            "Cumulative distribution of the 3-D error (apples ≥ 50 % visible), registered \
             mapping (intrinsics and colour–depth extrinsic) against the paper's scale mapping, \
             on a log axis.",
        )));
    }
    Ok(Section {
        title: format!("Perception against ground truth (`{id}`)"),
        intro: "The simulator knows where every apple is, so detection and 3-D position can be \
                measured, which the paper could not."
            .into(),
        items,
    })
}
