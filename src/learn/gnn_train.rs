//! Training and inference of the kinematic graph network on ground-truth segmentation.
//!
//! Each stored sample becomes a `GnnExample`: the pre-trained part encoder's latent per node
//! (the encoder is frozen: its features are computed once), the node's centroid and extent
//! in the object's normalised frame (centre of the parts' bounding box at 0, half-diagonal
//! 1), the candidate edges and the labels. Training: Adam (lr 1e-3), loss = motion
//! cross-entropy + root cross-entropy (softmax over each graph's nodes) + edge-existence BCE
//! over all candidate edges + edge-direction BCE over the tree edges. Optional augmentation
//! rotates the layout about the object's z (up) axis and jitters its scale per axis.

use burn::config::Config;
use burn::data::dataset::Dataset;
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::ae::PointNetEncoder;
use super::checkpoint::{append_line, seeded, Checkpoint};
use super::data::epoch_order;
use super::gnn::{
    bce_with_logits, cross_entropy, root_loss, root_probabilities, GnnConfig, GraphBatch, KinematicGnn, GEOMETRY,
    MOTION_CLASSES,
};
use super::graph_data::{rotated_about_z, GraphExample, NodeInput};
use super::hierarchy::{mst_over_candidates, Tree};
use super::metrics::GraphPrediction;
use crate::kinematics::pose::derive_seed;

/// A graph example with its node latents computed.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GnnExample {
    pub category: String,
    /// Each node's latent, of its points as they are (nodes x latent).
    pub latents: Vec<f32>,
    /// For training with `rotations` R > 1: the latents of each node's points rotated about z
    /// by 2 pi k / R, k = 1..R (R - 1 blocks of nodes x latent); empty otherwise.
    pub rotated_latents: Vec<Vec<f32>>,
    /// For training with `mirror`: the latents of each node's points mirrored left to right
    /// (y to -y) and then rotated about z by 2 pi k / R, k = 0..R (R blocks); empty otherwise.
    pub mirrored_latents: Vec<Vec<f32>>,
    pub geometry: Vec<[f32; GEOMETRY]>,
    pub edges: Vec<(usize, usize)>,
    pub edge_in_tree: Vec<bool>,
    pub edge_first_is_parent: Vec<bool>,
    pub motion: Vec<u8>,
    pub tree: Tree,
}

impl GnnExample {
    pub fn nodes(&self) -> usize {
        self.geometry.len()
    }
}

/// Centroid and extent of each node in the object's normalised frame.
pub fn normalised_geometry(nodes: &[NodeInput]) -> Vec<[f32; GEOMETRY]> {
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    for n in nodes {
        for k in 0..3 {
            lo[k] = lo[k].min(n.centroid[k] - 0.5 * n.extent[k]);
            hi[k] = hi[k].max(n.centroid[k] + 0.5 * n.extent[k]);
        }
    }
    let centre: [f32; 3] = [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]));
    let scale = (0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum::<f32>().sqrt().max(1e-9) * 0.5;
    nodes
        .iter()
        .map(|n| {
            [
                (n.centroid[0] - centre[0]) / scale,
                (n.centroid[1] - centre[1]) / scale,
                (n.centroid[2] - centre[2]) / scale,
                n.extent[0] / scale,
                n.extent[1] / scale,
                n.extent[2] / scale,
            ]
        })
        .collect()
}

/// Encodes every node of `examples` with the (frozen) part encoder, `chunk` parts at a time;
/// with `rotations` R > 1 also each node's points rotated about z by 2 pi k / R, k = 1..R
/// (`GnnExample::rotated_latents`, what the layout augmentation turns the graph by); with
/// `mirror` also each node's points mirrored (y to -y) and rotated by 2 pi k / R, k = 0..R
/// (`GnnExample::mirrored_latents`).
pub fn encode(
    encoder: &PointNetEncoder,
    examples: Vec<GraphExample>,
    latent: usize,
    rotations: usize,
    mirror: bool,
    device: &Device,
) -> Vec<GnnExample> {
    // 128 parts of 256 points: the widest activation (256 features) is 32 MiB.
    const CHUNK: usize = 128;
    let parts: Vec<&NodeInput> = examples.iter().flat_map(|e| &e.nodes).collect();
    let encode_all = |angle: f32, mirrored: bool| -> Vec<f32> {
        let mut latents: Vec<f32> = Vec::with_capacity(parts.len() * latent);
        for chunk in parts.chunks(CHUNK) {
            let n = chunk[0].points.len();
            let flat: Vec<f32> = chunk
                .iter()
                .flat_map(|p| {
                    let points = if mirrored {
                        mirrored_in_y(&p.points)
                    } else {
                        p.points.clone()
                    };
                    if angle == 0.0 {
                        points
                    } else {
                        rotated_about_z(&points, angle)
                    }
                })
                .flatten()
                .collect();
            let x = Tensor::<3>::from_data(TensorData::new(flat, [chunk.len(), n, 3]), device);
            latents.extend(encoder.forward(x).into_data().try_to_vec::<f32>().expect("f32 latents"));
        }
        latents
    };
    let latents = encode_all(0.0, false);
    let rotated: Vec<Vec<f32>> = (1..rotations.max(1))
        .map(|k| encode_all(rotation_angle(k, rotations), false))
        .collect();
    let mirrored: Vec<Vec<f32>> = if mirror {
        (0..rotations.max(1))
            .map(|k| encode_all(rotation_angle(k, rotations.max(1)), true))
            .collect()
    } else {
        Vec::new()
    };
    let mut offset = 0;
    examples
        .into_iter()
        .map(|e| {
            let n = e.nodes.len();
            let block = |l: &[f32]| l[offset * latent..(offset + n) * latent].to_vec();
            let out = GnnExample {
                category: e.category,
                latents: block(&latents),
                rotated_latents: rotated.iter().map(|l| block(l)).collect(),
                mirrored_latents: mirrored.iter().map(|l| block(l)).collect(),
                geometry: normalised_geometry(&e.nodes),
                edges: e.edges,
                edge_in_tree: e.edge_in_tree,
                edge_first_is_parent: e.edge_first_is_parent,
                motion: e.motion,
                tree: e.tree,
            };
            offset += n;
            out
        })
        .collect()
}

/// `points` mirrored left to right: y to -y.
fn mirrored_in_y(points: &[[f32; 3]]) -> Vec<[f32; 3]> {
    points.iter().map(|p| [p[0], -p[1], p[2]]).collect()
}

/// The k-th of `rotations` angles about z: 2 pi k / rotations.
fn rotation_angle(k: usize, rotations: usize) -> f32 {
    std::f32::consts::TAU * k as f32 / rotations as f32
}

/// A layout rotated about z by `angle` and scaled per axis by `s`.
fn transform(geometry: &[[f32; GEOMETRY]], angle: f32, s: [f32; 3]) -> Vec<[f32; GEOMETRY]> {
    let (sin, cos) = angle.sin_cos();
    geometry
        .iter()
        .map(|g| {
            let (x, y) = (cos * g[0] - sin * g[1], sin * g[0] + cos * g[1]);
            // The axis-aligned box around the rotated box.
            let (ex, ey) = (cos.abs() * g[3] + sin.abs() * g[4], sin.abs() * g[3] + cos.abs() * g[4]);
            [x * s[0], y * s[1], g[2] * s[2], ex * s[0], ey * s[1], g[5] * s[2]]
        })
        .collect()
}

/// `example` augmented from `seed` (one seed per example and epoch, so a graph's augmentation
/// does not depend on the batch it falls in): its layout rotated about z and scaled per axis
/// in [0.9, 1.1]. With rotated latents (R - 1 of them) the angle is one of the R encoded
/// ones, 2 pi k / R, and the nodes' latents are those of their points turned the same way;
/// without, the angle is uniform and only the layout turns. With mirrored latents, half the
/// graphs (a coin of the same seed) are mirrored left to right first: the layout's y negated
/// and the nodes' latents those of their points mirrored, then turned.
pub fn augmented(mut example: GnnExample, seed: u64) -> GnnExample {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let rotations = example.rotated_latents.len() + 1;
    let (k, angle) = if rotations > 1 {
        let k = rng.random_range(0..rotations);
        (k, rotation_angle(k, rotations))
    } else {
        (0, rng.random_range(0.0..std::f32::consts::TAU))
    };
    // Drawn after the angle, so that a run without mirrored latents draws as before.
    let mirror = !example.mirrored_latents.is_empty() && rng.random_bool(0.5);
    if mirror {
        // `encode` wrote one mirrored block per turn: the k-th is this turn's.
        example.latents = std::mem::take(&mut example.mirrored_latents[k]);
        for g in &mut example.geometry {
            g[1] = -g[1];
        }
    } else if k > 0 {
        example.latents = std::mem::take(&mut example.rotated_latents[k - 1]);
    }
    example.rotated_latents = Vec::new();
    example.mirrored_latents = Vec::new();
    let s: [f32; 3] = [
        rng.random_range(0.9..1.1),
        rng.random_range(0.9..1.1),
        rng.random_range(0.9..1.1),
    ];
    example.geometry = transform(&example.geometry, angle, s);
    example
}

/// A batch on the device: inputs and targets.
pub struct Batch {
    pub graph: GraphBatch,
    pub latents: Tensor<2>,
    pub geometry: Tensor<2>,
    motion_one_hot: Tensor<2>,
    membership: Tensor<2>,
    root_one_hot: Tensor<2>,
    /// 1 for tree edges: the existence target, and the mask of the direction loss.
    edge_in_tree: Tensor<2>,
    edge_first_parent: Tensor<2>,
    all_edges: Tensor<2>,
}

/// burn `Batcher`: graph examples to one disjoint-union graph on the device.
#[derive(Debug, Clone)]
pub struct GnnBatcher {
    pub latent: usize,
}

impl burn::data::dataloader::batcher::Batcher<GnnExample, Batch> for GnnBatcher {
    fn batch(&self, items: Vec<GnnExample>, device: &Device) -> Batch {
        make_batch(&items.iter().collect::<Vec<_>>(), self.latent, device)
    }
}

pub fn make_batch(examples: &[&GnnExample], latent: usize, device: &Device) -> Batch {
    let nodes: usize = examples.iter().map(|e| e.nodes()).sum();
    let graphs = examples.len();
    let (mut latents, mut geometry, mut motion) = (
        Vec::with_capacity(nodes * latent),
        Vec::with_capacity(nodes * GEOMETRY),
        vec![0f32; nodes * MOTION_CLASSES],
    );
    let (mut membership, mut root) = (vec![0f32; graphs * nodes], vec![0f32; graphs * nodes]);
    let (mut edges, mut graph_of) = (Vec::new(), Vec::with_capacity(nodes));
    let (mut exists, mut first_parent) = (Vec::new(), Vec::new());
    let mut offset = 0;
    for (g, e) in examples.iter().enumerate() {
        latents.extend_from_slice(&e.latents);
        geometry.extend(e.geometry.iter().flatten());
        for (i, &m) in e.motion.iter().enumerate() {
            motion[(offset + i) * MOTION_CLASSES + (m as usize).min(MOTION_CLASSES - 1)] = 1.0;
            membership[g * nodes + offset + i] = 1.0;
            graph_of.push(g);
        }
        root[g * nodes + offset + e.tree.root] = 1.0;
        for (k, &(a, b)) in e.edges.iter().enumerate() {
            edges.push((offset + a, offset + b));
            exists.push(e.edge_in_tree[k] as u8 as f32);
            first_parent.push(e.edge_first_is_parent[k] as u8 as f32);
        }
        offset += e.nodes();
    }
    let f2 = |v: Vec<f32>, shape: [usize; 2]| Tensor::<2>::from_data(TensorData::new(v, shape), device);
    let e = edges.len();
    Batch {
        graph: GraphBatch {
            nodes,
            edges,
            graph_of,
            graphs,
        },
        latents: f2(latents, [nodes, latent]),
        geometry: f2(geometry, [nodes, GEOMETRY]),
        motion_one_hot: f2(motion, [nodes, MOTION_CLASSES]),
        membership: f2(membership, [graphs, nodes]),
        root_one_hot: f2(root, [graphs, nodes]),
        edge_in_tree: f2(exists, [e, 1]),
        edge_first_parent: f2(first_parent, [e, 1]),
        all_edges: Tensor::<2>::ones([e, 1], device),
    }
}

/// The four losses of a batch, summed; also returned one by one (motion, root, exist, dir).
pub fn batch_loss(net: &KinematicGnn, batch: &Batch) -> (Tensor<1>, [f32; 4]) {
    let out = net.forward(batch.latents.clone(), batch.geometry.clone(), &batch.graph);
    let motion = cross_entropy(out.motion, batch.motion_one_hot.clone());
    let root = root_loss(out.root, batch.membership.clone(), batch.root_one_hot.clone());
    let mut total = motion.clone() + root.clone();
    let mut parts = [motion.into_scalar::<f32>(), root.into_scalar::<f32>(), 0.0, 0.0];
    if !batch.graph.edges.is_empty() {
        let exist = bce_with_logits(out.exist, batch.edge_in_tree.clone(), batch.all_edges.clone());
        let dir = bce_with_logits(
            out.direction,
            batch.edge_first_parent.clone(),
            batch.edge_in_tree.clone(),
        );
        parts[2] = exist.clone().into_scalar();
        parts[3] = dir.clone().into_scalar();
        total = total + exist + dir;
    }
    (total, parts)
}

/// How the graph network is trained (`[gnn.train]` of a train config file). Every field
/// documents its default.
#[derive(Config, Debug, PartialEq)]
pub struct GnnTrainOptions {
    /// Default: 30.
    #[config(default = 30)]
    pub epochs: usize,
    /// Graphs per step. Default: 16.
    #[config(default = 16)]
    pub batch: usize,
    /// Adam's learning rate. Default: 1e-3.
    #[config(default = 1e-3)]
    pub lr: f64,
    /// Rotate each graph's layout about z by a random angle and jitter its scale per axis
    /// (seeded per graph and epoch). Default: true (see the README's training table: it gains
    /// on the catalog's test split and more on real objects, whose up axis and proportions
    /// differ from the catalog's).
    #[config(default = true)]
    pub augment: bool,
    /// With `augment`: how many rotations about z each node's points are encoded at (2 pi k /
    /// R, k = 0..R), the layout turning with them, so that a node's latent faces the way its
    /// part does; 1 turns only the layout, by a uniform angle, over the latents of the parts as
    /// they are. Default: 8 (README, "Why real objects fail").
    #[config(default = 8)]
    pub rotations: usize,
    /// With `augment`: mirror half the graphs left to right (y to -y, layout and the nodes'
    /// points alike, each node's points encoded mirrored at every rotation) before turning
    /// them: a door hinged on the left is seen hinged on the right too. Default: false.
    #[config(default = false)]
    pub mirror: bool,
    /// Seed of batches and augmentation. Default: 0.
    #[config(default = 0)]
    pub seed: u64,
    /// Networks trained (member k from seed + k: its own initialisation, batches and
    /// augmentation, over the same encoded graphs) whose probabilities `predict` averages.
    /// Default: 3 (README, "Training and evaluation": one seed of the three-category catalog
    /// took five test chairs' seats for their roots, Tree F1 91.55 against 99.43-99.50 for the
    /// other two; the three together gain on every head).
    #[config(default = 3)]
    pub members: usize,
}

/// The run folder's stage of ensemble member `k`: `gnn` for the first (as a one-network run
/// has it), `gnn/member-K` for the others.
pub fn member_stage(k: usize) -> String {
    if k == 0 {
        "gnn".to_string()
    } else {
        format!("gnn/member-{k}")
    }
}

impl Default for GnnTrainOptions {
    fn default() -> Self {
        Self::new()
    }
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct GnnEpochLog {
    pub stage: String,
    pub epoch: usize,
    pub loss: f64,
    /// Mean motion, root, existence and direction losses.
    pub parts: [f64; 4],
    pub steps: usize,
    pub graphs_per_s: f64,
}

/// Trains (or resumes) ensemble member `member` of the graph network in
/// `run_dir/<member_stage(member)>/` on `examples` (any burn `Dataset`, e.g. a `DiskDataset`
/// streamed from disk), from seed `opts.seed + member`; one `GnnEpochLog` per epoch to
/// `run_dir/metrics.jsonl`.
#[allow(clippy::too_many_arguments)]
pub fn train_gnn<E: std::error::Error + Send + Sync + 'static>(
    examples: &impl Dataset<GnnExample, E>,
    config: &GnnConfig,
    opts: &GnnTrainOptions,
    member: usize,
    run_dir: &std::path::Path,
    device: &Device,
    mut on_step: impl FnMut(usize, usize, f64),
    mut on_epoch: impl FnMut(&GnnEpochLog),
) -> anyhow::Result<Vec<GnnEpochLog>> {
    use burn::data::dataloader::batcher::Batcher;
    anyhow::ensure!(
        !examples.is_empty(),
        "no training graphs: the dataset's train split has no sample with parts"
    );
    let stage = member_stage(member);
    let checkpoint = Checkpoint::create(run_dir, &stage)?;
    let opts = &GnnTrainOptions {
        seed: opts.seed + member as u64,
        ..opts.clone()
    };
    let device = device.clone().autodiff();
    let net = seeded(&device, derive_seed(opts.seed, &[0x676e6e]), || {
        KinematicGnn::new(config, &device)
    });
    let optim = burn::optim::AdamConfig::new().init();
    let (mut net, mut optim, start) = checkpoint.resume(net, optim, config)?;
    let batcher = GnnBatcher { latent: config.latent };
    let mut logs = Vec::new();
    for epoch in start..opts.epochs {
        let clock = std::time::Instant::now();
        let (mut sum, mut part_sums, mut steps) = (0.0, [0.0f64; 4], 0);
        for chunk in epoch_order(examples.len(), opts.seed, &[0x676e6e], epoch).chunks(opts.batch.max(1)) {
            let mut items = Vec::with_capacity(chunk.len());
            for &i in chunk {
                let example = examples.get(i)?;
                items.push(if opts.augment {
                    augmented(example, derive_seed(opts.seed, &[0x676e6e, epoch as u64, i as u64]))
                } else {
                    example
                });
            }
            let batch = batcher.batch(items, &device);
            let (loss, parts) = batch_loss(&net, &batch);
            let value = loss.clone().into_scalar::<f32>() as f64;
            let grads = burn::optim::GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(opts.lr, net, grads);
            sum += value;
            for k in 0..4 {
                part_sums[k] += parts[k] as f64;
            }
            steps += 1;
            on_step(epoch, steps, value);
        }
        let secs = clock.elapsed().as_secs_f64();
        let n = steps.max(1) as f64;
        let log = GnnEpochLog {
            stage: stage.clone(),
            epoch,
            loss: sum / n,
            parts: part_sums.map(|s| s / n),
            steps,
            graphs_per_s: examples.len() as f64 / secs.max(1e-9),
        };
        checkpoint.save(&net, &optim, config, epoch + 1)?;
        append_line(&run_dir.join("metrics.jsonl"), &serde_json::to_string(&log)?)?;
        on_epoch(&log);
        logs.push(log);
    }
    Ok(logs)
}

/// Predictions for `examples` (any device; `nets` without autodiff for speed) from an
/// ensemble (one network or more, `load_gnn`), `batch` graphs at a time: every head's
/// probabilities averaged over the members (motion softmax, root softmax over each graph's
/// nodes, sigmoid edge probabilities), then argmax motion, the root (`root_node`) and the MST
/// tree from it. One member gives that network's own predictions.
pub fn predict(
    nets: &[KinematicGnn],
    examples: &[GnnExample],
    latent: usize,
    batch: usize,
    device: &Device,
) -> Vec<GraphPrediction> {
    assert!(!nets.is_empty(), "an ensemble of no graph network");
    let mut out = Vec::with_capacity(examples.len());
    for chunk in examples.chunks(batch.max(1)) {
        let picked: Vec<&GnnExample> = chunk.iter().collect();
        let b = make_batch(&picked, latent, device);
        let (mut motion_p, mut p_root, mut exist, mut dir) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for net in nets {
            let o = net.forward(b.latents.clone(), b.geometry.clone(), &b.graph);
            let logits: Vec<f32> = o.motion.into_data().try_to_vec().expect("f32");
            let root: Vec<f32> = o.root.into_data().try_to_vec().expect("f32");
            let m: Vec<[f32; 4]> = logits
                .chunks(MOTION_CLASSES)
                .map(crate::learn::motion::softmax4)
                .collect();
            let r = root_probabilities(&root, &b.graph);
            let (x, d): (Vec<f32>, Vec<f32>) = if b.graph.edges.is_empty() {
                (Vec::new(), Vec::new())
            } else {
                (
                    sigmoid(o.exist).into_data().try_to_vec().expect("f32"),
                    sigmoid(o.direction).into_data().try_to_vec().expect("f32"),
                )
            };
            if motion_p.is_empty() {
                (motion_p, p_root, exist, dir) = (m, r, x, d);
            } else {
                for (sum, q) in motion_p.iter_mut().zip(&m) {
                    for c in 0..MOTION_CLASSES {
                        sum[c] += q[c];
                    }
                }
                for (sum, q) in [(&mut p_root, &r), (&mut exist, &x), (&mut dir, &d)] {
                    sum.iter_mut().zip(q).for_each(|(a, b)| *a += b);
                }
            }
        }
        let members = nets.len() as f32;
        motion_p
            .iter_mut()
            .for_each(|p| p.iter_mut().for_each(|q| *q /= members));
        for v in [&mut p_root, &mut exist, &mut dir] {
            v.iter_mut().for_each(|q| *q /= members);
        }
        let (mut node0, mut edge0) = (0, 0);
        for e in chunk {
            let n = e.nodes();
            let motion_p: Vec<[f32; 4]> = motion_p[node0..node0 + n].to_vec();
            let motion_n: Vec<u8> = motion_p.iter().map(|p| argmax(p) as u8).collect();
            let root_p = p_root[node0..node0 + n].to_vec();
            let root_n = root_node(&root_p, &motion_p);
            let p_exist: Vec<f64> = exist[edge0..edge0 + e.edges.len()].iter().map(|&p| p as f64).collect();
            let p_a_parent: Vec<f64> = dir[edge0..edge0 + e.edges.len()].iter().map(|&p| p as f64).collect();
            let tree = mst_over_candidates(n, root_n, &e.edges, &p_exist);
            out.push(GraphPrediction {
                motion: motion_n,
                motion_p,
                root: root_n,
                root_p,
                p_exist,
                p_a_parent,
                tree,
            });
            node0 += n;
            edge0 += e.edges.len();
        }
    }
    out
}

/// The root of a predicted graph: the node with the largest product of the root head's
/// probability and the motion head's probability that the part is static.
///
/// The root is the one part that does not move: parts are links grouped over fixed joints,
/// so every other part hangs from a moving joint (in the catalog and in PartNet-Mobility
/// alike, every graph has exactly one static part and it is the root). The two heads are
/// trained apart, and the root head alone took a swivel chair's seat for its root where the
/// motion head called the base static and the seat moving (README, "Training and
/// evaluation"). Ties go to the first node; probabilities are floored at 1e-30 so that
/// two tiny ones still order.
pub fn root_node(root_p: &[f32], motion_p: &[[f32; 4]]) -> usize {
    let score = |i: usize| (root_p[i].max(1e-30) as f64).ln() + (motion_p[i][0].max(1e-30) as f64).ln();
    (0..root_p.len()).fold(0, |best, i| if score(i) > score(best) { i } else { best })
}

/// Index of the largest value (the first of equals).
pub fn argmax(values: &[f32]) -> usize {
    values
        .iter()
        .enumerate()
        .fold(
            (0, f32::NEG_INFINITY),
            |(bi, bv), (i, &v)| if v > bv { (i, v) } else { (bi, bv) },
        )
        .0
}

/// How many ensemble members `run_dir/config.json` says its gnn stage trained
/// (`gnn.train.members`). Where it says nothing (no config.json, or one written by other
/// stages: a gnn stage copied into another run's folder, `cp -r K/gnn RUN/`, brings its
/// members but not the record that counts them), the members present: `gnn/member-1`, ...
/// in turn while each has its state (1 for a run written before ensembles).
pub fn recorded_members(run_dir: &std::path::Path) -> usize {
    let recorded = std::fs::read_to_string(run_dir.join("config.json"))
        .ok()
        .and_then(|text| serde_json::from_str::<serde_json::Value>(&text).ok())
        .and_then(|v| v["gnn"]["train"]["members"].as_u64());
    match recorded {
        Some(m) => m.max(1) as usize,
        None => {
            1 + (1..)
                .take_while(|&k| run_dir.join(member_stage(k)).join("state.json").exists())
                .count()
        }
    }
}

/// Loads the trained graph network of `run_dir`: the `recorded_members` ensemble members
/// (`gnn/`, `gnn/member-1/`, ...), each trained as far as the first; a member that is missing
/// or not (an interrupted `train`) is an error naming it.
pub fn load_gnn(run_dir: &std::path::Path, device: &Device) -> anyhow::Result<(Vec<KinematicGnn>, GnnConfig)> {
    let build = |c: &GnnConfig| KinematicGnn::new(c, device);
    let (net, config, epochs) = Checkpoint::load_trained(run_dir, "gnn", build)?;
    let mut nets = vec![net];
    for k in 1..recorded_members(run_dir) {
        let stage = member_stage(k);
        let (net, member_config, member_epochs) = Checkpoint::load_trained(run_dir, &stage, build)?;
        anyhow::ensure!(
            member_config == config && member_epochs == epochs,
            "{}: ensemble member {k} has {member_epochs} epochs of {member_config:?}, the first {epochs} of {config:?}; \
             finish it with `khfarm train --stage gnn`",
            run_dir.join(&stage).display(),
        );
        nets.push(net);
    }
    Ok((nets, config))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::metrics::tree_f1;
    use burn::data::dataset::InMemDataset;
    use rand::seq::SliceRandom;

    /// A graph whose labels the network can only learn from its inputs: random latents and
    /// layouts, a chain tree with the root at a random node, every pair a candidate edge.
    fn random_example(rng: &mut ChaCha8Rng, nodes: usize, latent: usize) -> GnnExample {
        let root = rng.random_range(0..nodes);
        let mut order: Vec<usize> = (0..nodes).collect();
        order.shuffle(rng);
        order.retain(|&n| n != root);
        order.insert(0, root);
        let mut parent = vec![None; nodes];
        for w in order.windows(2) {
            parent[w[1]] = Some(w[0]);
        }
        let tree = Tree { root, parent };
        let mut edges = Vec::new();
        for a in 0..nodes {
            for b in a + 1..nodes {
                edges.push((a, b));
            }
        }
        let edge_in_tree = edges
            .iter()
            .map(|&(a, b)| tree.parent[b] == Some(a) || tree.parent[a] == Some(b))
            .collect();
        let edge_first_is_parent = edges.iter().map(|&(a, b)| tree.parent[b] == Some(a)).collect();
        GnnExample {
            category: "Test".into(),
            latents: (0..nodes * latent).map(|_| rng.random_range(-1.0..1.0)).collect(),
            rotated_latents: Vec::new(),
            mirrored_latents: Vec::new(),
            geometry: (0..nodes)
                .map(|_| [0; GEOMETRY].map(|_| rng.random_range(-1.0..1.0)))
                .collect(),
            edges,
            edge_in_tree,
            edge_first_is_parent,
            // As in every object: the root is the one static part.
            motion: (0..nodes)
                .map(|n| if n == root { 0 } else { rng.random_range(1..4u8) })
                .collect(),
            tree,
        }
    }

    // With R rotated latent blocks, the augmentation turns the layout by the angle of the
    // block it takes: node latents v = k come with a layout turned by 2 pi k / R.
    #[test]
    fn augmentation_turns_the_layout_with_the_latents_it_picks() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut example = random_example(&mut rng, 1, 1);
        example.geometry = vec![[1.0, 0.0, 0.5, 0.2, 0.1, 0.3]];
        example.latents = vec![0.0];
        example.rotated_latents = vec![vec![1.0], vec![2.0], vec![3.0]];
        let mut seen = [false; 4];
        for seed in 0..64 {
            let a = augmented(example.clone(), seed);
            assert!(a.rotated_latents.is_empty());
            let k = a.latents[0] as usize;
            seen[k] = true;
            let angle = std::f32::consts::FRAC_PI_2 * k as f32;
            let g = a.geometry[0];
            // Per-axis scale in [0.9, 1.1]: the direction is the rotated (1, 0) up to it.
            let (x, y) = (angle.cos(), angle.sin());
            assert!(
                (g[0] - x).abs() <= 0.1 + 1e-5 && (g[1] - y).abs() <= 0.1 + 1e-5,
                "k {k}: {g:?}"
            );
            // A quarter turn swaps the box's x and y extents.
            let (ex, ey) = if k.is_multiple_of(2) { (0.2, 0.1) } else { (0.1, 0.2) };
            assert!(
                (g[3] / ex - 1.0).abs() <= 0.1 + 1e-4 && (g[4] / ey - 1.0).abs() <= 0.1 + 1e-4,
                "k {k}: {g:?}"
            );
        }
        assert_eq!(seen, [true; 4], "every rotation is drawn");
    }

    /// A seeded encoder of 8 latents, and 32 seeded points in the unit cube about 0.
    fn one_part_encoder_and_points() -> (Device, PointNetEncoder, Vec<[f32; 3]>) {
        let device = Device::flex();
        let encoder = seeded(&device, 3, || PointNetEncoder::new(8, &device));
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let points = (0..32)
            .map(|_| [0; 3].map(|_| rng.random_range(-0.5f32..0.5)))
            .collect();
        (device, encoder, points)
    }

    /// A graph of one part with `points`.
    fn graph(points: Vec<[f32; 3]>) -> GraphExample {
        use crate::learn::graph_data::NodeInput;
        GraphExample {
            object_id: "o".into(),
            pose_index: 0,
            category: "Test".into(),
            data_type: "clean".into(),
            nodes: vec![NodeInput {
                part: 0,
                points,
                centroid: [0.0; 3],
                extent: [1.0; 3],
            }],
            edges: Vec::new(),
            edge_in_tree: Vec::new(),
            edge_first_is_parent: Vec::new(),
            motion: vec![0],
            tree: Tree {
                root: 0,
                parent: vec![None],
            },
        }
    }

    // With mirrored latents, half the graphs are mirrored: their layout's y negated before the
    // turn, and their latents the mirrored block of the same angle.
    #[test]
    fn mirroring_negates_y_before_the_turn_and_takes_the_mirrored_latents() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut example = random_example(&mut rng, 1, 1);
        example.geometry = vec![[1.0, 0.5, 0.5, 0.2, 0.1, 0.3]];
        example.latents = vec![0.0];
        example.rotated_latents = vec![vec![1.0], vec![2.0], vec![3.0]];
        example.mirrored_latents = vec![vec![10.0], vec![11.0], vec![12.0], vec![13.0]];
        let mut seen = [[false; 4]; 2];
        for seed in 0..128 {
            let a = augmented(example.clone(), seed);
            assert!(a.rotated_latents.is_empty() && a.mirrored_latents.is_empty());
            let v = a.latents[0] as usize;
            let (mirrored, k) = if v >= 10 { (true, v - 10) } else { (false, v) };
            seen[mirrored as usize][k] = true;
            let y0 = if mirrored { -0.5f32 } else { 0.5 };
            let angle = std::f32::consts::FRAC_PI_2 * k as f32;
            let (x, y) = (angle.cos() - angle.sin() * y0, angle.sin() + angle.cos() * y0);
            let g = a.geometry[0];
            assert!(
                (g[0] - x).abs() <= 0.11 * x.abs() + 1e-5 && (g[1] - y).abs() <= 0.11 * y.abs() + 1e-5,
                "mirrored {mirrored}, k {k}: {g:?} against ({x}, {y})"
            );
        }
        assert_eq!(seen, [[true; 4]; 2], "every rotation is drawn, mirrored and not");
        // Without mirrored latents the draws are those of before: the same angle and scales.
        let mut plain = example.clone();
        plain.mirrored_latents = Vec::new();
        let a = augmented(plain.clone(), 7);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let k = rng.random_range(0..4usize);
        let s = [0; 3].map(|_| rng.random_range(0.9f32..1.1));
        let expected = transform(&plain.geometry, rotation_angle(k, 4), s);
        assert_eq!(a.geometry, expected);
    }

    // The k-th mirrored latents are the encoder's latents of the points mirrored in y and
    // then turned by 2 pi k / R; no mirror, no mirrored latents.
    #[test]
    fn mirrored_latents_encode_the_mirrored_turned_points() {
        let (device, encoder, points) = one_part_encoder_and_points();
        let four = encode(&encoder, vec![graph(points.clone())], 8, 4, true, &device);
        assert_eq!(four[0].mirrored_latents.len(), 4);
        assert!(encode(&encoder, vec![graph(points.clone())], 8, 4, false, &device)[0]
            .mirrored_latents
            .is_empty());
        let mirrored: Vec<[f32; 3]> = points.iter().map(|p| [p[0], -p[1], p[2]]).collect();
        for (k, angle) in [(0, 0.0), (1, std::f32::consts::FRAC_PI_2)] {
            let by_hand = encode(
                &encoder,
                vec![graph(rotated_about_z(&mirrored, angle))],
                8,
                1,
                false,
                &device,
            );
            let (a, b) = (&four[0].mirrored_latents[k], &by_hand[0].latents);
            assert!(
                a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5),
                "k {k}: {a:?} vs {b:?}"
            );
        }
        assert!(
            four[0].mirrored_latents[0]
                .iter()
                .zip(&four[0].latents)
                .any(|(x, y)| (x - y).abs() > 1e-4),
            "a mirror changes the latents"
        );
    }

    // The k-th rotated latents are the encoder's latents of the points turned by 2 pi k / R.
    #[test]
    fn rotated_latents_encode_the_turned_points() {
        let (device, encoder, points) = one_part_encoder_and_points();
        let four = encode(&encoder, vec![graph(points.clone())], 8, 4, false, &device);
        assert_eq!(four[0].rotated_latents.len(), 3);
        let turned = rotated_about_z(&points, std::f32::consts::PI);
        let one = encode(&encoder, vec![graph(turned)], 8, 1, false, &device);
        assert!(one[0].rotated_latents.is_empty());
        let (a, b) = (&four[0].rotated_latents[1], &one[0].latents);
        assert!(a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5), "{a:?} vs {b:?}");
        assert!(
            four[0].latents.iter().zip(b).any(|(x, y)| (x - y).abs() > 1e-4),
            "a turn changes the latents"
        );
    }

    // Overfitting a handful of graphs: the loss falls by more than 90% and the predicted
    // trees (MST from the predicted root) match the ground truth exactly.
    #[test]
    fn overfits_a_handful_of_graphs_to_tree_f1_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let config = GnnConfig {
            latent: 16,
            hidden: 32,
            levels: 3,
        };
        let examples: Vec<GnnExample> = (0..4).map(|k| random_example(&mut rng, 4 + k, config.latent)).collect();
        let tmp = tempfile::tempdir().unwrap();
        let opts = GnnTrainOptions {
            epochs: 300,
            batch: 4,
            lr: 3e-3,
            augment: false,
            rotations: 1,
            mirror: false,
            seed: 1,
            members: 1,
        };
        let logs = train_gnn(
            &InMemDataset::new(examples.clone()),
            &config,
            &opts,
            0,
            tmp.path(),
            &Device::flex(),
            |_, _, _| {},
            |_| {},
        )
        .unwrap();
        let (first, last) = (logs[0].loss, logs.last().unwrap().loss);
        assert!(last < 0.1 * first, "loss {first} -> {last}");
        let (net, _) = load_gnn(tmp.path(), &Device::flex()).unwrap();
        let predictions = predict(&net, &examples, config.latent, 4, &Device::flex());
        for (e, p) in examples.iter().zip(&predictions) {
            let identity: Vec<Option<usize>> = (0..e.nodes()).map(Some).collect();
            assert_eq!(
                tree_f1(&p.tree, &e.tree, &identity),
                1.0,
                "{:?} vs {:?}",
                p.tree,
                e.tree
            );
            assert_eq!(p.motion, e.motion);
        }
    }

    // The root head's favourite loses to a node that it rates lower when the motion head
    // calls that node static and the favourite moving; ties and underflow keep an order.
    #[test]
    fn the_root_is_the_likeliest_static_node() {
        let moving = [0.01, 0.9, 0.05, 0.04];
        let fixed = [0.95, 0.02, 0.02, 0.01];
        assert_eq!(root_node(&[0.7, 0.3], &[moving, fixed]), 1);
        assert_eq!(root_node(&[0.7, 0.3], &[fixed, fixed]), 0);
        // Both heads agree: nothing changes.
        assert_eq!(root_node(&[0.2, 0.8], &[moving, fixed]), 1);
        // A root head that is all but certain still wins over a weak static call.
        assert_eq!(root_node(&[0.999, 0.001], &[[0.4, 0.6, 0.0, 0.0], fixed]), 0);
        // Probabilities that underflow f32 are floored, not NaN: the first node wins ties.
        assert_eq!(root_node(&[0.0, 0.0, 1.0], &[[0.0; 4], [0.0; 4], [0.0; 4]]), 2);
        assert_eq!(root_node(&[0.0, 0.0], &[[0.0; 4], [0.0; 4]]), 0);
    }

    // Same data and seed, same training: the initialisation is seeded and batches are drawn
    // from seeds, so two runs log identical losses and write identical model files.
    #[test]
    fn training_is_reproducible_from_the_seed() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let config = GnnConfig {
            latent: 8,
            hidden: 16,
            levels: 3,
        };
        let examples: Vec<GnnExample> = (0..6)
            .map(|k| random_example(&mut rng, 3 + k % 3, config.latent))
            .collect();
        let opts = GnnTrainOptions {
            epochs: 3,
            batch: 2,
            lr: 1e-3,
            augment: true,
            rotations: 1,
            mirror: false,
            seed: 9,
            members: 1,
        };
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let la = train_gnn(
            &InMemDataset::new(examples.clone()),
            &config,
            &opts,
            0,
            a.path(),
            &Device::flex(),
            |_, _, _| {},
            |_| {},
        )
        .unwrap();
        let lb = train_gnn(
            &InMemDataset::new(examples.clone()),
            &config,
            &opts,
            0,
            b.path(),
            &Device::flex(),
            |_, _, _| {},
            |_| {},
        )
        .unwrap();
        assert_eq!(
            la.iter().map(|l| l.loss).collect::<Vec<_>>(),
            lb.iter().map(|l| l.loss).collect::<Vec<_>>()
        );
        // Every file of the two runs but the log (metrics.jsonl: it times each epoch), the model
        // and the optimizer state included, is byte-identical (burn's own parameter ids and
        // state order are not seeded: `checkpoint::seeded` and `checkpoint::write_optimizer`).
        let files = |dir: &std::path::Path| {
            let mut names = Vec::new();
            crate::store::collect_files(dir, dir, &mut names).unwrap();
            names.retain(|p| !p.ends_with("metrics.jsonl"));
            names.sort();
            names
        };
        assert!(files(a.path()).iter().any(|f| f.ends_with("optim.bin")));
        assert_eq!(files(a.path()), files(b.path()));
        for name in files(a.path()) {
            assert!(
                std::fs::read(a.path().join(&name)).unwrap() == std::fs::read(b.path().join(&name)).unwrap(),
                "{name} differs"
            );
        }
        let device = Device::flex();
        let (na, nb) = (
            load_gnn(a.path(), &device).unwrap().0,
            load_gnn(b.path(), &device).unwrap().0,
        );
        let (pa, pb) = (
            predict(&na, &examples, config.latent, 3, &device),
            predict(&nb, &examples, config.latent, 3, &device),
        );
        assert!(
            pa.iter()
                .zip(&pb)
                .all(|(x, y)| x.p_exist == y.p_exist && x.p_a_parent == y.p_a_parent && x.tree == y.tree),
            "predictions differ"
        );
    }

    // Member k of an ensemble is the network seed + k trains alone (same losses); the run's
    // config.json says how many members load; the ensemble's probabilities are the mean of
    // its members'; a member missing is an error naming it.
    #[test]
    fn an_ensemble_averages_members_trained_from_successive_seeds() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let config = GnnConfig {
            latent: 8,
            hidden: 16,
            levels: 2,
        };
        let examples: Vec<GnnExample> = (0..4)
            .map(|k| random_example(&mut rng, 3 + k % 2, config.latent))
            .collect();
        let opts = GnnTrainOptions {
            epochs: 2,
            batch: 2,
            lr: 1e-3,
            augment: true,
            rotations: 1,
            mirror: false,
            seed: 4,
            members: 2,
        };
        let data = InMemDataset::new(examples.clone());
        let train = |opts: &GnnTrainOptions, member: usize, dir: &std::path::Path| {
            train_gnn(&data, &config, opts, member, dir, &Device::flex(), |_, _, _| {}, |_| {})
                .unwrap()
                .iter()
                .map(|l| (l.stage.clone(), l.loss))
                .collect::<Vec<_>>()
        };
        let (run, alone) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        train(&opts, 0, run.path());
        let second = train(&opts, 1, run.path());
        assert!(run.path().join("gnn/member-1/model.bpk").exists());
        let seed5 = train(
            &GnnTrainOptions {
                seed: 5,
                ..opts.clone()
            },
            0,
            alone.path(),
        );
        assert_eq!(
            second.iter().map(|l| l.1).collect::<Vec<_>>(),
            seed5.iter().map(|l| l.1).collect::<Vec<_>>()
        );
        assert_eq!(second[0].0, "gnn/member-1");
        let device = Device::flex();
        // No config.json (the stage copied into another run's folder), or one of other stages:
        // the members present; one network where only the first is (a run before ensembles).
        assert_eq!(load_gnn(run.path(), &device).unwrap().0.len(), 2);
        std::fs::write(run.path().join("config.json"), r#"{"seg": {"clouds": 8}}"#).unwrap();
        assert_eq!(load_gnn(run.path(), &device).unwrap().0.len(), 2);
        assert_eq!(load_gnn(alone.path(), &device).unwrap().0.len(), 1);
        std::fs::write(run.path().join("config.json"), r#"{"gnn": {"train": {"members": 2}}}"#).unwrap();
        let (both, _) = load_gnn(run.path(), &device).unwrap();
        assert_eq!(both.len(), 2);
        let mean = predict(&both, &examples, config.latent, 3, &device);
        let one: Vec<Vec<GraphPrediction>> = both
            .iter()
            .map(|net| predict(std::slice::from_ref(net), &examples, config.latent, 3, &device))
            .collect();
        for (g, m) in mean.iter().enumerate() {
            let (a, b) = (&one[0][g], &one[1][g]);
            for k in 0..m.p_exist.len() {
                assert!((m.p_exist[k] - 0.5 * (a.p_exist[k] + b.p_exist[k])).abs() < 1e-6);
                assert!((m.p_a_parent[k] - 0.5 * (a.p_a_parent[k] + b.p_a_parent[k])).abs() < 1e-6);
            }
            for i in 0..m.root_p.len() {
                assert!((m.root_p[i] - 0.5 * (a.root_p[i] + b.root_p[i])).abs() < 1e-6);
                for c in 0..4 {
                    assert!((m.motion_p[i][c] - 0.5 * (a.motion_p[i][c] + b.motion_p[i][c])).abs() < 1e-6);
                }
            }
            assert!(m.tree.is_valid());
        }
        std::fs::write(run.path().join("config.json"), r#"{"gnn": {"train": {"members": 3}}}"#).unwrap();
        let Err(err) = load_gnn(run.path(), &device) else {
            panic!("a third member is missing")
        };
        let err = err.to_string();
        assert!(err.contains("gnn/member-2"), "{err}");
    }
}
