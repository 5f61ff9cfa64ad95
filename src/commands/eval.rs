//! `khfarm eval --run RUN_DIR --data DIR [--noisy] [--gt-segmentation] [--json OUT]
//! [--dump-predictions FILE]`: the method's metrics on a dataset's test split, per category
//! and overall, printed in the layout of the paper's tables with its numbers alongside.

use std::collections::BTreeMap;
use std::io::Write;

use anyhow::Context;

use super::Outcome;
use crate::cli::EvalArgs;
use crate::dataset::Split;
use crate::infer::metrics::{format_joints, JointRow, JointTable};
use crate::learn::ae::load_encoder;
use crate::learn::gnn_train::{encode, load_gnn, predict, GnnExample};
use crate::learn::graph_data::GraphExample;
use crate::learn::metrics::{GraphPrediction, GraphTruth, StructureErrors};
use crate::learn::paper;

pub use crate::learn::metrics::OVERALL;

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
    /// Draws of each cloud's points segmented and merged by consensus (`--consensus`).
    pub consensus_draws: u32,
    /// Every sample was turned about z by this many degrees first (`--turn-deg`).
    #[serde(skip_serializing_if = "is_zero")]
    pub turn_deg: f64,
    /// Graph network on ground-truth segmentation.
    pub gt_segmentation: BTreeMap<String, StructureRow>,
    /// Segmentation mAP at IoU 0.5 per category (absent with --gt-segmentation or without a
    /// trained `seg` stage).
    pub segmentation: Option<BTreeMap<String, SegmentationRow>>,
    /// End to end: the graph network on the predicted parts.
    pub predicted_segmentation: Option<BTreeMap<String, StructureRow>>,
    /// What estimated the joints: "rules" or "learned head" (`--joints`).
    pub joint_estimator: &'static str,
    /// End to end, which network gave a predicted part its motion type (`--motion`): "gnn",
    /// "seg" or "both", and the segmentation branch's weight in "both".
    pub motion_source: &'static str,
    pub motion_seg_weight: f32,
    /// End to end, whether rotating parts that continue their parent's line out of its end were
    /// taken to slide (`infer::sleeve`; off with `--no-sleeve-rule`).
    pub sleeve_rule: bool,
    /// Joints (`infer`'s estimates) over matched tree edges, with ground-truth and with
    /// predicted segmentation.
    pub joints_gt_segmentation: BTreeMap<String, JointRow>,
    pub joints_predicted_segmentation: Option<BTreeMap<String, JointRow>>,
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
/// A further draw of a cloud for the consensus: its normalised points and their stored indices.
type FurtherDraw = (Vec<[f32; 3]>, Vec<usize>);

/// Samples evaluated at a time: what eval holds, whatever the size of the split.
const BLOCK: usize = 128;

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

pub fn run(args: &EvalArgs) -> anyhow::Result<Outcome> {
    use burn::data::dataset::Dataset;
    let device = args.backend.device()?;
    let (encoder, ae) = load_encoder(&args.run, &device)?;
    let (net, gnn) = load_gnn(&args.run, &device)?;
    let split = if args.train_split { Split::Train } else { Split::Test };
    let data_dir = crate::store::local_dataset("--data", &args.data).map_err(super::store_error)?;
    let data = crate::learn::data::ShardDataset::open(&data_dir, split)?;
    anyhow::ensure!(
        !data.is_empty(),
        "{}: the {split:?} split holds no sample",
        args.data.display()
    );
    let seg = if args.gt_segmentation {
        None
    } else if args.run.join("seg").join("state.json").exists() {
        Some(crate::learn::seg::load_seg(&args.run, &device)?)
    } else {
        eprintln!(
            "khfarm: {} has no trained `seg` stage; only the ground-truth-segmentation table (train with --stage seg)",
            args.run.display()
        );
        None
    };
    let head = crate::learn::joint_head::load_joint_head(&args.run, &device)?;
    let joints = crate::infer::learned_joint::choose(args.joints, head.as_ref(), &device, &args.run)?;
    eprintln!("khfarm: joints from the {}", joints.name());
    let graph_net = GraphNet {
        encoder: &encoder,
        ae: &ae,
        net: &net,
        gnn: &gnn,
        joints,
    };
    let mut dumps = match &args.dump_predictions {
        Some(path) => Some(DumpWriter::create(path)?),
        None => None,
    };
    let mut gt = StructureTable::default();
    let mut gt_joints = JointTable::default();
    let mut e2e = EndToEndTotals::default();
    let mut data_type: Option<String> = None;
    let indices: Vec<usize> = (0..data.len()).collect();
    for block in indices.chunks(BLOCK) {
        let mut samples = block.iter().map(|&i| data.get(i)).collect::<Result<Vec<_>, _>>()?;
        if args.turn_deg != 0.0 {
            for sample in &mut samples {
                crate::learn::data::turn_about_z(sample, args.turn_deg.to_radians());
            }
        }
        for sample in &samples {
            if data_type.is_none() {
                check_data_type(&sample.record.data_type, args)?;
                data_type = Some(sample.record.data_type.clone());
            }
            anyhow::ensure!(
                data_type.as_deref() == Some(sample.record.data_type.as_str()),
                "{}: mixes clean and noisy samples",
                args.data.display()
            );
        }
        let kind = data_type.clone().expect("a sample was read");
        let graphs: Vec<GraphExample> = samples
            .iter()
            .map(|s| {
                crate::learn::graph_data::graph_example(
                    s,
                    ae.points,
                    crate::learn::graph_data::example_seed(args.seed, &s.record),
                )
            })
            .collect();
        let ids: Vec<(String, u32, Vec<u16>)> = graphs
            .iter()
            .map(|g| {
                (
                    g.object_id.clone(),
                    g.pose_index,
                    g.nodes.iter().map(|n| n.part).collect(),
                )
            })
            .collect();
        let examples = encode(&encoder, graphs, ae.latent, 1, false, &device);
        let predictions = predict(&net, &examples, gnn.latent, 32, &device);
        for (((example, prediction), (object, pose, parts)), sample) in
            examples.iter().zip(&predictions).zip(&ids).zip(&samples)
        {
            gt.add(example, prediction);
            gt_joints.add(
                &joints,
                &sample.record,
                &sample.cloud.points,
                &sample.cloud.part,
                parts,
                &prediction.tree.parent,
                &prediction.motion,
            );
            if let Some(d) = dumps.as_mut() {
                d.ground_truth(&dump_line(object, *pose, parts, example, prediction, &kind))?;
            }
        }
        if let Some((seg, seg_config)) = &seg {
            end_to_end(
                args,
                samples,
                &kind,
                &graph_net,
                (seg, seg_config),
                &device,
                &mut e2e,
                dumps.as_mut(),
            )?;
        }
    }
    let data_type = data_type.expect("the split is not empty");
    let mut report = EvalReport {
        run: args.run.clone(),
        data: args.data.clone(),
        data_type: data_type.clone(),
        split: format!("{split:?}").to_lowercase(),
        consensus_draws: args.consensus,
        turn_deg: args.turn_deg,
        gt_segmentation: gt.rows(&data_type, true),
        segmentation: None,
        predicted_segmentation: None,
        joint_estimator: joints.name(),
        motion_source: args.motion.name(),
        motion_seg_weight: crate::learn::motion::SEG_WEIGHT,
        sleeve_rule: !args.no_sleeve_rule,
        joints_gt_segmentation: gt_joints.rows(),
        joints_predicted_segmentation: None,
    };
    print!(
        "{}",
        format_structure(
            &report.gt_segmentation,
            &data_type,
            "Kinematic structure with ground-truth segmentation (paper's Table II layout; percent)"
        )
    );
    println!();
    print!(
        "{}",
        format_joints(
            &report.joints_gt_segmentation,
            &format!(
                "Joints over matched tree edges, ground-truth segmentation (joints from the {}; axis error sign-free)",
                report.joint_estimator
            )
        )
    );
    if seg.is_some() {
        let seg_rows: BTreeMap<String, SegmentationRow> = e2e
            .ap
            .iter()
            .map(|(c, ap)| {
                (
                    c.clone(),
                    SegmentationRow {
                        samples: ap.samples(),
                        map_50: ap.value(),
                        paper: paper::segmentation_map(c, &data_type),
                    },
                )
            })
            .collect();
        let structure_rows = e2e.structure.rows(&data_type, false);
        if e2e.sleeves > 0 {
            eprintln!(
                "khfarm: {} rotating parts taken as sleeves sliding out of their parent (--no-sleeve-rule keeps them)",
                e2e.sleeves
            );
        }
        println!();
        if args.consensus > 1 {
            println!(
                "Segmentation: consensus of {} draws of every cloud's points",
                args.consensus
            );
        }
        print!("{}", format_segmentation(&seg_rows, &data_type));
        println!();
        let title = format!(
            "Kinematic structure end to end, from predicted segmentation (motion types from {}; percent; the paper reports no such table)",
            match args.motion {
                crate::learn::motion::MotionChoice::Gnn => "the graph network".to_string(),
                crate::learn::motion::MotionChoice::Seg => "the segmentation network's motion branch".to_string(),
                crate::learn::motion::MotionChoice::Both => format!(
                    "both networks, {} on the segmentation branch",
                    crate::learn::motion::SEG_WEIGHT
                ),
            } + if args.no_sleeve_rule { "" } else { ", sleeves sliding" }
        );
        print!("{}", format_structure(&structure_rows, &data_type, &title));
        let joint_rows = e2e.joints.rows();
        println!();
        print!(
            "{}",
            format_joints(
                &joint_rows,
                "Joints over matched tree edges, end to end from predicted segmentation"
            )
        );
        report.segmentation = Some(seg_rows);
        report.predicted_segmentation = Some(structure_rows);
        report.joints_predicted_segmentation = Some(joint_rows);
    }
    if let Some(path) = &args.json {
        crate::shard::write_atomic(path, serde_json::to_string_pretty(&report)?.as_bytes())?;
        eprintln!("khfarm: metrics -> {}", path.display());
    }
    if let Some(d) = dumps {
        let (path, lines) = d.finish()?;
        eprintln!("khfarm: {lines} predictions -> {}", path.display());
    }
    Ok(Outcome::Success)
}

/// `--dump-predictions`: ground-truth-segmentation lines, then end-to-end lines, streamed to
/// two temporary files beside the output and joined into it at the end (renamed into place).
struct DumpWriter {
    path: std::path::PathBuf,
    parts: [(std::path::PathBuf, std::io::BufWriter<std::fs::File>); 2],
    lines: usize,
}

impl DumpWriter {
    fn create(path: &std::path::Path) -> anyhow::Result<Self> {
        let dir = path
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(std::path::Path::new("."));
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let open = |k: usize| -> anyhow::Result<(std::path::PathBuf, std::io::BufWriter<std::fs::File>)> {
            let tmp = dir.join(format!(".{name}.{k}.tmp"));
            let file = std::fs::File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
            Ok((tmp, std::io::BufWriter::new(file)))
        };
        Ok(Self {
            path: path.to_path_buf(),
            parts: [open(0)?, open(1)?],
            lines: 0,
        })
    }

    fn write(&mut self, k: usize, line: &serde_json::Value) -> anyhow::Result<()> {
        let (tmp, out) = &mut self.parts[k];
        serde_json::to_writer(&mut *out, line).with_context(|| format!("cannot write {}", tmp.display()))?;
        out.write_all(b"\n")
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        self.lines += 1;
        Ok(())
    }

    fn ground_truth(&mut self, line: &serde_json::Value) -> anyhow::Result<()> {
        self.write(0, line)
    }

    fn end_to_end(&mut self, line: &serde_json::Value) -> anyhow::Result<()> {
        self.write(1, line)
    }

    fn finish(self) -> anyhow::Result<(std::path::PathBuf, usize)> {
        let [(first, mut a), (second, b)] = self.parts;
        let context = || format!("cannot write {}", first.display());
        let mut b = b.into_inner().map_err(|e| e.into_error()).with_context(context)?;
        b.flush().with_context(context)?;
        drop(b);
        std::io::copy(&mut std::fs::File::open(&second).with_context(context)?, &mut a).with_context(context)?;
        let file = a.into_inner().map_err(|e| e.into_error()).with_context(context)?;
        file.sync_all().with_context(context)?;
        std::fs::remove_file(&second).with_context(context)?;
        std::fs::rename(&first, &self.path).with_context(|| format!("cannot write {}", self.path.display()))?;
        Ok((self.path, self.lines))
    }
}

/// `--noisy` must agree with the data type of the samples.
fn check_data_type(kind: &str, args: &EvalArgs) -> anyhow::Result<()> {
    match (args.noisy, kind) {
        (true, "clean") => anyhow::bail!(
            "{} holds clean samples but --noisy was given; generate noisy scans with `khfarm generate --noisy`",
            args.data.display()
        ),
        (false, "noisy") => eprintln!(
            "khfarm: {} holds noisy scans; comparing with the paper's noisy rows",
            args.data.display()
        ),
        _ => {}
    }
    Ok(())
}

/// Structure errors per category and overall, accumulated sample by sample.
#[derive(Default)]
pub struct StructureTable {
    errors: BTreeMap<String, (usize, StructureErrors)>,
}

impl StructureTable {
    /// The graph network on ground-truth parts: nodes are the truth's.
    pub fn add(&mut self, e: &GnnExample, p: &GraphPrediction) {
        let truth = GraphTruth {
            motion: e.motion.clone(),
            tree: e.tree.clone(),
            candidates: e.edges.clone(),
        };
        self.each(&e.category, |errors| errors.add(&truth, p));
    }

    /// One more sample of `category`: `update` applied to its errors and to `Overall`'s.
    fn each(&mut self, category: &str, mut update: impl FnMut(&mut StructureErrors)) {
        for key in [category, OVERALL] {
            let entry = self.errors.entry(key.to_string()).or_default();
            entry.0 += 1;
            update(&mut entry.1);
        }
    }

    /// Rows in percent, with the paper's Table II numbers when `with_paper`.
    pub fn rows(&self, data_type: &str, with_paper: bool) -> BTreeMap<String, StructureRow> {
        self.errors
            .iter()
            .map(|(category, (samples, e))| {
                let [e_type, e_exist, e_dir, e_root, tree_f1] = e.percent();
                let paper = if with_paper {
                    paper::structure(category, data_type)
                } else {
                    None
                };
                (
                    category.clone(),
                    StructureRow {
                        samples: *samples,
                        e_type,
                        e_exist,
                        e_dir,
                        e_root,
                        tree_f1,
                        paper,
                    },
                )
            })
            .collect()
    }
}

pub fn format_structure(rows: &BTreeMap<String, StructureRow>, data_type: &str, title: &str) -> String {
    let mut out = format!("{title}\n");
    out += &format!("{:<33} | {:^40} | {:^40}\n", "", "khfarm", "paper");
    out += &format!(
        "{:<18} {:<6} {:>7} | {:>7} {:>7} {:>7} {:>7} {:>8} | {:>7} {:>7} {:>7} {:>7} {:>8}\n",
        "Category",
        "Data",
        "Samples",
        "E_type",
        "E_exist",
        "E_dir",
        "E_root",
        "Tree F1",
        "E_type",
        "E_exist",
        "E_dir",
        "E_root",
        "Tree F1"
    );
    let ordered = rows
        .iter()
        .filter(|(c, _)| c.as_str() != OVERALL)
        .chain(rows.iter().filter(|(c, _)| c.as_str() == OVERALL));
    for (category, r) in ordered {
        let paper = match r.paper {
            Some(p) => format!("{:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>8.2}", p[0], p[1], p[2], p[3], p[4]),
            None => format!("{:>40}", "-"),
        };
        out += &format!(
            "{:<18} {:<6} {:>7} | {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>8.2} | {paper}\n",
            category, data_type, r.samples, r.e_type, r.e_exist, r.e_dir, r.e_root, r.tree_f1
        );
    }
    out
}

fn dump_line(
    object: &str,
    pose: u32,
    parts: &[u16],
    e: &GnnExample,
    p: &GraphPrediction,
    data_type: &str,
) -> serde_json::Value {
    serde_json::json!({
        "object_id": object,
        "pose_index": pose,
        "category": e.category,
        "data_type": data_type,
        "segmentation": "ground_truth",
        "parts": parts,
        "predicted": {
            "motion": p.motion,
            "gnn_motion_p": p.motion_p,
            "root": p.root,
            "root_p": p.root_p,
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
    out += &format!(
        "{:<18} {:<6} {:>7} | {:>7} | {:>7}\n",
        "Category", "Data", "Samples", "khfarm", "paper"
    );
    let ordered = rows
        .iter()
        .filter(|(c, _)| c.as_str() != OVERALL)
        .chain(rows.iter().filter(|(c, _)| c.as_str() == OVERALL));
    for (category, r) in ordered {
        let paper = r.paper.map_or("-".to_string(), |p| format!("{p:.3}"));
        out += &format!(
            "{:<18} {:<6} {:>7} | {:>7.3} | {:>7}\n",
            category, data_type, r.samples, r.map_50, paper
        );
    }
    out
}

/// The trained part encoder and graph network, loaded once.
struct GraphNet<'a> {
    encoder: &'a crate::learn::ae::PointNetEncoder,
    ae: &'a crate::learn::ae::AeConfig,
    net: &'a [crate::learn::gnn::KinematicGnn],
    gnn: &'a crate::learn::gnn::GnnConfig,
    joints: crate::infer::learned_joint::JointEstimator<'a>,
}

/// The end-to-end metrics accumulated block by block: segmentation AP per category (and
/// overall) and the structure errors from predicted parts.
#[derive(Default)]
struct EndToEndTotals {
    ap: BTreeMap<String, crate::learn::metrics::SegmentationAp>,
    structure: StructureTable,
    joints: JointTable,
    /// Rotating parts taken as sleeves sliding out of their parent (`infer::sleeve`).
    sleeves: usize,
}

/// The whole method on each test sample: segment the cloud (the seg stage's point count,
/// drawn as in training), build the part graph over the predicted parts (the sample's
/// proximity threshold, completed to connectivity), label it with the graph network, and
/// score against the ground truth on the same points (predicted parts matched to
/// ground-truth parts by Hungarian assignment on IoU, a match needing IoU > 0.5).
#[allow(clippy::too_many_arguments)]
fn end_to_end(
    args: &EvalArgs,
    block: Vec<crate::shard::reader::StoredSample>,
    data_type: &str,
    graph_net: &GraphNet,
    (seg, seg_config): (&crate::learn::seg::SegNet, &crate::learn::seg::SegConfig),
    device: &crate::learn::backend::Device,
    totals: &mut EndToEndTotals,
    mut dumps: Option<&mut DumpWriter>,
) -> anyhow::Result<()> {
    use crate::learn::graph_data::graph_example;
    use crate::learn::matching::max_weight_assignment;
    use crate::learn::metrics::{iou, SegmentationSample};
    use crate::learn::seg::{seg_sample, seg_seed, segment};
    use crate::scene::LabelledCloud;
    use crate::shard::reader::StoredSample;

    let GraphNet {
        encoder, ae, net, gnn, ..
    } = *graph_net;
    let draws = args.consensus.max(1) as usize;
    // With --consensus K, each sample's K - 1 further draws of the network's points (their
    // normalised points and stored indices) and its stored points, segmented below and
    // merged onto the first draw by consensus.
    let mut further: Vec<(Vec<[f32; 3]>, Vec<FurtherDraw>)> = Vec::new();
    // Each sample reduced to the segmentation network's points (object frame, labels kept),
    // with the indices of those points in the stored cloud.
    let subs: Vec<(StoredSample, Vec<[f32; 3]>, Vec<usize>)> = block
        .into_iter()
        .map(|sample| {
            let seed = seg_seed(args.seed, &sample.record);
            let (normalised, idx) = seg_sample(&sample.cloud, sample.record.parts.len(), seg_config.points, seed);
            if draws > 1 {
                let more = (1..draws)
                    .map(|k| {
                        let seed = crate::kinematics::pose::derive_seed(seed, &[k as u64]);
                        let (drawn, idx) =
                            seg_sample(&sample.cloud, sample.record.parts.len(), seg_config.points, seed);
                        (drawn.points, idx)
                    })
                    .collect();
                further.push((sample.cloud.points.clone(), more));
            }
            let cloud = LabelledCloud {
                points: idx.iter().map(|&i| sample.cloud.points[i]).collect(),
                part: idx.iter().map(|&i| sample.cloud.part[i]).collect(),
                motion: idx.iter().map(|&i| sample.cloud.motion[i]).collect(),
            };
            (
                StoredSample {
                    log_time: sample.log_time,
                    record: sample.record,
                    cloud,
                    frames: Vec::new(),
                },
                normalised.points,
                idx,
            )
        })
        .collect();
    let predicted = if draws == 1 {
        let clouds: Vec<&[[f32; 3]]> = subs.iter().map(|(_, n, _)| n.as_slice()).collect();
        segment(seg, &clouds, seg_config, 16, MIN_PART_POINTS, MIN_CONFIDENCE, device)
    } else {
        let clouds: Vec<&[[f32; 3]]> = subs
            .iter()
            .zip(&further)
            .flat_map(|((_, n, _), (_, more))| {
                std::iter::once(n.as_slice()).chain(more.iter().map(|(points, _)| points.as_slice()))
            })
            .collect();
        let all = segment(seg, &clouds, seg_config, 16, MIN_PART_POINTS, MIN_CONFIDENCE, device);
        subs.iter()
            .zip(&further)
            .zip(all.chunks(draws))
            .map(|(((_, _, idx), (stored, more)), parts)| {
                let views: Vec<crate::learn::seg::Draw> = std::iter::once(idx)
                    .chain(more.iter().map(|(_, idx)| idx))
                    .zip(parts)
                    .map(|(index, parts)| crate::learn::seg::Draw { index, parts })
                    .collect();
                let mut merged =
                    crate::learn::seg::consensus(stored, &views, MIN_PART_POINTS, crate::learn::seg::CONSENSUS_MIN_IOU);
                // A mask only a few draws find is as unsure as its summed confidence says.
                merged.retain(|p| p.confidence >= MIN_CONFIDENCE);
                merged
            })
            .collect()
    };

    // Moving parts that lie on two planes at an angle split in two (`--no-plane-split`
    // keeps them whole).
    let predicted: Vec<Vec<crate::learn::seg::PredictedPart>> = if args.no_plane_split {
        predicted
    } else {
        subs.iter()
            .zip(predicted)
            .map(|((sample, _, _), parts)| {
                crate::learn::seg::split_by_planes(parts, &sample.cloud.points, seg_seed(args.seed, &sample.record))
            })
            .collect()
    };

    let mut truth_graphs = Vec::new();
    let mut pred_graphs = Vec::new();
    let mut matchings = Vec::new();
    let mut node_parts = Vec::new();
    let mut truth_parts = Vec::new();
    for ((sample, _, _), parts) in subs.iter().zip(&predicted) {
        let n = sample.cloud.points.len();
        let ex_seed = crate::learn::graph_data::example_seed(args.seed, &sample.record);
        let truth = graph_example(sample, ae.points, ex_seed);
        let truth_masks: Vec<Vec<bool>> = truth
            .nodes
            .iter()
            .map(|node| sample.cloud.part.iter().map(|&p| p == node.part).collect())
            .collect();
        let pred_masks: Vec<Vec<bool>> = parts
            .iter()
            .map(|p| {
                let mut m = vec![false; n];
                for &i in &p.points {
                    m[i as usize] = true;
                }
                m
            })
            .collect();
        let seg_sample = SegmentationSample {
            truth: truth_masks.clone(),
            predicted: parts
                .iter()
                .zip(&pred_masks)
                .map(|(p, m)| (p.score as f64, m.clone()))
                .collect(),
        };
        for key in [sample.record.category.as_str(), OVERALL] {
            totals.ap.entry(key.to_string()).or_default().add(&seg_sample, 0.5);
        }
        // The predicted parts' graph.
        let labels = crate::infer::segmented_labels(n, parts);
        let (nodes, _, edges) = crate::infer::part_graph(
            &sample.cloud.points,
            &labels,
            parts.len(),
            ae.points,
            ex_seed,
            // As `infer` draws it, from the cloud alone (not the sample's own threshold).
            crate::infer::graph_threshold_m(&sample.cloud.points),
        );
        let matching = {
            let weights: Vec<Vec<f64>> = nodes
                .iter()
                .map(|node| {
                    truth_masks
                        .iter()
                        .map(|t| iou(&pred_masks[node.part as usize], t))
                        .collect()
                })
                .collect();
            max_weight_assignment(&weights)
                .into_iter()
                .enumerate()
                .map(|(r, c)| c.filter(|&c| weights[r][c] > 0.5))
                .collect::<Vec<_>>()
        };
        matchings.push(matching);
        node_parts.push(nodes.iter().map(|node| node.part as usize).collect::<Vec<usize>>());
        // Labels of the predicted graph are unknown (and unused by prediction).
        let mut graph = crate::infer::unlabelled_graph(&sample.record.category, nodes, edges);
        graph.object_id = sample.record.object_id.clone();
        graph.pose_index = sample.record.pose_index;
        graph.data_type = sample.record.data_type.clone();
        pred_graphs.push(graph);
        truth_parts.push(truth.nodes.iter().map(|n| n.part).collect::<Vec<u16>>());
        truth_graphs.push(truth);
    }
    let truth_examples = encode(encoder, truth_graphs, ae.latent, 1, false, device);
    let pred_examples: Vec<GnnExample> = encode(
        encoder,
        pred_graphs.into_iter().filter(|g| !g.nodes.is_empty()).collect(),
        ae.latent,
        1,
        false,
        device,
    );
    let mut predictions = predict(net, &pred_examples, gnn.latent, 32, device);
    // Each predicted graph's motion types, and its root from them, from the networks
    // `--motion` names; then the sleeves slide (`infer::sleeve`, unless `--no-sleeve-rule`).
    let mut sleeves: Vec<Vec<usize>> = Vec::with_capacity(predictions.len());
    for ((p, e), ((sample, _, _), (parts, node_parts))) in predictions.iter_mut().zip(&pred_examples).zip(
        subs.iter()
            .zip(predicted.iter().zip(&node_parts))
            .filter(|(_, (parts, _))| !parts.is_empty()),
    ) {
        let seg_p: Vec<[f32; 4]> = parts.iter().map(|part| part.motion_p).collect();
        crate::learn::motion::fuse_prediction(args.motion, p, &e.edges, &seg_p, node_parts);
        let slid = if args.no_sleeve_rule {
            Vec::new()
        } else {
            let members: Vec<Vec<[f32; 3]>> = node_parts
                .iter()
                .map(|&k| {
                    parts[k]
                        .points
                        .iter()
                        .map(|&i| sample.cloud.points[i as usize])
                        .collect()
                })
                .collect();
            let members: Vec<&[[f32; 3]]> = members.iter().map(Vec::as_slice).collect();
            crate::infer::sleeve::slide_sleeves(&mut p.motion, &p.tree.parent, &members)
        };
        totals.sleeves += slid.len();
        sleeves.push(slid);
    }
    let mut next = 0;
    for ((((truth, (sample, _, cloud_index)), parts), matching), truth_part_ids) in truth_examples
        .iter()
        .zip(&subs)
        .zip(&predicted)
        .zip(&matchings)
        .zip(&truth_parts)
    {
        let truth_graph = GraphTruth {
            motion: truth.motion.clone(),
            tree: truth.tree.clone(),
            candidates: truth.edges.clone(),
        };
        if parts.is_empty() {
            // Nothing segmented: every node and the root are wrong, the tree empty.
            totals.structure.each(&truth.category, |e| {
                e.objects += 1;
                e.root_wrong += 1;
                e.nodes += truth.nodes();
                e.type_wrong += truth.nodes();
            });
            continue;
        }
        let (e, p, slid) = (&pred_examples[next], &predictions[next], &sleeves[next]);
        next += 1;
        totals.structure.each(&truth.category, |errors| {
            errors.add_matched(&truth_graph, p, &e.edges, matching)
        });
        // Joints: each predicted part labelled with its matched true part's id (unmatched
        // parts with ids no true part has), node k being predicted part k.
        let gt_id: Vec<u16> = (0..parts.len())
            .map(|k| {
                matching
                    .get(k)
                    .copied()
                    .flatten()
                    .map_or(u16::MAX - 1 - k as u16, |t| truth_part_ids[t])
            })
            .collect();
        let mut labels = vec![u16::MAX; sample.cloud.points.len()];
        for (k, part) in parts.iter().enumerate() {
            for &i in &part.points {
                labels[i as usize] = gt_id[k];
            }
        }
        totals.joints.add(
            &graph_net.joints,
            &sample.record,
            &sample.cloud.points,
            &labels,
            &gt_id,
            &p.tree.parent,
            &p.motion,
        );
        if let Some(d) = dumps.as_deref_mut() {
            d.end_to_end(&serde_json::json!({
                "object_id": sample.record.object_id,
                "pose_index": sample.record.pose_index,
                "category": truth.category,
                "data_type": data_type,
                "segmentation": "predicted",
                "seg_points": seg_config.points,
                "seg_point_indices": cloud_index,
                "predicted": {
                    "parts": parts,
                    "matched_truth_node": matching,
                    "motion": p.motion,
                    "sleeves": slid,
                    "gnn_motion_p": p.motion_p,
                    "root": p.root,
                    "root_p": p.root_p,
                    "parent": p.tree.parent,
                    "edges": e.edges.iter().zip(p.p_exist.iter().zip(&p.p_a_parent)).map(|(&(a, b), (&pe, &pd))| serde_json::json!({ "a": a, "b": b, "p_exist": pe, "p_a_parent": pd })).collect::<Vec<_>>(),
                },
                "truth": { "parts": truth_part_ids, "motion": truth.motion, "root": truth.tree.root, "parent": truth.tree.parent },
            }))?;
        }
    }
    Ok(())
}
