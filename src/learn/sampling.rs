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
            let mut found: Vec<usize> = points
                .iter()
                .enumerate()
                .filter(|(_, p)| d2(p) <= r2)
                .map(|(i, _)| i)
                .take(k)
                .collect();
            if found.is_empty() {
                let nearest = (0..points.len())
                    .min_by(|&a, &b| d2(&points[a]).total_cmp(&d2(&points[b])))
                    .into_iter();
                found.extend(nearest);
            }
            if let Some(&first) = found.first() {
                found.resize(k, first);
            }
            found
        })
        .collect()
}

/// The `k` nearest points of every point of `points` (itself first among equals: a point is
/// its own nearest), nearest first, ties to the lower index: n x min(k, n) indices. Exact: the
/// same answer as sorting all n distances per point, found through a uniform grid of about
/// one cell per point by visiting shells of cells around the query's cell until the k-th
/// distance found is below the nearest an unvisited shell can be.
pub fn k_nearest(points: &[[f32; 3]], k: usize) -> Vec<usize> {
    let n = points.len();
    let k = k.min(n);
    if k == 0 {
        return Vec::new();
    }
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    for p in points {
        for c in 0..3 {
            lo[c] = lo[c].min(p[c]);
            hi[c] = hi[c].max(p[c]);
        }
    }
    let extent = [0, 1, 2].map(|c| (hi[c] - lo[c]).max(0.0));
    let cell = (extent.iter().map(|e| e.max(1e-6)).product::<f32>() / n as f32)
        .cbrt()
        .max(extent.iter().fold(0f32, |m, e| m.max(*e)) / 64.0)
        .max(1e-6);
    let dims = extent.map(|e| ((e / cell) as usize + 1).min(64));
    let cell_of = |p: &[f32; 3]| [0, 1, 2].map(|c| (((p[c] - lo[c]) / cell) as usize).min(dims[c] - 1));
    let flat = |c: [usize; 3]| (c[2] * dims[1] + c[1]) * dims[0] + c[0];
    // Points bucketed by cell (counting sort): cell j holds order[start[j]..start[j + 1]].
    let mut start = vec![0usize; dims[0] * dims[1] * dims[2] + 1];
    let cells: Vec<usize> = points.iter().map(|p| flat(cell_of(p))).collect();
    for &j in &cells {
        start[j + 1] += 1;
    }
    for j in 1..start.len() {
        start[j] += start[j - 1];
    }
    let mut fill = start.clone();
    let mut order = vec![0usize; n];
    for (i, &j) in cells.iter().enumerate() {
        order[fill[j]] = i;
        fill[j] += 1;
    }
    let cmp = |a: &(f32, usize), b: &(f32, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    let mut out = Vec::with_capacity(n * k);
    let mut found: Vec<(f32, usize)> = Vec::new();
    for q in points {
        let c = cell_of(q).map(|v| v as isize);
        found.clear();
        for r in 0..=(*dims.iter().max().unwrap() as isize) {
            // The shell of cells at Chebyshev distance r from the query's cell.
            for z in c[2] - r..=c[2] + r {
                for y in c[1] - r..=c[1] + r {
                    for x in c[0] - r..=c[0] + r {
                        let on_shell = (x - c[0]).abs() == r || (y - c[1]).abs() == r || (z - c[2]).abs() == r;
                        if !on_shell
                            || x < 0
                            || y < 0
                            || z < 0
                            || x >= dims[0] as isize
                            || y >= dims[1] as isize
                            || z >= dims[2] as isize
                        {
                            continue;
                        }
                        let j = flat([x as usize, y as usize, z as usize]);
                        found.extend(order[start[j]..start[j + 1]].iter().map(|&i| {
                            let p = points[i];
                            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2), i)
                        }));
                    }
                }
            }
            if found.len() >= k {
                // Every point in a farther shell is at least r cells away along some axis.
                // (Reordering `found` keeps it the same set.)
                found.select_nth_unstable_by(k - 1, cmp);
                let reach = (r as f32 * cell * 0.999).powi(2);
                if found[k - 1].0 < reach || found.len() == n {
                    break;
                }
            }
        }
        found.select_nth_unstable_by(k - 1, cmp);
        found[..k].sort_by(cmp);
        out.extend(found[..k].iter().map(|&(_, i)| i));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    // The oracle: all n distances sorted, ties to the lower index.
    fn k_nearest_by_sorting(points: &[[f32; 3]], k: usize) -> Vec<usize> {
        let cmp = |a: &(f32, usize), b: &(f32, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        points
            .iter()
            .flat_map(|q| {
                let mut d: Vec<(f32, usize)> = points
                    .iter()
                    .enumerate()
                    .map(|(i, p)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2), i))
                    .collect();
                d.sort_by(cmp);
                d.into_iter().take(k).map(|(_, i)| i).collect::<Vec<_>>()
            })
            .collect()
    }

    // Seeded random clouds (a thin slab like a door, a blob, a regular grid full of ties,
    // duplicates, a single point): the grid gives exactly the sorted answer.
    #[test]
    fn k_nearest_matches_sorting_all_distances() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let slab: Vec<[f32; 3]> = (0..700)
            .map(|_| {
                [
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-0.01..0.01),
                    rng.random_range(-0.5..0.5),
                ]
            })
            .collect();
        let blob: Vec<[f32; 3]> = (0..300)
            .map(|_| {
                [
                    rng.random_range(-0.1..0.1),
                    rng.random_range(-0.1..0.1),
                    rng.random_range(-0.1..0.1),
                ]
            })
            .collect();
        let mut mixed = slab.clone();
        mixed.extend(blob.iter().map(|p| [p[0] + 3.0, p[1], p[2]]));
        mixed.extend_from_slice(&slab[..50]);
        let grid: Vec<[f32; 3]> = (0..512)
            .map(|i| {
                [
                    (i % 8) as f32 * 0.25,
                    ((i / 8) % 8) as f32 * 0.25,
                    (i / 64) as f32 * 0.25,
                ]
            })
            .collect();
        for cloud in [
            &mixed,
            &grid,
            &blob,
            &vec![[0.5f32, 0.5, 0.5]; 5],
            &vec![[1.0f32, 2.0, 3.0]],
        ] {
            for k in [1, 4, 16, 40] {
                assert_eq!(
                    k_nearest(cloud, k),
                    k_nearest_by_sorting(cloud, k),
                    "{} points, k {k}",
                    cloud.len()
                );
            }
        }
        assert!(k_nearest(&[], 3).is_empty());
    }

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
        assert!(
            min_pair(&fps) > 2.0 * min_pair(&first),
            "{} vs {}",
            min_pair(&fps),
            min_pair(&first)
        );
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
