//! Reports: `reachflow report RUN_DIR` (and the `report:` section of a pipeline file) writes
//! RUN_DIR/report/ — index.html, which reads offline, with every figure as PNG and SVG and
//! Table 1 as Markdown and CSV.
//!
//! What goes in is found from the manifest by the kind of stage that wrote each table, so any
//! ids work and a run without, say, perception_eval simply has no perception section (the page
//! lists what was missing and how to add it):
//! - `active_learning`: learning curves ([`curves`]) and Table 1 ([`table1`], with polars);
//! - `envelope` and `overlays` with reachability colours: figures the stages drew ([`gallery`]);
//! - `perception_eval`: detection and 3-D error ([`perception`]);
//! - `label`: the oracle's reasons ([`reasons`]);
//! - `filter_eval`: the filter's threshold sweep and savings ([`filter`]).
//!
//! Figures are drawn with [`crate::plot`] (the shipped font, bars and lines).

pub mod curves;
pub mod data;
pub mod dataframe;
pub mod filter;
pub mod gallery;
pub mod html;
pub mod perception;
pub mod reasons;
pub mod table1;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use datafusion::arrow::array::{Array, Float64Array, StringArray, UInt32Array};

pub use crate::config::report::ReportConfig;
use crate::stages::{active_learning, envelope, filter_eval, label, overlays, perception_eval};
use data::{RunData, TextTable};

/// A figure of the report: files relative to the report directory.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// The PNG shown on the page.
    pub png: String,
    /// The SVG the image links to, if there is one.
    pub svg: Option<String>,
    /// What it shows.
    pub caption: String,
}

impl Figure {
    /// The PNG and SVG drawn at `stem` (inside `out`).
    pub fn new(stem: &Path, out: &Path, caption: &str) -> Figure {
        let rel = |p: PathBuf| {
            p.strip_prefix(out)
                .unwrap_or(&p)
                .to_string_lossy()
                .into_owned()
        };
        Figure {
            png: rel(stem.with_extension("png")),
            svg: Some(rel(stem.with_extension("svg"))),
            caption: caption.to_string(),
        }
    }
}

/// One thing in a section.
#[derive(Debug, Clone, PartialEq)]
pub enum Item {
    /// A figure.
    Figure(Figure),
    /// A small table shown on the page.
    Table {
        /// What it is.
        caption: String,
        /// Its cells.
        table: TextTable,
    },
    /// Files to download (relative to the report directory).
    Files {
        /// What they are.
        caption: String,
        /// The files.
        files: Vec<String>,
    },
}

/// A section of the report.
#[derive(Debug, Clone, PartialEq)]
pub struct Section {
    /// Its heading.
    pub title: String,
    /// One or two sentences on what it shows.
    pub intro: String,
    /// Figures and tables.
    pub items: Vec<Item>,
}

/// What [`write`] wrote.
#[derive(Debug, Clone)]
pub struct Written {
    /// RUN/report/index.html.
    pub index: PathBuf,
    /// Every figure (PNG and SVG) and table file.
    pub files: Vec<PathBuf>,
    /// The sections' titles.
    pub sections: Vec<String>,
    /// What the run did not have, with how to add it.
    pub missing: Vec<String>,
}

/// Write `bytes` to `path` atomically (a temporary file beside it, then a rename).
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), String> {
    let tmp = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    std::fs::write(&tmp, bytes).map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// Write the report of the run in `run_dir` into `run_dir/report/`, titled `title` (default
/// `reachflow report: <pipeline>`), from a snapshot of its tables
/// ([`crate::store::snapshot`]), so a run writing meanwhile cannot change them under it.
pub fn write(run_dir: &Path, title: Option<&str>) -> Result<Written, String> {
    let snapshot = crate::store::snapshot::Snapshot::take(run_dir).map_err(|e| e.to_string())?;
    let manifest = snapshot.manifest();
    let out = run_dir.join("report");
    std::fs::create_dir_all(&out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let data = RunData::open(run_dir, snapshot.root(), manifest)?;
    let mut sections = Vec::new();
    let mut missing = Vec::new();

    // A section that cannot be drawn (an empty table, a file deleted since the run) becomes a
    // line under "Not in this run"; the others are still written.
    let mut add = |what: &str, r: Result<Option<Section>, String>| match r {
        Ok(Some(s)) => {
            sections.push(s);
            true
        }
        Ok(None) => false,
        Err(e) => {
            missing.push(format!("{what}: {e}"));
            false
        }
    };
    let experiments = data.stages_of::<active_learning::ActiveLearningConfig>();
    for (id, _) in &experiments {
        let tables = active_learning::Tables::of(id);
        let curves = &tables.curves;
        let what = format!("Learning curves and Table 1 of `{id}`");
        if let Some(c) = CURVE_COLUMNS.iter().find(|c| !data.has_table(curves, &[c])) {
            add(
                &what,
                Err(format!(
                    "`{curves}` has no column `{c}` (written by an older reachflow?); run the \
                     pipeline again with --force"
                )),
            );
        } else if data.rows(curves) == 0 {
            add(&what, Err(format!("`{curves}` has no rows")));
        } else {
            add(&what, learning_curves(&data, id, &out).map(Some));
            add(&what, table_one(&data, id, &out).map(Some));
        }
        let claims = &tables.claims;
        if data.has_table(claims, &["claim", "verdict"]) && data.rows(claims) > 0 {
            add(
                &format!("The paper's claims on `{id}`"),
                claims_section(&data, id).map(Some),
            );
        }
    }
    if !experiments.is_empty() {
        let ids: Vec<&str> = experiments.iter().map(|(id, _)| *id).collect();
        add("Table 1 side by side", side_by_side(&data, &ids));
    }
    let no_experiment = experiments.is_empty();
    for (id, _) in data.stages_of::<envelope::EnvelopeConfig>() {
        add(
            &format!("Workspace envelope `{id}`"),
            gallery::envelope(&data, id, &out),
        );
    }
    let mut framed = false;
    for (id, _) in data.stages_of::<overlays::OverlaysConfig>() {
        if add(
            &format!("Qualitative frame of `{id}`"),
            gallery::qualitative_frame(&data, id, &out),
        ) {
            framed = true;
            break;
        }
    }
    let perception = data.stages_of::<perception_eval::PerceptionEvalConfig>();
    for (id, _) in &perception {
        let r = if data.rows(id) == 0 {
            Err(format!("`{id}` has no rows"))
        } else {
            perception::section(&data, id, &out).map(Some)
        };
        add(&format!("Perception `{id}`"), r);
    }
    for (id, _) in data.stages_of::<label::LabelConfig>() {
        let r = if data.rows(id) == 0 {
            Err(format!(
                "`{id}` has no rows (no candidate had usable depth)"
            ))
        } else {
            reasons::section(&data, id, &out).map(Some)
        };
        add(&format!("Reachability labels `{id}`"), r);
    }
    let filters = data.stages_of::<filter_eval::FilterEvalConfig>();
    for (id, _) in &filters {
        let t = filter_eval::Tables::of(id);
        let sweep = &t.sweep;
        let r = if data.rows(sweep) == 0 || data.rows(&t.costs) == 0 {
            Err(format!("`{id}` or `{sweep}` has no rows"))
        } else {
            filter::section(&data, id, &out).map(Some)
        };
        add(&format!("Filter evaluation `{id}`"), r);
    }
    if no_experiment {
        missing.push(
            "Learning curves and Table 1: the run has no `active_learning` experiment.".into(),
        );
    }
    if !framed {
        missing.push(
            "A qualitative frame: no `overlays` stage has a labels table among its inputs \
             (inputs: [points, labels])."
                .into(),
        );
    }
    if perception.is_empty() {
        missing.push(
            "Perception against ground truth: the run has no `perception_eval` stage \
             (simulated sessions only)."
                .into(),
        );
    }
    if filters.is_empty() {
        missing.push("The filter evaluation: the run has no `filter_eval` experiment.".into());
    }
    if sections.is_empty() {
        return Err(format!(
            "{} has nothing to report: none of its stages is an active_learning, envelope, \
             overlays, perception_eval, label or filter_eval with rows (run a pipeline with \
             them first, e.g. pipelines/quickstart.yaml){}",
            run_dir.display(),
            missing
                .iter()
                .map(|m| format!("\n  {m}"))
                .collect::<String>()
        ));
    }
    let title = title
        .map(str::to_string)
        .unwrap_or_else(|| format!("reachflow report: {}", manifest.pipeline));
    let meta = format!(
        "Run `{}` of pipeline `{}` (reachflow {}). Click a figure for its SVG.",
        run_dir.display(),
        manifest.pipeline_file,
        manifest.reachflow_version
    );
    let index = out.join("index.html");
    write_file(
        &index,
        html::render(&title, &meta, &sections, &missing).as_bytes(),
    )?;
    let mut files = Vec::new();
    for s in &sections {
        for item in &s.items {
            match item {
                Item::Figure(f) => {
                    files.push(out.join(&f.png));
                    files.extend(f.svg.iter().map(|s| out.join(s)));
                }
                Item::Files { files: fs, .. } => files.extend(fs.iter().map(|f| out.join(f))),
                Item::Table { .. } => {}
            }
        }
    }
    Ok(Written {
        index,
        files,
        sections: sections.iter().map(|s| s.title.clone()).collect(),
        missing,
    })
}

/// The columns of an experiment's `<id>_curves` the figures read.
const CURVE_COLUMNS: [&str; 6] = [
    "protocol",
    "strategy",
    "init_size",
    "labelled",
    "accuracy",
    "heldout_accuracy",
];

fn learning_curves(data: &RunData<'_>, id: &str, out: &Path) -> Result<Section, String> {
    let curves = active_learning::Tables::of(id).curves;
    let rows = data.query(
        &format!("learning curves of `{id}`"),
        &format!("SELECT {} FROM \"{curves}\"", CURVE_COLUMNS.join(", ")),
    )?;
    let named = |e: String| format!("`{curves}`: {e}");
    let mut items = curve_figures(&rows, id, out, Metric::Test).map_err(named)?;
    items.extend(curve_figures(&rows, id, out, Metric::Heldout).map_err(named)?);
    let has_c = rows.iter().any(|b| {
        crate::table::cols::text(b, "protocol").is_ok_and(|a| a.iter().any(|v| v == Some("C")))
    });
    if has_c {
        items.extend(adaptation_figures(data, id, out)?);
    }
    Ok(Section {
        title: format!("Learning curves (`{id}`)"),
        intro: "Accuracy against the number of labelled samples, the mean over the paired \
                seeds with its 95 % band (Student t). Protocol A is the paper's Table 1 \
                set-up (a labelled set split 80/20 into train and test, one query a round); \
                protocol B starts from a large initial set and queries batches from the rest of \
                the pool (the paper: 800 and 50). Protocol C adapts to a new orchard \
                configuration: one figure a (source, target) pair, against the labels asked on \
                the target."
            .into(),
        items,
    })
}

fn table_one(data: &RunData<'_>, id: &str, out: &Path) -> Result<Section, String> {
    let summary = active_learning::Tables::of(id).summary;
    let rows = data.query(
        &format!("Table 1 of `{id}`"),
        &format!("SELECT {} FROM \"{summary}\"", table1::SUMMARY_COLUMNS),
    )?;
    let named = |e: String| format!("`{summary}`: {e}");
    let df = dataframe::to_polars(&rows).map_err(named)?;
    let wide = table1::build(&df).map_err(named)?;
    let files = table1::write(&wide, id, out)?;
    let md = table1::to_markdown(&wide, id);
    // The page shows the Markdown table's cells.
    let mut lines = md.lines().filter(|l| l.starts_with('|'));
    let split = |l: &str| -> Vec<String> {
        l.trim_matches('|')
            .split('|')
            .map(|c| c.trim().to_string())
            .collect()
    };
    let header = lines.next().map(split).unwrap_or_default();
    let rows: Vec<Vec<String>> = lines.skip(1).map(split).collect();
    let rel = |p: &PathBuf| {
        p.strip_prefix(out)
            .unwrap_or(p)
            .to_string_lossy()
            .into_owned()
    };
    Ok(Section {
        title: format!("Table 1 (`{id}`)"),
        intro: "Protocol A's test accuracy (%) after 50 and 100 queries, mean ± half-width of \
                the 95 % CI over the paired seeds; `*` marks a difference from random that \
                survives Holm's correction (paired Wilcoxon), `(h*)` the same on the held-out \
                set. The paper's single-run numbers are on the right."
            .into(),
        items: vec![
            Item::Table {
                caption: format!("Built with polars from `{summary}`."),
                table: TextTable { header, rows },
            },
            Item::Files {
                caption: "The table as files".into(),
                files: files.iter().map(rel).collect(),
            },
        ],
    })
}

fn claims_section(data: &RunData<'_>, id: &str) -> Result<Section, String> {
    let claims = active_learning::Tables::of(id).claims;
    let stages = &data.manifest.stages;
    let labels = stages
        .get(id)
        .and_then(|s| {
            s.input_hashes.keys().find(|k| {
                stages
                    .get(*k)
                    .is_some_and(|i| i.kind == <label::LabelConfig as crate::stages::Kind>::NAME)
            })
        })
        .map_or("its label table".to_string(), |l| format!("`{l}`"));
    let table = data.text_table(
        &format!("the claims of `{id}`"),
        &format!(
            "SELECT claim, paper, round(ours_mean, 1) AS ours, round(ours_ci_lo, 1) AS ci_lo, \
             round(ours_ci_hi, 1) AS ci_hi, n_seeds, wilcoxon_p, holm_p, verdict, note \
             FROM \"{claims}\""
        ),
    )?;
    Ok(Section {
        title: format!("Claims of the paper (`{id}`, labels {labels})"),
        intro: "Each claim of the paper tested on protocol A's held-out set (candidates \
                outside every pool), in points of accuracy or in %: our mean with its 95 % t \
                interval over the paired seeds, the paired Wilcoxon signed-rank p and Holm's adjustment \
                over the table's tests, and the verdict."
            .into(),
        items: vec![Item::Table {
            caption: format!("From `{claims}` (queries/claims.sql shows both oracles)."),
            table,
        }],
    })
}

/// Table 1 of every experiment beside the paper's: random, entropy and QBC test accuracy per
/// cell, and the majority-class baseline of each experiment's labels.
fn side_by_side(data: &RunData<'_>, ids: &[&str]) -> Result<Option<Section>, String> {
    use crate::table::cols::col;
    type Cell = BTreeMap<(u32, u32), BTreeMap<String, (f64, f64)>>;
    let mut per: Vec<(String, Cell, Option<f64>)> = Vec::new();
    for id in ids {
        let tables = active_learning::Tables::of(id);
        let (summary, claims) = (&tables.summary, &tables.claims);
        let batches = data.query(
            &format!("Table 1 of `{id}`"),
            &format!(
                "SELECT init_size, budget, strategy, accuracy_mean, accuracy_ci_hi \
                 FROM \"{summary}\" WHERE protocol = 'A'"
            ),
        )?;
        let mut cells: Cell = BTreeMap::new();
        for b in &batches {
            let init = col::<UInt32Array>(b, "init_size")?;
            let budget = col::<UInt32Array>(b, "budget")?;
            let strategy = col::<StringArray>(b, "strategy")?;
            let mean = col::<Float64Array>(b, "accuracy_mean")?;
            let hi = col::<Float64Array>(b, "accuracy_ci_hi")?;
            for i in 0..b.num_rows() {
                if mean.is_null(i) {
                    continue;
                }
                let half = if hi.is_null(i) {
                    f64::NAN
                } else {
                    hi.value(i) - mean.value(i)
                };
                cells
                    .entry((budget.value(i), init.value(i)))
                    .or_default()
                    .insert(strategy.value(i).to_string(), (mean.value(i), half));
            }
        }
        let majority = if data.has_table(claims, &["claim"]) {
            data.query(
                "the majority baseline",
                &format!("SELECT ours_mean FROM \"{claims}\" WHERE claim = 'majority_baseline'"),
            )?
            .iter()
            .find(|b| b.num_rows() > 0)
            .and_then(|b| col::<Float64Array>(b, "ours_mean").ok().map(|c| c.value(0)))
        } else {
            None
        };
        if !cells.is_empty() {
            per.push((id.to_string(), cells, majority));
        }
    }
    if per.is_empty() {
        return Ok(None);
    }
    let shown = ["random", "entropy", "qbc"];
    let mut header = vec![
        "queries".to_string(),
        "initial".to_string(),
        "paper entropy".to_string(),
        "paper QBC".to_string(),
    ];
    for (id, _, _) in &per {
        header.extend(shown.iter().map(|s| format!("{id} {s}")));
    }
    let keys: std::collections::BTreeSet<(u32, u32)> =
        per.iter().flat_map(|(_, c, _)| c.keys().copied()).collect();
    let pct = |v: Option<&(f64, f64)>| match v {
        Some((m, h)) if h.is_finite() => format!("{:.1} ± {:.1}", 100.0 * m, 100.0 * h),
        Some((m, _)) => format!("{:.1}", 100.0 * m),
        None => String::new(),
    };
    let mut rows = Vec::new();
    for (budget, init) in keys {
        let paper = table1::PAPER
            .iter()
            .find(|p| p.0 == u64::from(budget) && p.1 == u64::from(init));
        let mut row = vec![
            budget.to_string(),
            init.to_string(),
            paper.map_or(String::new(), |p| format!("{:.1}", p.2[1])),
            paper.map_or(String::new(), |p| format!("{:.1}", p.2[0])),
        ];
        for (_, cells, _) in &per {
            let c = cells.get(&(budget, init));
            row.extend(shown.iter().map(|s| pct(c.and_then(|c| c.get(*s)))));
        }
        rows.push(row);
    }
    let mut last = vec![
        "majority class".to_string(),
        String::new(),
        String::new(),
        String::new(),
    ];
    for (_, _, m) in &per {
        last.push(m.map_or(String::new(), |m| format!("{m:.1} (held-out)")));
        last.extend([String::new(), String::new()]);
    }
    rows.push(last);
    Ok(Some(Section {
        title: "Table 1 on every oracle, beside the paper".into(),
        intro: "Protocol A's test accuracy (%) after the queries, mean ± half-width of the 95 % \
                CI over the paired seeds, for each experiment (each reads its own label table: \
                the paper's oracle and, where the pipeline has it, the corridor extension), \
                with the paper's single-run entropy and QBC numbers. The last row is the \
                accuracy of always predicting the majority class of each experiment's labels: \
                the floor a classifier must clear."
            .into(),
        items: vec![Item::Table {
            caption: "From every `<id>_summary` and `<id>_claims`.".into(),
            table: TextTable { header, rows },
        }],
    }))
}

/// Protocol C's figures, one per (source, target) pair: held-out accuracy on the target against
/// the target labels, for each strategy and start, with the reference forest's level.
fn adaptation_figures(data: &RunData<'_>, id: &str, out: &Path) -> Result<Vec<Item>, String> {
    use crate::table::cols::col;
    let t = active_learning::Tables::of(id);
    let rows = data.query(
        &format!("adaptation curves of `{id}`"),
        &format!(
            "SELECT strategy, start, source, target, queries, labelled, heldout_accuracy \
             FROM \"{}\" \
             WHERE protocol = 'C' AND heldout_accuracy IS NOT NULL",
            t.curves
        ),
    )?;
    let refs = data.query(
        &format!("adaptation references of `{id}`"),
        &format!(
            "SELECT target, max(reference_heldout_accuracy_mean) AS reference FROM \"{}\" \
             WHERE protocol = 'C' GROUP BY target",
            t.summary
        ),
    )?;
    let named = |e: crate::table::cols::ColumnError| format!("`{}`: {e}", t.curves);
    let mut reference: BTreeMap<String, f64> = BTreeMap::new();
    for b in &refs {
        let target = crate::table::cols::text(b, "target")?;
        let r = col::<Float64Array>(b, "reference").map_err(named)?;
        for i in 0..b.num_rows() {
            if !target.is_null(i) && !r.is_null(i) {
                reference.insert(target.value(i).to_string(), r.value(i));
            }
        }
    }
    let mut pairs: BTreeMap<(String, String), curves::Evaluations> = BTreeMap::new();
    for b in &rows {
        let s = |n| crate::table::cols::text(b, n);
        let (strategy, start, source, target) =
            (s("strategy")?, s("start")?, s("source")?, s("target")?);
        let queries = col::<UInt32Array>(b, "queries").map_err(named)?;
        let labelled = col::<UInt32Array>(b, "labelled").map_err(named)?;
        let acc = col::<Float64Array>(b, "heldout_accuracy").map_err(named)?;
        for i in 0..b.num_rows() {
            let warm = start.value(i) == "warm";
            // Target labels: a warm start's initial set is the source's.
            let x = if warm {
                queries.value(i)
            } else {
                labelled.value(i)
            };
            pairs
                .entry((source.value(i).to_string(), target.value(i).to_string()))
                .or_default()
                .entry(format!("{} ({})", strategy.value(i), start.value(i)))
                .or_default()
                .entry(x)
                .or_default()
                .push(acc.value(i));
        }
    }
    let mut items = Vec::new();
    for ((source, target), evals) in &pairs {
        let mut lines = curves::merge_identical(curves::series(evals));
        let x_max = lines
            .iter()
            .flat_map(|l| l.points.iter().map(|p| p.0))
            .fold(0.0, f64::max);
        if let Some(&r) = reference.get(target) {
            let seeds = lines.iter().map(|l| l.seeds).max().unwrap_or(0);
            lines.push(curves::Series {
                label: format!("reference: all of {target}'s train labels"),
                points: vec![(0.0, r, r, r), (x_max, r, r, r)],
                seeds,
            });
        }
        let stem = out.join(format!("{id}_C_{source}_to_{target}"));
        let title = format!("Adapting {source} → {target} (mean, 95 % band over seeds)");
        curves::draw_with_axis(
            &lines,
            &title,
            "labels on the target orchard",
            "held-out accuracy on the target (%)",
            &[],
            &stem,
        )?;
        items.push(Item::Figure(Figure::new(
            &stem,
            out,
            &format!(
                "Protocol C, {source} → {target}: held-out accuracy on {target} against the \
                 labels asked on it, starting warm (from {source}'s labelled train set) or cold \
                 (a few {target} labels), per strategy; the flat line is a forest fit on all \
                 of {target}'s train labels."
            ),
        )));
    }
    Ok(items)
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

fn curve_figures(
    rows: &[datafusion::arrow::array::RecordBatch],
    experiment: &str,
    out: &Path,
    metric: Metric,
) -> Result<Vec<Item>, String> {
    use crate::table::cols::col;
    let mut cells: Cells = BTreeMap::new();
    for b in rows {
        let text = |name: &str| crate::table::cols::text(b, name);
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
            // Protocol C's loops adapt across pairs: drawn per pair by `adaptation_figures`.
            if acc.is_null(i)
                || protocol.value(i) == "C"
                || (metric == Metric::Heldout && protocol.value(i) != "B")
            {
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
    let mut items = Vec::new();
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
        items.push(Item::Figure(Figure::new(
            &stem,
            out,
            &format!(
                "Protocol {protocol}, {init} initial labels: every query strategy{what} \
                 (paper Fig. 6). Strategies with identical curves share one line."
            ),
        )));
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
            items.push(Item::Figure(Figure::new(
                &stem,
                out,
                &format!(
                    "Protocol {protocol}, {init} initial labels: active learning (entropy) \
                     against random sampling, the 50- and 100-query budgets marked (paper \
                     Fig. 4)."
                ),
            )));
        }
    }
    Ok(items)
}
