//! Segmentation samples: clouds normalised with their labels, the seeded draws of a cloud's
//! points (fixed per cloud, or anew every epoch), augmentation, a stored sample's segmentation
//! sample and the `Batcher`.

use super::*;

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

/// Draws `n` points of a stored cloud (without replacement when it has enough; seeded) and
/// normalises them. Returns the sample and the drawn indices into the stored cloud.
pub fn seg_sample(cloud: &crate::scene::LabelledCloud, parts: usize, n: usize, seed: u64) -> (SegSample, Vec<usize>) {
    let idx = draw_indices(cloud.points.len(), n, seed);
    (gathered(&cloud.points, &cloud.part, &cloud.motion, parts, &idx), idx)
}

/// The labelled points at `idx`, normalised.
pub(super) fn gathered(points: &[[f32; 3]], part: &[u16], motion: &[u8], parts: usize, idx: &[usize]) -> SegSample {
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
pub fn draw_indices(total: usize, n: usize, seed: u64) -> Vec<usize> {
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

/// The segmentation sample of one stored sample: its cloud, `points` points drawn with its
/// `seg_seed` (`None`: every stored point, normalised, for training that draws anew every
/// epoch). `train` prepares these in sample order once into a `DiskDataset` and trains from that.
pub fn stored_seg_sample(sample: &crate::shard::reader::StoredSample, points: Option<usize>, seed: u64) -> SegSample {
    let n = points.unwrap_or(sample.cloud.points.len());
    seg_sample(
        &sample.cloud,
        sample.record.parts.len(),
        n,
        seg_seed(seed, &sample.record),
    )
    .0
}

/// `sample` mirrored left to right: y to -y about the normalised cloud's centre, which
/// `normalise` puts at the origin; every point keeps its labels.
pub(super) fn mirrored(mut sample: SegSample) -> SegSample {
    for p in sample.points.iter_mut() {
        p[1] = -p[1];
    }
    sample
}

/// `sample` rotated about z by a random angle and scaled per axis in [0.9, 1.1] (`rotate`), or
/// only scaled per axis in [1 - jitter, 1 + jitter] (seeded per sample and epoch), then
/// normalised again.
pub(super) fn augmented(mut sample: SegSample, seed: u64, rotate: bool, jitter: f32) -> SegSample {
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

#[cfg(test)]
mod tests {
    use super::*;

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

    // A mirrored cloud is the same normalised cloud with y negated, labels in place, and
    // mirroring twice gives it back.
    #[test]
    fn mirrored_clouds_swap_sides_and_keep_labels() {
        let mut pts: Vec<[f32; 3]> = (0..30)
            .map(|i| [i as f32 * 0.1, (i % 7) as f32 - 1.0, (i % 3) as f32])
            .collect();
        normalise(&mut pts);
        let sample = SegSample {
            part: (0..30).map(|i| (i % 4) as u16).collect(),
            motion: (0..30).map(|i| (i % 2) as u8).collect(),
            parts: 4,
            points: pts.clone(),
        };
        let m = mirrored(sample.clone());
        assert_eq!(
            (&m.part, &m.motion, m.parts),
            (&sample.part, &sample.motion, sample.parts)
        );
        for (a, b) in m.points.iter().zip(&pts) {
            assert_eq!([a[0], -a[1], a[2]], *b);
        }
        let mut again = m.points.clone();
        normalise(&mut again);
        for (a, b) in again.iter().zip(&m.points) {
            assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-6), "still normalised");
        }
        assert_eq!(mirrored(m).points, pts);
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
}
