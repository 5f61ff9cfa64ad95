//! The farm: work units that survive SIGKILL (`--resume`), `verify`, shards across processes
//! (`--shard-index`/`--shard-count`, Slurm and Kubernetes environments) and `merge`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::util::*;

/// A catalog job small enough to run in a second or two, with units of two objects.
fn job_args(cache: &Path) -> Vec<String> {
    [
        "--objects",
        "10",
        "--poses",
        "4",
        "--points",
        "600",
        "--shard-samples",
        "8",
        "--threads",
        "2",
        "--cache",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([cache.display().to_string()])
    .collect()
}

fn generate_cmd(out: &Path, cache: &Path, extra: &[&str]) -> Command {
    let mut cmd = Command::new(khfarm_bin());
    cmd.arg("generate")
        .arg("--out")
        .arg(out)
        .args(job_args(cache))
        .args(extra);
    cmd.env_remove("JOB_COMPLETION_INDEX").env_remove("SLURM_ARRAY_TASK_ID");
    cmd
}

fn run(mut cmd: Command) -> std::process::Output {
    cmd.output().expect("khfarm runs")
}

fn unit_records(out: &Path) -> usize {
    std::fs::read_dir(out.join("units"))
        .map(|d| {
            d.flatten()
                .filter(|e| e.file_name().to_string_lossy().ends_with(".json"))
                .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
                .count()
        })
        .unwrap_or(0)
}

fn has_tmp_shard(out: &Path) -> bool {
    ["train", "test"].iter().any(|s| {
        std::fs::read_dir(out.join(s))
            .map(|d| d.flatten().any(|e| e.file_name().to_string_lossy().ends_with(".tmp")))
            .unwrap_or(false)
    })
}

/// Starts the job, SIGKILLs it once `ready` holds (or lets it finish when it never does within
/// the job), and says whether the kill landed before the job ended.
fn kill_when(out: &Path, cache: &Path, ready: impl Fn(&Path) -> bool) -> bool {
    let mut child = generate_cmd(out, cache, &[])
        .stderr(Stdio::null())
        .spawn()
        .expect("khfarm starts");
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        if ready(out) {
            child.kill().unwrap(); // SIGKILL on unix
            child.wait().unwrap();
            return true;
        }
        assert!(
            Instant::now() < deadline,
            "the job neither finished nor reached the kill point"
        );
        std::thread::sleep(Duration::from_micros(300));
    }
}

// SIGKILL during sampling (plan written, no unit finished), after some units, and while a shard
// is being written; then `--resume` gives the same bytes as an uninterrupted run, plan and unit
// records included. Crash states that a kill reaches only by chance are made by hand: a shard
// written and renamed whose record is missing, a record whose shard was truncated, every unit
// done but no manifest.
#[test]
fn resume_after_sigkill_gives_the_uninterrupted_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let reference = tmp.path().join("reference");
    let out = run(generate_cmd(&reference, &cache, &[]));
    assert_success(&out, "uninterrupted generate");
    assert!(unit_records(&reference) >= 5, "the job has several units");
    let plan = read_json(&reference.join("plan.json"));
    assert_eq!(plan["units"].as_array().unwrap().len(), unit_records(&reference));

    type Ready = Box<dyn Fn(&Path) -> bool>;
    let points: Vec<(&str, Ready)> = vec![
        ("during sampling", Box::new(|o: &Path| o.join("plan.json").exists())),
        ("after two units", Box::new(|o: &Path| unit_records(o) >= 2)),
        ("mid-shard-write", Box::new(has_tmp_shard)),
    ];
    let mut landed = 0;
    for (i, (what, ready)) in points.into_iter().enumerate() {
        let dir = tmp.path().join(format!("killed-{i}"));
        if kill_when(&dir, &cache, ready) {
            landed += 1;
            assert!(
                !dir.join("manifest.json").exists(),
                "{what}: no manifest before every unit ran"
            );
        }
        let out = run(generate_cmd(&dir, &cache, &["--resume"]));
        assert_success(&out, &format!("resume after a kill {what}"));
        assert_same_tree(&reference, &dir, &format!("resumed after a kill {what}"));
    }
    assert!(landed >= 2, "at least two kills landed before the job ended ({landed})");

    // By hand: copy the finished output, then damage it as a crash would leave it.
    let copy = |name: &str| -> PathBuf {
        let dir = tmp.path().join(name);
        for (rel, bytes) in tree_bytes(&reference) {
            let p = dir.join(rel);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, bytes).unwrap();
        }
        dir
    };
    let record = |dir: &Path, unit: &str| dir.join("units").join(format!("{unit}.json"));
    // Shard renamed, record not yet written (and no manifest).
    let a = copy("no-record");
    std::fs::remove_file(record(&a, "train-00001")).unwrap();
    std::fs::remove_file(a.join("manifest.json")).unwrap();
    // A record whose shard lost its tail, with a temporary file beside it.
    let b = copy("truncated");
    let shard = b.join("train/shard-00002.mcap");
    let bytes = std::fs::read(&shard).unwrap();
    std::fs::write(&shard, &bytes[..bytes.len() / 2]).unwrap();
    std::fs::write(b.join("train/.shard-00003.mcap.tmp"), &bytes[..100]).unwrap();
    std::fs::remove_file(b.join("manifest.json")).unwrap();
    // Between the last record and the manifest.
    let c = copy("no-manifest");
    std::fs::remove_file(c.join("manifest.json")).unwrap();
    for (dir, what) in [
        (a, "a missing record"),
        (b, "a truncated shard"),
        (c, "a missing manifest"),
    ] {
        let out = run(generate_cmd(&dir, &cache, &["--resume"]));
        assert_success(&out, &format!("resume after {what}"));
        assert_same_tree(&reference, &dir, &format!("resumed after {what}"));
    }
}

// A duplicate task beside a live one (a Kubernetes pod restarted on another node while the
// first still runs, a `--resume` started by hand next to a running job): both write the same
// units into one folder at once. Each writes its own temporaries, the sweep of the one that
// finishes first leaves the other's live temporaries alone, and both end with the
// uninterrupted bytes.
#[test]
fn a_duplicate_task_beside_a_live_one_ends_with_the_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let reference = tmp.path().join("reference");
    assert_success(&run(generate_cmd(&reference, &cache, &[])), "uninterrupted generate");
    let units = unit_records(&reference);
    let mut overlapped = 0;
    for round in 0..3 {
        let dir = tmp.path().join(format!("twice-{round}"));
        let first = generate_cmd(&dir, &cache, &[])
            .stderr(Stdio::piped())
            .spawn()
            .expect("khfarm starts");
        let deadline = Instant::now() + Duration::from_secs(120);
        while !has_tmp_shard(&dir) && !dir.join("manifest.json").exists() {
            assert!(Instant::now() < deadline, "the first task never wrote a shard");
            std::thread::sleep(Duration::from_micros(300));
        }
        let second = run(generate_cmd(&dir, &cache, &["--resume"]));
        let first = first.wait_with_output().unwrap();
        assert_success(&first, "the first task");
        assert_success(&second, "the duplicate task");
        let finished_before = stderr(&second)
            .lines()
            .find_map(|l| {
                let counts = l.strip_prefix("khfarm: resuming ")?.rsplit(": ").next()?;
                counts.split(" of ").next()?.parse::<usize>().ok()
            })
            .expect("the resume says how many units it found finished");
        if finished_before < units {
            overlapped += 1;
        }
        assert_same_tree(&reference, &dir, &format!("round {round}: two tasks at once"));
        assert_success(&khfarm(&["verify", dir.to_str().unwrap()]), "verify");
    }
    assert!(
        overlapped >= 1,
        "the duplicate started before the first task had finished"
    );
}

// A resume with another setting, or with nothing to resume, is refused in one line, exit 2.
#[test]
fn resume_refuses_another_configuration() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let dir = tmp.path().join("d");
    assert_success(&run(generate_cmd(&dir, &cache, &[])), "generate");
    let manifest = std::fs::read(dir.join("manifest.json")).unwrap();
    let out = run(generate_cmd(&dir, &cache, &["--resume", "--min-part-points", "40"]));
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("setting 'min_part_points' was 50") && err.contains("40"),
        "{err}"
    );
    assert_eq!(err.lines().filter(|l| l.contains("error")).count(), 1, "{err}");
    assert_eq!(
        std::fs::read(dir.join("manifest.json")).unwrap(),
        manifest,
        "nothing touched"
    );
    let out = run(generate_cmd(&tmp.path().join("empty"), &cache, &["--resume"]));
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("nothing to resume"), "{}", stderr(&out));
}

// verify passes a good dataset and catches a flipped byte, a truncated shard, a shard the
// manifest does not list and a manifest entry without its file, naming the file each time.
#[test]
fn verify_catches_damage_and_names_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let good = tmp.path().join("good");
    assert_success(&run(generate_cmd(&good, &cache, &[])), "generate");
    let verify = |dir: &Path| khfarm(&["verify", dir.to_str().unwrap()]);
    let out = verify(&good);
    assert_success(&out, "verify of a fresh dataset");
    assert!(stderr(&out).contains("0 problems"), "{}", stderr(&out));

    let damaged = |name: &str, damage: &dyn Fn(&Path)| -> String {
        let dir = tmp.path().join(name);
        for (rel, bytes) in tree_bytes(&good) {
            let p = dir.join(rel);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, bytes).unwrap();
        }
        damage(&dir);
        let out = verify(&dir);
        assert_eq!(out.status.code(), Some(1), "{name}: {}", stderr(&out));
        stderr(&out)
    };
    let shard = "train/shard-00001.mcap";
    let err = damaged("flipped", &|d| {
        let p = d.join(shard);
        let mut b = std::fs::read(&p).unwrap();
        let mid = b.len() / 2;
        b[mid] ^= 0x01;
        std::fs::write(p, b).unwrap();
    });
    assert!(err.contains(shard) && err.contains("sha256"), "{err}");
    let err = damaged("truncated", &|d| {
        let p = d.join(shard);
        let b = std::fs::read(&p).unwrap();
        std::fs::write(p, &b[..b.len() - 10]).unwrap();
    });
    assert!(err.contains(shard) && err.contains("bytes"), "{err}");
    let err = damaged("unlisted", &|d| {
        std::fs::copy(d.join(shard), d.join("train/shard-00099.mcap")).unwrap();
    });
    assert!(
        err.contains("train/shard-00099.mcap") && err.contains("does not list"),
        "{err}"
    );
    let err = damaged("missing", &|d| std::fs::remove_file(d.join(shard)).unwrap());
    assert!(err.contains(shard) && err.contains("cannot be read"), "{err}");
}

// Three processes side by side, each with its share of the units, then `merge`: the same
// bytes as one process, and the merged folder verifies. Slurm's and Kubernetes' environments
// select the same shares; bad shard settings and parts of different jobs are usage errors.
#[test]
fn three_shards_merge_into_the_single_process_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let reference = tmp.path().join("reference");
    assert_success(
        &run(generate_cmd(&reference, &tmp.path().join("cache"), &[])),
        "single process",
    );
    let parts: Vec<PathBuf> = (0..3).map(|i| tmp.path().join(format!("part-{i}"))).collect();
    let children: Vec<_> = parts
        .iter()
        .enumerate()
        .map(|(i, p)| {
            // Each process its own catalog cache: they run at the same time.
            let mut cmd = generate_cmd(p, &tmp.path().join(format!("cache-{i}")), &[]);
            cmd.args(["--shard-index", &i.to_string(), "--shard-count", "3"]);
            cmd.stderr(Stdio::piped()).spawn().unwrap()
        })
        .collect();
    let mut units = 0;
    for (child, p) in children.into_iter().zip(&parts) {
        let out = child.wait_with_output().unwrap();
        assert_success(&out, "a shard");
        assert!(stderr(&out).contains("of 3"), "{}", stderr(&out));
        assert!(!p.join("manifest.json").exists(), "a part alone is not a dataset");
        units += unit_records(p);
    }
    assert_eq!(units, unit_records(&reference), "every unit ran exactly once");
    let merged = tmp.path().join("merged");
    let mut args = vec!["merge".to_string(), merged.display().to_string()];
    args.extend(parts.iter().map(|p| p.display().to_string()));
    let out = run({
        let mut c = Command::new(khfarm_bin());
        c.args(&args);
        c
    });
    assert_success(&out, "merge");
    assert_same_tree(&reference, &merged, "merged");
    assert_success(&khfarm(&["verify", merged.to_str().unwrap()]), "verify merged");

    // Slurm array task 1 of 3 (ids 5..7) runs what --shard-index 1 ran.
    let slurm = tmp.path().join("slurm");
    let mut cmd = generate_cmd(&slurm, &tmp.path().join("cache"), &[]);
    cmd.env("SLURM_ARRAY_TASK_ID", "6")
        .env("SLURM_ARRAY_TASK_MIN", "5")
        .env("SLURM_ARRAY_TASK_COUNT", "3");
    let out = run(cmd);
    assert_success(&out, "slurm task");
    assert!(stderr(&out).contains("shard 1 of 3"), "{}", stderr(&out));
    assert_same_tree(&parts[1].join("units"), &slurm.join("units"), "slurm task 1");
    let mut cmd = generate_cmd(&tmp.path().join("k8s"), &tmp.path().join("cache"), &[]);
    cmd.env("JOB_COMPLETION_INDEX", "2");
    let out = run(cmd);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("--shard-count"), "{}", stderr(&out));
    let mut cmd = generate_cmd(
        &tmp.path().join("k8s"),
        &tmp.path().join("cache"),
        &["--shard-count", "3"],
    );
    cmd.env("JOB_COMPLETION_INDEX", "2");
    let out = run(cmd);
    assert_success(&out, "kubernetes index 2");
    assert_same_tree(&parts[2].join("units"), &tmp.path().join("k8s/units"), "k8s index 2");

    let out = run(generate_cmd(
        &tmp.path().join("x"),
        &tmp.path().join("cache"),
        &["--shard-index", "3", "--shard-count", "3"],
    ));
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("not below the shard count"), "{}", stderr(&out));

    let other = tmp.path().join("other");
    let out = run(generate_cmd(
        &other,
        &tmp.path().join("cache"),
        &["--seed", "3", "--shard-index", "0", "--shard-count", "3"],
    ));
    assert_success(&out, "another job's shard");
    let out = khfarm(&[
        "merge",
        tmp.path().join("m2").to_str().unwrap(),
        parts[0].to_str().unwrap(),
        other.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("different jobs") && stderr(&out).contains("'seed'"),
        "{}",
        stderr(&out)
    );
}

// A URL is never taken for a folder: a bucket without credentials, a URL without a bucket or
// with an unknown scheme is refused in one line (exit 2) and no folder named after the URL
// appears; file:// URLs are local folders. (tests/store.rs writes to a real S3 server.)
#[test]
fn urls_are_not_folders() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    for url in [
        "s3://bucket/ds",
        "gs://bucket/ds",
        "az://container/ds",
        "ftp://host/ds",
        "s3:///ds",
        "https://host/ds",
    ] {
        let mut cmd = generate_cmd(Path::new(url), &cache, &[]);
        cmd.current_dir(tmp.path()).env("KHFARM_CACHE", tmp.path().join("kc"));
        for key in [
            "AWS_ACCESS_KEY_ID",
            "AWS_WEB_IDENTITY_TOKEN_FILE",
            "AWS_CONTAINER_CREDENTIALS_RELATIVE_URI",
            "AWS_CONTAINER_CREDENTIALS_FULL_URI",
            "AWS_SKIP_SIGNATURE",
            "AWS_IMDS_CREDENTIALS",
            "GOOGLE_SERVICE_ACCOUNT",
            "GOOGLE_SERVICE_ACCOUNT_PATH",
            "GOOGLE_SERVICE_ACCOUNT_KEY",
            "GOOGLE_APPLICATION_CREDENTIALS",
            "GOOGLE_SKIP_SIGNATURE",
            "AZURE_STORAGE_ACCOUNT_NAME",
            "AZURE_STORAGE_USE_EMULATOR",
        ] {
            cmd.env_remove(key);
        }
        let out = run(cmd);
        assert_eq!(out.status.code(), Some(2), "{url}: {}", stderr(&out));
        assert!(stderr(&out).contains(url), "{}", stderr(&out));
        assert_eq!(stderr(&out).trim().lines().count(), 1, "{}", stderr(&out));
    }
    assert!(!tmp.path().join("s3:").exists() && !tmp.path().join("gs:").exists());
    assert!(!tmp.path().join("kc").exists(), "nothing staged for a refused URL");
    let local = tmp.path().join("local");
    let url = format!("file://{}", local.display());
    assert_success(&run(generate_cmd(Path::new(&url), &cache, &[])), "file:// URL");
    assert!(local.join("manifest.json").exists());
}

/// The job the deploy files' tests run: the same small catalog job as above, as a job file.
fn write_job_file(dir: &Path) -> PathBuf {
    let job = dir.join("job.toml");
    std::fs::write(&job, "objects = 10\nposes = 4\npoints = 600\nshard_samples = 8\n").unwrap();
    job
}

fn merge_and_compare(parts: &[PathBuf], reference: &Path, merged: &Path, what: &str) {
    let mut args = vec!["merge".to_string(), merged.display().to_string()];
    args.extend(parts.iter().map(|p| p.display().to_string()));
    let out = Command::new(khfarm_bin()).args(&args).output().unwrap();
    assert_success(&out, &format!("merge of the {what} parts"));
    assert_same_tree(reference, merged, what);
}

/// PATH with the khfarm under test first, as the deploy files call `khfarm`.
fn path_with_khfarm() -> String {
    format!(
        "{}:{}",
        khfarm_bin().parent().unwrap().display(),
        std::env::var("PATH").unwrap_or_default()
    )
}

// The shipped Kubernetes Indexed Job and Slurm array run here as their schedulers would run
// them: the Job's container command (parsed from the YAML) once per completion index with
// JOB_COMPLETION_INDEX, the sbatch script once per array task with Slurm's variables. Their
// parts merge into the single-process output of the same job.
#[test]
fn deploy_files_run_the_commands_tested_here() {
    let tmp = tempfile::tempdir().unwrap();
    let job = write_job_file(tmp.path());
    let reference = tmp.path().join("reference");
    let out = khfarm(&[
        "generate",
        "--job",
        job.to_str().unwrap(),
        "--out",
        reference.to_str().unwrap(),
        "--cache",
        tmp.path().join("cache").to_str().unwrap(),
    ]);
    assert_success(&out, "single process");

    let yaml = repo_root().join("deploy/kubernetes/generate-indexed-job.yaml");
    let parsed = Command::new("python3")
        .args([
            "-c",
            "import json, sys, yaml; print(json.dumps(yaml.safe_load(open(sys.argv[1]))))",
            yaml.to_str().unwrap(),
        ])
        .output()
        .expect("python3 runs");
    assert_success(&parsed, "PyYAML reads the Job");
    let spec: serde_json::Value = serde_json::from_slice(&parsed.stdout).unwrap();
    assert_eq!(spec["kind"], "Job");
    assert_eq!(spec["spec"]["completionMode"], "Indexed");
    let completions = spec["spec"]["completions"].as_u64().unwrap() as usize;
    let container = &spec["spec"]["template"]["spec"]["containers"][0];
    assert_eq!(container["command"], serde_json::json!(["/bin/sh", "-c"]));
    let script = container["args"][0].as_str().unwrap().to_string();
    assert!(
        script.contains(&format!("--shard-count {completions}")),
        "the shard count is the Job's completions: {script}"
    );
    let data = tmp.path().join("k8s");
    let script = script
        .replace("/jobs/job.toml", job.to_str().unwrap())
        .replace("/data/", &format!("{}/", data.display()))
        .replace("/tmp/urdf_cache", tmp.path().join("k8s-cache").to_str().unwrap());
    for index in 0..completions {
        let out = Command::new("/bin/sh")
            .args(["-c", &script])
            .env("PATH", path_with_khfarm())
            .env("JOB_COMPLETION_INDEX", index.to_string())
            .env_remove("SLURM_ARRAY_TASK_ID")
            .output()
            .unwrap();
        assert_success(&out, &format!("the Job's pod {index}"));
    }
    // A retried pod finds its part and resumes it.
    let out = Command::new("/bin/sh")
        .args(["-c", &script])
        .env("PATH", path_with_khfarm())
        .env("JOB_COMPLETION_INDEX", "1")
        .output()
        .unwrap();
    assert_success(&out, "a retried pod");
    assert!(stderr(&out).contains("resuming"), "{}", stderr(&out));
    let parts: Vec<PathBuf> = (0..completions).map(|i| data.join(format!("part-{i}"))).collect();
    merge_and_compare(&parts, &reference, &tmp.path().join("k8s-merged"), "Kubernetes");

    let sbatch = repo_root().join("deploy/slurm/generate.sbatch");
    let text = std::fs::read_to_string(&sbatch).unwrap();
    let array = text
        .lines()
        .find_map(|l| l.strip_prefix("#SBATCH --array="))
        .expect("an array job");
    let (lo, hi) = array.split_once('-').unwrap();
    let (lo, hi): (usize, usize) = (lo.parse().unwrap(), hi.parse().unwrap());
    let work = tmp.path().join("slurm");
    std::fs::create_dir_all(&work).unwrap();
    for task in lo..=hi {
        let out = Command::new("bash")
            .arg(&sbatch)
            .current_dir(&work)
            .env("PATH", path_with_khfarm())
            .env("JOB", &job)
            .env("TMPDIR", tmp.path())
            .env("SLURM_ARRAY_TASK_ID", task.to_string())
            .env("SLURM_ARRAY_TASK_MIN", lo.to_string())
            .env("SLURM_ARRAY_TASK_COUNT", (hi - lo + 1).to_string())
            .env("SLURM_CPUS_PER_TASK", "2")
            .env_remove("JOB_COMPLETION_INDEX")
            .output()
            .unwrap();
        assert_success(&out, &format!("array task {task}"));
    }
    let parts: Vec<PathBuf> = (lo..=hi).map(|i| work.join(format!("part-{i}"))).collect();
    merge_and_compare(&parts, &reference, &tmp.path().join("slurm-merged"), "Slurm");
}

// A full disk ends the job with a clear one-line error (exit 1) and no manifest; once there is
// space again, --resume completes it to the uninterrupted bytes. The disk is a small tmpfs
// (needs root, as on the CI machine; elsewhere the test says it skipped).
#[test]
fn a_full_disk_is_an_error_and_resumes_once_there_is_space() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let reference = tmp.path().join("reference");
    assert_success(&run(generate_cmd(&reference, &cache, &[])), "uninterrupted generate");
    let bytes: usize = tree_bytes(&reference).iter().map(|(_, b)| b.len()).sum();
    let disk = tmp.path().join("disk");
    std::fs::create_dir_all(&disk).unwrap();
    let mount = |opts: &str| {
        Command::new("mount")
            .args(["-t", "tmpfs", "-o", opts, "tmpfs", disk.to_str().unwrap()])
            .output()
    };
    let size = format!("size={}k", (bytes / 2).div_ceil(4096) * 4);
    match mount(&size) {
        Ok(o) if o.status.success() => {}
        other => {
            let root = Command::new("id")
                .arg("-u")
                .output()
                .map(|o| o.stdout == b"0\n")
                .unwrap_or(false);
            assert!(!root, "running as root but cannot mount a tmpfs: {other:?}");
            eprintln!("SKIP: cannot mount a tmpfs without root");
            return;
        }
    }
    struct Unmount<'a>(&'a Path);
    impl Drop for Unmount<'_> {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(self.0).output();
        }
    }
    let _unmount = Unmount(&disk);
    let out_dir = disk.join("ds");
    let out = run(generate_cmd(&out_dir, &cache, &[]));
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    let line = err.lines().find(|l| l.contains("error")).unwrap_or_default();
    assert!(
        line.contains("No space left on device") && line.contains(disk.to_str().unwrap()),
        "{err}"
    );
    assert!(!out_dir.join("manifest.json").exists());
    let remount = Command::new("mount")
        .args(["-o", "remount,size=64m", disk.to_str().unwrap()])
        .output()
        .unwrap();
    assert_success(&remount, "remount with space");
    let out = run(generate_cmd(&out_dir, &cache, &["--resume"]));
    assert_success(&out, "resume once there is space");
    assert_same_tree(&reference, &out_dir, "resumed after a full disk");
}

// examples/torch_dataset.py splits shards over ranks and DataLoader workers so that every
// sample comes once per epoch (checked with numpy and the MCAP packages, no torch).
#[test]
fn torch_dataset_yields_each_sample_once_per_epoch() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("d");
    assert_success(&run(generate_cmd(&dir, &tmp.path().join("cache"), &[])), "generate");
    let Some(out) = python_oracle("tests/oracle/torch_split.py", &[dir.to_str().unwrap()]) else {
        return;
    };
    assert_success(&out, "torch_split.py");
}
