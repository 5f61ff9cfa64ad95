//! The segmentation loss: Hungarian matching of masks to parts on soft IoU, the matched soft
//! IoU, the part-balanced assignment cross-entropy, the confidence target and the motion
//! cross-entropy, with batch-wide denominators (`LossScale`).

use super::*;

/// Soft IoU between every mask and every ground-truth part: masks [b, n, m], one-hot parts
/// [b, n, p] -> [b, m, p].
pub fn soft_iou(masks: Tensor<3>, parts: Tensor<3>) -> Tensor<3> {
    let inter = masks.clone().swap_dims(1, 2).matmul(parts.clone()); // [b, m, p]
    let mask_size = masks.sum_dim(1).swap_dims(1, 2); // [b, m, 1]
    let part_size = parts.sum_dim(1); // [b, 1, p]
    inter.clone() / (mask_size + part_size - inter).clamp_min(1e-6)
}

/// Points of each ground-truth part id below `p_max` (ids at or above `sample.parts`: 0).
pub(super) fn part_points(sample: &SegSample, p_max: usize) -> Vec<usize> {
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
pub(super) struct ArgmaxOverlap {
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
            let m = crate::learn::gnn_train::argmax(&probabilities[i * masks..(i + 1) * masks]);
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
}
