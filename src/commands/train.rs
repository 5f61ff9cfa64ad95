//! `khfarm train --data DIR --out RUN_DIR [--stage ae] [--epochs N] ...`: trains from a
//! dataset's train split with burn's flex CPU backend, writing `config.json`, checkpoints and
//! `metrics.jsonl` into RUN_DIR and resuming from the last checkpoint there.
//!
//! Stages so far: `ae`, the part autoencoder whose encoder gives the graph network its node
//! features. The segmentation and graph-network stages are still to come (issue 4).

use std::io::IsTerminal;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

use super::Outcome;
use crate::cli::{Stage, TrainArgs};
use crate::dataset::Split;
use crate::kinematics::pose::{derive_seed, hash_str};
use crate::learn::ae::{train_ae, AeConfig, AeTrainOptions};
use crate::learn::graph_data::graph_example;
use crate::shard::manifest::Manifest;
use crate::shard::reader::read_shard;

pub fn run(args: &TrainArgs) -> anyhow::Result<Outcome> {
    let manifest = Manifest::read(&args.data.join("manifest.json"))?;
    match args.stage {
        Stage::Ae => {
            let config = AeConfig { points: args.points, ..Default::default() };
            let defaults = AeTrainOptions::default();
            let opts = AeTrainOptions { epochs: args.epochs.unwrap_or(defaults.epochs), batch: args.batch.unwrap_or(defaults.batch), lr: args.lr.unwrap_or(defaults.lr), seed: args.seed };
            let mut parts = Vec::new();
            for shard in manifest.shards.iter().filter(|s| s.split == Split::Train) {
                for sample in read_shard(&args.data.join(&shard.path), Some(&shard.sha256))? {
                    let seed = derive_seed(opts.seed, &[hash_str(&sample.record.object_id), sample.record.pose_index as u64]);
                    parts.extend(graph_example(&sample, config.points, seed).nodes.into_iter().map(|n| n.points));
                }
            }
            std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
            let resolved = serde_json::json!({ "stage": "ae", "data": args.data, "backend": "burn flex (CPU)", "ae": config, "train": opts, "parts": parts.len() });
            crate::shard::write_atomic(&args.out.join("config.json"), serde_json::to_string_pretty(&resolved)?.as_bytes())?;
            eprintln!("khfarm: training the part autoencoder on {} parts from {} ({} epochs, batch {}, Nesterov SGD lr {})", parts.len(), args.data.display(), opts.epochs, opts.batch, opts.lr);
            let steps_per_epoch = parts.len().div_ceil(opts.batch.max(1)) as u64;
            let bar = if std::io::stderr().is_terminal() { ProgressBar::new(steps_per_epoch * opts.epochs as u64) } else { ProgressBar::hidden() };
            bar.set_style(ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps {per_sec} ETA {eta} {msg}").unwrap().progress_chars("=> "));
            let logs = train_ae(&parts, &config, &opts, &args.out, |epoch, step, loss| {
                bar.set_position(epoch as u64 * steps_per_epoch + step as u64);
                bar.set_message(format!("epoch {epoch} loss {loss:.5}"));
            })?;
            bar.finish_and_clear();
            for log in &logs {
                eprintln!("khfarm: ae epoch {}: Chamfer loss {:.5} ({} steps, {:.0} parts/s)", log.epoch, log.loss, log.steps, log.parts_per_s);
            }
            if logs.is_empty() {
                eprintln!("khfarm: {} already holds {} epochs; nothing to do", args.out.display(), opts.epochs);
            }
        }
    }
    Ok(Outcome::Success)
}
