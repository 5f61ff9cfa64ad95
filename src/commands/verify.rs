//! `khfarm verify DIR`: the manifest against the files (every listed shard present with its
//! size and sha256, no shard file unlisted), every message of every shard decoded, and every
//! sample's invariants: labels within its part set, motion labels matching the parts, a valid
//! rooted tree, every tree edge in the part graph or counted as missing, joint values within
//! their limits, sample counts and log times as the manifest says. Reports every problem (file,
//! sample, what), not only the first; exit 1 when there is any.

use std::collections::BTreeSet;
use std::path::Path;

use super::Outcome;
use crate::cli::VerifyArgs;
use crate::dataset::{KinematicsRecord, Split};
use crate::shard::manifest::Manifest;
use crate::shard::reader::{read_shard, StoredSample};

/// Joint values may sit on their limits up to float rounding.
const LIMIT_SLACK: f64 = 1e-9;

pub fn run(args: &VerifyArgs) -> anyhow::Result<Outcome> {
    let dir = crate::store::local_dataset("verify", &args.dir).map_err(super::store_error)?;
    let problems = verify(&dir)?;
    if problems.is_empty() {
        return Ok(Outcome::Success);
    }
    for p in &problems {
        eprintln!("khfarm: verify: {p}");
    }
    anyhow::bail!(
        "{}: {} problem{} found (listed above)",
        args.dir.display(),
        problems.len(),
        if problems.len() == 1 { "" } else { "s" }
    )
}

/// Every problem found in the dataset at `dir`, one line each; the summary line is printed.
pub fn verify(dir: &Path) -> anyhow::Result<Vec<String>> {
    let manifest_path = dir.join("manifest.json");
    let manifest = Manifest::read(&manifest_path)?;
    let mut problems = Vec::new();
    let listed: BTreeSet<&str> = manifest.shards.iter().map(|s| s.path.as_str()).collect();
    for split in [Split::Train, Split::Test] {
        let Ok(entries) = std::fs::read_dir(dir.join(split.name())) else {
            continue;
        };
        let mut names: Vec<String> = entries
            .flatten()
            .map(|e| e.file_name().to_string_lossy().to_string())
            .filter(|n| n.ends_with(".mcap"))
            .collect();
        names.sort();
        for name in names {
            let rel = format!("{}/{name}", split.name());
            if !listed.contains(rel.as_str()) {
                problems.push(format!("{rel}: a shard file that manifest.json does not list"));
            }
        }
    }
    let (mut shards_ok, mut samples_ok) = (0usize, 0u64);
    let mut split_samples = [0u64; 2];
    for entry in &manifest.shards {
        let path = dir.join(&entry.path);
        let size = match std::fs::metadata(&path) {
            Ok(m) => m.len(),
            Err(e) => {
                problems.push(format!(
                    "{}: listed in manifest.json but cannot be read: {e}",
                    entry.path
                ));
                continue;
            }
        };
        if size != entry.bytes {
            problems.push(format!(
                "{}: {size} bytes, manifest.json says {} (truncated or rewritten)",
                entry.path, entry.bytes
            ));
            continue;
        }
        // One read: the sha256 is checked on the bytes that are then decoded.
        let samples = match read_shard(&path, Some(&entry.sha256)) {
            Ok(s) => s,
            Err(e) => {
                problems.push(format!("{}: {e}", entry.path));
                continue;
            }
        };
        let before = problems.len();
        if samples.len() as u64 != entry.samples {
            problems.push(format!(
                "{}: {} samples, manifest.json says {}",
                entry.path,
                samples.len(),
                entry.samples
            ));
        }
        let origin = if manifest.format_version >= 2 {
            0
        } else {
            entry.first_sample
        };
        for (k, sample) in samples.iter().enumerate() {
            let expected = (origin + k as u64) * 1_000_000_000;
            let at = format!(
                "{}: sample {k} ({} pose {})",
                entry.path, sample.record.object_id, sample.record.pose_index
            );
            if sample.log_time != expected {
                problems.push(format!("{at}: log time {} ns, expected {expected}", sample.log_time));
            }
            if sample.record.split != entry.split {
                problems.push(format!(
                    "{at}: split {:?} in a {:?} shard",
                    sample.record.split, entry.split
                ));
            }
            problems.extend(sample_problems(sample).into_iter().map(|p| format!("{at}: {p}")));
        }
        split_samples[(entry.split == Split::Test) as usize] += samples.len() as u64;
        if problems.len() == before {
            shards_ok += 1;
            samples_ok += samples.len() as u64;
        }
    }
    for (split, found, total) in [
        (Split::Train, split_samples[0], manifest.totals.train_samples),
        (Split::Test, split_samples[1], manifest.totals.test_samples),
    ] {
        if found != total {
            problems.push(format!(
                "manifest.json: totals say {total} {} samples, its shards hold {found}",
                split.name()
            ));
        }
    }
    let mut first = [0u64; 2];
    for entry in &manifest.shards {
        let slot = &mut first[(entry.split == Split::Test) as usize];
        if entry.first_sample != *slot {
            problems.push(format!(
                "manifest.json: {} starts at sample {} of its split, expected {}",
                entry.path, entry.first_sample, *slot
            ));
        }
        *slot = entry.first_sample + entry.samples;
    }
    eprintln!(
        "khfarm: verify {}: {} of {} shards and {samples_ok} samples check out; {} problem{}",
        dir.display(),
        shards_ok,
        manifest.shards.len(),
        problems.len(),
        if problems.len() == 1 { "" } else { "s" }
    );
    Ok(problems)
}

/// What is wrong with one decoded sample (empty when nothing is).
pub fn sample_problems(sample: &StoredSample) -> Vec<String> {
    let mut out = Vec::new();
    let r: &KinematicsRecord = &sample.record;
    let n = r.parts.len();
    let cloud = &sample.cloud;
    if cloud.part.len() != cloud.points.len() || cloud.motion.len() != cloud.points.len() {
        out.push("the cloud's fields have different lengths".into());
        return out;
    }
    for (i, part) in r.parts.iter().enumerate() {
        if part.id as usize != i {
            out.push(format!("part {i} has id {}", part.id));
        }
    }
    if let Some(i) = cloud.part.iter().position(|&p| p as usize >= n) {
        out.push(format!("point {i} is labelled part {} of {n}", cloud.part[i]));
    } else if let Some(i) = (0..cloud.points.len()).find(|&i| cloud.motion[i] != r.parts[cloud.part[i] as usize].motion)
    {
        out.push(format!(
            "point {i} has motion {} but its part {} moves as {}",
            cloud.motion[i], cloud.part[i], r.parts[cloud.part[i] as usize].motion
        ));
    }
    let mut counts = vec![0u32; n];
    for &p in &cloud.part {
        if (p as usize) < n {
            counts[p as usize] += 1;
        }
    }
    for (i, part) in r.parts.iter().enumerate() {
        if part.points != counts[i] {
            out.push(format!(
                "part {i} records {} points, the cloud labels {}",
                part.points, counts[i]
            ));
        }
    }
    out.extend(tree_problems(r));
    let in_graph: BTreeSet<(u16, u16)> = r.graph_edges.iter().map(|e| (e.a.min(e.b), e.a.max(e.b))).collect();
    let missing = r
        .tree_edges
        .iter()
        .filter(|[p, c]| !in_graph.contains(&((*p).min(*c), (*p).max(*c))))
        .count();
    if missing as u32 != r.graph_violations {
        out.push(format!(
            "{missing} tree edges are missing from the part graph, graph_violations says {}",
            r.graph_violations
        ));
    }
    for e in &r.graph_edges {
        let tree = r
            .tree_edges
            .iter()
            .any(|[p, c]| (*p == e.a && *c == e.b) || (*p == e.b && *c == e.a));
        if e.in_tree != tree {
            out.push(format!(
                "graph edge {}-{} says in_tree {} against the tree",
                e.a, e.b, e.in_tree
            ));
        }
    }
    for part in &r.parts {
        for j in &part.joints {
            let [lo, hi] = j.limits;
            let bounded = matches!(j.kind.as_str(), "revolute" | "prismatic");
            if !j.value.is_finite() || (bounded && (j.value < lo - LIMIT_SLACK || j.value > hi + LIMIT_SLACK)) {
                out.push(format!(
                    "joint '{}' ({}) at {} is outside its limits [{lo}, {hi}]",
                    j.name, j.kind, j.value
                ));
            }
            if let Some(&v) = r.joint_values.get(&j.name) {
                if v != j.value {
                    out.push(format!(
                        "joint '{}': joint_values says {v}, the part record {}",
                        j.name, j.value
                    ));
                }
            }
        }
    }
    out
}

/// A rooted tree over the parts: n - 1 edges, each part but the root with exactly one parent
/// (the one its record names), all reachable from the root.
fn tree_problems(r: &KinematicsRecord) -> Vec<String> {
    let n = r.parts.len();
    let mut out = Vec::new();
    if r.root as usize >= n {
        return vec![format!("root {} is not one of the {n} parts", r.root)];
    }
    if r.tree_edges.len() + 1 != n {
        out.push(format!("{} tree edges for {n} parts", r.tree_edges.len()));
    }
    let mut parent: Vec<Option<u16>> = vec![None; n];
    for &[p, c] in &r.tree_edges {
        if p as usize >= n || c as usize >= n {
            out.push(format!("tree edge {p} -> {c} names a part beyond {n}"));
            return out;
        }
        if c == r.root {
            out.push(format!("tree edge {p} -> {c} gives the root a parent"));
        }
        if parent[c as usize].replace(p).is_some() {
            out.push(format!("part {c} has two parents"));
        }
    }
    for (i, part) in r.parts.iter().enumerate() {
        let expected = parent[i];
        if i != r.root as usize && part.parent != expected {
            out.push(format!(
                "part {i} names parent {:?}, the tree {:?}",
                part.parent, expected
            ));
        }
    }
    for start in 0..n {
        let (mut at, mut steps) = (start, 0);
        while at != r.root as usize {
            match parent[at] {
                Some(p) if steps <= n => {
                    at = p as usize;
                    steps += 1;
                }
                _ => {
                    out.push(format!("part {start} is not connected to the root {}", r.root));
                    break;
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{catalog_object_samples, SampleOptions};

    /// A clean sample of a catalog storage-furniture object, as `read_shard` returns it.
    fn stored_sample() -> StoredSample {
        let tmp = tempfile::tempdir().unwrap();
        let opts = SampleOptions {
            poses: 1,
            points: 500,
            ..Default::default()
        };
        let (_, mut samples) = catalog_object_samples(tmp.path(), 1, 4, 0, &opts);
        let sample = samples.remove(0);
        StoredSample {
            log_time: 0,
            record: sample.record,
            cloud: sample.cloud,
            frames: Vec::new(),
        }
    }

    // A generated sample has no problem; each kind of damage is named.
    #[test]
    fn sample_invariants_catch_each_violation() {
        let good = stored_sample();
        assert!(good.record.parts.len() >= 3, "a cabinet with moving parts");
        assert_eq!(sample_problems(&good), Vec::<String>::new());
        let check = |damage: &dyn Fn(&mut StoredSample), expect: &str| {
            let mut s = good.clone();
            damage(&mut s);
            let problems = sample_problems(&s);
            assert!(problems.iter().any(|p| p.contains(expect)), "{expect}: {problems:?}");
        };
        let n = good.record.parts.len() as u16;
        check(&|s| s.cloud.part[7] = n, "is labelled part");
        check(&|s| s.cloud.motion[3] = (s.cloud.motion[3] + 1) % 4, "has motion");
        check(&|s| s.record.parts[1].points += 1, "records");
        check(
            &|s| {
                s.record.tree_edges.pop();
            },
            "tree edges for",
        );
        check(
            &|s| {
                let e = s.record.tree_edges[0];
                s.record.tree_edges[0] = [e[1], e[0]];
            },
            "root",
        );
        check(&|s| s.record.graph_violations += 1, "graph_violations");
        check(
            &|s| {
                let j = s
                    .record
                    .parts
                    .iter_mut()
                    .flat_map(|p| &mut p.joints)
                    .find(|j| j.kind == "revolute" || j.kind == "prismatic")
                    .unwrap();
                j.value = j.limits[1] + 0.5;
            },
            "outside its limits",
        );
    }
}
