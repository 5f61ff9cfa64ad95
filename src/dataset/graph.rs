//! The over-complete part graph: an undirected edge between two parts whose sampled surfaces
//! come within a threshold, labelled with whether it is a tree edge and, if so, which end is
//! the parent.

use serde::{Deserialize, Serialize};

use crate::kinematics::PartId;
use crate::scene::LabelledCloud;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct GraphEdge {
    /// Smaller part id.
    pub a: u16,
    pub b: u16,
    pub in_tree: bool,
    /// The parent end when `in_tree`.
    pub parent: Option<u16>,
}

/// Pairs `(a, b)`, `a < b`, of parts with at least one pair of points closer than
/// `threshold_m`; sorted. Exact: points are bucketed into a dense grid of cells at least
/// `threshold_m` wide (wider when the cloud's extent would need too many cells, which keeps it
/// exact), and only points in the same or neighbouring cells are compared.
pub fn proximity_pairs(cloud: &LabelledCloud, parts: usize, threshold_m: f64) -> Vec<(u16, u16)> {
    let n = cloud.points.len();
    if threshold_m <= 0.0 || n == 0 || parts < 2 {
        return Vec::new();
    }
    let t2 = (threshold_m * threshold_m) as f32;
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    for p in &cloud.points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let max_cells = (8 * n).max(1 << 12) as f64;
    let mut cell = threshold_m.max(1e-9);
    let dims = |cell: f64| [0, 1, 2].map(|k| ((hi[k] - lo[k]) as f64 / cell).floor() as usize + 1);
    while dims(cell).iter().map(|&d| d as f64).product::<f64>() > max_cells {
        cell *= 1.25;
    }
    let [nx, ny, nz] = dims(cell);
    let inv = 1.0 / cell;
    let coord = |p: &[f32; 3], k: usize, d: usize| ((((p[k] - lo[k]) as f64) * inv) as usize).min(d - 1);
    let cell_of: Vec<u32> = cloud.points.iter().map(|p| ((coord(p, 0, nx) * ny + coord(p, 1, ny)) * nz + coord(p, 2, nz)) as u32).collect();
    // Counting sort by cell, then by part within each cell.
    let ncells = nx * ny * nz;
    let mut start = vec![0u32; ncells + 1];
    for &c in &cell_of {
        start[c as usize + 1] += 1;
    }
    for c in 0..ncells {
        start[c + 1] += start[c];
    }
    let mut fill = start.clone();
    let mut order = vec![0u32; n];
    for (i, &c) in cell_of.iter().enumerate() {
        order[fill[c as usize] as usize] = i as u32;
        fill[c as usize] += 1;
    }
    // Runs of one part within each cell: (part, start, end) into `order`.
    for c in 0..ncells {
        let (s, e) = (start[c] as usize, start[c + 1] as usize);
        if e - s > 1 {
            order[s..e].sort_unstable_by_key(|&i| cloud.part[i as usize]);
        }
    }
    let mut runs: Vec<(u16, u32, u32)> = Vec::new();
    let mut run_start = vec![0u32; ncells + 1];
    for c in 0..ncells {
        let (s, e) = (start[c] as usize, start[c + 1] as usize);
        let mut k = s;
        while k < e {
            let part = cloud.part[order[k] as usize];
            let mut m = k + 1;
            while m < e && cloud.part[order[m] as usize] == part {
                m += 1;
            }
            runs.push((part, k as u32, m as u32));
            k = m;
        }
        run_start[c + 1] = runs.len() as u32;
    }
    let mut found = vec![false; parts * parts];
    let mut remaining = parts * (parts - 1) / 2;
    for c in 0..ncells {
        let cell_runs = &runs[run_start[c] as usize..run_start[c + 1] as usize];
        if cell_runs.is_empty() {
            continue;
        }
        let (x, y, z) = ((c / (ny * nz)) as i64, ((c / nz) % ny) as i64, (c % nz) as i64);
        for dx in -1..=1i64 {
            for dy in -1..=1i64 {
                for dz in -1..=1i64 {
                    let (xx, yy, zz) = (x + dx, y + dy, z + dz);
                    if xx < 0 || yy < 0 || zz < 0 || xx >= nx as i64 || yy >= ny as i64 || zz >= nz as i64 {
                        continue;
                    }
                    let d = ((xx as usize * ny) + yy as usize) * nz + zz as usize;
                    // Each unordered pair of cells once (a cell with itself too).
                    if d < c {
                        continue;
                    }
                    for &(pa, sa, ea) in cell_runs {
                        for &(pb, sb, eb) in &runs[run_start[d] as usize..run_start[d + 1] as usize] {
                            if pa == pb {
                                continue;
                            }
                            let key = pa.min(pb) as usize * parts + pa.max(pb) as usize;
                            if found[key] {
                                continue;
                            }
                            'pair: for &i in &order[sa as usize..ea as usize] {
                                let p = cloud.points[i as usize];
                                for &j in &order[sb as usize..eb as usize] {
                                    let q = cloud.points[j as usize];
                                    if (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2) < t2 {
                                        found[key] = true;
                                        remaining -= 1;
                                        if remaining == 0 {
                                            return collect(&found, parts);
                                        }
                                        break 'pair;
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    collect(&found, parts)
}

fn collect(found: &[bool], parts: usize) -> Vec<(u16, u16)> {
    let mut out = Vec::new();
    for a in 0..parts {
        for b in a + 1..parts {
            if found[a * parts + b] {
                out.push((a as u16, b as u16));
            }
        }
    }
    out
}

/// Labels proximity pairs against the ground-truth tree; returns the edges and how many tree
/// edges the graph misses.
pub fn label_edges(pairs: &[(u16, u16)], tree: &[(PartId, PartId)]) -> (Vec<GraphEdge>, usize) {
    let edges: Vec<GraphEdge> = pairs
        .iter()
        .map(|&(a, b)| {
            let parent = tree.iter().find_map(|&(p, c)| {
                let (p, c) = (p.0 as u16, c.0 as u16);
                ((p == a && c == b) || (p == b && c == a)).then_some(p)
            });
            GraphEdge { a, b, in_tree: parent.is_some(), parent }
        })
        .collect();
    let violations = tree
        .iter()
        .filter(|(p, c)| {
            let (lo, hi) = (p.0.min(c.0) as u16, p.0.max(c.0) as u16);
            !pairs.contains(&(lo, hi))
        })
        .count();
    (edges, violations)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    // Against brute force over all point pairs, on random clouds and thresholds.
    #[test]
    fn grid_matches_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for round in 0..20 {
            let n = 300;
            let parts = 6;
            let mut cloud = LabelledCloud::default();
            for _ in 0..n {
                let part: u16 = rng.random_range(0..parts as u16);
                let c = part as f32 * 0.3;
                cloud.points.push([c + rng.random_range(-0.2..0.2), rng.random_range(-0.2..0.2), rng.random_range(-0.5..0.5)]);
                cloud.part.push(part);
                cloud.motion.push(0);
            }
            let t = 0.01 + 0.01 * round as f64;
            let mut brute = std::collections::BTreeSet::new();
            for i in 0..n {
                for j in 0..n {
                    let (p, q) = (cloud.points[i], cloud.points[j]);
                    let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
                    if cloud.part[i] < cloud.part[j] && d2 < (t * t) as f32 {
                        brute.insert((cloud.part[i], cloud.part[j]));
                    }
                }
            }
            assert_eq!(proximity_pairs(&cloud, parts, t), brute.into_iter().collect::<Vec<_>>(), "threshold {t}");
        }
    }

    #[test]
    fn labels_and_violations() {
        let tree = [(PartId(0), PartId(1)), (PartId(1), PartId(2)), (PartId(0), PartId(3))];
        let (edges, missing) = label_edges(&[(0, 1), (0, 2), (1, 2)], &tree);
        assert_eq!(missing, 1);
        assert_eq!(edges[0], GraphEdge { a: 0, b: 1, in_tree: true, parent: Some(0) });
        assert_eq!(edges[1], GraphEdge { a: 0, b: 2, in_tree: false, parent: None });
        assert_eq!(edges[2].parent, Some(1));
    }
}
