//! The learning half of the method (issue 4). So far the parts that need no network: the
//! minimum-spanning-tree hierarchy, Hungarian matching and the method's metrics, on plain data.
//! The burn models, datasets and training will live here too, and only here.

pub mod hierarchy;
pub mod matching;
pub mod metrics;
