use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn khfarm_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_khfarm"))
}

pub fn khfarm(args: &[&str]) -> Output {
    Command::new(khfarm_bin()).args(args).output().expect("khfarm runs")
}

pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `../shared/data`, or None (with a note) where this workplace's reference data is absent.
pub fn shared_data() -> Option<PathBuf> {
    let p = repo_root().join("../shared/data");
    if p.join("partnet-mobility").is_dir() {
        Some(p.canonicalize().unwrap())
    } else {
        eprintln!("SKIP: ../shared/data is absent; this test needs the workplace's real objects");
        None
    }
}

/// True when the Python oracle packages are importable; false (with a note) when they are
/// missing, unless KHFARM_REQUIRE_ORACLES is set (scripts/test sets it): then that is a failure.
pub fn python_oracles_ready() -> bool {
    let probe = Command::new("python3")
        .args([
            "-c",
            "import yourdfpy, trimesh, mcap, mcap_protobuf, numpy, scipy, OpenEXR, PIL",
        ])
        .output();
    let ok = probe.as_ref().map(|o| o.status.success()).unwrap_or(false);
    if !ok {
        if std::env::var_os("KHFARM_REQUIRE_ORACLES").is_some() {
            panic!("the Python oracles (yourdfpy, trimesh, mcap, mcap-protobuf-support, numpy, scipy, OpenEXR, Pillow) are not installed; scripts/test installs them");
        }
        eprintln!("SKIP: Python oracle packages missing (run ./scripts/test to install them)");
    }
    ok
}

/// Runs a Python oracle script; None when its packages are missing (`python_oracles_ready`).
pub fn python_oracle(script: &str, args: &[&str]) -> Option<Output> {
    if !python_oracles_ready() {
        return None;
    }
    let out = Command::new("python3")
        .arg(repo_root().join(script))
        .args(args)
        .output()
        .expect("python3 runs");
    Some(out)
}

pub fn assert_success(out: &Output, what: &str) {
    assert!(
        out.status.success(),
        "{what} failed with {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

pub fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Every line of a JSON-lines file (`eval --dump-predictions`).
pub fn read_jsonl(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
        .collect()
}

/// Asserts that two dataset folders hold the same files with the same bytes.
pub fn assert_same_tree(expected: &Path, got: &Path, what: &str) {
    let (a, b) = (tree_bytes(expected), tree_bytes(got));
    let names = |t: &[(String, Vec<u8>)]| t.iter().map(|(p, _)| p.clone()).collect::<Vec<_>>();
    assert_eq!(names(&a), names(&b), "{what}: different files");
    for ((p, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{what}: {p} differs");
    }
}

/// Every file under `dir`, relative path to bytes, sorted.
pub fn tree_bytes(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(dir).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

/// Copies the folder `from` to `to`, files and subfolders, one file at a time.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// True when the scan in `dir` was rendered by wgpu. When it fell back to the ray caster, the
/// test is skipped with a note, or fails if KHFARM_REQUIRE_GPU is set (scripts/test sets it).
pub fn rendered_by_wgpu(dir: &Path) -> bool {
    let renderer = read_json(&dir.join("scan.json"))["renderer"]
        .as_str()
        .unwrap_or("")
        .to_string();
    if renderer.starts_with("wgpu") {
        return true;
    }
    if std::env::var_os("KHFARM_REQUIRE_GPU").is_some() {
        panic!("KHFARM_REQUIRE_GPU is set but the scan used {renderer}");
    }
    eprintln!("SKIP: no Vulkan adapter, the scan used {renderer}");
    false
}

/// `train --stage all --epochs 1` from `data` into `run` with small networks and batches (a
/// config file written into `dir`; `gnn_train` adds lines to its `[gnn.train]` table).
pub fn train_small(
    data: &std::path::Path,
    run: &std::path::Path,
    dir: &std::path::Path,
    gnn_train: &str,
) -> std::process::Output {
    train_small_from(data, run, dir, gnn_train, None)
}

/// `train_small`, every stage started from the trained stages of `init_from` (`--init-from`).
pub fn train_small_from(
    data: &std::path::Path,
    run: &std::path::Path,
    dir: &std::path::Path,
    gnn_train: &str,
    init_from: Option<&std::path::Path>,
) -> std::process::Output {
    let config = dir.join("small.toml");
    std::fs::write(
        &config,
        format!(
            "[ae.model]\npoints = 64\n[ae.train]\nbatch = 4\n[gnn.train]\nbatch = 4\n{gnn_train}\
             [seg.model]\npoints = 256\n[seg.train]\nbatch = 4\n"
        ),
    )
    .unwrap();
    let mut args = vec![
        "train",
        "--data",
        data.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--stage",
        "all",
        "--epochs",
        "1",
        "--config",
        config.to_str().unwrap(),
    ];
    if let Some(from) = init_from {
        args.extend(["--init-from", from.to_str().unwrap()]);
    }
    khfarm(&args)
}
