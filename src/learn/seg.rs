//! The part segmentation network (PartNet-style instance segmentation on a PointNet++
//! backbone, sized for CPU training):
//! - SA1: 256 centres by farthest-point sampling, 32 neighbours by ball query (radius 0.2 of
//!   the object's half-diagonal), shared MLP (3 + 6)-32-32-64 on relative coordinates and
//!   shape features, max-pool;
//! - SA2: 64 centres, 32 neighbours (radius 0.4), MLP (3 + 64)-64-64-128, max-pool;
//! - SA3: global, MLP (3 + 128)-128-256, max-pool;
//! - shape features (`shape_neighbours` > 0, default 16): each point's nearest-neighbour
//!   covariance over its trace, six numbers per point given to SA1 (per neighbour) and FP1;
//! - optionally SA0 (`local_neighbours` > 0): every point's nearest neighbours, MLP 3-32-64 on
//!   their relative coordinates, max-pool, a fine local feature per point for FP1;
//! - feature propagation back to every point (inverse-distance interpolation from the 3
//!   nearest centres, concatenated with the skip features, MLP): 128 features per point.
//!
//! Heads: motion type per point (4 classes, cross-entropy); instance masks (softmax over
//! `masks` = 24 per point) with a confidence per mask from its own points' features (their
//! mean weighted by the mask's probabilities, its share of the points and the global feature,
//! MLP 385-64-1; `pooled_confidence`, else one linear layer from the global feature, as in
//! older runs). The mask loss matches predicted masks to ground-truth parts by Hungarian
//! assignment on soft IoU and maximises the matched IoU; the confidence is trained (squared
//! error) toward each matched mask's IoU with its part (0 for unmatched masks): by default
//! the IoU of the part inference makes of it, the points whose most probable mask it is
//! (`hard_confidence`), else its soft IoU. Inference: argmax mask per point; masks with fewer
//! than `min_points` points or confidence under `min_confidence` are dropped.
//!
//! Neighbour indices and interpolation weights depend on coordinates only and are computed on
//! the host per sample; the network gathers features with `select`.

use burn::data::dataset::Dataset;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{log_softmax, relu, sigmoid};
use burn::tensor::{Device, Int, Tensor, TensorData};

use super::matching::max_weight_assignment;
use super::sampling::{ball_query, farthest_point_sampling, k_nearest};

/// The pooled confidence head's input per mask, in this order: 128 mean features, 256 global,
/// 1 share (the order the trained runs' weights expect).
const POOLED_CONFIDENCE_INPUT: usize = 128 + 256 + 1;

/// Per mask, the mean of the points' features weighted by the mask's probabilities, and the
/// mask's share of the points (its probabilities' sum over the point count): masks
/// [b, n, m] and features [b, n, c] to [b, m, c] and [b, m, 1].
fn mask_pooled(masks: Tensor<3>, features: Tensor<3>) -> (Tensor<3>, Tensor<3>) {
    let [_, n, _] = masks.dims();
    let weights = masks.swap_dims(1, 2); // [b, m, n]
    let mass = weights.clone().sum_dim(2); // [b, m, 1]
    let mean = weights.matmul(features) / mass.clone().add_scalar(1e-6);
    (mean, mass.div_scalar(n as f32))
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct SegConfig {
    /// Points per cloud given to the network. Default: 1024.
    pub points: usize,
    /// Instance masks. Default: 24.
    pub masks: usize,
    /// SA1 / SA2 centres. Default: 256 / 64.
    pub centres: [usize; 2],
    /// Neighbours per centre. Default: 32.
    pub neighbours: usize,
    /// Ball radii (object half-diagonal = 1). Default: 0.2 / 0.4.
    pub radii: [f32; 2],
    /// Nearest neighbours of every point for the optional per-point local level (SA0); 0, the
    /// default, leaves it out. On the catalog SA0 (16) halved seg throughput on this CPU and,
    /// at equal training time, lowered mAP (0.673 against 0.747), though it separated more
    /// of the small knobs.
    #[serde(default)]
    pub local_neighbours: usize,
    /// Nearest neighbours of every point whose covariance (divided by its trace: six
    /// sign-free, scale-free numbers that say whether the surface there is flat, and facing
    /// where, an edge, or a blob) is an input feature of SA1 and FP1; 0 leaves them out (runs
    /// trained before they existed). Default: 16 (on the catalog, 40 epochs: clean mAP 0.824
    /// against 0.785 without, storage furniture 0.650 against 0.545).
    #[serde(default)]
    pub shape_neighbours: usize,
    /// Each mask's confidence from the features of its own points (the per-point features
    /// averaged with the mask's probabilities as weights, with the global feature and the
    /// mask's share of the points, MLP 385-64-1) instead of from the global feature alone (one
    /// linear layer to all masks at once: it cannot see which points a mask holds). Default:
    /// true (false in runs trained before it existed).
    #[serde(default)]
    pub pooled_confidence: bool,
}

impl SegConfig {
    /// Shape features per point the network takes: `SHAPE_FEATURES`, or 0 when they are off.
    fn shape_width(&self) -> usize {
        if self.shape_neighbours > 0 {
            SHAPE_FEATURES
        } else {
            0
        }
    }
}

impl Default for SegConfig {
    fn default() -> Self {
        Self {
            points: 1024,
            masks: 24,
            centres: [256, 64],
            neighbours: 32,
            radii: [0.2, 0.4],
            local_neighbours: 0,
            shape_neighbours: 16,
            pooled_confidence: true,
        }
    }
}

/// One cloud, normalised (centre of its bounding box at 0, half-diagonal 1), with labels.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SegSample {
    pub points: Vec<[f32; 3]>,
    /// Ground-truth part per point, dense ids 0..parts.
    pub part: Vec<u16>,
    pub motion: Vec<u8>,
    pub parts: usize,
}

/// Normalises `points` in place; returns (centre, half-diagonal) used.
pub fn normalise(points: &mut [[f32; 3]]) -> ([f32; 3], f32) {
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    for p in points.iter() {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let centre = [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]));
    let scale = 0.5 * (0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum::<f32>().sqrt().max(1e-9);
    for p in points.iter_mut() {
        for k in 0..3 {
            p[k] = (p[k] - centre[k]) / scale;
        }
    }
    (centre, scale)
}

/// Host-side structure of one sample: neighbour indices, relative coordinates, interpolation.
struct Levels {
    /// Per SA level: neighbour index (into the level's input) per centre x neighbour.
    groups: [Vec<usize>; 2],
    /// Per SA level: relative coordinates / radius, per centre x neighbour x 3; SA1 appends
    /// each neighbour's shape features (x 9 then).
    relative: [Vec<f32>; 2],
    /// SA2 centres' coordinates (SA3's input).
    sa2_xyz: Vec<f32>,
    /// FP2 (SA2 -> SA1 centres) and FP1 (SA1 centres -> points): 3 nearest, weights.
    interp: [(Vec<usize>, Vec<f32>); 2],
    /// SA0: every point's `local_neighbours` nearest points, coordinates relative to the point
    /// divided by `LOCAL_SCALE`, per point x neighbour x 3 (empty when SA0 is off).
    local: Vec<f32>,
    /// Shape features per point x `SHAPE_FEATURES` (empty when they are off).
    shape: Vec<f32>,
}

/// SA0's output features per point.
const LOCAL_FEATURES: usize = 64;

/// SA0's relative coordinates are divided by this (object half-diagonal = 1), so that a
/// neighbourhood of 16 points on a typical object spans about one unit.
const LOCAL_SCALE: f32 = 0.1;

/// For every point, the coordinates of its `k` nearest points (itself included, nearest first,
/// ties to the lower index) relative to it, divided by `LOCAL_SCALE`: n x k x 3 values.
fn local_neighbourhoods(points: &[[f32; 3]], k: usize) -> Vec<f32> {
    let k = k.min(points.len());
    let mut out = Vec::with_capacity(points.len() * k * 3);
    for (q, near) in points.iter().zip(k_nearest(points, k).chunks(k.max(1))) {
        for &i in near {
            out.extend((0..3).map(|c| (points[i][c] - q[c]) / LOCAL_SCALE));
        }
    }
    out
}

/// Shape features per point (see `shape_features`).
const SHAPE_FEATURES: usize = 6;

/// Shape features per point: the covariance C of the point's `k` nearest points (itself
/// included) over its trace, as (xx, yy, zz, xy, xz, yz). They do not change with the sign of
/// a normal (unoriented clouds, both faces of thin panels) nor with scale: a flat patch with
/// normal n gives (I - n n^T) / 2, a straight edge along u gives u u^T, a blob I / 3 (also
/// what coincident points get).
fn shape_features(points: &[[f32; 3]], k: usize) -> Vec<f32> {
    let k = k.min(points.len());
    let mut out = Vec::with_capacity(points.len() * SHAPE_FEATURES);
    for near in k_nearest(points, k).chunks(k.max(1)) {
        let m = near.len().max(1) as f64;
        let mean = [0, 1, 2].map(|c| near.iter().map(|&i| points[i][c] as f64).sum::<f64>() / m);
        let mut cov = [0f64; SHAPE_FEATURES];
        for &i in near {
            let v = [0, 1, 2].map(|c| points[i][c] as f64 - mean[c]);
            for (slot, (a, b)) in cov.iter_mut().zip([(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]) {
                *slot += v[a] * v[b];
            }
        }
        let trace = cov[0] + cov[1] + cov[2];
        if trace > 1e-18 {
            out.extend(cov.iter().map(|v| (v / trace) as f32));
        } else {
            out.extend([1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0, 0.0, 0.0, 0.0]);
        }
    }
    out
}

fn three_nn(from: &[[f32; 3]], to: &[[f32; 3]]) -> (Vec<usize>, Vec<f32>) {
    let mut idx = Vec::with_capacity(to.len() * 3);
    let mut w = Vec::with_capacity(to.len() * 3);
    for q in to {
        let mut best = [(f32::MAX, 0usize); 3];
        for (i, p) in from.iter().enumerate() {
            let d = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
            if d < best[2].0 {
                best[2] = (d, i);
                best.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            }
        }
        let inv: Vec<f32> = best.iter().map(|(d, _)| 1.0 / (d.max(0.0) + 1e-8)).collect();
        let sum: f32 = inv.iter().sum();
        for k in 0..3 {
            idx.push(if best[k].0 == f32::MAX { best[0].1 } else { best[k].1 });
            w.push(if best[k].0 == f32::MAX { 0.0 } else { inv[k] / sum });
        }
    }
    (idx, w)
}

fn levels(points: &[[f32; 3]], config: &SegConfig) -> Levels {
    let c1 = farthest_point_sampling(points, config.centres[0], 0);
    let xyz1: Vec<[f32; 3]> = c1.iter().map(|&i| points[i]).collect();
    let c2 = farthest_point_sampling(&xyz1, config.centres[1], 0);
    let xyz2: Vec<[f32; 3]> = c2.iter().map(|&i| xyz1[i]).collect();
    let shape = if config.shape_neighbours > 0 {
        shape_features(points, config.shape_neighbours)
    } else {
        Vec::new()
    };
    // Per neighbour: its coordinates relative to the centre over the radius, then `extra`
    // features per input point (`width` of them).
    let group = |input: &[[f32; 3]], centres: &[[f32; 3]], radius: f32, extra: &[f32], width: usize| {
        let g = ball_query(input, centres, radius, config.neighbours);
        let mut rel = Vec::with_capacity(centres.len() * config.neighbours * (3 + width));
        for (c, members) in centres.iter().zip(&g) {
            for &m in members {
                rel.extend((0..3).map(|k| (input[m][k] - c[k]) / radius));
                rel.extend_from_slice(&extra[m * width..(m + 1) * width]);
            }
        }
        (g.into_iter().flatten().collect::<Vec<_>>(), rel)
    };
    let width = config.shape_width();
    let (g1, r1) = group(points, &xyz1, config.radii[0], &shape, width);
    let (g2, r2) = group(&xyz1, &xyz2, config.radii[1], &[], 0);
    let local = if config.local_neighbours > 0 {
        local_neighbourhoods(points, config.local_neighbours)
    } else {
        Vec::new()
    };
    Levels {
        groups: [g1, g2],
        relative: [r1, r2],
        sa2_xyz: xyz2.iter().flatten().copied().collect(),
        interp: [three_nn(&xyz2, &xyz1), three_nn(&xyz1, points)],
        local,
        shape,
    }
}

#[derive(Module, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
}

impl Mlp {
    pub fn new(sizes: &[usize], device: &Device) -> Self {
        Self {
            layers: sizes
                .windows(2)
                .map(|w| LinearConfig::new(w[0], w[1]).init(device))
                .collect(),
        }
    }

    /// ReLU after every layer.
    pub fn forward<const D: usize>(&self, mut x: Tensor<D>) -> Tensor<D> {
        for l in &self.layers {
            x = relu(l.forward(x));
        }
        x
    }
}

#[derive(Module, Debug)]
pub struct SegNet {
    /// SA0, the per-point local level: MLP 3-32-64 over each point's nearest neighbours.
    sa0: Option<Mlp>,
    sa1: Mlp,
    sa2: Mlp,
    sa3: Mlp,
    fp3: Mlp,
    fp2: Mlp,
    fp1: Mlp,
    motion_hidden: Linear,
    motion_out: Linear,
    mask_hidden: Linear,
    mask_out: Linear,
    /// The pooled confidence head's hidden layer (`pooled_confidence`).
    confidence_hidden: Option<Linear>,
    confidence: Linear,
    masks: usize,
}

pub struct SegOutput {
    /// [b, n, 4] motion logits, [b, n, masks] mask probabilities and their logarithms,
    /// [b, masks] confidences.
    pub motion: Tensor<3>,
    pub masks: Tensor<3>,
    pub mask_log: Tensor<3>,
    pub confidence: Tensor<2>,
}

fn index(values: Vec<i64>, device: &Device) -> Tensor<1, Int> {
    let n = values.len();
    Tensor::<1, Int>::from_data(TensorData::new(values, [n]), device)
}

/// Gather indices for rows of a [b * rows_per_sample, c] feature matrix from per-sample
/// indices (each sample's rows offset by `rows_per_sample`).
fn gather_index(per_sample: &[&Vec<usize>], rows_per_sample: usize, device: &Device) -> Tensor<1, Int> {
    index(
        per_sample
            .iter()
            .enumerate()
            .flat_map(|(s, v)| v.iter().map(move |&i| (s * rows_per_sample + i) as i64))
            .collect(),
        device,
    )
}

/// Gathers rows of `features` [b * m, c] by `idx`, `k` per group: [groups, k, c].
fn gather(features: Tensor<2>, idx: Tensor<1, Int>, k: usize) -> Tensor<3> {
    let [_, c] = features.dims();
    let [total] = idx.dims();
    features.select(0, idx).reshape([total / k, k, c])
}

/// The network's input for a batch of normalised clouds: coordinates and the host-computed
/// neighbourhoods (farthest-point sampling, ball query, 3 nearest centres) as tensors.
pub struct SegInputs {
    clouds: usize,
    /// SA1 / SA2 relative coordinates: [b m1, k, 3 (+ 6 shape features)], [b m2, k, 3].
    relative: [Tensor<3>; 2],
    /// SA2 neighbours as rows of SA1's output.
    sa2_groups: Tensor<1, Int>,
    /// SA2 centres: [b, m2, 3].
    sa2_xyz: Tensor<3>,
    /// FP2 (SA2 -> SA1 centres) and FP1 (SA1 centres -> points): 3 nearest rows, weights
    /// [b fine, 3, 1].
    interp: [(Tensor<1, Int>, Tensor<3>); 2],
    /// Every point: [b n, 3].
    xyz: Tensor<2>,
    /// SA0 relative coordinates [b n, k0, 3], when the configuration has SA0.
    local: Option<Tensor<3>>,
    /// Shape features [b n, 6], when the configuration has them.
    shape: Option<Tensor<2>>,
}

impl SegInputs {
    pub fn new(clouds: &[&[[f32; 3]]], config: &SegConfig, device: &Device) -> Self {
        use rayon::prelude::*;
        let b = clouds.len();
        let (n, [m1, m2], k) = (config.points, config.centres, config.neighbours);
        assert!(
            clouds.iter().all(|c| c.len() == n),
            "clouds of a batch have {n} points each"
        );
        let lv: Vec<Levels> = clouds.par_iter().map(|c| levels(c, config)).collect();
        let shape = config.shape_width();
        let f3 = |v: Vec<f32>, s: [usize; 3]| Tensor::<3>::from_data(TensorData::new(v, s), device);
        let interp = |level: usize, rows: usize, fine: usize| {
            (
                gather_index(&lv.iter().map(|l| &l.interp[level].0).collect::<Vec<_>>(), rows, device),
                f3(
                    lv.iter().flat_map(|l| l.interp[level].1.iter().copied()).collect(),
                    [b * fine, 3, 1],
                ),
            )
        };
        Self {
            clouds: b,
            relative: [
                f3(
                    lv.iter().flat_map(|l| l.relative[0].iter().copied()).collect(),
                    [b * m1, k, 3 + shape],
                ),
                f3(
                    lv.iter().flat_map(|l| l.relative[1].iter().copied()).collect(),
                    [b * m2, k, 3],
                ),
            ],
            sa2_groups: gather_index(&lv.iter().map(|l| &l.groups[1]).collect::<Vec<_>>(), m1, device),
            sa2_xyz: f3(lv.iter().flat_map(|l| l.sa2_xyz.iter().copied()).collect(), [b, m2, 3]),
            interp: [interp(0, m2, m1), interp(1, m1, n)],
            xyz: Tensor::<2>::from_data(
                TensorData::new(
                    clouds
                        .iter()
                        .flat_map(|c| c.iter().flatten().copied())
                        .collect::<Vec<f32>>(),
                    [b * n, 3],
                ),
                device,
            ),
            local: (config.local_neighbours > 0).then(|| {
                f3(
                    lv.iter().flat_map(|l| l.local.iter().copied()).collect(),
                    [b * n, config.local_neighbours, 3],
                )
            }),
            shape: (shape > 0).then(|| {
                Tensor::<2>::from_data(
                    TensorData::new(
                        lv.iter().flat_map(|l| l.shape.iter().copied()).collect::<Vec<f32>>(),
                        [b * n, shape],
                    ),
                    device,
                )
            }),
        }
    }
}

/// A training batch: the inputs and the samples (their labels drive the matching loss).
pub struct SegBatch {
    pub inputs: SegInputs,
    pub samples: Vec<SegSample>,
}

/// burn `Batcher`: segmentation samples to a `SegBatch`.
#[derive(Debug, Clone)]
pub struct SegBatcher {
    pub config: SegConfig,
}

impl burn::data::dataloader::batcher::Batcher<SegSample, SegBatch> for SegBatcher {
    fn batch(&self, items: Vec<SegSample>, device: &Device) -> SegBatch {
        let inputs = SegInputs::new(
            &items.iter().map(|s| s.points.as_slice()).collect::<Vec<_>>(),
            &self.config,
            device,
        );
        SegBatch { inputs, samples: items }
    }
}

impl SegNet {
    pub fn new(config: &SegConfig, device: &Device) -> Self {
        let local = if config.local_neighbours > 0 { LOCAL_FEATURES } else { 0 };
        let shape = config.shape_width();
        Self {
            sa0: (config.local_neighbours > 0).then(|| Mlp::new(&[3, 32, LOCAL_FEATURES], device)),
            sa1: Mlp::new(&[3 + shape, 32, 32, 64], device),
            sa2: Mlp::new(&[3 + 64, 64, 64, 128], device),
            sa3: Mlp::new(&[3 + 128, 128, 256], device),
            fp3: Mlp::new(&[128 + 256, 128], device),
            fp2: Mlp::new(&[128 + 64, 128], device),
            fp1: Mlp::new(&[128 + 3 + local + shape, 128, 128], device),
            motion_hidden: LinearConfig::new(128, 64).init(device),
            motion_out: LinearConfig::new(64, 4).init(device),
            mask_hidden: LinearConfig::new(128, 64).init(device),
            mask_out: LinearConfig::new(64, config.masks).init(device),
            confidence_hidden: config
                .pooled_confidence
                .then(|| LinearConfig::new(POOLED_CONFIDENCE_INPUT, 64).init(device)),
            confidence: if config.pooled_confidence {
                LinearConfig::new(64, 1).init(device)
            } else {
                LinearConfig::new(256 + 128, config.masks).init(device)
            },
            masks: config.masks,
        }
    }

    pub fn forward(&self, x: &SegInputs, config: &SegConfig) -> SegOutput {
        let b = x.clouds;
        let n = config.points;
        let [m1, m2] = config.centres;
        let k = config.neighbours;
        // SA1 on relative coordinates only.
        let sa1: Tensor<2> = self.sa1.forward(x.relative[0].clone()).max_dim(1).reshape([b * m1, 64]);
        // SA2 on relative coordinates and SA1 features.
        let grouped = gather(sa1.clone(), x.sa2_groups.clone(), k);
        let sa2: Tensor<2> = self
            .sa2
            .forward(Tensor::cat(vec![x.relative[1].clone(), grouped], 2))
            .max_dim(1)
            .reshape([b * m2, 128]);
        // SA3: global.
        let global: Tensor<2> = self
            .sa3
            .forward(Tensor::cat(
                vec![x.sa2_xyz.clone(), sa2.clone().reshape([b, m2, 128])],
                2,
            ))
            .max_dim(1)
            .reshape([b, 256]);
        // FP3: the global feature to every SA2 centre.
        let g2 = global
            .clone()
            .reshape([b, 1, 256])
            .expand([b, m2, 256])
            .reshape([b * m2, 256]);
        let fp3 = self.fp3.forward(Tensor::cat(vec![sa2, g2], 1)); // [b m2, 128]
        let interpolate = |coarse: Tensor<2>, level: usize, fine: usize| -> Tensor<2> {
            let [_, c] = coarse.dims();
            let (idx, w) = &x.interp[level];
            (gather(coarse, idx.clone(), 3) * w.clone())
                .sum_dim(1)
                .reshape([b * fine, c])
        };
        let fp2 = self.fp2.forward(Tensor::cat(vec![interpolate(fp3, 0, m1), sa1], 1)); // [b m1, 128]
        let mut fine = vec![interpolate(fp2, 1, n), x.xyz.clone()];
        if let (Some(sa0), Some(local)) = (&self.sa0, &x.local) {
            fine.push(sa0.forward(local.clone()).max_dim(1).reshape([b * n, LOCAL_FEATURES]));
        }
        if let Some(shape) = &x.shape {
            fine.push(shape.clone());
        }
        let per_point = self.fp1.forward(Tensor::cat(fine, 1)); // [b n, 128]
        let motion = self
            .motion_out
            .forward(relu(self.motion_hidden.forward(per_point.clone())))
            .reshape([b, n, 4]);
        let mask_logits = self
            .mask_out
            .forward(relu(self.mask_hidden.forward(per_point.clone())))
            .reshape([b, n, self.masks]);
        let mask_log = log_softmax(mask_logits, 2);
        let masks = mask_log.clone().exp();
        let confidence = match &self.confidence_hidden {
            Some(hidden) => {
                // Per mask: its points' features weighted by its probabilities (detached: the
                // confidence loss does not move the masks), the global feature, its share.
                let m = self.masks;
                let (mean, share) = mask_pooled(masks.clone().detach(), per_point.reshape([b, n, 128]));
                let g = global.reshape([b, 1, 256]).expand([b, m, 256]);
                let input = Tensor::cat(vec![mean, g, share], 2).reshape([b * m, POOLED_CONFIDENCE_INPUT]);
                sigmoid(self.confidence.forward(relu(hidden.forward(input)))).reshape([b, m])
            }
            None => {
                let pooled: Tensor<2> = per_point.reshape([b, n, 128]).max_dim(1).reshape([b, 128]);
                sigmoid(self.confidence.forward(Tensor::cat(vec![global, pooled], 1)))
            }
        };
        SegOutput {
            motion,
            masks,
            mask_log,
            confidence,
        }
    }
}

/// Soft IoU between every mask and every ground-truth part: masks [b, n, m], one-hot parts
/// [b, n, p] -> [b, m, p].
pub fn soft_iou(masks: Tensor<3>, parts: Tensor<3>) -> Tensor<3> {
    let inter = masks.clone().swap_dims(1, 2).matmul(parts.clone()); // [b, m, p]
    let mask_size = masks.sum_dim(1).swap_dims(1, 2); // [b, m, 1]
    let part_size = parts.sum_dim(1); // [b, 1, p]
    inter.clone() / (mask_size + part_size - inter).clamp_min(1e-6)
}

/// Points of each ground-truth part id below `p_max` (ids at or above `sample.parts`: 0).
fn part_points(sample: &SegSample, p_max: usize) -> Vec<usize> {
    let mut count = vec![0usize; p_max];
    for &p in &sample.part {
        if (p as usize) < sample.parts.min(p_max) {
            count[p as usize] += 1;
        }
    }
    count
}

/// The denominators of `seg_loss`'s four terms for a whole batch, so that the losses of the
/// batch's parts (computed apart, e.g. on two threads) add up to the batch's loss and their
/// gradients to its gradient.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossScale {
    /// Points (the motion cross-entropy's mean).
    pub points: usize,
    /// Clouds (the confidence error's mean is over clouds x masks).
    pub clouds: usize,
    /// Ground-truth parts with points (the matched soft IoU's mean).
    pub parts: usize,
    /// The assignment cross-entropy's total weight: the points of the parts (1 per part when
    /// `balanced`).
    pub assignment: f64,
}

impl LossScale {
    pub fn of(samples: &[SegSample], masks: usize, balanced: bool) -> Self {
        let (mut parts, mut assignment) = (0usize, 0f64);
        for x in samples {
            let count = part_points(x, masks);
            let present = count.iter().filter(|&&c| c > 0).count();
            parts += present;
            assignment += if balanced {
                present as f64
            } else {
                count.iter().sum::<usize>() as f64
            };
        }
        Self {
            points: samples.iter().map(|x| x.points.len()).sum(),
            clouds: samples.len(),
            parts,
            assignment,
        }
    }
}

/// Loss of a batch: motion cross-entropy + (1 - mean matched soft IoU) + confidence error +
/// `assignment_weight` x the cross-entropy of each point's mask distribution against the mask
/// its part was matched to (the per-point term that mask-matching detectors such as DETR pair
/// with their soft-overlap loss: it gives every point a gradient, where the IoU term's
/// gradient per point shrinks with the part's size). Each term is divided by its denominator
/// in `scale`: `LossScale::of(samples, ..)` for a batch on its own, the whole batch's for a
/// part of it. Returns the total and its four terms.
pub fn seg_loss(
    out: SegOutput,
    samples: &[SegSample],
    masks: usize,
    opts: &SegTrainOptions,
    scale: LossScale,
    device: &Device,
) -> (Tensor<1>, [f32; 4]) {
    let (assignment_weight, balanced, hard_confidence) =
        (opts.assignment_weight, opts.balanced_assignment, opts.hard_confidence);
    let b = samples.len();
    let n = samples[0].points.len();
    let p_max = masks;
    let mut motion = vec![0f32; b * n * 4];
    let mut parts = vec![0f32; b * n * p_max];
    for (s, x) in samples.iter().enumerate() {
        for i in 0..n {
            motion[(s * n + i) * 4 + (x.motion[i] as usize).min(3)] = 1.0;
            let p = x.part[i] as usize;
            if p < p_max {
                parts[(s * n + i) * p_max + p] = 1.0;
            }
        }
    }
    let f3 = |v: Vec<f32>, sh: [usize; 3]| Tensor::<3>::from_data(TensorData::new(v, sh), device);
    let motion_loss = (log_softmax(out.motion, 2) * f3(motion, [b, n, 4]))
        .sum()
        .neg()
        .div_scalar(scale.points.max(1) as f32);
    let probabilities: Vec<f32> = if hard_confidence {
        out.masks.clone().into_data().try_to_vec().expect("f32")
    } else {
        Vec::new()
    };
    let iou = soft_iou(out.masks, f3(parts, [b, n, p_max]));
    let values: Vec<f32> = iou.clone().into_data().try_to_vec().expect("f32");
    let mut matched = vec![0f32; b * masks * p_max];
    let mut conf_target = vec![0f32; b * masks];
    let mut gt_parts = 0usize;
    let counts: Vec<Vec<usize>> = samples.iter().map(|x| part_points(x, p_max)).collect();
    for ((s, x), count) in samples.iter().enumerate().zip(&counts) {
        let present: Vec<usize> = count
            .iter()
            .enumerate()
            .filter(|(_, &c)| c > 0)
            .map(|(p, _)| p)
            .collect();
        gt_parts += present.len();
        let weights: Vec<Vec<f64>> = (0..masks)
            .map(|m| {
                present
                    .iter()
                    .map(|&p| values[(s * masks + m) * p_max + p] as f64)
                    .collect()
            })
            .collect();
        let hard = hard_confidence.then(|| {
            ArgmaxOverlap::of(
                &probabilities[s * n * masks..(s + 1) * n * masks],
                &x.part,
                masks,
                p_max,
            )
        });
        for (m, col) in max_weight_assignment(&weights).into_iter().enumerate() {
            if let Some(c) = col {
                let p = present[c];
                matched[(s * masks + m) * p_max + p] = 1.0;
                conf_target[s * masks + m] = match &hard {
                    Some(h) => h.iou(m, p, count[p]),
                    None => values[(s * masks + m) * p_max + p],
                };
            }
        }
    }
    // Each point's target mask: the one its part was matched to, weighted 1 per point, or
    // 1 / (its part's points) when `balanced` (every part then weighs the same).
    let mut assigned = vec![0f32; b * n * masks];
    for ((s, x), count) in samples.iter().enumerate().zip(&counts) {
        let mut mask_of_part = vec![None; p_max];
        for m in 0..masks {
            for (p, slot) in mask_of_part.iter_mut().enumerate() {
                if matched[(s * masks + m) * p_max + p] > 0.0 {
                    *slot = Some(m);
                }
            }
        }
        for i in 0..n {
            if let Some(m) = mask_of_part.get(x.part[i] as usize).copied().flatten() {
                let w = if balanced {
                    1.0 / count[x.part[i] as usize] as f32
                } else {
                    1.0
                };
                assigned[(s * n + i) * masks + m] = w;
            }
        }
    }
    let iou_loss = (iou * f3(matched, [b, masks, p_max]))
        .sum()
        .neg()
        .add_scalar(gt_parts as f32)
        .div_scalar(scale.parts.max(1) as f32);
    let target = Tensor::<2>::from_data(TensorData::new(conf_target, [b, masks]), device);
    let conf_loss = (out.confidence - target)
        .powi_scalar(2)
        .sum()
        .div_scalar((scale.clouds * masks).max(1) as f32);
    let assignment_loss = (out.mask_log * f3(assigned, [b, n, masks]))
        .sum()
        .neg()
        .div_scalar(scale.assignment.max(1e-9) as f32);
    let terms = [
        motion_loss.clone().into_scalar::<f32>(),
        iou_loss.clone().into_scalar::<f32>(),
        conf_loss.clone().into_scalar::<f32>(),
        assignment_loss.clone().into_scalar::<f32>(),
    ];
    (
        motion_loss + iou_loss + conf_loss + assignment_loss.mul_scalar(assignment_weight),
        terms,
    )
}

/// Each point's most probable mask, and how many points each (mask, part) pair shares: the
/// overlaps of the parts that inference makes (`parts_from_masks`) before any is dropped.
struct ArgmaxOverlap {
    /// [masks * parts] points in both.
    shared: Vec<usize>,
    /// [masks] points whose most probable mask it is.
    size: Vec<usize>,
    parts: usize,
}

impl ArgmaxOverlap {
    /// `probabilities`: [points, masks] of one cloud; `part`: each point's part (parts at or
    /// past `parts` count in no pair).
    fn of(probabilities: &[f32], part: &[u16], masks: usize, parts: usize) -> Self {
        let mut shared = vec![0usize; masks * parts];
        let mut size = vec![0usize; masks];
        for (i, &p) in part.iter().enumerate() {
            let m = super::gnn_train::argmax(&probabilities[i * masks..(i + 1) * masks]);
            size[m] += 1;
            if (p as usize) < parts {
                shared[m * parts + p as usize] += 1;
            }
        }
        Self { shared, size, parts }
    }

    /// IoU of mask `m`'s argmax points with part `p` (which has `part_size` points).
    fn iou(&self, m: usize, p: usize, part_size: usize) -> f32 {
        let inter = self.shared[m * self.parts + p];
        let union = self.size[m] + part_size - inter;
        if union == 0 {
            0.0
        } else {
            inter as f32 / union as f32
        }
    }
}

/// A predicted part: its points (indices into the cloud), confidence and motion type.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PredictedPart {
    pub points: Vec<u32>,
    /// The confidence head's output for the mask.
    pub confidence: f32,
    /// The mean probability of the mask over its points (SOLOv2's "maskness": how sure every
    /// point of the part is of it).
    pub maskness: f32,
    /// `confidence` x `maskness`: the rank of the part among all predictions (mAP). On the
    /// catalog it raised mAP in every run tried (0.003 to 0.006 overall, most on storage
    /// furniture's small doors and drawers, whose masks are the least sure).
    pub score: f32,
    pub motion: u8,
}

/// Turns one sample's outputs into parts: argmax mask per point, masks with fewer than
/// `min_points` points or a confidence under `min_confidence` dropped (their points become
/// unassigned), motion type by majority of the points' argmax, score confidence x maskness.
pub fn parts_from_masks(
    masks: &[f32],
    motion: &[f32],
    confidence: &[f32],
    n: usize,
    m: usize,
    min_points: usize,
    min_confidence: f32,
) -> Vec<PredictedPart> {
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); m];
    for i in 0..n {
        let row = &masks[i * m..(i + 1) * m];
        members[super::gnn_train::argmax(row)].push(i as u32);
    }
    members
        .into_iter()
        .enumerate()
        .filter(|(k, pts)| pts.len() >= min_points.max(1) && confidence[*k] >= min_confidence)
        .map(|(k, points)| {
            let mut votes = [0usize; 4];
            for &i in &points {
                votes[super::gnn_train::argmax(&motion[i as usize * 4..i as usize * 4 + 4])] += 1;
            }
            let motion = (0..4).max_by_key(|&c| (votes[c], std::cmp::Reverse(c))).unwrap_or(0) as u8;
            let maskness = points.iter().map(|&i| masks[i as usize * m + k]).sum::<f32>() / points.len() as f32;
            PredictedPart {
                points,
                confidence: confidence[k],
                maskness,
                score: confidence[k] * maskness,
                motion,
            }
        })
        .collect()
}

/// Draws `n` points of a stored cloud (without replacement when it has enough; seeded) and
/// normalises them. Returns the sample and the drawn indices into the stored cloud.
pub fn seg_sample(cloud: &crate::scene::LabelledCloud, parts: usize, n: usize, seed: u64) -> (SegSample, Vec<usize>) {
    let idx = draw_indices(cloud.points.len(), n, seed);
    (gathered(&cloud.points, &cloud.part, &cloud.motion, parts, &idx), idx)
}

/// The labelled points at `idx`, normalised.
fn gathered(points: &[[f32; 3]], part: &[u16], motion: &[u8], parts: usize, idx: &[usize]) -> SegSample {
    let mut drawn: Vec<[f32; 3]> = idx.iter().map(|&i| points[i]).collect();
    normalise(&mut drawn);
    SegSample {
        points: drawn,
        part: idx.iter().map(|&i| part[i]).collect(),
        motion: idx.iter().map(|&i| motion[i]).collect(),
        parts,
    }
}

/// `n` indices into `total` points in a seeded random order: each point at most once when
/// there are enough, else every point and then repeats of the same order.
fn draw_indices(total: usize, n: usize, seed: u64) -> Vec<usize> {
    use rand::seq::SliceRandom;
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut idx: Vec<usize> = (0..total).collect();
    idx.shuffle(&mut rng);
    while idx.len() < n && total > 0 {
        let extra = idx[idx.len() % total];
        idx.push(extra);
    }
    idx.truncate(n);
    idx
}

/// `n` points of `sample` (a whole stored cloud) drawn as `seg_sample` draws them, normalised
/// again: the same distribution as a draw from the stored cloud itself (normalising is affine).
pub fn redrawn(sample: &SegSample, n: usize, seed: u64) -> SegSample {
    gathered(
        &sample.points,
        &sample.part,
        &sample.motion,
        sample.parts,
        &draw_indices(sample.points.len(), n, seed),
    )
}

/// The seed of a sample's point draw for the segmentation network (training and eval alike).
pub fn seg_seed(seed: u64, record: &crate::dataset::KinematicsRecord) -> u64 {
    use crate::kinematics::pose::{derive_seed, hash_str};
    derive_seed(seed, &[hash_str(&record.object_id), record.pose_index as u64, 0x736567])
}

/// The segmentation samples of a split of one or more datasets, drawn from the shards on
/// demand (burn `Dataset`): sample `i` is stored sample `i`'s cloud, `points` points drawn with
/// its `seg_seed` (`None`: every stored point, normalised, for training that draws anew every
/// epoch). Random access decompresses a chunk per sample (about 6 ms for 4 MiB
/// chunks); `train` reads it in order once into a `DiskDataset` and trains from that.
pub struct SegDataset {
    shards: burn::data::dataset::transform::ComposedDataset<super::data::ShardDataset>,
    points: Option<usize>,
    seed: u64,
}

impl SegDataset {
    pub fn open(
        data_dirs: &[std::path::PathBuf],
        split: crate::dataset::Split,
        points: Option<usize>,
        seed: u64,
    ) -> anyhow::Result<Self> {
        let shards = data_dirs
            .iter()
            .map(|d| super::data::ShardDataset::open(d, split))
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok(Self {
            shards: burn::data::dataset::transform::ComposedDataset::new(shards),
            points,
            seed,
        })
    }
}

impl Dataset<SegSample, crate::shard::reader::ReadError> for SegDataset {
    fn get(&self, index: usize) -> Result<SegSample, crate::shard::reader::ReadError> {
        let sample = self.shards.get(index)?;
        let n = self.points.unwrap_or(sample.cloud.points.len());
        Ok(seg_sample(
            &sample.cloud,
            sample.record.parts.len(),
            n,
            seg_seed(self.seed, &sample.record),
        )
        .0)
    }

    fn len(&self) -> usize {
        self.shards.len()
    }
}

/// How the segmentation network is trained. Every field documents its default.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct SegTrainOptions {
    /// Default: 20.
    pub epochs: usize,
    /// Clouds per step. Default: 8.
    pub batch: usize,
    /// Adam's learning rate. Default: 1e-4 (the method's); 1e-3 trains faster on the catalog.
    pub lr: f64,
    /// Rotate each cloud about z by a random angle and jitter its scale per axis in [0.9, 1.1].
    pub augment: bool,
    /// Without `augment`: scale each cloud per axis by a random factor in [1 - j, 1 + j] (seeded
    /// per cloud and epoch), so that the network sees new proportions of the same objects
    /// every epoch; 0 leaves the clouds as they are. Default: 0.
    #[serde(default)]
    pub scale_jitter: f32,
    /// Weight of the per-point mask-assignment cross-entropy (see `seg_loss`); 0 trains on
    /// the matched soft IoU alone. Default: 1.
    #[serde(default = "one")]
    pub assignment_weight: f32,
    /// Weigh each point's assignment cross-entropy by 1 / its part's points, so that every
    /// part counts the same (a storage cabinet's body holds about 70 % of its points, a
    /// door 4 %, a knob 1 %). Default: true (false in runs trained before it existed).
    #[serde(default)]
    pub balanced_assignment: bool,
    /// Decay the learning rate from `lr` to 0 over all steps of all epochs along a half cosine
    /// (a function of the step, so resuming keeps the schedule). Default: false (constant).
    #[serde(default)]
    pub cosine: bool,
    /// Train each matched mask's confidence toward the IoU of the part that inference makes of
    /// it (the points whose most probable mask it is) with its ground-truth part, the overlap
    /// the mAP then scores, instead of toward its soft IoU (which is low for a small part even
    /// when every one of its points picks the right mask). Default: true (false in runs
    /// trained before it existed).
    #[serde(default)]
    pub hard_confidence: bool,
    /// Draw each training cloud's `points` anew from its stored points every epoch (seeded by
    /// cloud and epoch; the samples given to `train_seg` are then whole stored clouds) instead
    /// of training on one fixed draw per cloud. Default: true (false in runs trained before it
    /// existed).
    #[serde(default)]
    pub redraw: bool,
    pub seed: u64,
}

fn one() -> f32 {
    1.0
}

impl Default for SegTrainOptions {
    fn default() -> Self {
        Self {
            epochs: 20,
            batch: 8,
            lr: 1e-4,
            augment: false,
            scale_jitter: 0.0,
            assignment_weight: 1.0,
            balanced_assignment: true,
            cosine: false,
            hard_confidence: true,
            redraw: true,
            seed: 0,
        }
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

/// `sample` rotated about z by a random angle and scaled per axis in [0.9, 1.1] (`rotate`), or
/// only scaled per axis in [1 - jitter, 1 + jitter] (seeded per sample and epoch), then
/// normalised again.
fn augmented(mut sample: SegSample, seed: u64, rotate: bool, jitter: f32) -> SegSample {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (angle, s): (f32, [f32; 3]) = if rotate {
        (
            rng.random_range(0.0..std::f32::consts::TAU),
            [
                rng.random_range(0.9..1.1),
                rng.random_range(0.9..1.1),
                rng.random_range(0.9..1.1),
            ],
        )
    } else {
        (0.0, [0; 3].map(|_| rng.random_range(1.0 - jitter..=1.0 + jitter)))
    };
    let (sin, cos) = angle.sin_cos();
    for p in sample.points.iter_mut() {
        *p = [
            (cos * p[0] - sin * p[1]) * s[0],
            (sin * p[0] + cos * p[1]) * s[1],
            p[2] * s[2],
        ];
    }
    normalise(&mut sample.points);
    sample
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
fn seg_step(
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
/// `Dataset`, e.g. a `SegDataset` streamed from the shards).
pub fn train_seg<E: std::error::Error + Send + Sync + 'static>(
    samples: &impl Dataset<SegSample, E>,
    config: &SegConfig,
    opts: &SegTrainOptions,
    run_dir: &std::path::Path,
    device: &Device,
    mut on_step: impl FnMut(usize, usize, f64),
) -> anyhow::Result<Vec<SegEpochLog>> {
    use super::checkpoint::{append_line, Checkpoint};
    use crate::kinematics::pose::derive_seed;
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
    let net = super::checkpoint::seeded(&device, derive_seed(opts.seed, &[0x736567]), || {
        SegNet::new(config, &device)
    });
    let (mut net, mut optim, start) = checkpoint.resume(net, burn::optim::AdamConfig::new().init(), config)?;
    let batcher = SegBatcher { config: config.clone() };
    let steps_per_epoch = samples.len().div_ceil(opts.batch.max(1));
    let mut logs = Vec::new();
    for epoch in start..opts.epochs {
        let clock = std::time::Instant::now();
        let (mut sum, mut terms, mut steps) = (0.0, [0.0f64; 4], 0);
        for chunk in super::data::epoch_order(samples.len(), opts.seed, &[0x736567], epoch).chunks(opts.batch.max(1)) {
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
        logs.push(log);
    }
    Ok(logs)
}

/// Loads the trained segmentation network of `run_dir` on `device`.
pub fn load_seg(run_dir: &std::path::Path, device: &Device) -> anyhow::Result<(SegNet, SegConfig)> {
    let (net, config, _) =
        super::checkpoint::Checkpoint::load_trained(run_dir, "seg", |c: &SegConfig| SegNet::new(c, device))?;
    Ok((net, config))
}

/// Predicted parts of each cloud, `batch` clouds at a time.
pub fn segment(
    net: &SegNet,
    clouds: &[&[[f32; 3]]],
    config: &SegConfig,
    batch: usize,
    min_points: usize,
    min_confidence: f32,
    device: &Device,
) -> Vec<Vec<PredictedPart>> {
    let mut out = Vec::with_capacity(clouds.len());
    for chunk in clouds.chunks(batch.max(1)) {
        let o = net.forward(&SegInputs::new(chunk, config, device), config);
        let masks: Vec<f32> = o.masks.into_data().try_to_vec().expect("f32");
        let motion: Vec<f32> = o.motion.into_data().try_to_vec().expect("f32");
        let conf: Vec<f32> = o.confidence.into_data().try_to_vec().expect("f32");
        let (n, m) = (config.points, config.masks);
        for s in 0..chunk.len() {
            out.push(parts_from_masks(
                &masks[s * n * m..(s + 1) * n * m],
                &motion[s * n * 4..(s + 1) * n * 4],
                &conf[s * m..(s + 1) * m],
                n,
                m,
                min_points,
                min_confidence,
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn soft_iou_by_hand() {
        let device = Device::flex();
        // 4 points; mask 0 = (1, 1, 0, 0), mask 1 = (0, 0, 0.5, 0.5); part 0 = points 0, 1, 2.
        let masks = Tensor::<3>::from_data(
            TensorData::new(vec![1f32, 0., 1., 0., 0., 0.5, 0., 0.5], [1, 4, 2]),
            &device,
        );
        let parts = Tensor::<3>::from_data(TensorData::new(vec![1f32, 1., 1., 0.], [1, 4, 1]), &device);
        let v: Vec<f32> = soft_iou(masks, parts).into_data().try_to_vec().unwrap();
        // mask 0: inter 2, union 2 + 3 - 2 = 3 -> 2/3; mask 1: inter 0.5, union 1 + 3 - 0.5 = 3.5.
        assert!(
            (v[0] - 2.0 / 3.0).abs() < 1e-6 && (v[1] - 0.5 / 3.5).abs() < 1e-6,
            "{v:?}"
        );
    }

    // A stored cloud whose coordinates carry its labels (y = motion, z = part, x = index):
    // a redraw keeps every drawn point with its own labels, draws no point twice, comes out
    // normalised, repeats itself for one seed and differs for another.
    #[test]
    fn redrawn_points_keep_their_labels_and_are_normalised() {
        let n = 40;
        let sample = SegSample {
            points: (0..100).map(|i| [i as f32, (i % 4) as f32, (i % 5) as f32]).collect(),
            part: (0..100).map(|i| (i % 5) as u16).collect(),
            motion: (0..100).map(|i| (i % 4) as u8).collect(),
            parts: 5,
        };
        let a = redrawn(&sample, n, 7);
        assert_eq!((a.points.len(), a.part.len(), a.motion.len(), a.parts), (n, n, n, 5));
        for i in 0..n {
            for j in 0..n {
                let (p, q) = (a.points[i], a.points[j]);
                assert_eq!(
                    a.part[i] == a.part[j],
                    (p[2] - q[2]).abs() < 1e-5,
                    "part labels follow the points"
                );
                assert_eq!(
                    a.motion[i] == a.motion[j],
                    (p[1] - q[1]).abs() < 1e-5,
                    "motion labels follow the points"
                );
                assert!(i == j || (p[0] - q[0]).abs() > 1e-5, "point drawn twice");
            }
        }
        let (lo, hi) = a.points.iter().fold(([f32::MAX; 3], [f32::MIN; 3]), |(lo, hi), p| {
            ([0, 1, 2].map(|k| lo[k].min(p[k])), [0, 1, 2].map(|k| hi[k].max(p[k])))
        });
        assert!(
            (0..3).all(|k| (lo[k] + hi[k]).abs() < 1e-5),
            "bounding box centred: {lo:?} {hi:?}"
        );
        assert!(
            ((0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum::<f32>().sqrt() - 2.0).abs() < 1e-5,
            "half-diagonal 1"
        );
        assert_eq!(redrawn(&sample, n, 7), a);
        assert_ne!(redrawn(&sample, n, 8).points, a.points);
        assert_eq!(
            redrawn(&sample, 150, 7).points.len(),
            150,
            "fewer stored points than asked: repeats"
        );
    }

    #[test]
    fn three_nn_weights_sum_to_one_and_hit_exact_points() {
        let from = [[0f32, 0., 0.], [1., 0., 0.], [0., 1., 0.], [5., 5., 5.]];
        let (idx, w) = three_nn(&from, &[[1.0, 0.0, 0.0], [0.4, 0.4, 0.0]]);
        assert_eq!(idx[0], 1);
        assert!(w[0] > 0.999);
        assert!(((w[3] + w[4] + w[5]) - 1.0).abs() < 1e-6);
        assert!(!idx[3..6].contains(&3), "the far point is not among the 3 nearest");
    }

    #[test]
    fn parts_from_masks_drops_small_and_unsure_masks() {
        // 5 points, 3 masks: points 0-2 -> mask 0, 3 -> mask 1, 4 -> mask 2 (confidence 0.01).
        let masks = [
            0.9, 0.05, 0.05, 0.8, 0.1, 0.1, 0.7, 0.2, 0.1, 0.1, 0.8, 0.1, 0.1, 0.1, 0.8,
        ];
        let motion = [
            0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ];
        let parts = parts_from_masks(&masks, &motion, &[0.9, 0.9, 0.01], 5, 3, 1, 0.1);
        assert_eq!(parts.len(), 2);
        assert_eq!(parts[0].points, vec![0, 1, 2]);
        assert_eq!(parts[0].motion, 1);
        assert_eq!(parts[1].points, vec![3]);
        // Maskness: mask 0's probabilities at points 0-2 are 0.9, 0.8, 0.7; mask 1's at 3, 0.8.
        assert!((parts[0].maskness - 0.8).abs() < 1e-6 && (parts[1].maskness - 0.8).abs() < 1e-6);
        assert!((parts[0].score - 0.72).abs() < 1e-6 && parts[0].confidence == 0.9);
        let parts = parts_from_masks(&masks, &motion, &[0.9, 0.9, 0.9], 5, 3, 2, 0.1);
        assert_eq!(parts.len(), 1, "masks under 2 points dropped");
    }

    // 4 points: part 0 = points 0-2 (mask 0 at 0.9), part 1 = point 3 (mask 1 at 0.6). The
    // assignment cross-entropy per point is -(3 ln 0.9 + ln 0.6) / 4; balanced, each part's
    // mean counts once: -(ln 0.9 + ln 0.6) / 2.
    #[test]
    fn assignment_loss_by_hand_per_point_and_balanced() {
        let device = Device::flex();
        let probs = vec![0.9f32, 0.1, 0.9, 0.1, 0.9, 0.1, 0.4, 0.6];
        let masks = Tensor::<3>::from_data(TensorData::new(probs.clone(), [1, 4, 2]), &device);
        let out = || SegOutput {
            motion: Tensor::<3>::zeros([1, 4, 4], &device),
            masks: masks.clone(),
            mask_log: masks.clone().log(),
            confidence: Tensor::<2>::from_data(TensorData::new(vec![0.5f32, 0.5], [1, 2]), &device),
        };
        let sample = SegSample {
            points: vec![[0.0; 3]; 4],
            part: vec![0, 0, 0, 1],
            motion: vec![0; 4],
            parts: 2,
        };
        let one = std::slice::from_ref(&sample);
        let (_, per_point) = seg_loss(
            out(),
            one,
            2,
            &SegTrainOptions {
                balanced_assignment: false,
                hard_confidence: false,
                ..Default::default()
            },
            LossScale::of(one, 2, false),
            &device,
        );
        let (_, balanced) = seg_loss(
            out(),
            one,
            2,
            &SegTrainOptions {
                balanced_assignment: true,
                hard_confidence: false,
                ..Default::default()
            },
            LossScale::of(one, 2, true),
            &device,
        );
        let (a, b) = (
            -(3.0 * 0.9f32.ln() + 0.6f32.ln()) / 4.0,
            -(0.9f32.ln() + 0.6f32.ln()) / 2.0,
        );
        assert!((per_point[3] - a).abs() < 1e-5, "{} vs {a}", per_point[3]);
        assert!((balanced[3] - b).abs() < 1e-5, "{} vs {b}", balanced[3]);
        // The matched soft IoU does not depend on the weighting: mask 0 sums to 3.1, mask 1 to
        // 0.9; part 0: 2.7 / (3.1 + 3 - 2.7), part 1: 0.6 / (0.9 + 1 - 0.6); the mask loss is
        // 1 - their mean.
        let iou = (2.7 / 3.4 + 0.6 / 1.3) / 2.0;
        assert!((per_point[1] - (1.0 - iou)).abs() < 1e-5 && (balanced[1] - per_point[1]).abs() < 1e-7);
        // Confidences (0.5 each) against the soft IoUs, or against the argmax parts' IoUs: every
        // point's most probable mask is its part's, so both are 1.
        let soft = ((0.5f32 - 2.7 / 3.4).powi(2) + (0.5f32 - 0.6 / 1.3).powi(2)) / 2.0;
        assert!((per_point[2] - soft).abs() < 1e-6, "{} vs {soft}", per_point[2]);
        let (_, hard) = seg_loss(
            out(),
            one,
            2,
            &SegTrainOptions {
                balanced_assignment: true,
                hard_confidence: true,
                ..Default::default()
            },
            LossScale::of(one, 2, true),
            &device,
        );
        assert!((hard[2] - 0.25).abs() < 1e-6, "{}", hard[2]);
        assert_eq!(&hard[..2], &balanced[..2], "the other terms stay");
    }

    // 5 points of parts (0, 0, 0, 1, 1) whose most probable masks are (0, 0, 1, 1, 2); point 4's
    // part is past `parts` = 1 in the second case, so it counts in no pair.
    #[test]
    fn argmax_overlap_by_hand() {
        let probs = [
            0.8f32, 0.1, 0.1, 0.6, 0.3, 0.1, 0.2, 0.7, 0.1, 0.1, 0.5, 0.4, 0.2, 0.2, 0.6,
        ];
        let o = ArgmaxOverlap::of(&probs, &[0, 0, 0, 1, 1], 3, 2);
        assert_eq!(o.size, vec![2, 2, 1]);
        // mask 0 and part 0 (3 points): 2 shared of 3; mask 1: 1 shared with each part, of
        // 2 + 3 - 1 and 2 + 2 - 1; mask 2 and part 1: 1 of 2.
        let got: Vec<f32> = [(0, 0, 3), (1, 0, 3), (1, 1, 2), (2, 1, 2), (2, 0, 3)]
            .iter()
            .map(|&(m, p, n)| o.iou(m, p, n))
            .collect();
        let want = [2.0 / 3.0, 1.0 / 4.0, 1.0 / 3.0, 1.0 / 2.0, 0.0];
        assert!(got.iter().zip(&want).all(|(g, w)| (g - w).abs() < 1e-6), "{got:?}");
        let o = ArgmaxOverlap::of(&probs, &[0, 0, 0, 1, 1], 3, 1);
        assert_eq!(o.shared, vec![2, 1, 0]);
        assert_eq!(
            ArgmaxOverlap::of(&[], &[], 3, 2).iou(0, 0, 0),
            0.0,
            "empty mask and part"
        );
    }

    // Two masks over three points with features 1, 2, 4 (one channel): mask 0 holds them at
    // (1, 1, 0), mask 1 at (0, 0.5, 1).
    #[test]
    fn mask_pooled_by_hand() {
        let device = Device::flex();
        let masks = Tensor::<3>::from_data(TensorData::new(vec![1f32, 0.0, 1.0, 0.5, 0.0, 1.0], [1, 3, 2]), &device);
        let features = Tensor::<3>::from_data(TensorData::new(vec![1f32, 2.0, 4.0], [1, 3, 1]), &device);
        let (mean, share) = mask_pooled(masks, features);
        let (mean, share): (Vec<f32>, Vec<f32>) = (
            mean.into_data().try_to_vec().unwrap(),
            share.into_data().try_to_vec().unwrap(),
        );
        // Means (1 + 2) / 2 and (0.5 x 2 + 4) / 1.5; shares 2 / 3 and 1.5 / 3.
        assert!(
            (mean[0] - 1.5).abs() < 1e-5 && (mean[1] - 5.0 / 1.5).abs() < 1e-5,
            "{mean:?}"
        );
        assert!(
            (share[0] - 2.0 / 3.0).abs() < 1e-6 && (share[1] - 0.5).abs() < 1e-6,
            "{share:?}"
        );
    }

    // Points at x = 0, 0.125, 0.375, 1 and 0.25 (equidistant from 0.125 and 0.375; all exact
    // in f32), k = 2: each point first, then its nearest (ties to the lower index), over
    // LOCAL_SCALE = 0.1.
    #[test]
    fn local_neighbourhoods_by_hand() {
        let pts = [
            [0.0f32, 0., 0.],
            [0.125, 0., 0.],
            [0.375, 0., 0.],
            [1.0, 0., 0.],
            [0.25, 0., 0.],
        ];
        let v = local_neighbourhoods(&pts, 2);
        let x: Vec<f32> = v.chunks(3).map(|c| (c[0] * 1e3).round() / 1e3).collect();
        assert_eq!(x, vec![0.0, 1.25, 0.0, -1.25, 0.0, -1.25, 0.0, -6.25, 0.0, -1.25]);
        assert!(v.chunks(3).all(|c| c[1] == 0.0 && c[2] == 0.0));
    }

    // Shape features by hand: points on the plane z = 0 give zz = xz = yz = 0; points on a line
    // along x give (1, 0, 0, 0, 0, 0); coincident points the isotropic I / 3. The 3 x 3 grid
    // of spacing 1 has, around its centre (k = 9: all of it), covariance diag(6, 6, 0) / 9:
    // over the trace, (0.5, 0.5, 0, 0, 0, 0).
    #[test]
    fn shape_features_by_hand() {
        let grid: Vec<[f32; 3]> = (0..9).map(|i| [(i % 3) as f32, (i / 3) as f32, 0.0]).collect();
        let f = shape_features(&grid, 9);
        assert_eq!(f.len(), 9 * SHAPE_FEATURES);
        let centre = &f[4 * SHAPE_FEATURES..5 * SHAPE_FEATURES];
        assert!(
            centre
                .iter()
                .zip([0.5, 0.5, 0.0, 0.0, 0.0, 0.0])
                .all(|(a, b)| (a - b).abs() < 1e-6),
            "{centre:?}"
        );
        assert!(shape_features(&grid, 4)
            .chunks(SHAPE_FEATURES)
            .all(|c| c[2] == 0.0 && c[4] == 0.0 && c[5] == 0.0 && (c[0] + c[1] - 1.0).abs() < 1e-6));
        let line: Vec<[f32; 3]> = (0..5).map(|i| [i as f32 * 0.3, 2.0, -1.0]).collect();
        assert!(shape_features(&line, 3)
            .chunks(SHAPE_FEATURES)
            .all(|c| (c[0] - 1.0).abs() < 1e-6 && c[1..].iter().all(|v| v.abs() < 1e-6)));
        // A diagonal line (1, 1, 0) / sqrt 2: u u^T = (0.5, 0.5, 0, 0.5, 0, 0).
        let diagonal: Vec<[f32; 3]> = (0..4).map(|i| [i as f32, i as f32, 0.0]).collect();
        assert!(shape_features(&diagonal, 4).chunks(SHAPE_FEATURES).all(|c| c
            .iter()
            .zip([0.5, 0.5, 0.0, 0.5, 0.0, 0.0])
            .all(|(a, b)| (a - b).abs() < 1e-6)));
        assert_eq!(&shape_features(&[[1.0, 1.0, 1.0]; 3], 2)[..3], &[1.0 / 3.0; 3]);
    }

    // Two clouds' losses computed apart with the pair's LossScale add up to the pair's loss,
    // terms and gradient: what lets seg_step run a batch's halves on two threads.
    #[test]
    fn halves_of_a_batch_add_up_to_the_batch() {
        let device = Device::flex().autodiff();
        let config = SegConfig {
            points: 64,
            masks: 4,
            centres: [16, 8],
            neighbours: 8,
            radii: [0.3, 0.6],
            local_neighbours: 0,
            shape_neighbours: 0,
            pooled_confidence: true,
        };
        let net = SegNet::new(&config, &device);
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
        let config = SegConfig {
            points: 64,
            masks: 4,
            centres: [16, 8],
            neighbours: 8,
            radii: [0.3, 0.6],
            local_neighbours: 0,
            shape_neighbours: 0,
            pooled_confidence: true,
        };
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
                .install(|| train_seg(&data, &config, &opts, dir.path(), &Device::flex(), |_, _, _| {}))
                .unwrap();
            logs.iter().map(|l| l.loss).collect::<Vec<_>>()
        };
        let two = losses(2);
        assert_eq!(two.len(), 3);
        assert!(two[2] < two[0], "{two:?}");
        assert_eq!(losses(1), two);
    }

    // Scale jitter only stretches the axes (no rotation): every point keeps its signs and its
    // position relative to the others along each axis; the box's proportions change within
    // the jitter's bounds; a jitter of 0 leaves a normalised cloud as it is.
    #[test]
    fn scale_jitter_stretches_axes_within_bounds() {
        let mut pts: Vec<[f32; 3]> = (0..27)
            .map(|i| {
                [
                    (i % 3) as f32 - 1.0,
                    ((i / 3) % 3) as f32 * 0.5 - 0.5,
                    (i / 9) as f32 * 0.25 - 0.25,
                ]
            })
            .collect();
        normalise(&mut pts);
        let sample = SegSample {
            part: vec![0; 27],
            motion: vec![0; 27],
            parts: 1,
            points: pts.clone(),
        };
        let extent = |p: &[[f32; 3]], k: usize| {
            p.iter().map(|q| q[k]).fold(f32::MIN, f32::max) - p.iter().map(|q| q[k]).fold(f32::MAX, f32::min)
        };
        let mut changed = 0;
        for seed in 0..20 {
            let out = augmented(sample.clone(), seed, false, 0.2);
            for (a, b) in out.points.iter().zip(&pts) {
                assert!((0..3).all(|k| a[k].signum() == b[k].signum() || (a[k].abs() < 1e-6 && b[k].abs() < 1e-6)));
            }
            let ratio = (extent(&out.points, 0) / extent(&out.points, 2)) / (extent(&pts, 0) / extent(&pts, 2));
            assert!((0.8 / 1.2 - 1e-5..=1.2 / 0.8 + 1e-5).contains(&ratio), "{ratio}");
            changed += usize::from((ratio - 1.0).abs() > 1e-3);
        }
        assert!(changed > 15, "the proportions change");
        let same = augmented(sample, 3, false, 0.0);
        assert!(same
            .points
            .iter()
            .zip(&pts)
            .all(|(a, b)| (0..3).all(|k| (a[k] - b[k]).abs() < 1e-6)));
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

    #[test]
    fn output_shapes_and_a_finite_loss_with_gradients() {
        let device = Device::flex().autodiff();
        let config = SegConfig {
            points: 64,
            masks: 4,
            centres: [16, 8],
            neighbours: 8,
            radii: [0.3, 0.6],
            local_neighbours: 4,
            shape_neighbours: 5,
            pooled_confidence: true,
        };
        let net = SegNet::new(&config, &device);
        let mut pts: Vec<[f32; 3]> = (0..64)
            .map(|i| [(i % 8) as f32 * 0.1, (i / 8) as f32 * 0.1, 0.0])
            .collect();
        normalise(&mut pts);
        let sample = SegSample {
            part: (0..64).map(|i| (i % 2) as u16).collect(),
            motion: vec![0; 64],
            parts: 2,
            points: pts,
        };
        let out = net.forward(
            &SegInputs::new(&[&sample.points, &sample.points], &config, &device),
            &config,
        );
        assert_eq!(out.motion.dims(), [2, 64, 4]);
        assert_eq!(out.masks.dims(), [2, 64, 4]);
        assert_eq!(out.confidence.dims(), [2, 4]);
        let (loss, terms) = seg_loss(
            out,
            &[sample.clone(), sample.clone()],
            4,
            &SegTrainOptions::default(),
            LossScale::of(&[sample.clone(), sample.clone()], 4, true),
            &device,
        );
        assert!(terms.iter().all(|t| t.is_finite()));
        let grads = loss.backward();
        let g: Vec<f32> = net
            .mask_out
            .weight
            .grad(&grads)
            .expect("mask head gradient")
            .into_data()
            .try_to_vec()
            .unwrap();
        assert!(g.iter().any(|v| v.abs() > 0.0));
        let hidden = net.confidence_hidden.as_ref().expect("pooled confidence head");
        let g: Vec<f32> = hidden
            .weight
            .grad(&grads)
            .expect("confidence head gradient")
            .into_data()
            .try_to_vec()
            .unwrap();
        assert!(g.iter().any(|v| v.abs() > 0.0));
        // The head of runs trained before the pooled one.
        let old = SegConfig {
            pooled_confidence: false,
            ..config
        };
        let net = SegNet::new(&old, &device);
        assert!(net.confidence_hidden.is_none());
        assert_eq!(
            net.forward(&SegInputs::new(&[&sample.points], &old, &device), &old)
                .confidence
                .dims(),
            [1, 4]
        );
    }
}
