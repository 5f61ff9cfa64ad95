//! `khfarm serve` on loopback: a job submitted, streamed while it runs and compared byte for
//! byte with `generate --job`; a SIGKILLed service resumed; a follower (`verify URL`) resuming a
//! cut shard with a range request; hostile requests answered with the right 4xx. Every server
//! binds 127.0.0.1 on a free port, every wait has a deadline, and every server is killed.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use sha2::{Digest, Sha256};

use crate::util::*;

const DEADLINE: Duration = Duration::from_secs(180);

/// A catalog job of 6 work units (two objects each): about 0.15 s per unit on one thread, 1.2 s
/// in all with its start (dev profile, this project's 2-core VM).
const SPEC: &str = "name = \"served\"\nobjects = 12\nposes = 6\npoints = 20000\nshard_samples = 12\nseed = 5\n";

struct Server {
    child: Child,
    addr: String,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start(data_dir: &Path, extra: &[&str]) -> Server {
    start_at(data_dir, extra, 0)
}

/// A port free now, for a service that must come back on the same address.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn start_at(data_dir: &Path, extra: &[&str], port: u16) -> Server {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(data_dir.with_extension("log"))
        .unwrap();
    let mut child = Command::new(khfarm_bin())
        .args(["serve", "--data-dir"])
        .arg(data_dir)
        .arg("--listen")
        .arg(format!("127.0.0.1:{port}"))
        .args(["--threads-per-job", "1"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .expect("khfarm serve starts");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .trim()
        .strip_prefix("listening on ")
        .unwrap_or_else(|| panic!("serve printed {line:?}; log: {}", log_of(data_dir)))
        .to_string();
    Server { child, addr }
}

fn log_of(data_dir: &Path) -> String {
    std::fs::read_to_string(data_dir.with_extension("log")).unwrap_or_default()
}

struct Reply {
    status: u16,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
}

impl Reply {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
    fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&self.body)))
    }
}

/// One HTTP/1.1 request on its own connection, the target sent exactly as given (no
/// normalisation: hostile paths reach the server as written).
fn request(addr: &str, method: &str, target: &str, headers: &[(&str, &str)], body: &[u8]) -> Reply {
    let mut stream = TcpStream::connect(addr).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut head = format!(
        "{method} {target} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    for (k, v) in headers {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str("\r\n");
    stream.write_all(head.as_bytes()).unwrap();
    // A body past the server's limit may be refused before it is all sent.
    let _ = stream.write_all(body);
    // A server refusing an oversized body may reset the connection after its answer: keep
    // what arrived.
    let mut raw = Vec::new();
    let mut buf = [0u8; 64 * 1024];
    loop {
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => raw.extend_from_slice(&buf[..n]),
            Err(e) if !raw.is_empty() => {
                eprintln!("{method} {target}: {e} after {} bytes", raw.len());
                break;
            }
            Err(e) => panic!("{method} {target}: {e}"),
        }
    }
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").expect("a response head");
    let head = String::from_utf8_lossy(&raw[..split]).into_owned();
    let mut lines = head.lines();
    let status = lines.next().unwrap().split(' ').nth(1).unwrap().parse().unwrap();
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect();
    let mut body = raw[split + 4..].to_vec();
    let chunked = headers
        .iter()
        .any(|(k, v)| k.eq_ignore_ascii_case("transfer-encoding") && v.contains("chunked"));
    if chunked {
        body = dechunk(&body);
    }
    Reply { status, headers, body }
}

fn dechunk(mut data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let eol = data.windows(2).position(|w| w == b"\r\n").unwrap();
        let size = usize::from_str_radix(std::str::from_utf8(&data[..eol]).unwrap().trim(), 16).unwrap();
        data = &data[eol + 2..];
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&data[..size]);
        data = &data[size + 2..];
    }
}

fn get(addr: &str, target: &str) -> Reply {
    request(addr, "GET", target, &[], b"")
}

fn submit(addr: &str, spec: &str) -> String {
    let r = request(
        addr,
        "POST",
        "/jobs",
        &[("Content-Type", "application/toml")],
        spec.as_bytes(),
    );
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    r.json()["id"].as_str().unwrap().to_string()
}

fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let started = Instant::now();
    while !done() {
        assert!(started.elapsed() < DEADLINE, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn sha256_hex(bytes: &[u8]) -> String {
    format!("{:x}", Sha256::digest(bytes))
}

/// `khfarm generate --job SPEC`, the reference the service's output must equal.
fn reference(dir: &Path, spec: &str) -> PathBuf {
    let spec_path = dir.join("spec.toml");
    std::fs::write(&spec_path, spec).unwrap();
    let out = dir.join("reference");
    let run = Command::new(khfarm_bin())
        .arg("generate")
        .arg("--job")
        .arg(&spec_path)
        .arg("--out")
        .arg(&out)
        .arg("--cache")
        .arg(dir.join("reference_cache"))
        .args(["--threads", "2"])
        .env_remove("JOB_COMPLETION_INDEX")
        .env_remove("SLURM_ARRAY_TASK_ID")
        .output()
        .unwrap();
    assert_success(&run, "generate --job (reference)");
    out
}

#[test]
fn a_job_streams_while_it_runs_and_ends_as_generate_would_write_it() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("service");
    let server = start(&data, &[]);
    let addr = server.addr.clone();
    // (Probed first: the probe's imports take longer than the job.)
    let with_python = python_oracles_ready();
    let id = submit(&addr, SPEC);
    assert_eq!(id, "job-000001");

    // The PyTorch example follows the same job from its URL, alongside.
    let python = with_python.then(|| {
        Command::new("python3")
            .arg(repo_root().join("examples/torch_dataset.py"))
            .arg(format!("http://{addr}/jobs/{id}"))
            .arg("train")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    });

    // Stream: take every shard the live manifest lists, once, while the job runs.
    let mut received: Vec<(serde_json::Value, Vec<u8>)> = Vec::new();
    let mut taken_while_running = 0;
    let final_manifest = loop {
        let m = get(&addr, &format!("/jobs/{id}/manifest.json"));
        assert_eq!(m.status, 200);
        let doc = m.json();
        for shard in doc["shards"].as_array().unwrap() {
            if received.iter().any(|(s, _)| s["path"] == shard["path"]) {
                continue;
            }
            let f = get(&addr, &format!("/jobs/{id}/files/{}", shard["path"].as_str().unwrap()));
            assert_eq!(f.status, 200, "{}", String::from_utf8_lossy(&f.body));
            assert_eq!(sha256_hex(&f.body), shard["sha256"].as_str().unwrap());
            assert_eq!(
                f.header("etag").unwrap(),
                format!("\"{}\"", shard["sha256"].as_str().unwrap())
            );
            if doc["live"]["state"] == "running" {
                taken_while_running += 1;
            }
            received.push((shard.clone(), f.body));
        }
        if doc.get("live").is_none() {
            break (m.body, doc);
        }
        assert_ne!(doc["live"]["state"], "failed", "{doc}\n{}", log_of(&data));
        std::thread::sleep(Duration::from_millis(20));
    };
    let (final_bytes, final_doc) = final_manifest;
    assert!(taken_while_running > 0, "no shard was listed before the job finished");
    // Every entry a live manifest listed is the final manifest's entry, and nothing was missed.
    let final_shards = final_doc["shards"].as_array().unwrap();
    assert_eq!(received.len(), final_shards.len());
    for (shard, _) in &received {
        assert!(final_shards.contains(shard), "{shard} is not in the final manifest");
    }

    // The finished folder is what generate --job writes, and so is what the reader received.
    let expected = reference(tmp.path(), SPEC);
    let out = data.join("jobs").join(&id).join("out");
    assert_same_tree(&expected, &out, "served job vs generate --job");
    assert_eq!(final_bytes, std::fs::read(expected.join("manifest.json")).unwrap());
    for (shard, bytes) in &received {
        let rel = shard["path"].as_str().unwrap();
        assert!(*bytes == std::fs::read(expected.join(rel)).unwrap(), "{rel} differs");
    }

    let status = get(&addr, &format!("/jobs/{id}")).json();
    assert_eq!(status["state"], "done");
    assert_eq!(status["units_done"], status["units_total"]);
    let totals = &final_doc["totals"];
    assert_eq!(
        status["samples"].as_u64().unwrap(),
        totals["train_samples"].as_u64().unwrap() + totals["test_samples"].as_u64().unwrap()
    );

    // Ranges and ETags on a finished shard.
    let (shard, bytes) = &received[0];
    let target = format!("/jobs/{id}/files/{}", shard["path"].as_str().unwrap());
    let etag = format!("\"{}\"", shard["sha256"].as_str().unwrap());
    let tail = request(&addr, "GET", &target, &[("Range", "bytes=100-")], b"");
    assert_eq!(tail.status, 206);
    assert_eq!(tail.body, bytes[100..]);
    assert_eq!(
        tail.header("content-range").unwrap(),
        format!("bytes 100-{}/{}", bytes.len() - 1, bytes.len())
    );
    let stale = request(
        &addr,
        "GET",
        &target,
        &[("Range", "bytes=100-"), ("If-Range", "\"other\"")],
        b"",
    );
    assert_eq!((stale.status, stale.body.len()), (200, bytes.len()));
    let cached = request(&addr, "GET", &target, &[("If-None-Match", &etag)], b"");
    assert_eq!((cached.status, cached.body.len()), (304, 0));
    let past = request(
        &addr,
        "GET",
        &target,
        &[("Range", &format!("bytes={}-", bytes.len()))],
        b"",
    );
    assert_eq!(past.status, 416);

    if let Some(child) = python {
        let out = child.wait_with_output().unwrap();
        assert_success(&out, "examples/torch_dataset.py on the service URL");
        let train_samples = final_doc["totals"]["train_samples"].as_u64().unwrap();
        let said = String::from_utf8_lossy(&out.stdout);
        assert!(
            said.starts_with(&format!("{train_samples} samples")),
            "the PyTorch reader said {said:?}, the manifest has {train_samples} train samples"
        );
    }

    let metrics = String::from_utf8(get(&addr, "/metrics").body).unwrap();
    assert!(metrics.contains("khfarm_jobs{state=\"done\"} 1"), "{metrics}");
    assert!(
        metrics.contains(&format!("khfarm_samples_done {}", status["samples"])),
        "{metrics}"
    );
    assert!(
        metrics.contains("khfarm_http_responses_total{code=\"206\"}"),
        "{metrics}"
    );
    assert!(metrics.contains("# TYPE khfarm_http_request_duration_seconds histogram"));
    drop(server);
}

#[test]
fn a_killed_service_resumes_its_job_and_a_follower_rides_out_the_outage() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("service");
    let port = free_port();
    let mut first = start_at(&data, &[], port);
    let addr = first.addr.clone();
    let id = submit(&addr, SPEC);
    wait_for("a first finished unit", || {
        let s = get(&addr, &format!("/jobs/{id}")).json();
        s["units_done"].as_u64().unwrap_or(0) >= 1
    });
    // A follower that already had half of the first shard (a transfer cut short earlier).
    let job_dir = data.join("jobs").join(&id);
    let cache = tmp.path().join("cache");
    let mirror = cache.join("service").join(addr.replace(':', "_")).join(&id);
    let unit_record = read_json(&job_dir.join("out/units/train-00000.json"));
    let first_shard = unit_record["shards"][0]["path"].as_str().unwrap().to_string();
    let shard_bytes = std::fs::read(job_dir.join("out").join(&first_shard)).unwrap();
    let (dir, name) = first_shard.rsplit_once('/').unwrap();
    let part = mirror.join(dir).join(format!(".{name}.part"));
    std::fs::create_dir_all(part.parent().unwrap()).unwrap();
    std::fs::write(&part, &shard_bytes[..shard_bytes.len() / 2]).unwrap();
    let follower = Command::new(khfarm_bin())
        .args(["verify", &format!("http://{addr}/jobs/{id}")])
        .env("KHFARM_CACHE", &cache)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for("the follower to finish the cut shard", || {
        mirror.join(&first_shard).exists()
    });

    let _ = first.child.kill(); // SIGKILL: no shutdown path runs, the job's process dies with it.
    let _ = first.child.wait();
    let record = read_json(&job_dir.join("job.json"));
    assert_eq!(record["state"], "running", "killed mid-job");
    // Down long enough for the follower's polls (every 0.5 s) to fail.
    std::thread::sleep(Duration::from_millis(1500));
    let second = start_at(&data, &[], port);
    let follower = follower.wait_with_output().unwrap();
    assert_success(&follower, "verify on the service URL");
    let said = stderr(&follower);
    assert!(
        said.contains(&format!("resuming at byte {}", shard_bytes.len() / 2)),
        "{said}"
    );
    // The outage reaches the follower while it polls the manifest ("retrying") or while it is
    // mid-shard ("resuming"): both are a failed attempt it rode out.
    assert!(
        said.contains("; retrying (") || said.contains("; resuming ("),
        "the follower never saw the outage:\n{said}"
    );

    let status = get(&second.addr, &format!("/jobs/{id}")).json();
    assert_eq!(status["state"], "done", "{status}");
    assert_eq!(status["runs"], 2);
    let expected = reference(tmp.path(), SPEC);
    assert_same_tree(&expected, &job_dir.join("out"), "resumed job vs generate --job");
    let fetched = tree_bytes(&mirror);
    assert_eq!(fetched.len(), 1 + expected_shards(&expected));
    for (rel, bytes) in &fetched {
        assert!(
            *bytes == std::fs::read(expected.join(rel)).unwrap(),
            "the follower's {rel} differs"
        );
    }
}

/// The pid of `parent`'s child process, if it has one (from /proc/*/stat).
fn child_of(parent: u32) -> Option<u32> {
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|entry| {
        let pid: u32 = entry.file_name().to_str()?.parse().ok()?;
        let stat = std::fs::read_to_string(entry.path().join("stat")).ok()?;
        // pid (comm) state ppid ...
        let ppid: u32 = stat.rsplit_once(')')?.1.split_whitespace().nth(1)?.parse().ok()?;
        (ppid == parent).then_some(pid)
    })
}

fn signal(pid: u32, name: &str) {
    let status = Command::new("kill")
        .arg(format!("-{name}"))
        .arg(pid.to_string())
        .status()
        .unwrap();
    assert!(status.success(), "kill -{name} {pid}");
}

// `khfarm train --data URL` prepares its first stage from the shards the job has finished,
// while it runs: the job's generate process is held (SIGSTOP) with only part of the train
// split listed, and the trainer must read that part before the job may go on. The run then
// equals a run on the finished folder (same data counts, same losses).
#[test]
fn the_burn_trainer_reads_a_job_while_it_runs_and_trains_as_from_the_finished_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("service");
    let server = start(&data, &[]);
    let addr = server.addr.clone();
    let id = submit(&addr, SPEC);
    let deadline = Instant::now() + DEADLINE;
    let generator = loop {
        assert!(Instant::now() < deadline, "no held job\n{}", log_of(&data));
        if let Some(pid) = child_of(server.child.id()) {
            signal(pid, "STOP");
            let doc = get(&addr, &format!("/jobs/{id}/manifest.json")).json();
            assert!(doc.get("live").is_some(), "the job ended before it could be held");
            let train_listed = doc["shards"].as_array().unwrap().iter().any(|s| s["split"] == "train");
            if doc["live"]["state"] == "running" && train_listed {
                break pid;
            }
            signal(pid, "CONT");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let url = format!("http://{addr}/jobs/{id}");
    let cache = tmp.path().join("cache");
    let config = tmp.path().join("small.toml");
    std::fs::write(
        &config,
        "[ae.model]\npoints = 64\n[ae.train]\nbatch = 8\n[seg.model]\npoints = 256\n[seg.train]\nbatch = 4\n",
    )
    .unwrap();
    let train = |data: &str, run: &Path| {
        let mut command = Command::new(khfarm_bin());
        command
            .args(["train", "--data", data, "--out"])
            .arg(run)
            .args(["--stage", "all", "--epochs", "1", "--config"])
            .arg(&config)
            .env("KHFARM_CACHE", &cache)
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        command
    };
    let streamed_run = tmp.path().join("streamed");
    let mut trainer = train(&url, &streamed_run).spawn().unwrap();
    let lines = BufReader::new(trainer.stderr.take().unwrap());
    let (said_tx, said_rx) = std::sync::mpsc::channel::<String>();
    let reader = std::thread::spawn(move || {
        for line in lines.lines().map_while(Result::ok) {
            let _ = said_tx.send(line);
        }
    });
    let mut said = Vec::new();
    loop {
        let line = said_rx
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
            .unwrap_or_else(|_| panic!("the trainer read nothing while the job was held:\n{}", said.join("\n")));
        let read_live = line.contains("while the job runs");
        said.push(line);
        if read_live {
            break;
        }
    }
    signal(generator, "CONT");
    let status = trainer.wait().unwrap();
    reader.join().unwrap();
    said.extend(said_rx.try_iter());
    let said = said.join("\n");
    assert!(status.success(), "train --data {url}:\n{said}");
    assert!(said.contains("done; "), "{said}");
    assert_eq!(get(&addr, &format!("/jobs/{id}")).json()["state"], "done");

    // The same run from the finished folder: the same data and the same losses, stage by stage.
    let folder_run = tmp.path().join("folder");
    let out = data.join("jobs").join(&id).join("out");
    let from_folder = train(out.to_str().unwrap(), &folder_run).output().unwrap();
    assert_success(&from_folder, "train --data (the finished folder)");
    let (streamed, folder) = (
        read_json(&streamed_run.join("config.json")),
        read_json(&folder_run.join("config.json")),
    );
    for (stage, count) in [("ae", "parts"), ("gnn", "graphs"), ("seg", "clouds")] {
        assert!(folder[stage][count].as_u64().unwrap() > 0, "{folder}");
        assert_eq!(streamed[stage][count], folder[stage][count], "{stage} {count}");
    }
    let losses = |run: &Path| -> Vec<(String, String)> {
        std::fs::read_to_string(run.join("metrics.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .map(|l| (l["stage"].to_string(), l["loss"].to_string()))
            .collect()
    };
    assert_eq!(losses(&streamed_run), losses(&folder_run));
}

fn expected_shards(dataset: &Path) -> usize {
    read_json(&dataset.join("manifest.json"))["shards"]
        .as_array()
        .unwrap()
        .len()
}

#[test]
fn hostile_requests_get_their_4xx_and_the_service_keeps_serving() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("service");
    let allowed = tmp.path().join("allowed");
    std::fs::create_dir_all(&allowed).unwrap();
    let token_file = tmp.path().join("token");
    std::fs::write(&token_file, "0123456789abcdef-token\n").unwrap();

    // A non-loopback address without a token is refused before anything listens.
    let open = khfarm(&["serve", "--data-dir", data.to_str().unwrap(), "--listen", "0.0.0.0:0"]);
    assert_eq!(open.status.code(), Some(2), "{}", stderr(&open));
    assert!(stderr(&open).contains("--token-file"), "{}", stderr(&open));

    let server = start(
        &data,
        &[
            "--token-file",
            token_file.to_str().unwrap(),
            "--allow-input",
            allowed.to_str().unwrap(),
            "--max-body-bytes",
            "4096",
            "--log-format",
            "json",
        ],
    );
    let addr = server.addr.as_str();
    let auth = ("Authorization", "Bearer 0123456789abcdef-token");
    let call = |method: &str, target: &str, body: &[u8]| request(addr, method, target, &[auth], body);

    assert_eq!(get(addr, "/jobs").status, 401);
    let wrong = request(
        addr,
        "GET",
        "/jobs",
        &[("Authorization", "Bearer 0123456789abcdef-tokem")],
        b"",
    );
    assert_eq!(wrong.status, 401);
    assert_eq!(wrong.header("www-authenticate"), Some("Bearer"));

    let small = call("POST", "/jobs", b"objects = 2\nposes = 1\npoints = 500\n");
    assert_eq!(small.status, 201, "{}", String::from_utf8_lossy(&small.body));
    let id = small.json()["id"].as_str().unwrap().to_string();

    let cases: Vec<(&str, String, Vec<u8>, u16, &str)> = vec![
        ("POST", "/jobs".into(), vec![b'#'; 10_000], 413, ""),
        ("POST", "/jobs".into(), b"poses = \n".to_vec(), 400, "invalid job spec"),
        ("POST", "/jobs".into(), b"posess = 3\n".to_vec(), 400, "posess"),
        ("POST", "/jobs".into(), b"{\"poses\": ".to_vec(), 400, "invalid JSON"),
        ("POST", "/jobs".into(), b"{\"poses\": 0}".to_vec(), 400, "--poses"),
        (
            "POST",
            "/jobs".into(),
            format!("input = [\"{}\"]\n", tmp.path().display()).into_bytes(),
            403,
            "--allow-input",
        ),
        (
            "POST",
            "/jobs".into(),
            format!("input = [\"{}/..\"]\n", allowed.display()).into_bytes(),
            403,
            "--allow-input",
        ),
        (
            "POST",
            "/jobs".into(),
            b"objects = 100000\n".to_vec(),
            422,
            "--max-job-samples",
        ),
        ("GET", "/jobs/job-999999".into(), vec![], 404, "no job"),
        ("GET", "/jobs/..%2f..%2fetc".into(), vec![], 404, ""),
        ("DELETE", "/jobs/job-999999".into(), vec![], 404, "no job"),
        (
            "GET",
            format!("/jobs/{id}/files/../../../serve.lock"),
            vec![],
            400,
            "inside",
        ),
        (
            "GET",
            format!("/jobs/{id}/files/%2e%2e/job.json"),
            vec![],
            400,
            "inside",
        ),
        (
            "GET",
            format!("/jobs/{id}/files/spec.toml"),
            vec![],
            404,
            "not a finished file",
        ),
        (
            "GET",
            format!("/jobs/{id}/files/train/missing.mcap"),
            vec![],
            404,
            "not a finished file",
        ),
        ("GET", "/nowhere".into(), vec![], 404, "no such endpoint"),
    ];
    for (method, target, body, want, says) in cases {
        let r = call(method, &target, &body);
        let text = String::from_utf8_lossy(&r.body).into_owned();
        assert_eq!(r.status, want, "{method} {target}: {text}");
        assert!(text.contains(says), "{method} {target}: {text} should say {says:?}");
        assert_eq!(
            call("GET", "/healthz", b"").status,
            200,
            "still serving after {method} {target}"
        );
    }

    // Cancel: a queued job at once, a finished one is a conflict.
    let big = call("POST", "/jobs", SPEC.as_bytes());
    assert_eq!(big.status, 201);
    let big = big.json()["id"].as_str().unwrap().to_string();
    let cancelled = call("DELETE", &format!("/jobs/{big}"), b"");
    assert_eq!(cancelled.status, 200, "{}", String::from_utf8_lossy(&cancelled.body));
    wait_for("the cancel", || {
        call("GET", &format!("/jobs/{big}"), b"").json()["state"] == "cancelled"
    });
    wait_for("the small job", || {
        call("GET", &format!("/jobs/{id}"), b"").json()["state"] == "done"
    });
    assert_eq!(call("DELETE", &format!("/jobs/{id}"), b"").status, 409);
    let listed = call("GET", "/jobs", b"").json();
    let states: Vec<&str> = listed["jobs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| j["state"].as_str().unwrap())
        .collect();
    assert_eq!(states, ["done", "cancelled"]);
    drop(server);

    // `--log-format json`: every line one JSON object; each request with its status.
    let log = std::fs::read_to_string(data.with_extension("log")).unwrap();
    let lines: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not a JSON log line ({e}): {l}")))
        .collect();
    let requests: Vec<&serde_json::Value> = lines.iter().filter(|l| l["message"] == "request").collect();
    assert!(
        requests
            .iter()
            .any(|l| l["status"] == 401 && l["path"] == "/jobs" && l["method"] == "GET"),
        "{log}"
    );
    assert!(
        requests
            .iter()
            .all(|l| l["level"] == "INFO" && l["latency_ms"].is_f64()),
        "{log}"
    );
    assert!(
        lines.iter().any(|l| l["message"] == "job cancelled" && l["job"] == big),
        "{log}"
    );
}

fn rss_kib(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        })
        .unwrap_or(0)
}

#[test]
fn thirty_two_readers_and_four_queued_jobs_get_every_shard_with_memory_flat() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("service");
    let server = start(&data, &[]);
    let addr = server.addr.clone();
    let ids: Vec<String> = (0..4)
        .map(|j| {
            submit(
                &addr,
                &format!("objects = 4\nposes = 2\npoints = 1000\nshard_samples = 2\nseed = {j}\n"),
            )
        })
        .collect();
    let queued = get(&addr, "/metrics").body;
    assert!(String::from_utf8_lossy(&queued).contains("khfarm_queue_depth 3"));
    let rss_start = rss_kib(server.child.id());
    let readers: Vec<_> = (0..32)
        .map(|r| {
            let (addr, id) = (addr.clone(), ids[r % ids.len()].clone());
            std::thread::spawn(move || {
                let started = Instant::now();
                let mut got: Vec<(String, String)> = Vec::new();
                loop {
                    assert!(started.elapsed() < DEADLINE, "reader {r} timed out");
                    let doc = get(&addr, &format!("/jobs/{id}/manifest.json")).json();
                    for s in doc["shards"].as_array().unwrap() {
                        let path = s["path"].as_str().unwrap().to_string();
                        if got.iter().any(|(p, _)| *p == path) {
                            continue;
                        }
                        let f = get(&addr, &format!("/jobs/{id}/files/{path}"));
                        assert_eq!(f.status, 200);
                        got.push((path, sha256_hex(&f.body)));
                    }
                    if doc.get("live").is_none() {
                        return (id, got, doc);
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
            })
        })
        .collect();
    let mut rss_peak = rss_start;
    while readers.iter().any(|t| !t.is_finished()) {
        rss_peak = rss_peak.max(rss_kib(server.child.id()));
        std::thread::sleep(Duration::from_millis(20));
    }
    for reader in readers {
        let (id, got, doc) = reader.join().unwrap();
        let listed: Vec<(String, String)> = doc["shards"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| (s["path"].as_str().unwrap().into(), s["sha256"].as_str().unwrap().into()))
            .collect();
        let mut got = got;
        got.sort();
        let mut listed = listed;
        listed.sort();
        assert_eq!(got, listed, "a reader of {id} missed or mangled a shard");
    }
    // 32 readers cost buffers, not shards: the server never holds a file in memory.
    assert!(
        rss_peak < rss_start + 64 * 1024,
        "server RSS grew from {rss_start} KiB to {rss_peak} KiB under load"
    );
    drop(server);
}
