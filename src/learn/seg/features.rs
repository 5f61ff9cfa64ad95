//! Host-side neighbourhoods of a cloud, which depend on coordinates only: the levels' centres,
//! ball-query neighbours and interpolation weights, the optional per-point local
//! neighbourhoods and the covariance shape features.

use super::*;

/// Host-side structure of one sample: neighbour indices, relative coordinates, interpolation.
pub(super) struct Levels {
    /// Per SA level: neighbour index (into the level's input) per centre x neighbour.
    pub(super) groups: [Vec<usize>; 2],
    /// Per SA level: relative coordinates / radius, per centre x neighbour x 3; SA1 appends
    /// each neighbour's shape features (x 9 then).
    pub(super) relative: [Vec<f32>; 2],
    /// SA2 centres' coordinates (SA3's input).
    pub(super) sa2_xyz: Vec<f32>,
    /// FP2 (SA2 -> SA1 centres) and FP1 (SA1 centres -> points): 3 nearest, weights.
    pub(super) interp: [(Vec<usize>, Vec<f32>); 2],
    /// SA0: every point's `local_neighbours` nearest points, coordinates relative to the point
    /// divided by `LOCAL_SCALE`, per point x neighbour x 3 (empty when SA0 is off).
    pub(super) local: Vec<f32>,
    /// Shape features per point x `SHAPE_FEATURES` (empty when they are off).
    pub(super) shape: Vec<f32>,
}

/// SA0's output features per point.
pub(super) const LOCAL_FEATURES: usize = 64;

/// SA0's relative coordinates are divided by this (object half-diagonal = 1), so that a
/// neighbourhood of 16 points on a typical object spans about one unit.
pub(super) const LOCAL_SCALE: f32 = 0.1;

/// For every point, the coordinates of its `k` nearest points (itself included, nearest first,
/// ties to the lower index) relative to it, divided by `LOCAL_SCALE`: n x k x 3 values.
pub(super) fn local_neighbourhoods(points: &[[f32; 3]], k: usize) -> Vec<f32> {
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
pub(super) const SHAPE_FEATURES: usize = 6;

/// Shape features per point: the covariance C of the point's `k` nearest points (itself
/// included) over its trace, as (xx, yy, zz, xy, xz, yz). They do not change with the sign of
/// a normal (unoriented clouds, both faces of thin panels) nor with scale: a flat patch with
/// normal n gives (I - n n^T) / 2, a straight edge along u gives u u^T, a blob I / 3 (also
/// what coincident points get).
pub(super) fn shape_features(points: &[[f32; 3]], k: usize) -> Vec<f32> {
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

pub(super) fn three_nn(from: &[[f32; 3]], to: &[[f32; 3]]) -> (Vec<usize>, Vec<f32>) {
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

pub(super) fn levels(points: &[[f32; 3]], config: &SegConfig) -> Levels {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_nn_weights_sum_to_one_and_hit_exact_points() {
        let from = [[0f32, 0., 0.], [1., 0., 0.], [0., 1., 0.], [5., 5., 5.]];
        let (idx, w) = three_nn(&from, &[[1.0, 0.0, 0.0], [0.4, 0.4, 0.0]]);
        assert_eq!(idx[0], 1);
        assert!(w[0] > 0.999);
        assert!(((w[3] + w[4] + w[5]) - 1.0).abs() < 1e-6);
        assert!(!idx[3..6].contains(&3), "the far point is not among the 3 nearest");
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
}
