//! [`PartsExec`]: reachflow's independent work as a physical plan, one partition per part (a
//! frame pass's session, an experiment's loop), each yielding one row.

use std::fmt;
use std::sync::{Arc, LazyLock};

use datafusion::arrow::array::{AsArray, BinaryArray, RecordBatch, UInt64Array};
use datafusion::arrow::datatypes::{DataType, Field, Schema, SchemaRef, UInt64Type};
use datafusion::common::tree_node::TreeNodeRecursion;
use datafusion::error::{DataFusionError, Result};
use datafusion::execution::{SendableRecordBatchStream, TaskContext};
use datafusion::physical_expr::{EquivalenceProperties, PhysicalExpr};
use datafusion::physical_plan::execution_plan::{Boundedness, EmissionType};
use datafusion::physical_plan::stream::RecordBatchStreamAdapter;
use datafusion::physical_plan::{
    DisplayAs, DisplayFormatType, ExecutionPlan, Partitioning, PlanProperties,
};

/// The column naming which part a row answers for ([`Parts::run`]'s key).
const PART_COLUMN: &str = "part";
/// The column holding a part's result, encoded by its [`Parts`].
const RESULT_COLUMN: &str = "result";

static SCHEMA: LazyLock<SchemaRef> = LazyLock::new(|| {
    Arc::new(Schema::new(vec![
        Field::new(PART_COLUMN, DataType::UInt64, false),
        Field::new(RESULT_COLUMN, DataType::Binary, false),
    ]))
});

/// Independent pieces of work that an executor runs one at a time.
pub trait Parts: fmt::Debug + Send + Sync + 'static {
    /// What the plan is called in Ballista's logs.
    const NAME: &'static str;

    /// How many parts there are: the plan's partitions.
    fn count(&self) -> usize;

    /// Run part `i` (blocking: the stages use rayon): its key, stable across resubmissions, and
    /// its encoded result.
    fn run(&self, i: usize) -> std::result::Result<(u64, Vec<u8>), String>;
}

/// `parts` as a plan: partition `i` runs part `i` and yields one row.
#[derive(Debug)]
pub struct PartsExec<P: Parts> {
    parts: Arc<P>,
    properties: Arc<PlanProperties>,
}

impl<P: Parts> PartsExec<P> {
    /// The plan of `parts`.
    pub fn new(parts: P) -> Self {
        let properties = PlanProperties::new(
            EquivalenceProperties::new(SCHEMA.clone()),
            Partitioning::UnknownPartitioning(parts.count().max(1)),
            EmissionType::Final,
            Boundedness::Bounded,
        );
        Self {
            parts: Arc::new(parts),
            properties: Arc::new(properties),
        }
    }

    /// The parts, in partition order.
    pub fn parts(&self) -> &P {
        &self.parts
    }
}

/// A part's work, for the thread that starts it.
type Job = Box<dyn FnOnce() + Send>;

/// The thread that starts parts' threads: made by [`start_part_threads`].
static STARTER: std::sync::OnceLock<std::sync::mpsc::Sender<Job>> = std::sync::OnceLock::new();

/// Start the thread that starts each part's thread, at the caller's priority (an executor calls
/// this before Ballista starts its task runtime). Calling it again does nothing.
pub fn start_part_threads() {
    STARTER.get_or_init(|| {
        let (tx, rx) = std::sync::mpsc::channel::<Job>();
        std::thread::Builder::new()
            .name("reachflow-parts".into())
            .spawn(move || {
                for job in rx {
                    let _ = std::thread::Builder::new()
                        .name("reachflow-part".into())
                        .spawn(job);
                }
            })
            .map(|_| ())
            .unwrap_or(());
        tx
    });
}

/// Run `job` on a thread started by [`start_part_threads`]'s thread, or (when it was never
/// started) on a thread of its own.
fn spawn_part(job: Job) {
    let job = match STARTER.get() {
        Some(tx) => match tx.send(job) {
            Ok(()) => return,
            Err(std::sync::mpsc::SendError(job)) => job,
        },
        None => job,
    };
    std::thread::spawn(job);
}

/// The (key, result) rows of a batch of a [`PartsExec`].
pub fn rows(b: &RecordBatch) -> std::result::Result<Vec<(u64, Vec<u8>)>, String> {
    let not_ours = "the cluster answered with a batch that is not reachflow's";
    let keys = b
        .column_by_name(PART_COLUMN)
        .and_then(|c| c.as_primitive_opt::<UInt64Type>())
        .ok_or(not_ours)?;
    let results = b
        .column_by_name(RESULT_COLUMN)
        .and_then(|c| c.as_binary_opt::<i32>())
        .ok_or(not_ours)?;
    Ok((0..b.num_rows())
        .map(|i| (keys.value(i), results.value(i).to_vec()))
        .collect())
}

impl<P: Parts> DisplayAs for PartsExec<P> {
    fn fmt_as(&self, _t: DisplayFormatType, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "{}: {} parts", P::NAME, self.parts.count())
    }
}

impl<P: Parts> ExecutionPlan for PartsExec<P> {
    fn name(&self) -> &str {
        P::NAME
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

    /// Run part `partition` on a thread of its own and yield its one row. A part's error fails the
    /// job (retrying would fail the same way).
    fn execute(
        &self,
        partition: usize,
        _context: Arc<TaskContext>,
    ) -> Result<SendableRecordBatchStream> {
        if partition >= self.parts.count() {
            return Err(DataFusionError::Execution(format!(
                "{} has {} partitions, not {}",
                P::NAME,
                self.parts.count(),
                partition + 1
            )));
        }
        let parts = self.parts.clone();
        let once = futures::stream::once(async move {
            // On a thread of normal priority, not on one of the executor's task runtime:
            // Ballista runs those at nice 10, threads inherit it, and a session's stages (their
            // rayon pool, the decoding thread) then ran at nice 10, half the machine against
            // any other work. [`spawn_part`] starts each part's thread from one the executor
            // started at its own priority.
            let (tx, rx) = tokio::sync::oneshot::channel();
            spawn_part(Box::new(move || {
                let _ = tx.send(parts.run(partition));
            }));
            let (key, result) = rx
                .await
                .map_err(|e| DataFusionError::Execution(format!("the part's task stopped: {e}")))?
                .map_err(DataFusionError::Execution)?;
            RecordBatch::try_new(
                SCHEMA.clone(),
                vec![
                    Arc::new(UInt64Array::from(vec![key])),
                    Arc::new(BinaryArray::from(vec![result.as_slice()])),
                ],
            )
            .map_err(DataFusionError::from)
        });
        Ok(Box::pin(RecordBatchStreamAdapter::new(
            SCHEMA.clone(),
            once,
        )))
    }
}
