//! Noisy samples: a simulated robot scans the posed object from several viewpoints with a
//! depth sensor, and the frames are fused into one labelled cloud. Same objects, poses and
//! splits as clean data from the same seed (the pose draws are shared), so the two pair up.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::kinematics::pose::derive_seed;
use crate::kinematics::Iso;
use crate::render::{Camera, Frame, PosedScene, Renderer, FLOOR, NO_PART};
use crate::scene::{LabelledCloud, ObjectGeometry};
use crate::sensor::{Fusion, Region, SensorModel};

/// The scanning rig and sensor. Every field documents its default.
#[derive(Debug, Clone, Serialize)]
pub struct ScanOptions {
    /// Viewpoints per sample, on a band around the object. Default: 8.
    pub views: usize,
    /// Camera distance to the object's centre, m, drawn uniformly. Default: 1.0 to 2.5. A
    /// camera that this puts nearer the object's bounding box than the sensor can measure is
    /// moved out along its line to the centre until it is not ([`rig`]).
    pub distance_m: (f64, f64),
    /// Camera elevation above the object's centre, degrees, drawn uniformly. Default: 15 to 45.
    pub elevation_deg: (f64, f64),
    /// Fusion voxel edge as a fraction of the object's rest diagonal (at least 2 mm). Default: 1/400.
    pub voxel_rel: f64,
    pub sensor: SensorModel,
}

impl Default for ScanOptions {
    fn default() -> Self {
        Self {
            views: 8,
            distance_m: (1.0, 2.5),
            elevation_deg: (15.0, 45.0),
            voxel_rel: 1.0 / 400.0,
            sensor: SensorModel::kinect_v1(),
        }
    }
}

/// What a noisy sample adds to `/kinematics`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct NoisyInfo {
    pub sensor: String,
    pub views: u32,
    /// Views in which the sensor measured at least one pixel of the object.
    pub views_with_object: u32,
    /// Distinct fusion voxels observed before drawing the cloud's points.
    pub observed_points: u32,
    /// Parts with geometry that no view saw (they have no points).
    pub unseen_parts: Vec<u16>,
}

/// `V` cameras on a band around the centre of the object's bounding box `bounds` (min, max
/// corners), seeded: evenly spread azimuths with jitter, random elevation and distance, each
/// looking at the centre with z up.
///
/// A camera is kept out of the sensor's near range: where the drawn distance leaves it nearer
/// the bounding box than `min_depth_m / cos(widest ray)` (so that every point of the box
/// within its image lies at least `min_depth_m` deep), it is moved out along its line to the
/// centre to that distance from the box. A large real object seen from the default 1.0 m
/// otherwise gave a view without a single valid pixel (PartNet-Mobility's 45213, 1.5 m wide:
/// a camera 0.11 m from its side). The draws are the same either way, so cameras already far
/// enough stay exactly where they were.
pub fn rig(bounds: ([f64; 3], [f64; 3]), opts: &ScanOptions, seed: u64) -> Vec<Camera> {
    use parry3d::na::{Point3, Vector3};
    let (lo, hi) = (Point3::from(bounds.0), Point3::from(bounds.1));
    let target = Point3::from((lo.coords + hi.coords) / 2.0);
    let near_m = opts.sensor.min_depth_m / opts.sensor.intrinsics.widest_ray_cos();
    let box_distance = |p: Point3<f64>| (lo - p).sup(&(p - hi)).sup(&Vector3::zeros()).norm();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let offset = rng.random_range(0.0..std::f64::consts::TAU);
    (0..opts.views)
        .map(|v| {
            let az = offset + std::f64::consts::TAU * (v as f64 + rng.random_range(-0.25..0.25)) / opts.views as f64;
            let el = rng
                .random_range(opts.elevation_deg.0..=opts.elevation_deg.1)
                .to_radians();
            let d = rng.random_range(opts.distance_m.0..=opts.distance_m.1);
            let dir = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            let mut eye = target + dir * d;
            if box_distance(eye) < near_m {
                // Along a ray out of the box the distance to it only grows: bisect for the
                // nearest point at `near_m`, keeping the end that is far enough.
                let (mut t_in, mut t_out) = (d, d + (hi - lo).norm() + near_m);
                for _ in 0..64 {
                    let t = 0.5 * (t_in + t_out);
                    if box_distance(target + dir * t) < near_m {
                        t_in = t;
                    } else {
                        t_out = t;
                    }
                }
                eye = target + dir * t_out;
            }
            Camera::look_at(opts.sensor.intrinsics, eye, target, Vector3::z())
        })
        .collect()
}

/// Renders `cameras` and, when the sensor model uses them, their projector views, in one
/// submission.
pub fn render_with_projectors(
    scene: &PosedScene,
    cameras: &[Camera],
    sensor: &SensorModel,
    renderer: &mut Renderer,
) -> Result<Vec<Frame>, crate::render::RenderError> {
    let mut all = cameras.to_vec();
    if sensor.uses_projector() {
        all.extend(cameras.iter().map(|c| sensor.projector(c)));
    }
    renderer.render(scene, &all)
}

/// Turns the frames of `render_with_projectors` into sensor frames, view `v` seeded by
/// (`seed`, 1, v), each over the `region` its reader needs.
pub fn simulate_views(
    frames: &[Frame],
    cameras: &[Camera],
    sensor: &SensorModel,
    seed: u64,
    region: Region,
) -> Vec<(Frame, Camera)> {
    simulate_views_from(0, frames, cameras, sensor, seed, region)
}

/// [`simulate_views`] for views `first_view..` of a rig (`cameras` are those views'), so that a
/// rig can be rendered and simulated a group of views at a time with the same frames.
pub fn simulate_views_from(
    first_view: usize,
    frames: &[Frame],
    cameras: &[Camera],
    sensor: &SensorModel,
    seed: u64,
    region: Region,
) -> Vec<(Frame, Camera)> {
    let (clean, projector) = frames.split_at(cameras.len());
    // Views in parallel: each has its own seeded generator, so the frames do not depend on
    // the thread count.
    cameras
        .par_iter()
        .enumerate()
        .map(|(v, cam)| {
            let view = (first_view + v) as u64;
            let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(seed, &[1, view]));
            // Without projector views (a sensor that does not use them) simulate ignores it.
            let projector = projector.get(v).unwrap_or(&clean[v]);
            (sensor.simulate_region(&clean[v], projector, &mut rng, region), *cam)
        })
        .collect()
}

/// Pixels of a sensor frame that measured the object (not the floor, not nothing).
pub fn object_pixels(frame: &Frame) -> usize {
    frame
        .depth_m
        .iter()
        .zip(&frame.part)
        .filter(|(&d, &p)| d > 0.0 && p != FLOOR && p != NO_PART)
        .count()
}

/// Fuses sensor views into exactly `points` points, seeded by (`seed`, 2). Returns the cloud,
/// the observed voxels and the per-part floor used.
pub fn fuse_views(
    views: &[(Frame, Camera)],
    motions: &[u8],
    rest_diagonal_m: f64,
    points: usize,
    min_part_points: usize,
    opts: &ScanOptions,
    seed: u64,
) -> (LabelledCloud, usize, usize) {
    let mut fusion = view_fusion(rest_diagonal_m, opts);
    for (frame, camera) in views {
        fusion.add_view(frame, camera);
    }
    fused(fusion, motions, points, min_part_points, seed)
}

/// The fusion [`fuse_views`] adds views to (its voxel size from the object's size).
pub fn view_fusion(rest_diagonal_m: f64, opts: &ScanOptions) -> Fusion {
    Fusion::new((opts.voxel_rel * rest_diagonal_m).max(0.002))
}

/// [`fuse_views`]'s cloud from a fusion that every view was added to, in view order.
pub fn fused(
    fusion: Fusion,
    motions: &[u8],
    points: usize,
    min_part_points: usize,
    seed: u64,
) -> (LabelledCloud, usize, usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(seed, &[2]));
    fusion.finish(motions, points, min_part_points, &mut rng)
}

/// One scanned pose: the fused cloud, its scan details, the per-part point floor used, and
/// every view's sensor frame with its camera.
pub type ScannedPose = (LabelledCloud, NoisyInfo, usize, Vec<(Frame, Camera)>);

/// Renders, simulates and fuses one pose. `seed` is the sample's seed; the views' frames are
/// simulated over `region` (the whole frame only when they are kept).
#[allow(clippy::too_many_arguments)]
pub fn scan_pose(
    geometry: &ObjectGeometry,
    world_from_part: &[Iso],
    motions: &[u8],
    points: usize,
    min_part_points: usize,
    opts: &ScanOptions,
    renderer: &mut Renderer,
    seed: u64,
    region: Region,
) -> Result<ScannedPose, String> {
    let scene = PosedScene::new(geometry, world_from_part, Some(50.0));
    let cameras = rig(scene.object_bounds(), opts, derive_seed(seed, &[0]));
    let frames = render_with_projectors(&scene, &cameras, &opts.sensor, renderer)
        .map_err(|e| format!("rendering failed: {e}"))?;
    let views = simulate_views(&frames, &cameras, &opts.sensor, seed, region);
    let views_with_object = views.iter().filter(|(f, _)| object_pixels(f) > 0).count();
    if views_with_object == 0 {
        return Err(format!(
            "none of the {} views measured any pixel of the object",
            views.len()
        ));
    }
    let mut seen = vec![false; geometry.part_area_m2.len()];
    for (f, _) in &views {
        for (&d, &p) in f.depth_m.iter().zip(&f.part) {
            if d > 0.0 && (p as usize) < seen.len() {
                seen[p as usize] = true;
            }
        }
    }
    let unseen_parts = (0..seen.len())
        .filter(|&p| !seen[p] && geometry.part_area_m2[p] > 0.0)
        .map(|p| p as u16)
        .collect();
    let (cloud, observed, floor) = fuse_views(
        &views,
        motions,
        geometry.rest_diagonal_m,
        points,
        min_part_points,
        opts,
        seed,
    );
    let info = NoisyInfo {
        sensor: match opts.sensor.kind {
            crate::sensor::SensorKind::Kinect => "kinect_v1",
            crate::sensor::SensorKind::None => "none",
        }
        .into(),
        views: views.len() as u32,
        views_with_object: views_with_object as u32,
        observed_points: observed as u32,
        unseen_parts,
    };
    Ok((cloud, info, floor, views))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::raycast::RaycastRenderer;
    use crate::sensor::SensorKind;

    // A cabinet 1.6 m wide seen from the default rig (1.0-2.5 m from its centre): the cameras the draws put
    // nearer its box than the Kinect can measure are moved out along their lines (and only
    // those: the rest are where a point-sized object's rig has them), so that no view sees
    // any of the object nearer than the sensor's minimum depth (from where they were drawn,
    // some did: those pixels measure nothing).
    #[test]
    fn cameras_stay_out_of_the_sensors_near_range() {
        let (lo, hi) = ([-0.8, -0.4, 0.0], [0.8, 0.4, 1.4]);
        let centre = [0.0, 0.0, 0.7];
        let opts = ScanOptions {
            views: 16,
            ..Default::default()
        };
        let near_m = opts.sensor.min_depth_m / opts.sensor.intrinsics.widest_ray_cos();
        assert!(
            (near_m - 0.5 * (1.0f64 + (320.0f64 / 580.0).powi(2) + (240.0f64 / 580.0).powi(2)).sqrt()).abs() < 1e-12
        );
        let box_distance = |e: parry3d::na::Vector3<f64>| {
            (0..3)
                .map(|k| (lo[k] - e[k]).max(e[k] - hi[k]).max(0.0).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        let drawn = rig((centre, centre), &opts, 7);
        let kept = rig((lo, hi), &opts, 7);
        let mut moved = 0;
        for (d, k) in drawn.iter().zip(&kept) {
            let (de, ke) = (
                d.world_from_camera.translation.vector,
                k.world_from_camera.translation.vector,
            );
            assert!(
                box_distance(ke) >= near_m - 1e-9,
                "{ke:?} is {} m from the box",
                box_distance(ke)
            );
            if box_distance(de) >= near_m {
                assert_eq!(d.world_from_camera, k.world_from_camera);
            } else {
                moved += 1;
                let c = parry3d::na::Vector3::from(centre);
                let (drawn_out, kept_out) = (de - c, ke - c);
                assert!(
                    kept_out.norm() > drawn_out.norm() && (kept_out.normalize() - drawn_out.normalize()).norm() < 1e-9
                );
                assert!(box_distance(ke) < near_m + 1e-6, "moved no farther than needed");
            }
        }
        assert!(moved > 0 && moved < 16, "{moved} of 16 cameras moved");

        let soup = crate::scene::box_soup([1.6, 0.8, 1.4]);
        let mut scene = PosedScene::default();
        for t in &soup.triangles {
            scene.triangles.push(t.map(|i| {
                let v = soup.vertices[i as usize];
                [v[0], v[1], v[2] + 0.7]
            }));
            scene.part.push(0);
        }
        let (slo, shi) = scene.object_bounds();
        assert!((0..3).all(|k| (slo[k] - lo[k]).abs() < 1e-6 && (shi[k] - hi[k]).abs() < 1e-6));
        // Clean depth of the object's pixels: the nearest in each view.
        let mut renderer = Renderer::Raycast(RaycastRenderer);
        let mut nearest = |cameras: &[Camera]| -> Vec<f32> {
            let frames = renderer.render(&scene, cameras).unwrap();
            frames
                .iter()
                .map(|f| {
                    f.depth_m
                        .iter()
                        .zip(&f.part)
                        .filter(|(&d, &p)| d > 0.0 && p == 0)
                        .map(|(&d, _)| d)
                        .fold(f32::MAX, f32::min)
                })
                .collect()
        };
        let min_depth = opts.sensor.min_depth_m as f32;
        let now = nearest(&kept);
        assert!(now.iter().all(|&d| d >= min_depth - 1e-4 && d < f32::MAX), "{now:?}");
        let then = nearest(&drawn);
        assert!(then.iter().filter(|&&d| d < min_depth).count() > 0, "{then:?}");
    }

    // Projector views are rendered only for a sensor that reads them (the Kinect's shadows);
    // without them, a sensor that does not use them simulates the same frames.
    #[test]
    fn projector_views_only_for_sensors_that_use_them() {
        let mut scene = PosedScene::default();
        scene.add_floor(0.0, 5.0);
        let opts = ScanOptions {
            views: 3,
            ..Default::default()
        };
        let cameras = rig(([0.0, 0.0, 0.3], [0.0, 0.0, 0.3]), &opts, 1);
        let mut renderer = Renderer::Raycast(RaycastRenderer);
        let kinect = SensorModel::of_kind(SensorKind::Kinect);
        let none = SensorModel::of_kind(SensorKind::None);
        assert_eq!(
            render_with_projectors(&scene, &cameras, &kinect, &mut renderer)
                .unwrap()
                .len(),
            6
        );
        let frames = render_with_projectors(&scene, &cameras, &none, &mut renderer).unwrap();
        assert_eq!(frames.len(), 3, "no projector views for --sensor none");
        let views = simulate_views(&frames, &cameras, &none, 4, Region::Frame);
        for (v, (frame, _)) in views.iter().enumerate() {
            assert_eq!(frame.depth_m, frames[v].depth_m, "view {v} is its clean frame");
        }
    }
}
