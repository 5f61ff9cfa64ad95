//! Samples: one articulated pose of one object, its labelled clean cloud, its kinematic tree
//! and over-complete part graph, as the record that becomes `/kinematics` in a shard. Also the
//! train/test split.
//!
//! `clean_samples` is the whole per-object stage: pose draws with interpenetration re-draws,
//! surface sampling, graph. It is a pure function of the object, the options and the seed; it
//! knows nothing of MCAP (the shard module encodes what it returns).

pub mod graph;
pub mod noisy;

use std::collections::BTreeMap;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::kinematics::pose::{derive_seed, hash_str, sample_joint_values};
use crate::kinematics::{Iso, JointValues, KinematicModel, Motion};
use crate::scene::{sample_surface, CollisionChecker, LabelledCloud, ObjectGeometry};

/// Options of the clean-sample stage. Every field documents its default.
#[derive(Debug, Clone, Serialize)]
pub struct SampleOptions {
    /// Poses per object. Default: 18.
    pub poses: usize,
    /// Points per clean cloud. Default: 10,000.
    pub points: usize,
    /// Draws per pose before a colliding pose is given up. Default: 20.
    pub max_draws: usize,
    /// How deep parts may interpenetrate, as a fraction of the rest diagonal. Default:
    /// `PENETRATION_TOLERANCE_REL`.
    pub penetration_tolerance_rel: f64,
    /// Graph edge threshold as a fraction of the object's rest bounding-box diagonal, raised to
    /// twice the mean point spacing when that is larger. Default: 0.05.
    pub graph_threshold_rel: f64,
    /// Points every part with surface gets at least, so small parts (knobs, handles on their
    /// own joint) are never invisible; capped so that floors take at most half the cloud.
    /// Default: 50.
    pub min_part_points: usize,
    /// Job seed. Default: 0.
    pub seed: u64,
}

impl Default for SampleOptions {
    fn default() -> Self {
        Self {
            poses: 18,
            points: 10_000,
            max_draws: 20,
            penetration_tolerance_rel: crate::scene::PENETRATION_TOLERANCE_REL,
            graph_threshold_rel: 0.05,
            min_part_points: 50,
            seed: 0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, Hash)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Test,
}

impl Split {
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Test => "test",
        }
    }
}

/// Assigns whole objects to splits, per category: within a category objects are ranked by a
/// hash of (seed, id) and the first `round(n * test_fraction)` go to test (at least one when the
/// category has two or more objects). Deterministic from ids and seed; never splits an object.
pub fn assign_splits(objects: &[(String, String)], seed: u64, test_fraction: f64) -> BTreeMap<String, Split> {
    let mut by_category: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for (id, category) in objects {
        by_category.entry(category.as_str()).or_default().push(id.as_str());
    }
    let mut out = BTreeMap::new();
    for ids in by_category.values_mut() {
        ids.sort_by_key(|id| (derive_seed(seed, &[hash_str(id)]), *id));
        let n = ids.len();
        let mut n_test = (n as f64 * test_fraction).round() as usize;
        if n >= 2 && test_fraction > 0.0 {
            n_test = n_test.clamp(1, n - 1);
        }
        for (rank, id) in ids.iter().enumerate() {
            out.insert(id.to_string(), if rank < n_test { Split::Test } else { Split::Train });
        }
    }
    out
}

/// One generated sample before encoding.
#[derive(Debug, Clone)]
pub struct Sample {
    pub record: KinematicsRecord,
    pub cloud: LabelledCloud,
    /// `world_from_link` per link, object frame = root link frame.
    pub world_from_link: Vec<Iso>,
    /// Link names and each link's parent link, for `/tf`; shared by all samples of an object.
    pub link_names: std::sync::Arc<[String]>,
    pub link_parents: std::sync::Arc<[Option<usize>]>,
    /// Each view's sensor depth and camera, when noisy samples save their depth.
    pub views: Vec<SavedView>,
}

/// One view's sensor depth (metres, 0 invalid) and its camera.
#[derive(Debug, Clone)]
pub struct SavedView {
    pub depth_m: Vec<f32>,
    pub camera: crate::render::Camera,
}

/// The `/kinematics` message: everything a trainer needs besides the points.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct KinematicsRecord {
    pub object_id: String,
    pub category: String,
    pub source: String,
    pub pose_index: u32,
    pub split: Split,
    /// "clean" or "noisy".
    pub data_type: String,
    /// Bounding-box diagonal of the rest pose (m); points are in metres, not normalised.
    pub scale_m: f64,
    pub joint_values: BTreeMap<String, f64>,
    pub parts: Vec<PartRecord>,
    /// (parent, child) part ids.
    pub tree_edges: Vec<[u16; 2]>,
    pub root: u16,
    pub graph_edges: Vec<graph::GraphEdge>,
    pub graph_threshold_m: f64,
    /// Tree edges missing from the proximity graph in this sample.
    pub graph_violations: u32,
    /// Pose draws rejected for interpenetration before this one was accepted.
    pub rejected_draws: u32,
    /// Points each part with surface was given before the area-weighted rest (clean data).
    pub min_part_points: u32,
    /// Scan details of noisy samples; absent from clean ones.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noisy: Option<noisy::NoisyInfo>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PartRecord {
    pub id: u16,
    pub links: Vec<String>,
    pub motion: u8,
    pub motion_name: String,
    pub parent: Option<u16>,
    /// "none" for the root, else the chain's joint types joined by '+' ("prismatic+continuous").
    pub joint_type: String,
    /// The joint that moves the part's frame (the last of the chain), in the object frame.
    pub axis: Option<[f64; 3]>,
    pub origin: Option<[f64; 3]>,
    pub limits: Option<[f64; 2]>,
    pub joints: Vec<JointRecord>,
    pub points: u32,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct JointRecord {
    pub name: String,
    #[serde(rename = "type")]
    pub kind: String,
    /// Unit axis in the object frame at this pose.
    pub axis: [f64; 3],
    /// Joint frame origin in the object frame at this pose (m).
    pub origin: [f64; 3],
    pub limits: [f64; 2],
    pub value: f64,
}

/// What one object yields: its samples in pose order plus per-pose trouble.
#[derive(Debug, Default)]
pub struct ObjectSamples {
    pub samples: Vec<Sample>,
    /// (pose index, reason) of poses that produced no sample.
    pub skipped: Vec<(u32, String)>,
    pub rejected_draws: u64,
    pub graph_violations: u64,
    /// Every ground-truth tree edge missing from some sample's part graph, explained.
    pub missing_tree_edges: Vec<MissingTreeEdge>,
    pub touching_pairs_at_rest: usize,
    pub checked_pairs: usize,
    /// Where the time went (thread time), for `--timings`; never written to the data.
    pub times: StageTimes,
}

/// Thread time spent per stage, summed over objects.
#[derive(Debug, Default, Clone, Copy)]
pub struct StageTimes {
    pub parse: std::time::Duration,
    pub load_meshes: std::time::Duration,
    pub collision_setup: std::time::Duration,
    /// Pose draws, forward kinematics and interpenetration tests.
    pub poses: std::time::Duration,
    /// Area-weighted surface sampling (posing included).
    pub sampling: std::time::Duration,
    pub graph: std::time::Duration,
    pub records: std::time::Duration,
    /// Encoding, zstd compression, hashing and writing (main thread).
    pub write: std::time::Duration,
}

impl std::ops::AddAssign for StageTimes {
    fn add_assign(&mut self, o: Self) {
        self.parse += o.parse;
        self.load_meshes += o.load_meshes;
        self.collision_setup += o.collision_setup;
        self.poses += o.poses;
        self.sampling += o.sampling;
        self.graph += o.graph;
        self.records += o.records;
        self.write += o.write;
    }
}

impl StageTimes {
    /// Rows of (stage, seconds), in pipeline order.
    pub fn rows(&self) -> [(&'static str, f64); 8] {
        [
            ("parse URDF", self.parse.as_secs_f64()),
            ("load meshes", self.load_meshes.as_secs_f64()),
            ("collision set-up", self.collision_setup.as_secs_f64()),
            ("poses (draw, FK, interpenetration)", self.poses.as_secs_f64()),
            ("clouds (surface sampling or scans)", self.sampling.as_secs_f64()),
            ("part graph", self.graph.as_secs_f64()),
            ("records", self.records.as_secs_f64()),
            ("encode, compress, hash, write", self.write.as_secs_f64()),
        ]
    }
}

/// Identity of an object for records.
pub struct ObjectInfo<'a> {
    pub id: &'a str,
    pub category: &'a str,
    pub source: &'a str,
    pub split: Split,
}

/// How the points of a sample are made.
pub enum Cloud<'a> {
    /// Area-weighted samples of the posed surface.
    Clean,
    /// A simulated multi-view scan, fused.
    Noisy {
        opts: &'a noisy::ScanOptions,
        renderer: &'a mut crate::render::Renderer,
        save_depth: bool,
    },
}

/// Test fixture: clean samples of object `index` of a procedural catalog of `objects` objects
/// (seed `catalog_seed`) written under `dir`, with its model; category "StorageFurniture" and
/// source "x/mobility.urdf" in the records.
#[cfg(test)]
pub fn catalog_object_samples(
    dir: &std::path::Path,
    objects: usize,
    catalog_seed: u64,
    index: usize,
    opts: &SampleOptions,
) -> (KinematicModel, Vec<Sample>) {
    let root = crate::catalog::write_catalog(
        dir,
        &crate::catalog::CatalogOptions {
            objects,
            seed: catalog_seed,
            ..Default::default()
        },
    )
    .unwrap()
    .root;
    let obj = &crate::urdf::object::discover(&root).unwrap()[index];
    let model = KinematicModel::from_urdf(&crate::urdf::read_file(&obj.urdf, &Default::default()).unwrap()).unwrap();
    let geometry = crate::scene::load_geometry(&model, std::slice::from_ref(&obj.root), &Default::default()).unwrap();
    let info = ObjectInfo {
        id: &obj.id,
        category: "StorageFurniture",
        source: "x/mobility.urdf",
        split: Split::Train,
    };
    let samples = object_samples(&model, geometry, &info, opts, Cloud::Clean).samples;
    (model, samples)
}

/// What every pose of one object shares, set up once however its poses are split into work
/// items: the posed meshes' source, the collision structures, the part graph's threshold.
pub struct ObjectSetup {
    pub geometry: ObjectGeometry,
    checker: CollisionChecker,
    threshold_m: f64,
    motions: Vec<Motion>,
    object_key: u64,
    link_names: std::sync::Arc<[String]>,
    link_parents: std::sync::Arc<[Option<usize>]>,
    /// Time the collision structures took (thread time).
    pub collision_setup: std::time::Duration,
}

impl ObjectSetup {
    pub fn new(model: &KinematicModel, geometry: ObjectGeometry, id: &str, opts: &SampleOptions) -> Self {
        let clock = std::time::Instant::now();
        let checker = CollisionChecker::new(&geometry, model, opts.penetration_tolerance_rel);
        let collision_setup = clock.elapsed();
        let threshold_m = graph_threshold_m(&geometry, opts);
        Self {
            checker,
            threshold_m,
            motions: model.parts.iter().map(|p| p.motion).collect(),
            object_key: hash_str(id),
            link_names: model.links.iter().map(|l| l.name.clone()).collect(),
            link_parents: model
                .links
                .iter()
                .map(|l| l.parent_joint.map(|j| model.joints[j.0].parent.0))
                .collect(),
            geometry,
            collision_setup,
        }
    }
}

/// The part graph's proximity threshold (m) for clouds of `opts.points` points drawn from
/// `geometry`: relative to the object's size, but never below twice the mean point spacing, since
/// sparse clouds (few --points) would otherwise split touching parts apart.
pub fn graph_threshold_m(geometry: &ObjectGeometry, opts: &SampleOptions) -> f64 {
    let spacing_m = (geometry.total_area_m2() / opts.points.max(1) as f64).sqrt();
    (opts.graph_threshold_rel * geometry.rest_diagonal_m).max(2.0 * spacing_m)
}

/// The samples of a range of one object's poses and the range's tally.
#[derive(Debug, Default)]
pub struct PoseSamples {
    pub samples: Vec<Sample>,
    pub tally: ObjectTally,
}

/// Counts and per-pose trouble over some of an object's poses (one range, or all its ranges
/// added in pose order): what its entry in the unit record holds.
#[derive(Debug, Default)]
pub struct ObjectTally {
    pub samples: u64,
    /// (pose index, reason) of poses that produced no sample.
    pub skipped: Vec<(u32, String)>,
    pub rejected_draws: u64,
    pub graph_violations: u64,
    /// (parent, child) -> (samples missing it, closest approach of their points over them).
    missing: BTreeMap<(u16, u16), (u32, Option<f64>)>,
    pub times: StageTimes,
    /// The object's part graph threshold (m) and collision pair counts, from its set-up.
    pub threshold_m: f64,
    pub touching_pairs_at_rest: usize,
    pub checked_pairs: usize,
}

impl ObjectTally {
    /// Adds a pose range's tally; returns its samples (they go on to the writer range by range).
    pub fn add(&mut self, chunk: PoseSamples) -> Vec<Sample> {
        let t = chunk.tally;
        self.samples += t.samples;
        self.skipped.extend(t.skipped);
        self.rejected_draws += t.rejected_draws;
        self.graph_violations += t.graph_violations;
        for (edge, (samples, gap_m)) in t.missing {
            self.note_missing(edge, samples, gap_m);
        }
        self.times += t.times;
        self.threshold_m = t.threshold_m;
        self.touching_pairs_at_rest = t.touching_pairs_at_rest;
        self.checked_pairs = t.checked_pairs;
        chunk.samples
    }

    /// Tree edge `edge` missing from `samples` more part graphs, its parts' points `gap_m` apart
    /// at the closest (None: a part had no point).
    fn note_missing(&mut self, edge: (u16, u16), samples: u32, gap_m: Option<f64>) {
        let entry = self.missing.entry(edge).or_insert((0, None));
        entry.0 += samples;
        entry.1 = match (entry.1, gap_m) {
            (Some(x), Some(y)) => Some(x.min(y)),
            (x, y) => x.or(y),
        };
    }

    /// Every ground-truth tree edge missing from some sample's part graph, explained.
    pub fn missing_tree_edges(&self, model: &KinematicModel) -> Vec<MissingTreeEdge> {
        let name = |p: u16| model.links[model.parts[p as usize].frame_link().0].name.clone();
        self.missing
            .iter()
            .map(|(&(parent, child), &(samples, gap_m))| MissingTreeEdge {
                parent,
                child,
                parent_link: name(parent),
                child_link: name(child),
                samples,
                reason: match gap_m {
                    None => "one of the two parts has no point in the cloud".into(),
                    Some(gap) => format!(
                        "their closest points are {:.1} mm apart, over the {:.1} mm proximity threshold",
                        gap * 1e3,
                        self.threshold_m * 1e3
                    ),
                },
                closest_gap_m: gap_m,
            })
            .collect()
    }
}

/// Every pose of one object: `ObjectSetup`, `pose_samples` over all poses, and the tally.
pub fn object_samples(
    model: &KinematicModel,
    geometry: ObjectGeometry,
    info: &ObjectInfo,
    opts: &SampleOptions,
    cloud: Cloud,
) -> ObjectSamples {
    let setup = ObjectSetup::new(model, geometry, info.id, opts);
    let mut tally = ObjectTally::default();
    let samples = tally.add(pose_samples(model, &setup, info, opts, 0..opts.poses as u32, cloud));
    tally.times.collision_setup = setup.collision_setup;
    ObjectSamples {
        samples,
        missing_tree_edges: tally.missing_tree_edges(model),
        skipped: tally.skipped,
        rejected_draws: tally.rejected_draws,
        graph_violations: tally.graph_violations,
        touching_pairs_at_rest: tally.touching_pairs_at_rest,
        checked_pairs: tally.checked_pairs,
        times: tally.times,
    }
}

/// Poses `poses` of one object: pose draws with interpenetration re-draws (shared by clean and
/// noisy data, so both pair up), then the cloud, the part graph and the record. Every pose is
/// seeded on its own (object, pose, draw), so the samples of a pose are the same whatever
/// range it is computed in.
pub fn pose_samples(
    model: &KinematicModel,
    setup: &ObjectSetup,
    info: &ObjectInfo,
    opts: &SampleOptions,
    poses: std::ops::Range<u32>,
    mut cloud_kind: Cloud,
) -> PoseSamples {
    let mut times = StageTimes::default();
    let mut out = PoseSamples {
        samples: Vec::new(),
        tally: ObjectTally {
            threshold_m: setup.threshold_m,
            touching_pairs_at_rest: setup.checker.touching_at_rest,
            checked_pairs: setup.checker.checked_pairs(),
            ..Default::default()
        },
    };
    for pose in poses.start as u64..poses.end as u64 {
        let clock = std::time::Instant::now();
        let mut accepted = None;
        let mut rejected = 0u32;
        let mut culprits: BTreeMap<(usize, usize), usize> = BTreeMap::new();
        for draw in 0..opts.max_draws as u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(opts.seed, &[setup.object_key, pose, draw]));
            let q = sample_joint_values(model, &mut rng);
            let world_from_link = model.forward(&q);
            if let Some(pair) = setup.checker.collision(&model.part_poses(&world_from_link)) {
                rejected += 1;
                *culprits.entry(pair).or_default() += 1;
                continue;
            }
            accepted = Some((q, world_from_link));
            break;
        }
        out.tally.rejected_draws += rejected as u64;
        times.poses += clock.elapsed();
        let Some((q, world_from_link)) = accepted else {
            let ((a, b), n) = culprits
                .iter()
                .max_by_key(|(pair, n)| (**n, std::cmp::Reverse(**pair)))
                .map(|(p, n)| (*p, *n))
                .unwrap();
            let name = |p: usize| &model.links[model.parts[p].frame_link().0].name;
            out.tally.skipped.push((
                pose as u32,
                format!(
                    "every one of {} pose draws interpenetrates (parts {a} '{}' and {b} '{}' in {n} of them)",
                    opts.max_draws,
                    name(a),
                    name(b)
                ),
            ));
            continue;
        };
        let clock = std::time::Instant::now();
        let world_from_part = model.part_poses(&world_from_link);
        let sample_seed = derive_seed(opts.seed, &[setup.object_key, pose, u64::MAX]);
        let mut saved = Vec::new();
        let (cloud, floor, noisy_info) = match &mut cloud_kind {
            Cloud::Clean => {
                let mut rng = ChaCha8Rng::seed_from_u64(sample_seed);
                let (cloud, floor) = sample_surface(
                    &setup.geometry,
                    &world_from_part,
                    &setup.motions,
                    opts.points,
                    opts.min_part_points,
                    &mut rng,
                );
                (cloud, floor, None)
            }
            Cloud::Noisy {
                opts: scan,
                renderer,
                save_depth,
            } => {
                let motion_codes: Vec<u8> = setup.motions.iter().map(|m| *m as u8).collect();
                match noisy::scan_pose(
                    &setup.geometry,
                    &world_from_part,
                    &motion_codes,
                    opts.points,
                    opts.min_part_points,
                    scan,
                    renderer,
                    sample_seed,
                    // Kept depth frames are whole; otherwise only the object's pixels are read.
                    if *save_depth {
                        crate::sensor::Region::Frame
                    } else {
                        crate::sensor::Region::Object
                    },
                ) {
                    Ok((cloud, info, floor, views)) => {
                        if *save_depth {
                            saved = views
                                .into_iter()
                                .map(|(f, camera)| SavedView {
                                    depth_m: f.depth_m,
                                    camera,
                                })
                                .collect();
                        }
                        (cloud, floor, Some(info))
                    }
                    Err(reason) => {
                        out.tally.skipped.push((pose as u32, reason));
                        continue;
                    }
                }
            }
        };
        if cloud.points.is_empty() {
            out.tally
                .skipped
                .push((pose as u32, "the object has no surface to sample".into()));
            continue;
        }
        times.sampling += clock.elapsed();
        let clock = std::time::Instant::now();
        let tree = model.tree_edges();
        let pairs = graph::connect_components(
            &cloud,
            model.parts.len(),
            &graph::proximity_pairs(&cloud, model.parts.len(), setup.threshold_m),
        );
        let (graph_edges, violations) = graph::label_edges(&pairs, &tree);
        out.tally.graph_violations += violations as u64;
        for (parent, child) in graph::missing_tree_edges(&pairs, &tree) {
            let gap_m = graph::part_gap_m(&cloud, parent, child);
            out.tally.note_missing((parent, child), 1, gap_m);
        }
        times.graph += clock.elapsed();
        let clock = std::time::Instant::now();
        let mut record = record(
            model,
            info,
            pose as u32,
            &q,
            &world_from_link,
            &cloud,
            setup.geometry.rest_diagonal_m,
            graph_edges,
            setup.threshold_m,
            violations as u32,
            rejected,
        );
        record.min_part_points = floor as u32;
        if let Some(info) = noisy_info {
            record.data_type = "noisy".into();
            record.noisy = Some(info);
        }
        out.samples.push(Sample {
            record,
            cloud,
            world_from_link,
            link_names: setup.link_names.clone(),
            link_parents: setup.link_parents.clone(),
            views: saved,
        });
        times.records += clock.elapsed();
    }
    out.tally.times = times;
    out.tally.samples = out.samples.len() as u64;
    out
}

/// A ground-truth tree edge missing from the part graph of some of an object's samples, so
/// that no spanning tree over those graphs can recover it: counted and explained per object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissingTreeEdge {
    pub parent: u16,
    pub child: u16,
    pub parent_link: String,
    pub child_link: String,
    /// Samples whose graph misses it.
    pub samples: u32,
    /// The closest approach of the two parts' points over those samples (m); absent when a
    /// part had no point.
    pub closest_gap_m: Option<f64>,
    pub reason: String,
}

#[allow(clippy::too_many_arguments)]
fn record(
    model: &KinematicModel,
    info: &ObjectInfo,
    pose_index: u32,
    q: &JointValues,
    world_from_link: &[Iso],
    cloud: &LabelledCloud,
    scale_m: f64,
    graph_edges: Vec<graph::GraphEdge>,
    graph_threshold_m: f64,
    graph_violations: u32,
    rejected_draws: u32,
) -> KinematicsRecord {
    let mut counts = vec![0u32; model.parts.len()];
    for &p in &cloud.part {
        counts[p as usize] += 1;
    }
    let parts = model
        .parts
        .iter()
        .map(|p| {
            let joints: Vec<JointRecord> = p
                .joints
                .iter()
                .map(|&jid| {
                    let j = &model.joints[jid.0];
                    let world_from_joint = world_from_link[j.parent.0] * j.parent_from_joint;
                    let axis = world_from_joint.rotation * j.axis.into_inner();
                    let o = world_from_joint.translation.vector;
                    JointRecord {
                        name: j.name.clone(),
                        kind: j.kind.name().into(),
                        axis: [axis.x, axis.y, axis.z],
                        origin: [o.x, o.y, o.z],
                        limits: [j.lower, j.upper],
                        value: q.0[jid.0],
                    }
                })
                .collect();
            let last = joints.last();
            PartRecord {
                id: p.id.0 as u16,
                links: p.links.iter().map(|l| model.links[l.0].name.clone()).collect(),
                motion: p.motion as u8,
                motion_name: p.motion.name().into(),
                parent: p.parent.map(|x| x.0 as u16),
                joint_type: if joints.is_empty() {
                    "none".into()
                } else {
                    joints.iter().map(|j| j.kind.as_str()).collect::<Vec<_>>().join("+")
                },
                axis: last.map(|j| j.axis),
                origin: last.map(|j| j.origin),
                limits: last.map(|j| j.limits),
                joints,
                points: counts[p.id.0],
            }
        })
        .collect();
    KinematicsRecord {
        object_id: info.id.to_string(),
        category: info.category.to_string(),
        source: info.source.to_string(),
        pose_index,
        split: info.split,
        data_type: "clean".into(),
        scale_m,
        joint_values: model
            .joints
            .iter()
            .enumerate()
            .filter(|(_, j)| j.is_moving())
            .map(|(i, j)| (j.name.clone(), q.0[i]))
            .collect(),
        parts,
        tree_edges: model
            .tree_edges()
            .iter()
            .map(|(a, b)| [a.0 as u16, b.0 as u16])
            .collect(),
        root: model.root_part().0 as u16,
        graph_edges,
        graph_threshold_m,
        graph_violations,
        rejected_draws,
        min_part_points: 0,
        noisy: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_are_per_object_stratified_and_stable() {
        let objects: Vec<(String, String)> = (0..10)
            .map(|i| (format!("s{i}"), "StorageFurniture".to_string()))
            .chain((0..5).map(|i| (format!("l{i}"), "Lamp".to_string())))
            .collect();
        let a = assign_splits(&objects, 3, 0.2);
        let test: Vec<&String> = a.iter().filter(|(_, s)| **s == Split::Test).map(|(id, _)| id).collect();
        assert_eq!(test.iter().filter(|id| id.starts_with('s')).count(), 2);
        assert_eq!(test.iter().filter(|id| id.starts_with('l')).count(), 1);
        let mut shuffled = objects.clone();
        shuffled.reverse();
        assert_eq!(assign_splits(&shuffled, 3, 0.2), a);
        assert_ne!(
            assign_splits(&objects, 4, 0.2),
            a,
            "a different seed should move some object"
        );
    }

    // A pose's sample is the same whatever range of poses it is computed in (generate splits
    // an object's poses into work items), and the tallies of the ranges add up to the whole.
    #[test]
    fn pose_ranges_give_the_samples_of_the_whole_object() {
        let tmp = tempfile::tempdir().unwrap();
        let catalog = crate::catalog::CatalogOptions {
            objects: 2,
            seed: 4,
            ..Default::default()
        };
        let root = crate::catalog::write_catalog(tmp.path(), &catalog).unwrap().root;
        let obj = &crate::urdf::object::discover(&root).unwrap()[0];
        let model =
            KinematicModel::from_urdf(&crate::urdf::read_file(&obj.urdf, &Default::default()).unwrap()).unwrap();
        let load =
            || crate::scene::load_geometry(&model, std::slice::from_ref(&obj.root), &Default::default()).unwrap();
        let info = ObjectInfo {
            id: &obj.id,
            category: "StorageFurniture",
            source: "x/mobility.urdf",
            split: Split::Train,
        };
        let opts = SampleOptions {
            poses: 5,
            points: 1500,
            ..Default::default()
        };
        let whole = object_samples(&model, load(), &info, &opts, Cloud::Clean);
        assert_eq!(whole.samples.len(), 5);
        let setup = ObjectSetup::new(&model, load(), &obj.id, &opts);
        let mut tally = ObjectTally::default();
        let mut samples = Vec::new();
        for poses in [0..2, 2..3, 3..5] {
            samples.extend(tally.add(pose_samples(&model, &setup, &info, &opts, poses, Cloud::Clean)));
        }
        assert_eq!(samples.len(), whole.samples.len());
        for (a, b) in samples.iter().zip(&whole.samples) {
            assert_eq!(a.record, b.record);
            assert_eq!(a.cloud.points, b.cloud.points);
            assert_eq!(a.cloud.part, b.cloud.part);
        }
        assert_eq!(tally.samples, 5);
        assert_eq!(tally.rejected_draws, whole.rejected_draws);
        assert_eq!(tally.graph_violations, whole.graph_violations);
        assert_eq!(tally.skipped, whole.skipped);
        assert_eq!(tally.missing_tree_edges(&model), whole.missing_tree_edges);
        assert_eq!(tally.checked_pairs, whole.checked_pairs);
    }
}
