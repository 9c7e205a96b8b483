//! The `report:` section of a pipeline file: whether `reachflow run` writes the run's report
//! (RUN/report/index.html with its figures and tables) when the run has finished.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Config of a pipeline's report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ReportConfig {
    /// Write the report after every `reachflow run` of this pipeline (`reachflow report RUN`
    /// writes it on demand either way).
    pub enabled: bool,
    /// The title of index.html; default `reachflow report: <pipeline name>`.
    pub title: Option<String>,
}

impl Default for ReportConfig {
    fn default() -> Self {
        ReportConfig {
            enabled: true,
            title: None,
        }
    }
}

/// The section's JSON Schema, as the pipeline schema embeds it.
pub fn schema() -> serde_json::Value {
    let schema = schemars::SchemaGenerator::default().into_root_schema_for::<ReportConfig>();
    let mut v = serde_json::to_value(schema).unwrap_or(serde_json::Value::Null);
    if let Some(o) = v.as_object_mut() {
        o.remove("$schema");
        o.insert(
            "description".into(),
            serde_json::json!(
                "Write RUN/report/ (index.html, figures as PNG and SVG, Table 1 as Markdown and \
                 CSV) after the run."
            ),
        );
    }
    v
}
