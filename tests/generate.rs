use std::path::Path;

use crate::util::*;

fn generate(out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["generate", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    khfarm(&args)
}

// The embedded catalog end to end: shards read back with the PyPI mcap readers (our shipped
// example), and every sample agrees with yourdfpy + trimesh on the catalog's own URDF + OBJ.
#[test]
fn catalog_samples_agree_with_yourdfpy_and_trimesh() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("data");
    let cache = tmp.path().join("cache");
    let run = generate(
        &out,
        &[
            "--objects",
            "6",
            "--poses",
            "3",
            "--points",
            "3000",
            "--seed",
            "4",
            "--shard-samples",
            "4",
            "--cache",
            cache.to_str().unwrap(),
        ],
    );
    assert_success(&run, "generate");
    let m = read_json(&out.join("manifest.json"));
    assert_eq!(m["totals"]["objects"], 6);
    assert_eq!(m["totals"]["skipped_samples"], 0);
    assert_eq!(
        m["totals"]["graph_violations"], 0,
        "catalog tree edges must all be in the part graph"
    );
    let samples = m["totals"]["train_samples"].as_u64().unwrap() + m["totals"]["test_samples"].as_u64().unwrap();
    assert_eq!(samples, 18);
    // Shards are bounded by --shard-samples and the split holds whole objects.
    assert!(m["shards"]
        .as_array()
        .unwrap()
        .iter()
        .all(|s| s["samples"].as_u64().unwrap() <= 4));
    let summary = tmp.path().join("summary.json");
    let Some(read) = python_oracle(
        "examples/read_shards.py",
        &[out.to_str().unwrap(), "--summary-json", summary.to_str().unwrap()],
    ) else {
        return;
    };
    assert_success(&read, "examples/read_shards.py");
    let rows = read_json(&summary);
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 18);
    let mut split_of = std::collections::BTreeMap::new();
    for r in rows {
        assert_eq!(r["points"], 3000);
        let prev = split_of.insert(
            r["object_id"].as_str().unwrap().to_string(),
            r["split"].as_str().unwrap().to_string(),
        );
        assert!(
            prev.is_none() || prev.as_deref() == r["split"].as_str(),
            "one object in two splits"
        );
    }
    let root = cache.join("procedural/seed-4");
    let Some(oracle) = python_oracle(
        "tests/oracle/cloud_trimesh.py",
        &[out.to_str().unwrap(), root.to_str().unwrap(), "--per-object", "3"],
    ) else {
        return;
    };
    assert_success(&oracle, "cloud_trimesh.py");
}

// `--categories all`: every catalog category (the corpus's main categories beyond the
// method's three) generates every pose without a skip, its tree edges in its part graphs,
// and its samples agree with yourdfpy + trimesh on the URDF + OBJ the catalog wrote. An
// unknown name is a usage error naming it.
#[test]
fn every_catalog_category_generates_and_agrees_with_yourdfpy() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("data");
    let cache = tmp.path().join("cache");
    let c = cache.to_str().unwrap();
    let args = [
        "--categories",
        "all",
        "--objects",
        "26",
        "--poses",
        "3",
        "--points",
        "2000",
    ];
    let run = generate(&out, &[&args[..], &["--seed", "2", "--cache", c]].concat());
    assert_success(&run, "generate --categories all");
    let m = read_json(&out.join("manifest.json"));
    assert_eq!(m["totals"]["skipped_samples"], 0);
    assert_eq!(m["totals"]["graph_violations"], 0);
    let mut per_category = std::collections::BTreeMap::new();
    for o in m["objects"].as_array().unwrap() {
        assert_eq!(o["samples"], 3, "{o}");
        *per_category
            .entry(o["category"].as_str().unwrap().to_string())
            .or_insert(0) += 1;
    }
    assert_eq!(per_category.len(), 13, "{per_category:?}");
    assert!(per_category.values().all(|&n| n == 2), "{per_category:?}");
    let unknown = generate(&tmp.path().join("bad"), &["--categories", "Oven,Fridge", "--cache", c]);
    assert_eq!(unknown.status.code(), Some(2));
    assert!(
        stderr(&unknown).contains("unknown category 'Fridge'"),
        "{}",
        stderr(&unknown)
    );
    let root = cache.join("procedural/seed-2");
    let Some(oracle) = python_oracle(
        "tests/oracle/cloud_trimesh.py",
        &[out.to_str().unwrap(), root.to_str().unwrap(), "--per-object", "1"],
    ) else {
        return;
    };
    assert_success(&oracle, "cloud_trimesh.py");
}

// Real PartNet-Mobility objects, including the malformed one: it is skipped with a one-line
// reason naming file, line and element; the others are complete; exit code 3.
#[test]
fn real_objects_generate_and_match_the_oracles() {
    let Some(data) = shared_data() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("data");
    let pm = data.join("partnet-mobility");
    let run = generate(
        &out,
        &["--input", pm.to_str().unwrap(), "--poses", "2", "--points", "4000"],
    );
    assert_eq!(run.status.code(), Some(3), "{}", stderr(&run));
    let m = read_json(&out.join("manifest.json"));
    let skipped = m["skipped_objects"].as_array().unwrap();
    assert_eq!(skipped.len(), 1);
    assert_eq!(skipped[0]["id"], "3763-malformed-limit");
    let reason = skipped[0]["reason"].as_str().unwrap();
    assert!(
        reason.contains("mobility.urdf:61: <limit> in <joint name=\"joint_2\">") && !reason.contains('\n'),
        "{reason}"
    );
    let good = std::fs::read_dir(&pm).unwrap().count() - 1;
    assert_eq!(m["objects"].as_array().unwrap().len(), good);
    assert!(
        m["objects"].as_array().unwrap().iter().all(|o| o["samples"] == 2),
        "every good object is complete"
    );
    let Some(oracle) = python_oracle(
        "tests/oracle/cloud_trimesh.py",
        &[out.to_str().unwrap(), pm.to_str().unwrap(), "--per-object", "1"],
    ) else {
        return;
    };
    assert_success(&oracle, "cloud_trimesh.py");
}

// `--categories` with `--input` keeps the objects of the named PartNet-Mobility categories
// (the expected ids read here from each meta.json), each with the split and the manifest entry
// it has in the run over every object (`--categories all`: no filter); a name no input has is
// a usage error (exit 2) naming the categories the inputs do have.
#[test]
fn input_categories_keep_their_objects_and_splits() {
    let Some(data) = shared_data() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let pm = data.join("partnet-mobility");
    let p = pm.to_str().unwrap();
    let common = ["--input", p, "--poses", "1", "--points", "500"];
    let (all, some) = (tmp.path().join("all"), tmp.path().join("some"));
    let mut args = common.to_vec();
    args.extend(["--categories", "all"]);
    let run = generate(&all, &args);
    assert_eq!(
        run.status.code(),
        Some(3),
        "the malformed bottle is skipped: {}",
        stderr(&run)
    );
    let mut args = common.to_vec();
    args.extend(["--categories", "StorageFurniture,Laptop"]);
    let run = generate(&some, &args);
    assert_success(&run, "generate --categories StorageFurniture,Laptop");

    let mut expected: Vec<String> = std::fs::read_dir(&pm)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|dir| {
            let meta: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(dir.join("meta.json")).unwrap()).unwrap();
            matches!(meta["model_cat"].as_str(), Some("StorageFurniture" | "Laptop"))
        })
        .map(|dir| dir.file_name().unwrap().to_str().unwrap().to_string())
        .collect();
    expected.sort();
    assert!(expected.len() >= 2, "the shared data holds cabinets and a laptop");
    let objects = |dir: &Path| {
        read_json(&dir.join("manifest.json"))["objects"]
            .as_array()
            .unwrap()
            .clone()
    };
    let kept = objects(&some);
    let ids: Vec<String> = kept.iter().map(|o| o["id"].as_str().unwrap().to_string()).collect();
    assert_eq!(ids, expected);
    let everything = objects(&all);
    assert!(everything.len() > kept.len());
    for o in &kept {
        let same = everything
            .iter()
            .find(|a| a["id"] == o["id"])
            .expect("in the whole run");
        assert_eq!(
            o, same,
            "an object's entry (split, parts, samples) does not depend on the filter"
        );
    }
    let m = read_json(&some.join("manifest.json"));
    assert_eq!(
        m["config"]["input_categories"],
        serde_json::json!(["StorageFurniture", "Laptop"])
    );
    assert!(read_json(&all.join("manifest.json"))["config"]
        .get("input_categories")
        .is_none());

    let mut args = common.to_vec();
    args.extend(["--categories", "StorageFurniture,Fridge"]);
    let run = generate(&tmp.path().join("typo"), &args);
    assert_eq!(run.status.code(), Some(2), "{}", stderr(&run));
    let err = stderr(&run);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("'Fridge'") && err.contains("Microwave") && err.contains("StorageFurniture"),
        "{err}"
    );
}

// Same inputs and seed, different thread counts: byte-identical shards and manifest; no
// temporary files left behind; a different seed changes the data.
#[test]
fn output_is_byte_identical_across_thread_counts() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let c = cache.to_str().unwrap();
    let (a, b, d) = (tmp.path().join("a"), tmp.path().join("b"), tmp.path().join("d"));
    let common = [
        "--objects",
        "11",
        "--poses",
        "3",
        "--points",
        "2000",
        // Units of three objects: with one thread (batches of two objects) a unit's shard
        // stays open across batches; with four, two units are written side by side and a
        // unit that finishes hands its lane to the next.
        "--shard-samples",
        "9",
        "--cache",
        c,
    ];
    let mut args: Vec<&str> = common.to_vec();
    args.extend(["--threads", "1"]);
    assert_success(&generate(&a, &args), "generate --threads 1");
    let mut args: Vec<&str> = common.to_vec();
    args.extend(["--threads", "4"]);
    assert_success(&generate(&b, &args), "generate --threads 4");
    let units = read_json(&a.join("plan.json"))["units"].as_array().unwrap().len();
    assert!(
        units > 2,
        "{units} units: two lanes and a unit more, so that a lane is handed on"
    );
    let (ta, tb) = (tree_bytes(&a), tree_bytes(&b));
    assert_eq!(
        ta.iter().map(|(p, _)| p.clone()).collect::<Vec<_>>(),
        tb.iter().map(|(p, _)| p.clone()).collect::<Vec<_>>()
    );
    for ((pa, ba), (_, bb)) in ta.iter().zip(&tb) {
        assert!(ba == bb, "{pa} differs between --threads 1 and --threads 4");
    }
    assert!(
        ta.iter().all(|(p, _)| !p.contains(".tmp")),
        "temporary files left: {:?}",
        ta.iter().map(|x| &x.0).collect::<Vec<_>>()
    );
    let mut args: Vec<&str> = common.to_vec();
    args.extend(["--seed", "1"]);
    assert_success(&generate(&d, &args), "generate --seed 1");
    assert_ne!(
        std::fs::read(a.join("manifest.json")).unwrap(),
        std::fs::read(d.join("manifest.json")).unwrap()
    );
}

// A job file supplies the configuration and flags override it; the manifest records the
// resolved configuration. A rerun with fewer samples removes shards it no longer writes.
#[test]
fn job_file_and_flag_overrides() {
    let tmp = tempfile::tempdir().unwrap();
    let job = tmp.path().join("job.toml");
    let out = tmp.path().join("out");
    std::fs::write(&job, format!("name = \"tiny\"\nobjects = 3\nposes = 5\npoints = 500\nshard_samples = 2\nseed = 9\nout = \"{}\"\ncache = \"{}\"\n", out.display(), tmp.path().join("cache").display())).unwrap();
    assert_success(
        &khfarm(&["generate", "--job", job.to_str().unwrap(), "--poses", "2"]),
        "generate --job",
    );
    let m = read_json(&out.join("manifest.json"));
    assert_eq!(m["config"]["name"], "tiny");
    assert_eq!(m["config"]["poses"], 2);
    assert_eq!(m["config"]["points"], 500);
    assert_eq!(m["seed"], 9);
    assert_eq!(
        m["totals"]["train_samples"].as_u64().unwrap() + m["totals"]["test_samples"].as_u64().unwrap(),
        6
    );
    let shards_before = m["shards"].as_array().unwrap().len();
    assert_success(
        &khfarm(&[
            "generate",
            "--job",
            job.to_str().unwrap(),
            "--poses",
            "1",
            "--shard-samples",
            "10",
        ]),
        "rerun",
    );
    let on_disk = tree_bytes(&out)
        .into_iter()
        .filter(|(p, _)| p.ends_with(".mcap"))
        .count();
    let m = read_json(&out.join("manifest.json"));
    assert_eq!(on_disk, m["shards"].as_array().unwrap().len());
    assert!(on_disk < shards_before);
    std::fs::write(&job, "objets = 3\n").unwrap();
    let bad = khfarm(&["generate", "--job", job.to_str().unwrap()]);
    assert_eq!(bad.status.code(), Some(2), "a bad job file is a usage error");
    assert!(stderr(&bad).contains("unknown field `objets`"), "{}", stderr(&bad));
}

#[test]
fn shipped_job_specs_parse() {
    for job in ["jobs/default.toml", "jobs/partnet-mobility.toml"] {
        let text = std::fs::read_to_string(repo_root().join(job)).unwrap();
        let v: toml::Value = toml::from_str(&text).unwrap();
        assert!(v.get("poses").is_some(), "{job}");
    }
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("o");
    let cache = tmp.path().join("c");
    let job = repo_root().join("jobs/default.toml");
    let run = khfarm(&[
        "generate",
        "--job",
        job.to_str().unwrap(),
        "--objects",
        "3",
        "--poses",
        "1",
        "--points",
        "300",
        "--out",
        out.to_str().unwrap(),
        "--cache",
        cache.to_str().unwrap(),
    ]);
    assert_success(&run, "generate --job jobs/default.toml");
}

// Regression: at scale the catalog's own designs must not make poses impossible (a sleeve
// hidden inside its arm, a knob flush with its door and long folding arms once made some poses
// collide in every draw) nor leave tree edges out of the part graph.
#[test]
fn catalog_at_scale_has_no_impossible_poses_and_complete_graphs() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("data");
    let cache = tmp.path().join("cache");
    let run = generate(
        &out,
        &[
            "--objects",
            "120",
            "--poses",
            "4",
            "--points",
            "1500",
            "--seed",
            "7",
            "--cache",
            cache.to_str().unwrap(),
        ],
    );
    assert_success(&run, "generate");
    let m = read_json(&out.join("manifest.json"));
    assert_eq!(m["totals"]["skipped_samples"], 0, "{:#}", m["skipped_samples"]);
    assert_eq!(m["totals"]["graph_violations"], 0);
    assert_eq!(m["totals"]["objects"], 120);
    assert_eq!(m["totals"]["test_objects"], 24, "20% of each category's 40 objects");
}

// Real meshes as they are (issue 14): the doors of PartNet-Mobility's 41085 graze its frame by a
// few millimetres as they swing (its meshes are surfaces, not solids), and a test of mere contact
// rejected every draw of five poses out of six. Within the penetration tolerance no pose is lost.
// Every tree edge a part graph misses is listed per object with its reason, and the listed
// samples add up to the object's graph_violations.
#[test]
fn real_cabinet_whose_doors_graze_its_frame_keeps_every_pose() {
    let Some(data) = shared_data() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("data");
    let object = data.join("partnet-mobility-corpus/41085");
    let run = generate(
        &out,
        &["--input", object.to_str().unwrap(), "--poses", "6", "--points", "2000"],
    );
    assert_success(&run, "generate 41085");
    let m = read_json(&out.join("manifest.json"));
    assert_eq!(m["totals"]["skipped_samples"], 0, "{:#}", m["skipped_samples"]);
    assert_eq!(
        m["totals"]["train_samples"].as_u64().unwrap() + m["totals"]["test_samples"].as_u64().unwrap(),
        6
    );
    for o in m["objects"].as_array().unwrap() {
        let missing = o
            .get("missing_tree_edges")
            .and_then(|v| v.as_array())
            .cloned()
            .unwrap_or_default();
        let listed: u64 = missing.iter().map(|e| e["samples"].as_u64().unwrap()).sum();
        assert_eq!(listed, o["graph_violations"].as_u64().unwrap(), "{o:#}");
        for e in &missing {
            assert!(e["reason"].as_str().unwrap().contains("proximity threshold"), "{e:#}");
        }
    }
}

// `--compression` and `--zstd-level`: lz4, uncompressed and zstd -3 shards hold the same
// samples as zstd level 1 ones (read back by khfarm's verify and, independently, by the PyPI
// mcap reader), are larger, and only a non-default choice appears in the manifest's config.
#[test]
fn every_compression_holds_the_same_samples() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let mut summaries = Vec::new();
    let mut sizes = Vec::new();
    for (compression, level) in [("zstd", None), ("lz4", None), ("none", None), ("zstd", Some("-3"))] {
        let name = format!("{compression}{}", level.unwrap_or(""));
        let out = tmp.path().join(&name);
        let mut args = vec![
            "--objects",
            "3",
            "--poses",
            "2",
            "--points",
            "2000",
            "--compression",
            compression,
            "--cache",
            cache.to_str().unwrap(),
        ];
        if let Some(level) = level {
            args.extend(["--zstd-level", level]);
        }
        let run = generate(&out, &args);
        assert_success(&run, &format!("generate {args:?}"));
        assert_success(
            &khfarm(&["verify", out.to_str().unwrap()]),
            &format!("verify ({compression})"),
        );
        let m = read_json(&out.join("manifest.json"));
        let recorded = m["config"].get("compression").and_then(|v| v.as_str());
        assert_eq!(
            recorded,
            (compression != "zstd").then_some(compression),
            "{compression}"
        );
        assert_eq!(
            m["config"].get("zstd_level").map(|v| v.as_i64().unwrap().to_string()),
            level.map(String::from),
            "{name}: the level is recorded only when not 1"
        );
        sizes.push(
            m["shards"]
                .as_array()
                .unwrap()
                .iter()
                .map(|s| s["bytes"].as_u64().unwrap())
                .sum::<u64>(),
        );
        let summary = tmp.path().join(format!("{name}.json"));
        if let Some(read) = python_oracle(
            "examples/read_shards.py",
            &[out.to_str().unwrap(), "--summary-json", summary.to_str().unwrap()],
        ) {
            assert_success(&read, &format!("examples/read_shards.py ({name})"));
            summaries.push(read_json(&summary));
        }
    }
    assert!(
        sizes[0] < sizes[1] && sizes[1] < sizes[2] && sizes[0] < sizes[3] && sizes[3] < sizes[2],
        "zstd < lz4 < none and zstd < zstd -3 < none bytes: {sizes:?}"
    );
    for s in summaries.iter().skip(1) {
        assert_eq!(*s, summaries[0], "the samples differ between compressions");
    }
    let bad = khfarm(&[
        "generate",
        "--compression",
        "brotli",
        "--out",
        tmp.path().join("x").to_str().unwrap(),
    ]);
    assert_eq!(bad.status.code(), Some(2), "{}", stderr(&bad));
    let y = tmp.path().join("y");
    for (args, says) in [
        (&["--zstd-level", "23"][..], "not in -7..=22"),
        (
            &["--zstd-level", "-2", "--compression", "lz4"][..],
            "--zstd-level needs --compression zstd",
        ),
        // zstd's default level, given with another compression: refused too.
        (
            &["--zstd-level", "1", "--compression", "none"][..],
            "--zstd-level needs --compression zstd",
        ),
    ] {
        let mut all = vec!["generate", "--out", y.to_str().unwrap()];
        all.extend(args);
        let bad = khfarm(&all);
        assert_eq!(bad.status.code(), Some(2), "{args:?}: {}", stderr(&bad));
        assert!(stderr(&bad).contains(says), "{args:?}: {}", stderr(&bad));
    }
}

/// Peak RSS (KiB, getrusage of the child through tests/oracle/peak_rss.py) of one catalog
/// `generate` run with `args`, writing to `out`.
fn generate_peak_rss_kib(cache: &Path, out: &Path, args: &[&str]) -> u64 {
    let run = std::process::Command::new("python3")
        .arg(repo_root().join("tests/oracle/peak_rss.py"))
        .arg(khfarm_bin())
        .arg("generate")
        .args(args)
        .arg("--cache")
        .arg(cache)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert_success(&run, "generate");
    String::from_utf8_lossy(&run.stdout).trim().parse().unwrap()
}

// Memory is flat in the number of objects: the run holds two batches of a few objects' samples
// (never a whole work unit, whose size is --shard-samples), so ten times the objects, whose
// units fill up, adds only the plan's parsed models and the records (a few KiB an object).
// Before batches were cut across units, 10 -> 100 objects took the peak from 23 to 43 MB.
#[test]
fn peak_memory_is_flat_in_the_number_of_objects() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let peak = |objects: &str, out: &str| {
        let args = [
            "--objects",
            objects,
            "--poses",
            "4",
            "--points",
            "4000",
            "--threads",
            "2",
        ];
        generate_peak_rss_kib(&cache, &tmp.path().join(out), &args)
    };
    let (small, large) = (peak("10", "a"), peak("100", "b"));
    eprintln!("peak RSS: {small} KiB for 10 objects, {large} KiB for 100");
    assert!(
        large < small + 8 * 1024,
        "peak RSS grew from {small} KiB (10 objects) to {large} KiB (100 objects)"
    );
}

// Memory is flat in the number of poses too: an object's poses are split into work items of
// at most six (its meshes and collision structures made once for all of them), so ten times
// the poses of the same objects holds the same few items' samples. Before, every pose of an
// object in flight was held: 4 -> 40 poses of 40,000 points took the peak from 24.6 to
// 68.6 MB; now 25.6 to 29.6 MB.
#[test]
fn peak_memory_is_flat_in_the_number_of_poses() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let peak = |poses: &str, out: &str| {
        let args = [
            "--objects",
            "3",
            "--poses",
            poses,
            "--points",
            "40000",
            "--threads",
            "1",
        ];
        generate_peak_rss_kib(&cache, &tmp.path().join(out), &args)
    };
    let (small, large) = (peak("4", "a"), peak("40", "b"));
    eprintln!("peak RSS: {small} KiB for 4 poses, {large} KiB for 40");
    assert!(
        large < small + 16 * 1024,
        "peak RSS grew from {small} KiB (4 poses) to {large} KiB (40 poses)"
    );
}
