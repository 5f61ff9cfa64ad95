//! From one point cloud to a kinematic model: segmentation, the part graph, the graph network
//! and its tree (the method), then a joint for every tree edge (`joint`), a URDF with a mesh
//! per part (`urdf_out`), and its check in rapier3d (`simulate`).
//!
//! ```text
//! cloud (object frame, z up, m) ──► seg points drawn (seeded) ──► SegNet ──► parts
//!   ──► part graph over the segmented points (proximity, connected), as `eval` builds it
//!   ──► encoder + KinematicGnn ──► motion types, root, p_exist ──► MST tree
//!   ──► sleeves sliding out of their parent's end called translating (sleeve)
//!   ──► per tree edge: a joint from the two parts' segmented points and the motion type
//!   (every input point labelled by its nearest segmented point, for the output and meshes)
//!       (joint: the rules; learned_joint: candidates the learned head chooses among)
//!   ──► Prediction ──► object.urdf + meshes/ (urdf_out) ──► rapier check (simulate)
//! ```

pub mod cloud;
pub mod joint;
pub mod learned_joint;
pub mod metrics;
pub mod simulate;
pub mod sleeve;
pub mod urdf_out;

use std::path::Path;

use serde::Serialize;

use crate::dataset::graph::{connect_components, proximity_pairs};
use crate::learn::backend::Device;
use crate::learn::graph_data::{nodes_from_cloud, GraphExample, NodeInput};
use crate::learn::hierarchy::Tree;
use crate::scene::LabelledCloud;
use joint::JointEstimate;
use learned_joint::JointEstimator;

/// Masks with fewer points or a lower confidence are not parts (as `eval` scores them).
pub const MIN_PART_POINTS: usize = 8;
pub const MIN_CONFIDENCE: f32 = 0.1;
/// The part graph's proximity threshold as a fraction of the cloud's bounding-box diagonal
/// (`infer`, and `eval` from predicted parts). `generate`'s default is 0.05 of the object's
/// diagonal at rest, which a posed or scanned cloud does not know: at 0.05 of the cloud's own
/// diagonal end-to-end Tree F1 on the catalog's noisy train split was 84.38 against 85.46 with
/// the samples' thresholds, at 0.06 85.36, at 0.07 85.79 (README, "From a scan to a URDF").
pub const GRAPH_THRESHOLD_REL: f64 = 0.07;

/// A run folder's trained stages, loaded once.
pub struct Models {
    pub encoder: crate::learn::ae::PointNetEncoder,
    pub ae: crate::learn::ae::AeConfig,
    /// The graph network's ensemble members (`gnn_train::load_gnn`).
    pub net: Vec<crate::learn::gnn::KinematicGnn>,
    pub gnn: crate::learn::gnn::GnnConfig,
    pub seg: crate::learn::seg::SegNet,
    pub seg_config: crate::learn::seg::SegConfig,
    /// The learned joint head, when the run has a `joint` stage.
    pub joint: Option<crate::learn::joint_head::JointHead>,
    /// The bounding-box diagonal of the graph network's largest training cloud (m), when the
    /// run recorded it (config.json); `cloud::check_scale` bounds what infer accepts by it.
    pub largest_cloud_diagonal_m: Option<f64>,
}

impl Models {
    pub fn load(run: &Path, device: &Device) -> anyhow::Result<Self> {
        let (encoder, ae) = crate::learn::ae::load_encoder(run, device)?;
        let (net, gnn) = crate::learn::gnn_train::load_gnn(run, device)?;
        anyhow::ensure!(
            run.join("seg").join("state.json").exists(),
            "{}: no trained `seg` stage (train it with `khfarm train --stage seg`)",
            run.display()
        );
        let (seg, seg_config) = crate::learn::seg::load_seg(run, device)?;
        Ok(Self {
            encoder,
            ae,
            net,
            gnn,
            seg,
            seg_config,
            joint: crate::learn::joint_head::load_joint_head(run, device)?,
            largest_cloud_diagonal_m: std::fs::read_to_string(run.join("config.json"))
                .ok()
                .and_then(|text| serde_json::from_str::<serde_json::Value>(&text).ok())
                .and_then(|config| config["gnn"]["largest_cloud_diagonal_m"].as_f64()),
        })
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct PartSummary {
    pub id: usize,
    pub points: usize,
    /// The segmentation network's confidence x maskness.
    pub score: f32,
    /// The motion type (0 static, 1 rotating, 2 translating, 3 both) from the networks
    /// `infer --motion` names (by default the graph network's and the segmentation branch's
    /// probabilities summed), and the segmentation network's vote alone.
    pub motion: u8,
    pub motion_name: &'static str,
    pub seg_motion: u8,
    /// Whether `motion` is translating because the part is a sleeve sliding out of its
    /// parent's end, over the networks' rotating (`sleeve`).
    pub sleeve: bool,
    pub centroid_m: [f32; 3],
    pub extent_m: [f32; 3],
}

#[derive(Debug, Clone, Serialize)]
pub struct EdgeProbability {
    pub a: usize,
    pub b: usize,
    pub p_exist: f64,
    pub p_a_parent: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct PredictedJoint {
    pub parent: usize,
    pub child: usize,
    /// The graph network's probability that this edge exists (the MST's weight is -ln of it),
    /// and that its direction is right.
    pub p_exist: f64,
    pub p_direction: f64,
    /// `None`: the child is static (a fixed joint).
    pub estimate: Option<JointEstimate>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Prediction {
    pub parts: Vec<PartSummary>,
    /// Per input point, its part (every point gets one: the part of its nearest segmented point).
    pub labels: Vec<u16>,
    pub root: usize,
    pub parent: Vec<Option<usize>>,
    pub edges: Vec<EdgeProbability>,
    pub joints: Vec<PredictedJoint>,
}

/// The shard format's name of a motion class (`kinematics::Motion`).
pub fn motion_name(m: u8) -> &'static str {
    crate::kinematics::Motion::from_code(m).map_or("static", crate::kinematics::Motion::name)
}

/// A part graph: nodes, the node of each label (`None` without points), candidate edges.
pub type PartGraph = (Vec<NodeInput>, Vec<Option<usize>>, Vec<(usize, usize)>);

/// Nodes and candidate edges of the part graph over labelled points: a node per label with
/// points (`node_of`), pairs of parts closer than `threshold_m`, completed to connectivity.
pub fn part_graph(
    points: &[[f32; 3]],
    labels: &[u16],
    parts: usize,
    points_per_part: usize,
    seed: u64,
    threshold_m: f64,
) -> PartGraph {
    let (nodes, node_of) = nodes_from_cloud(points, labels, parts, points_per_part, seed);
    let assigned: Vec<usize> = (0..points.len()).filter(|&i| (labels[i] as usize) < parts).collect();
    let labelled = LabelledCloud {
        points: assigned.iter().map(|&i| points[i]).collect(),
        part: assigned.iter().map(|&i| labels[i]).collect(),
        motion: vec![0; assigned.len()],
    };
    let pairs = connect_components(&labelled, parts, &proximity_pairs(&labelled, parts, threshold_m));
    let edges = pairs
        .iter()
        .filter_map(|&(a, b)| Some((node_of[a as usize]?, node_of[b as usize]?)))
        .collect();
    (nodes, node_of, edges)
}

/// Each of the segmentation network's points labelled with its part (index into `parts`,
/// whose `points` index the network's points), `u16::MAX` where it is in none.
pub fn segmented_labels(drawn: usize, parts: &[crate::learn::seg::PredictedPart]) -> Vec<u16> {
    let mut labels = vec![u16::MAX; drawn];
    for (k, p) in parts.iter().enumerate() {
        for &i in &p.points {
            labels[i as usize] = k as u16;
        }
    }
    labels
}

/// The part graph's proximity threshold for a cloud, m: [`GRAPH_THRESHOLD_REL`] of its
/// bounding-box diagonal (`infer`, and `eval` from predicted parts).
pub fn graph_threshold_m(points: &[[f32; 3]]) -> f64 {
    GRAPH_THRESHOLD_REL * bbox_diagonal(points)
}

/// Every point of `points` labelled as its nearest labelled segmented point is: `drawn[i]` is
/// the index in `points` of the segmentation network's point i, `drawn_label[i]` its label
/// (`segmented_labels`). Points the network left in no part take their nearest part's label
/// like the rest; ties go to the first drawn point. At least one drawn point must be labelled.
pub fn label_every_point(points: &[[f32; 3]], drawn: &[usize], drawn_label: &[u16]) -> Vec<u16> {
    // The labelled drawn points as columns, so that the search below runs over flat arrays.
    let labelled: Vec<usize> = (0..drawn.len()).filter(|&i| drawn_label[i] != u16::MAX).collect();
    assert!(!labelled.is_empty(), "at least one part with a point");
    let column = |k: usize| -> Vec<f32> { labelled.iter().map(|&i| points[drawn[i]][k]).collect() };
    let (xs, ys, zs) = (column(0), column(1), column(2));
    points
        .iter()
        .map(|p| {
            let (mut best, mut best_d2) = (0, f32::INFINITY);
            for m in 0..xs.len() {
                let d2 = (xs[m] - p[0]).powi(2) + (ys[m] - p[1]).powi(2) + (zs[m] - p[2]).powi(2);
                if d2 < best_d2 {
                    (best, best_d2) = (m, d2);
                }
            }
            drawn_label[labelled[best]]
        })
        .collect()
}

/// A graph over predicted parts, for the graph network (its labels are unknown and unused).
pub fn unlabelled_graph(category: &str, nodes: Vec<NodeInput>, edges: Vec<(usize, usize)>) -> GraphExample {
    let n = nodes.len();
    GraphExample {
        object_id: String::new(),
        pose_index: 0,
        category: category.into(),
        data_type: String::new(),
        nodes,
        edge_in_tree: vec![false; edges.len()],
        edge_first_is_parent: vec![false; edges.len()],
        edges,
        motion: vec![0; n],
        tree: Tree {
            root: 0,
            parent: (0..n).map(|i| (i > 0).then_some(0)).collect(),
        },
    }
}

/// The points' bounding-box diagonal (m).
pub fn bbox_diagonal(points: &[[f32; 3]]) -> f64 {
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (0..3).map(|k| ((hi[k] - lo[k]) as f64).powi(2)).sum::<f64>().sqrt()
}

/// How `infer_cloud` segments a cloud.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SegmentOptions {
    /// Seeded draws of the cloud's points the segmentation network sees, merged by consensus
    /// over points (`learn::seg::consensus`; 1: the one draw).
    pub draws: usize,
    /// Whether moving parts that lie on two planes at an angle are split
    /// (`learn::seg::split_by_planes`).
    pub plane_split: bool,
}

/// How `infer_cloud` gives a part its motion type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MotionOptions {
    /// Which network decides (`learn::motion`).
    pub choice: crate::learn::motion::MotionChoice,
    /// Whether a rotating sleeve sliding out of its parent's end is called translating
    /// (`sleeve`).
    pub sleeve_rule: bool,
}

/// The whole method and the joints on one cloud (object frame, z up, metres), segmented as
/// `segment` says; each part's motion type as `motion` says.
pub fn infer_cloud(
    models: &Models,
    points: &[[f32; 3]],
    seed: u64,
    segment: SegmentOptions,
    joints: JointEstimator,
    motion: MotionOptions,
    device: &Device,
) -> anyhow::Result<Prediction> {
    let n = points.len();
    let indices: Vec<Vec<usize>> = (0..segment.draws.max(1))
        .map(|k| {
            let seed = if k == 0 {
                seed
            } else {
                crate::kinematics::pose::derive_seed(seed, &[k as u64])
            };
            crate::learn::seg::draw_indices(n, models.seg_config.points, seed)
        })
        .collect();
    let clouds: Vec<Vec<[f32; 3]>> = indices
        .iter()
        .map(|idx| {
            let mut drawn: Vec<[f32; 3]> = idx.iter().map(|&i| points[i]).collect();
            crate::learn::seg::normalise(&mut drawn);
            drawn
        })
        .collect();
    let views: Vec<&[[f32; 3]]> = clouds.iter().map(Vec::as_slice).collect();
    let per_draw = crate::learn::seg::segment(
        &models.seg,
        &views,
        &models.seg_config,
        views.len(),
        MIN_PART_POINTS,
        MIN_CONFIDENCE,
        device,
    );
    let seg_parts = if per_draw.len() == 1 {
        per_draw.into_iter().next().unwrap_or_default()
    } else {
        let draws: Vec<crate::learn::seg::Draw> = indices
            .iter()
            .zip(&per_draw)
            .map(|(index, parts)| crate::learn::seg::Draw { index, parts })
            .collect();
        let mut merged =
            crate::learn::seg::consensus(points, &draws, MIN_PART_POINTS, crate::learn::seg::CONSENSUS_MIN_IOU);
        merged.retain(|p| p.confidence >= MIN_CONFIDENCE);
        merged
    };
    let idx = &indices[0];
    let drawn: Vec<[f32; 3]> = idx.iter().map(|&i| points[i]).collect();
    let seg_parts = if segment.plane_split {
        crate::learn::seg::split_by_planes(seg_parts, &drawn, seed)
    } else {
        seg_parts
    };
    anyhow::ensure!(
        !seg_parts.is_empty(),
        "the segmentation network found no part in the cloud"
    );
    // The part graph and the joints come from the segmented points themselves, as `eval`
    // measures them (README, "From a scan to a URDF": estimated from every input point labelled
    // by its nearest segmented point, joint types were 1.1-1.8 points worse); every input point
    // is labelled for the output and the meshes.
    let drawn_labels = segmented_labels(drawn.len(), &seg_parts);
    let labels = label_every_point(points, idx, &drawn_labels);
    let parts = seg_parts.len();
    let threshold_m = graph_threshold_m(points);
    let (nodes, node_of, edges) = part_graph(&drawn, &drawn_labels, parts, models.ae.points, seed, threshold_m);
    // Every part has segmented points, so nodes and parts coincide.
    debug_assert!(node_of.iter().enumerate().all(|(k, n)| *n == Some(k)));
    let summaries: Vec<(usize, [f32; 3], [f32; 3])> = nodes
        .iter()
        .map(|nd| (nd.part as usize, nd.centroid, nd.extent))
        .collect();
    let graph = unlabelled_graph("", nodes, edges);
    let examples = crate::learn::gnn_train::encode(&models.encoder, vec![graph], models.ae.latent, 1, false, device);
    let mut p = crate::learn::gnn_train::predict(&models.net, &examples, models.gnn.latent, 1, device).remove(0);
    let seg_p: Vec<[f32; 4]> = seg_parts.iter().map(|part| part.motion_p).collect();
    let part_of_node: Vec<usize> = summaries.iter().map(|s| s.0).collect();
    let e = &examples[0];
    crate::learn::motion::fuse_prediction(motion.choice, &mut p, &e.edges, &seg_p, &part_of_node);
    let mut members: Vec<Vec<[f32; 3]>> = vec![Vec::new(); parts];
    for (q, &l) in drawn.iter().zip(&drawn_labels) {
        if let Some(m) = members.get_mut(l as usize) {
            m.push(*q);
        }
    }
    let sleeves = if motion.sleeve_rule {
        let points: Vec<&[[f32; 3]]> = members.iter().map(Vec::as_slice).collect();
        sleeve::slide_sleeves(&mut p.motion, &p.tree.parent, &points)
    } else {
        Vec::new()
    };
    let mut counts = vec![0usize; parts];
    for &l in &labels {
        counts[l as usize] += 1;
    }
    let edge_of = |a: usize, b: usize| e.edges.iter().position(|&(x, y)| (x, y) == (a, b) || (x, y) == (b, a));
    let joints = p
        .tree
        .edges()
        .into_iter()
        .map(|(parent, child)| {
            let (p_exist, p_direction) = match edge_of(parent, child) {
                Some(k) => {
                    let first_is_parent = e.edges[k].0 == parent;
                    (
                        p.p_exist[k],
                        if first_is_parent {
                            p.p_a_parent[k]
                        } else {
                            1.0 - p.p_a_parent[k]
                        },
                    )
                }
                None => (crate::learn::hierarchy::P_MIN, 0.5),
            };
            PredictedJoint {
                parent,
                child,
                p_exist,
                p_direction,
                estimate: joints.estimate(&members[parent], &members[child], p.motion[child]),
            }
        })
        .collect();
    Ok(Prediction {
        parts: summaries
            .iter()
            .map(|&(k, centroid_m, extent_m)| PartSummary {
                id: k,
                points: counts[k],
                score: seg_parts[k].score,
                motion: p.motion[k],
                motion_name: motion_name(p.motion[k]),
                seg_motion: seg_parts[k].motion,
                sleeve: sleeves.contains(&k),
                centroid_m,
                extent_m,
            })
            .collect(),
        labels,
        root: p.root,
        parent: p.tree.parent.clone(),
        edges: e
            .edges
            .iter()
            .zip(p.p_exist.iter().zip(&p.p_a_parent))
            .map(|(&(a, b), (&pe, &pd))| EdgeProbability {
                a,
                b,
                p_exist: pe,
                p_a_parent: pd,
            })
            .collect(),
        joints,
    })
}

/// The true structure of a stored sample (its parts, tree and motion types) with the joints
/// estimated from its points: what the joint estimator does when nothing before it errs.
pub fn prediction_from_truth(
    record: &crate::dataset::KinematicsRecord,
    points: &[[f32; 3]],
    part: &[u16],
    joints: JointEstimator,
) -> Prediction {
    let parts = record.parts.len();
    let mut members: Vec<Vec<[f32; 3]>> = vec![Vec::new(); parts];
    for (q, &l) in points.iter().zip(part) {
        if (l as usize) < parts {
            members[l as usize].push(*q);
        }
    }
    let summary = |k: usize| {
        let pts = &members[k];
        let (mut lo, mut hi, mut sum) = ([f32::MAX; 3], [f32::MIN; 3], [0f64; 3]);
        for q in pts {
            for c in 0..3 {
                lo[c] = lo[c].min(q[c]);
                hi[c] = hi[c].max(q[c]);
                sum[c] += q[c] as f64;
            }
        }
        let n = pts.len().max(1) as f64;
        let motion = record.parts[k].motion;
        PartSummary {
            id: k,
            points: pts.len(),
            score: 1.0,
            motion,
            motion_name: motion_name(motion),
            seg_motion: motion,
            sleeve: false,
            centroid_m: sum.map(|s| (s / n) as f32),
            extent_m: if pts.is_empty() {
                [0.0; 3]
            } else {
                [0, 1, 2].map(|c| hi[c] - lo[c])
            },
        }
    };
    let parent: Vec<Option<usize>> = record.parts.iter().map(|p| p.parent.map(|x| x as usize)).collect();
    let joints = record
        .parts
        .iter()
        .filter_map(|p| Some((p.parent? as usize, p.id as usize, p.motion)))
        .map(|(parent, child, motion)| PredictedJoint {
            parent,
            child,
            p_exist: 1.0,
            p_direction: 1.0,
            estimate: joints.estimate(&members[parent], &members[child], motion),
        })
        .collect();
    Prediction {
        parts: (0..parts).map(summary).collect(),
        labels: part.to_vec(),
        root: record.root as usize,
        parent,
        edges: Vec::new(),
        joints,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::seg::PredictedPart;

    fn part(points: &[u32]) -> PredictedPart {
        PredictedPart {
            points: points.to_vec(),
            confidence: 1.0,
            maskness: 1.0,
            score: 1.0,
            motion: 0,
            motion_p: [1.0, 0.0, 0.0, 0.0],
        }
    }

    // Each point takes the part of its nearest segmented point; drawn points left in no part
    // are passed over (a point beside one goes to the nearest labelled point instead); an
    // equidistant point goes to the first drawn point.
    #[test]
    fn every_point_takes_its_nearest_segmented_points_part() {
        let points = [
            [0.0, 0.0, 0.0], // drawn 0, part 0
            [1.0, 0.0, 0.0], // drawn 1, part 1
            [2.0, 0.0, 0.0], // drawn 2, in no part
            [0.2, 0.0, 0.0],
            [0.9, 0.1, 0.0],
            [2.1, 0.0, 0.0], // nearest drawn point unlabelled: part 1's point is next
            [0.5, 0.0, 0.0], // halfway: the first drawn point
        ];
        let drawn = [0, 1, 2];
        let parts = [part(&[0]), part(&[1])];
        let labels = label_every_point(&points, &drawn, &segmented_labels(drawn.len(), &parts));
        assert_eq!(labels, vec![0, 1, 1, 0, 1, 1, 0]);
        // Drawn indices point into the cloud in any order.
        let labels = label_every_point(&points, &[1, 0], &segmented_labels(2, &parts));
        assert_eq!(labels, vec![1, 0, 0, 1, 0, 0, 0]);
    }
}
