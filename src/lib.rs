//! khfarm: a dataset-generation and simulation farm for articulated-object perception.
//! See ARCHITECTURE.md for the data flow; each module's docs say what it does and does not do.

pub mod catalog;
pub mod cli;
pub mod commands;
pub mod dataset;
pub mod infer;
pub mod job;
pub mod kinematics;
pub mod learn;
pub mod memory;
pub mod output;
pub mod plan;
pub mod render;
pub mod scene;
pub mod sensor;
pub mod serve;
pub mod shard;
pub mod store;
pub mod urdf;
