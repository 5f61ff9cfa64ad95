//! `manifest.json`: the table of contents of a dataset folder. Everything in it is sorted or in
//! plan order, and nothing in it comes from the clock or the thread count, so the same job gives
//! the same bytes.

use serde::{Deserialize, Serialize};

use crate::dataset::Split;

pub const FORMAT: &str = "khfarm-shards";
/// 2: a sample's log time counts within its shard (1: within its split).
pub const FORMAT_VERSION: u32 = 2;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ShardEntry {
    /// Relative to the dataset folder, e.g. `train/shard-00000.mcap`.
    pub path: String,
    pub split: Split,
    pub samples: u64,
    /// Index within the split of the shard's first sample.
    pub first_sample: u64,
    pub bytes: u64,
    pub sha256: String,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ObjectEntry {
    pub id: String,
    pub category: String,
    pub source: String,
    pub split: Split,
    pub parts: usize,
    pub samples: u64,
    pub rejected_draws: u64,
    pub graph_violations: u64,
    /// The tree edges behind `graph_violations`, each explained (absent when there are none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub missing_tree_edges: Vec<crate::dataset::MissingTreeEdge>,
    /// Part pairs touching in the rest pose, which the interpenetration test cannot judge.
    pub touching_pairs_at_rest: usize,
    pub checked_pairs: usize,
    /// URDF defaults that ingest filled in.
    pub filled_defaults: Vec<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SkippedObject {
    pub id: String,
    pub source: String,
    pub reason: String,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SkippedSample {
    pub object: String,
    pub pose: u32,
    pub reason: String,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Totals {
    pub objects: usize,
    pub train_objects: usize,
    pub test_objects: usize,
    pub train_samples: u64,
    pub test_samples: u64,
    pub rejected_draws: u64,
    pub graph_violations: u64,
    pub skipped_objects: usize,
    pub skipped_samples: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Manifest {
    pub format: String,
    pub format_version: u32,
    pub khfarm_version: String,
    pub seed: u64,
    /// The resolved job configuration.
    pub config: serde_json::Value,
    pub totals: Totals,
    pub shards: Vec<ShardEntry>,
    pub objects: Vec<ObjectEntry>,
    pub skipped_objects: Vec<SkippedObject>,
    pub skipped_samples: Vec<SkippedSample>,
    /// The renderers that made the noisy scans, sorted (the units' records); absent for clean
    /// data. More than one means the scans' bytes depend on which machine ran which unit.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub renderers: Vec<String>,
}

impl Manifest {
    pub fn read(path: &std::path::Path) -> anyhow::Result<Self> {
        use anyhow::Context;
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("not a khfarm manifest: {}", path.display()))
    }
}
