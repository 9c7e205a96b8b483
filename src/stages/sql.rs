//! `kind: sql` — a table stage defined by one SQL query over its inputs (DataFusion).
//!
//! Each input is registered under its table name. The output schema is found by planning the
//! query against empty tables of the inputs' declared schemas, so `reachflow validate` reports a
//! misspelt column with DataFusion's list of valid fields before any data is read. An output with
//! a `session` text column is Hive-partitioned by it like the frame tables.

use super::{Kind, Operator, Role, TableInput, TableOutput, TableStage};
use std::sync::Arc;

use datafusion::arrow::datatypes::{DataType, Schema};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{InputTable, SchemaProblem, TableDecl};

/// One line for `reachflow stages`.
pub const SUMMARY: &str = "A table defined by a SQL query (DataFusion dialect) over the stage's \
inputs, each registered by its table name. Output columns come from the query; a `session` text \
column makes the table session-partitioned.";

/// Config of a `sql` stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SqlConfig {
    /// The query. Only the stage's `inputs` are visible to it, by table name.
    pub query: String,
}

impl Kind for SqlConfig {
    const NAME: &'static str = "sql";
    const ROLE: Role = Role::Table;
    const SUMMARY: &'static str = SUMMARY;

    /// Plan the query over the input schemas to declare the output table.
    fn outputs(
        &self,
        id: &str,
        inputs: &[InputTable],
    ) -> Result<Vec<TableDecl>, SchemaProblem> {
        let tables: Vec<_> = inputs
            .iter()
            .map(|t| (t.name.clone(), t.schema.clone()))
            .collect();
        let schema = crate::sql::plan_schema(&tables, &self.query).map_err(|e| SchemaProblem {
            field: Some("query"),
            message: format!("the query does not plan: {e}"),
        })?;
        let mut names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
        names.sort_unstable();
        if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
            return Err(SchemaProblem {
                field: Some("query"),
                message: format!(
                    "the query returns column `{}` twice; alias one of them",
                    w[0]
                ),
            });
        }
        let by_session = schema
            .field_with_name("session")
            .is_ok_and(|f| f.data_type() == &DataType::Utf8);
        // Plain field names and no metadata, so files written from query results always match.
        let mut fields: Vec<_> = schema
            .fields()
            .iter()
            .map(|f| {
                let mut f = f
                    .as_ref()
                    .clone()
                    .with_metadata(std::collections::HashMap::new());
                if by_session && f.name() == "session" {
                    f = f.with_nullable(false);
                }
                f
            })
            .collect();
        if by_session {
            // Written partitioned, read back with `session` last (see TableDecl::by_session).
            fields.sort_by_key(|f| f.name() == "session");
        }
        Ok(vec![TableDecl {
            name: id.to_string(),
            schema: Arc::new(Schema::new(fields)),
            by_session,
        }])
    }

    fn operator(&self) -> Result<Operator, String> {
        Ok(Operator::Table(Box::new(self.clone())))
    }
}

impl TableStage for SqlConfig {
    fn run(&self, input: &TableInput<'_>) -> Result<TableOutput, String> {
        let rows = (input.query)(&self.query).map_err(|e| format!("query failed: {e}"))?;
        Ok(TableOutput {
            tables: vec![rows],
            done: String::new(),
        })
    }
}

