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
    // Plain comparisons (the points are never NaN), which compile to min/max instructions
    // where `f32::min`'s NaN rule takes a compare and a blend more.
    for p in &cloud.points {
        for k in 0..3 {
            lo[k] = if p[k] < lo[k] { p[k] } else { lo[k] };
            hi[k] = if p[k] > hi[k] { p[k] } else { hi[k] };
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
    // The cell index is never negative (`p >= lo`) and stays far below `i64::MAX`, so the
    // plain signed conversion (one instruction and its saturation, where `as usize` needs a
    // branch for values over `i64::MAX`) gives the same index.
    let coord = |p: &[f32; 3], k: usize, d: usize| (((((p[k] - lo[k]) as f64) * inv) as i64) as usize).min(d - 1);
    let cell_of: Vec<u32> = cloud
        .points
        .iter()
        .map(|p| ((coord(p, 0, nx) * ny + coord(p, 1, ny)) * nz + coord(p, 2, nz)) as u32)
        .collect();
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
        // Each unordered pair of cells once (a cell with itself too): the neighbours at or
        // after this cell in index order, which for cells in the grid are the offsets at or
        // after (0, 0, 0) in lexicographic order.
        for &(dx, dy, dz) in &FORWARD_NEIGHBOURS {
            let (xx, yy, zz) = (x + dx, y + dy, z + dz);
            if yy < 0 || zz < 0 || xx >= nx as i64 || yy >= ny as i64 || zz >= nz as i64 {
                continue;
            }
            let d = ((xx as usize * ny) + yy as usize) * nz + zz as usize;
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
    collect(&found, parts)
}

/// The 14 cell offsets `(dx, dy, dz)` at or after `(0, 0, 0)` in lexicographic order: a
/// cell's neighbours whose index is at least its own.
const FORWARD_NEIGHBOURS: [(i64, i64, i64); 14] = [
    (0, 0, 0),
    (0, 0, 1),
    (0, 1, -1),
    (0, 1, 0),
    (0, 1, 1),
    (1, -1, -1),
    (1, -1, 0),
    (1, -1, 1),
    (1, 0, -1),
    (1, 0, 0),
    (1, 0, 1),
    (1, 1, -1),
    (1, 1, 0),
    (1, 1, 1),
];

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

/// Completes `pairs` so that the parts that have points form one connected graph: while it
/// falls apart into components, the closest pair of parts in different components is added
/// (Kruskal over part-to-part distances, each part's points strided to at most
/// `CONNECT_POINTS`). A connected proximity graph is returned unchanged. Noisy scans leave
/// gaps (a caster hidden under a seat, a shadow band across a hinge) wider than the
/// proximity threshold; the method's over-complete graph has to contain the tree to recover it.
pub fn connect_components(cloud: &LabelledCloud, parts: usize, pairs: &[(u16, u16)]) -> Vec<(u16, u16)> {
    const CONNECT_POINTS: usize = 512;
    let mut has_points = vec![false; parts];
    for &p in &cloud.part {
        if (p as usize) < parts {
            has_points[p as usize] = true;
        }
    }
    let seen: Vec<usize> = (0..parts).filter(|&p| has_points[p]).collect();
    let mut root: Vec<usize> = (0..parts).collect();
    fn find(root: &mut [usize], mut x: usize) -> usize {
        while root[x] != x {
            root[x] = root[root[x]];
            x = root[x];
        }
        x
    }
    for &(a, b) in pairs {
        let (ra, rb) = (find(&mut root, a as usize), find(&mut root, b as usize));
        root[ra] = rb;
    }
    let components = {
        let mut r: Vec<usize> = seen.iter().map(|&p| find(&mut root, p)).collect();
        r.sort_unstable();
        r.dedup();
        r.len()
    };
    let mut out = pairs.to_vec();
    if components <= 1 {
        return out;
    }
    // Only a disconnected graph pays for grouping the points by part.
    let mut members: Vec<Vec<[f32; 3]>> = vec![Vec::new(); parts];
    for (p, &q) in cloud.part.iter().zip(&cloud.points) {
        if (*p as usize) < parts {
            members[*p as usize].push(q);
        }
    }
    let strided: Vec<Vec<[f32; 3]>> = members
        .iter()
        .map(|m| {
            m.iter()
                .step_by(m.len().div_ceil(CONNECT_POINTS).max(1))
                .copied()
                .collect()
        })
        .collect();
    let mut candidates: Vec<(f32, usize, usize)> = Vec::new();
    for (i, &a) in seen.iter().enumerate() {
        for &b in &seen[i + 1..] {
            if find(&mut root, a) == find(&mut root, b) {
                continue;
            }
            let mut best = f32::MAX;
            for p in &strided[a] {
                for q in &strided[b] {
                    best = best.min((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2));
                }
            }
            candidates.push((best, a, b));
        }
    }
    candidates.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));
    for (_, a, b) in candidates {
        let (ra, rb) = (find(&mut root, a), find(&mut root, b));
        if ra != rb {
            root[ra] = rb;
            out.push((a as u16, b as u16));
        }
    }
    out.sort_unstable();
    out
}

/// The closest approach (m) of the points of parts `a` and `b` in `cloud`; `None` when either
/// part has no point there. Brute force: only called for the rare tree edges a graph misses.
pub fn part_gap_m(cloud: &LabelledCloud, a: u16, b: u16) -> Option<f64> {
    let of = |p: u16| -> Vec<[f32; 3]> {
        cloud
            .points
            .iter()
            .zip(&cloud.part)
            .filter(|(_, &q)| q == p)
            .map(|(x, _)| *x)
            .collect()
    };
    let (pa, pb) = (of(a), of(b));
    let mut best = f32::INFINITY;
    for x in &pa {
        for y in &pb {
            best = best.min((0..3).map(|k| (x[k] - y[k]) * (x[k] - y[k])).sum());
        }
    }
    best.is_finite().then(|| (best as f64).sqrt())
}

/// Tree edges (parent, child) that `pairs` lacks, in tree order.
pub fn missing_tree_edges(pairs: &[(u16, u16)], tree: &[(PartId, PartId)]) -> Vec<(u16, u16)> {
    tree.iter()
        .map(|(p, c)| (p.0 as u16, c.0 as u16))
        .filter(|&(p, c)| !pairs.contains(&(p.min(c), p.max(c))))
        .collect()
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
            GraphEdge {
                a,
                b,
                in_tree: parent.is_some(),
                parent,
            }
        })
        .collect();
    (edges, missing_tree_edges(pairs, tree).len())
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
                cloud.points.push([
                    c + rng.random_range(-0.2..0.2),
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.5..0.5),
                ]);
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
            assert_eq!(
                proximity_pairs(&cloud, parts, t),
                brute.into_iter().collect::<Vec<_>>(),
                "threshold {t}"
            );
        }
    }

    #[test]
    fn labels_and_violations() {
        let tree = [(PartId(0), PartId(1)), (PartId(1), PartId(2)), (PartId(0), PartId(3))];
        let (edges, missing) = label_edges(&[(0, 1), (0, 2), (1, 2)], &tree);
        assert_eq!(missing, 1);
        assert_eq!(
            edges[0],
            GraphEdge {
                a: 0,
                b: 1,
                in_tree: true,
                parent: Some(0)
            }
        );
        assert_eq!(
            edges[1],
            GraphEdge {
                a: 0,
                b: 2,
                in_tree: false,
                parent: None
            }
        );
        assert_eq!(edges[2].parent, Some(1));
    }

    // Parts on a line at x = 0, 1, 3, 3.5 (one point each) and part 4 without points. With
    // pairs {(2, 3)} only, the completion adds (0, 1) (distance 1) and (1, 2) (distance 2),
    // not (0, 2) or anything touching part 4; a connected graph comes back unchanged.
    #[test]
    fn connect_components_adds_the_closest_links() {
        let mut cloud = LabelledCloud::default();
        for (part, x) in [(0u16, 0.0f32), (1, 1.0), (2, 3.0), (3, 3.5)] {
            cloud.points.push([x, 0.0, 0.0]);
            cloud.part.push(part);
            cloud.motion.push(0);
        }
        assert_eq!(connect_components(&cloud, 5, &[(2, 3)]), vec![(0, 1), (1, 2), (2, 3)]);
        let connected = [(0, 1), (0, 2), (2, 3)];
        assert_eq!(connect_components(&cloud, 5, &connected), connected.to_vec());
    }

    // The gap between two parts' nearest points by hand, a part without points, and the tree
    // edges a graph lacks in tree order.
    #[test]
    fn missing_tree_edges_and_their_gaps() {
        let cloud = LabelledCloud {
            points: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.3, 0.4], [5.0, 0.0, 0.0]],
            part: vec![0, 0, 1, 2],
            motion: vec![0, 1, 1, 2],
        };
        assert!((part_gap_m(&cloud, 0, 1).unwrap() - 0.5).abs() < 1e-6);
        assert!((part_gap_m(&cloud, 2, 1).unwrap() - (16.0f64 + 0.09 + 0.16).sqrt()).abs() < 1e-5);
        assert_eq!(part_gap_m(&cloud, 0, 3), None);
        let tree = [(PartId(0), PartId(2)), (PartId(0), PartId(1)), (PartId(2), PartId(3))];
        assert_eq!(missing_tree_edges(&[(0, 1), (1, 2)], &tree), vec![(0, 2), (2, 3)]);
        assert_eq!(label_edges(&[(0, 1), (1, 2)], &tree).1, 2);
    }
}
