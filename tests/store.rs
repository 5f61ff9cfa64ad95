//! Object storage against a real S3-compatible server: PyPI `moto` in server mode on loopback,
//! reached through a TCP proxy of this test that can cut connections mid-request or refuse
//! them (an outage). A job to `s3://` gives the bytes of the same job to a folder (read back
//! with boto3, not khfarm), uploads cut midway are retried, an outage mid-job ends in a clear
//! error and `--resume` completes from the bucket alone; `verify` and the Python reader take
//! the URL.

use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::util::*;

/// A moto server on a free loopback port, killed on drop.
struct Moto {
    child: Child,
    port: u16,
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

impl Moto {
    /// None (skipped with a note) when moto is not installed, unless KHFARM_REQUIRE_ORACLES.
    fn start() -> Option<Self> {
        let probe = Command::new("python3")
            .args(["-c", "import moto.server, flask, boto3"])
            .output();
        if !probe.map(|o| o.status.success()).unwrap_or(false) {
            if std::env::var_os("KHFARM_REQUIRE_ORACLES").is_some() {
                panic!("PyPI moto[server] is not installed; scripts/test installs it");
            }
            eprintln!("SKIP: moto[server] missing (run ./scripts/test to install it)");
            return None;
        }
        let port = free_port();
        let child = Command::new("python3")
            .args(["-m", "moto.server", "-H", "127.0.0.1", "-p", &port.to_string()])
            // Parts of 16 KiB (the tests' KHFARM_UPLOAD_PART_BYTES) instead of S3's 5 MiB.
            .env("S3_UPLOAD_PART_MIN_SIZE", "1024")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("python3 runs");
        let moto = Moto { child, port };
        let deadline = Instant::now() + Duration::from_secs(30);
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(Instant::now() < deadline, "moto did not start on port {port}");
            std::thread::sleep(Duration::from_millis(100));
        }
        Some(moto)
    }

    /// boto3 talking to moto directly (not through the proxy).
    fn oracle(&self, args: &[&str]) {
        let out = Command::new("python3")
            .arg(repo_root().join("tests/oracle/s3.py"))
            .args(args)
            .envs(aws_env(self.port))
            .output()
            .unwrap();
        assert_success(&out, &format!("s3.py {args:?}"));
    }
}

impl Drop for Moto {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn aws_env(port: u16) -> Vec<(String, String)> {
    let endpoint = format!("http://127.0.0.1:{port}");
    [
        ("AWS_ENDPOINT", endpoint.as_str()),
        ("AWS_ENDPOINT_URL", endpoint.as_str()),
        ("AWS_ALLOW_HTTP", "true"),
        ("AWS_ACCESS_KEY_ID", "testing"),
        ("AWS_SECRET_ACCESS_KEY", "testing"),
        ("AWS_REGION", "us-east-1"),
        ("AWS_DEFAULT_REGION", "us-east-1"),
        ("KHFARM_UPLOAD_PART_BYTES", "16384"),
    ]
    .iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect()
}

/// What the proxy does to the traffic.
#[derive(Default)]
struct Faults {
    /// Connections still to cut once they have carried CUT_AFTER bytes towards the server.
    cut_budget: AtomicUsize,
    cuts: AtomicUsize,
    /// After the server answers this many unit-record uploads, refuse everything (0: never).
    outage_after_records: AtomicUsize,
    records_answered: AtomicUsize,
    refusing: AtomicBool,
    refused: AtomicUsize,
}

const CUT_AFTER: usize = 8 << 10;

/// A loopback TCP proxy in front of moto.
struct Proxy {
    port: u16,
    faults: Arc<Faults>,
    stop: Arc<AtomicBool>,
}

impl Proxy {
    fn start(upstream: u16, faults: Faults) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        listener.set_nonblocking(true).unwrap();
        let port = listener.local_addr().unwrap().port();
        let faults = Arc::new(faults);
        let stop = Arc::new(AtomicBool::new(false));
        let (f, s) = (faults.clone(), stop.clone());
        std::thread::spawn(move || {
            let deadline = Instant::now() + Duration::from_secs(300);
            while !s.load(Ordering::SeqCst) && Instant::now() < deadline {
                match listener.accept() {
                    Ok((client, _)) => {
                        client.set_nonblocking(false).unwrap();
                        if f.refusing.load(Ordering::SeqCst) {
                            f.refused.fetch_add(1, Ordering::SeqCst);
                            continue;
                        }
                        let f = f.clone();
                        std::thread::spawn(move || forward(client, upstream, f));
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(5)),
                }
            }
        });
        Proxy { port, faults, stop }
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
    }
}

fn forward(client: TcpStream, upstream: u16, faults: Arc<Faults>) {
    let Ok(server) = TcpStream::connect(("127.0.0.1", upstream)) else {
        return;
    };
    let record_put = Arc::new(AtomicBool::new(false));
    let (mut c_in, mut s_out) = (client.try_clone().unwrap(), server.try_clone().unwrap());
    let (f, armed) = (faults.clone(), record_put.clone());
    let (c_kill, s_kill) = (client.try_clone().unwrap(), server.try_clone().unwrap());
    let up = std::thread::spawn(move || {
        let mut buf = vec![0u8; 4096];
        let mut sent = 0usize;
        loop {
            let n = match c_in.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => n,
            };
            if f.refusing.load(Ordering::SeqCst) {
                f.refused.fetch_add(1, Ordering::SeqCst);
                break;
            }
            let chunk = &buf[..n];
            if chunk.starts_with(b"PUT ") {
                let line = chunk.split(|&b| b == b'\n').next().unwrap_or(b"");
                armed.store(String::from_utf8_lossy(line).contains("/units/"), Ordering::SeqCst);
            }
            sent += n;
            if sent > CUT_AFTER
                && f.cut_budget
                    .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |b| b.checked_sub(1))
                    .is_ok()
            {
                f.cuts.fetch_add(1, Ordering::SeqCst);
                break;
            }
            if s_out.write_all(chunk).is_err() {
                break;
            }
        }
        let _ = c_kill.shutdown(Shutdown::Both);
        let _ = s_kill.shutdown(Shutdown::Both);
    });
    let (mut s_in, mut c_out) = (server, client);
    let mut buf = vec![0u8; 4096];
    loop {
        let n = match s_in.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        if c_out.write_all(&buf[..n]).is_err() {
            break;
        }
        if record_put.swap(false, Ordering::SeqCst) {
            let answered = faults.records_answered.fetch_add(1, Ordering::SeqCst) + 1;
            let after = faults.outage_after_records.load(Ordering::SeqCst);
            if after > 0 && answered >= after {
                faults.refusing.store(true, Ordering::SeqCst);
            }
        }
    }
    let _ = c_out.shutdown(Shutdown::Both);
    let _ = up.join();
}

/// The small catalog job of tests/farm.rs (10 objects, 5 units, 40 samples in 8-sample shards).
fn job(out: &str, cache: &Path, khfarm_cache: &Path, port: u16, extra: &[&str]) -> Command {
    let mut cmd = Command::new(khfarm_bin());
    cmd.args([
        "generate",
        "--out",
        out,
        "--objects",
        "10",
        "--poses",
        "4",
        "--points",
        "600",
        "--shard-samples",
        "8",
        "--threads",
        "1",
        "--cache",
    ])
    .arg(cache)
    .args(extra)
    .envs(aws_env(port))
    .env("KHFARM_CACHE", khfarm_cache)
    .env_remove("JOB_COMPLETION_INDEX")
    .env_remove("SLURM_ARRAY_TASK_ID");
    cmd
}

fn reference(tmp: &Path) -> PathBuf {
    let dir = tmp.join("reference");
    let out = job(dir.to_str().unwrap(), &tmp.join("urdf"), &tmp.join("kc-ref"), 1, &[])
        .output()
        .unwrap();
    assert_success(&out, "the job to a folder");
    dir
}

// The job to s3:// through connections of which two are cut mid-upload: it finishes, the
// bucket (read with boto3) holds the folder job's bytes, the staging folder holds no shard,
// `verify s3://` passes and catches a flipped byte, `merge` reads and writes buckets, and the
// Python reader streams the bucket.
#[test]
fn a_job_to_a_bucket_is_the_folder_job_byte_for_byte() {
    let Some(moto) = Moto::start() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let reference = reference(tmp.path());
    moto.oracle(&["mkbucket", "khfarm"]);
    let proxy = Proxy::start(moto.port, Faults::default());
    proxy.faults.cut_budget.store(2, Ordering::SeqCst);
    let kc = tmp.path().join("kc");
    let out = job("s3://khfarm/runs/ds", &tmp.path().join("urdf"), &kc, proxy.port, &[])
        .output()
        .unwrap();
    assert_success(&out, "the job to s3://");
    assert_eq!(proxy.faults.cuts.load(Ordering::SeqCst), 2, "both cuts happened");
    assert!(
        stderr(&out).contains("s3://khfarm/runs/ds/manifest.json"),
        "{}",
        stderr(&out)
    );
    let staged = kc.join("staging/s3/khfarm/runs/ds");
    assert!(staged.join("manifest.json").exists());
    for split in ["train", "test"] {
        let left = std::fs::read_dir(staged.join(split)).map(|d| d.count()).unwrap_or(0);
        assert_eq!(left, 0, "{split}: uploaded shards are removed from the staging folder");
    }
    let got = tmp.path().join("downloaded");
    moto.oracle(&["download", "khfarm", "runs/ds", got.to_str().unwrap()]);
    assert_same_tree(&reference, &got, "bucket vs folder");

    // The Python reader (examples/torch_dataset.py through boto3) streams the bucket.
    let out = Command::new("python3")
        .arg(repo_root().join("tests/oracle/torch_split.py"))
        .arg("s3://khfarm/runs/ds")
        .envs(aws_env(moto.port))
        .output()
        .unwrap();
    assert_success(&out, "torch_split.py on s3://");

    let verify = |what: &str| {
        Command::new(khfarm_bin())
            .args(["verify", "s3://khfarm/runs/ds"])
            .envs(aws_env(moto.port))
            .env("KHFARM_CACHE", &kc)
            .output()
            .unwrap_or_else(|e| panic!("{what}: {e}"))
    };
    assert_success(&verify("intact"), "verify s3://");

    // merge reads its parts from and writes OUT to buckets: the same bytes again.
    let out = Command::new(khfarm_bin())
        .args(["merge", "s3://khfarm/merged", "s3://khfarm/runs/ds"])
        .envs(aws_env(moto.port))
        .env("KHFARM_CACHE", &kc)
        .output()
        .unwrap();
    assert_success(&out, "merge s3:// -> s3://");
    let merged = tmp.path().join("merged");
    moto.oracle(&["download", "khfarm", "merged", merged.to_str().unwrap()]);
    assert_same_tree(&reference, &merged, "merged in the bucket vs folder");
    let manifest = read_json(&reference.join("manifest.json"));
    let shard = manifest["shards"][1]["path"].as_str().unwrap().to_string();
    moto.oracle(&["flip", "khfarm", &format!("runs/ds/{shard}"), "100"]);
    let out = verify("flipped");
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains(&shard), "{}", stderr(&out));
}

// The store goes away after the first unit's record is in: the job fails with one error
// naming the URL; `--resume` from a new machine (an empty cache, so an empty staging folder)
// runs only the missing units and the bucket ends with the folder job's bytes.
#[test]
fn an_outage_mid_job_resumes_against_the_bucket() {
    let Some(moto) = Moto::start() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let reference = reference(tmp.path());
    moto.oracle(&["mkbucket", "khfarm"]);
    let proxy = Proxy::start(moto.port, Faults::default());
    proxy.faults.outage_after_records.store(1, Ordering::SeqCst);
    let urdf = tmp.path().join("urdf");
    let started = Instant::now();
    let out = job("s3://khfarm/ds", &urdf, &tmp.path().join("kc1"), proxy.port, &[])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(proxy.faults.refused.load(Ordering::SeqCst) > 0, "the outage was hit");
    let last = stderr(&out).trim().lines().last().unwrap_or("").to_string();
    assert!(last.contains("s3://khfarm/ds/"), "{}", stderr(&out));
    eprintln!("outage: failed after {:.1} s: {last}", started.elapsed().as_secs_f64());

    proxy.faults.refusing.store(false, Ordering::SeqCst);
    proxy.faults.outage_after_records.store(0, Ordering::SeqCst);
    let out = job(
        "s3://khfarm/ds",
        &urdf,
        &tmp.path().join("kc2"),
        proxy.port,
        &["--resume"],
    )
    .output()
    .unwrap();
    assert_success(&out, "resume against the bucket");
    let err = stderr(&out);
    let line = err
        .lines()
        .find(|l| l.contains("resuming s3://khfarm/ds"))
        .unwrap_or_else(|| panic!("{err}"));
    let done: usize = line
        .split(": ")
        .nth(2)
        .and_then(|t| t.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{line}"));
    assert!((1..5).contains(&done), "{line}");
    let got = tmp.path().join("downloaded");
    moto.oracle(&["download", "khfarm", "ds", got.to_str().unwrap()]);
    assert_same_tree(&reference, &got, "resumed bucket vs folder");
}
