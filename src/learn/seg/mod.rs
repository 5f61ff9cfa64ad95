//! The part segmentation network, one idea a file: `net` (the network and its `Config`),
//! `features` (host-side neighbourhoods), `data` (samples, draws, the `Dataset`), `loss`,
//! `train` (options and the loop), `infer` (masks to parts), `consensus` (parts of several
//! draws of one cloud merged by agreement over points) and `planes` (moving parts split where
//! their points lie on two planes at an angle).
//!
//! The part segmentation network (PartNet-style instance segmentation on a PointNet++
//! backbone, sized for CPU training):
//! - SA1: 256 centres by farthest-point sampling, 32 neighbours by ball query (radius 0.2 of
//!   the object's half-diagonal), shared MLP (3 + 6)-32-32-64 on relative coordinates and
//!   shape features, max-pool;
//! - SA2: 64 centres, 32 neighbours (radius 0.4), MLP (3 + 64)-64-64-128, max-pool;
//! - SA3: global, MLP (3 + 128)-128-256, max-pool;
//! - shape features (`shape_neighbours` > 0, default 16): each point's nearest-neighbour
//!   covariance over its trace, six numbers per point given to SA1 (per neighbour) and FP1;
//! - optionally SA0 (`local_neighbours` > 0): every point's nearest neighbours, MLP 3-32-64 on
//!   their relative coordinates, max-pool, a fine local feature per point for FP1;
//! - feature propagation back to every point (inverse-distance interpolation from the 3
//!   nearest centres, concatenated with the skip features, MLP): 128 features per point.
//!
//! Heads: motion type per point (4 classes, cross-entropy); instance masks (softmax over
//! `masks` = 24 per point) with a confidence per mask from its own points' features (their
//! mean weighted by the mask's probabilities, its share of the points and the global feature,
//! MLP 385-64-1; `pooled_confidence`, else one linear layer from the global feature, as in
//! older runs). The mask loss matches predicted masks to ground-truth parts by Hungarian
//! assignment on soft IoU and maximises the matched IoU; the confidence is trained (squared
//! error) toward each matched mask's IoU with its part (0 for unmatched masks): by default
//! the IoU of the part inference makes of it, the points whose most probable mask it is
//! (`hard_confidence`), else its soft IoU. Inference: argmax mask per point; masks with fewer
//! than `min_points` points or confidence under `min_confidence` are dropped.
//!
//! Neighbour indices and interpolation weights depend on coordinates only and are computed on
//! the host per sample; the network gathers features with `select`.

use burn::config::Config;
use burn::data::dataset::Dataset;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{log_softmax, relu, sigmoid};
use burn::tensor::{Device, Int, Tensor, TensorData};

use super::matching::max_weight_assignment;
use super::sampling::{ball_query, farthest_point_sampling, k_nearest};

mod consensus;
mod data;
mod features;
mod infer;
mod loss;
mod net;
mod planes;
mod train;

// Each file's items, for its siblings (`use super::*`) and, where public, for the crate.
pub use consensus::*;
pub use data::*;
use features::*;
pub use infer::*;
pub use loss::*;
pub use net::*;
pub use planes::*;
pub use train::*;
