//! From edge probabilities to a kinematic tree: a minimum spanning tree (Prim) grown from the
//! predicted root over weights -ln p_exist, edges oriented away from the root, as the method
//! (after RigNet) does. Always a valid tree over all parts, whatever the candidate graph.

/// A rooted tree over `parent.len()` nodes.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Tree {
    pub root: usize,
    /// Parent of each node; `None` only for the root.
    pub parent: Vec<Option<usize>>,
}

impl Tree {
    /// (parent, child) edges, sorted by child.
    pub fn edges(&self) -> Vec<(usize, usize)> {
        self.parent
            .iter()
            .enumerate()
            .filter_map(|(c, p)| p.map(|p| (p, c)))
            .collect()
    }

    pub fn children(&self, node: usize) -> impl Iterator<Item = usize> + '_ {
        self.parent
            .iter()
            .enumerate()
            .filter(move |(_, p)| **p == Some(node))
            .map(|(c, _)| c)
    }

    /// True when every node reaches the root by parent links without a cycle.
    pub fn is_valid(&self) -> bool {
        let n = self.parent.len();
        if self.root >= n || self.parent[self.root].is_some() {
            return false;
        }
        (0..n).all(|start| {
            let mut node = start;
            for _ in 0..=n {
                match self.parent[node] {
                    None => return node == self.root,
                    Some(p) if p < n => node = p,
                    Some(_) => return false,
                }
            }
            false
        })
    }
}

/// Probabilities are clamped into [P_MIN, 1] before -ln, so that an edge the network is sure
/// of costs 0 and no weight is infinite. Pairs that are not candidate edges count as P_MIN:
/// they are used only when the candidate graph leaves a part unreachable.
pub const P_MIN: f64 = 1e-6;

/// [`mst_hierarchy`] over candidate `edges` whose existence probabilities are `p_exist` (one
/// per edge, in order), as the graph network gives them.
pub fn mst_over_candidates(n: usize, root: usize, edges: &[(usize, usize)], p_exist: &[f64]) -> Tree {
    let weighted: Vec<(usize, usize, f64)> = edges.iter().zip(p_exist).map(|(&(a, b), &p)| (a, b, p)).collect();
    mst_hierarchy(n, root, &weighted)
}

/// Prim's algorithm from `root` over `n` nodes. `edges` are undirected candidates
/// `(a, b, p_exist)`; a pair given twice keeps its larger probability. Ties are broken by the
/// smaller (parent, child) index pair, so the result is deterministic.
pub fn mst_hierarchy(n: usize, root: usize, edges: &[(usize, usize, f64)]) -> Tree {
    assert!(root < n, "root {root} out of {n} nodes");
    let fallback = -P_MIN.ln();
    let mut weight = vec![vec![fallback; n]; n];
    for &(a, b, p) in edges {
        if a == b || a >= n || b >= n {
            continue;
        }
        let p = if p.is_nan() { P_MIN } else { p.clamp(P_MIN, 1.0) };
        let w = -p.ln();
        if w < weight[a][b] {
            weight[a][b] = w;
            weight[b][a] = w;
        }
    }
    let mut in_tree = vec![false; n];
    let mut parent = vec![None; n];
    // best[c] = (weight, parent) of the cheapest known link from the tree to c.
    let mut best: Vec<(f64, usize)> = vec![(f64::INFINITY, usize::MAX); n];
    in_tree[root] = true;
    for c in 0..n {
        if c != root {
            best[c] = (weight[root][c], root);
        }
    }
    for _ in 1..n {
        let mut pick: Option<usize> = None;
        for c in 0..n {
            if in_tree[c] {
                continue;
            }
            pick = match pick {
                None => Some(c),
                Some(q) => {
                    let (wc, pc) = best[c];
                    let (wq, pq) = best[q];
                    if wc < wq || (wc == wq && (pc, c) < (pq, q)) {
                        Some(c)
                    } else {
                        Some(q)
                    }
                }
            };
        }
        let c = pick.expect("a node remains");
        in_tree[c] = true;
        parent[c] = Some(best[c].1);
        for d in 0..n {
            if !in_tree[d] {
                let w = weight[c][d];
                if w < best[d].0 || (w == best[d].0 && c < best[d].1) {
                    best[d] = (w, c);
                }
            }
        }
    }
    Tree { root, parent }
}

#[cfg(test)]
mod tests {
    use super::*;

    // A chain 0-1-2 with a weak shortcut 0-2: the MST keeps the two likely edges.
    #[test]
    fn keeps_the_most_likely_edges_and_orients_them_from_the_root() {
        let t = mst_hierarchy(3, 0, &[(0, 1, 0.9), (1, 2, 0.8), (0, 2, 0.1)]);
        assert_eq!(t.parent, vec![None, Some(0), Some(1)]);
        // Rooted at 2 instead, the same undirected tree points the other way.
        let t = mst_hierarchy(3, 2, &[(0, 1, 0.9), (1, 2, 0.8), (0, 2, 0.1)]);
        assert_eq!(t.parent, vec![Some(1), Some(2), None]);
        assert!(t.is_valid());
    }

    // Certain edges (p = 1, weight 0) are kept; p = 0 and NaN are clamped, never infinite.
    #[test]
    fn certain_edges_are_kept_and_zero_probabilities_are_finite() {
        let t = mst_hierarchy(4, 0, &[(0, 1, 1.0), (1, 2, 1.0), (2, 3, 0.0), (0, 3, f64::NAN)]);
        assert!(t.is_valid());
        assert_eq!(t.parent[1], Some(0));
        assert_eq!(t.parent[2], Some(1));
        // 3 hangs off the tree by a P_MIN-weight link; ties go to the smallest parent index.
        assert_eq!(t.parent[3], Some(0));
    }

    // Ties: two equally likely parents; the smaller index wins, every time.
    #[test]
    fn ties_are_broken_by_index() {
        let edges = [(0, 1, 0.5), (0, 2, 0.5), (1, 3, 0.7), (2, 3, 0.7)];
        let t = mst_hierarchy(4, 0, &edges);
        // 1 is taken first (tie with 2, smaller index), so 3 hangs off 1 and 2 off 3; taking 2
        // first would have given the mirror image [None, 3, 0, 2].
        assert_eq!(t.parent, vec![None, Some(0), Some(3), Some(1)]);
        let mut reversed = edges;
        reversed.reverse();
        assert_eq!(mst_hierarchy(4, 0, &reversed), t);
    }

    // A disconnected candidate graph still yields a tree over all parts: the unreachable
    // component {3, 4} is attached by its cheapest fallback link and keeps its own edge.
    #[test]
    fn disconnected_candidate_graphs_give_a_valid_tree() {
        let t = mst_hierarchy(5, 1, &[(0, 1, 0.9), (1, 2, 0.9), (3, 4, 0.95)]);
        assert!(t.is_valid());
        assert_eq!(t.root, 1);
        assert_eq!(t.parent[0], Some(1));
        assert_eq!(t.parent[2], Some(1));
        let edges = t.edges();
        assert!(edges.contains(&(3, 4)) || edges.contains(&(4, 3)), "{edges:?}");
        assert_eq!(edges.len(), 4);
        // A single node is a tree on its own.
        assert_eq!(
            mst_hierarchy(1, 0, &[]),
            Tree {
                root: 0,
                parent: vec![None]
            }
        );
    }
}
