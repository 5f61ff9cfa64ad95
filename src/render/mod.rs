//! Depth and part-id frames of posed scenes: the only wgpu code (`gpu`) and its exact CPU
//! oracle and fallback, a parry3d ray caster (`raycast`).
//!
//! Conventions: cameras are pinhole, OpenCV frame (x right, y down, z forward), pixel (i, j)
//! covers [i, i+1) x [j, j+1) and is sampled at its centre (i + 0.5, j + 0.5). `depth_m` is the
//! z coordinate of the hit in the camera frame (not the ray length); 0 means no hit. Each pixel
//! also carries the part id of the triangle it sees (`NO_PART` for none, `FLOOR` for the floor).
//! Noise lives in `sensor`; nothing here is random.

pub mod gpu;
pub mod raycast;

use parry3d::na::{Point3, UnitQuaternion, Vector3};

use crate::kinematics::Iso;
use crate::scene::ObjectGeometry;

/// Part id of pixels that see nothing.
pub const NO_PART: u16 = u16::MAX;
/// Part id of the floor plane.
pub const FLOOR: u16 = u16::MAX - 1;

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("no GPU adapter: {0}")]
    NoAdapter(String),
    #[error("GPU device error: {0}")]
    Device(String),
    #[error("scene has no triangles")]
    EmptyScene,
}

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Kinect v1: 640 x 480, f = 580 px, principal point at the image centre.
    pub fn kinect_v1() -> Self {
        Self {
            width: 640,
            height: 480,
            fx: 580.0,
            fy: 580.0,
            cx: 320.0,
            cy: 240.0,
        }
    }
    /// Cosine of the widest angle between the optical axis and a ray within the image (the
    /// ray through the farthest corner).
    pub fn widest_ray_cos(&self) -> f64 {
        let u = self.cx.max(self.width as f64 - self.cx) / self.fx;
        let v = self.cy.max(self.height as f64 - self.cy) / self.fy;
        1.0 / (1.0 + u * u + v * v).sqrt()
    }
    pub fn pixels(&self) -> usize {
        (self.width * self.height) as usize
    }
    /// Unit-z ray direction (x/z, y/z, 1) of a pixel centre, in the camera frame.
    pub fn ray(&self, i: u32, j: u32) -> Vector3<f64> {
        Vector3::new(
            (i as f64 + 0.5 - self.cx) / self.fx,
            (j as f64 + 0.5 - self.cy) / self.fy,
            1.0,
        )
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    pub world_from_camera: Iso,
}

impl Camera {
    /// A camera at `eye` looking at `target`, image "up" towards `up` (z up in the object frame).
    pub fn look_at(intrinsics: Intrinsics, eye: Point3<f64>, target: Point3<f64>, up: Vector3<f64>) -> Self {
        let z = (target - eye).normalize();
        let mut x = z.cross(&up);
        if x.norm() < 1e-9 {
            x = z.cross(&Vector3::x());
        }
        let x = x.normalize();
        let y = z.cross(&x);
        let rotation = parry3d::na::Rotation3::from_basis_unchecked(&[x, y, z]);
        let world_from_camera = Iso::from_parts(eye.coords.into(), UnitQuaternion::from_rotation_matrix(&rotation));
        Self {
            intrinsics,
            world_from_camera,
        }
    }

    /// The same camera moved by `offset_m` along its own x axis (the Kinect projector sits at
    /// +baseline along x).
    pub fn shifted_x(&self, offset_m: f64) -> Self {
        let t = self.world_from_camera * parry3d::na::Translation3::new(offset_m, 0.0, 0.0);
        Self {
            intrinsics: self.intrinsics,
            world_from_camera: t,
        }
    }
}

/// One rendered view.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    /// Row-major, metres along the camera z axis, 0 where nothing was hit.
    pub depth_m: Vec<f32>,
    /// Row-major part id per pixel (`NO_PART`, `FLOOR`, or a part id).
    pub part: Vec<u16>,
}

impl Frame {
    pub fn empty(width: u32, height: u32) -> Self {
        let n = (width * height) as usize;
        Self {
            width,
            height,
            depth_m: vec![0.0; n],
            part: vec![NO_PART; n],
        }
    }
    pub fn valid_pixels(&self) -> usize {
        self.depth_m.iter().filter(|&&d| d > 0.0).count()
    }
}

/// World-space triangles with their part ids: what renderers draw.
#[derive(Debug, Clone, Default)]
pub struct PosedScene {
    pub triangles: Vec<[[f32; 3]; 3]>,
    pub part: Vec<u16>,
}

impl PosedScene {
    /// The object's parts at `world_from_part`, plus (optionally) a square floor of half-size
    /// `floor_half_m` at the object's lowest point, facing up.
    pub fn new(geometry: &ObjectGeometry, world_from_part: &[Iso], floor_half_m: Option<f64>) -> Self {
        let mut scene = PosedScene {
            triangles: Vec::with_capacity(geometry.triangles.len() + 2),
            part: Vec::with_capacity(geometry.triangles.len() + 2),
        };
        let mut z_min = f64::MAX;
        // A part's repeated triangles (the other side of a double-sided face), which would
        // cover the same pixels at the same depth, are not in the geometry (ObjectGeometry::new).
        for (t, p) in geometry.triangles_with_parts() {
            let w = world_from_part[p as usize];
            let c = t.map(|v| w * v);
            for v in &c {
                z_min = z_min.min(v.z);
            }
            scene.triangles.push(c.map(|v| [v.x as f32, v.y as f32, v.z as f32]));
            scene.part.push(p);
        }
        if let (Some(h), true) = (floor_half_m, z_min.is_finite()) {
            scene.add_floor(z_min, h);
        }
        scene
    }

    /// Bounding box (min, max corners) of everything but the floor.
    pub fn object_bounds(&self) -> ([f64; 3], [f64; 3]) {
        let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
        for (t, &p) in self.triangles.iter().zip(&self.part) {
            if p == FLOOR {
                continue;
            }
            for v in t {
                for k in 0..3 {
                    lo[k] = lo[k].min(v[k] as f64);
                    hi[k] = hi[k].max(v[k] as f64);
                }
            }
        }
        (lo, hi)
    }

    /// Two triangles covering [-h, h]^2 at height z, normal +z.
    pub fn add_floor(&mut self, z: f64, h: f64) {
        let (z, h) = (z as f32, h as f32);
        let (a, b, c, d) = ([-h, -h, z], [h, -h, z], [h, h, z], [-h, h, z]);
        self.triangles.push([a, b, c]);
        self.triangles.push([a, c, d]);
        self.part.extend([FLOOR, FLOOR]);
    }
}

/// The renderers khfarm has, behind one interface so that callers never branch on which.
pub enum Renderer {
    Gpu(Box<gpu::GpuRenderer>),
    Raycast(raycast::RaycastRenderer),
}

impl Renderer {
    pub fn name(&self) -> String {
        match self {
            Renderer::Gpu(g) => format!("wgpu ({})", g.adapter_name()),
            Renderer::Raycast(_) => "raycast (parry3d, CPU)".into(),
        }
    }

    /// The kind this renderer is: `Raycast` for a `Wgpu` request that fell back.
    pub fn kind(&self) -> RendererKind {
        match self {
            Renderer::Gpu(_) => RendererKind::Wgpu,
            Renderer::Raycast(_) => RendererKind::Raycast,
        }
    }

    /// Renders every camera of `cameras` (one submission on the GPU).
    pub fn render(&mut self, scene: &PosedScene, cameras: &[Camera]) -> Result<Vec<Frame>, RenderError> {
        if scene.triangles.is_empty() {
            return Err(RenderError::EmptyScene);
        }
        match self {
            Renderer::Gpu(g) => g.render(scene, cameras),
            Renderer::Raycast(r) => Ok(r.render(scene, cameras)),
        }
    }
}

/// Which renderer a job asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RendererKind {
    /// wgpu (Vulkan; lavapipe on CPU-only machines), falling back to raycast when no adapter.
    Wgpu,
    /// parry3d ray casting on the CPU (exact; the test oracle).
    Raycast,
}

/// Opens the asked-for renderer; `Wgpu` falls back to ray casting with one line on stderr
/// when no adapter can be had.
pub fn open(kind: RendererKind) -> Renderer {
    open_exact(kind).unwrap_or_else(|e| {
        eprintln!("khfarm: {e}; rendering with the CPU ray caster instead (its scans' bytes differ from wgpu's)");
        Renderer::Raycast(raycast::RaycastRenderer)
    })
}

/// Opens exactly the asked-for renderer: `Wgpu` without an adapter is an error.
pub fn open_exact(kind: RendererKind) -> Result<Renderer, RenderError> {
    Ok(match kind {
        RendererKind::Raycast => Renderer::Raycast(raycast::RaycastRenderer),
        RendererKind::Wgpu => Renderer::Gpu(Box::new(gpu::GpuRenderer::new()?)),
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Three boxes on a floor, a box's worth of occlusion and grazing edges included.
    pub(crate) fn boxes_scene() -> PosedScene {
        let mut scene = PosedScene::default();
        let boxes = [
            ([0.0, 0.0, 0.25], [0.5, 0.4, 0.5]),
            ([0.35, 0.3, 0.15], [0.2, 0.2, 0.3]),
            ([-0.3, -0.35, 0.4], [0.15, 0.15, 0.8]),
        ];
        for (part, (c, size)) in boxes.iter().enumerate() {
            let soup = crate::scene::box_soup(*size);
            for t in &soup.triangles {
                scene.triangles.push(t.map(|i| {
                    let v = soup.vertices[i as usize];
                    [v[0] + c[0] as f32, v[1] + c[1] as f32, v[2] + c[2] as f32]
                }));
                scene.part.push(part as u16);
            }
        }
        scene.add_floor(0.0, 10.0);
        scene
    }

    // A double-sided part (each triangle also in the other winding, as real meshes often are)
    // is posed with each triangle once, and the exact ray caster sees the same depths and parts
    // as it does with both sides.
    #[test]
    fn double_sided_parts_are_drawn_once_with_the_same_depths() {
        let soup = crate::scene::box_soup([0.5, 0.4, 0.6]);
        let corner = |i: u32| {
            let v = soup.vertices[i as usize];
            Point3::new(v[0] as f64, v[1] as f64, v[2] as f64 + 0.3)
        };
        let mut triangles = Vec::new();
        for t in &soup.triangles {
            triangles.push(([corner(t[0]), corner(t[1]), corner(t[2])], 0u16));
            triangles.push(([corner(t[0]), corner(t[2]), corner(t[1])], 0u16));
        }
        let poses = [Iso::translation(0.1, -0.05, 0.0)];
        let geometry = ObjectGeometry::new(triangles.clone(), 1, &poses);
        let once = PosedScene::new(&geometry, &poses, Some(5.0));
        assert_eq!(once.triangles.len(), 12 + 2, "the box once, and the floor");
        let mut both = PosedScene::default();
        for (t, p) in &triangles {
            both.triangles.push(t.map(|v| {
                let w = poses[0] * v;
                [w.x as f32, w.y as f32, w.z as f32]
            }));
            both.part.push(*p);
        }
        both.add_floor(0.0, 5.0);
        let cams: Vec<Camera> = (0..3)
            .map(|v| {
                let a = v as f64 * 2.1;
                let eye = Point3::new(1.5 * a.cos(), 1.5 * a.sin(), 1.2);
                Camera::look_at(Intrinsics::kinect_v1(), eye, Point3::new(0.0, 0.0, 0.3), Vector3::z())
            })
            .collect();
        let (a, b) = (
            raycast::RaycastRenderer.render(&once, &cams),
            raycast::RaycastRenderer.render(&both, &cams),
        );
        for (fa, fb) in a.iter().zip(&b) {
            assert!(fa.valid_pixels() > 10_000);
            assert_eq!(fa.part, fb.part);
            for (da, db) in fa.depth_m.iter().zip(&fb.depth_m) {
                assert!((da - db).abs() <= 1e-6, "{da} {db}");
            }
        }
    }

    // The wgpu renderer against the exact ray caster: depth within 1 mm on at least 99% of the
    // pixels both see, and the same part id there. Needs a Vulkan driver (lavapipe in CI).
    #[test]
    fn wgpu_matches_raycast_on_boxes() {
        let mut gpu = match gpu::GpuRenderer::new() {
            Ok(g) => g,
            Err(e) if std::env::var_os("KHFARM_REQUIRE_GPU").is_none() => {
                eprintln!("SKIP: {e}");
                return;
            }
            Err(e) => panic!("KHFARM_REQUIRE_GPU is set but {e}"),
        };
        let scene = boxes_scene();
        let k = Intrinsics::kinect_v1();
        let cams: Vec<Camera> = (0..4)
            .map(|v| {
                let a = v as f64 * 1.3;
                Camera::look_at(
                    k,
                    Point3::new(1.6 * a.cos(), 1.6 * a.sin(), 1.0),
                    Point3::new(0.0, 0.0, 0.3),
                    Vector3::z(),
                )
            })
            .collect();
        let exact = raycast::RaycastRenderer.render(&scene, &cams);
        let fast = gpu.render(&scene, &cams).unwrap();
        for (e, f) in exact.iter().zip(&fast) {
            let both: Vec<usize> = (0..e.depth_m.len())
                .filter(|&i| e.depth_m[i] > 0.0 && f.depth_m[i] > 0.0)
                .collect();
            assert!(both.len() > 100_000, "{}", both.len());
            let close = both
                .iter()
                .filter(|&&i| (e.depth_m[i] - f.depth_m[i]).abs() < 1e-3)
                .count();
            let same_part = both.iter().filter(|&&i| e.part[i] == f.part[i]).count();
            assert!(close as f64 >= 0.99 * both.len() as f64, "{close} of {}", both.len());
            assert!(
                same_part as f64 >= 0.99 * both.len() as f64,
                "{same_part} of {}",
                both.len()
            );
            let seen_by_one = (0..e.depth_m.len())
                .filter(|&i| (e.depth_m[i] > 0.0) != (f.depth_m[i] > 0.0))
                .count();
            assert!(seen_by_one < e.depth_m.len() / 100, "{seen_by_one}");
        }
    }
}
