//! The learning half of the method (issue 4). So far the parts that need no network: the
//! minimum-spanning-tree hierarchy, Hungarian matching, the method's metrics, PointNet++'s
//! farthest-point sampling and ball query, and the graph examples built from stored samples.
//! The burn models, datasets and training will live here too, and only here.

pub mod ae;
pub mod backend;
pub mod checkpoint;
pub mod gnn;
pub mod gnn_train;
pub mod graph_data;
pub mod hierarchy;
pub mod matching;
pub mod metrics;
pub mod paper;
pub mod sampling;
pub mod seg;

/// Visits every stored sample of `split` in the dataset at `data_dir`, shard by shard
/// (checksums verified), so that callers keep only what they derive from each sample.
pub fn for_each_sample(data_dir: &std::path::Path, split: crate::dataset::Split, mut visit: impl FnMut(crate::shard::reader::StoredSample)) -> anyhow::Result<()> {
    let manifest = crate::shard::manifest::Manifest::read(&data_dir.join("manifest.json"))?;
    for shard in manifest.shards.iter().filter(|s| s.split == split) {
        let path = data_dir.join(&shard.path);
        for sample in crate::shard::reader::read_shard(&path, Some(&shard.sha256)).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))? {
            visit(sample);
        }
    }
    Ok(())
}
