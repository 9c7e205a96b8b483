//! Table 1 of the paper from an `active_learning` experiment's summary: protocol A's test
//! accuracy after 50 and 100 queries for each initial size, one column per strategy, with the
//! paper's own numbers beside ours. Shaped with polars (filter, group, join) and written as
//! table1.md (for people) and table1.csv (numbers only, for tools).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use polars::prelude::*;

/// The strategies in the order of the table's columns.
pub const STRATEGIES: [&str; 5] = ["random", "uncertainty", "margin", "entropy", "qbc"];

/// The paper's Table 1 (paper.tex, `tab:qbc_compare`): test accuracy in percent after
/// (queries, initial labels) for QBC, entropy, margin and uncertainty. The paper has no random
/// column and states no spread or repetition count.
pub const PAPER: [(u64, u64, [f64; 4]); 6] = [
    (50, 10, [91.0, 94.0, 92.5, 93.5]),
    (50, 30, [91.5, 94.0, 97.5, 94.0]),
    (50, 50, [96.5, 96.5, 97.0, 96.5]),
    (100, 10, [97.5, 95.0, 95.5, 96.0]),
    (100, 30, [96.5, 99.0, 97.5, 98.0]),
    (100, 50, [96.5, 95.0, 94.5, 96.0]),
];

/// The paper's strategies in [`PAPER`]'s order.
const PAPER_STRATEGIES: [&str; 4] = ["qbc", "entropy", "margin", "uncertainty"];

/// The columns of al_summary that Table 1 reads.
pub const SUMMARY_COLUMNS: &str = "protocol, strategy, init_size, budget, n_seeds, accuracy_mean, \
accuracy_ci_hi, significant, heldout_significant";

fn pe(e: PolarsError) -> String {
    e.to_string()
}

/// The wide Table 1 frame: `queries`, `initial`, `seeds`, then per strategy `<s>_mean_pct`,
/// `<s>_ci95_pct` (half-width of the 95 % CI), `<s>_significant`, `<s>_heldout_significant`,
/// then `paper_<s>` for the paper's four strategies; rows by queries, then initial size. Only
/// protocol A (the paper's table) is used; an empty frame if the summary has none.
pub fn build(summary: &DataFrame) -> Result<DataFrame, String> {
    if summary.height() == 0 {
        return Err("no rows (did the experiment finish?)".into());
    }
    let protocol = summary
        .column("protocol")
        .and_then(|c| c.str())
        .map_err(pe)?;
    let a = summary.filter(&protocol.equal("A")).map_err(pe)?;
    // One row per (queries, initial size), with the most seeds any strategy has there.
    let mut wide = a
        .select(["budget", "init_size", "n_seeds"])
        .map_err(pe)?
        .sort(
            ["budget", "init_size", "n_seeds"],
            SortMultipleOptions::default().with_order_descending_multi([false, false, true]),
        )
        .map_err(pe)?
        .unique_stable(
            Some(&["budget".to_string(), "init_size".to_string()]),
            UniqueKeepStrategy::First,
            None,
        )
        .map_err(pe)?;
    let strategy = a.column("strategy").and_then(|c| c.str()).map_err(pe)?;
    for s in STRATEGIES {
        let sub = a.filter(&strategy.equal(s)).map_err(pe)?;
        let mean = sub
            .column("accuracy_mean")
            .and_then(|c| c.f64())
            .map_err(pe)?;
        let hi = sub
            .column("accuracy_ci_hi")
            .and_then(|c| c.f64())
            .map_err(pe)?;
        let pct: Vec<Option<f64>> = mean.iter().map(|m| m.map(|m| 100.0 * m)).collect();
        let ci: Vec<Option<f64>> = mean
            .iter()
            .zip(hi.iter())
            .map(|(m, h)| Some(100.0 * (h? - m?)).filter(|v| v.is_finite()))
            .collect();
        let mut cols = sub
            .select(["budget", "init_size", "significant", "heldout_significant"])
            .map_err(pe)?;
        cols.rename("significant", format!("{s}_significant").into())
            .map_err(pe)?;
        cols.rename(
            "heldout_significant",
            format!("{s}_heldout_significant").into(),
        )
        .map_err(pe)?;
        cols.with_column(Column::new(format!("{s}_mean_pct").into(), pct))
            .map_err(pe)?;
        cols.with_column(Column::new(format!("{s}_ci95_pct").into(), ci))
            .map_err(pe)?;
        let cols = cols
            .select([
                "budget".to_string(),
                "init_size".to_string(),
                format!("{s}_mean_pct"),
                format!("{s}_ci95_pct"),
                format!("{s}_significant"),
                format!("{s}_heldout_significant"),
            ])
            .map_err(pe)?;
        wide = wide
            .left_join(&cols, ["budget", "init_size"], ["budget", "init_size"])
            .map_err(pe)?;
    }
    let mut paper = DataFrame::new_infer_height(vec![
        Column::new("budget".into(), PAPER.map(|p| p.0).to_vec()),
        Column::new("init_size".into(), PAPER.map(|p| p.1).to_vec()),
    ])
    .map_err(pe)?;
    for (k, s) in PAPER_STRATEGIES.iter().enumerate() {
        paper
            .with_column(Column::new(
                format!("paper_{s}").into(),
                PAPER.map(|p| p.2[k]).to_vec(),
            ))
            .map_err(pe)?;
    }
    // Joins do not promise an order: sort once at the end.
    let mut wide = wide
        .left_join(&paper, ["budget", "init_size"], ["budget", "init_size"])
        .map_err(pe)?
        .sort(["budget", "init_size"], SortMultipleOptions::default())
        .map_err(pe)?;
    wide.rename("budget", "queries".into()).map_err(pe)?;
    wide.rename("init_size", "initial".into()).map_err(pe)?;
    wide.rename("n_seeds", "seeds".into()).map_err(pe)?;
    Ok(wide)
}

/// One cell of the wide frame as text ("" for null).
fn cell(df: &DataFrame, name: &str, row: usize) -> String {
    match df.column(name).and_then(|c| c.get(row)) {
        Ok(AnyValue::Null) | Err(_) => String::new(),
        Ok(AnyValue::Float64(v)) => format!("{v:.2}"),
        Ok(AnyValue::Boolean(b)) => b.to_string(),
        Ok(v) => v.to_string(),
    }
}

/// The frame as CSV (header, one line per row; the values are numbers and booleans, so nothing
/// needs quoting).
pub fn to_csv(df: &DataFrame) -> String {
    let names: Vec<String> = df
        .get_column_names()
        .iter()
        .map(|n| n.to_string())
        .collect();
    let mut out = names.join(",");
    out.push('\n');
    for row in 0..df.height() {
        let line: Vec<String> = names.iter().map(|n| cell(df, n, row)).collect();
        out.push_str(&line.join(","));
        out.push('\n');
    }
    out
}

fn f64_at(df: &DataFrame, name: &str, row: usize) -> Option<f64> {
    df.column(name).ok()?.f64().ok()?.get(row)
}

fn bool_at(df: &DataFrame, name: &str, row: usize) -> bool {
    df.column(name)
        .ok()
        .and_then(|c| c.bool().ok().and_then(|b| b.get(row)))
        .unwrap_or(false)
}

/// The frame as a Markdown table in the paper's layout: our cells as `mean ± CI` with the
/// significance marks, then the paper's; a legend under it. `experiment` names the source.
pub fn to_markdown(df: &DataFrame, experiment: &str) -> String {
    let mut md = format!(
        "# Table 1: accuracy (%) by query strategy, protocol A\n\n\
         From `{experiment}_summary`: test accuracy after the queries, mean ± half-width of the \
         95 % CI over the paired seeds. `*`: different from random after Holm's correction \
         (paired Wilcoxon, p < 0.05) on the test set; `(h*)`: the same on the held-out set. \
         The paper's single-run numbers (its Table 1) are on the right.\n\n"
    );
    let ours: Vec<&str> = STRATEGIES.to_vec();
    md.push_str("| Queries | Initial | Seeds |");
    for s in &ours {
        let _ = write!(md, " {s} |");
    }
    for s in PAPER_STRATEGIES {
        let _ = write!(md, " paper: {s} |");
    }
    md.push('\n');
    md.push_str(&"|---".repeat(3 + ours.len() + PAPER_STRATEGIES.len()));
    md.push_str("|\n");
    for row in 0..df.height() {
        let _ = write!(
            md,
            "| {} | {} | {} |",
            cell(df, "queries", row),
            cell(df, "initial", row),
            cell(df, "seeds", row)
        );
        for s in &ours {
            let text = match (
                f64_at(df, &format!("{s}_mean_pct"), row),
                f64_at(df, &format!("{s}_ci95_pct"), row),
            ) {
                (Some(m), Some(c)) => format!("{m:.1} ± {c:.1}"),
                (Some(m), None) => format!("{m:.1}"),
                _ => "–".to_string(),
            };
            let sig = if bool_at(df, &format!("{s}_significant"), row) {
                " *"
            } else {
                ""
            };
            let hsig = if bool_at(df, &format!("{s}_heldout_significant"), row) {
                " (h*)"
            } else {
                ""
            };
            let _ = write!(md, " {text}{sig}{hsig} |");
        }
        for s in PAPER_STRATEGIES {
            match f64_at(df, &format!("paper_{s}"), row) {
                Some(v) => {
                    let _ = write!(md, " {v:.1} |");
                }
                None => md.push_str(" – |"),
            }
        }
        md.push('\n');
    }
    md.push_str(
        "\nFor a binary label, uncertainty, margin and entropy sampling rank the pool \
         identically, so their columns agree. Rows the paper has no number for show –.\n",
    );
    md
}

/// Write the wide frame ([`build`]) as `<experiment>_table1.md` and `.csv` into `out`; returns
/// both paths.
pub fn write(wide: &DataFrame, experiment: &str, out: &Path) -> Result<Vec<PathBuf>, String> {
    let md = out.join(format!("{experiment}_table1.md"));
    let csv = out.join(format!("{experiment}_table1.csv"));
    super::write_file(&md, to_markdown(wide, experiment).as_bytes())?;
    super::write_file(&csv, to_csv(wide).as_bytes())?;
    Ok(vec![md, csv])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A protocol A summary with two cells and a protocol B row that must be ignored.
    fn summary() -> DataFrame {
        df!(
            "protocol" => ["A", "A", "A", "A", "B"],
            "strategy" => ["random", "entropy", "random", "entropy", "entropy"],
            "init_size" => [10u64, 10, 50, 50, 800],
            "budget" => [50u64, 50, 100, 100, 250],
            "n_seeds" => [30u64, 30, 30, 30, 30],
            "accuracy_mean" => [0.70, 0.725, 0.71, 0.72, 0.9],
            "accuracy_ci_hi" => [0.71, 0.735, 0.72, 0.73, 0.91],
            "significant" => [None, Some(true), None, Some(false), Some(true)],
            "heldout_significant" => [None, Some(true), None, Some(true), Some(true)],
        )
        .unwrap()
    }

    #[test]
    fn cells_land_in_the_paper_layout_with_the_paper_beside() {
        let wide = build(&summary()).unwrap();
        assert_eq!(wide.height(), 2, "protocol B is not part of Table 1");
        assert_eq!(cell(&wide, "queries", 0), "50");
        assert_eq!(cell(&wide, "initial", 1), "50");
        assert_eq!(f64_at(&wide, "entropy_mean_pct", 0), Some(72.5));
        assert!((f64_at(&wide, "entropy_ci95_pct", 0).unwrap() - 1.0).abs() < 1e-9);
        assert_eq!(f64_at(&wide, "paper_entropy", 0), Some(94.0));
        assert_eq!(f64_at(&wide, "paper_qbc", 1), Some(96.5));
        assert_eq!(
            f64_at(&wide, "qbc_mean_pct", 0),
            None,
            "no qbc rows: empty cells"
        );
        let md = to_markdown(&wide, "al");
        assert!(md.contains("| 50 | 10 | 30 | 70.0 ± 1.0 | – | – | 72.5 ± 1.0 * (h*) | – |"));
        assert!(md.contains("| 100 | 50 | 30 | 71.0 ± 1.0 | – | – | 72.0 ± 1.0 (h*) |"));
        let csv = to_csv(&wide);
        let header = csv.lines().next().unwrap();
        assert!(header.starts_with("queries,initial,seeds,random_mean_pct,"));
        assert!(header.ends_with("paper_qbc,paper_entropy,paper_margin,paper_uncertainty"));
        assert_eq!(csv.lines().count(), 3);
    }
}
