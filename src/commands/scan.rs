//! `khfarm scan PATH --out DIR ...`: one posed object scanned by the simulated sensor, every
//! view written as files a person can open (EXR depth, 16-bit PNG parts, PNG preview), the
//! fused labelled cloud as PLY, and `scan.json` with the cameras.

use anyhow::{bail, Context};
use parry3d::na::{Point3, Vector3};
use rayon::prelude::*;

use super::inspect::{joint_values, load};
use super::Outcome;
use crate::cli::ScanArgs;
use crate::dataset::noisy::{
    fused, object_pixels, render_with_projectors, rig, simulate_views_from, view_fusion, ScanOptions,
};
use crate::kinematics::iso_to_rows;
use crate::kinematics::pose::derive_seed;
use crate::output::{write_depth_exr, write_part_png, write_ply, write_preview_png};
use crate::render::{open, Camera, PosedScene};
use crate::scene::load_geometry;
use crate::sensor::SensorModel;
use crate::urdf::mesh::MeshLimits;

/// Views rendered, simulated and written at once: enough for every core to encode files, few
/// enough that memory holds a handful of frames (a 640x480 view and its projector view take
/// about 12 MB of render targets and frames).
const VIEWS_AT_ONCE: usize = 8;

pub fn run(args: &ScanArgs) -> anyhow::Result<Outcome> {
    // Every simulated view allocates and frees the same large frame buffers.
    crate::memory::keep_freed_buffers();
    let (source, model, category, _) = load(&args.path)?;
    let q = joint_values(&model, &args.joints)?;
    let mut roots = vec![source.root.clone()];
    for r in &args.mesh_root {
        roots.push(
            r.canonicalize()
                .with_context(|| format!("--mesh-root {} does not exist", r.display()))?,
        );
    }
    let geometry = load_geometry(&model, &roots, &MeshLimits::default())?;
    let world_from_part = model.part_poses(&model.forward(&q));
    let scene = PosedScene::new(&geometry, &world_from_part, Some(50.0));
    let sensor = SensorModel::of_kind(args.sensor);
    let opts = ScanOptions {
        views: args.views,
        sensor: sensor.clone(),
        ..Default::default()
    };
    let cameras: Vec<Camera> = match (args.eye, args.target) {
        (Some(eye), Some(target)) => vec![Camera::look_at(
            sensor.intrinsics,
            Point3::from(eye),
            Point3::from(target),
            Vector3::z(),
        )],
        (None, None) => {
            let mut opts = opts.clone();
            if let Some(d) = args.distance {
                if !(d > 0.0 && d.is_finite()) {
                    bail!("--distance must be a positive number of metres");
                }
                opts.distance_m = (d, d);
            }
            rig(scene.object_bounds(), &opts, derive_seed(args.seed, &[0]))
        }
        _ => bail!("--eye and --target go together"),
    };
    let mut renderer = open(args.renderer);
    eprintln!(
        "khfarm: scanning {} ({category}) from {} views with {}",
        source.id,
        cameras.len(),
        renderer.name()
    );
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let motions: Vec<u8> = model.parts.iter().map(|p| p.motion as u8).collect();
    let min_part_points = crate::dataset::SampleOptions::default().min_part_points;
    // A group of views at a time: rendered (with their projector views), simulated, written
    // (each view's files in parallel; a file's bytes depend only on its view) and added to the
    // fusion, then dropped, so memory holds a group's frames whatever the number of views.
    let mut fusion = view_fusion(geometry.rest_diagonal_m, &opts);
    let mut written: Vec<(usize, serde_json::Value)> = Vec::with_capacity(cameras.len());
    let (mut frames_rendered, mut render_s) = (0, 0.0);
    for (group, group_cameras) in cameras.chunks(VIEWS_AT_ONCE).enumerate() {
        let first_view = group * VIEWS_AT_ONCE;
        let clock = std::time::Instant::now();
        let frames = render_with_projectors(&scene, group_cameras, &sensor, &mut renderer)?;
        render_s += clock.elapsed().as_secs_f64();
        frames_rendered += frames.len();
        let views = simulate_views_from(
            first_view,
            &frames,
            group_cameras,
            &sensor,
            args.seed,
            crate::sensor::Region::Frame,
        );
        drop(frames);
        // The fusion (one thread, in view order) runs beside the files' encoding.
        let (files, ()) = rayon::join(
            || write_views(args, first_view, &views),
            || {
                for (frame, camera) in &views {
                    fusion.add_view(frame, camera);
                }
            },
        );
        written.extend(files?);
    }
    eprintln!(
        "khfarm: rendered {frames_rendered} frames ({} views{}) in {:.1} ms ({:.1} ms per frame)",
        cameras.len(),
        if sensor.uses_projector() {
            " and their projector views"
        } else {
            ""
        },
        render_s * 1e3,
        render_s * 1e3 / frames_rendered.max(1) as f64
    );
    let empty_views: Vec<usize> = written
        .iter()
        .enumerate()
        .filter(|(_, (seen, _))| *seen == 0)
        .map(|(v, _)| v)
        .collect();
    let view_json: Vec<serde_json::Value> = written.into_iter().map(|(_, j)| j).collect();
    let (cloud, observed, _) = fused(fusion, &motions, args.points, min_part_points, args.seed);
    write_ply(&args.out.join("fused.ply"), &cloud)?;
    let summary = serde_json::json!({
        "object": source.id, "category": category, "renderer": renderer.name(),
        "camera_frame": "OpenCV: x right, y down, z forward; depth is camera z in metres, 0 where invalid",
        "sensor": sensor, "views": view_json, "fused_points": cloud.points.len(), "observed_points": observed,
        "joint_values": model.joints.iter().enumerate().filter(|(_, j)| j.is_moving()).map(|(i, j)| (j.name.clone(), q.0[i])).collect::<std::collections::BTreeMap<_, _>>(),
    });
    crate::shard::write_atomic(
        &args.out.join("scan.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    eprintln!(
        "khfarm: wrote {} views and fused.ply ({} points from {observed} observed) to {}",
        cameras.len(),
        cloud.points.len(),
        args.out.display()
    );
    if !empty_views.is_empty() {
        eprintln!("khfarm: views {empty_views:?} measured no pixel of the object");
        return Ok(Outcome::Partial);
    }
    Ok(Outcome::Success)
}

/// Encodes and writes the files of views `first_view..` (each view's in parallel; a file's
/// bytes depend only on its view): the pixels that saw the object and scan.json's entry of
/// each view.
fn write_views(
    args: &ScanArgs,
    first_view: usize,
    views: &[(crate::render::Frame, Camera)],
) -> anyhow::Result<Vec<(usize, serde_json::Value)>> {
    views
        .par_iter()
        .enumerate()
        .map(|(k, (frame, cam))| -> anyhow::Result<(usize, serde_json::Value)> {
            let v = first_view + k;
            let seen = object_pixels(frame);
            write_depth_exr(
                &args.out.join(format!("view_{v:02}_depth.exr")),
                frame,
                args.depth_compression,
            )?;
            write_part_png(&args.out.join(format!("view_{v:02}_part.png")), frame)?;
            write_preview_png(&args.out.join(format!("view_{v:02}_preview.png")), frame)?;
            let json = serde_json::json!({
                "view": v,
                "world_from_camera": iso_to_rows(&cam.world_from_camera),
                "valid_pixels": frame.valid_pixels(),
                "object_pixels": seen,
            });
            Ok((seen, json))
        })
        .collect()
}
