//! `khfarm scan` and `generate --noisy` at the process boundary.

use std::path::Path;

use crate::util::*;

const CUBE: &str =
    r#"<robot name="cube"><link name="base"><visual><geometry><box size="1 1 1"/></geometry></visual></link></robot>"#;

fn scan(urdf: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["scan", urdf.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    khfarm(&args)
}

// EXR round trip: a unit cube's face seen straight on from 3 m reads 2.5 m in the PyPI OpenEXR
// package; part PNG, depth EXR and fused PLY agree (tests/oracle/scan_files.py), for both
// renderers and every --depth-compression.
#[test]
fn scan_files_read_back_with_openexr_pillow_and_numpy() {
    let tmp = tempfile::tempdir().unwrap();
    let urdf = tmp.path().join("cube.urdf");
    std::fs::write(&urdf, CUBE).unwrap();
    let runs = [
        ("raycast", "zip"),
        ("wgpu", "zip"),
        ("raycast", "zip1"),
        ("raycast", "rle"),
        ("raycast", "none"),
    ];
    for (renderer, compression) in runs {
        let out = tmp.path().join(format!("{renderer}-{compression}"));
        let run = scan(
            &urdf,
            &out,
            &[
                "--eye",
                "0,-3,0",
                "--target",
                "0,0,0",
                "--sensor",
                "none",
                "--renderer",
                renderer,
                "--points",
                "2000",
                "--depth-compression",
                compression,
            ],
        );
        assert_success(&run, "scan");
        if renderer == "wgpu" && !rendered_by_wgpu(&out) {
            continue;
        }
        let Some(check) = python_oracle("tests/oracle/scan_files.py", &["check", out.to_str().unwrap(), "2.5"]) else {
            return;
        };
        assert_success(&check, "scan_files.py check");
    }
    // Each choice is the file's own: raw depth is the largest, ZIP over 16 lines the smallest.
    let size = |run: &str| {
        std::fs::metadata(tmp.path().join(run).join("view_00_depth.exr"))
            .unwrap()
            .len()
    };
    assert!(size("raycast-none") > size("raycast-rle"), "rle not smaller than none");
    assert!(size("raycast-rle") > size("raycast-zip1"), "zip1 not smaller than rle");
    assert!(size("raycast-zip1") > size("raycast-zip"), "zip not smaller than zip1");
}

// The wgpu renderer against the exact ray caster on every real object: clean depth within 1 mm
// on at least 99% of the pixels both see, same part ids there.
#[test]
fn wgpu_depth_matches_raycast_on_real_objects() {
    let Some(data) = shared_data() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let mut objects: Vec<_> = std::fs::read_dir(data.join("partnet-mobility"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| !p.to_string_lossy().contains("malformed"))
        .collect();
    objects.sort();
    for obj in objects {
        let name = obj.file_name().unwrap().to_string_lossy().to_string();
        let (a, b) = (
            tmp.path().join(format!("{name}-raycast")),
            tmp.path().join(format!("{name}-wgpu")),
        );
        let common = [
            "--views",
            "2",
            "--distance",
            "3.0",
            "--sensor",
            "none",
            "--points",
            "500",
            "--seed",
            "3",
        ];
        let mut args = common.to_vec();
        args.extend(["--renderer", "raycast"]);
        assert_success(&scan(&obj, &a, &args), "scan --renderer raycast");
        let mut args = common.to_vec();
        args.extend(["--renderer", "wgpu"]);
        assert_success(&scan(&obj, &b, &args), "scan --renderer wgpu");
        if !rendered_by_wgpu(&b) {
            return;
        }
        let Some(cmp) = python_oracle(
            "tests/oracle/scan_files.py",
            &["compare", a.to_str().unwrap(), b.to_str().unwrap()],
        ) else {
            return;
        };
        assert_success(&cmp, &format!("scan_files.py compare on {name}"));
    }
}

// A camera inside the object measures nothing: the scan says so, exits 3, still writes its files.
#[test]
fn a_camera_inside_the_object_is_reported_not_a_panic() {
    let tmp = tempfile::tempdir().unwrap();
    let urdf = tmp.path().join("cube.urdf");
    std::fs::write(&urdf, CUBE).unwrap();
    let out = tmp.path().join("inside");
    let run = scan(
        &urdf,
        &out,
        &["--eye", "0,0.3,0", "--target", "0,1,0", "--renderer", "raycast"],
    );
    assert_eq!(run.status.code(), Some(3), "{}", stderr(&run));
    assert!(
        stderr(&run).contains("measured no pixel of the object"),
        "{}",
        stderr(&run)
    );
    assert!(out.join("view_00_depth.exr").is_file());
    let bad = scan(&urdf, &out, &["--eye", "0,0,nan", "--target", "0,1,0"]);
    assert_eq!(bad.status.code(), Some(2));
}

// generate --noisy pairs one to one with clean data from the same seed: same objects, poses,
// splits and joint values; noisy records say so; shards read with the PyPI mcap readers.
// Noisy output is byte-identical across thread counts.
#[test]
fn noisy_and_clean_datasets_pair_up() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let common = [
        "--objects",
        "3",
        "--poses",
        "2",
        "--points",
        "1500",
        "--seed",
        "5",
        "--cache",
        cache.to_str().unwrap(),
    ];
    let (clean, noisy, noisy3) = (
        tmp.path().join("clean"),
        tmp.path().join("noisy"),
        tmp.path().join("noisy3"),
    );
    let run = |out: &Path, extra: &[&str]| {
        let mut args = vec!["generate", "--out", out.to_str().unwrap()];
        args.extend_from_slice(&common);
        args.extend_from_slice(extra);
        khfarm(&args)
    };
    assert_success(&run(&clean, &[]), "generate");
    assert_success(
        &run(
            &noisy,
            &["--noisy", "--views", "3", "--renderer", "raycast", "--threads", "1"],
        ),
        "generate --noisy",
    );
    assert_success(
        &run(
            &noisy3,
            &["--noisy", "--views", "3", "--renderer", "raycast", "--threads", "3"],
        ),
        "generate --noisy --threads 3",
    );
    let (ta, tb) = (tree_bytes(&noisy), tree_bytes(&noisy3));
    assert_eq!(ta.len(), tb.len());
    for ((pa, ba), (_, bb)) in ta.iter().zip(&tb) {
        assert!(ba == bb, "{pa} differs between --threads 1 and --threads 3");
    }
    // The renderer that made the scans is recorded, in every unit's record and the manifest;
    // clean data records none.
    let raycast = "raycast (parry3d, CPU)";
    assert_eq!(
        read_json(&noisy.join("manifest.json"))["renderers"],
        serde_json::json!([raycast])
    );
    for entry in std::fs::read_dir(noisy.join("units")).unwrap() {
        assert_eq!(read_json(&entry.unwrap().path())["renderer"], raycast);
    }
    assert!(read_json(&clean.join("manifest.json")).get("renderers").is_none());
    let summaries: Vec<serde_json::Value> = [&clean, &noisy]
        .iter()
        .filter_map(|dir| {
            let s = dir.join("summary.json");
            let out = python_oracle(
                "examples/read_shards.py",
                &[dir.to_str().unwrap(), "--summary-json", s.to_str().unwrap()],
            )?;
            assert_success(&out, "read_shards.py");
            Some(read_json(&s))
        })
        .collect();
    if summaries.len() < 2 {
        return;
    }
    let (c, n) = (summaries[0].as_array().unwrap(), summaries[1].as_array().unwrap());
    assert_eq!(c.len(), 6);
    assert_eq!(c.len(), n.len());
    for (a, b) in c.iter().zip(n) {
        for key in ["object_id", "pose_index", "split", "joint_values", "shard", "log_time"] {
            assert_eq!(a[key], b[key], "{key}");
        }
        assert_eq!(a["data_type"], "clean");
        assert_eq!(b["data_type"], "noisy");
        assert_eq!(b["points"], 1500);
    }
    let m = read_json(&noisy.join("manifest.json"));
    assert_eq!(m["config"]["noisy"], true);
    assert_eq!(m["config"]["views"], 3);
}

// A renderer named on the command line is the one used: `--renderer wgpu` where no Vulkan
// driver can be found fails with one error line (exit 1); left out, wgpu falls back to the ray
// caster, says so, and the manifest names the ray caster.
#[test]
fn named_wgpu_renderer_does_not_fall_back() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let nowhere = tmp.path().join("no-such-icd.json");
    let run = |out: &str, extra: &[&str]| {
        let out = tmp.path().join(out);
        let mut args = vec![
            "generate",
            "--objects",
            "1",
            "--poses",
            "1",
            "--points",
            "500",
            "--noisy",
            "--views",
            "1",
            "--cache",
            cache.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        std::process::Command::new(khfarm_bin())
            .args(&args)
            .env("VK_ICD_FILENAMES", &nowhere)
            .env("VK_DRIVER_FILES", &nowhere)
            .output()
            .unwrap()
    };
    let named = run("named", &["--renderer", "wgpu"]);
    let err = stderr(&named);
    assert_eq!(named.status.code(), Some(1), "{err}");
    let errors: Vec<&str> = err.lines().filter(|l| l.starts_with("khfarm: error:")).collect();
    assert_eq!(errors.len(), 1, "{err}");
    assert!(errors[0].contains("--renderer wgpu: no GPU adapter"), "{err}");
    let default = run("default", &[]);
    assert_success(&default, "generate --noisy without a Vulkan driver");
    assert!(
        stderr(&default).contains("rendering with the CPU ray caster instead"),
        "{}",
        stderr(&default)
    );
    assert_eq!(
        read_json(&tmp.path().join("default/manifest.json"))["renderers"],
        serde_json::json!(["raycast (parry3d, CPU)"])
    );
}

// Memory stays bounded on long noisy jobs: 12 objects (384 frames) peak within 40 MiB of
// 2 objects (64 frames); a per-frame leak of GPU buffers or frames would show as growth.
#[test]
fn noisy_memory_does_not_grow_with_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let bin = khfarm_bin().display().to_string();
    let peak = |objects: &str, out: &str| -> Option<u64> {
        let out = tmp.path().join(out).display().to_string();
        let args = [
            bin.as_str(),
            "generate",
            "--noisy",
            "--objects",
            objects,
            "--poses",
            "2",
            "--views",
            "8",
            "--points",
            "2000",
            "--threads",
            "1",
            "--cache",
            cache.to_str().unwrap(),
            "--out",
            out.as_str(),
        ];
        let run = std::process::Command::new("python3")
            .arg(repo_root().join("tests/oracle/peak_rss.py"))
            .args(args)
            .output()
            .unwrap();
        assert_success(&run, "generate --noisy");
        Some(String::from_utf8_lossy(&run.stdout).trim().parse().unwrap())
    };
    let (small, large) = (peak("2", "a").unwrap(), peak("12", "b").unwrap());
    eprintln!("peak RSS: {small} KiB for 64 frames, {large} KiB for 384 frames");
    assert!(
        large < small + 40 * 1024,
        "peak RSS grew from {small} KiB to {large} KiB"
    );
}

// --save-depth: every view's depth, calibration and camera pose are in the shard, and
// back-projecting the depth with them reproduces the fused cloud (tests/oracle/saved_depth.py).
#[test]
fn saved_depth_agrees_with_the_fused_cloud() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("d");
    let cache = tmp.path().join("c");
    let run = khfarm(&[
        "generate",
        "--noisy",
        "--save-depth",
        "--objects",
        "2",
        "--poses",
        "1",
        "--views",
        "3",
        "--points",
        "3000",
        "--renderer",
        "raycast",
        "--out",
        out.to_str().unwrap(),
        "--cache",
        cache.to_str().unwrap(),
    ]);
    assert_success(&run, "generate --noisy --save-depth");
    let Some(check) = python_oracle("tests/oracle/saved_depth.py", &[out.to_str().unwrap(), "3"]) else {
        return;
    };
    assert_success(&check, "saved_depth.py");
    let bad = khfarm(&["generate", "--save-depth", "--out", out.to_str().unwrap()]);
    assert_eq!(bad.status.code(), Some(2), "a usage error");
    assert!(stderr(&bad).contains("--save-depth needs --noisy"));
}

// Regression: scan files are byte-reproducible (the exr crate's default encoding wrote blocks
// in thread order, so EXR bytes differed from run to run).
#[test]
fn scan_output_is_byte_reproducible() {
    let tmp = tempfile::tempdir().unwrap();
    let urdf = tmp.path().join("cube.urdf");
    std::fs::write(&urdf, CUBE).unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    for out in [&a, &b] {
        assert_success(
            &scan(
                &urdf,
                out,
                &["--views", "2", "--renderer", "raycast", "--points", "1000"],
            ),
            "scan",
        );
    }
    assert_eq!(tree_bytes(&a), tree_bytes(&b));
}

// `scan` holds a group of views at a time (rendered, simulated, written, fused, dropped): 40
// views peak within 32 MiB of 8 views. Before, every view's frames and render targets were
// held until the fusion (about 10 MB a view with lavapipe: 445 MB at 32 views, 1,065 at 96).
#[test]
fn scan_memory_does_not_grow_with_views() {
    let tmp = tempfile::tempdir().unwrap();
    let urdf = tmp.path().join("cube.urdf");
    std::fs::write(&urdf, CUBE).unwrap();
    let peak = |views: &str| -> u64 {
        let out = tmp.path().join(format!("views-{views}"));
        let run = std::process::Command::new("python3")
            .arg(repo_root().join("tests/oracle/peak_rss.py"))
            .arg(khfarm_bin())
            .args(["scan", urdf.to_str().unwrap(), "--out", out.to_str().unwrap()])
            .args(["--views", views, "--sensor", "none", "--points", "1000"])
            .output()
            .unwrap();
        assert_success(&run, "scan");
        assert!(out
            .join(format!("view_{:02}_depth.exr", views.parse::<usize>().unwrap() - 1))
            .is_file());
        String::from_utf8_lossy(&run.stdout).trim().parse().unwrap()
    };
    let (small, large) = (peak("8"), peak("40"));
    eprintln!("scan peak RSS: {small} KiB for 8 views, {large} KiB for 40");
    assert!(
        large < small + 32 * 1024,
        "peak RSS grew from {small} KiB (8 views) to {large} KiB (40 views)"
    );
}
