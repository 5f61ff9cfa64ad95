//! The segmentation network: its `Config`, the PointNet++ levels (SA1-SA3, optional SA0,
//! feature propagation), the motion, mask and confidence heads, and the host-computed inputs a
//! batch of clouds becomes (`SegInputs`).

use super::*;

/// The pooled confidence head's input per mask, in this order: 128 mean features, 256 global,
/// 1 share (the order the trained runs' weights expect).
pub(super) const POOLED_CONFIDENCE_INPUT: usize = 128 + 256 + 1;

/// Per mask, the mean of the points' features weighted by the mask's probabilities, and the
/// mask's share of the points (its probabilities' sum over the point count): masks
/// [b, n, m] and features [b, n, c] to [b, m, c] and [b, m, 1].
pub(super) fn mask_pooled(masks: Tensor<3>, features: Tensor<3>) -> (Tensor<3>, Tensor<3>) {
    let [_, n, _] = masks.dims();
    let weights = masks.swap_dims(1, 2); // [b, m, n]
    let mass = weights.clone().sum_dim(2); // [b, m, 1]
    let mean = weights.matmul(features) / mass.clone().add_scalar(1e-6);
    (mean, mass.div_scalar(n as f32))
}

/// Sizes and inputs of the segmentation network (`[seg.model]` of a train config file). Every
/// field documents its default.
#[derive(Config, Debug, PartialEq)]
pub struct SegConfig {
    /// Points per cloud given to the network. Default: 1024.
    #[config(default = 1024)]
    pub points: usize,
    /// Instance masks. Default: 24.
    #[config(default = 24)]
    pub masks: usize,
    /// SA1 / SA2 centres. Default: 256 / 64.
    #[config(default = "[256, 64]")]
    pub centres: [usize; 2],
    /// Neighbours per centre. Default: 32.
    #[config(default = 32)]
    pub neighbours: usize,
    /// Ball radii (object half-diagonal = 1). Default: 0.2 / 0.4.
    #[config(default = "[0.2, 0.4]")]
    pub radii: [f32; 2],
    /// Nearest neighbours of every point for the optional per-point local level (SA0); 0, the
    /// default, leaves it out. On the catalog SA0 (16) halved seg throughput on this CPU and,
    /// at equal training time, lowered mAP (0.673 against 0.747), though it separated more
    /// of the small knobs.
    #[config(default = 0)]
    pub local_neighbours: usize,
    /// Nearest neighbours of every point whose covariance (divided by its trace: six
    /// sign-free, scale-free numbers that say whether the surface there is flat, and facing
    /// where, an edge, or a blob) is an input feature of SA1 and FP1; 0 leaves them out (runs
    /// trained before they existed). Default: 16 (on the catalog, 40 epochs: clean mAP 0.824
    /// against 0.785 without, storage furniture 0.650 against 0.545).
    #[config(default = 16)]
    pub shape_neighbours: usize,
    /// Each mask's confidence from the features of its own points (the per-point features
    /// averaged with the mask's probabilities as weights, with the global feature and the
    /// mask's share of the points, MLP 385-64-1) instead of from the global feature alone (one
    /// linear layer to all masks at once: it cannot see which points a mask holds). Default:
    /// true (false in runs trained before it existed).
    #[config(default = true)]
    pub pooled_confidence: bool,
}

impl SegConfig {
    /// A network of test size (64 points, 4 masks, 16 / 8 centres of 8 neighbours), with the
    /// optional levels' neighbour counts as given.
    #[cfg(test)]
    pub(crate) fn tiny(local_neighbours: usize, shape_neighbours: usize) -> Self {
        Self {
            points: 64,
            masks: 4,
            centres: [16, 8],
            neighbours: 8,
            radii: [0.3, 0.6],
            local_neighbours,
            shape_neighbours,
            pooled_confidence: true,
        }
    }

    /// Shape features per point the network takes: `SHAPE_FEATURES`, or 0 when they are off.
    pub(super) fn shape_width(&self) -> usize {
        if self.shape_neighbours > 0 {
            SHAPE_FEATURES
        } else {
            0
        }
    }
}

impl Default for SegConfig {
    fn default() -> Self {
        Self::new()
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
    pub(super) mask_out: Linear,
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

pub(super) fn index(values: Vec<i64>, device: &Device) -> Tensor<1, Int> {
    let n = values.len();
    Tensor::<1, Int>::from_data(TensorData::new(values, [n]), device)
}

/// Gather indices for rows of a [b * rows_per_sample, c] feature matrix from per-sample
/// indices (each sample's rows offset by `rows_per_sample`).
pub(super) fn gather_index(per_sample: &[&Vec<usize>], rows_per_sample: usize, device: &Device) -> Tensor<1, Int> {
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
pub(super) fn gather(features: Tensor<2>, idx: Tensor<1, Int>, k: usize) -> Tensor<3> {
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

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn output_shapes_and_a_finite_loss_with_gradients() {
        let device = Device::flex().autodiff();
        let config = SegConfig::tiny(4, 5);
        let net = crate::learn::checkpoint::unseeded(|| SegNet::new(&config, &device));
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
        let net = crate::learn::checkpoint::unseeded(|| SegNet::new(&old, &device));
        assert!(net.confidence_hidden.is_none());
        assert_eq!(
            net.forward(&SegInputs::new(&[&sample.points], &old, &device), &old)
                .confidence
                .dims(),
            [1, 4]
        );
    }
}
