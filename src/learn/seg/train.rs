//! The segmentation training loop: options (`SegTrainOptions`, defaults the best measured),
//! the learning-rate schedule, a step over two half-batches side by side, checkpoints and
//! metrics.

use super::*;

/// How the segmentation network is trained (`[seg.train]` of a train config file). Every field
/// documents its default; the defaults are the best configuration measured (README).
#[derive(Config, Debug, PartialEq)]
pub struct SegTrainOptions {
    /// Default: 40 (on the catalog: clean mAP 0.785 against 0.715-0.747 at 20 epochs).
    #[config(default = 40)]
    pub epochs: usize,
    /// Clouds per step. Default: 8.
    #[config(default = 8)]
    pub batch: usize,
    /// Adam's learning rate. Default: 1e-3 (the method's 1e-4 trains far slower on the catalog:
    /// every measured run used 1e-3 with the cosine decay).
    #[config(default = 1e-3)]
    pub lr: f64,
    /// Rotate each cloud about z by a random angle and jitter its scale per axis in [0.9, 1.1].
    /// Default: false (scale jitter alone lost 0.011 mAP; turned for 10 epochs on the
    /// 13-category catalog it lost 0.231 mAP on the catalog's split and 0.035 on real objects
    /// against 20 unturned epochs: README, "Real objects").
    #[config(default = false)]
    pub augment: bool,
    /// Without `augment`: scale each cloud per axis by a random factor in [1 - j, 1 + j] (seeded
    /// per cloud and epoch), so that the network sees new proportions of the same objects
    /// every epoch; 0 leaves the clouds as they are. Default: 0 (0.2 measured: clean mAP 0.813
    /// against 0.824 without).
    #[config(default = 0.0)]
    pub scale_jitter: f32,
    /// Mirror each training cloud left to right (y to -y; the catalog and PartNet-Mobility
    /// face -x) with probability one half, seeded per cloud and epoch, before any other
    /// augmentation. Default: true (on the catalog, seeds 0 and 1: clean mAP 0.858 and 0.892
    /// against 0.822 and 0.865 unmirrored, noisy 0.862 and 0.876 against 0.856 and 0.870;
    /// README, "The seg stage's seed").
    #[config(default = true)]
    pub mirror: bool,
    /// Weight of the per-point mask-assignment cross-entropy (see `seg_loss`); 0 trains on
    /// the matched soft IoU alone. Default: 1.
    #[config(default = 1.0)]
    pub assignment_weight: f32,
    /// Weigh each point's assignment cross-entropy by 1 / its part's points, so that every
    /// part counts the same (a storage cabinet's body holds about 70 % of its points, a
    /// door 4 %, a knob 1 %). Default: true (20 epochs: 0.715-0.747 against 0.706 per point).
    #[config(default = true)]
    pub balanced_assignment: bool,
    /// Decay the learning rate from `lr` to 0 over all steps of all epochs along a half cosine
    /// (a function of the step, so resuming keeps the schedule). Default: true.
    #[config(default = true)]
    pub cosine: bool,
    /// Train each matched mask's confidence toward the IoU of the part that inference makes of
    /// it (the points whose most probable mask it is) with its ground-truth part, the overlap
    /// the mAP then scores, instead of toward its soft IoU (which is low for a small part even
    /// when every one of its points picks the right mask). Default: true.
    #[config(default = true)]
    pub hard_confidence: bool,
    /// Draw each training cloud's `points` anew from its stored points every epoch (seeded by
    /// cloud and epoch; the samples given to `train_seg` are then whole stored clouds) instead
    /// of training on one fixed draw per cloud. Default: true (clean mAP 0.856 against 0.815).
    #[config(default = true)]
    pub redraw: bool,
    /// Seed of batches, draws and augmentation. Default: 0.
    #[config(default = 0)]
    pub seed: u64,
}

impl Default for SegTrainOptions {
    fn default() -> Self {
        Self::new()
    }
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct SegEpochLog {
    pub stage: String,
    pub epoch: usize,
    pub loss: f64,
    /// Mean motion, mask (1 - matched soft IoU), confidence and mask-assignment losses.
    pub parts: [f64; 4],
    pub steps: usize,
    pub clouds_per_s: f64,
}

/// The learning rate of step `step` (from 0) of `total`.
pub fn learning_rate(opts: &SegTrainOptions, step: usize, total: usize) -> f64 {
    if opts.cosine {
        opts.lr * 0.5 * (1.0 + (std::f64::consts::PI * step as f64 / total.max(1) as f64).cos())
    } else {
        opts.lr
    }
}

/// One step's gradients, loss and loss terms on `items`: the batch's two halves go forward and
/// backward side by side (`rayon::join`; burn's flex backend parallelises few of this
/// network's ops, so this is what puts a second core to work), each half's loss scaled by the
/// whole batch's `LossScale`, so that the halves' gradients add up to the batch's. The halves
/// are the same, and added in the same order, whatever the thread count; with one thread they
/// run one after the other.
pub(super) fn seg_step(
    net: &SegNet,
    batcher: &SegBatcher,
    mut items: Vec<SegSample>,
    config: &SegConfig,
    opts: &SegTrainOptions,
    device: &Device,
) -> (burn::optim::GradientsParams, f64, [f32; 4]) {
    use burn::data::dataloader::batcher::Batcher;
    let scale = LossScale::of(&items, config.masks, opts.balanced_assignment);
    let second = items.split_off(items.len().div_ceil(2));
    let half = |items: Vec<SegSample>| {
        // Its own autodiff graph: two backward passes over graphs that share parameter nodes
        // race in burn-autodiff ("graph tape has already been consumed").
        let net = net.clone().fork(device);
        move || {
            let batch = batcher.batch(items, device);
            let out = net.forward(&batch.inputs, config);
            let (loss, t) = seg_loss(out, &batch.samples, config.masks, opts, scale, device);
            let value = loss.clone().into_scalar::<f32>() as f64;
            (
                burn::optim::GradientsParams::from_grads(loss.backward(), &net),
                value,
                t,
            )
        }
    };
    let results = if second.is_empty() {
        vec![half(items)()]
    } else {
        let (a, b) = rayon::join(half(items), half(second));
        vec![a, b]
    };
    let mut accumulated = burn::optim::GradientsAccumulator::<SegNet>::new();
    let (mut value, mut terms) = (0.0, [0f32; 4]);
    for (grads, v, t) in results {
        accumulated.accumulate(net, grads);
        value += v;
        for k in 0..4 {
            terms[k] += t[k];
        }
    }
    (accumulated.grads(), value, terms)
}

/// Trains (or resumes) the segmentation network in `run_dir/seg/` on `samples` (any burn
/// `Dataset`, e.g. the `DiskDataset` train prepares from the shards).
pub fn train_seg<E: std::error::Error + Send + Sync + 'static>(
    samples: &impl Dataset<SegSample, E>,
    config: &SegConfig,
    opts: &SegTrainOptions,
    run_dir: &std::path::Path,
    device: &Device,
    mut on_step: impl FnMut(usize, usize, f64),
    mut on_epoch: impl FnMut(&SegEpochLog),
) -> anyhow::Result<Vec<SegEpochLog>> {
    use crate::kinematics::pose::derive_seed;
    use crate::learn::checkpoint::{append_line, Checkpoint};
    anyhow::ensure!(
        !samples.is_empty(),
        "no training clouds: the dataset's train split is empty"
    );
    anyhow::ensure!(
        (0.0..1.0).contains(&opts.scale_jitter),
        "seg scale jitter {} is outside [0, 1)",
        opts.scale_jitter
    );
    let checkpoint = Checkpoint::create(run_dir, "seg")?;
    let device = device.clone().autodiff();
    let net = crate::learn::checkpoint::seeded(&device, derive_seed(opts.seed, &[0x736567]), || {
        SegNet::new(config, &device)
    });
    let (mut net, mut optim, start) = checkpoint.resume(net, burn::optim::AdamConfig::new().init(), config)?;
    let batcher = SegBatcher { config: config.clone() };
    let steps_per_epoch = samples.len().div_ceil(opts.batch.max(1));
    let mut logs = Vec::new();
    for epoch in start..opts.epochs {
        let clock = std::time::Instant::now();
        let (mut sum, mut terms, mut steps) = (0.0, [0.0f64; 4], 0);
        for chunk in
            crate::learn::data::epoch_order(samples.len(), opts.seed, &[0x736567], epoch).chunks(opts.batch.max(1))
        {
            let mut items = Vec::with_capacity(chunk.len());
            for &i in chunk {
                let seed = derive_seed(opts.seed, &[0x736567, epoch as u64, i as u64]);
                let sample = if opts.redraw {
                    redrawn(&samples.get(i)?, config.points, derive_seed(seed, &[0x64726177]))
                } else {
                    samples.get(i)?
                };
                anyhow::ensure!(
                    sample.points.len() == config.points,
                    "a training cloud has {} points, the network takes {}",
                    sample.points.len(),
                    config.points
                );
                let sample = if opts.mirror && derive_seed(seed, &[0x6d6972]) % 2 == 1 {
                    mirrored(sample)
                } else {
                    sample
                };
                items.push(match (opts.augment, opts.scale_jitter > 0.0) {
                    (true, _) => augmented(sample, seed, true, 0.0),
                    (false, true) => augmented(sample, seed, false, opts.scale_jitter),
                    (false, false) => sample,
                });
            }
            let (grads, value, t) = seg_step(&net, &batcher, items, config, opts, &device);
            net = optim.step(
                learning_rate(opts, epoch * steps_per_epoch + steps, steps_per_epoch * opts.epochs),
                net,
                grads,
            );
            sum += value;
            for k in 0..4 {
                terms[k] += t[k] as f64;
            }
            steps += 1;
            on_step(epoch, steps, value);
        }
        let n = steps.max(1) as f64;
        let log = SegEpochLog {
            stage: "seg".into(),
            epoch,
            loss: sum / n,
            parts: terms.map(|t| t / n),
            steps,
            clouds_per_s: samples.len() as f64 / clock.elapsed().as_secs_f64().max(1e-9),
        };
        checkpoint.save(&net, &optim, config, epoch + 1)?;
        append_line(&run_dir.join("metrics.jsonl"), &serde_json::to_string(&log)?)?;
        on_epoch(&log);
        logs.push(log);
    }
    Ok(logs)
}

#[cfg(test)]
mod tests {
    use super::*;

    // Two clouds' losses computed apart with the pair's LossScale add up to the pair's loss,
    // terms and gradient: what lets seg_step run a batch's halves on two threads.
    #[test]
    fn halves_of_a_batch_add_up_to_the_batch() {
        let device = Device::flex().autodiff();
        let config = SegConfig::tiny(0, 0);
        let net = crate::learn::checkpoint::unseeded(|| SegNet::new(&config, &device));
        let cloud = |shift: f32, parts: u16| {
            let mut pts: Vec<[f32; 3]> = (0..64)
                .map(|i| {
                    [
                        (i % 8) as f32 * 0.1 + shift,
                        (i / 8) as f32 * 0.1,
                        (i % 3) as f32 * 0.05,
                    ]
                })
                .collect();
            normalise(&mut pts);
            SegSample {
                part: (0..64).map(|i| (i % parts as usize) as u16).collect(),
                motion: (0..64).map(|i| (i % 4) as u8).collect(),
                parts: parts as usize,
                points: pts,
            }
        };
        let both = [cloud(0.0, 2), cloud(0.3, 3)];
        let scale = LossScale::of(&both, 4, true);
        assert_eq!(
            scale,
            LossScale {
                points: 128,
                clouds: 2,
                parts: 5,
                assignment: 5.0
            }
        );
        let loss_of = |samples: &[SegSample]| {
            let out = net.forward(
                &SegInputs::new(
                    &samples.iter().map(|s| s.points.as_slice()).collect::<Vec<_>>(),
                    &config,
                    &device,
                ),
                &config,
            );
            seg_loss(out, samples, 4, &SegTrainOptions::default(), scale, &device)
        };
        let grad = |loss: Tensor<1>| -> Vec<f32> {
            net.mask_out
                .weight
                .grad(&loss.backward())
                .unwrap()
                .into_data()
                .try_to_vec()
                .unwrap()
        };
        let (whole, whole_terms) = loss_of(&both);
        let (a, a_terms) = loss_of(&both[..1]);
        let (b, b_terms) = loss_of(&both[1..]);
        let (w, sum) = (
            whole.clone().into_scalar::<f32>(),
            a.clone().into_scalar::<f32>() + b.clone().into_scalar::<f32>(),
        );
        assert!((w - sum).abs() < 1e-5 * w.abs().max(1.0), "{w} vs {sum}");
        for k in 0..4 {
            assert!((whole_terms[k] - a_terms[k] - b_terms[k]).abs() < 1e-5, "term {k}");
        }
        let (gw, ga, gb) = (grad(whole), grad(a), grad(b));
        let max = gw.iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(max > 0.0);
        assert!(
            gw.iter()
                .zip(ga.iter().zip(&gb))
                .all(|(w, (a, b))| (w - a - b).abs() <= 1e-4 * max),
            "gradients add up"
        );
    }

    // Training on two threads (the half-batches side by side) gives the one-thread run's
    // losses. (Without `fork` the halves' backward passes raced in burn-autodiff on the full
    // network within seconds; at this size they do not, so this test does not catch that.)
    #[test]
    fn training_on_two_threads_matches_one_thread() {
        let config = SegConfig::tiny(0, 0);
        let clouds: Vec<SegSample> = (0..24)
            .map(|c| {
                let mut pts: Vec<[f32; 3]> = (0..64)
                    .map(|i| {
                        [
                            (i % 8) as f32 * 0.1 + (c % 5) as f32 * 0.07,
                            (i / 8) as f32 * 0.1,
                            ((i + c) % 3) as f32 * 0.05,
                        ]
                    })
                    .collect();
                normalise(&mut pts);
                SegSample {
                    part: (0..64).map(|i| (i / 16) as u16 % (2 + c as u16 % 3)).collect(),
                    motion: (0..64).map(|i| (i / 16) as u8 % 4).collect(),
                    parts: 2 + c % 3,
                    points: pts,
                }
            })
            .collect();
        let data = burn::data::dataset::InMemDataset::new(clouds);
        let opts = SegTrainOptions {
            epochs: 3,
            batch: 4,
            lr: 1e-3,
            ..Default::default()
        };
        let losses = |threads: usize| {
            let dir = tempfile::tempdir().unwrap();
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let logs = pool
                .install(|| train_seg(&data, &config, &opts, dir.path(), &Device::flex(), |_, _, _| {}, |_| {}))
                .unwrap();
            logs.iter().map(|l| l.loss).collect::<Vec<_>>()
        };
        let two = losses(2);
        assert_eq!(two.len(), 3);
        assert!(two[2] < two[0], "{two:?}");
        assert_eq!(losses(1), two);
    }

    #[test]
    fn cosine_schedule_by_hand() {
        let opts = SegTrainOptions {
            lr: 1e-3,
            cosine: true,
            ..Default::default()
        };
        assert_eq!(learning_rate(&opts, 0, 100), 1e-3);
        assert!((learning_rate(&opts, 50, 100) - 5e-4).abs() < 1e-12);
        assert!(learning_rate(&opts, 100, 100).abs() < 1e-12);
        assert_eq!(learning_rate(&SegTrainOptions { cosine: false, ..opts }, 70, 100), 1e-3);
    }
}
