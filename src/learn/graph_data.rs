//! From a stored sample to the graph network's input with ground-truth segmentation: one node
//! per part that has points, its points centred and scaled (PointNet input) with the part's
//! centroid and extent, the candidate edges of the over-complete graph with their labels, and
//! the ground-truth tree over the nodes.
//!
//! Parts without points (unseen in every view of a noisy scan) get no node; their children
//! hang from their nearest ancestor that has one, so the tree stays a tree over the nodes.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::hierarchy::Tree;
use crate::shard::reader::StoredSample;

/// One part's input to the node encoder.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeInput {
    /// Part id in the sample (`/cloud` instance).
    pub part: u16,
    /// `points_per_part` points, centred on the part's centroid and scaled into the unit ball.
    pub points: Vec<[f32; 3]>,
    /// Centroid (object frame, m) and bounding-box extent (m) of the part's points.
    pub centroid: [f32; 3],
    pub extent: [f32; 3],
}

#[derive(Debug, Clone, PartialEq)]
pub struct GraphExample {
    pub object_id: String,
    pub pose_index: u32,
    pub category: String,
    /// "clean" or "noisy".
    pub data_type: String,
    pub nodes: Vec<NodeInput>,
    /// Candidate edges between node indices.
    pub edges: Vec<(usize, usize)>,
    /// Per edge: is it a tree edge, and is its first node the parent.
    pub edge_in_tree: Vec<bool>,
    pub edge_first_is_parent: Vec<bool>,
    /// Per node: motion type (0 static, 1 rotating, 2 translating, 3 both).
    pub motion: Vec<u8>,
    pub tree: Tree,
}

/// One node per label that has points (in label order): its points drawn with replacement
/// (seeded), centred and scaled into the unit ball, with centroid and extent. Also returns the
/// node of each label (`None` for labels without points).
pub fn nodes_from_cloud(
    points: &[[f32; 3]],
    labels: &[u16],
    parts: usize,
    points_per_part: usize,
    seed: u64,
) -> (Vec<NodeInput>, Vec<Option<usize>>) {
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); parts];
    for (i, &p) in labels.iter().enumerate() {
        if (p as usize) < parts {
            members[p as usize].push(i);
        }
    }
    let node_of: Vec<Option<usize>> = {
        let mut next = 0;
        members
            .iter()
            .map(|m| {
                if m.is_empty() {
                    None
                } else {
                    next += 1;
                    Some(next - 1)
                }
            })
            .collect()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut nodes = Vec::new();
    for (p, m) in members.iter().enumerate() {
        if m.is_empty() {
            continue;
        }
        let pts: Vec<[f32; 3]> = m.iter().map(|&i| points[i]).collect();
        let (mut lo, mut hi, mut sum) = ([f32::MAX; 3], [f32::MIN; 3], [0f64; 3]);
        for q in &pts {
            for k in 0..3 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
                sum[k] += q[k] as f64;
            }
        }
        let centroid = sum.map(|s| (s / pts.len() as f64) as f32);
        let radius = pts
            .iter()
            .map(|q| {
                ((q[0] - centroid[0]).powi(2) + (q[1] - centroid[1]).powi(2) + (q[2] - centroid[2]).powi(2)).sqrt()
            })
            .fold(0f32, f32::max)
            .max(1e-9);
        let points = (0..points_per_part)
            .map(|_| {
                let q = pts[rng.random_range(0..pts.len())];
                [
                    (q[0] - centroid[0]) / radius,
                    (q[1] - centroid[1]) / radius,
                    (q[2] - centroid[2]) / radius,
                ]
            })
            .collect();
        nodes.push(NodeInput {
            part: p as u16,
            points,
            centroid,
            extent: [0, 1, 2].map(|k| hi[k] - lo[k]),
        });
    }
    (nodes, node_of)
}

/// `points` rotated about the z (up) axis by `angle` radians (counter-clockwise seen from +z,
/// the sense of the graph network's layout augmentation).
pub fn rotated_about_z(points: &[[f32; 3]], angle: f32) -> Vec<[f32; 3]> {
    let (sin, cos) = angle.sin_cos();
    points
        .iter()
        .map(|p| [cos * p[0] - sin * p[1], sin * p[0] + cos * p[1], p[2]])
        .collect()
}

/// Builds the example; points are drawn per part with replacement, seeded by `seed`.
pub fn graph_example(sample: &StoredSample, points_per_part: usize, seed: u64) -> GraphExample {
    let record = &sample.record;
    let parts = record.parts.len();
    let (nodes, node_of) = nodes_from_cloud(&sample.cloud.points, &sample.cloud.part, parts, points_per_part, seed);
    let motion: Vec<u8> = nodes.iter().map(|n| record.parts[n.part as usize].motion).collect();
    // The tree over nodes: each node's parent is its nearest ancestor part that has a node.
    let part_parent: Vec<Option<usize>> = record.parts.iter().map(|p| p.parent.map(|x| x as usize)).collect();
    let nearest_node_ancestor = |mut p: usize| -> Option<usize> {
        for _ in 0..parts {
            p = part_parent[p]?;
            if let Some(n) = node_of[p] {
                return Some(n);
            }
        }
        None
    };
    let mut parent = vec![None; nodes.len()];
    for (p, n) in node_of.iter().enumerate() {
        if let Some(n) = *n {
            parent[n] = nearest_node_ancestor(p);
        }
    }
    // The root: the node of the root part, or (if it has no points) the first parentless node;
    // any other parentless node hangs from it.
    let root = node_of[record.root as usize].unwrap_or_else(|| parent.iter().position(Option::is_none).unwrap_or(0));
    for (n, p) in parent.iter_mut().enumerate() {
        if p.is_none() && n != root {
            *p = Some(root);
        }
    }
    let tree = Tree { root, parent };
    let mut edges = Vec::new();
    let mut edge_in_tree = Vec::new();
    let mut edge_first_is_parent = Vec::new();
    for e in &record.graph_edges {
        let (Some(a), Some(b)) = (node_of[e.a as usize], node_of[e.b as usize]) else {
            continue;
        };
        edges.push((a, b));
        let in_tree = tree.parent[b] == Some(a) || tree.parent[a] == Some(b);
        edge_in_tree.push(in_tree);
        edge_first_is_parent.push(tree.parent[b] == Some(a));
    }
    GraphExample {
        object_id: record.object_id.clone(),
        pose_index: record.pose_index,
        category: record.category.clone(),
        data_type: record.data_type.clone(),
        nodes,
        edges,
        edge_in_tree,
        edge_first_is_parent,
        motion,
        tree,
    }
}

/// The seed of a sample's per-part point draws: from `seed`, the object and the pose.
pub fn example_seed(seed: u64, record: &crate::dataset::KinematicsRecord) -> u64 {
    use crate::kinematics::pose::{derive_seed, hash_str};
    derive_seed(seed, &[hash_str(&record.object_id), record.pose_index as u64])
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::dataset::graph::GraphEdge;
    use crate::dataset::{KinematicsRecord, PartRecord, Split};
    use crate::scene::LabelledCloud;

    fn part(id: u16, parent: Option<u16>, motion: u8) -> PartRecord {
        PartRecord {
            id,
            links: vec![format!("link_{id}")],
            motion,
            motion_name: String::new(),
            parent,
            joint_type: String::new(),
            axis: None,
            origin: None,
            limits: None,
            joints: Vec::new(),
            points: 0,
        }
    }

    // `eval --turn-deg`: a quarter turn about z takes x to y for points, axes and origins alike
    // and leaves z, labels and the tree; four of them give the sample back.
    #[test]
    fn turning_a_sample_about_z_turns_its_points_and_joints() {
        let mut s = sample();
        s.record.parts[2].axis = Some([1.0, 0.0, 0.0]);
        s.record.parts[2].origin = Some([1.0, 0.0, 0.5]);
        let original = s.clone();
        crate::learn::data::turn_about_z(&mut s, std::f64::consts::FRAC_PI_2);
        let near = |a: [f64; 3], b: [f64; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9);
        assert!(near(s.record.parts[2].axis.unwrap(), [0.0, 1.0, 0.0]));
        assert!(near(s.record.parts[2].origin.unwrap(), [0.0, 1.0, 0.5]));
        let p = s.cloud.points[10];
        assert!((p[0] - 0.0).abs() < 1e-6 && (p[1] - 1.0).abs() < 1e-6, "{p:?}");
        assert_eq!(s.cloud.part, original.cloud.part);
        assert_eq!(s.record.tree_edges, original.record.tree_edges);
        for _ in 0..3 {
            crate::learn::data::turn_about_z(&mut s, std::f64::consts::FRAC_PI_2);
        }
        for (a, b) in s.cloud.points.iter().zip(&original.cloud.points) {
            assert!(a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5), "{a:?} {b:?}");
        }
        assert!(near(s.record.parts[2].axis.unwrap(), [1.0, 0.0, 0.0]));
    }

    /// Parts 0 -> 1 -> 2 and 0 -> 3; part 1 has no points.
    /// Parts 0 -> 1 -> 2 and 0 -> 3; part 1 has no points (10 points each for 0, 2 and 3).
    pub(crate) fn sample() -> StoredSample {
        let mut cloud = LabelledCloud::default();
        for (p, centre) in [(0u16, [0.0, 0.0, 0.0]), (2, [1.0, 0.0, 0.0]), (3, [0.0, 2.0, 0.0])] {
            for k in 0..10 {
                let d = k as f32 * 0.01;
                cloud.points.push([centre[0] + d, centre[1] - d, centre[2]]);
                cloud.part.push(p);
                cloud.motion.push(p as u8);
            }
        }
        let edge = |a: u16, b: u16, parent: Option<u16>| GraphEdge {
            a,
            b,
            in_tree: parent.is_some(),
            parent,
        };
        let record = KinematicsRecord {
            object_id: "o".into(),
            category: "Lamp".into(),
            source: "s".into(),
            pose_index: 0,
            split: Split::Train,
            data_type: "noisy".into(),
            scale_m: 1.0,
            joint_values: Default::default(),
            parts: vec![
                part(0, None, 0),
                part(1, Some(0), 1),
                part(2, Some(1), 2),
                part(3, Some(0), 1),
            ],
            tree_edges: vec![[0, 1], [1, 2], [0, 3]],
            root: 0,
            graph_edges: vec![
                edge(0, 1, Some(0)),
                edge(1, 2, Some(1)),
                edge(0, 2, None),
                edge(2, 3, None),
                edge(0, 3, Some(0)),
            ],
            graph_threshold_m: 0.1,
            graph_violations: 0,
            rejected_draws: 0,
            min_part_points: 0,
            noisy: None,
        };
        StoredSample {
            log_time: 0,
            record,
            cloud,
            frames: Vec::new(),
        }
    }

    #[test]
    fn unseen_parts_are_contracted_and_edges_relabelled() {
        let ex = graph_example(&sample(), 32, 1);
        assert_eq!(ex.nodes.iter().map(|n| n.part).collect::<Vec<_>>(), vec![0, 2, 3]);
        assert_eq!(ex.motion, vec![0, 2, 1]);
        // Part 2's parent (1) has no points: node 1 (part 2) hangs from node 0 (part 0).
        assert_eq!(
            ex.tree,
            Tree {
                root: 0,
                parent: vec![None, Some(0), Some(0)]
            }
        );
        // Edges touching part 1 are gone; (0, 2) becomes a tree edge through the contraction.
        assert_eq!(ex.edges, vec![(0, 1), (1, 2), (0, 2)]);
        assert_eq!(ex.edge_in_tree, vec![true, false, true]);
        assert_eq!(ex.edge_first_is_parent, vec![true, false, true]);
    }

    #[test]
    fn rotation_about_z_turns_x_into_y_and_keeps_z() {
        let r = rotated_about_z(&[[1.0, 0.0, 0.5], [0.0, 2.0, -1.0]], std::f32::consts::FRAC_PI_2);
        let want = [[0.0, 1.0, 0.5], [-2.0, 0.0, -1.0]];
        for (a, b) in r.iter().zip(&want) {
            assert!(a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6), "{r:?}");
        }
    }

    #[test]
    fn node_points_are_centred_and_in_the_unit_ball() {
        let ex = graph_example(&sample(), 64, 2);
        for n in &ex.nodes {
            assert_eq!(n.points.len(), 64);
            assert!(n
                .points
                .iter()
                .all(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() <= 1.0 + 1e-5));
            assert!((n.extent[0] - 0.09).abs() < 1e-6 && (n.extent[1] - 0.09).abs() < 1e-6 && n.extent[2] == 0.0);
        }
        assert!(
            (ex.nodes[1].centroid[0] - 1.045).abs() < 1e-6,
            "{:?}",
            ex.nodes[1].centroid
        );
        assert_eq!(graph_example(&sample(), 64, 2), ex, "seeded");
    }
}
