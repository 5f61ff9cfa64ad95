//! Reading shards back: each sample's `/cloud` (decoded by field name and offset, not by
//! assuming khfarm's layout), `/kinematics` record and `/tf` transforms. This is what `train`
//! and `eval` read; external trainers use the public MCAP libraries instead.

use std::path::{Path, PathBuf};

use foxglove::messages::{packed_element_field::NumericType, FrameTransforms, PointCloud};
use foxglove::Decode;
use sha2::{Digest, Sha256};

use super::{hex, CLOUD_TOPIC, KINEMATICS_TOPIC, TF_TOPIC};
use crate::dataset::KinematicsRecord;
use crate::scene::LabelledCloud;

#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: sha256 {found} does not match the manifest's {expected}")]
    Checksum {
        path: PathBuf,
        found: String,
        expected: String,
    },
    #[error("{path}: not a readable MCAP file: {source}")]
    Mcap { path: PathBuf, source: mcap::McapError },
    #[error("{path}: sample at log time {log_time}: {msg}")]
    Sample { path: PathBuf, log_time: u64, msg: String },
    #[error("sample {index} asked of a split of {len} samples")]
    OutOfRange { index: usize, len: usize },
}

/// One sample as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredSample {
    pub log_time: u64,
    pub record: KinematicsRecord,
    pub cloud: LabelledCloud,
    /// (parent frame, child frame) of every `/tf` transform, in order.
    pub frames: Vec<(String, String)>,
}

/// Reads every sample of one shard; with `sha256`, first checks the file against it.
pub fn read_shard(path: &Path, sha256: Option<&str>) -> Result<Vec<StoredSample>, ReadError> {
    let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
        path: path.into(),
        source,
    })?;
    if let Some(expected) = sha256 {
        let found = hex(&Sha256::digest(&bytes));
        if found != expected {
            return Err(ReadError::Checksum {
                path: path.into(),
                found,
                expected: expected.into(),
            });
        }
    }
    let mcap_err = |source| ReadError::Mcap {
        path: path.into(),
        source,
    };
    let mut out: Vec<StoredSample> = Vec::new();
    let mut current: Option<(u64, SampleBuilder)> = None;
    for message in mcap::MessageStream::new(&bytes).map_err(mcap_err)? {
        let message = message.map_err(mcap_err)?;
        let t = message.log_time;
        if current.as_ref().is_some_and(|(c, _)| *c != t) {
            let (c, builder) = current.take().unwrap();
            out.push(builder.finish(path, c)?);
        }
        let (_, builder) = current.get_or_insert_with(|| (t, SampleBuilder::default()));
        builder
            .add(&message.channel.topic, &message.data)
            .map_err(|msg| ReadError::Sample {
                path: path.into(),
                log_time: t,
                msg,
            })?;
    }
    if let Some((t, builder)) = current {
        out.push(builder.finish(path, t)?);
    }
    Ok(out)
}

/// Collects the messages of one sample (one log time) and decodes them.
#[derive(Default)]
pub struct SampleBuilder {
    cloud: Option<LabelledCloud>,
    record: Option<KinematicsRecord>,
    frames: Option<Vec<(String, String)>>,
}

impl SampleBuilder {
    /// Decodes a message of `topic`; topics other than `/cloud`, `/kinematics` and `/tf` are
    /// ignored.
    pub fn add(&mut self, topic: &str, data: &[u8]) -> Result<(), String> {
        match topic {
            CLOUD_TOPIC => self.cloud = Some(decode_cloud(data)?),
            KINEMATICS_TOPIC => {
                self.record = Some(serde_json::from_slice(data).map_err(|e| format!("/kinematics: {e}"))?)
            }
            TF_TOPIC => {
                let tf = FrameTransforms::decode(data).map_err(|e| format!("/tf: {e}"))?;
                self.frames = Some(
                    tf.transforms
                        .into_iter()
                        .map(|t| (t.parent_frame_id, t.child_frame_id))
                        .collect(),
                );
            }
            _ => {}
        }
        Ok(())
    }

    pub fn finish(self, path: &Path, log_time: u64) -> Result<StoredSample, ReadError> {
        match (self.cloud, self.record, self.frames) {
            (Some(cloud), Some(record), Some(frames)) => Ok(StoredSample {
                log_time,
                record,
                cloud,
                frames,
            }),
            _ => Err(ReadError::Sample {
                path: path.into(),
                log_time,
                msg: "missing /cloud, /kinematics or /tf".into(),
            }),
        }
    }
}

/// A foxglove.PointCloud with fields x, y, z (FLOAT32), instance (UINT16), motion (UINT8).
fn decode_cloud(data: &[u8]) -> Result<LabelledCloud, String> {
    let msg = PointCloud::decode(data).map_err(|e| format!("/cloud: {e}"))?;
    let field = |name: &str, ty: NumericType| -> Result<usize, String> {
        let f = msg
            .fields
            .iter()
            .find(|f| f.name == name)
            .ok_or_else(|| format!("/cloud has no field '{name}'"))?;
        if f.r#type != ty as i32 {
            return Err(format!(
                "/cloud field '{name}' has type {}, expected {:?}",
                f.r#type, ty
            ));
        }
        Ok(f.offset as usize)
    };
    let (x, y, z) = (
        field("x", NumericType::Float32)?,
        field("y", NumericType::Float32)?,
        field("z", NumericType::Float32)?,
    );
    let (instance, motion) = (
        field("instance", NumericType::Uint16)?,
        field("motion", NumericType::Uint8)?,
    );
    let stride = msg.point_stride as usize;
    if stride == 0
        || msg.data.len() % stride != 0
        || [x + 4, y + 4, z + 4, instance + 2, motion + 1]
            .iter()
            .any(|&end| end > stride)
    {
        return Err(format!(
            "/cloud: {} bytes do not hold points of stride {stride}",
            msg.data.len()
        ));
    }
    let n = msg.data.len() / stride;
    let mut cloud = LabelledCloud {
        points: Vec::with_capacity(n),
        part: Vec::with_capacity(n),
        motion: Vec::with_capacity(n),
    };
    for p in msg.data.chunks_exact(stride) {
        let f = |o: usize| f32::from_le_bytes([p[o], p[o + 1], p[o + 2], p[o + 3]]);
        cloud.points.push([f(x), f(y), f(z)]);
        cloud.part.push(u16::from_le_bytes([p[instance], p[instance + 1]]));
        cloud.motion.push(p[motion]);
    }
    Ok(cloud)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{catalog_object_samples, SampleOptions, Split};
    use crate::shard::{ShardEntry, ShardOptions, SplitWriter};

    /// `samples` written in order as the train split of `out`; the shards written.
    fn write_train_split(
        out: &std::path::Path,
        opts: ShardOptions,
        samples: &[crate::dataset::Sample],
    ) -> Vec<ShardEntry> {
        train_writer(out, opts, samples).finish().unwrap()
    }

    /// A train-split writer of `out` that has written `samples`, in order, not yet finished.
    fn train_writer(out: &std::path::Path, opts: ShardOptions, samples: &[crate::dataset::Sample]) -> SplitWriter {
        let mut writer = SplitWriter::new(out, Split::Train, opts);
        for s in samples {
            writer.write(s).unwrap();
        }
        writer
    }

    // Round trip: samples of a catalog object written into two shards read back equal, in order,
    // with the manifest's checksums; a corrupted shard is refused.
    #[test]
    fn shards_read_back_what_was_written() {
        let tmp = tempfile::tempdir().unwrap();
        let opts = SampleOptions {
            poses: 3,
            points: 700,
            ..Default::default()
        };
        let (model, samples) = catalog_object_samples(tmp.path(), 3, 2, 2, &opts);
        assert_eq!(samples.len(), 3);
        let out = tmp.path().join("out");
        let shards = write_train_split(
            &out,
            ShardOptions {
                shard_samples: 2,
                ..Default::default()
            },
            &samples,
        );
        assert_eq!(shards.iter().map(|s| s.samples).collect::<Vec<_>>(), vec![2, 1]);
        let mut read = Vec::new();
        for s in &shards {
            read.extend(read_shard(&out.join(&s.path), Some(&s.sha256)).unwrap());
        }
        assert_eq!(read.len(), 3);
        for (i, (r, s)) in read.iter().zip(&samples).enumerate() {
            assert_eq!(
                r.log_time,
                (i % 2) as u64 * 1_000_000_000,
                "log times count within a shard"
            );
            assert_eq!(r.record, s.record);
            assert_eq!(r.cloud, s.cloud);
            assert_eq!(r.frames.len(), model.links.len() - 1);
        }
        let path = out.join(&shards[0].path);
        let mut bytes = std::fs::read(&path).unwrap();
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0xff;
        std::fs::write(&path, &bytes).unwrap();
        assert!(matches!(
            read_shard(&path, Some(&shards[0].sha256)),
            Err(ReadError::Checksum { .. })
        ));
    }

    // A shard that filled while the writer went on is under its name once the writer is closed
    // (it does not wait for the unit's end); the last shard is complete but only a temporary
    // until `commit` puts it there, with the bytes and sha256 the entries already gave, in
    // order, and no temporary left behind.
    #[test]
    fn closed_shards_appear_under_their_names_only_on_commit() {
        let tmp = tempfile::tempdir().unwrap();
        let opts = SampleOptions {
            poses: 3,
            points: 500,
            ..Default::default()
        };
        let (_, samples) = catalog_object_samples(tmp.path(), 3, 4, 2, &opts);
        // Two shards (one full), then three (two full, the second's commit started while the
        // first's may still run).
        for (shard_samples, shards) in [(2, 2usize), (1, 3)] {
            let out = tmp.path().join(format!("out-{shard_samples}"));
            let shard_opts = ShardOptions {
                shard_samples,
                ..Default::default()
            };
            let closed = train_writer(&out, shard_opts, &samples).close().unwrap();
            let entries = closed.entries().to_vec();
            assert_eq!(entries.len(), shards);
            let names = || -> Vec<String> {
                let mut names: Vec<String> = std::fs::read_dir(out.join("train"))
                    .unwrap()
                    .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                    .collect();
                names.sort();
                names
            };
            let named: Vec<String> = (0..shards).map(|k| format!("shard-{k:05}.mcap")).collect();
            let before = names();
            assert_eq!(before.len(), shards);
            let last_tmp = format!(".shard-{:05}.mcap.", shards - 1);
            assert!(
                before[0].starts_with(&last_tmp) && before[0].ends_with(".tmp") && before[1..] == named[..shards - 1],
                "the full shards under their names, the last a temporary, before the commit: {before:?}"
            );
            assert_eq!(closed.commit().unwrap(), entries);
            assert_eq!(names(), named);
            let read: Vec<_> = entries
                .iter()
                .flat_map(|e| {
                    assert_eq!(std::fs::metadata(out.join(&e.path)).unwrap().len(), e.bytes);
                    read_shard(&out.join(&e.path), Some(&e.sha256)).unwrap()
                })
                .collect();
            assert_eq!(read.len(), samples.len());
        }
    }

    // zstd levels go through the mcap crate's u32 as zstd's own: a negative level writes other,
    // larger chunks than level 1 (so it was not clamped to a default), level 5 smaller ones,
    // and every level's shard reads back the same samples (through the chunks' CRCs).
    #[test]
    fn every_zstd_level_reads_back_the_same_samples_negative_levels_larger() {
        let tmp = tempfile::tempdir().unwrap();
        let opts = SampleOptions {
            poses: 4,
            points: 3000,
            ..Default::default()
        };
        let (_, samples) = catalog_object_samples(tmp.path(), 5, 2, 2, &opts);
        let write = |level: i32| {
            let out = tmp.path().join(format!("level{level}"));
            let shard = write_train_split(
                &out,
                ShardOptions {
                    zstd_level: level,
                    ..Default::default()
                },
                &samples,
            )
            .remove(0);
            let read = read_shard(&out.join(&shard.path), Some(&shard.sha256)).unwrap();
            assert_eq!(read.len(), samples.len());
            for (r, s) in read.iter().zip(&samples) {
                assert_eq!(r.cloud, s.cloud, "level {level}");
                assert_eq!(r.record, s.record, "level {level}");
            }
            shard.bytes
        };
        let (fast, default, five) = (write(-3), write(1), write(5));
        assert!(fast > default, "level -3: {fast} bytes, level 1: {default}");
        assert!(five < default, "level 5: {five} bytes, level 1: {default}");
        let fastest = write(crate::shard::ZSTD_MIN_LEVEL);
        assert!(fastest >= fast, "level -7: {fastest} bytes, level -3: {fast}");
    }
}
