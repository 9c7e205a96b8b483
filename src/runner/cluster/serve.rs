//! A Ballista scheduler and executors inside reachflow's binary, with [`ReachCodec`] installed:
//! `reachflow cluster scheduler` and `reachflow cluster executor`.

use std::net::SocketAddr;
use std::sync::Arc;

use ballista_core::config::TaskSchedulingPolicy;
use ballista_executor::executor_process::{ExecutorProcessConfig, start_executor_process};
use ballista_scheduler::cluster::BallistaCluster;
use ballista_scheduler::config::SchedulerConfig;
use ballista_scheduler::scheduler_process::{create_scheduler, start_grpc_service_with_listener};
use datafusion_proto::protobuf::{LogicalPlanNode, PhysicalPlanNode};

use super::ReachCodec;
pub use super::options::{ExecutorOptions, SchedulerOptions};

/// Start a scheduler on the current tokio runtime; returns the address it listens on once it
/// does. It serves until the process ends.
pub async fn start_scheduler(o: &SchedulerOptions) -> Result<SocketAddr, String> {
    let listener = tokio::net::TcpListener::bind(o.bind)
        .await
        .map_err(|e| format!("cannot listen on {}: {e}", o.bind))?;
    let addr = listener.local_addr().map_err(|e| e.to_string())?;
    let config = SchedulerConfig {
        bind_host: addr.ip().to_string(),
        bind_port: addr.port(),
        external_host: addr.ip().to_string(),
        scheduling_policy: TaskSchedulingPolicy::PullStaged,
        executor_timeout_seconds: o.executor_timeout_s.max(1),
        expire_dead_executor_interval_seconds: (o.executor_timeout_s / 3).clamp(1, 15),
        no_executors_grace_period_seconds: o.executor_timeout_s.max(1),
        override_physical_codec: Some(Arc::new(ReachCodec::default())),
        ..SchedulerConfig::default()
    };
    let cluster = BallistaCluster::new_from_config(&config)
        .await
        .map_err(|e| format!("cannot set up the scheduler: {e}"))?;
    let scheduler =
        create_scheduler::<LogicalPlanNode, PhysicalPlanNode>(cluster, Arc::new(config))
            .await
            .map_err(|e| format!("cannot start the scheduler: {e}"))?;
    tokio::spawn(async move {
        if let Err(e) = start_grpc_service_with_listener(listener, scheduler).await {
            eprintln!("error: the scheduler stopped: {e}");
        }
    });
    Ok(addr)
}

/// Run an executor on the current tokio runtime until the process is stopped (Ctrl-C or
/// SIGTERM: it then tells the scheduler it leaves).
pub async fn run_executor(o: &ExecutorOptions) -> Result<(), String> {
    // Started here, at the caller's priority, before Ballista's task runtime (whose threads run
    // at nice 10): each part's thread, and the threads it starts (rayon's pool, the decoding
    // thread), inherit its priority ([`super::exec::PartsExec`]).
    super::exec::start_part_threads();
    let (host, port) = o
        .scheduler
        .rsplit_once(':')
        .and_then(|(h, p)| Some((h.to_string(), p.parse::<u16>().ok()?)))
        .ok_or_else(|| format!("`{}` is not HOST:PORT", o.scheduler))?;
    std::fs::create_dir_all(&o.work_dir)
        .map_err(|e| format!("cannot create {}: {e}", o.work_dir.display()))?;
    let config = ExecutorProcessConfig {
        bind_host: o.bind.ip().to_string(),
        external_host: Some(o.bind.ip().to_string()),
        port: o.bind.port(),
        scheduler_host: host,
        scheduler_port: port,
        scheduler_connect_timeout_seconds: 30,
        vcores: o.concurrency.max(1),
        task_scheduling_policy: TaskSchedulingPolicy::PullStaged,
        work_dir: Some(o.work_dir.display().to_string()),
        executor_heartbeat_interval_seconds: o.heartbeat_s.max(1),
        memory_pool_size: o.memory_limit,
        override_physical_codec: Some(Arc::new(ReachCodec::default())),
        ..ExecutorProcessConfig::default()
    };
    start_executor_process(Arc::new(config))
        .await
        .map_err(|e| format!("the executor stopped: {e}"))
}
