//! Jobs on a Ballista cluster: a frame pass's sessions and an experiment's loops as plans of
//! [`PartsExec`], submitted to the scheduler, with the parts whose results were lost submitted
//! again.

use std::collections::BTreeMap;
use std::sync::Arc;

use ballista_core::extension::SessionConfigExt;
use datafusion::arrow::array::RecordBatch;
use datafusion::physical_plan::ExecutionPlan;
use datafusion::prelude::SessionConfig;

use super::exec::{self, Parts, PartsExec};
use super::{ReachCodec, scheduler_url};
use crate::runner::frames::{SessionDone, SessionWork, run_session};

/// A DataFusion session whose queries run on the cluster at `address`.
pub async fn remote_context(address: &str) -> Result<datafusion::prelude::SessionContext, String> {
    use ballista::prelude::SessionContextExt;
    let url = scheduler_url(address)?;
    datafusion::prelude::SessionContext::remote(&url)
        .await
        .map_err(|e| format!("cannot reach the cluster at {address}: {e}"))
}

/// How many times the parts still missing a result are submitted.
const ATTEMPTS: usize = 3;

/// Run `work` (one session each) on the cluster at `address` and return what the executors
/// made of each session, in `work`'s order.
pub fn run_sessions(address: &str, work: Vec<SessionWork>) -> Result<Vec<SessionDone>, String> {
    let keys: Vec<u64> = (0..work.len() as u64).collect();
    let results = run_parts(address, "reachflow frame pass", &keys, &|| {}, |keys| {
        SessionParts(
            keys.iter()
                .map(|&k| (k, work[k as usize].clone()))
                .collect(),
        )
    })?;
    results
        .values()
        .map(|bytes| {
            serde_json::from_slice(bytes)
                .map_err(|e| format!("the cluster answered with an unreadable session: {e}"))
        })
        .collect()
}

/// A frame pass's sessions as [`Parts`]: the key is the session's place in the pass.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SessionParts(pub Vec<(u64, SessionWork)>);

impl Parts for SessionParts {
    const NAME: &'static str = "SessionsExec";

    fn count(&self) -> usize {
        self.0.len()
    }

    fn run(&self, i: usize) -> Result<(u64, Vec<u8>), String> {
        let (key, work) = &self.0[i];
        let done = run_session(work).map_err(|e| e.to_string())?;
        let json = serde_json::to_vec(&done).map_err(|e| e.to_string())?;
        Ok((*key, json))
    }
}

/// Run the parts `keys` on the cluster at `address` as the plan `plan(keys)` makes of them, and
/// return each part's result by key. `tick` is called once a result arrives.
///
/// Ballista retries a task whose executor died while running it. A result that was lost after
/// its task finished (its executor died before the result was fetched) fails the job's stream:
/// the parts without a result are then submitted again (a part replaces what an earlier attempt
/// wrote, never adds to it), up to [`ATTEMPTS`] times in all.
pub(super) fn run_parts<P: Parts>(
    address: &str,
    job: &str,
    keys: &[u64],
    tick: &(dyn Fn() + Sync),
    plan: impl Fn(&[u64]) -> P,
) -> Result<BTreeMap<u64, Vec<u8>>, String> {
    let mut done: BTreeMap<u64, Vec<u8>> = BTreeMap::new();
    if keys.is_empty() {
        return Ok(done);
    }
    let url = scheduler_url(address)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))?;
    let mut remaining: Vec<u64> = keys.to_vec();
    for attempt in 1..=ATTEMPTS {
        let exec: Arc<dyn ExecutionPlan> = Arc::new(
            PartsExec::new(plan(&remaining))
                .map_err(|e| format!("cannot build the plan of {job}: {e}"))?,
        );
        let failure = rt.block_on(submit(url.clone(), job, exec, &mut |b| {
            for (key, result) in exec::rows(b)? {
                if done.insert(key, result).is_none() {
                    tick();
                }
            }
            Ok(())
        }));
        remaining.retain(|k| !done.contains_key(k));
        match failure {
            None if remaining.is_empty() => break,
            None => {
                return Err(format!(
                    "the cluster gave no result for {} of {} parts",
                    remaining.len(),
                    keys.len()
                ));
            }
            Some(e) if remaining.is_empty() => {
                eprintln!("warning: the cluster's job ended with an error after every result: {e}");
                break;
            }
            Some(e) if attempt == ATTEMPTS => return Err(e),
            Some(e) => eprintln!(
                "warning: the cluster lost the results of {} parts ({e}); submitting them again",
                remaining.len()
            ),
        }
    }
    Ok(done)
}

/// Submit `plan` and hand its batches to `on_batch` until the stream ends or fails: the failure,
/// if there was one.
async fn submit(
    url: String,
    job: &str,
    plan: Arc<dyn ExecutionPlan>,
    on_batch: &mut dyn FnMut(&RecordBatch) -> Result<(), String>,
) -> Option<String> {
    use futures::StreamExt;
    let codec = Arc::new(ReachCodec::default());
    let config = SessionConfig::new_with_ballista()
        .with_ballista_physical_extension_codec(codec.clone())
        .with_ballista_job_name(job)
        // One part per task: a long part does not hold back the others.
        .set_usize("ballista.scheduler.max_partitions_per_task", 1);
    let stream = ballista_core::execution_plans::execute_physical_plan::<
        datafusion_proto::protobuf::PhysicalPlanNode,
    >(
        url.clone(),
        &config.ballista_config(),
        plan,
        codec.as_ref(),
        uuid_like(),
        config,
    )
    .await;
    let mut stream = match stream {
        Ok(s) => s,
        Err(e) => {
            return Some(format!(
                "{e} (is a scheduler running at {url}, with executors?)"
            ));
        }
    };
    while let Some(b) = stream.next().await {
        let b = match b {
            Ok(b) => b,
            Err(e) => return Some(e.to_string()),
        };
        if let Err(e) = on_batch(&b) {
            return Some(e);
        }
    }
    None
}

/// A session id for the job, unique enough: the process and the time.
fn uuid_like() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    format!("reachflow-{}-{nanos}", std::process::id())
}

#[cfg(test)]
mod cluster_tests {
    //! The frame pass on a cluster started in this process (a scheduler and two executors on
    //! 127.0.0.1, free ports) against the same pipeline run locally.

    use crate::runner::cluster::serve::{ExecutorOptions, SchedulerOptions, start_scheduler};
    use crate::runner::{ProgressMode, RunOptions};
    use crate::sim::{SceneKind, SessionSpec, write_session};

    fn free_port() -> Option<u16> {
        let l = std::net::TcpListener::bind("127.0.0.1:0").ok()?;
        Some(l.local_addr().ok()?.port())
    }

    /// Every table of a run as sorted CSV, by name.
    fn tables(run: &std::path::Path) -> Vec<(String, String)> {
        let m = crate::store::manifest::Manifest::read(run)
            .expect("manifest")
            .expect("a run");
        let rt = crate::sql::runtime().expect("runtime");
        let mut out = Vec::new();
        for (name, t) in m.tables() {
            let order: Vec<String> = (1..=t.schema.len()).map(|i| i.to_string()).collect();
            let q = format!("SELECT * FROM {name} ORDER BY {}", order.join(", "));
            let (schema, batches) = rt
                .block_on(async {
                    let ctx = crate::sql::open_run(run, &m).await?;
                    crate::sql::collect(&ctx, &q).await
                })
                .expect("query");
            let csv = crate::sql::render(&schema, &batches, crate::sql::Format::Csv).expect("csv");
            out.push((name.to_string(), String::from_utf8_lossy(&csv).into_owned()));
        }
        out
    }

    #[test]
    fn a_pass_on_an_in_process_cluster_writes_the_tables_a_local_run_writes() {
        let Some(ports) = (0..2).map(|_| free_port()).collect::<Option<Vec<u16>>>() else {
            eprintln!("skipped: cannot bind a port on 127.0.0.1");
            return;
        };
        let rt = tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()
            .expect("runtime");
        let scheduler = rt.block_on(start_scheduler(&SchedulerOptions {
            bind: "127.0.0.1:0".parse().expect("address"),
            executor_timeout_s: 30,
        }));
        let Ok(scheduler) = scheduler else {
            eprintln!("skipped: cannot start a scheduler on 127.0.0.1: {scheduler:?}");
            return;
        };
        let dir = tempfile::tempdir().expect("temp dir");
        for (i, port) in ports.iter().enumerate() {
            let o = ExecutorOptions {
                scheduler: scheduler.to_string(),
                bind: format!("127.0.0.1:{port}").parse().expect("address"),
                concurrency: 1,
                memory_limit: None,
                work_dir: dir.path().join(format!("executor-{i}")),
                heartbeat_s: 1,
            };
            rt.spawn(async move { crate::runner::cluster::serve::run_executor(&o).await });
        }
        let bags = dir.path().join("bags");
        std::fs::create_dir_all(&bags).expect("bags dir");
        for (s, name) in ["s1", "s2", "s3"].iter().enumerate() {
            let mut spec = SessionSpec::kinect(name, 4 + s as u32, 11);
            spec.rgb_size = (64, 48);
            spec.depth_size = (32, 24);
            spec.scene = SceneKind::Pattern;
            write_session(&bags.join(format!("{name}.mcap")), &spec, &|_| {}).expect("session");
        }
        let pipeline = |run: &str| {
            let file = dir.path().join(format!("{run}.yaml"));
            let text = format!(
                "name: t\nrun_dir: {}\nsources:\n  - {{id: frames, kind: mcap, paths: [\"{}/*.mcap\"]}}\n\
                 stages:\n  - {{id: quality, kind: frame_quality, inputs: [frames]}}\n  \
                 - {{id: numbered, kind: frame_index, inputs: [frames], offset: 7}}\n",
                dir.path().join(run).display(),
                bags.display()
            );
            std::fs::write(&file, text).expect("pipeline file");
            crate::config::load(&file).expect("the pipeline validates")
        };
        let local = crate::runner::run(
            &pipeline("local"),
            RunOptions {
                progress: ProgressMode::Quiet,
                ..Default::default()
            },
        )
        .expect("local run");
        let on_cluster = crate::runner::run(
            &pipeline("cluster"),
            RunOptions {
                progress: ProgressMode::Quiet,
                cluster: Some(format!("df://{scheduler}")),
                ..Default::default()
            },
        )
        .expect("cluster run");
        assert_eq!(local.outcomes.len(), on_cluster.outcomes.len());
        let a = tables(&dir.path().join("local"));
        let b = tables(&dir.path().join("cluster"));
        assert_eq!(a.len(), 5, "{a:?}");
        assert_eq!(a, b);
    }
}
