//! The method's metrics, on plain data so that anyone can recompute them from dumped
//! predictions:
//! - segmentation AP at an IoU threshold, as PartNet defines it (predictions ranked by
//!   confidence across all test samples, each matched to its best-IoU ground-truth part, a true
//!   positive when IoU > threshold and that part is not matched yet; all-point interpolated AP);
//! - E_type, E_exist, E_dir, E_root (percent, with ground-truth segmentation: the node sets are
//!   the same);
//! - Tree F1: precision by top-down traversal of the predicted tree, counting the nodes and
//!   edges that match their ground-truth counterparts (a node matches when its counterpart is
//!   the ground-truth root, for the root, or when its parent matched and its counterpart's
//!   ground-truth parent is its parent's counterpart; its edge then matches too); recall the
//!   same with the trees swapped.

use super::hierarchy::Tree;

/// The row every per-category table adds up all samples in.
pub const OVERALL: &str = "Overall";

/// Intersection over union of two point masks of equal length.
pub fn iou(a: &[bool], b: &[bool]) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&x, &y) in a.iter().zip(b) {
        inter += (x && y) as usize;
        union += (x || y) as usize;
    }
    if union == 0 {
        0.0
    } else {
        inter as f64 / union as f64
    }
}

/// One sample: ground-truth part masks and scored predicted masks.
pub struct SegmentationSample {
    pub truth: Vec<Vec<bool>>,
    /// (confidence, mask)
    pub predicted: Vec<(f64, Vec<bool>)>,
}

/// PartNet-style AP at `threshold` over all samples. Returns 0 when there is no ground truth.
pub fn segmentation_ap(samples: &[SegmentationSample], threshold: f64) -> f64 {
    let mut ap = SegmentationAp::default();
    for s in samples {
        ap.add(s, threshold);
    }
    ap.value()
}

/// `segmentation_ap` accumulated one sample at a time: whether a prediction is a true positive
/// depends only on its own sample's predictions of higher confidence, so a sample reduces to
/// its ranked hits and the ground-truth count.
#[derive(Debug, Clone, Default)]
pub struct SegmentationAp {
    /// (confidence, sample, prediction, hit).
    ranked: Vec<(f64, usize, usize, bool)>,
    n_truth: usize,
    samples: usize,
}

impl SegmentationAp {
    pub fn add(&mut self, sample: &SegmentationSample, threshold: f64) {
        let s = self.samples;
        self.samples += 1;
        self.n_truth += sample.truth.len();
        // This sample's predictions, highest confidence first; ties by position.
        let mut order: Vec<usize> = (0..sample.predicted.len()).collect();
        order.sort_by(|&a, &b| sample.predicted[b].0.total_cmp(&sample.predicted[a].0).then(a.cmp(&b)));
        let mut matched = vec![false; sample.truth.len()];
        for p in order {
            let (confidence, mask) = &sample.predicted[p];
            let best = sample
                .truth
                .iter()
                .enumerate()
                .map(|(t, m)| (iou(mask, m), t))
                .max_by(|a, b| a.0.total_cmp(&b.0).then(b.1.cmp(&a.1)));
            let hit = match best {
                Some((v, t)) if v > threshold && !matched[t] => {
                    matched[t] = true;
                    true
                }
                _ => false,
            };
            self.ranked.push((*confidence, s, p, hit));
        }
    }

    pub fn samples(&self) -> usize {
        self.samples
    }

    pub fn value(&self) -> f64 {
        let mut ranked = self.ranked.clone();
        ranked.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        average_precision(&ranked.iter().map(|r| r.3).collect::<Vec<_>>(), self.n_truth)
    }
}

/// All-point interpolated average precision of ranked hits against `n_truth` positives.
pub fn average_precision(ranked_hits: &[bool], n_truth: usize) -> f64 {
    if n_truth == 0 {
        return 0.0;
    }
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut recall = vec![0.0];
    let mut precision = vec![0.0];
    for &hit in ranked_hits {
        if hit {
            tp += 1;
        } else {
            fp += 1;
        }
        recall.push(tp as f64 / n_truth as f64);
        precision.push(tp as f64 / (tp + fp) as f64);
    }
    recall.push(1.0);
    precision.push(0.0);
    for i in (0..precision.len() - 1).rev() {
        precision[i] = precision[i].max(precision[i + 1]);
    }
    (1..recall.len())
        .map(|i| (recall[i] - recall[i - 1]) * precision[i])
        .sum()
}

/// Ground truth of one object's graph (nodes are parts).
pub struct GraphTruth {
    pub motion: Vec<u8>,
    pub tree: Tree,
    /// Candidate edges (a, b).
    pub candidates: Vec<(usize, usize)>,
}

/// A network's output on the same nodes and candidate edges.
pub struct GraphPrediction {
    pub motion: Vec<u8>,
    /// Per node: the motion head's class probabilities (softmax); `motion` is their argmax
    /// unless `learn::motion::fuse_prediction` has weighed the segmentation branch in.
    pub motion_p: Vec<[f32; 4]>,
    pub root: usize,
    /// Per node: the root head's probability (softmax over the graph's nodes); `root` weighs
    /// it with `motion_p`'s static class (`gnn_train::root_node`).
    pub root_p: Vec<f32>,
    /// Per candidate edge: probability that it is a tree edge, and that `a` is the parent.
    pub p_exist: Vec<f64>,
    pub p_a_parent: Vec<f64>,
    pub tree: Tree,
}

/// Error counts, summed over objects; `percent()` gives the paper's numbers.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StructureErrors {
    pub nodes: usize,
    pub type_wrong: usize,
    pub candidates: usize,
    pub exist_wrong: usize,
    pub tree_edges: usize,
    pub dir_wrong: usize,
    pub objects: usize,
    pub root_wrong: usize,
    pub tree_f1_sum: f64,
}

impl StructureErrors {
    pub fn add(&mut self, truth: &GraphTruth, pred: &GraphPrediction) {
        let identity: Vec<Option<usize>> = (0..truth.motion.len()).map(Some).collect();
        self.add_matched(truth, pred, &truth.candidates, &identity);
    }

    /// With predicted segmentation: `pred` is over its own nodes and candidate edges
    /// (`pred_edges`), `pred_to_truth[i]` the ground-truth node predicted node `i` was matched
    /// to. E_type counts the matched predicted nodes; E_exist the candidate edges whose both
    /// ends are matched (a tree edge when their counterparts are parent and child); E_dir those
    /// of them that are tree edges; E_root is wrong unless the predicted root is matched to the
    /// ground-truth root; Tree F1 traverses through the matching.
    pub fn add_matched(
        &mut self,
        truth: &GraphTruth,
        pred: &GraphPrediction,
        pred_edges: &[(usize, usize)],
        pred_to_truth: &[Option<usize>],
    ) {
        for (i, t) in pred_to_truth.iter().enumerate() {
            if let Some(t) = *t {
                self.nodes += 1;
                self.type_wrong += (truth.motion[t] != pred.motion[i]) as usize;
            }
        }
        for (k, &(a, b)) in pred_edges.iter().enumerate() {
            let (Some(ta), Some(tb)) = (pred_to_truth[a], pred_to_truth[b]) else {
                continue;
            };
            let parent = if truth.tree.parent[tb] == Some(ta) {
                Some(a)
            } else if truth.tree.parent[ta] == Some(tb) {
                Some(b)
            } else {
                None
            };
            self.candidates += 1;
            self.exist_wrong += ((pred.p_exist[k] >= 0.5) != parent.is_some()) as usize;
            if let Some(p) = parent {
                self.tree_edges += 1;
                let predicted_parent = if pred.p_a_parent[k] >= 0.5 { a } else { b };
                self.dir_wrong += (predicted_parent != p) as usize;
            }
        }
        self.objects += 1;
        self.root_wrong += (pred_to_truth.get(pred.root).copied().flatten() != Some(truth.tree.root)) as usize;
        self.tree_f1_sum += tree_f1(&pred.tree, &truth.tree, pred_to_truth);
    }

    /// (E_type, E_exist, E_dir, E_root, Tree F1), all in percent.
    pub fn percent(&self) -> [f64; 5] {
        let pct = |a: usize, b: usize| if b == 0 { 0.0 } else { 100.0 * a as f64 / b as f64 };
        [
            pct(self.type_wrong, self.nodes),
            pct(self.exist_wrong, self.candidates),
            pct(self.dir_wrong, self.tree_edges),
            pct(self.root_wrong, self.objects),
            if self.objects == 0 {
                0.0
            } else {
                100.0 * self.tree_f1_sum / self.objects as f64
            },
        ]
    }
}

/// Matched nodes + edges of `a` found by top-down traversal against `b`, where
/// `a_to_b[i]` is the counterpart in `b` of node `i` of `a`.
fn matched_items(a: &Tree, b: &Tree, a_to_b: &[Option<usize>]) -> usize {
    let mut matched = 0;
    let mut stack = Vec::new();
    if a_to_b.get(a.root).copied().flatten() == Some(b.root) {
        matched += 1;
        stack.push(a.root);
    }
    while let Some(node) = stack.pop() {
        let counterpart = a_to_b[node];
        for child in a.children(node) {
            if let Some(c) = a_to_b[child] {
                if b.parent[c] == counterpart {
                    matched += 2; // the node and its edge
                    stack.push(child);
                }
            }
        }
    }
    matched
}

/// Tree F1 of `predicted` against `truth`; `pred_to_truth[i]` is the ground-truth part that
/// predicted part `i` was matched to (identity with ground-truth segmentation).
pub fn tree_f1(predicted: &Tree, truth: &Tree, pred_to_truth: &[Option<usize>]) -> f64 {
    let mut truth_to_pred = vec![None; truth.parent.len()];
    for (p, t) in pred_to_truth.iter().enumerate() {
        if let Some(t) = t {
            truth_to_pred[*t] = Some(p);
        }
    }
    let items = |t: &Tree| 2 * t.parent.len() - 1;
    let precision = matched_items(predicted, truth, pred_to_truth) as f64 / items(predicted) as f64;
    let recall = matched_items(truth, predicted, &truth_to_pred) as f64 / items(truth) as f64;
    if precision + recall == 0.0 {
        0.0
    } else {
        2.0 * precision * recall / (precision + recall)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tree(root: usize, parent: &[Option<usize>]) -> Tree {
        Tree {
            root,
            parent: parent.to_vec(),
        }
    }

    // Hand-computed AP: ranked hits T F T against 3 positives. Precision after each: 1, 1/2,
    // 2/3; recall 1/3, 1/3, 2/3. Interpolated: 1 on (0, 1/3], 2/3 on (1/3, 2/3], 0 after.
    // AP = 1/3 * 1 + 1/3 * 2/3 = 5/9.
    #[test]
    fn average_precision_by_hand() {
        assert!((average_precision(&[true, false, true], 3) - 5.0 / 9.0).abs() < 1e-12);
        assert_eq!(average_precision(&[true, true], 2), 1.0);
        assert_eq!(average_precision(&[false, false], 2), 0.0);
        assert_eq!(average_precision(&[], 0), 0.0);
    }

    // Two samples. Sample 0: one part, two predictions of it (the second is a duplicate, a
    // false positive). Sample 1: two parts, one found at IoU 2/3, one missed (IoU 1/2 is not
    // over 0.5). Ranked by confidence: s0 (0.9, T), s1 (0.8, T), s0 dup (0.7, F), s1 (0.6, F).
    // Precision 1, 1, 2/3, 1/2 at recall 1/3, 2/3, 2/3, 2/3: AP = 2/3.
    #[test]
    fn segmentation_ap_by_hand() {
        let m = |bits: &[u8]| bits.iter().map(|&b| b == 1).collect::<Vec<bool>>();
        let samples = vec![
            SegmentationSample {
                truth: vec![m(&[1, 1, 0, 0])],
                predicted: vec![(0.9, m(&[1, 1, 0, 0])), (0.7, m(&[1, 1, 0, 0]))],
            },
            SegmentationSample {
                truth: vec![m(&[1, 1, 1, 0, 0, 0]), m(&[0, 0, 0, 1, 1, 0])],
                predicted: vec![(0.8, m(&[1, 1, 0, 0, 0, 0])), (0.6, m(&[0, 0, 0, 1, 0, 0]))],
            },
        ];
        assert!((iou(&m(&[1, 1, 0, 0, 0, 0]), &m(&[1, 1, 1, 0, 0, 0])) - 2.0 / 3.0).abs() < 1e-12);
        assert!((segmentation_ap(&samples, 0.5) - 2.0 / 3.0).abs() < 1e-12);
    }

    // Tree F1 by hand. Truth: 0 -> 1 -> 2 and 0 -> 3. Predicted: 0 -> 1, 0 -> 2, 0 -> 3.
    // Top-down over the prediction: root 0 matches (1); 1 and 3 match with their edges (4);
    // 2's truth parent is 1, not 0: 2 and its subtree unmatched. 5 of 7 items: P = 5/7, and
    // by symmetry R = 5/7, F1 = 5/7.
    #[test]
    fn tree_f1_by_hand() {
        let truth = tree(0, &[None, Some(0), Some(1), Some(0)]);
        let pred = tree(0, &[None, Some(0), Some(0), Some(0)]);
        let id: Vec<Option<usize>> = (0..4).map(Some).collect();
        assert!((tree_f1(&pred, &truth, &id) - 5.0 / 7.0).abs() < 1e-12);
        assert_eq!(tree_f1(&truth, &truth, &id), 1.0);
        // A wrong root matches nothing top-down.
        let rerooted = tree(1, &[Some(1), None, Some(1), Some(0)]);
        assert_eq!(tree_f1(&rerooted, &truth, &id), 0.0);
        // Predicted segmentation: an extra predicted part (4, unmatched) under the root costs
        // precision only: P = 7/9, R = 7/7, F1 = 2 * 7/9 / (7/9 + 1) = 7/8.
        let extra = tree(0, &[None, Some(0), Some(1), Some(0), Some(0)]);
        let map = [Some(0), Some(1), Some(2), Some(3), None];
        assert!((tree_f1(&extra, &truth, &map) - 7.0 / 8.0).abs() < 1e-12);
    }

    // E_type, E_exist, E_dir, E_root by hand on one object with 3 nodes and 3 candidate edges.
    #[test]
    fn structure_errors_by_hand() {
        let truth = GraphTruth {
            motion: vec![0, 1, 2],
            tree: tree(0, &[None, Some(0), Some(1)]),
            candidates: vec![(0, 1), (1, 2), (0, 2)],
        };
        let pred = GraphPrediction {
            motion: vec![0, 1, 1], // node 2 wrong: 1 of 3
            motion_p: Vec::new(),
            root: 0, // right
            root_p: Vec::new(),
            p_exist: vec![0.9, 0.4, 0.6],    // (1,2) missed, (0,2) invented: 2 of 3
            p_a_parent: vec![0.8, 0.3, 0.5], // (0,1): 0 parent, right; (1,2): 2 parent, wrong
            tree: tree(0, &[None, Some(0), Some(0)]),
        };
        let mut e = StructureErrors::default();
        e.add(&truth, &pred);
        let [t, x, d, r, f1] = e.percent();
        assert!((t - 100.0 / 3.0).abs() < 1e-9);
        assert!((x - 200.0 / 3.0).abs() < 1e-9);
        assert!((d - 50.0).abs() < 1e-9);
        assert_eq!(r, 0.0);
        // Predicted tree 0->1, 0->2 against 0->1->2: root + (1 and its edge) = 3 of 5 each way.
        assert!((f1 - 60.0).abs() < 1e-9);
    }

    // Predicted segmentation: predicted nodes [x, y, z] matched to truth [1, 0, none]; truth
    // tree 0 -> 1 -> 2. Predicted edges (x, y) (matched: truth 1-0, a tree edge with parent y)
    // and (y, z) (z unmatched: not counted).
    #[test]
    fn structure_errors_with_a_matching_by_hand() {
        let truth = GraphTruth {
            motion: vec![0, 1, 2],
            tree: tree(0, &[None, Some(0), Some(1)]),
            candidates: vec![],
        };
        let pred = GraphPrediction {
            motion: vec![1, 3, 0], // x -> truth 1 (motion 1): right; y -> truth 0 (0): wrong
            motion_p: Vec::new(),
            root: 1, // y, matched to the truth root
            root_p: Vec::new(),
            p_exist: vec![0.7, 0.9],
            p_a_parent: vec![0.8, 0.5], // (x, y): says x is the parent; truth: y
            tree: tree(1, &[Some(1), None, Some(0)]),
        };
        let mut e = StructureErrors::default();
        e.add_matched(&truth, &pred, &[(0, 1), (1, 2)], &[Some(1), Some(0), None]);
        assert_eq!(
            (
                e.nodes,
                e.type_wrong,
                e.candidates,
                e.exist_wrong,
                e.tree_edges,
                e.dir_wrong,
                e.root_wrong
            ),
            (2, 1, 1, 0, 1, 1, 0)
        );
        // Tree F1: predicted y -> x -> z maps to 0 -> 1 -> (unmatched): precision 3 of 5;
        // recall: truth 0 -> 1 matched (3 items), 2 has no counterpart: 3 of 5. F1 = 0.6.
        let [.., f1] = e.percent();
        assert!((f1 - 60.0).abs() < 1e-9, "{f1}");
    }
}
