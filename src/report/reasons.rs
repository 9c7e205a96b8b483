//! The labels section: why the IK oracle called candidates reachable or not, as a chart and
//! the table of queries/label_reasons.sql, from a `label` stage's table.

use std::path::Path;

use super::data::RunData;
use super::{Figure, Item, Section};
use crate::plot::charts::{self, Bars};

/// The shipped reasons query; its `FROM labels` is pointed at the stage's table.
const REASONS_SQL: &str = include_str!("../../queries/label_reasons.sql");

/// The section for label table `id`, its figure written into `out`.
pub fn section(data: &RunData<'_>, id: &str, out: &Path) -> Result<Section, String> {
    let table = data.text_table(
        &format!("label reasons of `{id}`"),
        &REASONS_SQL.replace("FROM labels", &format!("FROM \"{id}\"")),
    )?;
    let col = |name: &str| table.header.iter().position(|h| h == name);
    let (Some(oracle), Some(reason), Some(pct)) = (col("oracle"), col("reason"), col("pct")) else {
        return Err(format!(
            "label reasons of `{id}`: the query lost its oracle, reason or pct column"
        ));
    };
    let mut reasons: Vec<String> = Vec::new();
    let mut oracles: Vec<String> = Vec::new();
    for r in &table.rows {
        if !reasons.contains(&r[reason]) {
            reasons.push(r[reason].clone());
        }
        if !oracles.contains(&r[oracle]) {
            oracles.push(r[oracle].clone());
        }
    }
    let groups = oracles
        .iter()
        .map(|o| {
            let values = reasons
                .iter()
                .map(|re| {
                    table
                        .rows
                        .iter()
                        .find(|r| &r[oracle] == o && &r[reason] == re)
                        .and_then(|r| r[pct].parse::<f64>().ok())
                        .unwrap_or(f64::NAN)
                })
                .collect();
            (format!("{o} oracle"), values)
        })
        .collect();
    let stem = out.join(format!("{id}_reasons"));
    charts::bars(
        &stem,
        &Bars {
            title: format!("Why candidates are (not) reachable ({id})"),
            x_desc: "the IK oracle's reason".into(),
            y_desc: "share of labelled candidates (%)".into(),
            categories: reasons,
            groups,
            y_range: None,
            decimals: 1,
        },
    )?;
    Ok(Section {
        title: format!("Reachability labels (`{id}`)"),
        intro: "Every accepted candidate is labelled by the IK check; `reachable` means a joint \
                solution exists within the stage's constraints (the paper's oracle: the joint \
                limits and the collision-avoidance margin; the corridor extension: the joint \
                limits and a free approach corridor), every other reason says what stopped it."
            .into(),
        items: vec![
            Item::Figure(Figure::new(
                &stem,
                out,
                "Reasons of the oracle's verdicts, as a share of the labelled candidates.",
            )),
            Item::Table {
                caption: "The reasons with their counts, the mean number of fruit and depth \
                          points in the approach corridor, and the mean cost of one IK call \
                          (queries/label_reasons.sql)."
                    .into(),
                table,
            },
        ],
    })
}
