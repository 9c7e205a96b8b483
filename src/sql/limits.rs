//! Bounds on a query: how long it may run and how much memory DataFusion's pool may hold.
//!
//! The memory pool counts what DataFusion's operators reserve (sorts, joins, aggregations, which
//! spill to the system's temp folder before they fail); a query that still needs more fails with
//! [`SqlError::Memory`]. Memory outside the pool (one huge string from a scalar function, say)
//! is not counted. A timed-out query is cancelled: its streams are dropped, and the process
//! that ran it may exit without waiting for an operator still inside one computation.

use std::time::Duration;

use datafusion::arrow::array::RecordBatch;
use datafusion::arrow::datatypes::SchemaRef;
use datafusion::error::DataFusionError;
use datafusion::execution::runtime_env::RuntimeEnvBuilder;
use datafusion::prelude::{SessionConfig, SessionContext};

use super::SqlError;

/// How a query is bounded.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Limits {
    /// The longest it may run (`None`: no limit).
    pub timeout: Option<Duration>,
    /// Bytes DataFusion's memory pool may hold (`None`: no limit).
    pub memory: Option<u64>,
    /// What the error of a query over a limit tells the user to do.
    pub fix: Fix,
}

/// What the error of a query over a limit tells the user to do.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Fix {
    /// `reachflow sql`'s options.
    #[default]
    Options,
    /// The report's queries, which have no options.
    Report,
}

impl Fix {
    fn timeout(self) -> &'static str {
        match self {
            Fix::Options => {
                "raise it with --timeout SECONDS (leave it out for none), or narrow the query (a \
                 WHERE, a LIMIT)"
            }
            Fix::Report => {
                "the report gives each query 60 s; query this run with `reachflow sql` instead, \
                 or turn the report off (report: {enabled: false})"
            }
        }
    }

    fn memory(self) -> &'static str {
        match self {
            Fix::Options => {
                "raise it with --memory-limit BYTES (e.g. 16GiB), or narrow the query (a WHERE, a \
                 LIMIT, fewer columns)"
            }
            Fix::Report => {
                "the report's queries may hold half the machine's memory; query this run with \
                 `reachflow sql` instead, or turn the report off (report: {enabled: false})"
            }
        }
    }
}

impl Limits {
    /// The limits of `reachflow sql` unless told otherwise: no timeout, half the machine's
    /// memory.
    pub fn command_line() -> Self {
        Limits {
            timeout: None,
            memory: default_memory(),
            fix: Fix::Options,
        }
    }

    /// The limits of the report's queries: 60 s each, half the machine's memory.
    pub fn report() -> Self {
        Limits {
            timeout: Some(Duration::from_secs(60)),
            memory: default_memory(),
            fix: Fix::Report,
        }
    }
}

/// Half the machine's memory: Linux's `MemTotal` from `/proc/meminfo`, read by hand (one line;
/// no crate needed). `None` where that file is not there.
pub fn default_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line
        .trim_start_matches("MemTotal:")
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kib * 1024 / 2)
}

/// A local session whose memory pool holds at most `limits.memory` bytes.
pub fn context(limits: &Limits) -> Result<SessionContext, SqlError> {
    let mut rt = RuntimeEnvBuilder::new();
    if let Some(bytes) = limits.memory {
        rt = rt.with_memory_limit(usize::try_from(bytes).unwrap_or(usize::MAX), 1.0);
    }
    let rt = rt.build_arc().map_err(|e| SqlError::Query(e.to_string()))?;
    Ok(SessionContext::new_with_config_rt(SessionConfig::new(), rt))
}

/// Run `sql` as [`super::collect`] does, within `limits`: a query that runs longer than the
/// timeout is cancelled, one that needs more than the memory pool fails, each with
/// an error that says which limit and how to raise it.
pub async fn collect_within(
    ctx: &SessionContext,
    sql: &str,
    limits: &Limits,
) -> Result<(SchemaRef, Vec<RecordBatch>), SqlError> {
    let (ctx2, sql2) = (ctx.clone(), sql.to_string());
    // On a worker thread, so the timeout fires even while an operator computes.
    let task = tokio::spawn(async move { super::collect(&ctx2, &sql2).await });
    let abort = task.abort_handle();
    let joined = match limits.timeout {
        None => task.await,
        Some(t) => match tokio::time::timeout(t, task).await {
            Ok(j) => j,
            Err(_) => {
                abort.abort();
                return Err(SqlError::Timeout {
                    limit: t,
                    fix: limits.fix.timeout(),
                });
            }
        },
    };
    let result = joined.map_err(|e| SqlError::Query(format!("the query stopped: {e}")))?;
    result.map_err(|e| match (e, limits.memory) {
        (SqlError::Exhausted(what), Some(limit)) => SqlError::Memory {
            limit,
            what,
            fix: limits.fix.memory(),
        },
        (SqlError::Exhausted(what), None) => SqlError::Query(what),
        (e, _) => e,
    })
}

/// Whether `e` is DataFusion's "resources exhausted" (its memory pool is full).
pub(super) fn exhausted(e: &DataFusionError) -> bool {
    matches!(e.find_root(), DataFusionError::ResourcesExhausted(_))
}

/// `bytes` for people: "12.0 GiB".
pub fn human_bytes(bytes: u64) -> String {
    let units = ["B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut v = bytes as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < units.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{bytes} B")
    } else {
        format!("{v:.1} {}", units[u])
    }
}
