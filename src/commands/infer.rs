//! `khfarm infer`: one point cloud (a PLY or PCD file, or a stored sample) to a URDF with joint
//! axes, pivots and limits, a mesh per predicted part, `prediction.json`, and with `--simulate`
//! the URDF's check in rapier3d.

use anyhow::Context;

use super::{Outcome, UsageError};
use crate::cli::InferArgs;
use std::path::Path;

use crate::infer::learned_joint::choose;
use crate::infer::{infer_cloud, prediction_from_truth, Models};

/// Mesh voxels as a fraction of the cloud's bounding-box diagonal.
const VOXEL_REL: f64 = 1.0 / 48.0;

pub fn run(args: &InferArgs) -> anyhow::Result<Outcome> {
    let (points, source, stored) = match (&args.cloud, &args.data, &args.sample) {
        (Some(cloud), None, None) => (
            crate::infer::cloud::read_cloud(cloud, args.frame)?
                .into_iter()
                .map(|p| args.front.to_minus_x(p))
                .collect(),
            serde_json::json!({ "cloud": cloud }),
            None,
        ),
        (None, Some(_), Some(_)) if args.front != crate::infer::cloud::Front::MinusX => {
            return Err(UsageError::new(
                "--front turns a CLOUD file; a stored --sample is in its dataset's object frame",
            )
            .into())
        }
        (None, Some(data), Some(sample)) => {
            let s = stored_sample(data, sample)?;
            let r = &s.record;
            let source = serde_json::json!({ "data": data, "object_id": r.object_id, "pose_index": r.pose_index, "category": r.category, "data_type": r.data_type });
            (s.cloud.points.clone(), source, Some(s))
        }
        _ => return Err(UsageError::new("give a CLOUD file, or --data DIR with --sample OBJECT_ID:POSE").into()),
    };
    let device = args.backend.device()?;
    let (prediction, estimator) = match (&args.run, &stored) {
        (run, Some(s)) if args.truth_structure => {
            let head = match run {
                Some(run) => crate::learn::joint_head::load_joint_head(run, &device)?,
                None => None,
            };
            let joints = choose(
                args.joints,
                head.as_ref(),
                &device,
                run.as_deref().unwrap_or(Path::new("--run")),
            )?;
            eprintln!(
                "khfarm: joints of the true structure of {} points ({})",
                points.len(),
                joints.name()
            );
            (
                prediction_from_truth(&s.record, &s.cloud.points, &s.cloud.part, joints),
                joints.name(),
            )
        }
        (Some(run), _) => {
            let models = Models::load(run, &device)?;
            if let Some(cloud) = &args.cloud {
                let diagonal_m = crate::infer::bbox_diagonal(&points);
                crate::infer::cloud::check_scale(cloud, diagonal_m, models.largest_cloud_diagonal_m)?;
            }
            let joints = choose(args.joints, models.joint.as_ref(), &device, run)?;
            eprintln!(
                "khfarm: inferring the kinematic model of {} points (joints: {})",
                points.len(),
                joints.name()
            );
            (
                infer_cloud(
                    &models,
                    &points,
                    args.seed,
                    crate::infer::SegmentOptions {
                        draws: args.consensus as usize,
                        plane_split: !args.no_plane_split,
                    },
                    joints,
                    crate::infer::MotionOptions {
                        choice: args.motion,
                        sleeve_rule: !args.no_sleeve_rule,
                    },
                    &device,
                )?,
                joints.name(),
            )
        }
        _ => return Err(UsageError::new("give --run RUN_DIR (or --truth-structure with --data)").into()),
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let diag = crate::infer::bbox_diagonal(&points);
    let voxel_m = (VOXEL_REL * diag).max(1e-4);
    let files = crate::infer::urdf_out::write_urdf(&args.out, &points, &prediction, voxel_m)?;
    let drawn: Vec<crate::shard::prediction::DrawnJoint> = prediction
        .joints
        .iter()
        .filter_map(|j| {
            let e = j.estimate.as_ref()?;
            Some(crate::shard::prediction::DrawnJoint {
                name: format!("joint_{}", j.child),
                label: format!("joint_{} {} (part {} -> {})", j.child, e.kind.name(), j.parent, j.child),
                pivot_m: e.pivot_m,
                axis: e.axis,
            })
        })
        .collect();
    crate::shard::prediction::write_prediction_mcap(
        &args.out.join("prediction.mcap"),
        &points,
        &prediction.labels,
        &drawn,
        0.25 * diag,
    )?;
    let simulation = if args.simulate {
        let tolerance_m = 1.5 * voxel_m;
        let checks = crate::infer::simulate::check_urdf(std::path::Path::new(&files.urdf), tolerance_m)?;
        Some((checks, tolerance_m))
    } else {
        None
    };
    // For a stored sample with its true structure, each joint against the true one.
    let truth = stored
        .as_ref()
        .filter(|_| args.truth_structure)
        .map(|s| joint_errors(&s.record, &prediction));
    let json = serde_json::json!({
        "khfarm": env!("CARGO_PKG_VERSION"),
        "input": source,
        "joint_estimator": estimator,
        // Which network gave the parts their motion types (`--motion`), or the sample's truth.
        "motion_source": if args.truth_structure { "truth" } else { args.motion.name() },
        "run": args.run,
        "truth_structure": args.truth_structure,
        "seed": args.seed,
        "points": points.len(),
        "frame": if args.front == crate::infer::cloud::Front::MinusX {
            "object frame, z up, metres".to_string()
        } else {
            format!("object frame, z up, metres, turned about z so that the input's {} front faces -x", args.front.name())
        },
        "prediction": prediction,
        "urdf": files,
        "truth": truth,
        "simulation": simulation.as_ref().map(|(c, t)| serde_json::json!({ "tolerance_m": t, "joints": c })),
    });
    crate::shard::write_atomic(
        &args.out.join("prediction.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    for j in &prediction.joints {
        let what = match &j.estimate {
            None => "fixed".to_string(),
            Some(e) => format!(
                "{} axis [{:.3}, {:.3}, {:.3}] through [{:.3}, {:.3}, {:.3}] m{}",
                e.kind.name(),
                e.axis[0],
                e.axis[1],
                e.axis[2],
                e.pivot_m[0],
                e.pivot_m[1],
                e.pivot_m[2],
                e.limits
                    .map_or(String::new(), |[lo, hi]| format!(", limits [{lo:.3}, {hi:.3}]"))
            ),
        };
        println!(
            "part {} -> part {}: {what} (p_exist {:.3}{})",
            j.parent,
            j.child,
            j.p_exist,
            if prediction.parts.get(j.child).is_some_and(|p| p.sleeve) {
                "; a sleeve out of its parent: sliding, the networks said rotating"
            } else {
                ""
            }
        );
    }
    eprintln!(
        "khfarm: {} parts, {} joints -> {} (prediction.json, prediction.mcap, meshes/)",
        prediction.parts.len(),
        prediction.joints.len(),
        files.urdf
    );
    if let Some((checks, tolerance_m)) = simulation {
        let failed: Vec<String> = checks
            .iter()
            .filter(|c| !c.passed)
            .map(|c| format!("{} ({})", c.joint, c.reason.as_deref().unwrap_or("failed")))
            .collect();
        eprintln!(
            "khfarm: simulation (rapier3d, tolerance {:.4} m): {} of {} moving joints passed",
            tolerance_m,
            checks.len() - failed.len(),
            checks.len()
        );
        anyhow::ensure!(failed.is_empty(), "simulation check failed: {}", failed.join("; "));
    }
    Ok(Outcome::Success)
}

/// Per joint of a true-structure prediction: the true joint and the estimate's errors.
fn joint_errors(
    record: &crate::dataset::KinematicsRecord,
    prediction: &crate::infer::Prediction,
) -> Vec<serde_json::Value> {
    use crate::infer::joint::{axis_angle_deg, pivot_distance_m};
    prediction
        .joints
        .iter()
        .filter_map(|j| {
            let truth = &record.parts[j.child];
            let e = j.estimate.as_ref()?;
            let (axis, origin) = (truth.axis?, truth.origin?);
            let c = prediction.parts[j.child].centroid_m.map(|v| v as f64);
            Some(serde_json::json!({
                "child": j.child,
                "joint_type": truth.joint_type,
                "type_right": e.kind.name() == crate::infer::metrics::truth_kind(&truth.joint_type),
                "axis": axis,
                "origin": origin,
                "limits": truth.limits,
                "value": truth.joints.last().map(|j| j.value),
                "axis_error_deg": axis_angle_deg(e.axis, axis),
                "pivot_distance_m": e.kind.rotates().then(|| pivot_distance_m(e.pivot_m, e.axis, origin, axis, c)),
            }))
        })
        .collect()
}

/// The stored sample `OBJECT_ID:POSE` of a dataset (either split).
fn stored_sample(data: &std::path::Path, sample: &str) -> anyhow::Result<crate::shard::reader::StoredSample> {
    use burn::data::dataset::Dataset;
    let (object, pose) = sample
        .rsplit_once(':')
        .and_then(|(o, p)| Some((o, p.parse::<u32>().ok()?)))
        .ok_or_else(|| UsageError::new(format!("--sample '{sample}': expected OBJECT_ID:POSE (e.g. 40147:0)")))?;
    let dir = crate::store::local_dataset("--data", data).map_err(super::store_error)?;
    for split in [crate::dataset::Split::Test, crate::dataset::Split::Train] {
        let set = crate::learn::data::ShardDataset::open(&dir, split)?;
        for i in 0..set.len() {
            let s = set.get(i)?;
            if s.record.object_id == object && s.record.pose_index == pose {
                return Ok(s);
            }
        }
    }
    anyhow::bail!("{}: no sample {object}:{pose} in either split", data.display())
}
