//! `khfarm scan PATH --out DIR ...`: one posed object scanned by the simulated sensor, every
//! view written as files a person can open (EXR depth, 16-bit PNG parts, PNG preview), the
//! fused labelled cloud as PLY, and `scan.json` with the cameras.

use anyhow::{bail, Context};
use parry3d::na::{Point3, Vector3};
use rayon::prelude::*;

use super::inspect::{joint_values, load};
use super::Outcome;
use crate::cli::ScanArgs;
use crate::dataset::noisy::{fuse_views, object_pixels, render_with_projectors, rig, simulate_views, ScanOptions};
use crate::kinematics::iso_to_rows;
use crate::kinematics::pose::derive_seed;
use crate::output::{write_depth_exr, write_part_png, write_ply, write_preview_png};
use crate::render::{open, Camera, PosedScene};
use crate::scene::load_geometry;
use crate::sensor::SensorModel;
use crate::urdf::mesh::MeshLimits;

pub fn run(args: &ScanArgs) -> anyhow::Result<Outcome> {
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
            rig(scene.object_centre(), &opts, derive_seed(args.seed, &[0]))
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
    let clock = std::time::Instant::now();
    let frames = render_with_projectors(&scene, &cameras, &sensor, &mut renderer)?;
    let render_ms = clock.elapsed().as_secs_f64() * 1e3;
    eprintln!(
        "khfarm: rendered {} frames ({} views{}) in {render_ms:.1} ms ({:.1} ms per frame)",
        frames.len(),
        cameras.len(),
        if sensor.uses_projector() {
            " and their projector views"
        } else {
            ""
        },
        render_ms / frames.len() as f64
    );
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let views = simulate_views(&frames, &cameras, &sensor, args.seed);
    // Each view's files are encoded and written in parallel (each file's bytes depend only on
    // its view).
    let written: Vec<(usize, serde_json::Value)> = views
        .par_iter()
        .enumerate()
        .map(|(v, (frame, cam))| -> anyhow::Result<(usize, serde_json::Value)> {
            let seen = object_pixels(frame);
            write_depth_exr(&args.out.join(format!("view_{v:02}_depth.exr")), frame)?;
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
        .collect::<anyhow::Result<_>>()?;
    let empty_views: Vec<usize> = written
        .iter()
        .enumerate()
        .filter(|(_, (seen, _))| *seen == 0)
        .map(|(v, _)| v)
        .collect();
    let view_json: Vec<serde_json::Value> = written.into_iter().map(|(_, j)| j).collect();
    let motions: Vec<u8> = model.parts.iter().map(|p| p.motion as u8).collect();
    let min_part_points = crate::dataset::SampleOptions::default().min_part_points;
    let (cloud, observed, _) = fuse_views(
        &views,
        &motions,
        geometry.rest_diagonal_m,
        args.points,
        min_part_points,
        &opts,
        args.seed,
    );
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
