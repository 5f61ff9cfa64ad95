//! PointNet++'s set-abstraction index ops on the CPU: farthest-point sampling of centroids and
//! ball query of their neighbourhoods. They produce indices only (no gradients flow through
//! them), which the network then gathers.

/// Farthest-point sampling: `k` indices into `points`, starting at `first`, each next one the
/// point farthest from those chosen so far (ties to the lower index). Deterministic.
pub fn farthest_point_sampling(points: &[[f32; 3]], k: usize, first: usize) -> Vec<usize> {
    let n = points.len();
    if n == 0 || k == 0 {
        return Vec::new();
    }
    let k = k.min(n);
    let mut chosen = Vec::with_capacity(k);
    let mut dist = vec![f32::INFINITY; n];
    let mut next = first.min(n - 1);
    for _ in 0..k {
        chosen.push(next);
        let c = points[next];
        let mut best = (f32::NEG_INFINITY, 0usize);
        for (i, p) in points.iter().enumerate() {
            let d = (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2);
            if d < dist[i] {
                dist[i] = d;
            }
            if dist[i] > best.0 {
                best = (dist[i], i);
            }
        }
        next = best.1;
    }
    chosen
}

/// Ball query: for each centre, up to `k` indices of points within `radius`, in index order;
/// when fewer are found the first is repeated (PointNet++'s padding), and a centre with no
/// point in reach gets its nearest point. Always exactly `k` indices per centre.
pub fn ball_query(points: &[[f32; 3]], centres: &[[f32; 3]], radius: f32, k: usize) -> Vec<Vec<usize>> {
    let r2 = radius * radius;
    centres
        .iter()
        .map(|c| {
            let d2 = |p: &[f32; 3]| (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2);
            let mut found: Vec<usize> = points.iter().enumerate().filter(|(_, p)| d2(p) <= r2).map(|(i, _)| i).take(k).collect();
            if found.is_empty() {
                let nearest = (0..points.len()).min_by(|&a, &b| d2(&points[a]).total_cmp(&d2(&points[b]))).into_iter();
                found.extend(nearest);
            }
            if let Some(&first) = found.first() {
                found.resize(k, first);
            }
            found
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    // On the points 0, 1, ..., 10 of a line, FPS from 0 picks 10 (farthest), then 5; after
    // {0, 5, 10} the points 2, 3, 7 and 8 are all 2 away from the set, and the tie goes to 2.
    #[test]
    fn fps_on_a_line_by_hand() {
        let pts: Vec<[f32; 3]> = (0..=10).map(|i| [i as f32, 0.0, 0.0]).collect();
        assert_eq!(farthest_point_sampling(&pts, 4, 0), vec![0, 10, 5, 2]);
        assert_eq!(farthest_point_sampling(&pts, 50, 0).len(), 11);
        assert!(farthest_point_sampling(&[], 3, 0).is_empty());
    }

    // FPS spreads out: the chosen set's minimum pairwise distance is at least that of the
    // first k points (a poor spread) on a random cloud, and no index repeats.
    #[test]
    fn fps_spreads_points() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        let pts: Vec<[f32; 3]> = (0..2000).map(|_| [rng.random(), rng.random(), rng.random()]).collect();
        let min_pair = |idx: &[usize]| {
            let mut m = f32::MAX;
            for a in 0..idx.len() {
                for b in a + 1..idx.len() {
                    let (p, q) = (pts[idx[a]], pts[idx[b]]);
                    m = m.min((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2));
                }
            }
            m.sqrt()
        };
        let fps = farthest_point_sampling(&pts, 64, 0);
        let mut unique = fps.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), 64);
        let first: Vec<usize> = (0..64).collect();
        assert!(min_pair(&fps) > 2.0 * min_pair(&first), "{} vs {}", min_pair(&fps), min_pair(&first));
    }

    #[test]
    fn ball_query_pads_and_falls_back_to_the_nearest() {
        let pts: Vec<[f32; 3]> = (0..=10).map(|i| [i as f32, 0.0, 0.0]).collect();
        let groups = ball_query(&pts, &[[5.0, 0.0, 0.0], [5.0, 0.0, 0.0], [20.0, 0.0, 0.0]], 1.5, 4);
        assert_eq!(groups[0], vec![4, 5, 6, 4]);
        assert_eq!(groups[1], groups[0]);
        assert_eq!(groups[2], vec![10, 10, 10, 10]);
        let few = ball_query(&pts, &[[0.0, 0.0, 0.0]], 10.0, 3);
        assert_eq!(few[0], vec![0, 1, 2], "the first k in index order");
    }
}
