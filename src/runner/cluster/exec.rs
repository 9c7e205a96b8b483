//! [`SessionsExec`]: a frame pass as a physical plan, one partition per session.

use std::fmt;
use std::sync::{Arc, LazyLock};

use datafusion::arrow::array::{RecordBatch, StringArray};
use datafusion::arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use datafusion::common::tree_node::TreeNodeRecursion;
use datafusion::error::{DataFusionError, Result};
use datafusion::execution::{SendableRecordBatchStream, TaskContext};
use datafusion::physical_expr::{EquivalenceProperties, PhysicalExpr};
use datafusion::physical_plan::execution_plan::{Boundedness, EmissionType};
use datafusion::physical_plan::stream::RecordBatchStreamAdapter;
use datafusion::physical_plan::{
    DisplayAs, DisplayFormatType, ExecutionPlan, Partitioning, PlanProperties,
};

use crate::runner::frames::{SessionWork, run_session};

/// The one column of the plan's rows: a session's [`crate::runner::frames::SessionDone`] as JSON.
pub const DONE_COLUMN: &str = "session_done";

static SCHEMA: LazyLock<SchemaRef> = LazyLock::new(|| {
    Arc::new(Schema::new(vec![Field::new(
        DONE_COLUMN,
        DataType::Utf8,
        false,
    )]))
});

/// A frame pass over some sessions: partition `i` runs `work[i]` and yields one row.
#[derive(Debug, Clone)]
pub struct SessionsExec {
    work: Arc<Vec<SessionWork>>,
    properties: Arc<PlanProperties>,
}

impl SessionsExec {
    /// The pass over `work`, a session each.
    pub fn new(work: Vec<SessionWork>) -> Self {
        let properties = PlanProperties::new(
            EquivalenceProperties::new(SCHEMA.clone()),
            Partitioning::UnknownPartitioning(work.len().max(1)),
            EmissionType::Final,
            Boundedness::Bounded,
        );
        Self {
            work: Arc::new(work),
            properties: Arc::new(properties),
        }
    }

    /// The sessions' work, in partition order.
    pub fn work(&self) -> &[SessionWork] {
        &self.work
    }
}

impl DisplayAs for SessionsExec {
    fn fmt_as(&self, _t: DisplayFormatType, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "SessionsExec: {} sessions", self.work.len())
    }
}

impl ExecutionPlan for SessionsExec {
    fn name(&self) -> &str {
        "SessionsExec"
    }

    fn properties(&self) -> &Arc<PlanProperties> {
        &self.properties
    }

    fn children(&self) -> Vec<&Arc<dyn ExecutionPlan>> {
        vec![]
    }

    fn apply_expressions(
        &self,
        _f: &mut dyn FnMut(&Arc<dyn PhysicalExpr>) -> Result<TreeNodeRecursion>,
    ) -> Result<TreeNodeRecursion> {
        Ok(TreeNodeRecursion::Continue)
    }

    fn with_new_children(
        self: Arc<Self>,
        _children: Vec<Arc<dyn ExecutionPlan>>,
    ) -> Result<Arc<dyn ExecutionPlan>> {
        Ok(self)
    }

    /// Run partition `partition`'s session on a blocking thread (the stages use rayon) and
    /// yield its one row. A stage's error fails the job (retrying would fail the same way).
    fn execute(
        &self,
        partition: usize,
        _context: Arc<TaskContext>,
    ) -> Result<SendableRecordBatchStream> {
        let work = self.work.get(partition).cloned().ok_or_else(|| {
            DataFusionError::Execution(format!(
                "SessionsExec has {} partitions, not {}",
                self.work.len(),
                partition + 1
            ))
        })?;
        let once = futures::stream::once(async move {
            let done = tokio::task::spawn_blocking(move || run_session(&work))
                .await
                .map_err(|e| {
                    DataFusionError::Execution(format!("the session's task stopped: {e}"))
                })?
                .map_err(|e| DataFusionError::Execution(e.to_string()))?;
            let json = serde_json::to_string(&done)
                .map_err(|e| DataFusionError::Execution(e.to_string()))?;
            RecordBatch::try_new(
                SCHEMA.clone(),
                vec![Arc::new(StringArray::from(vec![json]))],
            )
            .map_err(DataFusionError::from)
        });
        Ok(Box::pin(RecordBatchStreamAdapter::new(
            SCHEMA.clone(),
            once,
        )))
    }
}
