//! The kinematic graph network: node features (the pre-trained PointNet encoder's latent of
//! each part, with the part's centroid and extent in the object's normalised frame), three
//! GraphSAGE convolutions over the over-complete part graph, each followed by a learned
//! edge-contraction pooling (EdgePooling, Diehl 2019) whose unpooling brings the coarse
//! features back to the original nodes; every convolution's and pooling's output, unpooled,
//! is concatenated into one multi-scale feature per node. Heads: motion type (4 classes), root
//! score (softmax over a graph's nodes), edge existence (symmetric in the endpoints), edge
//! direction (antisymmetric: the logit that the first endpoint is the parent).
//!
//! Graphs of a batch are concatenated into one node set; edges never cross graphs, so neither
//! the convolutions nor the contractions mix them.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig, Relu};
use burn::tensor::activation::{log_softmax, sigmoid};
use burn::tensor::{Device, Int, Tensor, TensorData};

/// Sizes of the graph network (`[gnn.model]` of a train config file). Every field documents its
/// default.
#[derive(Config, Debug, PartialEq)]
pub struct GnnConfig {
    /// Node latent from the part encoder. Default: 128; `train` always takes the trained
    /// autoencoder's.
    #[config(default = 128)]
    pub latent: usize,
    /// Width of every convolution. Default: 64.
    #[config(default = 64)]
    pub hidden: usize,
    /// GraphSAGE + EdgePooling levels. Default: 3.
    #[config(default = 3)]
    pub levels: usize,
}

impl Default for GnnConfig {
    fn default() -> Self {
        Self::new()
    }
}

/// Centroid (3) and extent (3) per node.
pub const GEOMETRY: usize = 6;
pub const MOTION_CLASSES: usize = 4;

/// The structure of a batch of graphs (host side): node count, undirected edges between
/// node indices, and the graph of each node.
#[derive(Debug, Clone, PartialEq)]
pub struct GraphBatch {
    pub nodes: usize,
    pub edges: Vec<(usize, usize)>,
    pub graph_of: Vec<usize>,
    pub graphs: usize,
}

fn float2(values: Vec<f32>, shape: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::<2>::from_data(TensorData::new(values, shape), device)
}

fn index1(values: Vec<i64>, device: &Device) -> Tensor<1, Int> {
    let n = values.len();
    Tensor::<1, Int>::from_data(TensorData::new(values, [n]), device)
}

/// Row-normalised adjacency (mean over neighbours; a node without neighbours gets zeros).
fn mean_adjacency(nodes: usize, edges: &[(usize, usize)], device: &Device) -> Tensor<2> {
    let mut a = vec![0f32; nodes * nodes];
    let mut degree = vec![0f32; nodes];
    for &(i, j) in edges {
        if i != j && a[i * nodes + j] == 0.0 {
            a[i * nodes + j] = 1.0;
            a[j * nodes + i] = 1.0;
            degree[i] += 1.0;
            degree[j] += 1.0;
        }
    }
    for i in 0..nodes {
        if degree[i] > 0.0 {
            for j in 0..nodes {
                a[i * nodes + j] /= degree[i];
            }
        }
    }
    float2(a, [nodes, nodes], device)
}

/// GraphSAGE with mean aggregation: relu(W_self h_i + W_neigh mean_{j ~ i} h_j).
#[derive(Module, Debug)]
pub struct SageConv {
    own: Linear,
    neighbours: Linear,
}

impl SageConv {
    pub fn new(input: usize, output: usize, device: &Device) -> Self {
        Self {
            own: LinearConfig::new(input, output).init(device),
            neighbours: LinearConfig::new(input, output).with_bias(false).init(device),
        }
    }

    pub fn forward(&self, h: Tensor<2>, mean_adj: Tensor<2>) -> Tensor<2> {
        let aggregated = mean_adj.matmul(h.clone());
        burn::tensor::activation::relu(self.own.forward(h) + self.neighbours.forward(aggregated))
    }
}

/// EdgePooling: each edge scored from its endpoints' features (symmetrised), score =
/// sigmoid(s) + 0.5; edges contracted greedily by descending score, each node in at most one
/// contraction; a merged node's feature is (h_a + h_b) x score, a kept node's is h x 1.
#[derive(Module, Debug)]
pub struct EdgePool {
    score: Linear,
}

/// What a pooling step returns: the coarse features and graph, and what unpooling needs.
pub struct Pooled {
    pub h: Tensor<2>,
    pub nodes: usize,
    pub edges: Vec<(usize, usize)>,
    /// Coarse node of each fine node.
    pub cluster: Vec<usize>,
    /// [coarse nodes, 1]: the score each coarse feature was multiplied by.
    pub score: Tensor<2>,
}

impl EdgePool {
    pub fn new(features: usize, device: &Device) -> Self {
        Self {
            score: LinearConfig::new(2 * features, 1).init(device),
        }
    }

    /// Edge scores in (0.5, 1.5), [edges, 1].
    pub fn edge_scores(&self, h: Tensor<2>, edges: &[(usize, usize)]) -> Tensor<2> {
        let device = h.device();
        let a = h
            .clone()
            .select(0, index1(edges.iter().map(|e| e.0 as i64).collect(), &device));
        let b = h.select(0, index1(edges.iter().map(|e| e.1 as i64).collect(), &device));
        let ab = self.score.forward(Tensor::cat(vec![a.clone(), b.clone()], 1));
        let ba = self.score.forward(Tensor::cat(vec![b, a], 1));
        sigmoid((ab + ba).mul_scalar(0.5)).add_scalar(0.5)
    }

    pub fn forward(&self, h: Tensor<2>, nodes: usize, edges: &[(usize, usize)]) -> Pooled {
        let device = h.device();
        let scores = if edges.is_empty() {
            None
        } else {
            Some(self.edge_scores(h.clone(), edges))
        };
        let values: Vec<f32> = match &scores {
            Some(s) => s.clone().into_data().try_to_vec::<f32>().expect("f32 scores"),
            None => Vec::new(),
        };
        let plan = contraction(nodes, edges, &values);
        // score per coarse node: the contracted edge's score, or 1 (index `edges.len()`).
        let with_one = match scores {
            Some(s) => Tensor::cat(vec![s, Tensor::<2>::ones([1, 1], &device)], 0),
            None => Tensor::<2>::ones([1, 1], &device),
        };
        let score = with_one.select(
            0,
            index1(
                plan.score_of
                    .iter()
                    .map(|&e| e.map_or(edges.len(), |e| e) as i64)
                    .collect(),
                &device,
            ),
        );
        let coarse = plan.score_of.len();
        let mut assign = vec![0f32; coarse * nodes];
        for (fine, &c) in plan.cluster.iter().enumerate() {
            assign[c * nodes + fine] = 1.0;
        }
        let summed = float2(assign, [coarse, nodes], &device).matmul(h);
        let mut coarse_edges: Vec<(usize, usize)> = edges
            .iter()
            .map(|&(a, b)| {
                (
                    plan.cluster[a].min(plan.cluster[b]),
                    plan.cluster[a].max(plan.cluster[b]),
                )
            })
            .filter(|(a, b)| a != b)
            .collect();
        coarse_edges.sort_unstable();
        coarse_edges.dedup();
        Pooled {
            h: summed * score.clone(),
            nodes: coarse,
            edges: coarse_edges,
            cluster: plan.cluster,
            score,
        }
    }
}

/// Unpooling: each fine node gets its coarse node's feature divided by that node's score
/// (PyG's EdgePooling.unpool): the sum of the contracted nodes' features.
pub fn unpool(pooled_h: Tensor<2>, pooled: &Pooled) -> Tensor<2> {
    let device = pooled_h.device();
    (pooled_h / pooled.score.clone()).select(0, index1(pooled.cluster.iter().map(|&c| c as i64).collect(), &device))
}

/// A greedy contraction plan: `cluster[fine]` and, per coarse node, the contracted edge.
#[derive(Debug, Clone, PartialEq)]
pub struct Contraction {
    pub cluster: Vec<usize>,
    pub score_of: Vec<Option<usize>>,
}

/// Edges by descending score (ties: lower index first); an edge is contracted when neither
/// endpoint is yet. Contracted pairs become coarse nodes 0.., then the remaining nodes in order.
pub fn contraction(nodes: usize, edges: &[(usize, usize)], scores: &[f32]) -> Contraction {
    let mut order: Vec<usize> = (0..edges.len()).collect();
    order.sort_by(|&x, &y| scores[y].total_cmp(&scores[x]).then(x.cmp(&y)));
    let mut cluster = vec![usize::MAX; nodes];
    let mut score_of = Vec::new();
    for e in order {
        let (a, b) = edges[e];
        if a != b && cluster[a] == usize::MAX && cluster[b] == usize::MAX {
            cluster[a] = score_of.len();
            cluster[b] = score_of.len();
            score_of.push(Some(e));
        }
    }
    for c in cluster.iter_mut() {
        if *c == usize::MAX {
            *c = score_of.len();
            score_of.push(None);
        }
    }
    Contraction { cluster, score_of }
}

/// Two-layer MLP head.
#[derive(Module, Debug)]
pub struct Head {
    hidden: Linear,
    out: Linear,
}

impl Head {
    pub fn new(input: usize, hidden: usize, output: usize, device: &Device) -> Self {
        Self {
            hidden: LinearConfig::new(input, hidden).init(device),
            out: LinearConfig::new(hidden, output).init(device),
        }
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.out.forward(burn::tensor::activation::relu(self.hidden.forward(x)))
    }
}

#[derive(Module, Debug)]
pub struct KinematicGnn {
    input: Linear,
    convs: Vec<SageConv>,
    pools: Vec<EdgePool>,
    motion: Head,
    root: Head,
    exist: Head,
    direction: Head,
    relu: Relu,
}

/// Raw outputs: logits per node (motion [n, 4], root [n, 1]) and per edge (exist, direction
/// [e, 1], direction as "the first endpoint is the parent").
pub struct GnnOutput {
    pub motion: Tensor<2>,
    pub root: Tensor<2>,
    pub exist: Tensor<2>,
    pub direction: Tensor<2>,
}

impl KinematicGnn {
    pub fn new(config: &GnnConfig, device: &Device) -> Self {
        let h = config.hidden;
        let multi = 2 * config.levels * h;
        Self {
            input: LinearConfig::new(config.latent + GEOMETRY, h).init(device),
            convs: (0..config.levels).map(|_| SageConv::new(h, h, device)).collect(),
            pools: (0..config.levels).map(|_| EdgePool::new(h, device)).collect(),
            motion: Head::new(multi, h, MOTION_CLASSES, device),
            root: Head::new(multi, h, 1, device),
            exist: Head::new(2 * multi, h, 1, device),
            direction: Head::new(2 * multi, h, 1, device),
            relu: Relu::new(),
        }
    }

    /// The multi-scale node features [n, 2 x levels x hidden].
    pub fn node_features(&self, latents: Tensor<2>, geometry: Tensor<2>, batch: &GraphBatch) -> Tensor<2> {
        let device = latents.device();
        let mut h = self
            .relu
            .forward(self.input.forward(Tensor::cat(vec![latents, geometry], 1)));
        let (mut nodes, mut edges) = (batch.nodes, batch.edges.clone());
        // Unpooling chain back to the original nodes, applied innermost first.
        let mut levels: Vec<Pooled> = Vec::new();
        let to_original = |x: Tensor<2>, levels: &[Pooled]| {
            levels.iter().rev().fold(x, |x, p| {
                x.select(0, index1(p.cluster.iter().map(|&c| c as i64).collect(), &device))
            })
        };
        let mut scales = Vec::new();
        for (conv, pool) in self.convs.iter().zip(&self.pools) {
            h = conv.forward(h, mean_adjacency(nodes, &edges, &device));
            scales.push(to_original(h.clone(), &levels));
            let pooled = pool.forward(h, nodes, &edges);
            h = pooled.h.clone();
            scales.push(to_original(unpool(pooled.h.clone(), &pooled), &levels));
            nodes = pooled.nodes;
            edges = pooled.edges.clone();
            levels.push(pooled);
        }
        Tensor::cat(scales, 1)
    }

    pub fn forward(&self, latents: Tensor<2>, geometry: Tensor<2>, batch: &GraphBatch) -> GnnOutput {
        let device = latents.device();
        let f = self.node_features(latents, geometry, batch);
        let motion = self.motion.forward(f.clone());
        let root = self.root.forward(f.clone());
        if batch.edges.is_empty() {
            let empty = Tensor::<2>::zeros([0, 1], &device);
            return GnnOutput {
                motion,
                root,
                exist: empty.clone(),
                direction: empty,
            };
        }
        let a = f
            .clone()
            .select(0, index1(batch.edges.iter().map(|e| e.0 as i64).collect(), &device));
        let b = f.select(0, index1(batch.edges.iter().map(|e| e.1 as i64).collect(), &device));
        let ab = Tensor::cat(vec![a.clone(), b.clone()], 1);
        let ba = Tensor::cat(vec![b, a], 1);
        let exist = (self.exist.forward(ab.clone()) + self.exist.forward(ba.clone())).mul_scalar(0.5);
        let direction = self.direction.forward(ab) - self.direction.forward(ba);
        GnnOutput {
            motion,
            root,
            exist,
            direction,
        }
    }
}

/// Binary cross-entropy with logits (numerically stable), mean over `mask`-selected entries.
/// x, target, mask: [k, 1].
pub fn bce_with_logits(x: Tensor<2>, target: Tensor<2>, mask: Tensor<2>) -> Tensor<1> {
    let count = mask.clone().sum().into_scalar::<f32>().max(1.0);
    let loss = x.clone().clamp_min(0.0) - x.clone() * target + x.abs().neg().exp().log1p();
    (loss * mask).sum().div_scalar(count)
}

/// Cross-entropy of logits [n, c] against one-hot targets [n, c], mean over rows.
pub fn cross_entropy(logits: Tensor<2>, one_hot: Tensor<2>) -> Tensor<1> {
    let [n, _] = logits.dims();
    (log_softmax(logits, 1) * one_hot)
        .sum()
        .neg()
        .div_scalar(n.max(1) as f32)
}

/// Root loss: softmax over each graph's nodes. root_logits [n, 1]; `membership` [g, n] (1
/// where node is in graph); `root_one_hot` [g, n].
pub fn root_loss(root_logits: Tensor<2>, membership: Tensor<2>, root_one_hot: Tensor<2>) -> Tensor<1> {
    let [g, n] = membership.dims();
    let row = root_logits.reshape([1, n]).expand([g, n]);
    let masked = row + (membership - 1.0).mul_scalar(1e9);
    (log_softmax(masked, 1) * root_one_hot)
        .sum()
        .neg()
        .div_scalar(g.max(1) as f32)
}

/// Per-graph softmax of root logits, on the host: probabilities per node.
pub fn root_probabilities(root_logits: &[f32], batch: &GraphBatch) -> Vec<f32> {
    let mut max = vec![f32::NEG_INFINITY; batch.graphs];
    for (i, &g) in batch.graph_of.iter().enumerate() {
        max[g] = max[g].max(root_logits[i]);
    }
    let e: Vec<f32> = batch
        .graph_of
        .iter()
        .enumerate()
        .map(|(i, &g)| (root_logits[i] - max[g]).exp())
        .collect();
    let mut sum = vec![0f32; batch.graphs];
    for (i, &g) in batch.graph_of.iter().enumerate() {
        sum[g] += e[i];
    }
    batch.graph_of.iter().enumerate().map(|(i, &g)| e[i] / sum[g]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contraction_is_greedy_by_score_and_disjoint() {
        // Path 0-1-2-3 with edge scores 0.9, 1.4, 0.8: (1,2) first, then neither (0,1) nor
        // (2,3) can contract; coarse nodes: {1,2}, {0}, {3}.
        let c = contraction(4, &[(0, 1), (1, 2), (2, 3)], &[0.9, 1.4, 0.8]);
        assert_eq!(c.cluster, vec![1, 0, 0, 2]);
        assert_eq!(c.score_of, vec![Some(1), None, None]);
        // Scores 1.4, 0.9, 1.3: (0,1) and (2,3) both contract.
        let c = contraction(4, &[(0, 1), (1, 2), (2, 3)], &[1.4, 0.9, 1.3]);
        assert_eq!(c.cluster, vec![0, 0, 1, 1]);
        // Ties: the lower edge index wins.
        let c = contraction(3, &[(0, 1), (1, 2)], &[1.0, 1.0]);
        assert_eq!(c.cluster, vec![0, 0, 1]);
    }

    #[test]
    fn edge_pooling_shapes_values_and_unpooling() {
        let device = Device::flex();
        let pool = EdgePool::new(2, &device);
        let h = float2(vec![1., 0., 0., 1., 2., 2., 5., 5.], [4, 2], &device);
        let edges = [(0, 1), (1, 2), (2, 3)];
        let scores: Vec<f32> = pool.edge_scores(h.clone(), &edges).into_data().try_to_vec().unwrap();
        assert!(scores.iter().all(|s| *s > 0.5 && *s < 1.5));
        let plan = contraction(4, &edges, &scores);
        let pooled = pool.forward(h.clone(), 4, &edges);
        assert_eq!(pooled.cluster, plan.cluster);
        assert_eq!(pooled.nodes, plan.score_of.len());
        assert_eq!(pooled.h.dims(), [pooled.nodes, 2]);
        let rows: Vec<f32> = h.into_data().try_to_vec().unwrap();
        let got: Vec<f32> = pooled.h.clone().into_data().try_to_vec().unwrap();
        // Each coarse feature is the sum of its members times its score.
        for (c, e) in plan.score_of.iter().enumerate() {
            let s = e.map_or(1.0, |e| scores[e]);
            for k in 0..2 {
                let sum: f32 = (0..4).filter(|&f| plan.cluster[f] == c).map(|f| rows[f * 2 + k]).sum();
                assert!((got[c * 2 + k] - sum * s).abs() < 1e-5, "coarse {c}");
            }
        }
        // The coarse graph keeps the edges between different clusters, once.
        for &(a, b) in &pooled.edges {
            assert!(a < b && b < pooled.nodes);
        }
        // Unpooled: every fine node gets its cluster's member sum back.
        let up: Vec<f32> = unpool(pooled.h.clone(), &pooled).into_data().try_to_vec().unwrap();
        for f in 0..4 {
            for k in 0..2 {
                let sum: f32 = (0..4)
                    .filter(|&g| plan.cluster[g] == plan.cluster[f])
                    .map(|g| rows[g * 2 + k])
                    .sum();
                assert!((up[f * 2 + k] - sum).abs() < 1e-4);
            }
        }
    }

    // Gradients reach the pooling's score weights through the features of the next level:
    // a loss on the pooled features has a non-zero gradient for the score layer.
    #[test]
    fn edge_pooling_passes_gradients_to_the_scores() {
        let device = Device::flex().autodiff();
        let pool = EdgePool::new(2, &device);
        let h = float2(vec![1., 0., 0., 1., 2., 2., 5., 5.], [4, 2], &device);
        let pooled = pool.forward(h, 4, &[(0, 1), (1, 2), (2, 3)]);
        let loss = pooled.h.powi_scalar(2).sum();
        let grads = loss.backward();
        let g = pool.score.weight.grad(&grads).expect("score weights get a gradient");
        let g: Vec<f32> = g.into_data().try_to_vec().unwrap();
        assert!(g.iter().any(|v| v.abs() > 1e-6), "{g:?}");
    }

    #[test]
    fn network_output_shapes() {
        let device = Device::flex();
        let config = GnnConfig {
            latent: 8,
            hidden: 16,
            levels: 3,
        };
        let net = crate::learn::checkpoint::unseeded(|| KinematicGnn::new(&config, &device));
        // Two graphs: a triangle (0, 1, 2) and a pair (3, 4); a lone node 5 (graph 2).
        let batch = GraphBatch {
            nodes: 6,
            edges: vec![(0, 1), (1, 2), (0, 2), (3, 4)],
            graph_of: vec![0, 0, 0, 1, 1, 2],
            graphs: 3,
        };
        let out = net.forward(
            Tensor::<2>::ones([6, 8], &device),
            Tensor::<2>::zeros([6, GEOMETRY], &device),
            &batch,
        );
        assert_eq!(out.motion.dims(), [6, 4]);
        assert_eq!(out.root.dims(), [6, 1]);
        assert_eq!(out.exist.dims(), [4, 1]);
        assert_eq!(out.direction.dims(), [4, 1]);
        let p = root_probabilities(&out.root.into_data().try_to_vec::<f32>().unwrap(), &batch);
        assert!(
            (p[0] + p[1] + p[2] - 1.0).abs() < 1e-5 && (p[3] + p[4] - 1.0).abs() < 1e-5 && (p[5] - 1.0).abs() < 1e-6
        );
    }

    #[test]
    fn losses_by_hand() {
        let device = Device::flex();
        // BCE: x = 0 -> ln 2 whatever the target; masked entries do not count.
        let x = float2(vec![0.0, 100.0], [2, 1], &device);
        let t = float2(vec![1.0, 0.0], [2, 1], &device);
        let m = float2(vec![1.0, 0.0], [2, 1], &device);
        let v: f32 = bce_with_logits(x, t, m).into_scalar();
        assert!((v - std::f32::consts::LN_2).abs() < 1e-6, "{v}");
        // Root loss over graphs {0, 1} and {2}: equal logits -> ln 2 for the first, 0 for the
        // second; mean ln 2 / 2.
        let logits = float2(vec![3.0, 3.0, -7.0], [3, 1], &device);
        let membership = float2(vec![1., 1., 0., 0., 0., 1.], [2, 3], &device);
        let roots = float2(vec![0., 1., 0., 0., 0., 1.], [2, 3], &device);
        let v: f32 = root_loss(logits, membership, roots).into_scalar();
        assert!((v - std::f32::consts::LN_2 / 2.0).abs() < 1e-5, "{v}");
    }
}
