//! The filter section: what the learned filter saves in front of the IK check, from a
//! `filter_eval` experiment's `<id>` and `<id>_sweep` tables: IK calls saved against reachable
//! fruit lost over the threshold sweep, with both rules marked, and the milliseconds saved per
//! frame for both oracles against the classifier's own cost.

use std::path::Path;

use plotters::prelude::SeriesLabelPosition;

use super::data::RunData;
use super::{Figure, Item, Section};
use crate::plot::charts::{self, Line, Lines};
use crate::stages::filter_eval::Tables;

/// The paper's share of candidates filtered before IK.
const PAPER_REJECTED_PCT: f64 = 38.0;

fn num(s: &str) -> Option<f64> {
    s.parse().ok().filter(|v: &f64| v.is_finite())
}

/// The section for filter_eval experiment `id`, figures written into `out`.
pub fn section(data: &RunData<'_>, id: &str, out: &Path) -> Result<Section, String> {
    let Tables { costs, sweep } = Tables::of(id);
    let summary = data.text_table(
        &format!("filter summary `{id}`"),
        &format!(
            "SELECT oracle, rule, n_seeds, round(threshold_mean, 3) AS threshold, \
                    round(100 * rejected_frac_mean, 1) AS rejected_pct, \
                    round(100 * recall_mean, 1) AS recall_pct, \
                    round(100 * reachable_lost_frac_mean, 1) AS lost_pct, \
                    round(candidates_per_frame, 1) AS candidates_per_frame, \
                    round(ik_calls_saved_per_frame, 2) AS ik_calls_saved_per_frame, \
                    round(oracle_us_reachable, 2) AS oracle_us_reachable, \
                    round(oracle_us_unreachable, 2) AS oracle_us_unreachable, \
                    round(classifier_us_per_candidate, 2) AS classifier_us_per_candidate, \
                    round(ik_ms_saved_per_frame, 4) AS ik_ms_saved_per_frame, \
                    round(net_ms_saved_per_frame, 4) AS net_ms_saved_per_frame, \
                    round(break_even_us_per_candidate, 2) AS break_even_us_per_candidate \
             FROM \"{costs}\" ORDER BY oracle, rule"
        ),
    )?;
    let sweep_table = data.text_table(
        &format!("filter sweep `{sweep}`"),
        &format!(
            "SELECT threshold, rejected_frac, reachable_lost_frac, analytic_ms_saved_per_frame, \
                    numeric_ms_saved_per_frame FROM \"{sweep}\" ORDER BY threshold"
        ),
    )?;
    let col = |t: &super::data::TextTable, name: &str| {
        t.header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| format!("`{id}`: no column `{name}`"))
    };
    let pts = |x: usize, y: usize, xs: f64, ys: f64| -> Vec<(f64, f64)> {
        sweep_table
            .rows
            .iter()
            .filter_map(|r| Some((num(&r[x])? * xs, num(&r[y])? * ys)))
            .collect()
    };
    let (thr, rej, lost) = (
        col(&sweep_table, "threshold")?,
        col(&sweep_table, "rejected_frac")?,
        col(&sweep_table, "reachable_lost_frac")?,
    );
    let (s_oracle, s_rule, s_thr, s_rej, s_rec) = (
        col(&summary, "oracle")?,
        col(&summary, "rule")?,
        col(&summary, "threshold")?,
        col(&summary, "rejected_pct")?,
        col(&summary, "lost_pct")?,
    );
    // The rules' points (the same for both oracles: the oracle changes only the cost).
    let marks: Vec<(String, (f64, f64))> = summary
        .rows
        .iter()
        .filter(|r| r[s_oracle] == "analytic")
        .filter_map(|r| {
            let (t, rj, lost) = (num(&r[s_thr])?, num(&r[s_rej])?, num(&r[s_rec])?);
            Some((
                format!("{} (threshold {t:.2}): {rj:.1} % saved", r[s_rule]),
                (lost, rj),
            ))
        })
        .collect();
    let stem = out.join(&sweep);
    charts::lines(
        &stem,
        &Lines {
            title: "IK calls saved against reachable fruit lost".into(),
            x_desc: "reachable fruit rejected by the filter (% of reachable)".into(),
            y_desc: "IK calls saved (% of candidates)".into(),
            lines: vec![Line {
                label: "threshold 0 → 1 (mean over seeds, held-out set)".into(),
                points: pts(lost, rej, 100.0, 100.0),
                dashed: false,
            }],
            marks,
            h_refs: vec![(PAPER_REJECTED_PCT, "paper: 38 % filtered".into())],
            x_range: Some((0.0, 100.0)),
            y_range: Some((0.0, 100.0)),
            legend: SeriesLabelPosition::LowerRight,
            x_log: false,
        },
    )?;
    let mut items = vec![Item::Figure(Figure::new(
        &stem,
        out,
        "Each point of the line is one threshold on p(reachable): the candidates below it skip \
         the IK check. Black dots: the default rule and the threshold that keeps the target \
         recall, chosen on the test set and measured on the held-out set.",
    ))];
    // Milliseconds per frame: the saving for each oracle against the classifier's cost.
    let classifier_ms = summary.rows.first().and_then(|r| {
        let per = num(&r[col(&summary, "classifier_us_per_candidate").ok()?])?;
        let n = num(&r[col(&summary, "candidates_per_frame").ok()?])?;
        Some(per * n / 1e3)
    });
    let stem = out.join(format!("{id}_ms_saved"));
    let (a, n) = (
        col(&sweep_table, "analytic_ms_saved_per_frame")?,
        col(&sweep_table, "numeric_ms_saved_per_frame")?,
    );
    charts::lines(
        &stem,
        &Lines {
            title: "IK time saved per frame against the classifier's cost".into(),
            x_desc: "threshold on p(reachable)".into(),
            y_desc: "milliseconds per frame".into(),
            lines: vec![
                Line {
                    label: "IK time saved, analytic oracle".into(),
                    points: pts(thr, a, 1.0, 1.0),
                    dashed: false,
                },
                Line {
                    label: "IK time saved, numeric (DLS) oracle".into(),
                    points: pts(thr, n, 1.0, 1.0),
                    dashed: false,
                },
            ],
            marks: Vec::new(),
            h_refs: classifier_ms
                .map(|ms| vec![(ms, format!("classifier: {ms:.3} ms per frame"))])
                .unwrap_or_default(),
            x_range: Some((0.0, 1.0)),
            y_range: None,
            legend: SeriesLabelPosition::UpperLeft,
            x_log: false,
        },
    )?;
    items.push(Item::Figure(Figure::new(
        &stem,
        out,
        "The filter pays off where the IK time it saves is above the classifier's cost \
         (measured on one thread in frame-sized batches).",
    )));
    items.push(Item::Table {
        caption: format!(
            "`{id}`: both rules for both oracles, means over the seeds; net = IK time saved \
             minus the classifier's time."
        ),
        table: summary,
    });
    Ok(Section {
        title: format!("The learned filter before IK (`{id}`)"),
        intro: "The model from entropy sampling (initial 50, 100 queries, as the paper) scores \
                every candidate; those below the threshold are not sent to the IK check."
            .into(),
        items,
    })
}
