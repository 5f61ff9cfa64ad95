//! The learned joint head: an MLP that scores each candidate axis and pivot of a tree edge
//! (`infer::learned_joint`: the candidates and their features) with a softmax over the edge's
//! candidates, trained on ground-truth parts to pick the candidate nearest the true joint
//! (cross-entropy against that candidate). It replaces the rules' choice of axis and pivot, and
//! for a rotating child their continuous-or-revolute call: a second output per candidate, the
//! logit of a continuous joint about that candidate's line, trained (binary cross-entropy) on
//! the candidate nearest the true joint. Limits stay the rules' (`EdgeGeometry::joint_of`).

use burn::config::Config;
use burn::data::dataset::Dataset;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};

use super::checkpoint::{append_line, seeded, Checkpoint};
use super::data::epoch_order;
use super::gnn::cross_entropy;
use crate::infer::joint::ROTATING;
use crate::infer::learned_joint::{Candidates, FEATURES};
use crate::kinematics::pose::derive_seed;

/// Sizes of the joint head (`[joint.model]` of a train config file). Every field documents its
/// default.
#[derive(Config, Debug, PartialEq)]
pub struct JointHeadConfig {
    /// Features per candidate: `infer::learned_joint::FEATURES` (a run trained on another
    /// feature set is refused). Default: 39.
    #[config(default = 39)]
    pub features: usize,
    /// Width of the two hidden layers. Default: 64.
    #[config(default = 64)]
    pub hidden: usize,
    /// A third output per candidate: where a rotating joint's line is from the candidate's
    /// pivot, across its axis (two numbers over the child's size, in the candidate's
    /// `offset_frame`), trained by a Huber loss on the candidate nearest the true joint and
    /// added to the chosen pivot. Default: true (README, "From a scan to a URDF": the pivot
    /// offset; false trains and runs the head without it, as before 2026-12-24).
    #[config(default = true)]
    pub pivot_offset: bool,
}

impl Default for JointHeadConfig {
    fn default() -> Self {
        Self::new()
    }
}

/// How the joint head is trained (`[joint.train]`). Every field documents its default.
#[derive(Config, Debug, PartialEq)]
pub struct JointTrainOptions {
    /// Default: 30.
    #[config(default = 30)]
    pub epochs: usize,
    /// Tree edges per step. Default: 64.
    #[config(default = 64)]
    pub batch: usize,
    /// Adam's learning rate. Default: 1e-3.
    #[config(default = 1e-3)]
    pub lr: f64,
    /// Edges whose nearest candidate costs more than this (axis angle / 5 degrees + pivot
    /// distance / a tenth of the child) are left out: no candidate is the joint. Default: 6.
    #[config(default = 6.0)]
    pub max_cost: f64,
    /// Default: 0.
    #[config(default = 0)]
    pub seed: u64,
    /// Further copies of every training sample, each reduced to `seg_like_points` of its
    /// points (drawn at random, seeded) with its parts' borders traded within a radius uniform
    /// in [0, `seg_like_radius`] of the cloud's diagonal (`learn::boundary_swap`), so that the
    /// head also learns from parts cut as predicted segmentation cuts them. Default: 2 (README,
    /// "From a scan to a URDF": 0, 2 and 4 measured on the catalog and on real objects; 2 the
    /// better on the real ones, every joint column gaining over 0 on both).
    #[config(default = 2)]
    pub seg_like: usize,
    /// Default: 1024 (the seg stage's points).
    #[config(default = 1024)]
    pub seg_like_points: usize,
    /// Default: 0.04.
    #[config(default = 0.04)]
    pub seg_like_radius: f32,
}

/// The `k`-th seg-like copy of `sample` (`JointTrainOptions::seg_like`): `points` of its
/// points drawn without replacement, their labels with borders traded within a radius uniform
/// in [0, `radius_frac`] of the cloud's diagonal; seeded from `seed`, the sample and `k`.
pub fn seg_like_copy(
    sample: &crate::shard::reader::StoredSample,
    points: usize,
    radius_frac: f32,
    seed: u64,
    k: usize,
) -> crate::shard::reader::StoredSample {
    use crate::kinematics::pose::derive_seed;
    use rand::{Rng, SeedableRng};
    let seed = derive_seed(
        crate::learn::graph_data::example_seed(seed, &sample.record),
        &[0x7365676c, k as u64],
    );
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let n = sample.cloud.points.len();
    let mut idx = rand::seq::index::sample(&mut rng, n, points.min(n)).into_vec();
    idx.sort_unstable();
    let cloud = crate::scene::LabelledCloud {
        points: idx.iter().map(|&i| sample.cloud.points[i]).collect(),
        part: idx.iter().map(|&i| sample.cloud.part[i]).collect(),
        motion: idx.iter().map(|&i| sample.cloud.motion[i]).collect(),
    };
    let radius = rng.random_range(0.0..=radius_frac) * crate::infer::bbox_diagonal(&cloud.points) as f32;
    let part = crate::learn::boundary_swap::swap_boundaries(
        &cloud.points,
        &cloud.part,
        sample.record.parts.len(),
        radius,
        rng.random(),
    );
    crate::shard::reader::StoredSample {
        log_time: sample.log_time,
        record: sample.record.clone(),
        cloud: crate::scene::LabelledCloud { part, ..cloud },
        frames: Vec::new(),
    }
}

impl Default for JointTrainOptions {
    fn default() -> Self {
        Self::new()
    }
}

#[derive(Module, Debug)]
pub struct JointHead {
    first: Linear,
    second: Linear,
    score: Linear,
    continuous: Linear,
    offset: Option<Linear>,
}

/// The head's reading of one edge: per candidate, the softmax probability that it is the
/// joint, the probability that a rotating joint on its line is continuous, and (a head with
/// `pivot_offset`) the pivot offset.
#[derive(Debug, Clone, PartialEq)]
pub struct EdgeScores {
    pub candidate: Vec<f64>,
    pub continuous: Vec<f64>,
    pub offset: Option<Vec<[f64; 2]>>,
}

/// The Huber loss's threshold on a pivot offset (a fraction of the child's size): quadratic
/// within it, linear beyond, so that a few far-off true lines do not pull every estimate.
const OFFSET_HUBER: f64 = 0.05;

impl JointHead {
    pub fn new(config: &JointHeadConfig, device: &Device) -> Self {
        Self {
            first: LinearConfig::new(config.features, config.hidden).init(device),
            second: LinearConfig::new(config.hidden, config.hidden).init(device),
            score: LinearConfig::new(config.hidden, 1).init(device),
            continuous: LinearConfig::new(config.hidden, 1).init(device),
            // Built last, so that the other layers draw the weights they drew without it.
            offset: config
                .pivot_offset
                .then(|| LinearConfig::new(config.hidden, 2).init(device)),
        }
    }

    /// Scores [rows, 1], continuous-joint logits [rows, 1] and pivot offsets [rows, 2] (a head
    /// with `pivot_offset`) of candidate features [rows, features].
    pub fn forward(&self, x: Tensor<2>) -> (Tensor<2>, Tensor<2>, Option<Tensor<2>>) {
        let hidden = relu(self.second.forward(relu(self.first.forward(x))));
        let offset = self.offset.as_ref().map(|l| l.forward(hidden.clone()));
        (
            self.score.forward(hidden.clone()),
            self.continuous.forward(hidden),
            offset,
        )
    }

    /// The softmax over one edge's candidates, and each one's continuous-joint probability.
    pub fn scores(&self, candidates: &Candidates, device: &Device) -> EdgeScores {
        let rows = candidates.list.len();
        let x = Tensor::<2>::from_data(TensorData::new(candidates.feature_rows(), [rows, FEATURES]), device);
        let (scores, logits, offset) = self.forward(x);
        let offset = offset.map(|o| {
            let v: Vec<f32> = o.into_data().try_to_vec().expect("f32");
            v.chunks(2).map(|c| [c[0] as f64, c[1] as f64]).collect()
        });
        let scores: Vec<f32> = scores.into_data().try_to_vec().expect("f32");
        let logits: Vec<f32> = logits.into_data().try_to_vec().expect("f32");
        let top = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let e: Vec<f64> = scores.iter().map(|&s| ((s - top) as f64).exp()).collect();
        let sum: f64 = e.iter().sum();
        EdgeScores {
            candidate: e.iter().map(|v| v / sum).collect(),
            continuous: logits.iter().map(|&l| 1.0 / (1.0 + (-(l as f64)).exp())).collect(),
            offset,
        }
    }
}

/// One tree edge for training: its candidates' features (candidates x FEATURES), the index
/// of the one nearest the true joint, and for a rotating joint whether it is continuous.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JointExample {
    pub category: String,
    pub features: Vec<f32>,
    pub target: usize,
    pub continuous: Option<bool>,
    /// For a rotating joint: the true line's offset from the target candidate's pivot
    /// (`Candidates::offset_target`).
    pub offset: Option<[f32; 2]>,
}

impl JointExample {
    pub fn candidates(&self) -> usize {
        self.features.len() / FEATURES
    }
}

/// The example of one true joint (`truth_kind` as `infer::metrics::truth_kind` names it), or
/// `None` when no candidate comes within `max_cost` of it.
pub fn joint_example(
    category: &str,
    candidates: &Candidates,
    truth_motion: u8,
    truth_kind: &str,
    axis: [f64; 3],
    origin: [f64; 3],
    max_cost: f64,
) -> Option<JointExample> {
    let costs = candidates.costs(truth_motion, axis, origin);
    let (target, cost) = costs
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, &c)| (i, c))?;
    (cost <= max_cost).then(|| JointExample {
        category: category.to_string(),
        features: candidates.feature_rows(),
        target,
        continuous: match truth_kind {
            "continuous" if truth_motion == ROTATING => Some(true),
            "revolute" if truth_motion == ROTATING => Some(false),
            _ => None,
        },
        offset: (truth_motion == ROTATING).then(|| candidates.offset_target(target, axis, origin).map(|v| v as f32)),
    })
}

/// The training examples of one stored sample: every moving part with a true joint, its
/// candidates from the sample's ground-truth parts; also how many were left out (no candidate
/// within `max_cost`).
pub fn sample_examples(sample: &crate::shard::reader::StoredSample, max_cost: f64) -> (Vec<JointExample>, usize) {
    let record = &sample.record;
    let mut members: Vec<Vec<[f32; 3]>> = vec![Vec::new(); record.parts.len()];
    for (p, &l) in sample.cloud.points.iter().zip(&sample.cloud.part) {
        if let Some(m) = members.get_mut(l as usize) {
            m.push(*p);
        }
    }
    let (mut out, mut left_out) = (Vec::new(), 0);
    for part in &record.parts {
        let (Some(parent), Some(axis), Some(origin)) = (part.parent, part.axis, part.origin) else {
            continue;
        };
        if part.motion == 0 {
            continue;
        }
        let Some(set) = Candidates::new(&members[parent as usize], &members[part.id as usize], part.motion) else {
            continue;
        };
        let kind = crate::infer::metrics::truth_kind(&part.joint_type);
        match joint_example(&record.category, &set, part.motion, kind, axis, origin, max_cost) {
            Some(example) => out.push(example),
            None => left_out += 1,
        }
    }
    (out, left_out)
}

struct Batch {
    x: Tensor<2>,
    /// 0 where a candidate is padding, 1 elsewhere: [edges, most candidates].
    mask: Tensor<2>,
    target: Tensor<2>,
    /// Per candidate: 1 for the target of a continuous joint, 0 elsewhere; and 1 where that
    /// counts (the target of a rotating joint), 0 elsewhere: [edges, most candidates].
    continuous: Tensor<2>,
    continuous_mask: Tensor<2>,
    /// Per candidate row: the pivot offset target [edges * width, 2], and 1 where it counts
    /// (the target of a rotating joint) [edges * width, 1].
    offset: Tensor<2>,
    offset_mask: Tensor<2>,
    offsets: usize,
    edges: usize,
    width: usize,
    targets: Vec<usize>,
    kinds: Vec<Option<bool>>,
}

fn batch(items: &[JointExample], device: &Device) -> Batch {
    let width = items.iter().map(JointExample::candidates).max().unwrap_or(1).max(1);
    let edges = items.len();
    let mut x = vec![0f32; edges * width * FEATURES];
    let mut mask = vec![0f32; edges * width];
    let mut target = vec![0f32; edges * width];
    let mut continuous = vec![0f32; edges * width];
    let mut continuous_mask = vec![0f32; edges * width];
    let mut offset = vec![0f32; edges * width * 2];
    let mut offset_mask = vec![0f32; edges * width];
    for (i, item) in items.iter().enumerate() {
        let k = item.candidates();
        x[i * width * FEATURES..(i * width + k) * FEATURES].copy_from_slice(&item.features);
        mask[i * width..i * width + k].fill(1.0);
        target[i * width + item.target] = 1.0;
        if let Some(c) = item.continuous {
            continuous[i * width + item.target] = c as u8 as f32;
            continuous_mask[i * width + item.target] = 1.0;
        }
        if let Some(o) = item.offset {
            let row = i * width + item.target;
            offset[2 * row..2 * row + 2].copy_from_slice(&o);
            offset_mask[row] = 1.0;
        }
    }
    let grid = |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [edges, width]), device);
    Batch {
        x: Tensor::<2>::from_data(TensorData::new(x, [edges * width, FEATURES]), device),
        mask: grid(mask),
        target: grid(target),
        continuous: grid(continuous),
        continuous_mask: grid(continuous_mask),
        offsets: items.iter().filter(|i| i.offset.is_some()).count(),
        offset: Tensor::<2>::from_data(TensorData::new(offset, [edges * width, 2]), device),
        offset_mask: Tensor::<2>::from_data(TensorData::new(offset_mask, [edges * width, 1]), device),
        edges,
        width,
        targets: items.iter().map(|i| i.target).collect(),
        kinds: items.iter().map(|i| i.continuous).collect(),
    }
}

/// What one batch scores.
struct BatchOutcome {
    loss: Tensor<1>,
    /// Edges whose best-scored candidate is the target.
    right: usize,
    /// Rotating edges, and those whose target's continuous-or-revolute call is right.
    rotating: usize,
    kind_right: usize,
    /// Summed distance (over the child's size) of the target's offset from the true line's.
    offset_error: f64,
}

/// Cross-entropy over each edge's candidates (padding masked out) plus, for rotating joints,
/// binary cross-entropy of the target candidate's continuous logit and (a head with
/// `pivot_offset`) the Huber loss of its pivot offset, summed over the two directions.
fn batch_loss(head: &JointHead, b: &Batch) -> BatchOutcome {
    let (scores, logits, offset) = head.forward(b.x.clone());
    let masked = scores.reshape([b.edges, b.width]) + (b.mask.clone() - 1.0).mul_scalar(1e9);
    let picked: Vec<f32> = masked.clone().into_data().try_to_vec().expect("f32");
    let right = (0..b.edges)
        .filter(|&i| super::gnn_train::argmax(&picked[i * b.width..(i + 1) * b.width]) == b.targets[i])
        .count();
    let logits = logits.reshape([b.edges, b.width]);
    let values: Vec<f32> = logits.clone().into_data().try_to_vec().expect("f32");
    let (mut rotating, mut kind_right) = (0, 0);
    for (i, kind) in b.kinds.iter().enumerate() {
        if let Some(c) = kind {
            rotating += 1;
            kind_right += ((values[i * b.width + b.targets[i]] > 0.0) == *c) as usize;
        }
    }
    // Binary cross-entropy from logits in its stable form: max(l, 0) - y l + log(1 + e^-|l|).
    let bce =
        logits.clone().clamp_min(0.0) - logits.clone() * b.continuous.clone() + (logits.abs().neg().exp() + 1.0).log();
    let kind_loss = (bce * b.continuous_mask.clone()).sum() / (rotating.max(1) as f64);
    let mut loss = cross_entropy(masked, b.target.clone()) + kind_loss;
    let mut offset_error = 0.0;
    if let Some(offset) = offset {
        let error = (offset - b.offset.clone()) * b.offset_mask.clone();
        let e: Vec<f32> = error.clone().into_data().try_to_vec().expect("f32");
        offset_error = e.chunks(2).map(|c| (c[0] as f64).hypot(c[1] as f64)).sum();
        let a = error.abs();
        let inner = a.clone().clamp_max(OFFSET_HUBER);
        let huber = inner.clone().powf_scalar(2.0).mul_scalar(0.5) + (a - inner).mul_scalar(OFFSET_HUBER);
        loss = loss + huber.sum().div_scalar(b.offsets.max(1) as f64 * OFFSET_HUBER);
    }
    BatchOutcome {
        loss,
        right,
        rotating,
        kind_right,
        offset_error,
    }
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct JointEpochLog {
    pub stage: String,
    pub epoch: usize,
    pub loss: f64,
    /// Share of training edges whose best-scored candidate is the nearest one.
    pub accuracy: f64,
    /// Share of rotating training edges whose nearest candidate gets the right continuous or
    /// revolute call.
    pub kind_accuracy: f64,
    /// Mean distance, over the child's size, of the nearest candidate's pivot moved by the
    /// head's offset from the true line, over rotating training edges (0 without
    /// `pivot_offset`).
    #[serde(default)]
    pub offset_error: f64,
    pub steps: usize,
    pub edges_per_s: f64,
}

/// Trains (or resumes) the joint head in `run_dir/joint/`; one `JointEpochLog` per epoch to
/// `run_dir/metrics.jsonl`.
pub fn train_joint_head<E: std::error::Error + Send + Sync + 'static>(
    examples: &impl Dataset<JointExample, E>,
    config: &JointHeadConfig,
    opts: &JointTrainOptions,
    run_dir: &std::path::Path,
    device: &Device,
    mut on_step: impl FnMut(usize, usize, f64),
    mut on_epoch: impl FnMut(&JointEpochLog),
) -> anyhow::Result<Vec<JointEpochLog>> {
    anyhow::ensure!(
        config.features == FEATURES,
        "joint.model.features is {} but this khfarm's candidates have {FEATURES}",
        config.features
    );
    anyhow::ensure!(
        !examples.is_empty(),
        "no training joints: the dataset's train split has no moving part with a joint"
    );
    const KEY: u64 = 0x6a6f696e74;
    let checkpoint = Checkpoint::create(run_dir, "joint")?;
    let device = device.clone().autodiff();
    let head = seeded(&device, derive_seed(opts.seed, &[KEY]), || {
        JointHead::new(config, &device)
    });
    let optim = burn::optim::AdamConfig::new().init();
    let (mut head, mut optim, start) = checkpoint.resume(head, optim, config)?;
    let mut logs = Vec::new();
    for epoch in start..opts.epochs {
        let clock = std::time::Instant::now();
        let (mut sum, mut right, mut steps) = (0.0, 0usize, 0usize);
        let (mut rotating, mut kind_right, mut offset_error) = (0usize, 0usize, 0.0);
        for chunk in epoch_order(examples.len(), opts.seed, &[KEY], epoch).chunks(opts.batch.max(1)) {
            let items = chunk.iter().map(|&i| examples.get(i)).collect::<Result<Vec<_>, E>>()?;
            let b = batch(&items, &device);
            let outcome = batch_loss(&head, &b);
            let value = outcome.loss.clone().into_scalar::<f32>() as f64;
            let grads = burn::optim::GradientsParams::from_grads(outcome.loss.backward(), &head);
            head = optim.step(opts.lr, head, grads);
            sum += value;
            right += outcome.right;
            rotating += outcome.rotating;
            kind_right += outcome.kind_right;
            offset_error += outcome.offset_error;
            steps += 1;
            on_step(epoch, steps, value);
        }
        let log = JointEpochLog {
            stage: "joint".into(),
            epoch,
            loss: sum / steps.max(1) as f64,
            accuracy: right as f64 / examples.len().max(1) as f64,
            kind_accuracy: kind_right as f64 / rotating.max(1) as f64,
            offset_error: offset_error / rotating.max(1) as f64,
            steps,
            edges_per_s: examples.len() as f64 / clock.elapsed().as_secs_f64().max(1e-9),
        };
        checkpoint.save(&head, &optim, config, epoch + 1)?;
        append_line(&run_dir.join("metrics.jsonl"), &serde_json::to_string(&log)?)?;
        on_epoch(&log);
        logs.push(log);
    }
    Ok(logs)
}

/// The trained joint head of `run_dir`, or `None` when the run has no `joint` stage.
pub fn load_joint_head(run_dir: &std::path::Path, device: &Device) -> anyhow::Result<Option<JointHead>> {
    if !run_dir.join("joint").join("state.json").exists() {
        return Ok(None);
    }
    let (head, config, _) =
        Checkpoint::load_trained(run_dir, "joint", |c: &JointHeadConfig| JointHead::new(c, device))?;
    if config.features != FEATURES {
        return Err(crate::learn::checkpoint::ForeignStage {
            run: run_dir.display().to_string(),
            stage: "joint".into(),
            reason: format!(
                "it scores {} features per candidate, this khfarm {FEATURES}",
                config.features
            ),
        }
        .into());
    }
    Ok(Some(head))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::data::dataset::InMemDataset;

    // A seg-like copy is a seeded subset of the sample's own points, in their order, with the
    // record untouched and labels only of the sample's parts; copies k differ.
    #[test]
    fn seg_like_copies_are_seeded_subsets_of_the_sample() {
        let sample = crate::learn::graph_data::tests::sample();
        let a = seg_like_copy(&sample, 20, 0.2, 3, 0);
        assert_eq!(a.cloud.points.len(), 20);
        assert_eq!(a.record, sample.record);
        let mut at = 0;
        for p in &a.cloud.points {
            let i = (at..sample.cloud.points.len())
                .find(|&i| sample.cloud.points[i] == *p)
                .expect("a point of the sample, in order");
            at = i + 1;
        }
        assert!(a.cloud.part.iter().all(|l| [0, 2, 3].contains(l)));
        assert_eq!(a.cloud.part.len(), 20);
        let again = seg_like_copy(&sample, 20, 0.2, 3, 0);
        assert_eq!(
            (&again.cloud.points, &again.cloud.part),
            (&a.cloud.points, &a.cloud.part)
        );
        let b = seg_like_copy(&sample, 20, 0.2, 3, 1);
        assert_ne!(b.cloud.points, a.cloud.points);
        // More points asked for than there are: every point, once.
        assert_eq!(seg_like_copy(&sample, 100, 0.0, 3, 0).cloud.points, sample.cloud.points);
    }

    /// Edges whose right candidate is the one whose first feature is largest, among 3 to 8.
    fn examples(n: usize) -> Vec<JointExample> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        (0..n)
            .map(|_| {
                let k = rng.random_range(3..=8);
                let features: Vec<f32> = (0..k * FEATURES).map(|_| rng.random_range(-1.0..1.0)).collect();
                let target = (0..k)
                    .max_by(|&a, &b| features[a * FEATURES].total_cmp(&features[b * FEATURES]))
                    .unwrap();
                // Rotating joints (two in three) are continuous where the target's second
                // feature is positive.
                let continuous = (rng.random_range(0..3) > 0).then(|| features[target * FEATURES + 1] > 0.0);
                // Their pivot offsets are a tenth of the target's third and fourth features.
                let at = target * FEATURES;
                let offset = continuous.map(|_| [0.1 * features[at + 2], -0.1 * features[at + 3]]);
                JointExample {
                    category: "Test".into(),
                    features,
                    target,
                    continuous,
                    offset,
                }
            })
            .collect()
    }

    // The offset layer is built after the others, so a head without it starts from the
    // weights the head had before it existed, and scores without offsets.
    #[test]
    fn a_head_without_the_pivot_offset_is_the_head_of_before() {
        let device = crate::learn::backend::Backend::Flex.device().unwrap();
        let build = |pivot_offset| {
            seeded(&device, 5, || {
                JointHead::new(
                    &JointHeadConfig {
                        pivot_offset,
                        ..JointHeadConfig::default()
                    },
                    &device,
                )
            })
        };
        let (with, without) = (build(true), build(false));
        let weights = |l: &Linear| -> Vec<f32> { l.weight.val().into_data().try_to_vec().unwrap() };
        for (a, b) in [
            (&with.first, &without.first),
            (&with.second, &without.second),
            (&with.score, &without.score),
            (&with.continuous, &without.continuous),
        ] {
            assert_eq!(weights(a), weights(b));
        }
        assert!(with.offset.is_some() && without.offset.is_none());
        let x = Tensor::<2>::from_data(TensorData::new(vec![0.5f32; 3 * FEATURES], [3, FEATURES]), &device);
        assert_eq!(with.forward(x.clone()).2.unwrap().dims(), [3, 2]);
        assert!(without.forward(x).2.is_none());
    }

    #[test]
    fn learns_to_pick_the_candidate_its_features_single_out_and_resumes() {
        let tmp = tempfile::tempdir().unwrap();
        let items = examples(256);
        let data = InMemDataset::new(items.clone());
        let device = crate::learn::backend::Backend::Flex.device().unwrap();
        let opts = JointTrainOptions {
            epochs: 40,
            lr: 3e-3,
            ..JointTrainOptions::default()
        };
        let train = || {
            train_joint_head(
                &data,
                &JointHeadConfig::default(),
                &opts,
                tmp.path(),
                &device,
                |_, _, _| {},
                |_| {},
            )
            .unwrap()
        };
        let logs = train();
        assert_eq!(logs.len(), 40);
        assert!(logs[39].accuracy > 0.9, "{:?}", logs.last());
        assert!(logs[39].kind_accuracy > 0.9, "{:?}", logs.last());
        assert!(logs[39].loss < 0.5 * logs[0].loss, "{:?} {:?}", logs[0], logs[39]);
        // Offsets spread over [-0.1, 0.1]: learned to within a fifth of that.
        assert!(
            logs[39].offset_error < 0.02 && logs[39].offset_error < 0.5 * logs[0].offset_error,
            "{:?} {:?}",
            logs[0],
            logs[39]
        );
        // Finished: nothing more to train; the loaded head gives the same picks.
        let again = train();
        assert!(again.is_empty());
        let head = load_joint_head(tmp.path(), &device).unwrap().unwrap();
        let b = batch(&items[..64], &device);
        let outcome = batch_loss(&head, &b);
        assert!(outcome.right > 56, "{} of 64", outcome.right);
        assert!(
            outcome.kind_right as f64 > 0.85 * outcome.rotating as f64,
            "{} of {}",
            outcome.kind_right,
            outcome.rotating
        );
        assert!(load_joint_head(&tmp.path().join("none"), &device).unwrap().is_none());
    }
}
