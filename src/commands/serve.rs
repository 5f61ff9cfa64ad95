//! `khfarm serve`: resolve the flags (a token where the address is not loopback, canonical
//! input folders), start the structured log, run the service until a signal.

use anyhow::Context;

use super::{Outcome, UsageError};
use crate::cli::{LogFormat, ServeArgs};
use crate::serve::ServeConfig;

pub fn run(args: &ServeArgs) -> anyhow::Result<Outcome> {
    let config = resolve(args)?;
    let filter = tracing_subscriber::EnvFilter::try_from_env("KHFARM_LOG").unwrap_or_else(|_| "info".into());
    let log = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false);
    // A second subscriber (tests that run the service in-process) keeps the first.
    let _ = match args.log_format {
        LogFormat::Text => log.try_init(),
        LogFormat::Json => log.json().flatten_event(true).try_init(),
    };
    crate::serve::run(config)?;
    Ok(Outcome::Success)
}

fn resolve(args: &ServeArgs) -> anyhow::Result<ServeConfig> {
    let usage = |m: String| anyhow::Error::from(UsageError::new(m));
    if args.workers == 0 {
        return Err(usage("--workers must be at least 1".into()));
    }
    let token = match &args.token_file {
        Some(path) => {
            let text =
                std::fs::read_to_string(path).map_err(|e| usage(format!("--token-file {}: {e}", path.display())))?;
            let token = text.trim().to_string();
            if token.len() < 16 || token.contains(char::is_whitespace) {
                return Err(usage(format!(
                    "--token-file {}: the token must be one word of at least 16 characters",
                    path.display()
                )));
            }
            Some(token)
        }
        None => None,
    };
    if !args.listen.ip().is_loopback() && token.is_none() {
        return Err(usage(format!(
            "--listen {}: a non-loopback address needs --token-file (every request then carries the bearer token)",
            args.listen
        )));
    }
    let allow_input = args
        .allow_input
        .iter()
        .map(|dir| {
            dir.canonicalize()
                .map_err(|e| usage(format!("--allow-input {}: {e}", dir.display())))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    std::fs::create_dir_all(&args.data_dir)
        .with_context(|| format!("cannot create --data-dir {}", args.data_dir.display()))?;
    Ok(ServeConfig {
        data_dir: args.data_dir.clone(),
        listen: args.listen,
        workers: args.workers,
        threads_per_job: args.threads_per_job.unwrap_or((cores / args.workers).max(1)),
        token,
        allow_input,
        max_body_bytes: args.max_body_bytes,
        max_job_samples: args.max_job_samples,
        max_pending_jobs: args.max_pending_jobs.max(1),
    })
}
