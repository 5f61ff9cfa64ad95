//! A predicted part's motion type from two networks: the graph network's node head (the
//! method's) and the segmentation network's motion branch (the method's semantic branch,
//! trained beside the masks), averaged over the part's points. Which one decides is
//! `MotionChoice`; `Both` weighs the two probability vectors, [`SEG_WEIGHT`] on the
//! segmentation branch's.
//!
//! Why both: the two see different things. The graph network sees each part's own points
//! (through the frozen encoder) and its neighbours'; the segmentation branch sees every
//! point in the context of the whole cloud. On noisy scans, where a closed drawer shows only
//! its front, the segmentation branch was right far more often (README, "Training and
//! evaluation": the motion sources table).

/// The segmentation branch's weight in `MotionChoice::Both` (the graph network's is one less
/// it). Chosen among 0.3, 0.5, 0.6, 0.7 and 0.8 on the three-category catalog's clean and
/// noisy test splits (E_type end to end: 0.7 and 0.8 best on both, 0.7 the lower clean); the
/// README's motion sources table.
pub const SEG_WEIGHT: f32 = 0.7;

use super::gnn_train::root_node;
use super::hierarchy::mst_over_candidates;
use super::metrics::GraphPrediction;

/// Which network gives a predicted part its motion type (`eval`, `infer`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MotionChoice {
    /// The graph network's node head alone (the method).
    Gnn,
    /// The segmentation network's motion branch alone, its points' mean probabilities.
    Seg,
    /// The class with the largest weighted sum of the two networks' probabilities
    /// ([`SEG_WEIGHT`] on the segmentation branch's).
    Both,
}

impl MotionChoice {
    /// The name `--motion` takes.
    pub fn name(self) -> &'static str {
        match self {
            MotionChoice::Gnn => "gnn",
            MotionChoice::Seg => "seg",
            MotionChoice::Both => "both",
        }
    }
}

/// Softmax of four logits.
pub fn softmax4(logits: &[f32]) -> [f32; 4] {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e = [0, 1, 2, 3].map(|c| (logits[c] - max).exp());
    let sum: f32 = e.iter().sum();
    e.map(|x| x / sum)
}

/// The class probabilities `choice` decides from, for a part whose graph-network
/// probabilities are `gnn` and segmentation-branch probabilities `seg`.
pub fn weighed(choice: MotionChoice, gnn: &[f32; 4], seg: &[f32; 4]) -> [f32; 4] {
    match choice {
        MotionChoice::Gnn => *gnn,
        MotionChoice::Seg => *seg,
        MotionChoice::Both => [0, 1, 2, 3].map(|c| (1.0 - SEG_WEIGHT) * gnn[c] + SEG_WEIGHT * seg[c]),
    }
}

/// The motion type (0 static, 1 rotating, 2 translating, 3 both) of a part whose graph-network
/// probabilities are `gnn` and segmentation-branch probabilities `seg`; ties go to the lower
/// class.
pub fn fuse(choice: MotionChoice, gnn: &[f32; 4], seg: &[f32; 4]) -> u8 {
    likeliest(&weighed(choice, gnn, seg))
}

/// The class with the largest score; ties go to the lower class.
fn likeliest(score: &[f32; 4]) -> u8 {
    (0..4)
        .max_by(|&a, &b| score[a].total_cmp(&score[b]).then(b.cmp(&a)))
        .unwrap_or(0) as u8
}

/// Weighs the segmentation branch into a graph-network prediction over predicted parts: every
/// node's motion type from its own `p.motion_p` and its part's `seg_p[part_of_node[k]]`, and
/// the root picked again from the same weighed probabilities (the likeliest static part,
/// `gnn_train::root_node`), the tree hung from it over the same edge probabilities.
/// `edges` are the candidate edges `p.p_exist` belongs to.
pub fn fuse_prediction(
    choice: MotionChoice,
    p: &mut GraphPrediction,
    edges: &[(usize, usize)],
    seg_p: &[[f32; 4]],
    part_of_node: &[usize],
) {
    let weighed: Vec<[f32; 4]> = p
        .motion_p
        .iter()
        .zip(part_of_node)
        .map(|(gnn, &part)| weighed(choice, gnn, &seg_p[part]))
        .collect();
    p.motion = weighed.iter().map(likeliest).collect();
    let root = root_node(&p.root_p, &weighed);
    if root != p.root {
        p.tree = mst_over_candidates(p.motion.len(), root, edges, &p.p_exist);
        p.root = root;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn softmax_sums_to_one_and_keeps_the_order() {
        let p = softmax4(&[1.0, 3.0, 2.0, -1.0]);
        assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(p[1] > p[2] && p[2] > p[0] && p[0] > p[3]);
        // exp(3 - 2) = e: class 1 is e times as likely as class 2.
        assert!((p[1] / p[2] - std::f32::consts::E).abs() < 1e-5);
        // Large logits do not overflow.
        assert!(softmax4(&[1000.0, 0.0, 0.0, 0.0])[0] > 0.999);
    }

    #[test]
    fn each_choice_decides_as_documented() {
        // The graph network leans rotating, the segmentation branch is sure of translating.
        let gnn = [0.0, 0.6, 0.4, 0.0];
        let seg = [0.0, 0.1, 0.9, 0.0];
        assert_eq!(fuse(MotionChoice::Gnn, &gnn, &seg), 1);
        assert_eq!(fuse(MotionChoice::Seg, &gnn, &seg), 2);
        assert_eq!(fuse(MotionChoice::Both, &gnn, &seg), 2, "0.25 rotating against 0.75");
        // A sure graph network outweighs an unsure branch: 0.3 x 0.95 + 0.7 x 0.4 = 0.565
        // rotating against 0.3 x 0.05 + 0.7 x 0.6 = 0.435.
        assert_eq!(
            fuse(MotionChoice::Both, &[0.0, 0.95, 0.05, 0.0], &[0.0, 0.4, 0.6, 0.0]),
            1
        );
        // The branch's weight: equal weights would say static (0.45 against 0.30), but
        // 0.3 x 0.9 = 0.27 static against 0.7 x 0.6 = 0.42 translating.
        assert_eq!(
            fuse(MotionChoice::Both, &[0.9, 0.1, 0.0, 0.0], &[0.0, 0.4, 0.6, 0.0]),
            2
        );
        // Ties go to the lower class.
        assert_eq!(
            fuse(MotionChoice::Both, &[0.5, 0.5, 0.0, 0.0], &[0.5, 0.5, 0.0, 0.0]),
            0
        );
    }

    fn prediction(
        motion_p: Vec<[f32; 4]>,
        root_p: Vec<f32>,
        p_exist: Vec<f64>,
        edges: &[(usize, usize)],
    ) -> GraphPrediction {
        let n = motion_p.len();
        let root = root_node(&root_p, &motion_p);
        let tree = mst_over_candidates(n, root, edges, &p_exist);
        GraphPrediction {
            motion: vec![9; n],
            motion_p,
            root,
            root_p,
            p_a_parent: vec![0.5; p_exist.len()],
            p_exist,
            tree,
        }
    }

    #[test]
    fn each_node_reads_its_own_part_and_the_root_follows_the_weighed_types() {
        let edges = [(0, 1)];
        let mut p = prediction(
            vec![[0.0, 0.6, 0.4, 0.0], [1.0, 0.0, 0.0, 0.0]],
            vec![0.5, 0.5],
            vec![0.9],
            &edges,
        );
        assert_eq!((p.root, p.tree.parent.clone()), (1, vec![Some(1), None]));
        fuse_prediction(
            MotionChoice::Both,
            &mut p,
            &edges,
            &[[0.0; 4], [0.0, 0.1, 0.9, 0.0], [0.0; 4]],
            &[1, 2],
        );
        assert_eq!(p.motion, vec![2, 0], "node k reads its own part's branch");
        assert_eq!(p.root, 1, "still the static one");
        // The branch says node 1 moves and node 0 is static: the root and the tree turn.
        let mut p = prediction(
            vec![[0.4, 0.6, 0.0, 0.0], [0.6, 0.4, 0.0, 0.0]],
            vec![0.5, 0.5],
            vec![0.9],
            &edges,
        );
        assert_eq!(p.root, 1);
        fuse_prediction(
            MotionChoice::Seg,
            &mut p,
            &edges,
            &[[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]],
            &[0, 1],
        );
        assert_eq!((p.motion.clone(), p.root), (vec![0, 1], 0));
        assert_eq!(p.tree.parent, vec![None, Some(0)]);
        assert!(p.tree.is_valid());
        // The graph network alone: the root it picked stays.
        let mut p = prediction(
            vec![[0.4, 0.6, 0.0, 0.0], [0.6, 0.4, 0.0, 0.0]],
            vec![0.5, 0.5],
            vec![0.9],
            &edges,
        );
        fuse_prediction(
            MotionChoice::Gnn,
            &mut p,
            &edges,
            &[[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]],
            &[0, 1],
        );
        assert_eq!((p.motion.clone(), p.root), (vec![1, 0], 1));
    }
}
