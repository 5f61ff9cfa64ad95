//! `khfarm serve`: generation jobs submitted over HTTP, run through the same plan and work
//! units as `generate` (one `generate` process per running job), their finished shards served
//! while the job still runs. The queue and each job's progress live in DATA_DIR, so a killed
//! service resumes every unfinished job on restart with byte-identical results.

pub mod client;
mod http;
pub mod jobs;
mod metrics;
pub mod spec;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;

use jobs::{Job, JobState, JobStore};

/// The resolved `serve` settings.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    pub data_dir: PathBuf,
    pub listen: SocketAddr,
    /// Jobs run at once.
    pub workers: usize,
    /// Threads of each job's generate process (0: all cores).
    pub threads_per_job: usize,
    /// The bearer token every request must carry, if any.
    pub token: Option<String>,
    /// Canonical folders job inputs must lie under.
    pub allow_input: Vec<PathBuf>,
    pub max_body_bytes: usize,
    pub max_job_samples: u64,
    /// Jobs queued or running at once; a submission beyond it gets 429.
    pub max_pending_jobs: usize,
}

/// What the handlers and the runner share.
pub struct Service {
    pub config: ServeConfig,
    pub jobs: JobStore,
    pub metrics: metrics::Metrics,
    /// Wakes the scheduler: a job was submitted or one finished.
    wake: tokio::sync::Notify,
    /// This executable: each job runs `khfarm generate` from it.
    exe: PathBuf,
    /// Serialises submissions (id allocation, spec checks) off the async threads.
    submit: tokio::sync::Mutex<()>,
}

/// Runs the service until SIGINT or SIGTERM. Prints `listening on ADDR` on stdout once bound.
pub fn run(config: ServeConfig) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .thread_name("khfarm-serve")
        .build()
        .context("cannot start the service runtime")?;
    runtime.block_on(serve(config))
}

async fn serve(config: ServeConfig) -> anyhow::Result<()> {
    std::fs::create_dir_all(&config.data_dir)
        .with_context(|| format!("cannot create --data-dir {}", config.data_dir.display()))?;
    let _lock = lock_data_dir(&config.data_dir)?;
    let jobs = JobStore::open(&config.data_dir)
        .with_context(|| format!("cannot read the jobs in {}", config.data_dir.display()))?;
    let listener = tokio::net::TcpListener::bind(config.listen)
        .await
        .with_context(|| format!("cannot listen on {}", config.listen))?;
    let addr = listener.local_addr().context("cannot read the bound address")?;
    let service = Arc::new(Service {
        exe: std::env::current_exe().context("cannot find the khfarm executable")?,
        jobs,
        metrics: metrics::Metrics::default(),
        wake: tokio::sync::Notify::new(),
        submit: tokio::sync::Mutex::new(()),
        config,
    });
    let resumed = service.jobs.count(JobState::Queued);
    tracing::info!(%addr, data_dir = %service.config.data_dir.display(), queued = resumed, "khfarm serve started");
    // The one line a script waits for (the port, when --listen asked for port 0).
    println!("listening on {addr}");
    // Every job's progress (finished jobs' shards verified once), after the port is open.
    for job in service.jobs.all() {
        tokio::spawn(async move { job.refreshed().await });
    }
    tokio::spawn(scheduler(service.clone()));
    let app = http::router(service.clone());
    axum::serve(listener, app)
        .with_graceful_shutdown(shutdown_signal())
        .await
        .context("the HTTP server stopped")?;
    tracing::info!("khfarm serve stopping; running jobs resume on the next start");
    Ok(())
}

/// One service per data folder: a second one would run the same jobs twice.
fn lock_data_dir(dir: &std::path::Path) -> anyhow::Result<std::fs::File> {
    use std::os::fd::AsRawFd;
    let path = dir.join("serve.lock");
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    // SAFETY: flock on a descriptor this function owns; the lock lives as long as the file.
    let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if rc != 0 {
        anyhow::bail!("{}: another khfarm serve holds this --data-dir", path.display());
    }
    Ok(file)
}

async fn shutdown_signal() {
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
    let term = async {
        match term.as_mut() {
            Some(t) => {
                t.recv().await;
            }
            None => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {},
        _ = term => {},
    }
}

/// Starts queued jobs, oldest first, while fewer than `workers` run.
async fn scheduler(service: Arc<Service>) {
    loop {
        while service.jobs.count(JobState::Running) < service.config.workers {
            let Some(job) = service.jobs.next_queued() else { break };
            match job.start_if_queued() {
                Ok(true) => {
                    tokio::spawn(run_job(service.clone(), job));
                }
                // Cancelled between the look and the start.
                Ok(false) => {}
                Err(e) => {
                    tracing::error!(job = %job.record().id, error = %e, "cannot record the job's start");
                    service.metrics.error();
                    break;
                }
            }
        }
        service.wake.notified().await;
    }
}

/// One run of a job's generate process, to its end or a cancel.
async fn run_job(service: Arc<Service>, job: Arc<Job>) {
    let id = job.record().id;
    {
        let job = job.clone();
        let _ = tokio::task::spawn_blocking(move || job.mark_run_start()).await;
    }
    let outcome = run_generate(&service, &job).await;
    let (state, exit_code, error) = match outcome {
        Ok(RunEnd::Exited(code)) if code == 0 || code == 3 => (JobState::Done, Some(code), None),
        Ok(RunEnd::Exited(code)) => (
            JobState::Failed,
            Some(code),
            Some(jobs::last_error(&job.log_path()).unwrap_or_else(|| format!("generate exited with {code}"))),
        ),
        Ok(RunEnd::Killed) => (JobState::Failed, None, Some("generate was killed by a signal".into())),
        Ok(RunEnd::Cancelled) => (JobState::Cancelled, None, None),
        Err(e) => (JobState::Failed, None, Some(format!("{e:#}"))),
    };
    job.refreshed().await;
    if state == JobState::Failed {
        service.metrics.job_failed();
    }
    let samples = job.samples();
    match job.update(|r| {
        r.state = state;
        r.exit_code = exit_code;
        r.error = error.clone();
        r.finished_unix_s = Some(jobs::unix_now());
    }) {
        Ok(()) => {
            tracing::info!(job = %id, state = state.name(), samples, error = error.as_deref().unwrap_or(""), "job ended")
        }
        Err(e) => {
            service.metrics.error();
            tracing::error!(job = %id, error = %e, "cannot record the job's end")
        }
    }
    service.wake.notify_one();
}

enum RunEnd {
    Exited(i32),
    Killed,
    Cancelled,
}

async fn run_generate(service: &Service, job: &Arc<Job>) -> anyhow::Result<RunEnd> {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(job.log_path())
        .with_context(|| format!("cannot open {}", job.log_path().display()))?;
    let std_cmd = jobs::generate_command(&service.exe, job, service.config.threads_per_job);
    tracing::info!(job = %job.record().id, command = ?std_cmd, "job started");
    let mut cmd = tokio::process::Command::from(std_cmd);
    cmd.stdin(std::process::Stdio::null())
        .stdout(log.try_clone().context("cannot share the job log")?)
        .stderr(log)
        .kill_on_drop(true);
    // The job's process dies with the service (even on SIGKILL), so a restarted service never
    // finds a stray writer in a job's folder.
    // SAFETY: prctl is async-signal-safe and touches only the child's own settings.
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = cmd.spawn().context("cannot start generate")?;
    let mut ticker = tokio::time::interval(std::time::Duration::from_millis(250));
    loop {
        tokio::select! {
            status = child.wait() => {
                let status = status.context("cannot wait for generate")?;
                return Ok(match status.code() {
                    Some(code) => RunEnd::Exited(code),
                    None => RunEnd::Killed,
                });
            }
            _ = job.cancel_requested.notified() => {
                let _ = child.start_kill();
                let _ = child.wait().await;
                return Ok(RunEnd::Cancelled);
            }
            _ = ticker.tick() => {
                // Progress is read from the unit records as they appear.
                job.refreshed().await;
            }
        }
    }
}
