//! Part labels disturbed as predicted segmentation disturbs them, for training the heads that
//! run on predicted parts (`joint.train.seg_like`): where two parts touch, each point within a
//! radius of the other part takes its label with probability one half, so that the two trade
//! strips of their common border, as a segmentation network's masks do.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `labels` with part boundaries disturbed: each point whose nearest point of another part
/// (label below `parts`) lies within `radius_m` takes that part's label with probability one
/// half (seeded); a part left with fewer than a quarter of its own points gets all of them
/// back, so that every labelled part keeps a body. Distances are to the original labels'
/// points; labels from `parts` up are left as they are and never given.
pub fn swap_boundaries(points: &[[f32; 3]], labels: &[u16], parts: usize, radius_m: f32, seed: u64) -> Vec<u16> {
    let mut out = labels.to_vec();
    if radius_m.is_nan() || radius_m <= 0.0 || points.is_empty() {
        return out;
    }
    let inv = 1.0 / radius_m;
    let cell = |p: &[f32; 3]| p.map(|c| (c * inv).floor() as i32);
    let mut grid: rustc_hash::FxHashMap<[i32; 3], Vec<u32>> = rustc_hash::FxHashMap::default();
    for (i, p) in points.iter().enumerate() {
        if (labels[i] as usize) < parts {
            grid.entry(cell(p)).or_default().push(i as u32);
        }
    }
    let r2 = radius_m * radius_m;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for (i, p) in points.iter().enumerate() {
        let own = labels[i];
        if own as usize >= parts {
            continue;
        }
        let c = cell(p);
        let mut best = (r2, None);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(members) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) else {
                        continue;
                    };
                    for &j in members {
                        let (q, l) = (points[j as usize], labels[j as usize]);
                        if l == own {
                            continue;
                        }
                        let d2 = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2);
                        if d2 <= best.0 {
                            best = (d2, Some(l));
                        }
                    }
                }
            }
        }
        // One draw per point, whatever its neighbourhood, so each point's coin is its own.
        let heads = rng.random_bool(0.5);
        if let (Some(other), true) = (best.1, heads) {
            out[i] = other;
        }
    }
    let (mut before, mut kept) = (vec![0usize; parts], vec![0usize; parts]);
    for (&a, &b) in labels.iter().zip(&out) {
        if (a as usize) < parts {
            before[a as usize] += 1;
            kept[a as usize] += usize::from(a == b);
        }
    }
    let restore: Vec<bool> = (0..parts).map(|p| kept[p] * 4 < before[p]).collect();
    for (o, &l) in out.iter_mut().zip(labels) {
        if (l as usize) < parts && restore[l as usize] {
            *o = l;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    // Against a brute-force nearest neighbour: a point changes only to the label of its
    // nearest point of another part, and only when that point is within the radius; about half
    // of the points that can change do; a part that would keep under a quarter of its points
    // keeps them all; labels from `parts` up stay and are never given; seeded.
    #[test]
    fn boundary_swaps_trade_border_strips_with_the_nearest_other_part() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut points = Vec::new();
        let mut labels = Vec::new();
        // Parts 0 and 1: two slabs meeting at x = 0; part 2: a speck inside part 1's border;
        // label 9 (unlabelled, as predicted segmentation leaves points): beside part 0.
        for _ in 0..6000 {
            let p = [
                rng.random_range(-1.0f32..1.0),
                rng.random_range(0.0f32..1.0),
                rng.random_range(0.0f32..0.1),
            ];
            labels.push(if p[0] < 0.0 { 0 } else { 1 });
            points.push(p);
        }
        for k in 0..4 {
            points.push([0.3 + 0.001 * k as f32, 0.5, 0.05]);
            labels.push(2);
        }
        for k in 0..50 {
            points.push([-0.5, 1.0 + 0.001 * k as f32, 0.05]);
            labels.push(9);
        }
        let radius = 0.05;
        let out = swap_boundaries(&points, &labels, 3, radius, 7);
        assert_eq!(out, swap_boundaries(&points, &labels, 3, radius, 7), "seeded");
        assert_eq!(swap_boundaries(&points, &labels, 3, 0.0, 7), labels);
        let (mut could, mut did) = (0, 0);
        for i in 0..points.len() {
            if labels[i] >= 3 {
                assert_eq!(out[i], labels[i]);
                continue;
            }
            assert!(out[i] < 3, "point {i} given an unlabelled label");
            let nearest = (0..points.len())
                .filter(|&j| labels[j] != labels[i] && labels[j] < 3)
                .map(|j| {
                    let d2: f32 = (0..3).map(|k| (points[j][k] - points[i][k]).powi(2)).sum();
                    (d2, labels[j])
                })
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .unwrap();
            if nearest.0 <= radius * radius {
                could += 1;
                if out[i] != labels[i] {
                    did += 1;
                    assert_eq!(out[i], nearest.1, "point {i}: the nearest other part's label");
                }
            } else {
                assert_eq!(out[i], labels[i], "point {i} is beyond the radius of every other part");
            }
        }
        assert!(
            could > 200 && did * 20 > could * 7 && did * 20 < could * 13,
            "{did} of {could}"
        );
        // The speck lies wholly within part 1's reach: it keeps a quarter of its points or more.
        assert!(out[6000..6004].iter().filter(|&&l| l == 2).count() >= 1);
        // A speck of 8 that the other part reaches everywhere: whenever under a quarter of its
        // points would stay, all come back.
        let speck: Vec<[f32; 3]> = (0..8).map(|k| [0.001 * k as f32, 0.0, 0.0]).collect();
        let mut both = speck.clone();
        both.extend((0..400).map(|k| [0.001 * (k % 20) as f32, 0.001 * (k / 20) as f32 + 0.0005, 0.0]));
        let both_labels: Vec<u16> = (0..408).map(|i| if i < 8 { 0 } else { 1 }).collect();
        let mut restored = 0;
        for seed in 0..40 {
            let out = swap_boundaries(&both, &both_labels, 2, 1.0, seed);
            let kept = out[..8].iter().filter(|&&l| l == 0).count();
            assert!(kept >= 2, "seed {seed}: {kept} of 8 kept");
            restored += usize::from(kept == 8);
        }
        // P(fewer than 2 heads of 8) = 9 / 256: about one seed in 28.
        assert!(restored >= 1, "no seed restored the speck");
    }
}
