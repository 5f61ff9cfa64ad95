//! The learning half of the method (issue 4). So far the parts that need no network: the
//! minimum-spanning-tree hierarchy, Hungarian matching, the method's metrics, and
//! PointNet++'s farthest-point sampling and ball query, on plain data.
//! The burn models, datasets and training will live here too, and only here.

pub mod hierarchy;
pub mod matching;
pub mod metrics;
pub mod sampling;
