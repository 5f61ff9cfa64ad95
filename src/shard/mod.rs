//! The only MCAP code: sharded writers for samples, the message schemas, the manifest.
//!
//! Per sample, three messages at log time `index` seconds (`index` counts samples within the
//! shard, so times never come from the wall clock and a shard's bytes depend only on its own
//! samples: a work unit writes its shards without knowing what other units wrote):
//! - `/cloud`: `foxglove.PointCloud` (protobuf), fields x, y, z (FLOAT32), instance (UINT16),
//!   motion (UINT8), 15 bytes a point, in the object (root link) frame;
//! - `/kinematics`: JSON (schema `khfarm.Kinematics`, JSON Schema in `KINEMATICS_SCHEMA`);
//! - `/tf`: `foxglove.FrameTransforms`, parent_from_child for every link.
//!
//! Shards are written under a temporary name, fsynced, then renamed; zstd runs single-threaded
//! so the bytes depend on the inputs alone.

pub mod manifest;
pub mod prediction;
pub mod reader;
pub mod split;
pub mod temp;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use foxglove::messages::{
    packed_element_field::NumericType, CameraCalibration, FrameTransform, FrameTransforms, PackedElementField,
    PointCloud, Pose, Quaternion, RawImage, Timestamp, Vector3,
};
use foxglove::Encode;
use sha2::{Digest, Sha256};

use crate::dataset::{Sample, SavedView, Split};
pub use manifest::{Manifest, ShardEntry};

pub const CLOUD_TOPIC: &str = "/cloud";
pub const KINEMATICS_TOPIC: &str = "/kinematics";
pub const TF_TOPIC: &str = "/tf";
pub const DEPTH_TOPIC: &str = "/depth";
pub const CAMERA_INFO_TOPIC: &str = "/camera_info";
pub const KINEMATICS_SCHEMA_NAME: &str = "khfarm.Kinematics";
/// Bytes per point in `/cloud`.
pub const POINT_STRIDE: u32 = 15;

#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    #[error("cannot write {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("MCAP error in {path}: {source}")]
    Mcap { path: PathBuf, source: mcap::McapError },
}

/// How MCAP chunks are compressed (the MCAP spec's choices; every MCAP reader reads all three).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ShardCompression {
    /// zstd at `zstd_level`: the smallest files.
    #[default]
    Zstd,
    /// LZ4 frames: faster to write and read, larger files.
    Lz4,
    /// Uncompressed chunks.
    None,
}

impl ShardCompression {
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// Options of the shard writer. Every field documents its default.
#[derive(Debug, Clone)]
pub struct ShardOptions {
    /// Samples per shard file. Default: 256.
    pub shard_samples: usize,
    /// Chunk compression. Default: zstd.
    pub compression: ShardCompression,
    /// zstd level, `ZSTD_MIN_LEVEL..=ZSTD_MAX_LEVEL`. Default: 1 (level 3 costs 20% more time
    /// for 7% smaller float clouds; the negative levels trade bytes for speed: README,
    /// "Performance").
    pub zstd_level: i32,
    /// Add `/depth` (foxglove.RawImage, 32FC1) and `/camera_info` (foxglove.CameraCalibration)
    /// per view, and the cameras in `/tf`. Default: false.
    pub save_depth: bool,
    /// Uncompressed bytes per MCAP chunk (the unit a random-access reader decompresses).
    /// Default: 384 KiB. A chunk closes after the message that crosses it, so with clouds of up
    /// to about 10,000 points (150 KB) a chunk stays within what zstd's streaming encoder
    /// buffers contiguously at level 1 (its 512 KiB window plus a 128 KiB block): every block
    /// is then compressed by zstd's plain fast path instead of its slower external-dictionary
    /// one, which 4 MiB chunks took after each wrap of that buffer (README, "Performance").
    /// The window is the same, so the files are about as small (0.1 % larger, measured).
    pub chunk_bytes: u64,
}

/// The zstd levels `generate --zstd-level` accepts: zstd's negative ("fast") levels down to -7,
/// beyond which the clouds' bytes barely compress, and its ordinary levels up to 22.
pub const ZSTD_MIN_LEVEL: i32 = -7;
pub const ZSTD_MAX_LEVEL: i32 = 22;
/// The default zstd level (`ShardOptions::zstd_level`).
pub const ZSTD_DEFAULT_LEVEL: i32 = 1;

/// The `u32` that the mcap crate's `WriteOptions::compression_level` wants for a zstd level:
/// mcap 0.26 hands it to zstd as `level as i32` (`ChunkWriter::zstd_encoder`), so a negative
/// level goes through as its two's-complement bits. A unit test writes a negative level and
/// checks that the chunks are larger than level 1's and decode to the same messages, so an mcap
/// release that clamped or rejected it would fail there.
fn mcap_zstd_level(level: i32) -> u32 {
    level as u32
}

impl Default for ShardOptions {
    fn default() -> Self {
        Self {
            shard_samples: 256,
            compression: ShardCompression::Zstd,
            zstd_level: ZSTD_DEFAULT_LEVEL,
            save_depth: false,
            chunk_bytes: 384 << 10,
        }
    }
}

/// The shard file behind the MCAP writer: every byte goes through sha256 on its way out, so the
/// digest needs no second pass over the file. The writer never seeks (`disable_seeking`: each
/// chunk is assembled in memory, 384 KiB by default, then written once), so the bytes hashed are
/// the bytes in the file.
struct HashingFile {
    out: BufWriter<File>,
    sha256: Sha256,
    bytes: u64,
}

impl Write for HashingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.out.write(buf)?;
        self.sha256.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

struct OpenShard {
    writer: mcap::Writer<mcap::write::NoSeek<HashingFile>>,
    tmp: PathBuf,
    path: PathBuf,
    cloud: u16,
    kinematics: u16,
    tf: u16,
    /// `/depth` and `/camera_info`, when depth is saved.
    depth: Option<(u16, u16)>,
    samples: usize,
    first_sample: u64,
}

/// A shard written whole to its temporary, not yet durable: [`ClosedShard::commit`] syncs it
/// and renames it into place.
struct ClosedShard {
    file: File,
    tmp: PathBuf,
    path: PathBuf,
}

impl ClosedShard {
    /// Syncs the shard's bytes to disk, then renames it from its temporary into place: a shard
    /// is under its name only once its bytes are durable.
    fn commit(self) -> Result<(), ShardError> {
        let io = |source| ShardError::Io {
            path: self.tmp.clone(),
            source,
        };
        self.file.sync_all().map_err(io)?;
        drop(self.file);
        std::fs::rename(&self.tmp, &self.path).map_err(io)
    }
}

/// Every shard a [`SplitWriter`] wrote, closed (their entries, sizes and sha256 known). The
/// shards that filled while the writer went on are already under their names; the last one is
/// not yet synced to disk or renamed into place. `commit` does both, so that it can run on a
/// thread of its own while the caller goes on: the sync is a wait on the disk (about 50 ms for
/// a 30 MB shard on this project's VM), not work for a core.
pub struct ClosedShards {
    entries: Vec<ShardEntry>,
    last: Option<ClosedShard>,
}

impl ClosedShards {
    /// The shards' entries, in order, as the manifest will name them.
    pub fn entries(&self) -> &[ShardEntry] {
        &self.entries
    }

    /// Syncs the last shard's bytes to disk, then renames it from its temporary into place (a
    /// shard is under its name only once its bytes are durable). Returns every entry.
    pub fn commit(self) -> Result<Vec<ShardEntry>, ShardError> {
        if let Some(last) = self.last {
            last.commit()?;
        }
        Ok(self.entries)
    }
}

/// Writes samples of one split into `dir/shard-NNNNN.mcap`, in the order given, numbering
/// shards from `first_shard` (a work unit's first planned shard).
pub struct SplitWriter {
    out_root: PathBuf,
    split: Split,
    opts: ShardOptions,
    open: Option<OpenShard>,
    next_index: u64,
    first_shard: u32,
    shards: Vec<ShardEntry>,
    /// The latest full shard, closed: committed when the next shard starts (the writer goes
    /// on) or by [`ClosedShards::commit`] (the writer was closed).
    closed: Option<ClosedShard>,
    /// Commits of earlier full shards, each on a thread of its own; `close` waits for them. A
    /// full shard so waits at most one sample before it is on its way under its name, however
    /// long its unit runs (a temporary untouched for long is another host's sweep's to remove).
    committing: Vec<std::thread::JoinHandle<Result<(), ShardError>>>,
}

impl SplitWriter {
    pub fn new(out_root: &Path, split: Split, opts: ShardOptions) -> Self {
        Self::numbered_from(out_root, split, opts, 0)
    }

    /// A writer whose first shard is `shard-{first_shard}`; its entries' `first_sample` count
    /// from 0 (the manifest offsets them by the samples of the split's earlier units).
    pub fn numbered_from(out_root: &Path, split: Split, opts: ShardOptions, first_shard: u32) -> Self {
        Self {
            out_root: out_root.to_path_buf(),
            split,
            opts,
            open: None,
            next_index: 0,
            first_shard,
            shards: Vec::new(),
            closed: None,
            committing: Vec::new(),
        }
    }

    pub fn samples_written(&self) -> u64 {
        self.next_index
    }

    pub fn write(&mut self, sample: &Sample) -> Result<(), ShardError> {
        if self.open.is_none() {
            if let Some(full) = self.closed.take() {
                self.join_finished_commits()?;
                self.committing.push(std::thread::spawn(move || full.commit()));
            }
            self.open = Some(self.start_shard()?);
        }
        let shard = self.open.as_mut().unwrap();
        let index = shard.samples as u64;
        let mcap_err = |source| ShardError::Mcap {
            path: shard.tmp.clone(),
            source,
        };
        let log_time = index * 1_000_000_000;
        let stamp = Timestamp::new(index as u32, 0);
        let header = |channel_id| mcap::records::MessageHeader {
            channel_id,
            sequence: index as u32,
            log_time,
            publish_time: log_time,
        };
        let root_frame = sample.link_names[0].clone();
        shard
            .writer
            .write_to_known_channel(&header(shard.cloud), &encode_cloud(sample, stamp, &root_frame))
            .map_err(mcap_err)?;
        let json = serde_json::to_vec(&sample.record).expect("records serialise");
        shard
            .writer
            .write_to_known_channel(&header(shard.kinematics), &json)
            .map_err(mcap_err)?;
        shard
            .writer
            .write_to_known_channel(&header(shard.tf), &encode_tf(sample, stamp))
            .map_err(mcap_err)?;
        if let Some((depth, info)) = shard.depth {
            for (v, view) in sample.views.iter().enumerate() {
                let (image, calibration) = encode_view(view, v, stamp);
                shard
                    .writer
                    .write_to_known_channel(&header(depth), &image)
                    .map_err(mcap_err)?;
                shard
                    .writer
                    .write_to_known_channel(&header(info), &calibration)
                    .map_err(mcap_err)?;
            }
        }
        shard.samples += 1;
        self.next_index += 1;
        if shard.samples >= self.opts.shard_samples {
            self.finish_shard()?;
        }
        Ok(())
    }

    /// Closes the last shard, makes every shard durable under its name, and returns them all,
    /// in order.
    pub fn finish(self) -> Result<Vec<ShardEntry>, ShardError> {
        self.close()?.commit()
    }

    /// Closes the last shard, waits for the earlier ones' commits, and hands every shard back,
    /// the last one written but not yet committed.
    pub fn close(mut self) -> Result<ClosedShards, ShardError> {
        self.finish_shard()?;
        for commit in self.committing.drain(..) {
            commit.join().expect("a shard's commit does not panic")?;
        }
        Ok(ClosedShards {
            entries: self.shards,
            last: self.closed,
        })
    }

    /// Joins the full shards' commits that are done (a unit of many shards so holds few
    /// threads), returning the first one's error.
    fn join_finished_commits(&mut self) -> Result<(), ShardError> {
        let mut i = 0;
        while i < self.committing.len() {
            if self.committing[i].is_finished() {
                self.committing
                    .swap_remove(i)
                    .join()
                    .expect("a shard's commit does not panic")?;
            } else {
                i += 1;
            }
        }
        Ok(())
    }

    fn start_shard(&self) -> Result<OpenShard, ShardError> {
        let dir = self.out_root.join(self.split.name());
        std::fs::create_dir_all(&dir).map_err(|source| ShardError::Io {
            path: dir.clone(),
            source,
        })?;
        let name = format!("shard-{:05}.mcap", self.first_shard as usize + self.shards.len());
        let path = dir.join(&name);
        // This writer's own temporary: a duplicate of this unit writing at once (a restarted
        // task beside a live one) must not write into the same file.
        let tmp = temp::temp_path(&path);
        let file = File::create(&tmp).map_err(|source| ShardError::Io {
            path: tmp.clone(),
            source,
        })?;
        let mcap_err = |source| ShardError::Mcap {
            path: tmp.clone(),
            source,
        };
        let options = mcap::WriteOptions::new()
            .compression(match self.opts.compression {
                ShardCompression::Zstd => Some(mcap::Compression::Zstd),
                ShardCompression::Lz4 => Some(mcap::Compression::Lz4),
                ShardCompression::None => None,
            })
            .compression_level(match self.opts.compression {
                ShardCompression::Zstd => mcap_zstd_level(self.opts.zstd_level),
                // lz4's level 1, as before the zstd level was a choice.
                ShardCompression::Lz4 | ShardCompression::None => 1,
            })
            .compression_threads(0)
            .profile("")
            .library(format!("khfarm {}", env!("CARGO_PKG_VERSION")))
            .chunk_size(Some(self.opts.chunk_bytes))
            .disable_seeking(true);
        let sink = HashingFile {
            out: BufWriter::new(file),
            sha256: Sha256::new(),
            bytes: 0,
        };
        let mut writer = mcap::Writer::with_options(mcap::write::NoSeek::new(sink), options).map_err(mcap_err)?;
        let no_meta = BTreeMap::new();
        let s_cloud = add_foxglove_schema::<PointCloud, _>(&mut writer).map_err(mcap_err)?;
        let s_tf = add_foxglove_schema::<FrameTransforms, _>(&mut writer).map_err(mcap_err)?;
        let s_kin = writer
            .add_schema(KINEMATICS_SCHEMA_NAME, "jsonschema", KINEMATICS_SCHEMA.as_bytes())
            .map_err(mcap_err)?;
        let cloud = writer
            .add_channel(s_cloud, CLOUD_TOPIC, "protobuf", &no_meta)
            .map_err(mcap_err)?;
        let kinematics = writer
            .add_channel(s_kin, KINEMATICS_TOPIC, "json", &no_meta)
            .map_err(mcap_err)?;
        let tf = writer
            .add_channel(s_tf, TF_TOPIC, "protobuf", &no_meta)
            .map_err(mcap_err)?;
        let depth = if self.opts.save_depth {
            let s_image = add_foxglove_schema::<RawImage, _>(&mut writer).map_err(mcap_err)?;
            let s_cal = add_foxglove_schema::<CameraCalibration, _>(&mut writer).map_err(mcap_err)?;
            Some((
                writer
                    .add_channel(s_image, DEPTH_TOPIC, "protobuf", &no_meta)
                    .map_err(mcap_err)?,
                writer
                    .add_channel(s_cal, CAMERA_INFO_TOPIC, "protobuf", &no_meta)
                    .map_err(mcap_err)?,
            ))
        } else {
            None
        };
        Ok(OpenShard {
            writer,
            tmp,
            path,
            cloud,
            kinematics,
            tf,
            depth,
            samples: 0,
            first_sample: self.next_index,
        })
    }

    fn finish_shard(&mut self) -> Result<(), ShardError> {
        let Some(mut shard) = self.open.take() else {
            return Ok(());
        };
        shard.writer.finish().map_err(|source| ShardError::Mcap {
            path: shard.tmp.clone(),
            source,
        })?;
        let io = |source| ShardError::Io {
            path: shard.tmp.clone(),
            source,
        };
        let sink = shard.writer.into_inner().into_inner();
        let (sha256, bytes) = (hex(&sink.sha256.finalize()), sink.bytes);
        let file = sink.out.into_inner().map_err(|e| io(e.into_error()))?;
        let rel = format!(
            "{}/{}",
            self.split.name(),
            shard.path.file_name().unwrap().to_string_lossy()
        );
        self.shards.push(ShardEntry {
            path: rel,
            split: self.split,
            samples: shard.samples as u64,
            first_sample: shard.first_sample,
            bytes,
            sha256,
        });
        debug_assert!(
            self.closed.is_none(),
            "a full shard is committed before the next starts"
        );
        self.closed = Some(ClosedShard {
            file,
            tmp: shard.tmp,
            path: shard.path,
        });
        Ok(())
    }
}

fn encode_cloud(sample: &Sample, stamp: Timestamp, frame: &str) -> Vec<u8> {
    let cloud = &sample.cloud;
    debug_assert!(cloud.part.len() == cloud.points.len() && cloud.motion.len() == cloud.points.len());
    // Sized once and filled point by point (no capacity check a field).
    let mut data = vec![0u8; cloud.points.len() * POINT_STRIDE as usize];
    for (((out, p), &part), &motion) in data
        .chunks_exact_mut(POINT_STRIDE as usize)
        .zip(&cloud.points)
        .zip(&cloud.part)
        .zip(&cloud.motion)
    {
        out[0..4].copy_from_slice(&p[0].to_le_bytes());
        out[4..8].copy_from_slice(&p[1].to_le_bytes());
        out[8..12].copy_from_slice(&p[2].to_le_bytes());
        out[12..14].copy_from_slice(&part.to_le_bytes());
        out[14] = motion;
    }
    let msg = PointCloud {
        timestamp: Some(stamp),
        frame_id: frame.into(),
        pose: Some(Pose {
            position: Some(Vector3 { x: 0.0, y: 0.0, z: 0.0 }),
            orientation: Some(Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }),
        }),
        point_stride: POINT_STRIDE,
        fields: vec![
            packed_field("x", 0, NumericType::Float32),
            packed_field("y", 4, NumericType::Float32),
            packed_field("z", 8, NumericType::Float32),
            packed_field("instance", 12, NumericType::Uint16),
            packed_field("motion", 14, NumericType::Uint8),
        ],
        data: data.into(),
    };
    protobuf(&msg)
}

fn encode_tf(sample: &Sample, stamp: Timestamp) -> Vec<u8> {
    let mut transforms = Vec::with_capacity(sample.link_names.len());
    for (i, name) in sample.link_names.iter().enumerate() {
        let Some(parent) = sample.link_parents[i] else { continue };
        let parent_from_link = sample.world_from_link[parent].inv_mul(&sample.world_from_link[i]);
        transforms.push(frame_transform(
            stamp,
            &sample.link_names[parent],
            name,
            &parent_from_link,
        ));
    }
    for (v, view) in sample.views.iter().enumerate() {
        transforms.push(frame_transform(
            stamp,
            &sample.link_names[0],
            &camera_frame(v),
            &view.camera.world_from_camera,
        ));
    }
    protobuf(&FrameTransforms { transforms })
}

/// `camera_NN`: the OpenCV optical frame of view NN (x right, y down, z forward).
pub fn camera_frame(view: usize) -> String {
    format!("camera_{view:02}")
}

fn frame_transform(
    stamp: Timestamp,
    parent: &str,
    child: &str,
    parent_from_child: &crate::kinematics::Iso,
) -> FrameTransform {
    let t = parent_from_child.translation.vector;
    let r = parent_from_child.rotation;
    FrameTransform {
        timestamp: Some(stamp),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 { x: t.x, y: t.y, z: t.z }),
        rotation: Some(Quaternion {
            x: r.i,
            y: r.j,
            z: r.k,
            w: r.w,
        }),
    }
}

fn encode_view(view: &SavedView, v: usize, stamp: Timestamp) -> (Vec<u8>, Vec<u8>) {
    let k = view.camera.intrinsics;
    let mut data = Vec::with_capacity(view.depth_m.len() * 4);
    for d in &view.depth_m {
        data.extend_from_slice(&d.to_le_bytes());
    }
    let image = RawImage {
        timestamp: Some(stamp),
        frame_id: camera_frame(v),
        width: k.width,
        height: k.height,
        encoding: "32FC1".into(),
        step: 4 * k.width,
        data: data.into(),
    };
    let calibration = CameraCalibration {
        timestamp: Some(stamp),
        frame_id: camera_frame(v),
        width: k.width,
        height: k.height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    };
    (protobuf(&image), protobuf(&calibration))
}

/// A foxglove message's protobuf bytes.
pub(crate) fn protobuf<M: Encode>(msg: &M) -> Vec<u8> {
    let mut buf = Vec::with_capacity(msg.encoded_len().unwrap_or(0));
    msg.encode(&mut buf).expect("a Vec grows");
    buf
}

/// Registers the schema of foxglove message type `M` with `writer`.
pub(crate) fn add_foxglove_schema<M: Encode, W: Write + std::io::Seek>(
    writer: &mut mcap::Writer<W>,
) -> Result<u16, mcap::McapError> {
    let schema = M::get_schema().expect("foxglove schema");
    writer.add_schema(&schema.name, &schema.encoding, &schema.data)
}

/// One field of a `foxglove.PointCloud` point.
pub(crate) fn packed_field(name: &str, offset: u32, ty: NumericType) -> PackedElementField {
    PackedElementField {
        name: name.into(),
        offset,
        r#type: ty as i32,
    }
}

pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// `write_atomic`, unless `path` already holds exactly `bytes` (a cache written by an earlier
/// run: the procedural catalog's URDFs and meshes are rewritten identically on every run,
/// and each atomic write costs two fsyncs and a rename).
pub fn write_atomic_unless_same(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    match std::fs::read(path) {
        Ok(existing) if existing == bytes => Ok(()),
        _ => write_atomic(path, bytes),
    }
}

/// Writes `bytes` to `path` atomically: temporary name in the same folder, fsync, rename.
/// The temporary is this write's own ([`temp::temp_path`]), so writers of the same file at once
/// (the farm's tasks filling one shared catalog cache, or threads) each rename a complete file
/// of their own and the last rename wins; a failed write removes its temporary file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let tmp = temp::temp_path(path);
    let written = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// JSON Schema of `/kinematics` messages (draft 2020-12).
pub const KINEMATICS_SCHEMA: &str = include_str!("kinematics.schema.json");

#[cfg(test)]
mod tests {
    use std::os::unix::fs::MetadataExt;

    // Same bytes: the file is left as it is (same inode: no temporary file renamed over it).
    // Other bytes, or no file: written.
    #[test]
    fn write_atomic_unless_same_rewrites_only_changed_files() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("a").join("mobility.urdf");
        super::write_atomic_unless_same(&path, b"<robot/>").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"<robot/>");
        let inode = std::fs::metadata(&path).unwrap().ino();
        super::write_atomic_unless_same(&path, b"<robot/>").unwrap();
        assert_eq!(std::fs::metadata(&path).unwrap().ino(), inode);
        super::write_atomic_unless_same(&path, b"<robot name=\"b\"/>").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"<robot name=\"b\"/>");
        assert_ne!(std::fs::metadata(&path).unwrap().ino(), inode);
        assert_eq!(
            std::fs::read_dir(path.parent().unwrap()).unwrap().count(),
            1,
            "no temporary left"
        );
    }

    // Writers of one file at once (threads here; processes take the same path, their ids
    // telling their temporary names apart) all succeed, the file ends as one writer's
    // complete bytes, and no temporary file is left.
    #[test]
    fn concurrent_writers_of_one_file_each_rename_their_own_temporary() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("mobility.urdf");
        let contents: Vec<Vec<u8>> = (0..8u8).map(|k| vec![k; 4096 + k as usize]).collect();
        std::thread::scope(|scope| {
            for bytes in &contents {
                let path = &path;
                scope.spawn(move || {
                    for _ in 0..40 {
                        super::write_atomic(path, bytes).unwrap();
                    }
                });
            }
        });
        let last = std::fs::read(&path).unwrap();
        assert!(contents.contains(&last), "a torn file of {} bytes", last.len());
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 1, "no temporary left");
    }
}
