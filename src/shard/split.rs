//! Random access to one split of a dataset folder: opening it checks every shard against the
//! manifest's sha256 (streamed, 1 MiB at a time) and reads only the MCAP summaries (chunk
//! indexes); `get(i)` reads and decompresses the one chunk (or the two) holding sample `i` and
//! decodes its `/cloud`, `/kinematics` and `/tf`. The last chunk decoded is kept, so reading
//! in order decompresses each chunk once; a random read costs a chunk (the default 384 KiB
//! chunks; README, "Performance").
//!
//! Sample `k` of a shard has log time `k` s (format version 2; in version 1 it was the sample's
//! index within the split, still read), which is how a sample is found in the chunk indexes
//! without reading message indexes (docs/FORMAT.md).

use std::collections::HashMap;
use std::fs::File;
use std::io::{Read, Seek};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use sha2::{Digest, Sha256};

use super::reader::{ReadError, SampleBuilder, StoredSample};
use crate::dataset::Split;

const NS_PER_SAMPLE: u64 = 1_000_000_000;

/// A chunk of one shard: the samples it holds messages of (indices within the split) and
/// where its record is.
#[derive(Debug, Clone)]
struct ChunkSpan {
    first: usize,
    last: usize,
    offset: u64,
    length: u64,
}

#[derive(Debug)]
struct ShardIndex {
    path: PathBuf,
    first: usize,
    /// Split index of the sample at log time 0: `first` (format 2) or 0 (format 1).
    time_origin: usize,
    samples: usize,
    topics: HashMap<u16, String>,
    chunks: Vec<ChunkSpan>,
}

/// The messages of one decompressed chunk: (log time, topic, payload).
struct DecodedChunk {
    shard: usize,
    chunk: usize,
    messages: Vec<(u64, String, Vec<u8>)>,
}

/// One split of a dataset folder, read by sample index.
pub struct SplitReader {
    shards: Vec<ShardIndex>,
    len: usize,
    last_chunk: Mutex<Option<DecodedChunk>>,
}

fn io_error(path: &Path) -> impl Fn(std::io::Error) -> ReadError + '_ {
    move |source| ReadError::Io {
        path: path.into(),
        source,
    }
}

/// sha256 of a file, read 1 MiB at a time.
pub fn file_sha256(path: &Path) -> Result<String, ReadError> {
    let mut file = File::open(path).map_err(io_error(path))?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file.read(&mut buf).map_err(io_error(path))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(crate::shard::hex(&hasher.finalize()))
}

/// The summary section of an MCAP file, read through seeks (not the whole file).
fn read_summary(path: &Path) -> Result<mcap::Summary, ReadError> {
    use mcap::sans_io::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
    let mut file = File::open(path).map_err(io_error(path))?;
    let size = file.metadata().map_err(io_error(path))?.len();
    let mcap_err = |source| ReadError::Mcap {
        path: path.into(),
        source,
    };
    let mut reader = SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(size));
    while let Some(event) = reader.next_event() {
        match event.map_err(mcap_err)? {
            SummaryReadEvent::ReadRequest(n) => {
                let read = file.read(reader.insert(n)).map_err(io_error(path))?;
                reader.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to).map_err(io_error(path))?;
                reader.notify_seeked(pos);
            }
        }
    }
    reader.finish().ok_or_else(|| ReadError::Sample {
        path: path.into(),
        log_time: 0,
        msg: "the MCAP file has no summary section (chunk indexes)".into(),
    })
}

impl SplitReader {
    /// Opens `split` of the dataset at `data_dir` (shards checked against the manifest).
    pub fn open(data_dir: &Path, split: Split) -> anyhow::Result<Self> {
        let manifest = crate::shard::manifest::Manifest::read(&data_dir.join("manifest.json"))?;
        let mut shards = Vec::new();
        for shard in manifest.shards.iter().filter(|s| s.split == split) {
            let path = data_dir.join(&shard.path);
            let found = file_sha256(&path)?;
            if found != shard.sha256 {
                return Err(ReadError::Checksum {
                    path,
                    found,
                    expected: shard.sha256.clone(),
                }
                .into());
            }
            let summary = read_summary(&path)?;
            let time_origin = if manifest.format_version >= 2 {
                shard.first_sample as usize
            } else {
                0
            };
            let topics = summary.channels.iter().map(|(&id, c)| (id, c.topic.clone())).collect();
            let mut chunks: Vec<ChunkSpan> = summary
                .chunk_indexes
                .iter()
                .map(|c| ChunkSpan {
                    first: time_origin + (c.message_start_time / NS_PER_SAMPLE) as usize,
                    last: time_origin + (c.message_end_time / NS_PER_SAMPLE) as usize,
                    offset: c.chunk_start_offset,
                    length: c.chunk_length,
                })
                .collect();
            chunks.sort_by_key(|c| (c.first, c.offset));
            let (first, samples) = (shard.first_sample as usize, shard.samples as usize);
            if let Some(c) = chunks.iter().find(|c| c.first < first || c.last >= first + samples) {
                anyhow::bail!(
                    "{}: a chunk holds samples {}..={}, outside the manifest's {}..{}",
                    path.display(),
                    c.first,
                    c.last,
                    first,
                    first + samples
                );
            }
            shards.push(ShardIndex {
                path,
                first,
                time_origin,
                samples,
                topics,
                chunks,
            });
        }
        shards.sort_by_key(|s| s.first);
        let mut len = 0;
        for s in &shards {
            anyhow::ensure!(s.first == len, "{}: the {split:?} split's shards do not cover its samples in order (shard starts at {}, expected {len})", data_dir.display(), s.first);
            len += s.samples;
        }
        Ok(Self {
            shards,
            len,
            last_chunk: Mutex::new(None),
        })
    }

    fn decode_chunk(&self, shard: usize, chunk: usize) -> Result<DecodedChunk, ReadError> {
        let s = &self.shards[shard];
        let c = &s.chunks[chunk];
        let path = s.path.as_path();
        let mcap_err = |source| ReadError::Mcap {
            path: path.into(),
            source,
        };
        let file = File::open(path).map_err(io_error(path))?;
        let mut bytes = vec![0u8; c.length as usize];
        file.read_exact_at(&mut bytes, c.offset).map_err(io_error(path))?;
        // A record: opcode (1 byte), length (8 bytes), body.
        let body = bytes.get(9..).ok_or_else(|| mcap_err(mcap::McapError::BadIndex))?;
        let (header, data) = match mcap::parse_record(mcap::records::op::CHUNK, body).map_err(mcap_err)? {
            mcap::records::Record::Chunk { header, data } => (header, data),
            _ => return Err(mcap_err(mcap::McapError::BadIndex)),
        };
        let mut messages = Vec::new();
        for record in mcap::read::ChunkReader::new(header, &data).map_err(mcap_err)? {
            if let mcap::records::Record::Message { header, data } = record.map_err(mcap_err)? {
                let topic = s
                    .topics
                    .get(&header.channel_id)
                    .ok_or_else(|| mcap_err(mcap::McapError::UnknownChannel(header.sequence, header.channel_id)))?;
                messages.push((header.log_time, topic.clone(), data.into_owned()));
            }
        }
        Ok(DecodedChunk { shard, chunk, messages })
    }
}

impl SplitReader {
    /// Sample `index` of the split (0 is the first of its first shard).
    pub fn get(&self, index: usize) -> Result<StoredSample, ReadError> {
        if index >= self.len {
            return Err(ReadError::OutOfRange { index, len: self.len });
        }
        let shard = self.shards.partition_point(|s| s.first + s.samples <= index);
        let s = &self.shards[shard];
        let log_time = (index - s.time_origin) as u64 * NS_PER_SAMPLE;
        let mut builder = SampleBuilder::default();
        let mut cache = self.last_chunk.lock().unwrap_or_else(|e| e.into_inner());
        for (k, _) in s
            .chunks
            .iter()
            .enumerate()
            .filter(|(_, c)| c.first <= index && index <= c.last)
        {
            if !cache.as_ref().is_some_and(|d| d.shard == shard && d.chunk == k) {
                *cache = Some(self.decode_chunk(shard, k)?);
            }
            for (t, topic, data) in &cache.as_ref().expect("decoded").messages {
                if *t == log_time {
                    builder.add(topic, data).map_err(|msg| ReadError::Sample {
                        path: s.path.clone(),
                        log_time,
                        msg,
                    })?;
                }
            }
        }
        builder.finish(&s.path, log_time)
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::SampleOptions;
    use crate::shard::{ShardOptions, SplitWriter};

    /// Five samples of a catalog object in shards of 3 and 2 samples, with 64 KiB chunks (so
    /// that a sample's messages straddle chunks), and the manifest that names them.
    fn dataset(dir: &Path) -> Vec<crate::dataset::Sample> {
        let opts = SampleOptions {
            poses: 5,
            points: 3000,
            ..Default::default()
        };
        let (_, samples) = crate::dataset::catalog_object_samples(dir, 3, 5, 0, &opts);
        let out = dir.join("data");
        let mut writer = SplitWriter::new(
            &out,
            Split::Train,
            ShardOptions {
                shard_samples: 3,
                chunk_bytes: 64 << 10,
                ..Default::default()
            },
        );
        for s in &samples {
            writer.write(s).unwrap();
        }
        let shards = writer.finish().unwrap();
        let totals = serde_json::json!({ "objects": 1, "train_objects": 1, "test_objects": 0, "train_samples": 5, "test_samples": 0, "rejected_draws": 0, "graph_violations": 0, "skipped_objects": 0, "skipped_samples": 0 });
        let manifest = serde_json::json!({ "format": "khfarm-shards", "format_version": 2, "khfarm_version": "test", "seed": 5, "config": {}, "totals": totals, "shards": shards, "objects": [], "skipped_objects": [], "skipped_samples": [] });
        std::fs::write(out.join("manifest.json"), serde_json::to_string(&manifest).unwrap()).unwrap();
        samples
    }

    // Random access returns what was written, in any order; chunks of 64 KiB hold a sample of
    // 45 KB of points in two (checked: some sample spans chunks); past the end is an error.
    #[test]
    fn split_reader_returns_every_sample_in_any_order() {
        let tmp = tempfile::tempdir().unwrap();
        let samples = dataset(tmp.path());
        let data = SplitReader::open(&tmp.path().join("data"), Split::Train).unwrap();
        assert_eq!(data.len(), 5);
        assert!(
            data.shards
                .iter()
                .flat_map(|s| s.chunks.windows(2))
                .any(|w| w[0].last == w[1].first),
            "some sample spans two chunks"
        );
        for i in [4, 0, 2, 3, 1, 2] {
            let got = data.get(i).unwrap();
            // Log times count within each shard (3 samples, then 2).
            assert_eq!(got.log_time, (i % 3) as u64 * NS_PER_SAMPLE);
            assert_eq!(got.record, samples[i].record);
            assert_eq!(got.cloud, samples[i].cloud);
        }
        assert!(matches!(data.get(5), Err(ReadError::OutOfRange { index: 5, len: 5 })));
        assert_eq!(
            SplitReader::open(&tmp.path().join("data"), Split::Test).unwrap().len(),
            0
        );
    }

    #[test]
    fn split_reader_refuses_a_shard_that_does_not_match_the_manifest() {
        let tmp = tempfile::tempdir().unwrap();
        dataset(tmp.path());
        let path = tmp.path().join("data/train/shard-00001.mcap");
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[100] ^= 1;
        std::fs::write(&path, bytes).unwrap();
        let err = SplitReader::open(&tmp.path().join("data"), Split::Train)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("shard-00001.mcap") && err.contains("sha256"), "{err}");
    }
}
