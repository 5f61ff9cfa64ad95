//! Maximum-weight bipartite assignment (the Hungarian method, Kuhn-Munkres with potentials,
//! O(n^3)), for matching predicted masks to ground-truth parts by IoU. Written here rather than
//! taken from a crate because the costs are floats and the matrices rectangular; the
//! implementation follows the classic shortest-augmenting-path formulation.

/// `weights[r][c]` for `rows` x `cols` (any shape). Returns, for each row, the column it is
/// assigned to (`None` when there are more rows than columns and the row is left out), such
/// that the sum of assigned weights is maximal. Non-finite weights count as 0.
pub fn max_weight_assignment(weights: &[Vec<f64>]) -> Vec<Option<usize>> {
    let rows = weights.len();
    let cols = weights.first().map_or(0, |r| r.len());
    if rows == 0 || cols == 0 {
        return vec![None; rows];
    }
    let n = rows.max(cols);
    // Minimise cost = max - weight on an n x n matrix padded with zeros weight.
    let max = weights
        .iter()
        .flatten()
        .copied()
        .filter(|w| w.is_finite())
        .fold(0.0f64, f64::max);
    let cost = |r: usize, c: usize| -> f64 {
        if r < rows && c < cols {
            let w = weights[r][c];
            max - if w.is_finite() { w } else { 0.0 }
        } else {
            max
        }
    };
    // 1-based arrays as in the textbook formulation: p[j] = row matched to column j.
    let (mut u, mut v) = (vec![0.0; n + 1], vec![0.0; n + 1]);
    let mut p = vec![0usize; n + 1];
    let mut way = vec![0usize; n + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![f64::INFINITY; n + 1];
        let mut used = vec![false; n + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0;
            for j in 1..=n {
                if !used[j] {
                    let cur = cost(i0 - 1, j - 1) - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=n {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![None; rows];
    for (j, &r) in p.iter().enumerate().take(n + 1).skip(1) {
        if r >= 1 && r <= rows && j <= cols {
            out[r - 1] = Some(j - 1);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn total(w: &[Vec<f64>], a: &[Option<usize>]) -> f64 {
        a.iter().enumerate().filter_map(|(r, c)| c.map(|c| w[r][c])).sum()
    }

    // Hand-computed: the greedy choice (row 0 takes its best, 0.9) is not optimal.
    #[test]
    fn beats_greedy_on_a_hand_example() {
        let w = vec![vec![0.9, 0.8], vec![0.85, 0.1]];
        let a = max_weight_assignment(&w);
        assert_eq!(a, vec![Some(1), Some(0)]);
        assert!((total(&w, &a) - 1.65).abs() < 1e-12);
    }

    #[test]
    fn rectangular_matrices_leave_extra_rows_or_columns_out() {
        // 3 predictions, 2 parts: the weakest prediction gets nothing.
        let w = vec![vec![0.1, 0.7], vec![0.9, 0.2], vec![0.3, 0.3]];
        assert_eq!(max_weight_assignment(&w), vec![Some(1), Some(0), None]);
        // 1 prediction, 3 parts.
        assert_eq!(max_weight_assignment(&[vec![0.2, 0.6, 0.4]]), vec![Some(1)]);
        assert_eq!(max_weight_assignment(&[]), Vec::<Option<usize>>::new());
    }

    // Against brute force over all permutations on random 5x5 and 4x6 matrices.
    #[test]
    fn matches_brute_force() {
        fn best(w: &[Vec<f64>], r: usize, used: &mut Vec<bool>) -> f64 {
            if r == w.len() {
                return 0.0;
            }
            let mut b = best(w, r + 1, used); // row r unassigned
            for c in 0..used.len() {
                if !used[c] {
                    used[c] = true;
                    b = b.max(w[r][c] + best(w, r + 1, used));
                    used[c] = false;
                }
            }
            b
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        for (rows, cols) in [(5, 5), (4, 6), (6, 3)] {
            for _ in 0..30 {
                let w: Vec<Vec<f64>> = (0..rows)
                    .map(|_| (0..cols).map(|_| rng.random::<f64>()).collect())
                    .collect();
                let a = max_weight_assignment(&w);
                let mut seen = std::collections::HashSet::new();
                assert!(a.iter().flatten().all(|c| seen.insert(*c)), "a column used twice");
                let expect = best(&w, 0, &mut vec![false; cols]);
                assert!((total(&w, &a) - expect).abs() < 1e-9, "{} vs {expect}", total(&w, &a));
            }
        }
    }
}
