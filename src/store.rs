//! Object storage: `s3://`, `gs://` and `az://` datasets through the `object_store` crate on a
//! tokio runtime, behind a blocking API for the rayon side of khfarm.
//!
//! Writing (`generate --out s3://...`, `merge`): shards are written exactly as for a local
//! folder, into a staging folder, one work unit at a time; an [`Uploader`] thread takes each
//! finished unit from a bounded queue (the writer waits when it is full: disk and memory stay
//! bounded however slow the store is), uploads its shards (multipart above
//! [`MULTIPART_BYTES`]) and then its unit record, and removes the staged shards. A unit record
//! in the bucket therefore means its shards are there whole. The manifest goes last, once every
//! unit is in, so a reader never sees a half-written dataset.
//!
//! Reading (`verify`, `train --data`, `eval --data`, `merge` parts): [`local_dataset`] mirrors
//! the prefix into a cache folder, fetching only objects whose size or ETag changed.

use std::collections::BTreeMap;
use std::fmt;
use std::future::Future;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, SyncSender};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use futures_util::TryStreamExt;
use object_store::path::Path as StorePath;
use object_store::{BackoffConfig, ObjectStore, ObjectStoreExt, PutPayload, RetryConfig, WriteMultipart};
use serde::{Deserialize, Serialize};

/// Files above this size are uploaded in parts of this size (S3's minimum part is 5 MiB);
/// `KHFARM_UPLOAD_PART_BYTES` overrides it (for a store with other limits, and the tests).
pub const MULTIPART_BYTES: usize = 8 << 20;

fn part_bytes() -> usize {
    std::env::var("KHFARM_UPLOAD_PART_BYTES")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or(MULTIPART_BYTES)
}
/// Parts of one multipart upload in flight at once.
const PARTS_IN_FLIGHT: usize = 2;
/// Finished work units queued between the shard writer and the uploads.
pub const UPLOAD_QUEUE_UNITS: usize = 2;
/// Attempts of each whole operation (the client also retries each request, with backoff).
const ATTEMPTS: u32 = 3;

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// A URL or the credentials for it are wrong: the user's to fix (exit 2).
    #[error("{0}")]
    Usage(String),
    // The cause is in the message, not chained: object_store's own text already nests its
    // causes, and one line is what a user reads.
    #[error("cannot {op} {url}: {cause}")]
    Remote {
        op: &'static str,
        url: String,
        cause: object_store::Error,
    },
    #[error("{path}: {cause}")]
    Local { path: PathBuf, cause: std::io::Error },
    #[error("the upload thread stopped: {0}")]
    Uploader(String),
    /// A `khfarm serve` job could not be read, or failed.
    #[error("{0}")]
    Service(String),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scheme {
    S3,
    Gcs,
    Azure,
}

impl Scheme {
    pub fn name(self) -> &'static str {
        match self {
            Scheme::S3 => "s3",
            Scheme::Gcs => "gs",
            Scheme::Azure => "az",
        }
    }
}

/// `SCHEME://BUCKET/PREFIX`, the prefix without leading or trailing slashes (may be empty).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RemoteUrl {
    pub scheme: Scheme,
    pub bucket: String,
    pub prefix: String,
}

impl fmt::Display for RemoteUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}://{}", self.scheme.name(), self.bucket)?;
        if !self.prefix.is_empty() {
            write!(f, "/{}", self.prefix)?;
        }
        Ok(())
    }
}

impl RemoteUrl {
    /// The URL of `rel` under the prefix.
    pub fn join(&self, rel: &str) -> String {
        format!("{self}/{rel}")
    }

    /// A folder name for this URL under a cache root: scheme/bucket/prefix.
    fn cache_folder(&self, root: &Path) -> PathBuf {
        let mut dir = root.join(self.scheme.name()).join(&self.bucket);
        for part in self.prefix.split('/').filter(|p| !p.is_empty()) {
            dir.push(part);
        }
        dir
    }
}

/// Where a dataset lives: a local folder, or a prefix in object storage.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Location {
    Local(PathBuf),
    Remote(RemoteUrl),
}

/// Parses a dataset location given to `flag`: a path, a `file://` URL (its path), or an object
/// storage URL. Any other URL (`http://`, unknown schemes) is refused rather than taken for a
/// folder name, as is a storage URL without a bucket or with `.`/`..` in its prefix.
pub fn parse_location(flag: &str, path: &Path) -> Result<Location, StoreError> {
    let text = path.to_string_lossy();
    let usage = |m: String| StoreError::Usage(format!("{flag} {text}: {m}"));
    let Some((scheme, rest)) = text.split_once("://") else {
        return Ok(Location::Local(path.to_path_buf()));
    };
    let valid_scheme = !scheme.is_empty()
        && scheme.chars().next().is_some_and(|c| c.is_ascii_alphabetic())
        && scheme.chars().all(|c| c.is_ascii_alphanumeric() || "+-.".contains(c));
    if !valid_scheme {
        return Ok(Location::Local(path.to_path_buf()));
    }
    let scheme = match scheme {
        "file" if rest.starts_with('/') => return Ok(Location::Local(PathBuf::from(rest))),
        "file" => return Err(usage("a file:// URL needs an absolute path (file:///data/ds)".into())),
        "s3" | "s3a" => Scheme::S3,
        "gs" => Scheme::Gcs,
        "az" | "azure" | "abfs" => Scheme::Azure,
        "http" | "https" => {
            return Err(usage(
                "HTTP URLs are not object storage; give s3://BUCKET/PREFIX (with AWS_ENDPOINT for an S3-compatible server), gs:// or az://"
                    .into(),
            ))
        }
        _ => {
            return Err(usage(format!(
                "unknown URL scheme '{scheme}://' (a folder, file://, s3://, gs:// or az:// is expected)"
            )))
        }
    };
    let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
    if bucket.is_empty() {
        return Err(usage(format!(
            "the URL names no bucket ({}://BUCKET/PREFIX)",
            scheme.name()
        )));
    }
    let prefix = prefix.trim_matches('/');
    if prefix.split('/').any(|p| p == "." || p == "..") || prefix.contains("//") {
        return Err(usage("the prefix may not hold '.', '..' or empty segments".into()));
    }
    Ok(Location::Remote(RemoteUrl {
        scheme,
        bucket: bucket.to_string(),
        prefix: prefix.to_string(),
    }))
}

/// khfarm's cache root: `KHFARM_CACHE`, else `XDG_CACHE_HOME/khfarm`, else `~/.cache/khfarm`.
pub fn cache_root() -> PathBuf {
    if let Some(dir) = std::env::var_os("KHFARM_CACHE") {
        return PathBuf::from(dir);
    }
    if let Some(dir) = std::env::var_os("XDG_CACHE_HOME") {
        return PathBuf::from(dir).join("khfarm");
    }
    match std::env::var_os("HOME") {
        Some(home) => PathBuf::from(home).join(".cache").join("khfarm"),
        None => std::env::temp_dir().join("khfarm-cache"),
    }
}

/// The staging folder of a job writing to `url`.
pub fn staging_folder(url: &RemoteUrl) -> PathBuf {
    url.cache_folder(&cache_root().join("staging"))
}

/// A connection to one prefix of one bucket.
pub struct Remote {
    pub url: RemoteUrl,
    store: Arc<dyn ObjectStore>,
    runtime: tokio::runtime::Runtime,
}

impl fmt::Debug for Remote {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Remote({})", self.url)
    }
}

fn has_env(keys: &[&str]) -> bool {
    keys.iter().any(|k| std::env::var_os(k).is_some_and(|v| !v.is_empty()))
}

/// Refuses, before any request, a store that has no credentials in the environment.
fn check_credentials(url: &RemoteUrl) -> Result<(), StoreError> {
    let (found, hint) = match url.scheme {
        Scheme::S3 => (
            has_env(&[
                "AWS_ACCESS_KEY_ID",
                "AWS_WEB_IDENTITY_TOKEN_FILE",
                "AWS_CONTAINER_CREDENTIALS_RELATIVE_URI",
                "AWS_CONTAINER_CREDENTIALS_FULL_URI",
                "AWS_SKIP_SIGNATURE",
                "AWS_IMDS_CREDENTIALS",
            ]),
            "set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY (or AWS_WEB_IDENTITY_TOKEN_FILE, container credentials, AWS_IMDS_CREDENTIALS=1 for an EC2 instance profile, AWS_SKIP_SIGNATURE=true for a public bucket); AWS_ENDPOINT and AWS_ALLOW_HTTP=true point at an S3-compatible server",
        ),
        Scheme::Gcs => (
            has_env(&[
                "GOOGLE_SERVICE_ACCOUNT",
                "GOOGLE_SERVICE_ACCOUNT_PATH",
                "GOOGLE_SERVICE_ACCOUNT_KEY",
                "GOOGLE_APPLICATION_CREDENTIALS",
                "GOOGLE_SKIP_SIGNATURE",
            ]),
            "set GOOGLE_APPLICATION_CREDENTIALS (or GOOGLE_SERVICE_ACCOUNT_PATH / GOOGLE_SERVICE_ACCOUNT_KEY)",
        ),
        Scheme::Azure => (
            has_env(&["AZURE_STORAGE_ACCOUNT_NAME", "AZURE_STORAGE_USE_EMULATOR"]),
            "set AZURE_STORAGE_ACCOUNT_NAME and AZURE_STORAGE_ACCOUNT_KEY (or a SAS key or client credentials)",
        ),
    };
    if found {
        Ok(())
    } else {
        Err(StoreError::Usage(format!(
            "{url}: no credentials in the environment: {hint}"
        )))
    }
}

impl Remote {
    /// The store of `url`, configured from the environment (the object_store builders' own
    /// variables: `AWS_*`, `GOOGLE_*`, `AZURE_*`, timeouts and `*_ALLOW_HTTP` included); only
    /// the retry policy is khfarm's.
    pub fn open(url: &RemoteUrl) -> Result<Self, StoreError> {
        check_credentials(url)?;
        let retry = RetryConfig {
            backoff: BackoffConfig {
                init_backoff: Duration::from_millis(100),
                max_backoff: Duration::from_secs(5),
                base: 2.0,
            },
            max_retries: 4,
            retry_timeout: Duration::from_secs(60),
        };
        let bucket_url = format!("{}://{}", url.scheme.name(), url.bucket);
        let built: Result<Arc<dyn ObjectStore>, object_store::Error> = match url.scheme {
            Scheme::S3 => object_store::aws::AmazonS3Builder::from_env()
                .with_url(bucket_url.clone())
                .with_retry(retry)
                .build()
                .map(|s| Arc::new(s) as _),
            Scheme::Gcs => object_store::gcp::GoogleCloudStorageBuilder::from_env()
                .with_url(bucket_url.clone())
                .with_retry(retry)
                .build()
                .map(|s| Arc::new(s) as _),
            Scheme::Azure => object_store::azure::MicrosoftAzureBuilder::from_env()
                .with_url(bucket_url.clone())
                .with_retry(retry)
                .build()
                .map(|s| Arc::new(s) as _),
        };
        let store = built.map_err(|e| StoreError::Usage(format!("{url}: cannot configure the store: {e}")))?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("khfarm-store")
            .enable_all()
            .build()
            .map_err(|cause| StoreError::Local {
                path: PathBuf::from("(tokio runtime)"),
                cause,
            })?;
        Ok(Self {
            url: url.clone(),
            store,
            runtime,
        })
    }

    fn key(&self, rel: &str) -> StorePath {
        if self.url.prefix.is_empty() {
            StorePath::from(rel)
        } else {
            StorePath::from(format!("{}/{rel}", self.url.prefix))
        }
    }

    fn err(&self, op: &'static str, rel: &str) -> impl Fn(object_store::Error) -> StoreError + '_ {
        let url = self.url.join(rel);
        move |cause| StoreError::Remote {
            op,
            url: url.clone(),
            cause,
        }
    }

    /// The object's bytes, `None` when there is no such object.
    pub fn get(&self, rel: &str) -> Result<Option<Vec<u8>>, StoreError> {
        let key = self.key(rel);
        let got = self.runtime.block_on(retrying(&self.url.join(rel), || async {
            match self.store.get(&key).await {
                Ok(r) => r.bytes().await.map(|b| Some(b.to_vec())),
                Err(object_store::Error::NotFound { .. }) => Ok(None),
                Err(e) => Err(e),
            }
        }));
        got.map_err(self.err("read", rel))
    }

    /// The object's size, `None` when there is no such object.
    pub fn size(&self, rel: &str) -> Result<Option<u64>, StoreError> {
        let key = self.key(rel);
        let got = self.runtime.block_on(retrying(&self.url.join(rel), || async {
            match self.store.head(&key).await {
                Ok(m) => Ok(Some(m.size)),
                Err(object_store::Error::NotFound { .. }) => Ok(None),
                Err(e) => Err(e),
            }
        }));
        got.map_err(self.err("look up", rel))
    }

    pub fn put(&self, rel: &str, bytes: &[u8]) -> Result<(), StoreError> {
        let key = self.key(rel);
        let payload = PutPayload::from(bytes.to_vec());
        self.runtime
            .block_on(retrying(&self.url.join(rel), || async {
                self.store.put(&key, payload.clone()).await.map(|_| ())
            }))
            .map_err(self.err("write", rel))
    }

    /// Uploads the file at `path` as `rel`: one request up to [`MULTIPART_BYTES`], else a
    /// multipart upload streamed from the file (never the whole file in memory).
    pub fn put_file(&self, rel: &str, path: &Path) -> Result<(), StoreError> {
        let local = |cause| StoreError::Local {
            path: path.to_path_buf(),
            cause,
        };
        let size = std::fs::metadata(path).map_err(local)?.len();
        let part = part_bytes();
        if size <= part as u64 {
            let bytes = std::fs::read(path).map_err(local)?;
            return self.put(rel, &bytes);
        }
        let key = self.key(rel);
        let mut attempt = 1;
        loop {
            let result = self.runtime.block_on(async {
                let upload = self
                    .store
                    .put_multipart(&key)
                    .await
                    .map_err(self.err("start uploading", rel))?;
                let mut writer = WriteMultipart::new_with_chunk_size(upload, part);
                let mut file = std::fs::File::open(path).map_err(local)?;
                let mut buf = vec![0u8; 1 << 20];
                loop {
                    let n = file.read(&mut buf).map_err(local)?;
                    if n == 0 {
                        break;
                    }
                    writer.write(&buf[..n]);
                    if let Err(e) = writer.wait_for_capacity(PARTS_IN_FLIGHT).await {
                        let _ = writer.abort().await;
                        return Err(self.err("upload", rel)(e));
                    }
                }
                writer
                    .finish()
                    .await
                    .map(|_| ())
                    .map_err(self.err("finish uploading", rel))
            });
            match result {
                Err(StoreError::Remote { cause, .. }) if attempt < ATTEMPTS && retryable(&cause) => {
                    eprintln!(
                        "khfarm: upload of {} failed ({cause}); retrying ({attempt} of {} attempts)",
                        self.url.join(rel),
                        ATTEMPTS
                    );
                    std::thread::sleep(backoff(attempt));
                    attempt += 1;
                }
                other => return other,
            }
        }
    }

    pub fn delete(&self, rel: &str) -> Result<(), StoreError> {
        let key = self.key(rel);
        self.runtime
            .block_on(retrying(&self.url.join(rel), || async {
                match self.store.delete(&key).await {
                    Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
                    Err(e) => Err(e),
                }
            }))
            .map_err(self.err("delete", rel))
    }

    /// Every object under the prefix: path relative to it, size, ETag; sorted by path.
    pub fn list(&self) -> Result<Vec<Listed>, StoreError> {
        let prefix = (!self.url.prefix.is_empty()).then(|| StorePath::from(self.url.prefix.as_str()));
        let listed = self.runtime.block_on(retrying(&self.url.to_string(), || async {
            self.store.list(prefix.as_ref()).try_collect::<Vec<_>>().await
        }));
        let metas = listed.map_err(self.err("list", ""))?;
        let strip = if self.url.prefix.is_empty() {
            String::new()
        } else {
            format!("{}/", self.url.prefix)
        };
        let mut out: Vec<Listed> = metas
            .into_iter()
            .filter_map(|m| {
                let key = m.location.to_string();
                key.strip_prefix(&strip).map(|rel| Listed {
                    rel: rel.to_string(),
                    bytes: m.size,
                    e_tag: m.e_tag,
                })
            })
            .collect();
        out.sort_by(|a, b| a.rel.cmp(&b.rel));
        Ok(out)
    }

    /// Uploads a finished local dataset folder: every file but the manifest (shards first,
    /// then unit records and the plan), then the manifest; objects under the prefix that the
    /// folder does not hold are deleted before the manifest goes up.
    pub fn upload_dataset(&self, dir: &Path) -> Result<(), StoreError> {
        let mut files = Vec::new();
        collect_files(dir, dir, &mut files)?;
        files.retain(|f| f != "manifest.json" && !is_hidden(f));
        files.sort_by_key(|f| (!f.ends_with(".mcap"), f.clone()));
        for f in &files {
            self.put_file(f, &dir.join(f))?;
        }
        for old in self.list()? {
            if old.rel != "manifest.json" && !files.contains(&old.rel) {
                self.delete(&old.rel)?;
            }
        }
        self.put_file("manifest.json", &dir.join("manifest.json"))
    }
}

/// One object of a listing.
#[derive(Debug, Clone)]
pub struct Listed {
    pub rel: String,
    pub bytes: u64,
    pub e_tag: Option<String>,
}

fn is_hidden(rel: &str) -> bool {
    rel.split('/').any(|p| p.starts_with('.'))
}

/// Every file under `dir`, as a path relative to `root` with `/` between its parts, appended to
/// `out` in the listing's order.
pub(crate) fn collect_files(root: &Path, dir: &Path, out: &mut Vec<String>) -> Result<(), StoreError> {
    let local = |cause| StoreError::Local {
        path: dir.to_path_buf(),
        cause,
    };
    for entry in std::fs::read_dir(dir).map_err(local)? {
        let entry = entry.map_err(local)?;
        let path = entry.path();
        if entry.file_type().map_err(local)?.is_dir() {
            collect_files(root, &path, out)?;
        } else {
            let rel = path.strip_prefix(root).expect("under root");
            out.push(rel.to_string_lossy().replace('\\', "/"));
        }
    }
    Ok(())
}

/// Errors worth another attempt: anything but a missing object, a refusal or a bad request.
fn retryable(e: &object_store::Error) -> bool {
    matches!(
        e,
        object_store::Error::Generic { .. } | object_store::Error::JoinError { .. }
    )
}

fn backoff(attempt: u32) -> Duration {
    Duration::from_millis(500 << attempt.min(6))
}

/// Runs `op` up to [`ATTEMPTS`] times while it fails with a retryable error.
async fn retrying<T, F, Fut>(what: &str, mut op: F) -> object_store::Result<T>
where
    F: FnMut() -> Fut,
    Fut: Future<Output = object_store::Result<T>>,
{
    let mut attempt = 1;
    loop {
        match op().await {
            Err(e) if attempt < ATTEMPTS && retryable(&e) => {
                eprintln!("khfarm: {what}: {e}; retrying ({attempt} of {ATTEMPTS} attempts)");
                tokio::time::sleep(backoff(attempt)).await;
                attempt += 1;
            }
            other => return other,
        }
    }
}

/// A local copy of the dataset at `location`: the folder itself; for a `khfarm serve` job URL
/// the job followed to its end (`serve::client`); or for a bucket URL its mirror
/// under the cache (objects fetched when their size or ETag changed; files the bucket no
/// longer holds removed).
pub fn local_dataset(flag: &str, location: &Path) -> Result<PathBuf, StoreError> {
    let text = location.to_string_lossy();
    if crate::serve::client::is_service_url(&text) {
        let url = crate::serve::client::parse_job_url(flag, &text)?;
        let dir = crate::serve::client::mirror_folder(&url);
        let fetched = crate::serve::client::follow(&url, &dir)?;
        eprintln!("khfarm: {url}: done; {fetched} shards fetched into {}", dir.display());
        return Ok(dir);
    }
    match parse_location(flag, location)? {
        Location::Local(dir) => Ok(dir),
        Location::Remote(url) => {
            let remote = Remote::open(&url)?;
            let dir = url.cache_folder(&cache_root().join("remote"));
            let fetched = mirror(&remote, &dir)?;
            eprintln!("khfarm: {url}: {fetched} objects fetched into {}", dir.display());
            Ok(dir)
        }
    }
}

/// What the mirror holds: path -> (size, ETag) as listed when fetched.
#[derive(Debug, Default, Serialize, Deserialize)]
struct MirrorIndex {
    objects: BTreeMap<String, (u64, Option<String>)>,
}

const MIRROR_INDEX: &str = ".khfarm-mirror.json";

/// Makes `dir` a copy of everything under the remote prefix; returns how many objects were
/// fetched.
pub fn mirror(remote: &Remote, dir: &Path) -> Result<usize, StoreError> {
    let local = |path: &Path| {
        let path = path.to_path_buf();
        move |cause| StoreError::Local { path, cause }
    };
    std::fs::create_dir_all(dir).map_err(local(dir))?;
    let index_path = dir.join(MIRROR_INDEX);
    let mut index: MirrorIndex = std::fs::read(&index_path)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();
    let listed = remote.list()?;
    let mut fetched = 0;
    for obj in &listed {
        if is_hidden(&obj.rel) {
            continue;
        }
        let path = dir.join(&obj.rel);
        let have = index.objects.get(&obj.rel);
        let current = have == Some(&(obj.bytes, obj.e_tag.clone()))
            && obj.e_tag.is_some()
            && std::fs::metadata(&path).is_ok_and(|m| m.len() == obj.bytes);
        if current {
            continue;
        }
        let bytes = remote.get(&obj.rel)?.ok_or_else(|| StoreError::Remote {
            op: "read",
            url: remote.url.join(&obj.rel),
            cause: object_store::Error::NotFound {
                path: obj.rel.clone(),
                source: "listed, then gone".into(),
            },
        })?;
        crate::shard::write_atomic(&path, &bytes).map_err(local(&path))?;
        index.objects.insert(obj.rel.clone(), (obj.bytes, obj.e_tag.clone()));
        fetched += 1;
    }
    // Files the bucket no longer holds.
    let keep: std::collections::BTreeSet<&str> = listed.iter().map(|o| o.rel.as_str()).collect();
    let mut files = Vec::new();
    collect_files(dir, dir, &mut files)?;
    for f in files {
        if f != MIRROR_INDEX && !keep.contains(f.as_str()) {
            std::fs::remove_file(dir.join(&f)).map_err(local(&dir.join(&f)))?;
        }
    }
    index.objects.retain(|k, _| keep.contains(k.as_str()));
    let text = serde_json::to_vec(&index).expect("index serialises");
    crate::shard::write_atomic(&index_path, &text).map_err(local(&index_path))?;
    Ok(fetched)
}

/// One finished work unit's files, relative to the staging folder, in upload order (shards,
/// then the record); `remove` are deleted from the staging folder once uploaded.
#[derive(Debug, Clone)]
pub struct UploadBatch {
    pub files: Vec<String>,
    pub remove: Vec<String>,
}

/// The upload thread and the bounded queue in front of it.
pub struct Uploader {
    tx: Option<SyncSender<UploadBatch>>,
    thread: Option<JoinHandle<Result<UploadStats, StoreError>>>,
}

#[derive(Debug, Clone, Copy, Default)]
pub struct UploadStats {
    pub files: u64,
    pub bytes: u64,
    /// Time the uploads took (they overlap the sampling).
    pub busy: Duration,
}

impl Uploader {
    pub fn start(remote: Arc<Remote>, staging: PathBuf) -> Self {
        let (tx, rx) = sync_channel::<UploadBatch>(UPLOAD_QUEUE_UNITS);
        let thread = std::thread::Builder::new()
            .name("khfarm-upload".into())
            .spawn(move || {
                let mut stats = UploadStats::default();
                for batch in rx {
                    let clock = std::time::Instant::now();
                    for f in &batch.files {
                        let path = staging.join(f);
                        remote.put_file(f, &path)?;
                        stats.files += 1;
                        stats.bytes += std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
                    }
                    for f in &batch.remove {
                        let path = staging.join(f);
                        std::fs::remove_file(&path).map_err(|cause| StoreError::Local { path, cause })?;
                    }
                    stats.busy += clock.elapsed();
                }
                Ok(stats)
            })
            .expect("spawn the upload thread");
        Self {
            tx: Some(tx),
            thread: Some(thread),
        }
    }

    /// Queues a unit; waits while the queue is full. When the upload thread has stopped, its
    /// error.
    pub fn send(&mut self, batch: UploadBatch) -> Result<(), StoreError> {
        let tx = self.tx.as_ref().expect("not finished");
        if tx.send(batch).is_err() {
            return Err(self
                .join()
                .err()
                .unwrap_or_else(|| StoreError::Uploader("stopped early".into())));
        }
        Ok(())
    }

    /// Waits for every queued upload.
    pub fn finish(mut self) -> Result<UploadStats, StoreError> {
        self.join()
    }

    fn join(&mut self) -> Result<UploadStats, StoreError> {
        self.tx = None;
        match self.thread.take() {
            Some(t) => t.join().map_err(|_| StoreError::Uploader("panicked".into()))?,
            None => Err(StoreError::Uploader("already stopped".into())),
        }
    }
}

impl Drop for Uploader {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Location, StoreError> {
        parse_location("--out", Path::new(s))
    }

    #[test]
    fn locations_parse_or_say_what_is_wrong() {
        assert_eq!(parse("data/x").unwrap(), Location::Local("data/x".into()));
        assert_eq!(parse("file:///tmp/ds").unwrap(), Location::Local("/tmp/ds".into()));
        assert_eq!(
            parse("s3://bucket/a/b/").unwrap(),
            Location::Remote(RemoteUrl {
                scheme: Scheme::S3,
                bucket: "bucket".into(),
                prefix: "a/b".into()
            })
        );
        let url = match parse("gs://b").unwrap() {
            Location::Remote(u) => u,
            other => panic!("{other:?}"),
        };
        assert_eq!(
            (url.to_string(), url.join("manifest.json")),
            ("gs://b".into(), "gs://b/manifest.json".into())
        );
        for (bad, says) in [
            ("s3:///prefix", "names no bucket"),
            ("ftp://host/x", "unknown URL scheme 'ftp://'"),
            ("https://host/x", "HTTP URLs are not object storage"),
            ("file://relative", "absolute path"),
            ("s3://b/a/../c", "'..'"),
        ] {
            let e = parse(bad).unwrap_err().to_string();
            assert!(matches!(parse(bad), Err(StoreError::Usage(_))), "{bad}");
            assert!(e.contains(says) && e.contains(bad), "{bad}: {e}");
        }
    }

    #[test]
    fn staging_and_mirror_folders_keep_bucket_and_prefix_apart() {
        let url = RemoteUrl {
            scheme: Scheme::Azure,
            bucket: "c".into(),
            prefix: "x/y".into(),
        };
        assert_eq!(url.cache_folder(Path::new("/r")), PathBuf::from("/r/az/c/x/y"));
    }
}
