//! Command-line definitions (clap). Flags as given; `commands` resolves them into configs.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

/// khfarm: articulated-object datasets for learning kinematic hierarchies.
#[derive(Debug, Parser)]
#[command(name = "khfarm", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Generate labelled clean samples and write sharded MCAP train/test sets.
    Generate(GenerateArgs),
    /// Print the parsed kinematic model of a URDF or object folder.
    Inspect(InspectArgs),
    /// Scan one posed object with the simulated depth sensor; write EXR, PNG and PLY files.
    Scan(ScanArgs),
    /// Train from a dataset's train split (burn, CPU); resumes from RUN_DIR.
    Train(TrainArgs),
    /// Evaluate a trained run on a dataset's test split: the method's metrics per category.
    Eval(EvalArgs),
    /// Check a dataset folder: manifest against files (sizes, sha256), every message decoded,
    /// every sample's labels, tree, graph and joint values.
    Verify(VerifyArgs),
    /// Gather the work units of a job's shards (`generate --shard-index`) into one dataset.
    Merge(MergeArgs),
    /// One point cloud to a simulatable URDF: parts, tree, joint axes, pivots and limits.
    Infer(InferArgs),
    /// Run generation jobs submitted over HTTP and serve their shards while they run.
    Serve(ServeArgs),
}

/// `khfarm serve`: the farm as a service on one machine.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Where the queue, every job's spec, progress and output live; a restart resumes from it
    #[arg(long, value_name = "DIR")]
    pub data_dir: PathBuf,
    /// Address to listen on; a non-loopback address needs --token-file. Port 0 picks a free
    /// port (the first stdout line says which)
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:7878")]
    pub listen: std::net::SocketAddr,
    /// Jobs run at once
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub workers: usize,
    /// Threads of each running job (default: all cores / --workers)
    #[arg(long, value_name = "T")]
    pub threads_per_job: Option<usize>,
    /// A file holding the bearer token every request must carry
    #[arg(long, value_name = "FILE")]
    pub token_file: Option<PathBuf>,
    /// A folder job inputs may lie under (repeatable); without one, only catalog jobs
    #[arg(long, value_name = "DIR")]
    pub allow_input: Vec<PathBuf>,
    /// Largest request body, bytes
    #[arg(long, value_name = "BYTES", default_value_t = 64 * 1024)]
    pub max_body_bytes: usize,
    /// Most samples (objects x poses) one job may ask for
    #[arg(long, value_name = "N", default_value_t = 1_000_000)]
    pub max_job_samples: u64,
    /// Most jobs queued or running at once; more submissions get 429
    #[arg(long, value_name = "N", default_value_t = 64)]
    pub max_pending_jobs: usize,
    /// Log lines on stderr: `text` (key=value) or `json` (one object per line, for a log
    /// collector)
    #[arg(long, value_name = "FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
}

/// How `serve` writes its log lines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    Text,
    Json,
}

/// Training stages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Stage {
    /// The part autoencoder (PointNet encoder, Chamfer loss): the graph network's node encoder.
    Ae,
    /// The kinematic graph network (GraphSAGE + EdgePooling) on ground-truth parts; needs `ae`.
    Gnn,
    /// The part segmentation network (PointNet++ backbone, 24 instance masks, motion types).
    Seg,
    /// The learned joint head (an MLP scoring candidate axes and pivots) on ground-truth parts.
    Joint,
    /// Every stage in order: ae, gnn, seg, joint.
    All,
}

/// What a user changes from run to run; every network and training setting is in the train
/// configuration (`--config`, `learn::train_config`), whose defaults are the best measured.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// A dataset folder written by `khfarm generate`; repeatable (e.g. clean and noisy)
    #[arg(long, value_name = "DIR", required = true)]
    pub data: Vec<PathBuf>,
    /// The run folder: config.json, checkpoints, metrics.jsonl
    #[arg(long, value_name = "RUN_DIR")]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value = "all")]
    pub stage: Stage,
    /// A TOML file of `[ae|gnn|seg.model]` and `[ae|gnn|seg.train]` settings over the defaults
    /// (configs/ holds the README's ablations)
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Epochs in total of every stage run (a resumed run trains up to this many)
    /// [default: the config's: ae 8, gnn 30, seg 40]
    #[arg(long, value_name = "N")]
    pub epochs: Option<usize>,
    /// Seed of initialisation, batches, draws and augmentation of every stage [default: 0]
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
    /// Start every stage this run trains afresh from the trained weights of the same stage in
    /// another run (fine-tuning, e.g. a catalog run's seg on real scans): a fresh optimizer and
    /// learning-rate schedule over --epochs; the model configurations must match
    #[arg(long, value_name = "RUN_DIR")]
    pub init_from: Option<PathBuf>,
    /// burn backend (GPU ones only when built with their cargo feature)
    #[arg(long, value_enum, default_value = "flex")]
    pub backend: crate::learn::backend::Backend,
}

#[derive(Debug, Args)]
pub struct ScanArgs {
    /// A URDF file or an object folder holding mobility.urdf
    pub path: PathBuf,
    /// Output folder
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Set a joint value (radians or metres); others stay at rest
    #[arg(long = "joint", value_name = "NAME=VALUE", value_parser = parse_joint)]
    pub joints: Vec<(String, f64)>,
    /// Rig viewpoints around the object
    #[arg(long, default_value_t = 8, value_name = "V")]
    pub views: usize,
    /// Fixed rig distance to the object's centre, m; a camera nearer the object's box than the
    /// sensor's minimum depth is moved out along its line [default: drawn in 1.0-2.5]
    #[arg(long, value_name = "M")]
    pub distance: Option<f64>,
    /// One camera exactly here (object frame, z up), with --target
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_vec3, requires = "target")]
    pub eye: Option<[f64; 3]>,
    /// The point the --eye camera looks at
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_vec3, requires = "eye")]
    pub target: Option<[f64; 3]>,
    #[arg(long, value_enum, default_value = "kinect")]
    pub sensor: crate::sensor::SensorKind,
    #[arg(long, value_enum, default_value = "wgpu")]
    pub renderer: crate::render::RendererKind,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Points in the fused cloud
    #[arg(long, default_value_t = 10_000)]
    pub points: usize,
    /// An extra folder that mesh paths may resolve into; repeatable
    #[arg(long, value_name = "DIR")]
    pub mesh_root: Vec<PathBuf>,
    /// Compression of the depth EXRs (lossless): zip is smallest, rle and none fastest
    #[arg(long, value_enum, default_value = "zip")]
    pub depth_compression: crate::output::DepthCompression,
}

fn parse_vec3(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("expected X,Y,Z, got '{s}'"))?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([*x, *y, *z]),
        _ => Err(format!("expected three finite numbers X,Y,Z, got '{s}'")),
    }
}

/// Every field is optional so that a job file can supply it; defaults are in `job::JobSpec`.
#[derive(Debug, Args, Default, Clone)]
pub struct GenerateArgs {
    /// A PartNet-Mobility object folder, a folder of them (searched recursively), or a URDF
    /// file; repeatable. Without it, the embedded procedural catalog.
    #[arg(long, value_name = "PATH")]
    pub input: Vec<PathBuf>,
    /// Output folder for manifest.json and the split folders [default: data]
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Number of objects: catalog size, or the first N found under --input [default: 30]
    #[arg(long, value_name = "N")]
    pub objects: Option<usize>,
    /// Articulated poses per object [default: 18]
    #[arg(long, value_name = "K")]
    pub poses: Option<usize>,
    /// Points per clean cloud [default: 10000]
    #[arg(long, value_name = "N")]
    pub points: Option<usize>,
    /// Job seed: catalog, poses, points and split all derive from it [default: 0]
    #[arg(long, value_name = "S")]
    pub seed: Option<u64>,
    /// Worker threads [default: all cores]; the output does not depend on it
    #[arg(long, value_name = "T")]
    pub threads: Option<usize>,
    /// Samples per shard file [default: 256]
    #[arg(long, value_name = "N")]
    pub shard_samples: Option<usize>,
    /// A job spec (TOML); flags given here override it
    #[arg(long, value_name = "FILE")]
    pub job: Option<PathBuf>,
    /// An extra folder that mesh paths may resolve into; repeatable
    #[arg(long, value_name = "DIR")]
    pub mesh_root: Vec<PathBuf>,
    /// Fraction of each category's objects put in the test split [default: 0.2]
    #[arg(long, value_name = "F")]
    pub test_fraction: Option<f64>,
    /// Part-graph edge threshold, as a fraction of the object's bounding-box diagonal [default: 0.05]
    #[arg(long, value_name = "REL")]
    pub graph_threshold: Option<f64>,
    /// How deep two parts may interpenetrate in a pose, as a fraction of the object's rest
    /// diagonal [default: 0.002 for --input objects, 0 for the catalog]
    #[arg(long, value_name = "REL")]
    pub penetration_tolerance: Option<f64>,
    /// Pose draws before a pose whose parts keep interpenetrating is skipped [default: 20]
    #[arg(long, value_name = "N")]
    pub max_draws: Option<usize>,
    /// Points every part is given at least, before area-weighted sampling of the rest [default: 50]
    #[arg(long, value_name = "N")]
    pub min_part_points: Option<usize>,
    /// Catalog categories, comma-separated, or all (StorageFurniture, Lamp, Chair, Refrigerator,
    /// Oven, Microwave, Dishwasher, Table, Laptop, Box, Bucket, Safe, Faucet)
    /// [default: StorageFurniture,Lamp,Chair]. With --input: keep only the objects whose
    /// meta.json model_cat is one of these (any PartNet-Mobility name; splits as without it)
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    pub categories: Option<Vec<String>>,
    /// How the catalog builds storage furniture: method (a grid of cells, the measured tables),
    /// kitchen (the real corpus's proportions: one or two large doors, shallow drawers) or
    /// mixed (half each) [default: method]
    #[arg(long, value_name = "STYLE")]
    pub storage_style: Option<crate::catalog::StorageStyle>,
    /// Write simulated multi-view depth scans (data type noisy) instead of clean samples
    #[arg(long)]
    pub noisy: bool,
    /// Viewpoints per noisy sample [default: 8]
    #[arg(long, value_name = "V")]
    pub views: Option<usize>,
    /// Depth renderer for noisy samples [default: wgpu, falling back to raycast when no
    /// adapter can be had; named here, it is used or the job fails]
    #[arg(long, value_enum)]
    pub renderer: Option<crate::render::RendererKind>,
    /// Depth sensor model for noisy samples [default: kinect]
    #[arg(long, value_enum)]
    pub sensor: Option<crate::sensor::SensorKind>,
    /// MCAP chunk compression [default: zstd]
    #[arg(long, value_enum)]
    pub compression: Option<crate::shard::ShardCompression>,
    /// zstd level, -7 to 22 (with zstd compression); negative levels write faster and larger
    /// files [default: 1]
    #[arg(long, value_name = "LEVEL", allow_negative_numbers = true,
          value_parser = clap::value_parser!(i32).range(crate::shard::ZSTD_MIN_LEVEL as i64..=crate::shard::ZSTD_MAX_LEVEL as i64))]
    pub zstd_level: Option<i32>,
    /// With --noisy: also write each view's depth (/depth, foxglove.RawImage 32FC1), camera
    /// (/camera_info, foxglove.CameraCalibration) and camera pose (/tf)
    #[arg(long)]
    pub save_depth: bool,
    /// Print the thread time spent in each stage at the end
    #[arg(long)]
    pub timings: bool,
    /// Folder the procedural catalog is written to [default: urdf_cache]
    #[arg(long, value_name = "DIR")]
    pub cache: Option<PathBuf>,
    /// Complete an interrupted job in --out: run only the work units without a record (the
    /// same job: a different setting is refused)
    #[arg(long)]
    pub resume: bool,
    /// Run only this process's share of the work units (0-based; with --shard-count) [default:
    /// JOB_COMPLETION_INDEX, or SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN, else 0]
    #[arg(long, value_name = "I")]
    pub shard_index: Option<usize>,
    /// Processes the work units are split over [default: SLURM_ARRAY_TASK_COUNT, else 1]
    #[arg(long, value_name = "N")]
    pub shard_count: Option<usize>,
}

#[derive(Debug, Args)]
pub struct VerifyArgs {
    /// A dataset folder written by `khfarm generate` or `khfarm merge`
    pub dir: PathBuf,
}

#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The dataset folder to complete (may be one of the parts)
    pub out: PathBuf,
    /// Output folders of `generate --shard-index I --shard-count N` runs of the same job
    #[arg(required = true)]
    pub parts: Vec<PathBuf>,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A run folder written by `khfarm train`
    #[arg(long, value_name = "RUN_DIR")]
    pub run: PathBuf,
    /// A dataset folder written by `khfarm generate` (its test split is evaluated)
    #[arg(long, value_name = "DIR")]
    pub data: PathBuf,
    /// The data are noisy scans (`generate --noisy`): compare with the paper's noisy rows
    #[arg(long)]
    pub noisy: bool,
    /// Only the graph network on ground-truth segmentation (the paper's Table II)
    #[arg(long)]
    pub gt_segmentation: bool,
    /// Evaluate the train split instead of the test split
    #[arg(long)]
    pub train_split: bool,
    /// Write the metrics as JSON here
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
    /// Write per-sample predictions (parts, types, the parts the sleeve rule made translating,
    /// edges with probabilities, tree, root, and the ground truth) as JSON lines here
    #[arg(long, value_name = "FILE")]
    pub dump_predictions: Option<PathBuf>,
    /// Seed of the per-part point draws given to the node encoder
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Segment each cloud from K draws of its points and merge the masks by consensus over
    /// points (the method's multi-view consensus; 1: one draw, as before)
    #[arg(long, value_name = "K", default_value_t = crate::learn::seg::CONSENSUS_DRAWS, value_parser = clap::value_parser!(u32).range(1..=16))]
    pub consensus: u32,
    /// Turn every test sample about the object frame's z axis (up) by DEG degrees first, points
    /// and ground truth alike: the object seen at another heading, as a user's scan may be
    /// [default: 0]
    #[arg(long, value_name = "DEG", default_value_t = 0.0, allow_negative_numbers = true)]
    pub turn_deg: f64,
    /// How matched tree edges get their joints: the run's learned joint head when it has one
    /// (auto), the geometric rules, or the head (an error without one)
    #[arg(long, value_enum, default_value = "auto")]
    pub joints: JointChoice,
    /// Which network gives a predicted part its motion type, end to end: the graph network,
    /// the segmentation network's motion branch, or both (the larger summed probability)
    #[arg(long, value_enum, default_value = "both")]
    pub motion: crate::learn::motion::MotionChoice,
    /// Keep every predicted moving part whole, even where its points lie on two planes at an
    /// angle (by default such a part is split in two: `learn::seg::planes`)
    #[arg(long)]
    pub no_plane_split: bool,
    /// Keep the networks' motion type for a rotating part that continues its parent's line,
    /// thinner, out past its end (by default it is taken to slide: `infer::sleeve`)
    #[arg(long)]
    pub no_sleeve_rule: bool,
    /// burn backend (GPU ones only when built with their cargo feature)
    #[arg(long, value_enum, default_value = "flex")]
    pub backend: crate::learn::backend::Backend,
}

/// Which joint estimator `eval` and `infer` use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum JointChoice {
    /// The run's joint head (`train --stage joint`) when it has one, else the rules.
    Auto,
    /// The geometric rules of `infer::joint` alone.
    Rules,
    /// The learned joint head choosing among the candidates of `infer::learned_joint`.
    Learned,
    /// The learned head's axis and pivot, with the rules' continuous-or-revolute call for a
    /// rotating child (on real cabinets from predicted parts the head's call is the weaker:
    /// README, "From a scan to a URDF").
    LearnedAxes,
}

#[derive(Debug, Args)]
pub struct InferArgs {
    /// A PLY or PCD file of x, y, z in metres (what `khfarm scan` writes as fused.ply)
    #[arg(value_name = "CLOUD", conflicts_with = "data")]
    pub cloud: Option<PathBuf>,
    /// A dataset folder: infer from its stored sample `--sample` instead of a file
    #[arg(long, value_name = "DIR", requires = "sample")]
    pub data: Option<PathBuf>,
    /// The stored sample, as OBJECT_ID:POSE
    #[arg(long, value_name = "OBJECT_ID:POSE", requires = "data")]
    pub sample: Option<String>,
    /// A run folder written by `khfarm train` with the ae, gnn and seg stages (with
    /// --truth-structure, only its joint head is used, if it has one)
    #[arg(long, value_name = "RUN_DIR", required_unless_present = "truth_structure")]
    pub run: Option<PathBuf>,
    /// With --data: the sample's true parts, tree and motion types instead of the networks'
    /// (only the joints are estimated), to check the joint estimator and the URDF alone
    #[arg(long, requires = "data")]
    pub truth_structure: bool,
    /// How tree edges get their axes and pivots: the run's learned joint head when it has one
    /// (auto), the geometric rules, or the head (an error without one)
    #[arg(long, value_enum, default_value = "auto")]
    pub joints: JointChoice,
    /// Output folder: object.urdf, meshes/, prediction.json
    #[arg(long, value_name = "OUT_DIR")]
    pub out: PathBuf,
    /// Which way is up in CLOUD
    #[arg(long, value_enum, default_value = "z-up")]
    pub frame: crate::infer::cloud::UpAxis,
    /// Which way the object's front faces in CLOUD (z up): the cloud is turned about z so that
    /// it faces -x, PartNet-Mobility's heading, in which the segmentation network was trained;
    /// the prediction and the URDF are in the turned frame
    #[arg(long, value_enum, default_value = "-x", allow_hyphen_values = true)]
    pub front: crate::infer::cloud::Front,
    /// Load the URDF into rapier3d and drive every joint through its limits; exit 1 when a
    /// joint leaves its axis, its pivot, or goes into its parent
    #[arg(long)]
    pub simulate: bool,
    /// Seed of the segmentation network's point draws and the encoder's per-part draws
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Segment K draws of the cloud's points and merge the masks by consensus over points
    /// (1: one draw)
    #[arg(long, value_name = "K", default_value_t = crate::learn::seg::CONSENSUS_DRAWS, value_parser = clap::value_parser!(u32).range(1..=16))]
    pub consensus: u32,
    /// Which network gives a part its motion type: the graph network, the segmentation
    /// network's motion branch, or both (the larger summed probability)
    #[arg(long, value_enum, default_value = "both")]
    pub motion: crate::learn::motion::MotionChoice,
    /// Keep every predicted moving part whole, even where its points lie on two planes at an
    /// angle (by default such a part is split in two: `learn::seg::planes`)
    #[arg(long)]
    pub no_plane_split: bool,
    /// Keep the networks' motion type for a rotating part that continues its parent's line,
    /// thinner, out past its end (by default it is taken to slide: `infer::sleeve`)
    #[arg(long)]
    pub no_sleeve_rule: bool,
    /// burn backend (GPU ones only when built with their cargo feature)
    #[arg(long, value_enum, default_value = "flex")]
    pub backend: crate::learn::backend::Backend,
}

#[derive(Debug, Args)]
pub struct InspectArgs {
    /// A URDF file or an object folder holding mobility.urdf
    pub path: PathBuf,
    /// Print JSON instead of a readable tree
    #[arg(long)]
    pub json: bool,
    /// Set a joint value (radians or metres); others stay at rest (0 clamped into limits)
    #[arg(long = "joint", value_name = "NAME=VALUE", value_parser = parse_joint)]
    pub joints: Vec<(String, f64)>,
}

fn parse_joint(s: &str) -> Result<(String, f64), String> {
    let (name, value) = s
        .split_once('=')
        .ok_or_else(|| format!("expected NAME=VALUE, got '{s}'"))?;
    let v: f64 = value.trim().parse().map_err(|_| format!("'{value}' is not a number"))?;
    if !v.is_finite() {
        return Err(format!("'{value}' is not finite"));
    }
    Ok((name.to_string(), v))
}
