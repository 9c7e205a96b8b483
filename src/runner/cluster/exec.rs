//! [`PartsExec`]: reachflow's independent work as a physical plan, one partition per part (a
//! frame pass's session, an experiment's loop), each yielding one row.
//!
//! Ballista's scheduler hands a task its share of a stage by rewriting the stage's leaves to the
//! task's partitions, and leaves a leaf it does not know whole: a task of a custom leaf would run
//! every partition from its own on. So the parts' indexes travel as data, in an in-memory scan
//! with one row a partition (a leaf the scheduler restricts), and [`PartsExec`] runs the parts
//! its input partition names.

use std::fmt;
use std::sync::{Arc, LazyLock};

use datafusion::arrow::array::{AsArray, BinaryArray, RecordBatch, UInt64Array};
use datafusion::arrow::datatypes::{DataType, Field, Schema, SchemaRef, UInt64Type};
use datafusion::catalog::memory::MemorySourceConfig;
use datafusion::common::tree_node::TreeNodeRecursion;
use datafusion::datasource::source::DataSourceExec;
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
/// The input's column: the index of the part a partition runs.
const INDEX_COLUMN: &str = "index";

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

static INDEX_SCHEMA: LazyLock<SchemaRef> = LazyLock::new(|| {
    Arc::new(Schema::new(vec![Field::new(
        INDEX_COLUMN,
        DataType::UInt64,
        false,
    )]))
});

/// `parts` as a plan: partition `i` of its input names part `i`; it runs that part and yields
/// one row.
#[derive(Debug)]
pub struct PartsExec<P: Parts> {
    parts: Arc<P>,
    /// One partition a part, holding the part's index.
    input: Arc<dyn ExecutionPlan>,
    properties: Arc<PlanProperties>,
}

impl<P: Parts> PartsExec<P> {
    /// The plan of every part of `parts`.
    pub fn new(parts: P) -> Result<Self> {
        let partitions = (0..parts.count() as u64)
            .map(|i| {
                RecordBatch::try_new(
                    INDEX_SCHEMA.clone(),
                    vec![Arc::new(UInt64Array::from(vec![i]))],
                )
                .map(|b| vec![b])
            })
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let scan = MemorySourceConfig::try_new(&partitions, INDEX_SCHEMA.clone(), None)?;
        Self::with_input(Arc::new(parts), DataSourceExec::from_data_source(scan))
    }

    /// The plan of the parts `input`'s rows name (a plan decoded on an executor: its input is
    /// restricted to the task's partitions).
    pub fn with_input(parts: Arc<P>, input: Arc<dyn ExecutionPlan>) -> Result<Self> {
        if input.schema().field_with_name(INDEX_COLUMN).is_err() {
            return Err(no_index::<P>());
        }
        let partitions = input.properties().output_partitioning().partition_count();
        let properties = PlanProperties::new(
            EquivalenceProperties::new(SCHEMA.clone()),
            Partitioning::UnknownPartitioning(partitions),
            EmissionType::Final,
            Boundedness::Bounded,
        );
        Ok(Self {
            parts,
            input,
            properties: Arc::new(properties),
        })
    }

    /// All the parts (the input names which of them this plan runs).
    pub fn parts(&self) -> &Arc<P> {
        &self.parts
    }
}

/// The error of a [`PartsExec`] input without the parts' indexes.
fn no_index<P: Parts>() -> DataFusionError {
    DataFusionError::Internal(format!(
        "{}'s input has no `{INDEX_COLUMN}` column",
        P::NAME
    ))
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

/// Run part `i` of `parts` on a thread of normal priority, not on one of the executor's task
/// runtime: Ballista runs those at nice 10, threads inherit it, and a session's stages (their
/// rayon pool, the decoding thread) then ran at nice 10, half the machine against any other
/// work. [`spawn_part`] starts each part's thread from one the executor started at its own
/// priority.
async fn run_on_part_thread<P: Parts>(parts: Arc<P>, i: usize) -> Result<(u64, Vec<u8>)> {
    let (tx, rx) = tokio::sync::oneshot::channel();
    spawn_part(Box::new(move || {
        let _ = tx.send(parts.run(i));
    }));
    rx.await
        .map_err(|e| DataFusionError::Execution(format!("the part's task stopped: {e}")))?
        .map_err(DataFusionError::Execution)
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
        vec![&self.input]
    }

    fn apply_expressions(
        &self,
        _f: &mut dyn FnMut(&Arc<dyn PhysicalExpr>) -> Result<TreeNodeRecursion>,
    ) -> Result<TreeNodeRecursion> {
        Ok(TreeNodeRecursion::Continue)
    }

    fn with_new_children(
        self: Arc<Self>,
        children: Vec<Arc<dyn ExecutionPlan>>,
    ) -> Result<Arc<dyn ExecutionPlan>> {
        match <[_; 1]>::try_from(children) {
            Ok([input]) => Ok(Arc::new(Self::with_input(self.parts.clone(), input)?)),
            Err(c) => Err(DataFusionError::Internal(format!(
                "{} takes one input, not {}",
                P::NAME,
                c.len()
            ))),
        }
    }

    /// Run the parts input partition `partition` names, each on a thread of its own, and yield a
    /// row for each. A part's error fails the job (retrying would fail the same way).
    fn execute(
        &self,
        partition: usize,
        context: Arc<TaskContext>,
    ) -> Result<SendableRecordBatchStream> {
        use futures::StreamExt;
        let parts = self.parts.clone();
        let indexes = self.input.execute(partition, context)?;
        let rows = indexes.then(move |batch| {
            let parts = parts.clone();
            async move {
                let batch = batch?;
                let column = batch
                    .column_by_name(INDEX_COLUMN)
                    .and_then(|c| c.as_primitive_opt::<UInt64Type>())
                    .ok_or_else(no_index::<P>)?;
                let mut keys = Vec::with_capacity(column.len());
                let mut results = Vec::with_capacity(column.len());
                for i in column.values().iter().map(|&i| i as usize) {
                    if i >= parts.count() {
                        return Err(DataFusionError::Execution(format!(
                            "{} has {} parts, not {}",
                            P::NAME,
                            parts.count(),
                            i + 1
                        )));
                    }
                    let (key, result) = run_on_part_thread(parts.clone(), i).await?;
                    keys.push(key);
                    results.push(result);
                }
                RecordBatch::try_new(
                    SCHEMA.clone(),
                    vec![
                        Arc::new(UInt64Array::from(keys)),
                        Arc::new(BinaryArray::from_iter_values(results)),
                    ],
                )
                .map_err(DataFusionError::from)
            }
        });
        Ok(Box::pin(RecordBatchStreamAdapter::new(
            SCHEMA.clone(),
            rows,
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// Parts that count how often each runs.
    #[derive(Debug, Default)]
    struct Counted(Vec<AtomicUsize>);

    impl Parts for Counted {
        const NAME: &'static str = "CountedExec";
        fn count(&self) -> usize {
            self.0.len()
        }
        fn run(&self, i: usize) -> std::result::Result<(u64, Vec<u8>), String> {
            self.0[i].fetch_add(1, Ordering::SeqCst);
            Ok((100 + i as u64, vec![i as u8]))
        }
    }

    #[test]
    fn a_task_given_one_partition_of_the_plan_runs_that_part_alone() {
        let plan: Arc<dyn ExecutionPlan> = Arc::new(
            PartsExec::new(Counted((0..4).map(|_| AtomicUsize::new(0)).collect())).unwrap(),
        );
        // What Ballista's scheduler sends the task of partition 2.
        let task = ballista_scheduler::state::task_builder::restrict_plan_to_partitions(
            plan.clone(),
            &[2],
        )
        .unwrap();
        assert_eq!(task.properties().output_partitioning().partition_count(), 1);
        let rt = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap();
        let batches = rt
            .block_on(datafusion::physical_plan::collect(
                task,
                Arc::new(TaskContext::default()),
            ))
            .unwrap();
        let got: Vec<(u64, Vec<u8>)> = batches.iter().flat_map(|b| rows(b).unwrap()).collect();
        assert_eq!(got, vec![(102, vec![2])]);
        let parts = plan.downcast_ref::<PartsExec<Counted>>().unwrap().parts();
        let runs: Vec<usize> = parts.0.iter().map(|c| c.load(Ordering::SeqCst)).collect();
        assert_eq!(runs, vec![0, 0, 1, 0]);
    }
}
