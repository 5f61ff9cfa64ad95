//! `khfarm train --data DIR --out RUN_DIR [--stage ae|gnn|seg|all] [--config FILE] [--epochs N]
//! [--seed S] [--init-from OTHER_RUN]`: trains from datasets' train splits with burn (flex CPU
//! backend, or `--backend` a GPU one built in), writing `config.json` (the resolved
//! configuration of every stage run), checkpoints (`RUN_DIR/<stage>/`) and `metrics.jsonl` into
//! RUN_DIR, resuming each stage from its last checkpoint there (a fresh one from OTHER_RUN's
//! weights with `--init-from`). Resolve (the config file over the defaults, then the flags), then
//! run the stages.
//!
//! `--data` may name a job of `khfarm serve` (`http://HOST:PORT/jobs/ID`): it is followed from
//! the start, and the first stage prepares its data from each shard as soon as the job has
//! finished it, so training starts when generation ends instead of after a second pass
//! (`learn::sources`); the stage's data is the same samples in the same order either way.
//!
//! Stages: `ae`, the part autoencoder whose encoder gives the graph network its node
//! features; `gnn`, the kinematic graph network on ground-truth parts (frozen encoder);
//! `seg`, the part segmentation network; `joint`, the learned joint head on ground-truth parts
//! (candidate axes and pivots scored by an MLP).

use std::io::IsTerminal;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

use super::Outcome;
use crate::cli::{Stage, TrainArgs};
use crate::dataset::Split;
use crate::learn::ae::PointNetEncoder;
use crate::learn::ae::{load_encoder, train_ae, AeConfig};
use crate::learn::data::{DiskDataset, DiskWriter};
use crate::learn::gnn_train::GnnExample;
use crate::learn::gnn_train::{encode, member_stage, train_gnn, GnnTrainOptions};
use crate::learn::graph_data::{example_seed, graph_example, GraphExample};
use crate::learn::sources::Sources;
use crate::learn::train_config::TrainConfig;
use burn::data::dataset::Dataset;

pub fn run(args: &TrainArgs) -> anyhow::Result<Outcome> {
    let stages: &[Stage] = match args.stage {
        Stage::All => &[Stage::Ae, Stage::Gnn, Stage::Seg, Stage::Joint],
        Stage::Ae => &[Stage::Ae],
        Stage::Gnn => &[Stage::Gnn],
        Stage::Seg => &[Stage::Seg],
        Stage::Joint => &[Stage::Joint],
    };
    let config = resolve(args)?;
    // Datasets in buckets are mirrored into the cache now; service jobs are followed from now
    // on, and the first stage reads their shards as they arrive.
    let sources = Sources::open("--data", &args.data).map_err(super::store_error)?;
    let mirrored = TrainArgs {
        data: sources.folders(),
        out: args.out.clone(),
        stage: args.stage,
        config: args.config.clone(),
        epochs: args.epochs,
        seed: args.seed,
        init_from: args.init_from.clone(),
        backend: args.backend,
    };
    let args = &mirrored;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    // Every finished data folder is checked before any stage prepares or trains.
    for dir in sources.finished_folders() {
        crate::shard::manifest::Manifest::read(&dir.join("manifest.json"))?;
    }
    for stage in stages {
        match stage {
            Stage::Ae => train_ae_stage(args, &sources, &config)?,
            Stage::Gnn => train_gnn_stage(args, &sources, &config)?,
            Stage::Seg => train_seg_stage(args, &sources, &config)?,
            Stage::Joint => train_joint_stage(args, &sources, &config)?,
            Stage::All => unreachable!("expanded above"),
        }
    }
    // Jobs no stage had to read (every stage already trained) are still fetched whole.
    sources.wait()?;
    Ok(Outcome::Success)
}

/// The training configuration: the defaults, the `--config` file's keys over them, then
/// `--epochs` and `--seed` over every stage.
fn resolve(args: &TrainArgs) -> anyhow::Result<TrainConfig> {
    let mut config = match &args.config {
        Some(path) => TrainConfig::from_file(path).map_err(super::UsageError::from)?,
        None => TrainConfig::default(),
    };
    if let Some(epochs) = args.epochs {
        anyhow::ensure!(epochs > 0, super::UsageError::new("--epochs must be at least 1"));
        (
            config.ae.train.epochs,
            config.gnn.train.epochs,
            config.seg.train.epochs,
            config.joint.train.epochs,
        ) = (epochs, epochs, epochs, epochs);
    }
    if let Some(seed) = args.seed {
        (
            config.ae.train.seed,
            config.gnn.train.seed,
            config.seg.train.seed,
            config.joint.train.seed,
        ) = (seed, seed, seed, seed);
    }
    Ok(config)
}

/// Records the stage's resolved configuration and its data folders in RUN_DIR/config.json
/// (other stages kept).
fn record_config(args: &TrainArgs, stage: &str, resolved: serde_json::Value) -> anyhow::Result<()> {
    let path = args.out.join("config.json");
    let mut all: serde_json::Map<String, serde_json::Value> = std::fs::read_to_string(&path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    all.insert("backend".into(), args.backend.name().into());
    let mut resolved = resolved;
    resolved["data"] = serde_json::json!(args.data);
    if let Some(from) = &args.init_from {
        resolved["init_from"] = serde_json::json!(from);
    }
    all.insert(stage.into(), resolved);
    Ok(crate::shard::write_atomic(
        &path,
        serde_json::to_string_pretty(&all)?.as_bytes(),
    )?)
}

/// The parts of the train split of every `--data` folder (in the order given; only poses
/// under `poses_per_object`), `points` normalised points each, written to
/// `RUN_DIR/ae/parts.tmp` and read back from there while training.
fn part_dataset(
    args: &TrainArgs,
    sources: &Sources,
    points: usize,
    seed: u64,
    poses_per_object: u32,
) -> anyhow::Result<DiskDataset<Vec<[f32; 3]>>> {
    let path = stage_file(args, "ae", "parts.tmp")?;
    let mut writer = DiskWriter::create(&path)?;
    sources.for_each_sample(Split::Train, |sample| {
        if sample.record.pose_index < poses_per_object {
            for node in graph_example(&sample, points, example_seed(seed, &sample.record)).nodes {
                writer.push(&node.points)?;
            }
        }
        Ok(())
    })?;
    Ok(writer.finish()?)
}

/// The train split of every `--data` folder as encoded graph examples (the frozen encoder's
/// latents, at the rotations and mirror `opts` augments with), encoded `ENCODE_BLOCK` samples
/// at a time into `RUN_DIR/gnn/graphs.tmp`; also returns how many nodes they have.
fn graph_dataset(
    args: &TrainArgs,
    sources: &Sources,
    encoder: &PointNetEncoder,
    ae: &AeConfig,
    opts: &GnnTrainOptions,
    device: &crate::learn::backend::Device,
) -> anyhow::Result<(DiskDataset<GnnExample>, usize, f64)> {
    let seed = opts.seed;
    let (rotations, mirror) = if opts.augment {
        (opts.rotations, opts.mirror)
    } else {
        (1, false)
    };
    const ENCODE_BLOCK: usize = 64;
    let path = stage_file(args, "gnn", "graphs.tmp")?;
    let mut writer = DiskWriter::create(&path)?;
    let mut block = Vec::with_capacity(ENCODE_BLOCK);
    let mut nodes = 0;
    let mut largest_diagonal_m = 0.0f64;
    let mut flush = |block: &mut Vec<GraphExample>, writer: &mut DiskWriter<GnnExample>| -> anyhow::Result<()> {
        for example in encode(encoder, std::mem::take(block), ae.latent, rotations, mirror, device) {
            nodes += example.nodes();
            writer.push(&example)?;
        }
        Ok(())
    };
    sources.for_each_sample(Split::Train, |sample| {
        largest_diagonal_m = largest_diagonal_m.max(crate::infer::bbox_diagonal(&sample.cloud.points));
        block.push(graph_example(&sample, ae.points, example_seed(seed, &sample.record)));
        if block.len() == ENCODE_BLOCK {
            flush(&mut block, &mut writer)?;
        }
        Ok(())
    })?;
    flush(&mut block, &mut writer)?;
    Ok((writer.finish()?, nodes, largest_diagonal_m))
}

/// The train split of every `--data` folder as segmentation samples (`points` drawn per
/// cloud, `None`: every stored point), read in order into `RUN_DIR/seg/clouds.tmp`.
fn cloud_dataset(
    args: &TrainArgs,
    sources: &Sources,
    points: Option<usize>,
    seed: u64,
) -> anyhow::Result<DiskDataset<crate::learn::seg::SegSample>> {
    let mut writer = DiskWriter::create(&stage_file(args, "seg", "clouds.tmp")?)?;
    sources.for_each_sample(Split::Train, |sample| {
        Ok(writer.push(&crate::learn::seg::stored_seg_sample(&sample, points, seed))?)
    })?;
    Ok(writer.finish()?)
}

/// True (and says so) when RUN_DIR already holds `epochs` epochs of `stage` with `config`:
/// nothing to prepare or train.
fn already_trained<C: serde::Serialize + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug>(
    args: &TrainArgs,
    stage: &str,
    config: &C,
    epochs: usize,
) -> anyhow::Result<bool> {
    let done = crate::learn::checkpoint::Checkpoint::completed(&args.out, stage, config, epochs)?;
    if done {
        eprintln!(
            "khfarm: {} already holds {epochs} {stage} epochs; nothing to do",
            args.out.display()
        );
    }
    Ok(done)
}

/// With `--init-from OTHER`: a fresh `stage` starts from OTHER's trained weights of it (says so);
/// a stage that has a checkpoint of its own resumes from that.
fn start_from<C: serde::Serialize + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug>(
    args: &TrainArgs,
    stage: &str,
    config: &C,
) -> anyhow::Result<()> {
    start_from_stage(args, stage, stage, config)
}

/// `start_from` with OTHER's `from_stage` (a graph-network member OTHER lacks: its first).
fn start_from_stage<C: serde::Serialize + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug>(
    args: &TrainArgs,
    stage: &str,
    from_stage: &str,
    config: &C,
) -> anyhow::Result<()> {
    let Some(from) = &args.init_from else {
        return Ok(());
    };
    if crate::learn::checkpoint::Checkpoint::start_from_stage(&args.out, stage, from, from_stage, config)? {
        eprintln!(
            "khfarm: {stage} starts from the trained weights of {}",
            from.join(from_stage).display()
        );
    }
    Ok(())
}

/// `RUN_DIR/<stage>/<name>`, its folder created.
fn stage_file(args: &TrainArgs, stage: &str, name: &str) -> anyhow::Result<std::path::PathBuf> {
    let dir = args.out.join(stage);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    Ok(dir.join(name))
}

/// A stage's progress bar (hidden when stderr is not a terminal): steps, steps/s, ETA, loss.
struct StageBar {
    stage: &'static str,
    bar: ProgressBar,
    steps_per_epoch: u64,
}

impl StageBar {
    fn new(stage: &'static str, items: usize, batch: usize, epochs: usize) -> Self {
        let steps_per_epoch = items.div_ceil(batch.max(1)) as u64;
        let bar = if std::io::stderr().is_terminal() {
            ProgressBar::new(steps_per_epoch * epochs as u64)
        } else {
            ProgressBar::hidden()
        };
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps {per_sec} ETA {eta} {msg}")
                .unwrap()
                .progress_chars("=> "),
        );
        Self {
            stage,
            bar,
            steps_per_epoch,
        }
    }

    fn step(&self, epoch: usize, step: usize, loss: f64) {
        self.bar.set_position(epoch as u64 * self.steps_per_epoch + step as u64);
        self.bar
            .set_message(format!("{} epoch {epoch} loss {loss:.5}", self.stage));
    }

    /// A line on stderr as the stage goes (an epoch's log): above the bar on a terminal, and
    /// at once into a log file, not after the stage.
    fn line(&self, text: String) {
        self.bar.suspend(|| eprintln!("{text}"));
    }

    fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

fn train_ae_stage(args: &TrainArgs, sources: &Sources, resolved: &TrainConfig) -> anyhow::Result<()> {
    let (config, opts) = (&resolved.ae.model, &resolved.ae.train);
    if already_trained(args, "ae", config, opts.epochs)? {
        return Ok(());
    }
    start_from(args, "ae", config)?;
    let parts = part_dataset(args, sources, config.points, opts.seed, opts.poses_per_object)?;
    record_config(
        args,
        "ae",
        serde_json::json!({ "model": config, "train": opts, "parts": parts.len() }),
    )?;
    eprintln!(
        "khfarm: training the part autoencoder on {} parts ({} epochs, batch {}, Nesterov SGD lr {})",
        parts.len(),
        opts.epochs,
        opts.batch,
        opts.lr
    );
    let bar = StageBar::new("ae", parts.len(), opts.batch, opts.epochs);
    train_ae(
        &parts,
        config,
        opts,
        &args.out,
        &args.backend.device()?,
        |e, s, l| bar.step(e, s, l),
        |log| {
            bar.line(format!(
                "khfarm: ae epoch {}: Chamfer loss {:.5} ({} steps, {:.0} parts/s)",
                log.epoch, log.loss, log.steps, log.parts_per_s
            ))
        },
    )?;
    bar.finish();
    Ok(())
}

fn train_gnn_stage(args: &TrainArgs, sources: &Sources, resolved: &TrainConfig) -> anyhow::Result<()> {
    let device = args.backend.device()?;
    let (encoder, ae) = load_encoder(&args.out, &device)?;
    // The node latent is always the trained encoder's.
    let config = crate::learn::gnn::GnnConfig {
        latent: ae.latent,
        ..resolved.gnn.model.clone()
    };
    let opts = &resolved.gnn.train;
    anyhow::ensure!(
        opts.members >= 1,
        "`gnn.train.members` is 0: an ensemble needs one network or more"
    );
    let stages: Vec<String> = (0..opts.members).map(member_stage).collect();
    // Members after the first, then the first (whose check says so when all are done).
    let mut others_done = true;
    for stage in &stages[1..] {
        others_done &= crate::learn::checkpoint::Checkpoint::completed(&args.out, stage, &config, opts.epochs)?;
    }
    if others_done && already_trained(args, "gnn", &config, opts.epochs)? {
        return Ok(());
    }
    for stage in &stages {
        // A member the other run lacks (a one-network run) starts from its first network.
        let lacks = (args.init_from.as_ref()).is_some_and(|from| !from.join(stage).join("state.json").exists());
        start_from_stage(args, stage, if lacks { "gnn" } else { stage }, &config)?;
    }
    let clock = std::time::Instant::now();
    let (examples, nodes, largest_diagonal_m) = graph_dataset(args, sources, &encoder, &ae, opts, &device)?;
    eprintln!(
        "khfarm: encoded {} graphs ({} parts) in {:.1} s",
        examples.len(),
        nodes,
        clock.elapsed().as_secs_f64()
    );
    record_config(
        args,
        "gnn",
        serde_json::json!({
            "model": config,
            "train": opts,
            "graphs": examples.len(),
            "parts": nodes,
            "encoder": "frozen, from RUN_DIR/ae",
            // `infer` refuses clouds far larger than this (infer::cloud::check_scale).
            "largest_cloud_diagonal_m": largest_diagonal_m,
        }),
    )?;
    eprintln!(
        "khfarm: training the graph network on {} graphs ({} epochs, batch {}, Adam lr {}{})",
        examples.len(),
        opts.epochs,
        opts.batch,
        opts.lr,
        match (
            opts.augment,
            opts.rotations,
            if opts.mirror { ", mirrored" } else { "" }
        ) {
            (false, _, _) => String::new(),
            (true, r, mirrored) if r > 1 => format!(", augmented at {r} rotations{mirrored}"),
            (true, _, mirrored) => format!(", augmented (layout only){mirrored}"),
        }
    );
    for member in 0..opts.members {
        if opts.members > 1 {
            eprintln!(
                "khfarm: ensemble member {} of {} (seed {})",
                member + 1,
                opts.members,
                opts.seed + member as u64
            );
        }
        let bar = StageBar::new("gnn", examples.len(), opts.batch, opts.epochs);
        train_gnn(
            &examples,
            &config,
            opts,
            member,
            &args.out,
            &device,
            |e, s, l| bar.step(e, s, l),
            |log| {
                let [m, r, e, d] = log.parts;
                bar.line(format!("khfarm: {} epoch {}: loss {:.4} (motion {m:.4}, root {r:.4}, exist {e:.4}, direction {d:.4}; {:.0} graphs/s)", log.stage, log.epoch, log.loss, log.graphs_per_s))
            },
        )?;
        bar.finish();
    }
    Ok(())
}

fn train_seg_stage(args: &TrainArgs, sources: &Sources, resolved: &TrainConfig) -> anyhow::Result<()> {
    use crate::learn::seg::train_seg;
    let (config, opts) = (&resolved.seg.model, &resolved.seg.train);
    if already_trained(args, "seg", config, opts.epochs)? {
        return Ok(());
    }
    start_from(args, "seg", config)?;
    let samples = cloud_dataset(args, sources, (!opts.redraw).then_some(config.points), opts.seed)?;
    record_config(
        args,
        "seg",
        serde_json::json!({ "model": config, "train": opts, "clouds": samples.len() }),
    )?;
    eprintln!(
        "khfarm: training the segmentation network on {} clouds of {} points ({} epochs, batch {}, Adam lr {}{})",
        samples.len(),
        config.points,
        opts.epochs,
        opts.batch,
        opts.lr,
        match (opts.augment, opts.scale_jitter > 0.0) {
            (true, _) => ", augmented".to_string(),
            (false, true) => format!(", scale jitter {}", opts.scale_jitter),
            (false, false) => String::new(),
        } + if opts.mirror { ", mirrored at random" } else { "" }
            + if opts.redraw { ", drawn anew every epoch" } else { "" }
    );
    let bar = StageBar::new("seg", samples.len(), opts.batch, opts.epochs);
    train_seg(
        &samples,
        config,
        opts,
        &args.out,
        &args.backend.device()?,
        |e, s, l| bar.step(e, s, l),
        |log| {
            let [m, i, c, a] = log.parts;
            bar.line(format!("khfarm: seg epoch {}: loss {:.4} (motion {m:.4}, mask {i:.4}, confidence {c:.4}, assignment {a:.4}; {:.1} clouds/s)", log.epoch, log.loss, log.clouds_per_s))
        },
    )?;
    bar.finish();
    Ok(())
}

fn train_joint_stage(args: &TrainArgs, sources: &Sources, resolved: &TrainConfig) -> anyhow::Result<()> {
    use crate::learn::joint_head::{sample_examples, train_joint_head};
    let (config, opts) = (&resolved.joint.model, &resolved.joint.train);
    if already_trained(args, "joint", config, opts.epochs)? {
        return Ok(());
    }
    start_from(args, "joint", config)?;
    let clock = std::time::Instant::now();
    let mut writer = DiskWriter::create(&stage_file(args, "joint", "joints.tmp")?)?;
    let mut left_out = 0;
    let mut push = |view: &crate::shard::reader::StoredSample| -> anyhow::Result<()> {
        let (examples, missed) = sample_examples(view, opts.max_cost);
        left_out += missed;
        for example in &examples {
            writer.push(example)?;
        }
        Ok(())
    };
    sources.for_each_sample(Split::Train, |sample| {
        push(&sample)?;
        for k in 0..opts.seg_like {
            push(&crate::learn::joint_head::seg_like_copy(
                &sample,
                opts.seg_like_points,
                opts.seg_like_radius,
                opts.seed,
                k,
            ))?;
        }
        Ok(())
    })?;
    let examples = writer.finish()?;
    eprintln!(
        "khfarm: {} joints with their candidates in {:.1} s ({left_out} left out: no candidate within joint.train.max_cost {})",
        examples.len(),
        clock.elapsed().as_secs_f64(),
        opts.max_cost
    );
    record_config(
        args,
        "joint",
        serde_json::json!({ "model": config, "train": opts, "joints": examples.len(), "left_out": left_out }),
    )?;
    eprintln!(
        "khfarm: training the joint head on {} joints ({} epochs, batch {}, Adam lr {})",
        examples.len(),
        opts.epochs,
        opts.batch,
        opts.lr
    );
    let bar = StageBar::new("joint", examples.len(), opts.batch, opts.epochs);
    train_joint_head(
        &examples,
        config,
        opts,
        &args.out,
        &args.backend.device()?,
        |e, s, l| bar.step(e, s, l),
        |log| {
            bar.line(format!(
                "khfarm: joint epoch {}: loss {:.4}, nearest candidate picked for {:.1} %, continuous or revolute right for {:.1} % of rotating joints, pivot {:.3} of the child's size off their lines ({:.0} joints/s)",
                log.epoch,
                log.loss,
                100.0 * log.accuracy,
                100.0 * log.kind_accuracy,
                log.offset_error,
                log.edges_per_s
            ))
        },
    )?;
    bar.finish();
    Ok(())
}
