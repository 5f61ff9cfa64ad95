//! The job plan: every object (sorted by id, split assigned) and the work units that sample
//! them, fixed before any sampling and stored as `OUT/plan.json`. A unit is a run of whole
//! objects of one split in plan order, holding at most `shard_samples` planned samples (one
//! object with more poses makes a unit of its own), and writes its own shards; a finished unit
//! is recorded in `OUT/units/<id>.json`. Units never depend on each other, so any process can
//! run any subset (`--shard-index`/`--shard-count`), a crash loses only unfinished units, and
//! the manifest is assembled from the records in plan order: the same bytes however the units
//! were run.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::dataset::Split;
use crate::shard::manifest::{ObjectEntry, ShardEntry, SkippedObject, SkippedSample};

pub const PLAN_FILE: &str = "plan.json";
pub const UNITS_DIR: &str = "units";
pub const PLAN_FORMAT: &str = "khfarm-plan";
pub const PLAN_FORMAT_VERSION: u32 = 1;

/// Expected cost of a unit, in thousandths of a sample: per-object work (mesh loading,
/// collision set-up) weighs about six samples' worth on real objects at 6 poses (README,
/// `generate --timings`), so a unit of few objects with many poses and one of many objects with
/// few poses are told apart when units are balanced over processes.
const SAMPLE_COST: u64 = 1000;
const OBJECT_COST: u64 = 6000;

#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a khfarm plan: {source}")]
    Parse { path: PathBuf, source: serde_json::Error },
}

/// One object as planned.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PlannedObject {
    pub id: String,
    /// URDF path relative to its input root's parent, as recorded in samples.
    pub source: String,
    pub category: String,
    pub split: Split,
    pub parts: usize,
}

/// A work unit: some of the split's objects, consecutive among them in plan order, written
/// into shards numbered from `first_shard`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct WorkUnit {
    /// `train-00000`: split and position among the split's units; stable for a plan.
    pub id: String,
    pub split: Split,
    /// Indices into the plan's objects, ascending.
    pub objects: Vec<usize>,
    pub first_shard: u32,
    /// Expected cost (thousandths of a sample), for balancing units over processes.
    pub cost: u64,
}

impl WorkUnit {
    pub fn count(&self) -> usize {
        self.objects.len()
    }
}

/// `plan.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct JobPlan {
    pub format: String,
    pub format_version: u32,
    /// The resolved job configuration, as the manifest records it.
    pub config: serde_json::Value,
    pub objects: Vec<PlannedObject>,
    /// Objects that did not parse: skipped before any unit.
    pub skipped_objects: Vec<SkippedObject>,
    pub units: Vec<WorkUnit>,
}

impl JobPlan {
    /// Units over `objects` (plan order), `poses` samples planned per object.
    pub fn new(
        config: serde_json::Value,
        objects: Vec<PlannedObject>,
        skipped_objects: Vec<SkippedObject>,
        poses: usize,
        shard_samples: usize,
    ) -> Self {
        let mut units = Vec::new();
        for split in [Split::Train, Split::Test] {
            let members: Vec<usize> = (0..objects.len()).filter(|&i| objects[i].split == split).collect();
            let per_unit = (shard_samples / poses.max(1)).max(1);
            let mut next_shard = 0u32;
            for (ordinal, chunk) in members.chunks(per_unit).enumerate() {
                let samples = chunk.len() * poses;
                units.push(WorkUnit {
                    id: format!("{}-{ordinal:05}", split.name()),
                    split,
                    objects: chunk.to_vec(),
                    first_shard: next_shard,
                    cost: samples as u64 * SAMPLE_COST + chunk.len() as u64 * OBJECT_COST,
                });
                next_shard += samples.div_ceil(shard_samples).max(1) as u32;
            }
        }
        Self {
            format: PLAN_FORMAT.into(),
            format_version: PLAN_FORMAT_VERSION,
            config,
            objects,
            skipped_objects,
            units,
        }
    }

    /// The indices of the units that process `index` of `count` runs: longest expected cost
    /// first, each to the least loaded process (ties to the lower unit and process index), so
    /// processes finish together; deterministic, and every unit is run by exactly one process.
    pub fn units_of_shard(&self, index: usize, count: usize) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.units.len()).collect();
        order.sort_by_key(|&u| (std::cmp::Reverse(self.units[u].cost), u));
        let mut load = vec![0u64; count];
        let mut mine = Vec::new();
        for u in order {
            let least = (0..count).min_by_key(|&p| (load[p], p)).expect("count >= 1");
            load[least] += self.units[u].cost;
            if least == index {
                mine.push(u);
            }
        }
        mine.sort_unstable();
        mine
    }

    pub fn to_json(&self) -> Vec<u8> {
        let mut text = serde_json::to_string_pretty(self).expect("plans serialise");
        text.push('\n');
        text.into_bytes()
    }

    /// sha256 of `plan.json`'s bytes: unit records name the plan they belong to.
    pub fn digest(&self) -> String {
        crate::shard::hex(&Sha256::digest(self.to_json()))
    }

    pub fn read(path: &Path) -> Result<Self, PlanError> {
        let text = std::fs::read(path).map_err(|source| PlanError::Io {
            path: path.into(),
            source,
        })?;
        serde_json::from_slice(&text).map_err(|source| PlanError::Parse {
            path: path.into(),
            source,
        })
    }

    /// The first setting (dotted key) whose value differs between this plan's configuration
    /// and `other`'s, with both values; `None` when the configurations agree.
    pub fn config_difference(&self, other: &JobPlan) -> Option<(String, String, String)> {
        first_difference("", &self.config, &other.config)
    }
}

fn first_difference(prefix: &str, a: &serde_json::Value, b: &serde_json::Value) -> Option<(String, String, String)> {
    use serde_json::Value;
    if let (Value::Object(a), Value::Object(b)) = (a, b) {
        let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
        for k in keys {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            let (x, y) = (a.get(k).unwrap_or(&Value::Null), b.get(k).unwrap_or(&Value::Null));
            if let Some(d) = first_difference(&key, x, y) {
                return Some(d);
            }
        }
        None
    } else if a != b {
        Some((prefix.to_string(), a.to_string(), b.to_string()))
    } else {
        None
    }
}

/// `units/<id>.json`: what a finished unit wrote. Shard entries' `first_sample` count from the
/// unit's first sample; the manifest offsets them.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct UnitRecord {
    pub unit: String,
    /// sha256 of the plan.json this unit was run from.
    pub plan: String,
    pub shards: Vec<ShardEntry>,
    pub objects: Vec<ObjectEntry>,
    pub skipped_objects: Vec<SkippedObject>,
    pub skipped_samples: Vec<SkippedSample>,
    /// The renderer that made the unit's noisy scans (`Renderer::name`: wgpu and its adapter,
    /// or the ray caster); absent for clean units. Scans of different renderers differ in
    /// their bytes, so a job run on machines that render differently says so.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub renderer: Option<String>,
}

pub fn unit_record_path(out: &Path, unit: &str) -> PathBuf {
    out.join(UNITS_DIR).join(format!("{unit}.json"))
}

impl UnitRecord {
    pub fn write(&self, out: &Path) -> std::io::Result<()> {
        let mut text = serde_json::to_string_pretty(self).expect("records serialise");
        text.push('\n');
        crate::shard::write_atomic(&unit_record_path(out, &self.unit), text.as_bytes())
    }

    /// The record of `unit` in `out` when it belongs to the plan with `digest` and every shard
    /// it names is there with its recorded size and sha256; `None` otherwise (the unit is run
    /// again).
    pub fn read_finished(out: &Path, unit: &str, digest: &str) -> Option<Self> {
        let text = std::fs::read(unit_record_path(out, unit)).ok()?;
        let record: Self = serde_json::from_slice(&text).ok()?;
        if record.plan != digest || record.unit != unit {
            return None;
        }
        for s in &record.shards {
            let path = out.join(&s.path);
            if std::fs::metadata(&path).ok()?.len() != s.bytes
                || crate::shard::split::file_sha256(&path).ok()? != s.sha256
            {
                return None;
            }
        }
        Some(record)
    }
}

impl UnitRecord {
    /// The record of `unit` in the bucket when it belongs to the plan with `digest` and every
    /// shard it names is in `listing` with its recorded size (a record is uploaded only after
    /// its shards, whole); `None` otherwise.
    pub fn read_finished_remote(
        remote: &crate::store::Remote,
        listing: &[crate::store::Listed],
        unit: &str,
        digest: &str,
    ) -> Result<Option<Self>, crate::store::StoreError> {
        let rel = format!("{UNITS_DIR}/{unit}.json");
        if !listing.iter().any(|o| o.rel == rel) {
            return Ok(None);
        }
        let Some(text) = remote.get(&rel)? else {
            return Ok(None);
        };
        let Ok(record) = serde_json::from_slice::<Self>(&text) else {
            return Ok(None);
        };
        if record.plan != digest || record.unit != unit {
            return Ok(None);
        }
        let whole = record
            .shards
            .iter()
            .all(|s| listing.iter().any(|o| o.rel == s.path && o.bytes == s.bytes));
        Ok(whole.then_some(record))
    }
}

/// The manifest's shard and object lists from every unit's record, in plan order, with each
/// shard's `first_sample` offset to its index within the split.
pub fn assemble(
    records: &[UnitRecord],
) -> (
    Vec<ShardEntry>,
    Vec<ObjectEntry>,
    Vec<SkippedObject>,
    Vec<SkippedSample>,
) {
    let mut next: BTreeMap<Split, u64> = BTreeMap::new();
    let mut shards: BTreeMap<Split, Vec<ShardEntry>> = BTreeMap::new();
    let (mut objects, mut skipped_objects, mut skipped_samples) = (Vec::new(), Vec::new(), Vec::new());
    for r in records {
        for s in &r.shards {
            let first = next.entry(s.split).or_insert(0);
            let mut s = s.clone();
            s.first_sample += *first;
            shards.entry(s.split).or_default().push(s);
        }
        for s in &r.shards {
            *next.get_mut(&s.split).expect("set above") += s.samples;
        }
        objects.extend(r.objects.iter().cloned());
        skipped_objects.extend(r.skipped_objects.iter().cloned());
        skipped_samples.extend(r.skipped_samples.iter().cloned());
    }
    (
        shards.into_values().flatten().collect(),
        objects,
        skipped_objects,
        skipped_samples,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn objects(splits: &[Split]) -> Vec<PlannedObject> {
        splits
            .iter()
            .enumerate()
            .map(|(i, &split)| PlannedObject {
                id: format!("o{i}"),
                source: format!("x/o{i}/mobility.urdf"),
                category: "Box".into(),
                split,
                parts: 2,
            })
            .collect()
    }

    // Units pack whole objects of one split up to the shard size, in plan order; an object with
    // more poses than a shard holds is a unit of its own with several shards.
    #[test]
    fn units_pack_whole_objects_per_split() {
        use Split::{Test, Train};
        let plan = JobPlan::new(
            serde_json::json!({}),
            objects(&[Train, Train, Test, Train, Train, Test]),
            vec![],
            3,
            6,
        );
        let got: Vec<(&str, Vec<usize>, u32)> = plan
            .units
            .iter()
            .map(|u| (u.id.as_str(), u.objects.clone(), u.first_shard))
            .collect();
        // Two objects of 3 poses fill a shard of 6; a test object between train objects does
        // not break their unit.
        assert_eq!(
            got,
            vec![
                ("train-00000", vec![0, 1], 0),
                ("train-00001", vec![3, 4], 1),
                ("test-00000", vec![2, 5], 0),
            ]
        );
        let plan = JobPlan::new(
            serde_json::json!({}),
            objects(&[Train, Test, Train, Train]),
            vec![],
            3,
            6,
        );
        assert_eq!(plan.units[0].objects, vec![0, 2]);
        let big = JobPlan::new(serde_json::json!({}), objects(&[Train, Train]), vec![], 10, 4);
        assert_eq!(big.units.len(), 2);
        assert_eq!(big.units[1].first_shard, 3, "10 samples in shards of 4: 3 shards");
    }

    // Every unit goes to exactly one of N processes, the loads are within one unit's cost of
    // each other, and the assignment does not depend on anything but the plan.
    #[test]
    fn shards_split_units_once_and_balance_cost() {
        let splits: Vec<Split> = (0..23)
            .map(|i| if i % 5 == 0 { Split::Test } else { Split::Train })
            .collect();
        let plan = JobPlan::new(serde_json::json!({}), objects(&splits), vec![], 7, 16);
        for n in 1..=4 {
            let parts: Vec<Vec<usize>> = (0..n).map(|i| plan.units_of_shard(i, n)).collect();
            let mut all: Vec<usize> = parts.iter().flatten().copied().collect();
            all.sort_unstable();
            assert_eq!(all, (0..plan.units.len()).collect::<Vec<_>>());
            let loads: Vec<u64> = parts
                .iter()
                .map(|p| p.iter().map(|&u| plan.units[u].cost).sum())
                .collect();
            let max_cost = plan.units.iter().map(|u| u.cost).max().unwrap();
            assert!(
                loads.iter().max().unwrap() - loads.iter().min().unwrap() <= max_cost,
                "{loads:?}"
            );
            assert_eq!(parts, (0..n).map(|i| plan.units_of_shard(i, n)).collect::<Vec<_>>());
        }
    }

    #[test]
    fn config_difference_names_the_dotted_key() {
        let a = JobPlan::new(serde_json::json!({"points": 10, "d": {"x": 1}}), vec![], vec![], 1, 1);
        let mut b = a.clone();
        assert_eq!(a.config_difference(&b), None);
        b.config = serde_json::json!({"points": 10, "d": {"x": 2}});
        assert_eq!(a.config_difference(&b), Some(("d.x".into(), "1".into(), "2".into())));
    }

    // Shards of later units start where the split's earlier units ended.
    #[test]
    fn assembly_offsets_first_samples_per_split() {
        let shard = |path: &str, split, samples| ShardEntry {
            path: path.into(),
            split,
            samples,
            first_sample: 0,
            bytes: 1,
            sha256: String::new(),
        };
        let record = |unit: &str, shards| UnitRecord {
            unit: unit.into(),
            plan: String::new(),
            shards,
            objects: vec![],
            skipped_objects: vec![],
            skipped_samples: vec![],
            renderer: None,
        };
        let (shards, ..) = assemble(&[
            record("train-00000", vec![shard("train/shard-00000.mcap", Split::Train, 5)]),
            record("train-00001", vec![shard("train/shard-00001.mcap", Split::Train, 4)]),
            record("test-00000", vec![shard("test/shard-00000.mcap", Split::Test, 3)]),
        ]);
        let firsts: Vec<(&str, u64)> = shards.iter().map(|s| (s.path.as_str(), s.first_sample)).collect();
        assert_eq!(
            firsts,
            vec![
                ("train/shard-00000.mcap", 0),
                ("train/shard-00001.mcap", 5),
                ("test/shard-00000.mcap", 0)
            ]
        );
    }
}
