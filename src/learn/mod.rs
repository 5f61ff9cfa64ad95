//! The learning half of the method: datasets streamed from the shards, the part autoencoder,
//! the kinematic graph network, the segmentation network and the joint head (burn), their training loops and
//! checkpoints, the minimum-spanning-tree hierarchy, Hungarian matching and the method's
//! metrics. Only this module knows burn.

pub mod ae;
pub mod backend;
pub mod boundary_swap;
pub mod checkpoint;
pub mod data;
pub mod gnn;
pub mod gnn_train;
pub mod graph_data;
pub mod hierarchy;
pub mod joint_head;
pub mod matching;
pub mod metrics;
pub mod motion;
pub mod paper;
pub mod sampling;
pub mod seg;
pub mod sources;
pub mod train_config;
