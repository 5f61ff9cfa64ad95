//! `khfarm eval --run RUN_DIR --data DIR [--noisy] [--gt-segmentation] [--json OUT]
//! [--dump-predictions FILE]`: the method's metrics on a dataset's test split, per category
//! and overall, printed in the layout of the paper's tables with its numbers alongside.

use std::collections::BTreeMap;
use std::io::Write;

use anyhow::Context;

use super::Outcome;
use crate::cli::EvalArgs;
use crate::dataset::Split;
use crate::learn::ae::load_encoder;
use crate::learn::gnn_train::{encode, load_gnn, predict, GnnExample};
use crate::learn::graph_data::{load_split, GraphExample};
use crate::learn::metrics::{GraphPrediction, GraphTruth, StructureErrors};
use crate::learn::paper;

pub const OVERALL: &str = "Overall";

/// Structure metrics per category (and `Overall`) in percent.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StructureRow {
    pub samples: usize,
    pub e_type: f64,
    pub e_exist: f64,
    pub e_dir: f64,
    pub e_root: f64,
    pub tree_f1: f64,
    /// The paper's numbers for this category and data type (Table II), when it has them.
    pub paper: Option<[f64; 5]>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalReport {
    pub run: std::path::PathBuf,
    pub data: std::path::PathBuf,
    pub data_type: String,
    pub split: String,
    /// Graph network on ground-truth segmentation.
    pub gt_segmentation: BTreeMap<String, StructureRow>,
    /// Segmentation mAP at IoU 0.5 per category (absent with --gt-segmentation or without a
    /// trained `seg` stage).
    pub segmentation: Option<BTreeMap<String, SegmentationRow>>,
    /// End to end: the graph network on the predicted parts.
    pub predicted_segmentation: Option<BTreeMap<String, StructureRow>>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct SegmentationRow {
    pub samples: usize,
    pub map_50: f64,
    /// Table I's number for this category and data type.
    pub paper: Option<f64>,
}

/// Minimum points and confidence of a predicted part.
pub const MIN_PART_POINTS: usize = 8;
pub const MIN_CONFIDENCE: f32 = 0.1;

pub fn run(args: &EvalArgs) -> anyhow::Result<Outcome> {
    let device = args.backend.device()?;
    let (encoder, ae) = load_encoder(&args.run, &device)?;
    let (net, gnn) = load_gnn(&args.run, &device)?;
    let split = if args.train_split { Split::Train } else { Split::Test };
    let graphs: Vec<GraphExample> = load_split(&args.data, split, ae.points, args.seed)?;
    anyhow::ensure!(!graphs.is_empty(), "{}: the {split:?} split holds no sample", args.data.display());
    let data_type = data_type(&graphs, args)?;
    let ids: Vec<(String, u32, Vec<u16>)> = graphs.iter().map(|g| (g.object_id.clone(), g.pose_index, g.nodes.iter().map(|n| n.part).collect())).collect();
    let examples = encode(&encoder, graphs, ae.latent, &device);
    let predictions = predict(&net, &examples, gnn.latent, 32, &device);
    let mut report = EvalReport {
        run: args.run.clone(),
        data: args.data.clone(),
        data_type: data_type.clone(),
        split: format!("{split:?}").to_lowercase(),
        gt_segmentation: structure_table(&examples, &predictions, &data_type),
        segmentation: None,
        predicted_segmentation: None,
    };
    print!("{}", format_structure(&report.gt_segmentation, &data_type, "Kinematic structure with ground-truth segmentation (paper's Table II layout; percent)"));
    let mut dumps: Vec<serde_json::Value> = Vec::new();
    if !args.gt_segmentation {
        if args.run.join("seg").join("state.json").exists() {
            let graph_net = GraphNet { encoder: &encoder, ae: &ae, net: &net, gnn: &gnn };
            let (seg_rows, structure_rows, e2e_dumps) = end_to_end(args, split, &data_type, &graph_net, &device)?;
            println!();
            print!("{}", format_segmentation(&seg_rows, &data_type));
            println!();
            print!("{}", format_structure(&structure_rows, &data_type, "Kinematic structure end to end, from predicted segmentation (percent; the paper reports no such table)"));
            report.segmentation = Some(seg_rows);
            report.predicted_segmentation = Some(structure_rows);
            dumps = e2e_dumps;
        } else {
            eprintln!("khfarm: {} has no trained `seg` stage; only the ground-truth-segmentation table (train with --stage seg)", args.run.display());
        }
    }
    if let Some(path) = &args.json {
        crate::shard::write_atomic(path, serde_json::to_string_pretty(&report)?.as_bytes())?;
        eprintln!("khfarm: metrics -> {}", path.display());
    }
    if let Some(path) = &args.dump_predictions {
        let mut text = Vec::new();
        for ((example, prediction), (object, pose, parts)) in examples.iter().zip(&predictions).zip(&ids) {
            writeln!(text, "{}", serde_json::to_string(&dump_line(object, *pose, parts, example, prediction, &data_type))?)?;
        }
        for d in &dumps {
            writeln!(text, "{}", serde_json::to_string(d)?)?;
        }
        crate::shard::write_atomic(path, &text).with_context(|| format!("cannot write {}", path.display()))?;
        eprintln!("khfarm: {} predictions -> {}", examples.len() + dumps.len(), path.display());
    }
    Ok(Outcome::Success)
}

/// The data type of the samples; `--noisy` must agree with it.
fn data_type(graphs: &[GraphExample], args: &EvalArgs) -> anyhow::Result<String> {
    let kind = graphs[0].data_type.clone();
    anyhow::ensure!(graphs.iter().all(|g| g.data_type == kind), "{}: mixes clean and noisy samples", args.data.display());
    match (args.noisy, kind.as_str()) {
        (true, "clean") => anyhow::bail!("{} holds clean samples but --noisy was given; generate noisy scans with `khfarm generate --noisy`", args.data.display()),
        (false, "noisy") => eprintln!("khfarm: {} holds noisy scans; comparing with the paper's noisy rows", args.data.display()),
        _ => {}
    }
    Ok(kind)
}

pub fn structure_table(examples: &[GnnExample], predictions: &[GraphPrediction], data_type: &str) -> BTreeMap<String, StructureRow> {
    let mut errors: BTreeMap<String, (usize, StructureErrors)> = BTreeMap::new();
    for (e, p) in examples.iter().zip(predictions) {
        let truth = GraphTruth { motion: e.motion.clone(), tree: e.tree.clone(), candidates: e.edges.clone() };
        for key in [e.category.as_str(), OVERALL] {
            let entry = errors.entry(key.to_string()).or_default();
            entry.0 += 1;
            entry.1.add(&truth, p);
        }
    }
    errors
        .into_iter()
        .map(|(category, (samples, e))| {
            let [e_type, e_exist, e_dir, e_root, tree_f1] = e.percent();
            let paper = paper::structure(&category, data_type);
            (category, StructureRow { samples, e_type, e_exist, e_dir, e_root, tree_f1, paper })
        })
        .collect()
}

pub fn format_structure(rows: &BTreeMap<String, StructureRow>, data_type: &str, title: &str) -> String {
    let mut out = format!("{title}\n");
    out += &format!("{:<33} | {:^40} | {:^40}\n", "", "khfarm", "paper");
    out += &format!("{:<18} {:<6} {:>7} | {:>7} {:>7} {:>7} {:>7} {:>8} | {:>7} {:>7} {:>7} {:>7} {:>8}\n", "Category", "Data", "Samples", "E_type", "E_exist", "E_dir", "E_root", "Tree F1", "E_type", "E_exist", "E_dir", "E_root", "Tree F1");
    let ordered = rows.iter().filter(|(c, _)| c.as_str() != OVERALL).chain(rows.iter().filter(|(c, _)| c.as_str() == OVERALL));
    for (category, r) in ordered {
        let paper = match r.paper {
            Some(p) => format!("{:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>8.2}", p[0], p[1], p[2], p[3], p[4]),
            None => format!("{:>40}", "-"),
        };
        out += &format!("{:<18} {:<6} {:>7} | {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>8.2} | {paper}\n", category, data_type, r.samples, r.e_type, r.e_exist, r.e_dir, r.e_root, r.tree_f1);
    }
    out
}

fn dump_line(object: &str, pose: u32, parts: &[u16], e: &GnnExample, p: &GraphPrediction, data_type: &str) -> serde_json::Value {
    serde_json::json!({
        "object_id": object,
        "pose_index": pose,
        "category": e.category,
        "data_type": data_type,
        "segmentation": "ground_truth",
        "parts": parts,
        "predicted": {
            "motion": p.motion,
            "root": p.root,
            "parent": p.tree.parent,
            "edges": e.edges.iter().zip(p.p_exist.iter().zip(&p.p_a_parent)).map(|(&(a, b), (&pe, &pd))| serde_json::json!({ "a": a, "b": b, "p_exist": pe, "p_a_parent": pd })).collect::<Vec<_>>(),
        },
        "truth": {
            "motion": e.motion,
            "root": e.tree.root,
            "parent": e.tree.parent,
            "edges": e.edges.iter().zip(&e.edge_in_tree).map(|(&(a, b), &t)| serde_json::json!({ "a": a, "b": b, "in_tree": t })).collect::<Vec<_>>(),
        },
    })
}

pub fn format_segmentation(rows: &BTreeMap<String, SegmentationRow>, data_type: &str) -> String {
    let mut out = String::from("Part segmentation mAP at IoU 0.5 (paper's Table I layout)\n");
    out += &format!("{:<18} {:<6} {:>7} | {:>7} | {:>7}\n", "Category", "Data", "Samples", "khfarm", "paper");
    let ordered = rows.iter().filter(|(c, _)| c.as_str() != OVERALL).chain(rows.iter().filter(|(c, _)| c.as_str() == OVERALL));
    for (category, r) in ordered {
        let paper = r.paper.map_or("-".to_string(), |p| format!("{p:.3}"));
        out += &format!("{:<18} {:<6} {:>7} | {:>7.3} | {:>7}\n", category, data_type, r.samples, r.map_50, paper);
    }
    out
}

/// The trained part encoder and graph network, loaded once.
struct GraphNet<'a> {
    encoder: &'a crate::learn::ae::PointNetEncoder,
    ae: &'a crate::learn::ae::AeConfig,
    net: &'a crate::learn::gnn::KinematicGnn,
    gnn: &'a crate::learn::gnn::GnnConfig,
}

type EndToEnd = (BTreeMap<String, SegmentationRow>, BTreeMap<String, StructureRow>, Vec<serde_json::Value>);

/// The whole method on each test sample: segment the cloud (the seg stage's point count,
/// drawn as in training), build the part graph over the predicted parts (the sample's
/// proximity threshold, completed to connectivity), label it with the graph network, and
/// score against the ground truth on the same points (predicted parts matched to
/// ground-truth parts by Hungarian assignment on IoU, a match needing IoU > 0.5).
fn end_to_end(args: &EvalArgs, split: Split, data_type: &str, graph_net: &GraphNet, device: &crate::learn::backend::Device) -> anyhow::Result<EndToEnd> {
    use crate::dataset::graph::{connect_components, proximity_pairs};
    use crate::learn::graph_data::{graph_example, nodes_from_cloud};
    use crate::learn::hierarchy::Tree;
    use crate::learn::matching::max_weight_assignment;
    use crate::learn::metrics::{iou, segmentation_ap, SegmentationSample};
    use crate::learn::seg::{load_seg, seg_sample, seg_seed, segment};
    use crate::scene::LabelledCloud;
    use crate::shard::reader::StoredSample;

    let (seg, seg_config) = load_seg(&args.run, device)?;
    let GraphNet { encoder, ae, net, gnn } = *graph_net;
    // Each sample reduced to the segmentation network's points (object frame, labels kept).
    let mut subs: Vec<(StoredSample, Vec<[f32; 3]>)> = Vec::new();
    crate::learn::for_each_sample(std::slice::from_ref(&args.data), split, |sample| {
        let (normalised, idx) = seg_sample(&sample.cloud, sample.record.parts.len(), seg_config.points, seg_seed(args.seed, &sample.record));
        let cloud = LabelledCloud { points: idx.iter().map(|&i| sample.cloud.points[i]).collect(), part: idx.iter().map(|&i| sample.cloud.part[i]).collect(), motion: idx.iter().map(|&i| sample.cloud.motion[i]).collect() };
        subs.push((StoredSample { log_time: sample.log_time, record: sample.record, cloud, frames: Vec::new() }, normalised.points));
        Ok(())
    })?;
    let clouds: Vec<&[[f32; 3]]> = subs.iter().map(|(_, n)| n.as_slice()).collect();
    let predicted = segment(&seg, &clouds, &seg_config, 16, MIN_PART_POINTS, MIN_CONFIDENCE, device);

    let mut seg_samples: BTreeMap<String, Vec<SegmentationSample>> = BTreeMap::new();
    let mut truth_graphs = Vec::new();
    let mut pred_graphs = Vec::new();
    let mut matchings = Vec::new();
    let mut truth_parts = Vec::new();
    for ((sample, _), parts) in subs.iter().zip(&predicted) {
        let n = sample.cloud.points.len();
        let ex_seed = crate::learn::graph_data::example_seed(args.seed, &sample.record);
        let truth = graph_example(sample, ae.points, ex_seed);
        let truth_masks: Vec<Vec<bool>> = truth.nodes.iter().map(|node| sample.cloud.part.iter().map(|&p| p == node.part).collect()).collect();
        let pred_masks: Vec<Vec<bool>> = parts.iter().map(|p| {
            let mut m = vec![false; n];
            for &i in &p.points {
                m[i as usize] = true;
            }
            m
        }).collect();
        let seg_sample = SegmentationSample { truth: truth_masks.clone(), predicted: parts.iter().zip(&pred_masks).map(|(p, m)| (p.confidence as f64, m.clone())).collect() };
        for key in [sample.record.category.clone(), OVERALL.to_string()] {
            seg_samples.entry(key).or_default().push(SegmentationSample { truth: seg_sample.truth.clone(), predicted: seg_sample.predicted.clone() });
        }
        // The predicted parts' graph.
        let mut labels = vec![u16::MAX; n];
        for (k, p) in parts.iter().enumerate() {
            for &i in &p.points {
                labels[i as usize] = k as u16;
            }
        }
        let (nodes, node_of) = nodes_from_cloud(&sample.cloud.points, &labels, parts.len(), ae.points, ex_seed);
        let assigned: Vec<usize> = (0..n).filter(|&i| labels[i] != u16::MAX).collect();
        let labelled = LabelledCloud { points: assigned.iter().map(|&i| sample.cloud.points[i]).collect(), part: assigned.iter().map(|&i| labels[i]).collect(), motion: vec![0; assigned.len()] };
        let pairs = connect_components(&labelled, parts.len(), &proximity_pairs(&labelled, parts.len(), sample.record.graph_threshold_m));
        let edges: Vec<(usize, usize)> = pairs.iter().filter_map(|&(a, b)| Some((node_of[a as usize]?, node_of[b as usize]?))).collect();
        let n_nodes = nodes.len();
        let matching = {
            let weights: Vec<Vec<f64>> = nodes.iter().map(|node| truth_masks.iter().map(|t| iou(&pred_masks[node.part as usize], t)).collect()).collect();
            max_weight_assignment(&weights).into_iter().enumerate().map(|(r, c)| c.filter(|&c| weights[r][c] > 0.5)).collect::<Vec<_>>()
        };
        matchings.push(matching);
        // Labels of the predicted graph are unknown (and unused by prediction).
        pred_graphs.push(GraphExample {
            object_id: sample.record.object_id.clone(),
            pose_index: sample.record.pose_index,
            category: sample.record.category.clone(),
            data_type: sample.record.data_type.clone(),
            nodes,
            edge_in_tree: vec![false; edges.len()],
            edge_first_is_parent: vec![false; edges.len()],
            edges,
            motion: vec![0; n_nodes],
            tree: Tree { root: 0, parent: (0..n_nodes).map(|i| (i > 0).then_some(0)).collect() },
        });
        truth_parts.push(truth.nodes.iter().map(|n| n.part).collect::<Vec<u16>>());
        truth_graphs.push(truth);
    }
    let truth_examples = encode(&encoder, truth_graphs, ae.latent, device);
    let pred_examples: Vec<GnnExample> = encode(&encoder, pred_graphs.into_iter().filter(|g| !g.nodes.is_empty()).collect(), ae.latent, device);
    let predictions = predict(&net, &pred_examples, gnn.latent, 32, device);
    let mut errors: BTreeMap<String, (usize, StructureErrors)> = BTreeMap::new();
    let mut dumps = Vec::new();
    let mut next = 0;
    for ((((truth, (sample, _)), parts), matching), truth_part_ids) in truth_examples.iter().zip(&subs).zip(&predicted).zip(&matchings).zip(&truth_parts) {
        let truth_graph = GraphTruth { motion: truth.motion.clone(), tree: truth.tree.clone(), candidates: truth.edges.clone() };
        for key in [truth.category.as_str(), OVERALL] {
            let entry = errors.entry(key.to_string()).or_default();
            entry.0 += 1;
            if parts.is_empty() {
                // Nothing segmented: every node and the root are wrong, the tree empty.
                entry.1.objects += 1;
                entry.1.root_wrong += 1;
                entry.1.nodes += truth.nodes();
                entry.1.type_wrong += truth.nodes();
            }
        }
        if parts.is_empty() {
            continue;
        }
        let (e, p) = (&pred_examples[next], &predictions[next]);
        next += 1;
        for key in [truth.category.as_str(), OVERALL] {
            errors.get_mut(key).expect("inserted above").1.add_matched(&truth_graph, p, &e.edges, matching);
        }
        dumps.push(serde_json::json!({
            "object_id": sample.record.object_id,
            "pose_index": sample.record.pose_index,
            "category": truth.category,
            "data_type": data_type,
            "segmentation": "predicted",
            "seg_points": seg_config.points,
            "predicted": {
                "parts": parts,
                "matched_truth_node": matching,
                "motion": p.motion,
                "root": p.root,
                "parent": p.tree.parent,
                "edges": e.edges.iter().zip(p.p_exist.iter().zip(&p.p_a_parent)).map(|(&(a, b), (&pe, &pd))| serde_json::json!({ "a": a, "b": b, "p_exist": pe, "p_a_parent": pd })).collect::<Vec<_>>(),
            },
            "truth": { "parts": truth_part_ids, "motion": truth.motion, "root": truth.tree.root, "parent": truth.tree.parent },
        }));
    }
    let seg_rows = seg_samples.into_iter().map(|(c, v)| {
        let row = SegmentationRow { samples: v.len(), map_50: segmentation_ap(&v, 0.5), paper: paper::segmentation_map(&c, data_type) };
        (c, row)
    }).collect();
    let structure_rows = errors.into_iter().map(|(category, (samples, e))| {
        let [e_type, e_exist, e_dir, e_root, tree_f1] = e.percent();
        (category, StructureRow { samples, e_type, e_exist, e_dir, e_root, tree_f1, paper: None })
    }).collect();
    Ok((seg_rows, structure_rows, dumps))
}
