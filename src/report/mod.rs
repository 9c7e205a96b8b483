//! Figures and reports: plotters with a font shipped in the repo, so PNGs render the same on every
//! machine.
//!
//! plotters draws text through ab_glyph, which loads no system fonts; [`ensure_font`] registers
//! DejaVu Sans (src/report/DejaVuSans.ttf, licence beside it) as `sans-serif` once per process.
//!
//! [`write`] is `reachflow report RUN_DIR`: for now the learning curves of every
//! `active_learning` experiment of the run ([`curves`]).

pub mod curves;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Once;

use datafusion::arrow::array::{Array, Float64Array, StringArray, UInt32Array};

static FONT: Once = Once::new();

/// The font's bytes.
const DEJAVU_SANS: &[u8] = include_bytes!("DejaVuSans.ttf");

/// Register the shipped font as `sans-serif` (idempotent; call before drawing any text).
pub fn ensure_font() {
    FONT.call_once(|| {
        // The bytes are a valid TrueType file checked into the repo; a failure would only mean
        // text is not drawn, which the figure tests would catch.
        let _ = plotters::style::register_font(
            "sans-serif",
            plotters::style::FontStyle::Normal,
            DEJAVU_SANS,
        );
    });
}

/// Write the report of the run in `run_dir` (whose manifest is `manifest`) into
/// `run_dir/report/`; returns the files written. Experiments' tables are found by their columns,
/// so any experiment id works.
pub fn write(
    run_dir: &Path,
    manifest: &crate::runner::manifest::Manifest,
) -> Result<Vec<PathBuf>, String> {
    let curves: Vec<String> = manifest
        .tables()
        .iter()
        .filter(|(name, t)| {
            name.ends_with("_curves")
                && ["protocol", "strategy", "init_size", "labelled", "accuracy"]
                    .iter()
                    .all(|c| t.schema.iter().any(|col| col.name == *c))
        })
        .map(|(name, _)| name.to_string())
        .collect();
    if curves.is_empty() {
        return Err(format!(
            "{} has no active-learning curves table (an `active_learning` experiment's \
             <id>_curves); add an experiment to the pipeline and run it",
            run_dir.display()
        ));
    }
    let out = run_dir.join("report");
    std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
    let rt = crate::sql::runtime().map_err(|e| e.to_string())?;
    let mut written = Vec::new();
    for table in curves {
        let rows = rt
            .block_on(async {
                let ctx = crate::sql::open_run(run_dir, manifest).await?;
                crate::sql::collect(
                    &ctx,
                    &format!(
                        "SELECT protocol, strategy, init_size, labelled, accuracy, \
                         heldout_accuracy FROM \"{table}\""
                    ),
                )
                .await
            })
            .map_err(|e| format!("reading `{table}`: {e}"))?
            .1;
        let experiment = table.trim_end_matches("_curves");
        written.extend(learning_curves(&rows, experiment, &out, Metric::Test)?);
        written.extend(learning_curves(&rows, experiment, &out, Metric::Heldout)?);
    }
    Ok(written)
}

/// (protocol, initial size) → strategy → labelled → accuracies over seeds.
type Cells = BTreeMap<(String, u32), curves::Evaluations>;

/// Which accuracy a figure plots.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Metric {
    /// On the protocol's test set (every evaluation; the paper's curves).
    Test,
    /// On the large held-out set: drawn for protocol B, which evaluates it every round (protocol
    /// A only at checkpoints).
    Heldout,
}

fn learning_curves(
    rows: &[datafusion::arrow::array::RecordBatch],
    experiment: &str,
    out: &Path,
    metric: Metric,
) -> Result<Vec<PathBuf>, String> {
    use crate::stages::cols::col;
    let mut cells: Cells = BTreeMap::new();
    for b in rows {
        let text = |name: &str| -> Result<StringArray, String> {
            let a = b
                .column_by_name(name)
                .ok_or_else(|| format!("no column `{name}`"))?;
            let a =
                datafusion::arrow::compute::cast(a, &datafusion::arrow::datatypes::DataType::Utf8)
                    .map_err(|e| e.to_string())?;
            a.as_any()
                .downcast_ref::<StringArray>()
                .cloned()
                .ok_or_else(|| format!("`{name}` is not text"))
        };
        let (protocol, strategy) = (text("protocol")?, text("strategy")?);
        let init = col::<UInt32Array>(b, "init_size")?;
        let labelled = col::<UInt32Array>(b, "labelled")?;
        let acc = col::<Float64Array>(
            b,
            match metric {
                Metric::Test => "accuracy",
                Metric::Heldout => "heldout_accuracy",
            },
        )?;
        for i in 0..b.num_rows() {
            if acc.is_null(i) || (metric == Metric::Heldout && protocol.value(i) != "B") {
                continue;
            }
            cells
                .entry((protocol.value(i).to_string(), init.value(i)))
                .or_default()
                .entry(strategy.value(i).to_string())
                .or_default()
                .entry(labelled.value(i))
                .or_default()
                .push(acc.value(i));
        }
    }
    let mut written = Vec::new();
    for ((protocol, init), evals) in &cells {
        let all = curves::merge_identical(curves::series(evals));
        let (suffix, y_desc, what) = match metric {
            Metric::Test => ("", "test accuracy (%)", ""),
            Metric::Heldout => ("_heldout", "held-out accuracy (%)", ", held-out set"),
        };
        let stem = out.join(format!(
            "{experiment}_{protocol}_init{init}_strategies{suffix}"
        ));
        let max_x = all
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.0))
            .fold(0.0, f64::max);
        let title = format!(
            "Protocol {protocol}, initial {init}: every strategy{what} (mean, 95 % band over seeds)"
        );
        curves::draw(&all, &title, y_desc, &[], &stem)?;
        written.push(stem.with_extension("png"));
        // Active learning (entropy) against random, the budgets marked (paper Fig. 4).
        let pair: Vec<curves::Series> = all
            .iter()
            .filter(|s| s.label == "random" || s.label.split(" = ").any(|l| l == "entropy"))
            .cloned()
            .collect();
        if pair.len() == 2 && protocol == "A" && metric == Metric::Test {
            let marks: Vec<(f64, String)> = [50.0, 100.0]
                .iter()
                .map(|q| (*init as f64 + q, format!("{q} queries")))
                .filter(|(x, _)| *x <= max_x)
                .collect();
            let stem = out.join(format!(
                "{experiment}_{protocol}_init{init}_entropy_vs_random"
            ));
            let title =
                format!("Protocol {protocol}, initial {init}: entropy sampling against random");
            curves::draw(&pair, &title, y_desc, &marks, &stem)?;
            written.push(stem.with_extension("png"));
        }
    }
    Ok(written)
}
