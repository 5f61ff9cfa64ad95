//! Multi-view consensus: the method segments a cloud more than once and merges the instance
//! masks by agreement over points. The "views" here are seeded draws of the network's points
//! from one stored cloud (the views of a fused scan share its points). Every draw's parts are
//! carried onto the first draw's points (a stored point drawn again keeps its own label, any
//! other takes its nearest drawn point's), matched to the masks found so far by IoU, and every
//! point takes the mask most draws give it.

use super::PredictedPart;
use crate::learn::matching::max_weight_assignment;
use crate::learn::metrics::iou;

/// Draws `eval` and `infer` segment by default: on the 13-category catalog's clean and noisy
/// test splits and the corpus's, four draws gave end-to-end Tree F1 1.7 to 2.1 more than one,
/// mAP 0.001 to 0.007 more (README, "Multi-view consensus").
pub const CONSENSUS_DRAWS: u32 = 4;

/// The IoU over which a draw's part joins a mask of the consensus (eval's and infer's).
pub const CONSENSUS_MIN_IOU: f64 = 0.3;

/// One segmentation of a cloud: the stored-cloud index of each of the network's points and
/// the parts predicted on them (point indices into `index`).
pub struct Draw<'a> {
    pub index: &'a [usize],
    pub parts: &'a [PredictedPart],
}

/// Parts over the first draw's points by consensus of `draws` (all drawn from `stored`): a
/// draw's part joins the mask it overlaps best when their IoU is over `min_iou` (else it
/// starts a mask of its own), each point is labelled by the mask most draws put it in (ties
/// to the earlier mask; unassigned where no draw assigns it), and masks with fewer than
/// `min_points` points are dropped. A mask's confidence is its parts' summed confidence over
/// the number of draws (a mask that only some draws find is less sure), its maskness its
/// parts' mean maskness times the mean share of draws that agree at its points, its motion
/// the parts' majority by points and its motion probabilities their mean weighted by points.
/// One draw gives back its own parts.
pub fn consensus(stored: &[[f32; 3]], draws: &[Draw], min_points: usize, min_iou: f64) -> Vec<PredictedPart> {
    let Some(reference) = draws.first() else {
        return Vec::new();
    };
    if draws.len() == 1 {
        return reference.parts.to_vec();
    }
    let n = reference.index.len();
    let k = draws.len();
    // Each draw's label at every reference point.
    let labels: Vec<Vec<Option<usize>>> = draws
        .iter()
        .map(|d| carried_labels(stored, reference.index, d))
        .collect();
    // Masks found so far (their founding mask over the reference points) and, per draw, the
    // mask each of its parts joined.
    let mut founding: Vec<Vec<bool>> = Vec::new();
    let mut joined: Vec<Vec<usize>> = Vec::with_capacity(k);
    for (d, draw) in draws.iter().enumerate() {
        let masks: Vec<Vec<bool>> = (0..draw.parts.len())
            .map(|p| labels[d].iter().map(|&l| l == Some(p)).collect())
            .collect();
        let weights: Vec<Vec<f64>> = masks
            .iter()
            .map(|m| founding.iter().map(|f| iou(m, f)).collect())
            .collect();
        let assignment = if founding.is_empty() {
            vec![None; masks.len()]
        } else {
            max_weight_assignment(&weights)
        };
        let mut of_part = Vec::with_capacity(masks.len());
        for (p, mask) in masks.into_iter().enumerate() {
            match assignment[p].filter(|&c| weights[p][c] > min_iou) {
                Some(c) => of_part.push(c),
                None => {
                    of_part.push(founding.len());
                    founding.push(mask);
                }
            }
        }
        joined.push(of_part);
    }
    // Every reference point's votes.
    let clusters = founding.len();
    let mut label = vec![None; n];
    let mut agreement = vec![0usize; n];
    let mut counts = vec![0usize; clusters];
    for i in 0..n {
        counts.iter_mut().for_each(|c| *c = 0);
        for d in 0..k {
            if let Some(p) = labels[d][i] {
                counts[joined[d][p]] += 1;
            }
        }
        let best = (0..clusters).max_by_key(|&c| (counts[c], std::cmp::Reverse(c)));
        if let Some(c) = best.filter(|&c| counts[c] > 0) {
            label[i] = Some(c);
            agreement[i] = counts[c];
        }
    }
    (0..clusters)
        .filter_map(|c| {
            let points: Vec<u32> = (0..n).filter(|&i| label[i] == Some(c)).map(|i| i as u32).collect();
            if points.len() < min_points.max(1) {
                return None;
            }
            let members: Vec<&PredictedPart> = (0..k)
                .flat_map(|d| {
                    let joined = &joined[d];
                    draws[d]
                        .parts
                        .iter()
                        .enumerate()
                        .filter(move |(p, _)| joined[*p] == c)
                        .map(|(_, part)| part)
                })
                .collect();
            let confidence = members.iter().map(|p| p.confidence).sum::<f32>() / k as f32;
            let agree = points.iter().map(|&i| agreement[i as usize] as f32).sum::<f32>() / (points.len() * k) as f32;
            let maskness = members.iter().map(|p| p.maskness).sum::<f32>() / members.len() as f32 * agree;
            let mut votes = [0usize; 4];
            let mut motion_p = [0f32; 4];
            let voters: usize = members.iter().map(|p| p.points.len()).sum();
            for p in &members {
                votes[p.motion as usize % 4] += p.points.len();
                for (sum, share) in motion_p.iter_mut().zip(p.motion_p) {
                    *sum += share * p.points.len() as f32 / voters.max(1) as f32;
                }
            }
            let motion = (0..4).max_by_key(|&m| (votes[m], std::cmp::Reverse(m))).unwrap_or(0) as u8;
            Some(PredictedPart {
                points,
                confidence,
                maskness,
                score: confidence * maskness,
                motion,
                motion_p,
            })
        })
        .collect()
}

/// `draw`'s part at every point of `reference` (stored-cloud indices): the point's own label
/// where the draw holds the same stored point, else its nearest drawn point's.
fn carried_labels(stored: &[[f32; 3]], reference: &[usize], draw: &Draw) -> Vec<Option<usize>> {
    let mut own = vec![None; draw.index.len()];
    for (p, part) in draw.parts.iter().enumerate() {
        for &i in &part.points {
            own[i as usize] = Some(p);
        }
    }
    let mut position: std::collections::HashMap<usize, usize> = std::collections::HashMap::new();
    for (j, &s) in draw.index.iter().enumerate() {
        position.entry(s).or_insert(j);
    }
    reference
        .iter()
        .map(|&s| {
            let j = position.get(&s).copied().unwrap_or_else(|| {
                let q = stored[s];
                (0..draw.index.len())
                    .min_by(|&a, &b| {
                        let da = distance2(stored[draw.index[a]], q);
                        let db = distance2(stored[draw.index[b]], q);
                        da.total_cmp(&db)
                    })
                    .unwrap_or(0)
            });
            own.get(j).copied().flatten()
        })
        .collect()
}

fn distance2(a: [f32; 3], b: [f32; 3]) -> f32 {
    (0..3).map(|c| (a[c] - b[c]) * (a[c] - b[c])).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn part(points: &[u32], confidence: f32, motion: u8) -> PredictedPart {
        let mut motion_p = [0.0; 4];
        motion_p[motion as usize] = 1.0;
        PredictedPart {
            points: points.to_vec(),
            confidence,
            maskness: 1.0,
            score: confidence,
            motion,
            motion_p,
        }
    }

    // Eight stored points on a line, two parts (0-3 and 4-7). Three draws of four points
    // each; the second draw mislabels one point and the third misses a part's point; the
    // consensus on the first draw's points is the truth, and a mask only one draw of three
    // finds is a third as confident.
    #[test]
    fn points_take_the_mask_most_draws_give_them() {
        let stored: Vec<[f32; 3]> = (0..8).map(|i| [i as f32, 0.0, 0.0]).collect();
        let (i0, i1, i2) = ([0usize, 2, 5, 7], [1usize, 3, 4, 6], [0usize, 3, 5, 6]);
        // Draw 0 (points 0, 2, 5, 7): right. Its parts in an order the others do not share.
        let p0 = [part(&[2, 3], 0.9, 2), part(&[0, 1], 0.8, 0)];
        // Draw 1 (points 1, 3, 4, 6): point 3 (stored 4) put in the first part.
        let mut p1 = [part(&[0, 1, 2], 0.6, 0), part(&[3], 0.5, 2)];
        p1[1].motion_p = [0.0, 0.5, 0.5, 0.0];
        // Draw 2 (points 0, 3, 5, 6): right, plus a spurious third part at stored 6.
        let p2 = [part(&[0, 1], 0.7, 0), part(&[2], 0.6, 2), part(&[3], 0.3, 1)];
        let draws = [
            Draw { index: &i0, parts: &p0 },
            Draw { index: &i1, parts: &p1 },
            Draw { index: &i2, parts: &p2 },
        ];
        let parts = consensus(&stored, &draws, 1, 0.3);
        let by_points: Vec<(Vec<u32>, u8)> = parts.iter().map(|p| (p.points.clone(), p.motion)).collect();
        assert_eq!(by_points, vec![(vec![2, 3], 2), (vec![0, 1], 0)], "{parts:?}");
        // The static part: found by all three draws, confidence (0.8 + 0.6 + 0.7) / 3.
        assert!((parts[1].confidence - 0.7).abs() < 1e-6);
        // Motion probabilities: the translating mask's members, weighted by their points:
        // draw 0's (2 points, one-hot), draw 1's (1 point, half rotating), draw 2's (1 point).
        assert_eq!(parts[0].motion_p, [0.0, 0.125, 0.875, 0.0]);
        assert_eq!(parts[1].motion_p, [1.0, 0.0, 0.0, 0.0]);
        // One draw alone gives its own parts back.
        assert_eq!(consensus(&stored, &draws[..1], 1, 0.3), p0.to_vec());
        // Carried to draw 1, stored 0 and 2 take stored 1's label (for 2 a tie with 3: the
        // first drawn), stored 5 takes stored 4's (mislabelled there), stored 7 stored 6's.
        assert_eq!(
            carried_labels(&stored, &i0, &draws[1]),
            vec![Some(0), Some(0), Some(0), Some(1)]
        );
    }
}
