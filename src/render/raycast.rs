//! The exact CPU renderer: one parry3d ray per pixel against a BVH of the posed scene, rows in
//! parallel with rayon. It is the oracle for the wgpu renderer and the fallback without one.

use parry3d::na::{Point3, Vector3};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{FeatureId, TriMesh};
use rayon::prelude::*;

use super::{Camera, Frame, PosedScene, NO_PART};

/// Stateless: the BVH is built per scene, inside `render`.
pub struct RaycastRenderer;

impl RaycastRenderer {
    pub fn render(&self, scene: &PosedScene, cameras: &[Camera]) -> Vec<Frame> {
        let Some(mesh) = build_mesh(scene) else {
            return cameras
                .iter()
                .map(|c| Frame::empty(c.intrinsics.width, c.intrinsics.height))
                .collect();
        };
        cameras
            .iter()
            .map(|camera| render_view(&mesh, &scene.part, camera))
            .collect()
    }
}

fn build_mesh(scene: &PosedScene) -> Option<TriMesh> {
    let vertices: Vec<Point3<f32>> = scene
        .triangles
        .iter()
        .flat_map(|t| t.map(|v| Point3::new(v[0], v[1], v[2])))
        .collect();
    let indices: Vec<[u32; 3]> = (0..scene.triangles.len() as u32)
        .map(|i| [3 * i, 3 * i + 1, 3 * i + 2])
        .collect();
    TriMesh::new(vertices, indices).ok()
}

fn render_view(mesh: &TriMesh, part_of: &[u16], camera: &Camera) -> Frame {
    let k = camera.intrinsics;
    let mut frame = Frame::empty(k.width, k.height);
    let world_from_camera = camera.world_from_camera;
    let origin = Point3::from(world_from_camera.translation.vector.cast::<f32>());
    let n_tri = part_of.len() as u32;
    frame
        .depth_m
        .par_chunks_mut(k.width as usize)
        .zip(frame.part.par_chunks_mut(k.width as usize))
        .enumerate()
        .for_each(|(j, (depth_row, part_row))| {
            for i in 0..k.width {
                let dir_cam = k.ray(i, j as u32);
                let norm = dir_cam.norm();
                let dir_world: Vector3<f32> = (world_from_camera.rotation * (dir_cam / norm)).cast();
                let ray = Ray::new(origin, dir_world);
                if let Some(hit) = mesh.cast_local_ray_and_get_normal(&ray, 1e3, false) {
                    let tri = match hit.feature {
                        FeatureId::Face(f) => f % n_tri,
                        _ => continue,
                    };
                    // Ray length to camera-z depth: the unit-z direction had length `norm`.
                    depth_row[i as usize] = (hit.time_of_impact as f64 / norm) as f32;
                    part_row[i as usize] = part_of[tri as usize];
                } else {
                    part_row[i as usize] = NO_PART;
                }
            }
        });
    frame
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::{Intrinsics, FLOOR};

    // A floor seen straight down from 2 m: every pixel at depth 2, labelled floor; a camera
    // looking away sees nothing.
    #[test]
    fn floor_from_above_is_flat() {
        let mut scene = PosedScene::default();
        scene.add_floor(0.0, 50.0);
        let k = Intrinsics {
            width: 64,
            height: 48,
            fx: 58.0,
            fy: 58.0,
            cx: 32.0,
            cy: 24.0,
        };
        let down = Camera::look_at(k, Point3::new(0.0, 0.0, 2.0), Point3::new(0.0, 0.0, 0.0), Vector3::y());
        let up = Camera::look_at(k, Point3::new(0.0, 0.0, 2.0), Point3::new(0.0, 0.0, 5.0), Vector3::y());
        let frames = RaycastRenderer.render(&scene, &[down, up]);
        assert!(frames[0].depth_m.iter().all(|&d| (d - 2.0).abs() < 1e-5));
        assert!(frames[0].part.iter().all(|&p| p == FLOOR));
        assert_eq!(frames[1].valid_pixels(), 0);
    }
}
