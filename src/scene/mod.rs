//! Posed geometry: each part's visual meshes gathered into one triangle soup in the part's
//! frame (loaded once per object), area-weighted surface sampling of the posed parts, and the
//! interpenetration test used to re-draw poses.
//!
//! Mesh files are resolved and loaded here (through `urdf::mesh`), primitives are tessellated
//! here. Nothing here knows about shards or splits.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use parry3d::na::{Isometry3, Point3, Vector3};
use parry3d::shape::TriMesh;
use rand::Rng;

use crate::kinematics::{Geometry, Iso, KinematicModel, Motion};
use crate::urdf::mesh::{load_mesh, resolve_mesh_path_in, CanonicalDirs, MeshLimits, MeshPathError, TriangleSoup};

#[derive(Debug, thiserror::Error)]
#[error("{urdf}: <link name=\"{link}\"> visual {visual}: {source}")]
pub struct SceneError {
    pub urdf: PathBuf,
    pub link: String,
    pub visual: usize,
    /// Boxed: a mesh error carries paths, and `Result`s of this error are returned per visual.
    #[source]
    pub source: Box<MeshPathError>,
}

/// The triangles of every part in its own frame, grouped by part, for sampling.
#[derive(Debug, Clone)]
pub struct ObjectGeometry {
    /// Triangle corners in the frame of the part that owns them; sorted by part.
    pub triangles: Vec<[Point3<f64>; 3]>,
    /// Owning part of each triangle.
    pub triangle_part: Vec<u16>,
    /// Running sum of triangle areas (m^2), for inverse-CDF sampling.
    pub cumulative_area_m2: Vec<f64>,
    /// The triangles of each part.
    pub part_triangles: Vec<std::ops::Range<usize>>,
    /// Surface area of each part (m^2).
    pub part_area_m2: Vec<f64>,
    /// Diagonal of the rest-pose bounding box (m): the object's scale.
    pub rest_diagonal_m: f64,
    /// Walker's alias table over all triangles, weighted by area: O(1) draws.
    alias: AliasTable,
}

impl ObjectGeometry {
    /// Groups `(triangle in part frame, part)` by part, keeps each part's distinct triangles
    /// and precomputes the sampling tables.
    ///
    /// A triangle is dropped when an earlier one of its part has the same three corners, in
    /// either winding. Real meshes are often double-sided (half of the triangles of
    /// PartNet-Mobility's 7128 and 179 repeat another; some faces of the corpus repeat twice):
    /// a repeat is the same surface, so it changes no depth, ray hit, intersection or contact,
    /// and sampled it would double the point density of its face (43 of the corpus's 614 parts
    /// with surface are doubled only in part, 8 % of the corpus's area) and its part's share of
    /// the object's points.
    pub fn new(triangles: Vec<([Point3<f64>; 3], u16)>, parts: usize, rest_world_from_part: &[Iso]) -> Self {
        let (triangles, triangle_part) = group_by_part(triangles, parts);
        Self::from_grouped(triangles, triangle_part, parts, rest_world_from_part)
    }

    /// As `new`, from corners already grouped by part (`triangle_part` ascending), in the
    /// order `new`'s stable grouping would give them.
    fn from_grouped(
        mut triangles: Vec<[Point3<f64>; 3]>,
        mut triangle_part: Vec<u16>,
        parts: usize,
        rest_world_from_part: &[Iso],
    ) -> Self {
        debug_assert!(triangle_part.windows(2).all(|w| w[0] <= w[1]));
        keep_first_copies(&mut triangles, &mut triangle_part);
        let mut cumulative_area_m2 = Vec::with_capacity(triangles.len());
        let mut part_area_m2 = vec![0.0; parts];
        let mut part_triangles = vec![0..0; parts];
        let mut acc = 0.0;
        let (mut lo, mut hi) = (Vector3::repeat(f64::MAX), Vector3::repeat(f64::MIN));
        for (i, (t, &p)) in triangles.iter().zip(&triangle_part).enumerate() {
            let p = p as usize;
            let area = 0.5 * (t[1] - t[0]).cross(&(t[2] - t[0])).norm();
            acc += area;
            part_area_m2[p] += area;
            cumulative_area_m2.push(acc);
            if part_triangles[p].is_empty() {
                part_triangles[p] = i..i + 1;
            } else {
                part_triangles[p].end = i + 1;
            }
            for c in t {
                let w = rest_world_from_part[p] * c;
                lo = lo.inf(&w.coords);
                hi = hi.sup(&w.coords);
            }
        }
        let rest_diagonal_m = if triangles.is_empty() { 0.0 } else { (hi - lo).norm() };
        let areas: Vec<f64> = cumulative_area_m2
            .iter()
            .scan(0.0, |prev, &c| {
                let a = c - *prev;
                *prev = c;
                Some(a)
            })
            .collect();
        let alias = AliasTable::new(&areas);
        Self {
            triangles,
            triangle_part,
            cumulative_area_m2,
            part_triangles,
            part_area_m2,
            rest_diagonal_m,
            alias,
        }
    }

    /// Every triangle with its part, in part order: what is sampled, drawn and tested for
    /// collisions.
    pub fn triangles_with_parts(&self) -> impl Iterator<Item = (&[Point3<f64>; 3], u16)> {
        self.triangles.iter().zip(self.triangle_part.iter().copied())
    }

    pub fn total_area_m2(&self) -> f64 {
        self.cumulative_area_m2.last().copied().unwrap_or(0.0)
    }

    /// Index of the triangle holding cumulative area `u`, searched within `range`.
    fn triangle_at(&self, u: f64, range: std::ops::Range<usize>) -> usize {
        let slice = &self.cumulative_area_m2[range.clone()];
        (range.start + slice.partition_point(|&c| c <= u)).min(range.end - 1)
    }
}

/// Drops every triangle whose three corners (in either winding, bit for bit) an earlier
/// triangle of its part already has, keeping the order of the rest. `triangles` are grouped by
/// part. Each part's table holds only indices (4 bytes a triangle, against the 80 of a key),
/// so that it stays in cache for the large meshes; a key is rebuilt from its triangle where
/// two hashes meet.
fn keep_first_copies(triangles: &mut Vec<[Point3<f64>; 3]>, triangle_part: &mut Vec<u16>) {
    fn key(t: &[Point3<f64>; 3]) -> [[u64; 3]; 3] {
        let mut k = t.map(|c| [c.x.to_bits(), c.y.to_bits(), c.z.to_bits()]);
        k.sort_unstable();
        k
    }
    // The same for either winding and any order of the corners without sorting them: the
    // corners' own hashes summed, then mixed (splitmix64's finaliser). The keys are compared,
    // sorted, only where two hashes meet.
    fn hash(t: &[Point3<f64>; 3]) -> u64 {
        let corner = |c: &Point3<f64>| {
            let h =
                (c.x.to_bits().wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ c.y.to_bits()).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            (h ^ c.z.to_bits()).wrapping_mul(0x94d0_49bb_1331_11eb)
        };
        let mut h = corner(&t[0]).wrapping_add(corner(&t[1])).wrapping_add(corner(&t[2]));
        h = (h ^ (h >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        h = (h ^ (h >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        h ^ (h >> 31)
    }
    let mut table: hashbrown::HashTable<u32> = hashbrown::HashTable::new();
    let mut kept = 0;
    let mut start = 0;
    while start < triangles.len() {
        let part = triangle_part[start];
        let end = start + triangle_part[start..].iter().take_while(|&&p| p == part).count();
        table.clear();
        table.reserve(end - start, |&j| hash(&triangles[j as usize]));
        for i in start..end {
            let h = hash(&triangles[i]);
            // Kept triangles sit at indices below `kept`, where earlier moves put them.
            let t = &triangles;
            let same = |&j: &u32| key(&t[j as usize]) == key(&t[i]);
            match table.entry(h, same, |&j| hash(&t[j as usize])) {
                hashbrown::hash_table::Entry::Occupied(_) => {}
                hashbrown::hash_table::Entry::Vacant(slot) => {
                    slot.insert(kept as u32);
                    triangles[kept] = triangles[i];
                    triangle_part[kept] = part;
                    kept += 1;
                }
            }
        }
        start = end;
    }
    triangles.truncate(kept);
    triangle_part.truncate(kept);
}

/// `triangles` split into corners and parts, grouped by part in the order a stable sort by
/// part gives (a counting sort: one pass to count, one to place, where a merge sort moves every
/// triangle log n times).
fn group_by_part(triangles: Vec<([Point3<f64>; 3], u16)>, parts: usize) -> (Vec<[Point3<f64>; 3]>, Vec<u16>) {
    let buckets = parts.max(triangles.iter().map(|(_, p)| *p as usize + 1).max().unwrap_or(0));
    let mut next = vec![0usize; buckets + 1];
    for (_, p) in &triangles {
        next[*p as usize + 1] += 1;
    }
    for i in 0..buckets {
        next[i + 1] += next[i];
    }
    let mut corners = vec![[Point3::origin(); 3]; triangles.len()];
    let mut part = vec![0u16; triangles.len()];
    for (t, p) in triangles {
        let at = &mut next[p as usize];
        corners[*at] = t;
        part[*at] = p;
        *at += 1;
    }
    (corners, part)
}

/// Walker's alias method (Vose's construction): draws an index with probability proportional
/// to its weight from one uniform index and one uniform coin.
#[derive(Debug, Clone, Default)]
struct AliasTable {
    /// Probability of keeping index i rather than taking `alias[i]`.
    keep: Vec<f64>,
    alias: Vec<u32>,
}

impl AliasTable {
    fn new(weights: &[f64]) -> Self {
        let n = weights.len();
        let total: f64 = weights.iter().sum();
        if n == 0 || total <= 0.0 {
            return Self::default();
        }
        let mut scaled: Vec<f64> = weights.iter().map(|w| w * n as f64 / total).collect();
        let mut keep = vec![1.0; n];
        let mut alias: Vec<u32> = (0..n as u32).collect();
        let (mut small, mut large): (Vec<usize>, Vec<usize>) = (0..n).partition(|&i| scaled[i] < 1.0);
        while let (Some(s), Some(&l)) = (small.pop(), large.last()) {
            keep[s] = scaled[s];
            alias[s] = l as u32;
            scaled[l] -= 1.0 - scaled[s];
            if scaled[l] < 1.0 {
                large.pop();
                small.push(l);
            }
        }
        Self { keep, alias }
    }

    fn draw<R: Rng>(&self, rng: &mut R) -> usize {
        let i = index_up_to(rng, self.keep.len() - 1);
        let coin: f64 = rng.random();
        // A select, not a branch: the coin is unpredictable.
        let alias = self.alias[i] as usize;
        if coin < self.keep[i] {
            i
        } else {
            alias
        }
    }
}

/// `rng.random_range(0..=high)`: the same value from the same draws, called through the
/// sampler that `random_range` ends in. rand 0.9 samples a `usize` range that fits in `u32` as
/// `u32` (`UniformUsize`), by `UniformInt::<u32>::sample_single_inclusive`; `random_range`
/// itself, with its range checks and panic path, was not inlined into the sampler's loops
/// (a call, its prologue and epilogue, twice a point). A unit test compares the two.
#[inline]
fn index_up_to<R: Rng>(rng: &mut R, high: usize) -> usize {
    use rand::distr::uniform::{UniformInt, UniformSampler};
    match u32::try_from(high) {
        Ok(high) => UniformInt::<u32>::sample_single_inclusive(0, high, rng).expect("0 <= high") as usize,
        Err(_) => rng.random_range(0..=high),
    }
}

/// Loads every visual of `model` into part frames. `roots` (canonical) confine mesh paths.
pub fn load_geometry(
    model: &KinematicModel,
    roots: &[PathBuf],
    limits: &MeshLimits,
) -> Result<ObjectGeometry, SceneError> {
    let urdf_dir = model.source.parent().unwrap_or(Path::new("."));
    let rest = model.forward(&model.rest_values());
    let world_from_part = model.part_poses(&rest);
    let parts = model.parts.len();
    // First every visual's soup (each mesh file loaded once) and its place in its part, then
    // the corners of every part's visuals in turn into one list sized exactly: the order a
    // stable sort of all the triangles by part gives, without growing, copying or sorting
    // that list.
    let mut soups: Vec<TriangleSoup> = Vec::new();
    let mut soup_of_path: HashMap<PathBuf, usize> = HashMap::new();
    let mut dirs = CanonicalDirs::default();
    // (part, part_from_visual, soup, scale), in link then visual order.
    let mut visuals: Vec<(usize, Iso, usize, [f64; 3])> = Vec::new();
    for (li, link) in model.links.iter().enumerate() {
        let Some(part) = model.link_part[li] else { continue };
        let part_from_link = world_from_part[part.0].inv_mul(&rest[li]);
        for (vi, visual) in link.visuals.iter().enumerate() {
            let err = |source: MeshPathError| SceneError {
                urdf: model.source.clone(),
                link: link.name.clone(),
                visual: vi,
                source: Box::new(source),
            };
            let part_from_visual = part_from_link * visual.link_from_visual;
            let (soup, scale) = match &visual.geometry {
                Geometry::Mesh { filename, scale } => {
                    let path = resolve_mesh_path_in(filename, urdf_dir, roots, &mut dirs).map_err(err)?;
                    let soup = match soup_of_path.get(&path) {
                        Some(&k) => k,
                        None => {
                            soups.push(load_mesh(&path, limits).map_err(err)?);
                            soup_of_path.insert(path, soups.len() - 1);
                            soups.len() - 1
                        }
                    };
                    (soup, *scale)
                }
                Geometry::Box { size } => {
                    soups.push(box_soup(*size));
                    (soups.len() - 1, [1.0; 3])
                }
                Geometry::Cylinder { radius, length } => {
                    soups.push(cylinder_soup(*radius, *length, 32));
                    (soups.len() - 1, [1.0; 3])
                }
                Geometry::Sphere { radius } => {
                    soups.push(sphere_soup(*radius, 16, 32));
                    (soups.len() - 1, [1.0; 3])
                }
            };
            visuals.push((part.0, part_from_visual, soup, scale));
        }
    }
    // A stable sort of the visuals by part: their triangles come out grouped by part, each
    // part's in link, visual and file order.
    visuals.sort_by_key(|v| v.0);
    let count = visuals.iter().map(|v| soups[v.2].triangles.len()).sum();
    let mut triangles: Vec<[Point3<f64>; 3]> = Vec::with_capacity(count);
    let mut triangle_part: Vec<u16> = Vec::with_capacity(count);
    for &(part, part_from_visual, soup, scale) in &visuals {
        let soup = &soups[soup];
        let corner = |i: u32| {
            let v = soup.vertices[i as usize];
            part_from_visual * Point3::new(v[0] as f64 * scale[0], v[1] as f64 * scale[1], v[2] as f64 * scale[2])
        };
        triangles.extend(
            soup.triangles
                .iter()
                .map(|t| [corner(t[0]), corner(t[1]), corner(t[2])]),
        );
        triangle_part.resize(triangles.len(), part as u16);
    }
    Ok(ObjectGeometry::from_grouped(
        triangles,
        triangle_part,
        parts,
        &world_from_part,
    ))
}

/// A labelled point cloud in the object frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LabelledCloud {
    pub points: Vec<[f32; 3]>,
    /// Part id of each point.
    pub part: Vec<u16>,
    /// Motion type of each point's part (`Motion as u8`).
    pub motion: Vec<u8>,
}

/// Draws `n` points over the posed surface: every part with surface gets `min_per_part` points
/// (capped so that floors take at most half of `n`) uniformly over its own area, the rest are
/// drawn uniformly over the whole surface (probability proportional to area). Points come out
/// in random order. Returns the cloud and the floor used.
pub fn sample_surface<R: Rng>(
    geometry: &ObjectGeometry,
    world_from_part: &[Iso],
    motions: &[Motion],
    n: usize,
    min_per_part: usize,
    rng: &mut R,
) -> (LabelledCloud, usize) {
    let total = geometry.total_area_m2();
    let mut cloud = LabelledCloud {
        points: Vec::with_capacity(n),
        part: Vec::with_capacity(n),
        motion: Vec::with_capacity(n),
    };
    if total <= 0.0 || n == 0 {
        return (cloud, 0);
    }
    let with_surface: Vec<usize> = (0..geometry.part_area_m2.len())
        .filter(|&p| geometry.part_area_m2[p] > 0.0)
        .collect();
    let floor = min_per_part.min(n / (2 * with_surface.len().max(1)));
    // Two passes: every draw first (triangle, then its two barycentric numbers, point by point,
    // in the order the generator has always been read), then the points. Neither pass waits
    // on one random read before starting the next, so the cache misses into large meshes'
    // tables overlap.
    let mut draws: Vec<(u32, f64, f64)> = Vec::with_capacity(n);
    for &p in &with_surface {
        // The floor: inverse CDF within the part's own triangles.
        let range = geometry.part_triangles[p].clone();
        let lo = if range.start == 0 {
            0.0
        } else {
            geometry.cumulative_area_m2[range.start - 1]
        };
        let hi = geometry.cumulative_area_m2[range.end - 1];
        for _ in 0..floor {
            let u = lo + rng.random::<f64>() * (hi - lo);
            let t = geometry.triangle_at(u, range.clone());
            draws.push((t as u32, rng.random(), rng.random()));
        }
    }
    for _ in floor * with_surface.len()..n {
        let t = geometry.alias.draw(rng);
        draws.push((t as u32, rng.random(), rng.random()));
    }
    // Fisher-Yates, so that any prefix of the cloud is a uniform subsample: the swaps are
    // made on the draws' indices, and each point is then written once, in its final place
    // (the same cloud as swapping the points themselves after the draws).
    let mut order: Vec<u32> = (0..n as u32).collect();
    for i in (1..n).rev() {
        let j = index_up_to(rng, i);
        order.swap(i, j);
    }
    // Written in place (the lists sized once), not pushed: no capacity check a field.
    cloud.points.resize(n, [0.0; 3]);
    cloud.part.resize(n, 0);
    cloud.motion.resize(n, 0);
    for (((&k, point), point_part), point_motion) in order
        .iter()
        .zip(&mut cloud.points)
        .zip(&mut cloud.part)
        .zip(&mut cloud.motion)
    {
        let (t, r1, r2) = draws[k as usize];
        let t = t as usize;
        let [a, b, c] = geometry.triangles[t];
        let s = r1.sqrt();
        let p = Point3::from(a.coords * (1.0 - s) + b.coords * (s * (1.0 - r2)) + c.coords * (s * r2));
        let part = geometry.triangle_part[t];
        let w = world_from_part[part as usize] * p;
        *point = [w.x as f32, w.y as f32, w.z as f32];
        *point_part = part;
        *point_motion = motions[part as usize] as u8;
    }
    (cloud, floor)
}

/// How deep two parts of a real object may interpenetrate in a sampled pose, as a fraction of
/// the object's rest bounding-box diagonal, before the pose is re-drawn (the default for
/// `--input` objects; the catalog's exact solids get 0). Real meshes are surfaces, not solids:
/// the doors of PartNet-Mobility's 41085 graze its frame by about 2 mm (0.1 % of its diagonal)
/// as they swing, and a test of mere contact rejected five of its six poses.
pub const PENETRATION_TOLERANCE_REL: f64 = 0.002;

/// Interpenetration test between parts. Pairs that touch or overlap near the rest pose
/// (meshes of real objects often do, by a hair, at rails and hinges) are in contact by design
/// and are not judged by it; every other pair of parts with geometry may not interpenetrate
/// deeper than the tolerance (a fraction of the rest diagonal) in a sampled pose (the depth
/// is parry's deepest triangle-pair contact between the two meshes). "Near the rest pose"
/// means at rest, or with any one free joint moved 5% of its range from rest into its range.
pub struct CollisionChecker {
    meshes: Vec<Option<TriMesh>>,
    /// Part-frame bounding boxes (min, max), for a cheap first test.
    boxes: Vec<Option<(Point3<f32>, Point3<f32>)>>,
    checked_pairs: Vec<(usize, usize)>,
    /// Pairs left unchecked because they touch near the rest pose.
    pub touching_at_rest: usize,
    /// Deepest interpenetration a checked pair may have (m).
    tolerance_m: f32,
}

impl CollisionChecker {
    pub fn new(geometry: &ObjectGeometry, model: &KinematicModel, tolerance_rel: f64) -> Self {
        let parts = model.parts.len();
        let vertices = collision_soups(geometry, parts);
        let mut meshes = Vec::with_capacity(parts);
        let mut boxes = Vec::with_capacity(parts);
        for v in vertices {
            if v.is_empty() {
                meshes.push(None);
                boxes.push(None);
                continue;
            }
            let (mut lo, mut hi) = (v[0], v[0]);
            for p in &v {
                lo = lo.inf(p);
                hi = hi.sup(p);
            }
            let indices = (0..v.len() as u32 / 3).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect();
            meshes.push(TriMesh::new(v, indices).ok());
            boxes.push(Some((lo, hi)));
        }
        let mut probes = vec![model.rest_values()];
        for j in model.free_joints() {
            let joint = &model.joints[j.0];
            let mut q = model.rest_values();
            let step = 0.05 * (joint.upper - joint.lower);
            q.0[j.0] = if q.0[j.0] + step <= joint.upper {
                q.0[j.0] + step
            } else {
                q.0[j.0] - step
            };
            model.apply_mimic(&mut q);
            probes.push(q);
        }
        let probe_poses: Vec<Vec<Iso>> = probes.iter().map(|q| model.part_poses(&model.forward(q))).collect();
        let mut checker = Self {
            meshes,
            boxes,
            checked_pairs: Vec::new(),
            touching_at_rest: 0,
            tolerance_m: (tolerance_rel * geometry.rest_diagonal_m) as f32,
        };
        // A probe can only bring a pair into contact if it moves one part relative to the
        // other: if the joints it moves from rest that lie on the chain above part `a` are
        // those that lie on the chain above `b`, they are common ancestors and the pair sits
        // as at rest, already tested. (Many-jointed objects, such as a chair's casters, skip
        // most of their probes this way.)
        let above: Vec<Vec<bool>> = model
            .parts
            .iter()
            .map(|p| {
                let mut on = vec![false; model.joints.len()];
                let mut link = p.frame_link();
                while let Some(j) = model.links[link.0].parent_joint {
                    on[j.0] = true;
                    link = model.joints[j.0].parent;
                }
                on
            })
            .collect();
        let moved: Vec<Vec<usize>> = probes
            .iter()
            .map(|q| (0..q.0.len()).filter(|&i| q.0[i] != probes[0].0[i]).collect())
            .collect();
        let moves_apart = |k: usize, a: usize, b: usize| k == 0 || moved[k].iter().any(|&i| above[a][i] != above[b][i]);
        for a in 0..parts {
            for b in a + 1..parts {
                if checker.meshes[a].is_none() || checker.meshes[b].is_none() {
                    continue;
                }
                if probe_poses
                    .iter()
                    .enumerate()
                    .any(|(k, poses)| moves_apart(k, a, b) && checker.pair_intersects(a, b, poses))
                {
                    checker.touching_at_rest += 1;
                } else {
                    checker.checked_pairs.push((a, b));
                }
            }
        }
        checker
    }

    pub fn checked_pairs(&self) -> usize {
        self.checked_pairs.len()
    }

    /// The first checked pair of parts that interpenetrates deeper than the tolerance at these
    /// part poses, if any.
    pub fn collision(&self, world_from_part: &[Iso]) -> Option<(usize, usize)> {
        self.checked_pairs.iter().copied().find(|&(a, b)| {
            self.pair_intersects(a, b, world_from_part) && self.penetration_m(a, b, world_from_part) > self.tolerance_m
        })
    }

    /// The deepest contact between the meshes of parts `a` and `b` at these poses (m; 0 when
    /// they only touch): parry's contact manifolds between the two triangle meshes, each
    /// triangle pair's penetration depth.
    pub fn penetration_m(&self, a: usize, b: usize, world_from_part: &[Iso]) -> f32 {
        let (Some(ma), Some(mb)) = (&self.meshes[a], &self.meshes[b]) else {
            return 0.0;
        };
        mesh_penetration_m(ma, &world_from_part[a].cast(), mb, &world_from_part[b].cast())
    }

    fn pair_intersects(&self, a: usize, b: usize, world_from_part: &[Iso]) -> bool {
        let (Some(ma), Some(mb)) = (&self.meshes[a], &self.meshes[b]) else {
            return false;
        };
        let wa: Isometry3<f32> = world_from_part[a].cast();
        let wb: Isometry3<f32> = world_from_part[b].cast();
        if !world_boxes_overlap(self.boxes[a].unwrap(), &wa, self.boxes[b].unwrap(), &wb) {
            return false;
        }
        parry3d::query::intersection_test(&wa, ma, &wb, mb).unwrap_or(false)
    }
}

/// Each part's triangles (distinct: `ObjectGeometry::new`) in its own frame as f32 corner
/// triples (three vertices a triangle), for its collision mesh.
fn collision_soups(geometry: &ObjectGeometry, parts: usize) -> Vec<Vec<Point3<f32>>> {
    let mut vertices: Vec<Vec<Point3<f32>>> = vec![Vec::new(); parts];
    for (t, p) in geometry.triangles_with_parts() {
        vertices[p as usize].extend(t.map(|c| Point3::new(c.x as f32, c.y as f32, c.z as f32)));
    }
    vertices
}

/// The deepest triangle-pair contact between two triangle meshes placed at `wa` and `wb` (m; 0
/// when they are apart or only touch): parry's contact manifolds between the composites.
pub fn mesh_penetration_m(ma: &TriMesh, wa: &Isometry3<f32>, mb: &TriMesh, wb: &Isometry3<f32>) -> f32 {
    use parry3d::query::{ContactManifold, DefaultQueryDispatcher, PersistentQueryDispatcher};
    let mut manifolds: Vec<ContactManifold<(), ()>> = Vec::new();
    let mut workspace = None;
    // Composite against composite is always supported; an error would leave no contact, 0.
    let _ = DefaultQueryDispatcher.contact_manifolds(&wa.inv_mul(wb), ma, mb, 0.0, &mut manifolds, &mut workspace);
    manifolds
        .iter()
        .flat_map(|m| &m.points)
        .map(|p| -p.dist)
        .fold(0.0, f32::max)
}

fn world_boxes_overlap(
    a: (Point3<f32>, Point3<f32>),
    wa: &Isometry3<f32>,
    b: (Point3<f32>, Point3<f32>),
    wb: &Isometry3<f32>,
) -> bool {
    let world = |(lo, hi): (Point3<f32>, Point3<f32>), w: &Isometry3<f32>| {
        let aabb = parry3d::bounding_volume::Aabb::new(lo, hi).transform_by(w);
        (aabb.mins, aabb.maxs)
    };
    let (alo, ahi) = world(a, wa);
    let (blo, bhi) = world(b, wb);
    (0..3).all(|i| alo[i] <= bhi[i] && blo[i] <= ahi[i])
}

/// An axis-aligned box centred on its origin, as URDF's `<box size>`.
pub fn box_soup(size: [f64; 3]) -> TriangleSoup {
    let h = size.map(|s| (s * 0.5) as f32);
    let mut vertices = Vec::with_capacity(8);
    for i in 0..8 {
        vertices.push([
            if i & 1 == 0 { -h[0] } else { h[0] },
            if i & 2 == 0 { -h[1] } else { h[1] },
            if i & 4 == 0 { -h[2] } else { h[2] },
        ]);
    }
    let triangles = vec![
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6], // -z, +z
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7], // -y, +y
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5], // -x, +x
    ];
    TriangleSoup { vertices, triangles }
}

/// A closed cylinder along z, centred on its origin, as URDF's `<cylinder>`.
pub fn cylinder_soup(radius: f64, length: f64, segments: u32) -> TriangleSoup {
    let (r, h) = (radius as f32, (length * 0.5) as f32);
    let mut vertices = vec![[0.0, 0.0, -h], [0.0, 0.0, h]];
    for i in 0..segments {
        let a = std::f32::consts::TAU * i as f32 / segments as f32;
        vertices.push([r * a.cos(), r * a.sin(), -h]);
        vertices.push([r * a.cos(), r * a.sin(), h]);
    }
    let mut triangles = Vec::new();
    for i in 0..segments {
        let (b0, t0) = (2 + 2 * i, 3 + 2 * i);
        let (b1, t1) = (2 + 2 * ((i + 1) % segments), 3 + 2 * ((i + 1) % segments));
        triangles.extend([[0, b1, b0], [1, t0, t1], [b0, b1, t0], [t0, b1, t1]]);
    }
    TriangleSoup { vertices, triangles }
}

/// A UV sphere centred on its origin, as URDF's `<sphere>`.
pub fn sphere_soup(radius: f64, rings: u32, segments: u32) -> TriangleSoup {
    let r = radius as f32;
    let mut vertices = Vec::new();
    for i in 0..=rings {
        let theta = std::f32::consts::PI * i as f32 / rings as f32;
        for j in 0..segments {
            let phi = std::f32::consts::TAU * j as f32 / segments as f32;
            vertices.push([
                r * theta.sin() * phi.cos(),
                r * theta.sin() * phi.sin(),
                r * theta.cos(),
            ]);
        }
    }
    let mut triangles = Vec::new();
    for i in 0..rings {
        for j in 0..segments {
            let a = i * segments + j;
            let b = i * segments + (j + 1) % segments;
            let (c, d) = (a + segments, b + segments);
            if i != 0 {
                triangles.push([a, b, c]);
            }
            if i != rings - 1 {
                triangles.push([b, d, c]);
            }
        }
    }
    TriangleSoup { vertices, triangles }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    // The sampler's index draws are rand's `random_range(0..=high)`, value for value and draw
    // for draw: two generators from one seed, one through each, over small, odd, large and
    // u32-limit ranges, interleaved with the f64 draws the sampler makes between them (which
    // read two words of the block, so that a draw that took another number of words would
    // shift every later value).
    #[test]
    fn index_draws_are_rands_random_range() {
        let highs = [
            0usize,
            1,
            2,
            6,
            9_999,
            45_363,
            1 << 20,
            u32::MAX as usize - 1,
            u32::MAX as usize,
        ];
        let mut ours = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        let mut rands = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        for k in 0..20_000 {
            // Every other draw over 0..=k, as Fisher-Yates's shrinking ranges do.
            let high = if k % 2 == 0 { highs[(k / 2) % highs.len()] } else { k };
            assert_eq!(
                index_up_to(&mut ours, high),
                rands.random_range(0..=high),
                "draw {k}, high {high}"
            );
            let (a, b): (f64, f64) = (ours.random(), rands.random());
            assert_eq!(a.to_bits(), b.to_bits());
        }
        // Above u32, rand's own path.
        assert_eq!(index_up_to(&mut ours, 1 << 40), rands.random_range(0..=1usize << 40));
    }

    #[test]
    fn grouping_by_part_keeps_the_order_of_a_stable_sort() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let triangles: Vec<([Point3<f64>; 3], u16)> = (0..500)
            .map(|i| {
                let c = Point3::new(i as f64, rng.random(), 0.0);
                ([c, c, c], rng.random_range(0..7u16))
            })
            .collect();
        let mut sorted = triangles.clone();
        sorted.sort_by_key(|(_, p)| *p);
        let (corners, part) = group_by_part(triangles, 5);
        let expected: (Vec<_>, Vec<_>) = sorted.into_iter().unzip();
        assert_eq!((corners, part), expected);
    }

    // load_geometry writes every part's triangles in place: the same geometry as the flat
    // list of every visual's triangles in link and visual order grouped by a stable sort,
    // here with a part whose links come before and after another part's link, a mesh used
    // by two visuals, a scaled mesh and primitives.
    #[test]
    fn loaded_geometry_is_the_stable_grouping_of_every_visual() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("meshes")).unwrap();
        std::fs::write(
            dir.path().join("meshes/quad.obj"),
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0.5\nf 1 2 3\nf 1 3 4\n",
        )
        .unwrap();
        let urdf = r#"<robot name="r">
  <link name="base"><visual><geometry><box size="1 2 3"/></geometry></visual>
    <visual><origin xyz="0 0 1"/><geometry><mesh filename="meshes/quad.obj"/></geometry></visual></link>
  <link name="door"><visual><origin xyz="0.1 0 0" rpy="0 0 0.3"/><geometry><mesh filename="meshes/quad.obj" scale="2 1 1"/></geometry></visual></link>
  <link name="shelf"><visual><geometry><cylinder radius="0.2" length="0.5"/></geometry></visual></link>
  <joint name="hinge" type="revolute"><parent link="base"/><child link="door"/><origin xyz="0.5 0 0"/>
    <axis xyz="0 0 1"/><limit lower="0" upper="1" effort="1" velocity="1"/></joint>
  <joint name="fixed" type="fixed"><parent link="base"/><child link="shelf"/><origin xyz="0 0 -1" rpy="0.2 0 0"/></joint>
</robot>"#;
        let path = dir.path().join("r.urdf");
        std::fs::write(&path, urdf).unwrap();
        let model = KinematicModel::from_urdf(&crate::urdf::read_str(urdf, &path).unwrap()).unwrap();
        let root = dir.path().canonicalize().unwrap();
        let got = load_geometry(&model, std::slice::from_ref(&root), &MeshLimits::default()).unwrap();

        let rest = model.forward(&model.rest_values());
        let world_from_part = model.part_poses(&rest);
        let quad = load_mesh(&root.join("meshes/quad.obj"), &MeshLimits::default()).unwrap();
        let mut flat = Vec::new();
        for (li, link) in model.links.iter().enumerate() {
            let part = model.link_part[li].unwrap();
            for visual in &link.visuals {
                let (soup, scale) = match &visual.geometry {
                    Geometry::Mesh { scale, .. } => (quad.clone(), *scale),
                    Geometry::Box { size } => (box_soup(*size), [1.0; 3]),
                    Geometry::Cylinder { radius, length } => (cylinder_soup(*radius, *length, 32), [1.0; 3]),
                    Geometry::Sphere { radius } => (sphere_soup(*radius, 16, 32), [1.0; 3]),
                };
                let part_from_visual = world_from_part[part.0].inv_mul(&rest[li]) * visual.link_from_visual;
                for t in &soup.triangles {
                    let corner = |i: u32| {
                        let v = soup.vertices[i as usize];
                        part_from_visual
                            * Point3::new(v[0] as f64 * scale[0], v[1] as f64 * scale[1], v[2] as f64 * scale[2])
                    };
                    flat.push(([corner(t[0]), corner(t[1]), corner(t[2])], part.0 as u16));
                }
            }
        }
        assert_eq!(model.parts.len(), 2);
        assert!(flat
            .iter()
            .map(|(_, p)| *p)
            .collect::<Vec<_>>()
            .windows(2)
            .any(|w| w[0] > w[1]));
        let want = ObjectGeometry::new(flat, model.parts.len(), &world_from_part);
        assert_eq!(got.triangles, want.triangles);
        assert_eq!(got.triangle_part, want.triangle_part);
        assert_eq!(got.part_triangles, want.part_triangles);
        assert_eq!(got.cumulative_area_m2, want.cumulative_area_m2);
        assert_eq!(got.rest_diagonal_m, want.rest_diagonal_m);
    }

    fn area(soup: &TriangleSoup) -> f64 {
        soup.triangles
            .iter()
            .map(|t| {
                let p = |i: u32| Vector3::from(soup.vertices[i as usize].map(|x| x as f64));
                0.5 * (p(t[1]) - p(t[0])).cross(&(p(t[2]) - p(t[0]))).norm()
            })
            .sum()
    }

    // The alias table's draw frequencies match its weights (chi-square-free check: each
    // frequency within 5 sigma of its binomial expectation).
    #[test]
    fn alias_table_draws_by_weight() {
        let weights = [0.0, 1.0, 2.0, 7.0, 0.5, 0.0, 3.5];
        let table = AliasTable::new(&weights);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = 200_000;
        let mut counts = [0usize; 7];
        for _ in 0..n {
            counts[table.draw(&mut rng)] += 1;
        }
        let total: f64 = weights.iter().sum();
        for (w, c) in weights.iter().zip(counts) {
            let p = w / total;
            let sigma = (n as f64 * p * (1.0 - p)).sqrt();
            assert!((c as f64 - n as f64 * p).abs() <= 5.0 * sigma + 1e-9, "{w}: {c}");
        }
    }

    #[test]
    fn primitive_areas_match_formulas() {
        assert!((area(&box_soup([1.0, 2.0, 3.0])) - 22.0).abs() < 1e-5);
        let cyl = area(&cylinder_soup(1.0, 2.0, 256));
        let exact = 2.0 * std::f64::consts::PI * 1.0 * 2.0 + 2.0 * std::f64::consts::PI;
        assert!((cyl - exact).abs() / exact < 1e-3, "{cyl} {exact}");
        let sph = area(&sphere_soup(1.0, 128, 256));
        assert!(
            (sph - 4.0 * std::f64::consts::PI).abs() / (4.0 * std::f64::consts::PI) < 1e-3,
            "{sph}"
        );
    }

    // Area weighting: a unit square and a 3x unit square get points in ratio 1:3 beyond the
    // per-part floor, and every point lies on its triangle's plane.
    #[test]
    fn sampling_is_area_weighted_above_the_floor() {
        let square = |s: f64, z: f64, part: u16| {
            vec![
                (
                    [Point3::new(0.0, 0.0, z), Point3::new(s, 0.0, z), Point3::new(0.0, s, z)],
                    part,
                ),
                (
                    [Point3::new(s, 0.0, z), Point3::new(s, s, z), Point3::new(0.0, s, z)],
                    part,
                ),
            ]
        };
        let mut triangles = square(3f64.sqrt(), 1.0, 1);
        triangles.extend(square(1.0, 0.0, 0));
        let poses = [Iso::identity(), Iso::identity()];
        let g = ObjectGeometry::new(triangles, 2, &poses);
        assert_eq!(g.part_triangles, vec![0..2, 2..4]);
        assert!((g.part_area_m2[1] - 3.0).abs() < 1e-12);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let n = 40_000;
        let (cloud, floor) = sample_surface(&g, &poses, &[Motion::Static, Motion::Rotating], n, 5000, &mut rng);
        assert_eq!(floor, 5000);
        let ones = cloud.part.iter().filter(|&&p| p == 1).count() as f64;
        let expected = 5000.0 + 0.75 * (n as f64 - 10_000.0);
        assert!(
            (ones - expected).abs() < 4.0 * (30_000.0f64 * 0.75 * 0.25).sqrt(),
            "{ones} vs {expected}"
        );
        for ((p, &part), &motion) in cloud.points.iter().zip(&cloud.part).zip(&cloud.motion) {
            assert_eq!(p[2], part as f32);
            assert_eq!(motion as u16, part, "part 0 is static (0), part 1 rotating (1)");
        }
        // Random order: the first tenth holds both parts in about the same proportion.
        let head = cloud.part[..n / 10].iter().filter(|&&p| p == 1).count() as f64 / (n / 10) as f64;
        assert!((head - ones / n as f64).abs() < 0.03, "{head}");
    }

    // Against a plain set of (part, sorted corners): which triangles stay and in what order,
    // with repeats in every winding, across parts (kept in each), and among many distinct ones.
    #[test]
    fn first_copies_are_those_a_set_of_sorted_corners_keeps() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let corners: Vec<Point3<f64>> = (0..40)
            .map(|_| Point3::new(rng.random::<f64>(), rng.random::<f64>(), rng.random::<f64>()))
            .collect();
        let mut triangles = Vec::new();
        let mut part = Vec::new();
        for p in 0..3u16 {
            for _ in 0..2000 {
                let t = [0, 1, 2].map(|_| corners[rng.random_range(0..corners.len())]);
                let turned = match rng.random_range(0..4) {
                    0 => [t[1], t[2], t[0]],
                    1 => [t[0], t[2], t[1]],
                    _ => t,
                };
                triangles.push(turned);
                part.push(p);
            }
        }
        let mut seen = std::collections::HashSet::new();
        let expected: Vec<([Point3<f64>; 3], u16)> = triangles
            .iter()
            .zip(&part)
            .filter(|(t, p)| {
                let mut key = t.map(|c| [c.x.to_bits(), c.y.to_bits(), c.z.to_bits()]);
                key.sort_unstable();
                seen.insert((**p, key))
            })
            .map(|(t, p)| (*t, *p))
            .collect();
        assert!(expected.len() < triangles.len() && expected.len() > triangles.len() / 2);
        keep_first_copies(&mut triangles, &mut part);
        let got: Vec<([Point3<f64>; 3], u16)> = triangles.into_iter().zip(part).collect();
        assert_eq!(got, expected);
    }

    // A face given twice (both windings, and once more as it was) is one surface: its part's
    // area counts it once and it gets the points of its area, not three times as many.
    #[test]
    fn repeated_faces_are_sampled_as_one_surface() {
        let square = |x0: f64| {
            let (a, b, c, d) = (
                Point3::new(x0, 0.0, 0.0),
                Point3::new(x0 + 1.0, 0.0, 0.0),
                Point3::new(x0 + 1.0, 1.0, 0.0),
                Point3::new(x0, 1.0, 0.0),
            );
            [[a, b, c], [a, c, d]]
        };
        let mut triangles: Vec<([Point3<f64>; 3], u16)> = square(0.0).into_iter().map(|t| (t, 0)).collect();
        for t in square(1.0) {
            triangles.extend([(t, 0), ([t[0], t[2], t[1]], 0), ([t[1], t[2], t[0]], 0)]);
        }
        let poses = [Iso::identity()];
        let g = ObjectGeometry::new(triangles, 1, &poses);
        assert_eq!(g.triangles.len(), 4);
        assert!((g.part_area_m2[0] - 2.0).abs() < 1e-12 && (g.total_area_m2() - 2.0).abs() < 1e-12);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let n = 20_000;
        let (cloud, _) = sample_surface(&g, &poses, &[Motion::Static], n, 0, &mut rng);
        let right = cloud.points.iter().filter(|p| p[0] > 1.0).count() as f64;
        assert!(
            (right - n as f64 / 2.0).abs() < 4.0 * (n as f64 * 0.25).sqrt(),
            "{right} of {n}"
        );
    }

    // A double-sided mesh (every triangle also in the other winding) makes the collision mesh
    // of its single-sided self, and the contact depths are those of the doubled meshes.
    #[test]
    fn repeated_triangles_leave_the_collision_meshes_and_their_depths_alone() {
        let corners = |soup: &TriangleSoup, flip: bool| -> Vec<[Point3<f64>; 3]> {
            soup.triangles
                .iter()
                .map(|t| {
                    let t = if flip { [t[0], t[2], t[1]] } else { *t };
                    t.map(|i| soup.vertices[i as usize].map(f64::from).into())
                })
                .collect()
        };
        let (unit, bar) = (box_soup([1.0; 3]), box_soup([0.6, 0.2, 0.2]));
        let mut triangles: Vec<([Point3<f64>; 3], u16)> = Vec::new();
        for (part, soup) in [(0u16, &unit), (1, &bar)] {
            for flip in [false, true, false] {
                triangles.extend(corners(soup, flip).into_iter().map(|t| (t, part)));
            }
        }
        let poses = [Iso::identity(), Iso::identity()];
        let soups = collision_soups(&ObjectGeometry::new(triangles, 2, &poses), 2);
        assert_eq!(soups.iter().map(|v| v.len()).collect::<Vec<_>>(), vec![36, 36]);
        let mesh = |v: &Vec<Point3<f32>>| {
            let n = v.len() as u32 / 3;
            TriMesh::new(v.clone(), (0..n).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect()).unwrap()
        };
        let doubled = |soup: &TriangleSoup| {
            let v: Vec<Point3<f32>> = [false, true]
                .into_iter()
                .flat_map(|flip| corners(soup, flip))
                .flat_map(|t| t.map(|c| c.cast::<f32>()))
                .collect();
            mesh(&v)
        };
        let (once, twice) = ((mesh(&soups[0]), mesh(&soups[1])), (doubled(&unit), doubled(&bar)));
        for x in [0.5 + 0.3 - 0.02, 0.5 + 0.3 - 0.1, 0.3, 0.81f32] {
            let at = Isometry3::translation(x, 0.01, -0.02);
            let depth = |(a, b): &(TriMesh, TriMesh)| mesh_penetration_m(a, &Isometry3::identity(), b, &at);
            assert!(
                (depth(&once) - depth(&twice)).abs() < 1e-6,
                "x {x}: {} {}",
                depth(&once),
                depth(&twice)
            );
        }
    }

    fn trimesh(soup: &TriangleSoup) -> TriMesh {
        let v = soup.vertices.iter().map(|p| Point3::from(*p)).collect();
        TriMesh::new(v, soup.triangles.clone()).unwrap()
    }

    // Depth by hand: a 0.6 m bar pushed `d` into the +x face of a unit box (surface meshes,
    // as real parts are) interpenetrates by `d` (the shift that separates them); placed clear
    // of the box it has none. The bar's end faces lie inside the box and touch no triangle of
    // it: only the crossing side faces count, as for a real door grazing its frame.
    #[test]
    fn penetration_depth_of_a_bar_in_a_box() {
        let (unit, bar) = (trimesh(&box_soup([1.0; 3])), trimesh(&box_soup([0.6, 0.2, 0.2])));
        let place = |x: f32| Isometry3::translation(x, 0.0, 0.0);
        for d in [0.004f32, 0.02, 0.1] {
            let depth = mesh_penetration_m(&unit, &Isometry3::identity(), &bar, &place(0.5 + 0.3 - d));
            assert!((depth - d).abs() < 1e-4 + 0.02 * d, "pushed {d}: depth {depth}");
        }
        assert_eq!(
            mesh_penetration_m(&unit, &Isometry3::identity(), &bar, &place(0.81)),
            0.0
        );
    }
}
