//! Datasets that stream from disk (burn's `Dataset` trait): memory does not grow with the
//! dataset.
//!
//! - `ShardDataset`: one split of a dataset folder, random access by sample index
//!   (`shard::split::SplitReader`: only MCAP summaries are held; a read decompresses one
//!   chunk). Used in order, to prepare the stages' datasets and to evaluate.
//! - `DiskDataset<T>`: items derived from samples (a part's points, an encoded graph, ...)
//!   written once as MessagePack records to a file in the run folder, read back by offset.
//!   Training draws items in a seeded order from it; only the offsets stay in memory.

use std::fs::File;
use std::io::Write;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

use burn::data::dataset::Dataset;

use crate::dataset::Split;
use crate::shard::reader::{ReadError, StoredSample};
use crate::shard::split::SplitReader;

/// One split of a dataset folder as a random-access burn `Dataset` of stored samples (see
/// `shard::split::SplitReader`).
pub struct ShardDataset(SplitReader);

impl ShardDataset {
    pub fn open(data_dir: &Path, split: Split) -> anyhow::Result<Self> {
        Ok(Self(SplitReader::open(data_dir, split)?))
    }
}

impl Dataset<StoredSample, ReadError> for ShardDataset {
    fn get(&self, index: usize) -> Result<StoredSample, ReadError> {
        self.0.get(index)
    }

    fn len(&self) -> usize {
        self.0.len()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DiskError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: item {index}: {msg}")]
    Decode { path: PathBuf, index: usize, msg: String },
}

/// Items written once to a file (MessagePack records), read back by index; the file is removed
/// when the dataset is dropped.
pub struct DiskDataset<T> {
    path: PathBuf,
    file: File,
    /// Start of every record, and the end of the last.
    offsets: Vec<u64>,
    _item: std::marker::PhantomData<fn() -> T>,
}

/// Writes the items of a `DiskDataset`; the file is removed if the writer is dropped unfinished
/// (a stage that fails while preparing leaves nothing behind).
pub struct DiskWriter<T> {
    /// The file and its writer, until `finish`.
    open: Option<(PathBuf, std::io::BufWriter<File>)>,
    offsets: Vec<u64>,
    _item: std::marker::PhantomData<fn(T)>,
}

impl<T: serde::Serialize> DiskWriter<T> {
    pub fn create(path: &Path) -> Result<Self, DiskError> {
        let file = File::options()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(path)
            .map_err(|source| DiskError::Io {
                path: path.into(),
                source,
            })?;
        Ok(Self {
            open: Some((path.into(), std::io::BufWriter::new(file))),
            offsets: vec![0],
            _item: Default::default(),
        })
    }

    pub fn push(&mut self, item: &T) -> Result<(), DiskError> {
        let index = self.len();
        let (path, out) = self.open.as_mut().expect("open until finish");
        let bytes = rmp_serde::to_vec(item).map_err(|e| DiskError::Decode {
            path: path.clone(),
            index,
            msg: e.to_string(),
        })?;
        out.write_all(&bytes).map_err(|source| DiskError::Io {
            path: path.clone(),
            source,
        })?;
        self.offsets.push(self.offsets.last().unwrap() + bytes.len() as u64);
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.offsets.len() - 1
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn finish(mut self) -> Result<DiskDataset<T>, DiskError> {
        let (path, out) = self.open.take().expect("open until finish");
        let file = match out.into_inner() {
            Ok(file) => file,
            Err(e) => {
                let _ = std::fs::remove_file(&path);
                return Err(DiskError::Io {
                    path,
                    source: e.into_error(),
                });
            }
        };
        Ok(DiskDataset {
            path,
            file,
            offsets: std::mem::take(&mut self.offsets),
            _item: Default::default(),
        })
    }
}

impl<T> Drop for DiskWriter<T> {
    fn drop(&mut self) {
        if let Some((path, _)) = self.open.take() {
            let _ = std::fs::remove_file(path);
        }
    }
}

impl<T> Drop for DiskDataset<T> {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

impl<T: serde::de::DeserializeOwned + Send + Sync> Dataset<T, DiskError> for DiskDataset<T> {
    fn get(&self, index: usize) -> Result<T, DiskError> {
        let (Some(&start), Some(&end)) = (self.offsets.get(index), self.offsets.get(index + 1)) else {
            return Err(DiskError::Decode {
                path: self.path.clone(),
                index,
                msg: format!("out of range ({} items)", self.len()),
            });
        };
        let mut bytes = vec![0u8; (end - start) as usize];
        self.file
            .read_exact_at(&mut bytes, start)
            .map_err(|source| DiskError::Io {
                path: self.path.clone(),
                source,
            })?;
        rmp_serde::from_slice(&bytes).map_err(|e| DiskError::Decode {
            path: self.path.clone(),
            index,
            msg: e.to_string(),
        })
    }

    fn len(&self) -> usize {
        self.offsets.len() - 1
    }
}

/// A seeded permutation of `0..len` for `epoch`, from `seed` and a stage's `key` (the same
/// whatever epoch training resumes at).
pub fn epoch_order(len: usize, seed: u64, key: &[u64], epoch: usize) -> Vec<usize> {
    use rand::seq::SliceRandom;
    use rand::SeedableRng;
    let words: Vec<u64> = key.iter().copied().chain([epoch as u64]).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(crate::kinematics::pose::derive_seed(seed, &words));
    let mut order: Vec<usize> = (0..len).collect();
    order.shuffle(&mut rng);
    order
}

/// Turns a stored sample about the object frame's z axis (up) by `angle_rad`: its points and
/// every part's and joint's axis and origin, so that it is the same object seen standing at
/// another heading (`eval --turn-deg`). Labels, tree and graph are unchanged.
pub fn turn_about_z(sample: &mut crate::shard::reader::StoredSample, angle_rad: f64) {
    let (sin, cos) = angle_rad.sin_cos();
    let turn = |v: [f64; 3]| [cos * v[0] - sin * v[1], sin * v[0] + cos * v[1], v[2]];
    let (sin32, cos32) = (sin as f32, cos as f32);
    for p in &mut sample.cloud.points {
        *p = [cos32 * p[0] - sin32 * p[1], sin32 * p[0] + cos32 * p[1], p[2]];
    }
    for part in &mut sample.record.parts {
        part.axis = part.axis.map(turn);
        part.origin = part.origin.map(turn);
        for joint in &mut part.joints {
            joint.axis = turn(joint.axis);
            joint.origin = turn(joint.origin);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Items come back as written, by index; the file goes with the dataset.
    #[test]
    fn disk_dataset_round_trip() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("items.tmp");
        let items: Vec<Vec<[f32; 3]>> = (0..4)
            .map(|k| (0..k + 1).map(|i| [i as f32, k as f32, 0.5]).collect())
            .collect();
        let mut writer = DiskWriter::create(&path).unwrap();
        for item in &items {
            writer.push(item).unwrap();
        }
        let data = writer.finish().unwrap();
        assert_eq!(data.len(), 4);
        for i in [3, 1, 0, 2] {
            assert_eq!(data.get(i).unwrap(), items[i]);
        }
        assert!(data.get(4).is_err());
        drop(data);
        assert!(!path.exists());
        // An unfinished writer leaves no file either.
        let mut writer = DiskWriter::create(&path).unwrap();
        writer.push(&items[0]).unwrap();
        drop(writer);
        assert!(!path.exists());
    }

    #[test]
    fn epoch_orders_are_seeded_permutations() {
        let a = epoch_order(50, 7, &[1], 3);
        let mut sorted = a.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..50).collect::<Vec<_>>());
        assert_eq!(a, epoch_order(50, 7, &[1], 3));
        assert_ne!(a, epoch_order(50, 7, &[1], 4));
        assert_ne!(a, epoch_order(50, 7, &[2], 3));
    }
}
