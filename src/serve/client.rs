//! Reading a job of `khfarm serve` (`--data http://HOST:PORT/jobs/ID`): follow its live
//! manifest, fetch each shard as soon as it is listed (resuming a cut transfer with a range
//! request, checked against the manifest's sha256), and write manifest.json last, once the job
//! is done, so the local folder is a finished dataset like any other.

use std::collections::BTreeSet;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::shard::manifest::ShardEntry;
use crate::store::StoreError;

/// Attempts of one shard fetch before the follower gives up (each resumes where the last
/// stopped).
const ATTEMPTS: u32 = 5;
const POLL: Duration = Duration::from_millis(500);

/// `http(s)://HOST[:PORT]/jobs/ID`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JobUrl {
    /// `http://HOST:PORT`, no trailing slash.
    pub base: String,
    pub job: String,
}

impl std::fmt::Display for JobUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/jobs/{}", self.base, self.job)
    }
}

pub fn is_service_url(text: &str) -> bool {
    text.starts_with("http://") || text.starts_with("https://")
}

pub fn parse_job_url(flag: &str, text: &str) -> Result<JobUrl, StoreError> {
    let usage = |m: &str| StoreError::Usage(format!("{flag} {text}: {m}"));
    let (scheme, rest) = text.split_once("://").ok_or_else(|| usage("not a URL"))?;
    let rest = rest.trim_end_matches('/');
    let (host, path) = rest
        .split_once('/')
        .ok_or_else(|| usage("a service URL names a job: http://HOST:PORT/jobs/ID"))?;
    let job = path
        .strip_prefix("jobs/")
        .filter(|j| super::jobs::valid_id(j))
        .ok_or_else(|| usage("a service URL names a job: http://HOST:PORT/jobs/ID (ID as POST /jobs answered)"))?;
    if host.is_empty() {
        return Err(usage("the URL names no host"));
    }
    Ok(JobUrl {
        base: format!("{scheme}://{host}"),
        job: job.to_string(),
    })
}

/// The bearer token for the service: `KHFARM_TOKEN`, else the file `KHFARM_TOKEN_FILE` names.
fn token() -> Option<String> {
    if let Ok(t) = std::env::var("KHFARM_TOKEN") {
        return Some(t);
    }
    let path = std::env::var_os("KHFARM_TOKEN_FILE")?;
    std::fs::read_to_string(path).ok().map(|t| t.trim().to_string())
}

/// The folder a job's dataset is fetched into, under khfarm's cache.
pub fn mirror_folder(url: &JobUrl) -> PathBuf {
    let host = url.base.split_once("://").map_or(url.base.as_str(), |(_, h)| h);
    let host: String = host
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '.' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    crate::store::cache_root().join("service").join(host).join(&url.job)
}

/// Follows the job until it is done; returns how many shards were fetched.
pub fn follow(url: &JobUrl, dir: &Path) -> Result<usize, StoreError> {
    follow_with(url, dir, &mut |_| {})
}

/// One shard in place in the follower's folder, checked against its manifest entry.
#[derive(Debug, Clone)]
pub struct ArrivedShard {
    pub entry: ShardEntry,
    pub path: PathBuf,
    /// `units D/T` while the job was still running when the shard was listed; `None` once it
    /// was done.
    pub while_running: Option<String>,
}

/// [`follow`], telling `arrived` of every shard as soon as it is in place (in the order the
/// manifest lists them, which is each split's sample order).
pub fn follow_with(url: &JobUrl, dir: &Path, arrived: &mut dyn FnMut(ArrivedShard)) -> Result<usize, StoreError> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| local(dir, e))?;
    runtime.block_on(follow_async(url, dir, arrived))
}

fn local(path: &Path, cause: std::io::Error) -> StoreError {
    StoreError::Local {
        path: path.to_path_buf(),
        cause,
    }
}

fn service_error(url: &str, message: impl std::fmt::Display) -> StoreError {
    StoreError::Service(format!("{url}: {message}"))
}

/// One fetch's failure: the service's (retried unless it is a 4xx) or the local disk's.
enum FetchError {
    Http(reqwest::Error),
    Disk(std::io::Error),
}

impl From<reqwest::Error> for FetchError {
    fn from(e: reqwest::Error) -> Self {
        Self::Http(e)
    }
}

struct Client {
    http: reqwest::Client,
    token: Option<String>,
}

impl Client {
    fn get(&self, url: &str) -> reqwest::RequestBuilder {
        let request = self.http.get(url);
        match &self.token {
            Some(t) => request.bearer_auth(t),
            None => request,
        }
    }
}

async fn follow_async(url: &JobUrl, dir: &Path, arrived: &mut dyn FnMut(ArrivedShard)) -> Result<usize, StoreError> {
    std::fs::create_dir_all(dir).map_err(|e| local(dir, e))?;
    let client = Client {
        http: reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(10))
            .build()
            .map_err(|e| service_error(&url.base, e))?,
        token: token(),
    };
    let manifest_url = format!("{url}/manifest.json");
    let mut have: BTreeSet<String> = BTreeSet::new();
    let mut fetched = 0;
    let mut last_note = String::new();
    loop {
        let body = get_with_retries(&client, &manifest_url).await?;
        let doc: serde_json::Value =
            serde_json::from_slice(&body).map_err(|e| service_error(&manifest_url, format!("not a manifest: {e}")))?;
        let shards: Vec<ShardEntry> = serde_json::from_value(doc["shards"].clone())
            .map_err(|e| service_error(&manifest_url, format!("not a manifest: {e}")))?;
        let while_running = doc
            .get("live")
            .map(|live| format!("units {}/{}", live["units_done"], live["units_total"]));
        for shard in &shards {
            if have.contains(&shard.path) {
                continue;
            }
            let path = confined_join(dir, &shard.path)
                .ok_or_else(|| service_error(&manifest_url, format!("shard path {} leaves the dataset", shard.path)))?;
            if !already_there(&path, shard) {
                fetch_shard(&client, &format!("{url}/files/{}", shard.path), &path, shard).await?;
                fetched += 1;
            }
            have.insert(shard.path.clone());
            arrived(ArrivedShard {
                entry: shard.clone(),
                path,
                while_running: while_running.clone(),
            });
        }
        let Some(live) = doc.get("live") else {
            let path = dir.join("manifest.json");
            crate::shard::write_atomic(&path, &body).map_err(|e| local(&path, e))?;
            return Ok(fetched);
        };
        let state = live["state"].as_str().unwrap_or("?");
        match state {
            "failed" | "cancelled" => {
                return Err(service_error(
                    &url.to_string(),
                    format!(
                        "the job is {state}{}",
                        live["error"].as_str().map(|e| format!(": {e}")).unwrap_or_default()
                    ),
                ))
            }
            _ => {
                let note = format!(
                    "khfarm: {url}: {state}, units {}/{}, {} shards here",
                    live["units_done"],
                    live["units_total"],
                    have.len()
                );
                if note != last_note {
                    eprintln!("{note}");
                    last_note = note;
                }
                tokio::time::sleep(POLL).await;
            }
        }
    }
}

fn confined_join(dir: &Path, rel: &str) -> Option<PathBuf> {
    super::jobs::confined(rel).then(|| dir.join(rel))
}

/// Worth another attempt: a connection, timeout or 5xx failure, not a 4xx answer.
fn transient(e: &reqwest::Error) -> bool {
    !e.status().is_some_and(|s| s.is_client_error())
}

/// The wait before attempt `attempt + 1`: 0.4, 0.8, 1.6, 3.2 s.
async fn pause(attempt: u32) {
    tokio::time::sleep(Duration::from_millis(200 << attempt)).await;
}

/// A shard fetched by an earlier follower of the same job: size and sha256 as listed.
fn already_there(path: &Path, shard: &ShardEntry) -> bool {
    std::fs::metadata(path).is_ok_and(|m| m.len() == shard.bytes)
        && crate::shard::split::file_sha256(path).is_ok_and(|s| s == shard.sha256)
}

async fn get_with_retries(client: &Client, url: &str) -> Result<Vec<u8>, StoreError> {
    let mut attempt = 1;
    loop {
        let result = async {
            let response = client.get(url).send().await?.error_for_status()?;
            response.bytes().await
        }
        .await;
        match result {
            Ok(b) => return Ok(b.to_vec()),
            Err(e) if attempt < ATTEMPTS && transient(&e) => {
                eprintln!("khfarm: {url}: {e}; retrying ({attempt} of {ATTEMPTS} attempts)");
                pause(attempt).await;
                attempt += 1;
            }
            Err(e) => return Err(service_error(url, e)),
        }
    }
}

/// Fetches one shard into `path` through `path`'s hidden `.part` file: a transfer cut short
/// continues from the bytes already there (`Range` with `If-Range` on the manifest's sha256),
/// and the whole file must hash to that sha256 before it is renamed into place.
async fn fetch_shard(client: &Client, url: &str, path: &Path, shard: &ShardEntry) -> Result<(), StoreError> {
    let name = path.file_name().expect("shard paths name files").to_string_lossy();
    let part = path.with_file_name(format!(".{name}.part"));
    if let Some(parent) = part.parent() {
        std::fs::create_dir_all(parent).map_err(|e| local(parent, e))?;
    }
    let etag = format!("\"{}\"", shard.sha256);
    let mut attempt = 1;
    loop {
        match fetch_once(client, url, &part, &etag, shard.bytes).await {
            Ok(()) => {
                let sha = crate::shard::split::file_sha256(&part).map_err(|e| service_error(url, e))?;
                if sha == shard.sha256 {
                    return std::fs::rename(&part, path).map_err(|e| local(path, e));
                }
                let _ = std::fs::remove_file(&part);
                if attempt >= ATTEMPTS {
                    return Err(service_error(url, "sha256 does not match the manifest"));
                }
            }
            Err(FetchError::Http(e)) if attempt < ATTEMPTS && transient(&e) => {
                eprintln!("khfarm: {url}: {e}; resuming ({attempt} of {ATTEMPTS} attempts)");
                pause(attempt).await;
            }
            Err(FetchError::Http(e)) => return Err(service_error(url, e)),
            Err(FetchError::Disk(e)) => return Err(local(&part, e)),
        }
        attempt += 1;
    }
}

async fn fetch_once(client: &Client, url: &str, part: &Path, etag: &str, bytes: u64) -> Result<(), FetchError> {
    let have = std::fs::metadata(part).map(|m| m.len()).unwrap_or(0);
    let mut request = client.get(url);
    if have > 0 && have < bytes {
        request = request
            .header(reqwest::header::RANGE, format!("bytes={have}-"))
            .header(reqwest::header::IF_RANGE, etag);
    }
    let mut response = request.send().await?.error_for_status()?;
    let append = response.status() == reqwest::StatusCode::PARTIAL_CONTENT;
    if append {
        eprintln!("khfarm: {url}: resuming at byte {have} of {bytes}");
    }
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(append)
        .truncate(!append)
        .open(part)
        .map_err(FetchError::Disk)?;
    while let Some(chunk) = response.chunk().await? {
        file.write_all(&chunk).map_err(FetchError::Disk)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn job_urls_name_the_service_and_one_job() {
        let u = parse_job_url("--data", "http://127.0.0.1:7878/jobs/job-000003/").unwrap();
        assert_eq!(u.base, "http://127.0.0.1:7878");
        assert_eq!(u.job, "job-000003");
        assert_eq!(u.to_string(), "http://127.0.0.1:7878/jobs/job-000003");
        for bad in [
            "http://127.0.0.1:7878",
            "http://127.0.0.1:7878/jobs/",
            "http://h/jobs/../etc",
            "http:///jobs/job-000001",
        ] {
            assert!(
                matches!(parse_job_url("--data", bad), Err(StoreError::Usage(_))),
                "{bad}"
            );
        }
        assert!(mirror_folder(&u).ends_with("service/127.0.0.1_7878/job-000003"));
    }
}
