//! The HTTP contract of `khfarm serve` (axum): jobs, live manifests, finished files with range
//! requests and ETags (the sha256 the manifest records), metrics. Every request passes `guard`
//! (bearer token, metrics, one log line); every error is `{"error": "..."}` with its 4xx/5xx.

use std::sync::Arc;
use std::time::Instant;

use axum::body::{Body, Bytes};
use axum::extract::{DefaultBodyLimit, Path, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde_json::json;
use sha2::{Digest, Sha256};
use tokio::io::{AsyncReadExt, AsyncSeekExt};

use super::jobs::{confined, valid_id, Job, JobState};
use super::spec::{self, SpecError, SpecLimits};
use super::Service;
use crate::shard::manifest::{FORMAT, FORMAT_VERSION};

type Shared = State<Arc<Service>>;

pub fn router(service: Arc<Service>) -> Router {
    Router::new()
        .route("/jobs", get(list).post(submit))
        .route("/jobs/{id}", get(status).delete(cancel))
        .route("/jobs/{id}/manifest.json", get(manifest))
        .route("/jobs/{id}/files/{*path}", get(file))
        .route("/metrics", get(metrics))
        .route("/healthz", get(|| async { "ok\n" }))
        .fallback(|| async { ApiError::new(StatusCode::NOT_FOUND, "no such endpoint") })
        .layer(DefaultBodyLimit::max(service.config.max_body_bytes))
        .layer(middleware::from_fn_with_state(service.clone(), guard))
        .with_state(service)
}

/// An error response: the status and one line saying what was wrong.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    message: String,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }

    fn internal(what: &str, e: impl std::fmt::Display) -> Self {
        tracing::error!(error = %e, "{what}");
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, format!("{what}: {e}"))
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, Json(json!({ "error": self.message }))).into_response()
    }
}

impl From<SpecError> for ApiError {
    fn from(e: SpecError) -> Self {
        let status = match e {
            SpecError::Invalid(_) => StatusCode::BAD_REQUEST,
            SpecError::Forbidden(_) => StatusCode::FORBIDDEN,
            SpecError::TooLarge(_) => StatusCode::UNPROCESSABLE_ENTITY,
        };
        Self::new(status, e.to_string())
    }
}

/// The bearer token (when the service has one), then the request, then its metrics and log
/// line. The token is compared in constant time; it never appears in a log.
async fn guard(State(service): Shared, request: Request, next: Next) -> Response {
    let started = Instant::now();
    let method = request.method().clone();
    let path = request.uri().path().to_string();
    let allowed = match &service.config.token {
        None => true,
        Some(token) => bearer_matches(request.headers(), token),
    };
    let response = if allowed {
        next.run(request).await
    } else {
        let mut r = ApiError::new(StatusCode::UNAUTHORIZED, "a valid bearer token is required").into_response();
        r.headers_mut()
            .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        r
    };
    let status = response.status().as_u16();
    let latency_s = started.elapsed().as_secs_f64();
    service.metrics.response(status, latency_s);
    tracing::info!(%method, path, status, latency_ms = latency_s * 1e3, "request");
    response
}

fn bearer_matches(headers: &HeaderMap, token: &str) -> bool {
    use subtle::ConstantTimeEq;
    let Some(given) = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.as_bytes().strip_prefix(b"Bearer "))
    else {
        return false;
    };
    given.ct_eq(token.as_bytes()).into()
}

fn job_of(service: &Service, id: &str) -> Result<Arc<Job>, ApiError> {
    valid_id(id)
        .then(|| service.jobs.get(id))
        .flatten()
        .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, format!("no job {id}")))
}

async fn submit(State(service): Shared, headers: HeaderMap, body: Bytes) -> Result<Response, ApiError> {
    let _one_at_a_time = service.submit.lock().await;
    let pending = service.jobs.count(JobState::Queued) + service.jobs.count(JobState::Running);
    if pending >= service.config.max_pending_jobs {
        return Err(ApiError::new(
            StatusCode::TOO_MANY_REQUESTS,
            format!("{pending} jobs are queued or running, this service's --max-pending-jobs; submit again later"),
        ));
    }
    let content_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .map(str::to_string);
    let worker = service.clone();
    let created = tokio::task::spawn_blocking(move || {
        let toml = spec::body_to_toml(&body, content_type.as_deref())?;
        let limits = SpecLimits {
            allow_input: &worker.config.allow_input,
            max_job_samples: worker.config.max_job_samples,
        };
        worker
            .jobs
            .create(|spec_path, out, cache| {
                spec::accept(toml, spec_path, out, cache, &limits).map(|a| (a.name, a.planned_samples))
            })
            .map_err(|e| ApiError::internal("cannot create the job", e))?
            .map_err(ApiError::from)
    })
    .await
    .map_err(|e| ApiError::internal("the submission failed", e))??;
    let record = created.record();
    tracing::info!(job = %record.id, name = %record.name, planned_samples = record.planned_samples, "job submitted");
    service.wake.notify_one();
    let location = format!("/jobs/{}", record.id);
    let mut response = (
        StatusCode::CREATED,
        Json(json!({
            "id": record.id,
            "state": record.state,
            "planned_samples": record.planned_samples,
            "status": location,
            "manifest": format!("{location}/manifest.json"),
        })),
    )
        .into_response();
    if let Ok(v) = HeaderValue::from_str(&location) {
        response.headers_mut().insert(header::LOCATION, v);
    }
    Ok(response)
}

async fn list(State(service): Shared) -> Json<serde_json::Value> {
    let all = service.jobs.all();
    for job in all.iter().filter(|j| j.state() == JobState::Running) {
        job.refreshed().await;
    }
    let jobs: Vec<_> = all.iter().map(|j| j.status()).collect();
    Json(json!({ "jobs": jobs }))
}

async fn status(State(service): Shared, Path(id): Path<String>) -> Result<Json<serde_json::Value>, ApiError> {
    let job = job_of(&service, &id)?;
    if job.state() == JobState::Running {
        job.refreshed().await;
    }
    Ok(Json(serde_json::to_value(job.status()).expect("status serialises")))
}

async fn cancel(State(service): Shared, Path(id): Path<String>) -> Result<Json<serde_json::Value>, ApiError> {
    let job = job_of(&service, &id)?;
    let was = job.state();
    match job.cancel() {
        Ok(true) => {
            tracing::info!(job = %id, was = was.name(), "job cancelled");
            let state = if was == JobState::Running {
                "cancelling"
            } else {
                "cancelled"
            };
            Ok(Json(json!({ "id": id, "state": state })))
        }
        Ok(false) => Err(ApiError::new(
            StatusCode::CONFLICT,
            format!("job {id} is {} already", was.name()),
        )),
        Err(e) => Err(ApiError::internal("cannot record the cancel", e)),
    }
}

/// The live manifest: while the job runs, the shards a reader may take now (each exactly as
/// the final manifest will list it) under a `live` key; once done, manifest.json's own bytes.
async fn manifest(State(service): Shared, Path(id): Path<String>, headers: HeaderMap) -> Result<Response, ApiError> {
    let job = job_of(&service, &id)?;
    let state = job.state();
    let final_path = job.out_dir().join("manifest.json");
    if state == JobState::Done && final_path.exists() {
        return serve_finished(&service, final_path, None, "application/json", &headers).await;
    }
    job.refreshed().await;
    let status = job.status();
    let live = json!({
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "live": {
            "job": id,
            "state": state,
            "units_done": status.units_done,
            "units_total": status.units_total,
            "samples": status.samples,
            "error": status.record.error,
        },
        "shards": job.ready_shards(),
        "skipped_objects": status.skipped_objects,
    });
    let mut response = Json(live).into_response();
    response
        .headers_mut()
        .insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    Ok(response)
}

/// `files/{path}`: a finished file of the job's output folder (a shard of a verified unit,
/// plan.json, and manifest.json once the job is done). Nothing else, and nothing outside it.
async fn file(
    State(service): Shared,
    Path((id, rel)): Path<(String, String)>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let job = job_of(&service, &id)?;
    if !confined(&rel) {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("{rel}: a file path is relative and stays inside the job's folder"),
        ));
    }
    let out = job.out_dir();
    let not_finished = || ApiError::new(StatusCode::NOT_FOUND, format!("{rel}: not a finished file of job {id}"));
    match rel.as_str() {
        "manifest.json" if job.state() == JobState::Done && out.join(&rel).exists() => {
            serve_finished(&service, out.join(&rel), None, "application/json", &headers).await
        }
        "plan.json" if out.join(&rel).exists() => {
            serve_finished(&service, out.join(&rel), None, "application/json", &headers).await
        }
        _ => {
            // A listed shard is verified already; look again only for one not yet seen.
            let shard = match job.finished_shard(&rel) {
                Some(shard) => shard,
                None => {
                    job.refreshed().await;
                    job.finished_shard(&rel).ok_or_else(not_finished)?
                }
            };
            serve_finished(
                &service,
                out.join(&rel),
                Some((shard.bytes, shard.sha256)),
                "application/octet-stream",
                &headers,
            )
            .await
        }
    }
}

async fn metrics(State(service): Shared) -> Response {
    let text = service.metrics.render(&service.jobs);
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")],
        text,
    )
        .into_response()
}

/// A byte range of a file, inclusive.
#[derive(Debug, PartialEq)]
enum Range {
    Whole,
    Part(u64, u64),
    Unsatisfiable,
}

/// One `bytes=` range (RFC 9110 14.1.2); anything else (several ranges, other units, bad
/// syntax) is served whole, as the RFC allows.
fn parse_range(value: &str, len: u64) -> Range {
    let Some(spec) = value.trim().strip_prefix("bytes=") else {
        return Range::Whole;
    };
    if spec.contains(',') {
        return Range::Whole;
    }
    let Some((a, b)) = spec.trim().split_once('-') else {
        return Range::Whole;
    };
    let parse = |s: &str| s.trim().parse::<u64>().ok();
    match (a.trim().is_empty(), b.trim().is_empty()) {
        (true, false) => match parse(b) {
            Some(0) => Range::Unsatisfiable,
            Some(n) if len > 0 => Range::Part(len.saturating_sub(n), len - 1),
            Some(_) => Range::Unsatisfiable,
            None => Range::Whole,
        },
        (false, _) => {
            let Some(start) = parse(a) else { return Range::Whole };
            let end = if b.trim().is_empty() {
                Some(len.saturating_sub(1))
            } else {
                parse(b)
            };
            match end {
                None => Range::Whole,
                Some(_) if start >= len => Range::Unsatisfiable,
                Some(end) if end < start => Range::Whole,
                Some(end) => Range::Part(start, end.min(len - 1)),
            }
        }
        (true, true) => Range::Whole,
    }
}

/// A finished file with its ETag (its sha256: the manifest's for shards, computed for the
/// JSON files), `Accept-Ranges`, one range on request (206), 304 on a matching
/// `If-None-Match`, and `If-Range` honoured. The body streams from disk.
async fn serve_finished(
    service: &Service,
    path: std::path::PathBuf,
    recorded: Option<(u64, String)>,
    content_type: &'static str,
    headers: &HeaderMap,
) -> Result<Response, ApiError> {
    let mut file = tokio::fs::File::open(&path)
        .await
        .map_err(|e| ApiError::internal("cannot open a finished file", e))?;
    let len = file
        .metadata()
        .await
        .map_err(|e| ApiError::internal("cannot read a finished file", e))?
        .len();
    let sha256 = match recorded {
        Some((bytes, sha)) if bytes == len => sha,
        Some(_) => return Err(ApiError::internal("a finished file changed size", path.display())),
        None => {
            let bytes = tokio::fs::read(&path)
                .await
                .map_err(|e| ApiError::internal("cannot read a finished file", e))?;
            format!("{:x}", Sha256::digest(&bytes))
        }
    };
    let etag = format!("\"{sha256}\"");
    let header_str = |name| headers.get(name).and_then(|v: &HeaderValue| v.to_str().ok());
    let mut builder = Response::builder()
        .header(header::ETAG, &etag)
        .header(header::ACCEPT_RANGES, "bytes")
        .header(header::CONTENT_TYPE, content_type);
    if header_str(header::IF_NONE_MATCH).is_some_and(|v| v.split(',').any(|t| t.trim() == etag || t.trim() == "*")) {
        return Ok(builder
            .status(StatusCode::NOT_MODIFIED)
            .body(Body::empty())
            .expect("valid response"));
    }
    let if_range_ok = header_str(header::IF_RANGE).is_none_or(|v| v.trim() == etag);
    let range = match header_str(header::RANGE) {
        Some(v) if if_range_ok => parse_range(v, len),
        _ => Range::Whole,
    };
    let (status, start, count) = match range {
        Range::Whole => (StatusCode::OK, 0, len),
        Range::Part(a, b) => {
            builder = builder.header(header::CONTENT_RANGE, format!("bytes {a}-{b}/{len}"));
            (StatusCode::PARTIAL_CONTENT, a, b - a + 1)
        }
        Range::Unsatisfiable => {
            return Ok(builder
                .status(StatusCode::RANGE_NOT_SATISFIABLE)
                .header(header::CONTENT_RANGE, format!("bytes */{len}"))
                .body(Body::empty())
                .expect("valid response"));
        }
    };
    file.seek(std::io::SeekFrom::Start(start))
        .await
        .map_err(|e| ApiError::internal("cannot seek a finished file", e))?;
    let stream = tokio_util::io::ReaderStream::with_capacity(file.take(count), 256 * 1024);
    service.metrics.served(count);
    Ok(builder
        .status(status)
        .header(header::CONTENT_LENGTH, count)
        .body(Body::from_stream(stream))
        .expect("valid response"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_follow_rfc_9110() {
        assert_eq!(parse_range("bytes=0-9", 100), Range::Part(0, 9));
        assert_eq!(parse_range("bytes=90-", 100), Range::Part(90, 99));
        assert_eq!(parse_range("bytes=90-500", 100), Range::Part(90, 99));
        assert_eq!(parse_range("bytes=-10", 100), Range::Part(90, 99));
        assert_eq!(parse_range("bytes=-500", 100), Range::Part(0, 99));
        assert_eq!(parse_range("bytes=100-", 100), Range::Unsatisfiable);
        assert_eq!(parse_range("bytes=-0", 100), Range::Unsatisfiable);
        assert_eq!(parse_range("bytes=0-1,5-6", 100), Range::Whole);
        assert_eq!(parse_range("items=0-1", 100), Range::Whole);
        assert_eq!(parse_range("bytes=9-3", 100), Range::Whole);
        assert_eq!(parse_range("bytes=x-3", 100), Range::Whole);
    }

    #[test]
    fn only_plain_relative_paths_are_confined() {
        for ok in ["train/shard-00000.mcap", "manifest.json", "a..b/c"] {
            assert!(confined(ok), "{ok}");
        }
        for bad in [
            "../x",
            "train/../../x",
            "/etc/passwd",
            "train//x",
            "./x",
            "a\\..\\b",
            "",
            "x/.",
        ] {
            assert!(!confined(bad), "{bad}");
        }
    }

    #[test]
    fn bearer_tokens_must_match_exactly() {
        let mut h = HeaderMap::new();
        assert!(!bearer_matches(&h, "s3cret"));
        h.insert(header::AUTHORIZATION, HeaderValue::from_static("Bearer s3cret"));
        assert!(bearer_matches(&h, "s3cret"));
        assert!(!bearer_matches(&h, "s3cre"));
        assert!(!bearer_matches(&h, "s3cret2"));
        h.insert(header::AUTHORIZATION, HeaderValue::from_static("Basic s3cret"));
        assert!(!bearer_matches(&h, "s3cret"));
    }
}
