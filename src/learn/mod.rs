//! The learning half of the method (issue 4). So far the parts that need no network: the
//! minimum-spanning-tree hierarchy, Hungarian matching, the method's metrics, PointNet++'s
//! farthest-point sampling and ball query, and the graph examples built from stored samples.
//! The burn models, datasets and training will live here too, and only here.

pub mod ae;
pub mod backend;
pub mod checkpoint;
pub mod data;
pub mod gnn;
pub mod gnn_train;
pub mod graph_data;
pub mod hierarchy;
pub mod matching;
pub mod metrics;
pub mod paper;
pub mod sampling;
pub mod seg;

pub use data::for_each_sample;
