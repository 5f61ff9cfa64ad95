//! The over-complete part graph: an undirected edge between two parts whose sampled surfaces
//! come within a threshold, labelled with whether it is a tree edge and, if so, which end is
//! the parent.

use std::collections::HashMap;

use serde::Serialize;

use crate::kinematics::PartId;
use crate::scene::LabelledCloud;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct GraphEdge {
    /// Smaller part id.
    pub a: u16,
    pub b: u16,
    pub in_tree: bool,
    /// The parent end when `in_tree`.
    pub parent: Option<u16>,
}

/// Pairs `(a, b)`, `a < b`, of parts with at least one pair of points closer than
/// `threshold_m`; sorted. Exact (every point pair within the threshold is found) using a grid
/// of cells `threshold_m` wide.
pub fn proximity_pairs(cloud: &LabelledCloud, parts: usize, threshold_m: f64) -> Vec<(u16, u16)> {
    if threshold_m <= 0.0 || cloud.points.is_empty() || parts < 2 {
        return Vec::new();
    }
    let t = threshold_m as f32;
    let t2 = t * t;
    let key = |p: &[f32; 3]| [(p[0] / t).floor() as i32, (p[1] / t).floor() as i32, (p[2] / t).floor() as i32];
    // Points ordered by (cell, part) so each cell is a run of per-part runs.
    let mut order: Vec<u32> = (0..cloud.points.len() as u32).collect();
    order.sort_by_key(|&i| (key(&cloud.points[i as usize]), cloud.part[i as usize], i));
    struct Cell {
        key: [i32; 3],
        runs: Vec<(u16, usize, usize)>, // part, start, end into `order`
    }
    let mut cells: Vec<Cell> = Vec::new();
    for (pos, &i) in order.iter().enumerate() {
        let k = key(&cloud.points[i as usize]);
        let part = cloud.part[i as usize];
        match cells.last_mut() {
            Some(c) if c.key == k => match c.runs.last_mut() {
                Some(r) if r.0 == part => r.2 = pos + 1,
                _ => c.runs.push((part, pos, pos + 1)),
            },
            _ => cells.push(Cell { key: k, runs: vec![(part, pos, pos + 1)] }),
        }
    }
    let index: HashMap<[i32; 3], usize> = cells.iter().enumerate().map(|(n, c)| (c.key, n)).collect();
    let mut found = vec![false; parts * parts];
    for cell in &cells {
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let nk = [cell.key[0] + dx, cell.key[1] + dy, cell.key[2] + dz];
                    // Visit each unordered cell pair once.
                    if nk < cell.key {
                        continue;
                    }
                    let Some(&n) = index.get(&nk) else { continue };
                    for &(pa, sa, ea) in &cell.runs {
                        for &(pb, sb, eb) in &cells[n].runs {
                            if pa == pb {
                                continue;
                            }
                            let (lo, hi) = (pa.min(pb) as usize, pa.max(pb) as usize);
                            if found[lo * parts + hi] {
                                continue;
                            }
                            'outer: for &i in &order[sa..ea] {
                                let p = cloud.points[i as usize];
                                for &j in &order[sb..eb] {
                                    let q = cloud.points[j as usize];
                                    let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
                                    if d2 < t2 {
                                        found[lo * parts + hi] = true;
                                        break 'outer;
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }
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
