//! Segmentation inference: a trained network from a run folder, clouds to masks, masks to
//! predicted parts.

use super::*;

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
    /// The motion type most of its points are given (0 static, 1 rotating, 2 translating,
    /// 3 both).
    pub motion: u8,
    /// The motion branch's class probabilities (softmax) averaged over the part's points:
    /// what `learn::motion::fuse` weighs against the graph network's.
    pub motion_p: [f32; 4],
}

/// Turns one sample's outputs into parts: argmax mask per point, masks with fewer than
/// `min_points` points or a confidence under `min_confidence` dropped (their points become
/// unassigned), motion type by majority of the points' argmax (and the points' mean motion
/// probabilities, `motion` being logits), score confidence x maskness.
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
        members[crate::learn::gnn_train::argmax(row)].push(i as u32);
    }
    members
        .into_iter()
        .enumerate()
        .filter(|(k, pts)| pts.len() >= min_points.max(1) && confidence[*k] >= min_confidence)
        .map(|(k, points)| {
            let mut votes = [0usize; 4];
            let mut motion_p = [0f32; 4];
            for &i in &points {
                let logits = &motion[i as usize * 4..i as usize * 4 + 4];
                votes[crate::learn::gnn_train::argmax(logits)] += 1;
                let p = crate::learn::motion::softmax4(logits);
                for c in 0..4 {
                    motion_p[c] += p[c] / points.len() as f32;
                }
            }
            let motion = (0..4).max_by_key(|&c| (votes[c], std::cmp::Reverse(c))).unwrap_or(0) as u8;
            let maskness = points.iter().map(|&i| masks[i as usize * m + k]).sum::<f32>() / points.len() as f32;
            PredictedPart {
                points,
                confidence: confidence[k],
                maskness,
                score: confidence[k] * maskness,
                motion,
                motion_p,
            }
        })
        .collect()
}

/// Loads the trained segmentation network of `run_dir` on `device`.
pub fn load_seg(run_dir: &std::path::Path, device: &Device) -> anyhow::Result<(SegNet, SegConfig)> {
    let (net, config, _) =
        crate::learn::checkpoint::Checkpoint::load_trained(run_dir, "seg", |c: &SegConfig| SegNet::new(c, device))?;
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
        // Points 0-2's logits are one-hot on classes 1, 1, 0: softmax (e, 1, 1, 1) / (e + 3).
        let (hi, lo) = (
            std::f32::consts::E / (std::f32::consts::E + 3.0),
            1.0 / (std::f32::consts::E + 3.0),
        );
        let expected = [(hi + 2.0 * lo) / 3.0, (2.0 * hi + lo) / 3.0, lo, lo];
        for (got, want) in parts[0].motion_p.iter().zip(expected) {
            assert!((got - want).abs() < 1e-6, "{:?}", parts[0].motion_p);
        }
        assert_eq!(parts[1].points, vec![3]);
        // Maskness: mask 0's probabilities at points 0-2 are 0.9, 0.8, 0.7; mask 1's at 3, 0.8.
        assert!((parts[0].maskness - 0.8).abs() < 1e-6 && (parts[1].maskness - 0.8).abs() < 1e-6);
        assert!((parts[0].score - 0.72).abs() < 1e-6 && parts[0].confidence == 0.9);
        let parts = parts_from_masks(&masks, &motion, &[0.9, 0.9, 0.9], 5, 3, 2, 0.1);
        assert_eq!(parts.len(), 1, "masks under 2 points dropped");
    }
}
