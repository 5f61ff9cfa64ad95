//! `infer`'s result as one MCAP file that Foxglove and Rerun (`rerun mcap convert`, its
//! foxglove decoder) show without khfarm, in frame `object` (z up, metres), at log time 0:
//! - `/prediction/cloud`: `foxglove.PointCloud`, fields x, y, z (FLOAT32), part (UINT16) and
//!   red, green, blue, alpha (UINT8): every point coloured by its predicted part;
//! - `/prediction/joints`: `foxglove.SceneUpdate`, one entity per moving joint: an arrow along
//!   its axis from its pivot, a sphere at the pivot, and a label with its type (Foxglove draws
//!   it; Rerun 0.46 keeps SceneUpdate as a raw message);
//! - `/prediction/joint_frames`: `foxglove.FrameTransforms`, a frame `joint_K` per moving joint
//!   at its pivot with its x axis along the joint axis (drawn as axes by both viewers).

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

use foxglove::messages::{
    packed_element_field::NumericType, ArrowPrimitive, Color, FrameTransform, FrameTransforms, PointCloud, Pose,
    Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, TextPrimitive, Timestamp, Vector3,
};

use super::{add_foxglove_schema, packed_field, protobuf, ShardError};

/// One part's points, or one joint, to draw.
pub struct DrawnJoint {
    pub name: String,
    pub label: String,
    pub pivot_m: [f64; 3],
    pub axis: [f64; 3],
}

const FRAME: &str = "object";
const STRIDE: u32 = 18;

/// A colour per part, well apart around the hue circle (golden-angle steps).
pub fn part_colour(part: u16) -> [u8; 3] {
    let h = (part as f64 * 0.618_033_988_75).fract() * 6.0;
    let (s, v) = (0.75, 0.95);
    let c = v * s;
    let x = c * (1.0 - (h % 2.0 - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r, g, b].map(|u| ((u + m) * 255.0).round() as u8)
}

/// Writes `path` (atomically): the labelled cloud and the joints.
pub fn write_prediction_mcap(
    path: &Path,
    points: &[[f32; 3]],
    labels: &[u16],
    joints: &[DrawnJoint],
    arrow_m: f64,
) -> Result<(), ShardError> {
    let tmp = path.with_extension("mcap.tmp");
    let io = |source| ShardError::Io {
        path: tmp.clone(),
        source,
    };
    let file = std::fs::File::create(&tmp).map_err(io)?;
    let mcap_err = |source| ShardError::Mcap {
        path: tmp.clone(),
        source,
    };
    let options = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .profile("")
        .library(format!("khfarm {}", env!("CARGO_PKG_VERSION")));
    let mut writer = mcap::Writer::with_options(BufWriter::new(file), options).map_err(mcap_err)?;
    let no_meta = BTreeMap::new();
    let s_cloud = add_foxglove_schema::<PointCloud, _>(&mut writer).map_err(mcap_err)?;
    let s_scene = add_foxglove_schema::<SceneUpdate, _>(&mut writer).map_err(mcap_err)?;
    let s_tf = add_foxglove_schema::<FrameTransforms, _>(&mut writer).map_err(mcap_err)?;
    let tf = writer
        .add_channel(s_tf, "/prediction/joint_frames", "protobuf", &no_meta)
        .map_err(mcap_err)?;
    let cloud = writer
        .add_channel(s_cloud, "/prediction/cloud", "protobuf", &no_meta)
        .map_err(mcap_err)?;
    let scene = writer
        .add_channel(s_scene, "/prediction/joints", "protobuf", &no_meta)
        .map_err(mcap_err)?;
    let stamp = Timestamp::new(0, 0);
    let header = |channel_id: u16, sequence: u32| mcap::records::MessageHeader {
        channel_id,
        sequence,
        log_time: 0,
        publish_time: 0,
    };
    writer
        .write_to_known_channel(&header(cloud, 0), &encode_cloud(points, labels, stamp))
        .map_err(mcap_err)?;
    writer
        .write_to_known_channel(&header(scene, 0), &encode_joints(joints, arrow_m, stamp))
        .map_err(mcap_err)?;
    writer
        .write_to_known_channel(&header(tf, 0), &encode_frames(joints, stamp))
        .map_err(mcap_err)?;
    writer.finish().map_err(mcap_err)?;
    let file = writer.into_inner().into_inner().map_err(|e| io(e.into_error()))?;
    file.sync_all().map_err(io)?;
    std::fs::rename(&tmp, path).map_err(|source| ShardError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn identity_pose(at: [f64; 3]) -> Pose {
    Pose {
        position: Some(Vector3 {
            x: at[0],
            y: at[1],
            z: at[2],
        }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    }
}

fn encode_cloud(points: &[[f32; 3]], labels: &[u16], stamp: Timestamp) -> Vec<u8> {
    let mut data = Vec::with_capacity(points.len() * STRIDE as usize);
    for (p, &l) in points.iter().zip(labels) {
        for c in p {
            data.extend_from_slice(&c.to_le_bytes());
        }
        data.extend_from_slice(&l.to_le_bytes());
        data.extend_from_slice(&part_colour(l));
        data.push(255);
    }
    let msg = PointCloud {
        timestamp: Some(stamp),
        frame_id: FRAME.into(),
        pose: Some(identity_pose([0.0; 3])),
        point_stride: STRIDE,
        fields: vec![
            packed_field("x", 0, NumericType::Float32),
            packed_field("y", 4, NumericType::Float32),
            packed_field("z", 8, NumericType::Float32),
            packed_field("part", 12, NumericType::Uint16),
            packed_field("red", 14, NumericType::Uint8),
            packed_field("green", 15, NumericType::Uint8),
            packed_field("blue", 16, NumericType::Uint8),
            packed_field("alpha", 17, NumericType::Uint8),
        ],
        data: data.into(),
    };
    protobuf(&msg)
}

/// The rotation taking +x (a Foxglove arrow's direction) to `axis`.
fn x_to(axis: [f64; 3]) -> Quaternion {
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
        .sqrt()
        .max(1e-12);
    let a = axis.map(|c| c / n);
    // q = (1 + x.a, x cross a), normalised; x cross a = (0, -a_z, a_y).
    let (w, x, y, z) = (1.0 + a[0], 0.0, -a[2], a[1]);
    let norm = (w * w + x * x + y * y + z * z).sqrt();
    if norm < 1e-9 {
        // a = -x: half a turn about z.
        return Quaternion {
            x: 0.0,
            y: 0.0,
            z: 1.0,
            w: 0.0,
        };
    }
    Quaternion {
        x: x / norm,
        y: y / norm,
        z: z / norm,
        w: w / norm,
    }
}

fn encode_frames(joints: &[DrawnJoint], stamp: Timestamp) -> Vec<u8> {
    let msg = FrameTransforms {
        transforms: joints
            .iter()
            .map(|j| FrameTransform {
                timestamp: Some(stamp),
                parent_frame_id: FRAME.into(),
                child_frame_id: j.name.clone(),
                translation: Some(Vector3 {
                    x: j.pivot_m[0],
                    y: j.pivot_m[1],
                    z: j.pivot_m[2],
                }),
                rotation: Some(x_to(j.axis)),
            })
            .collect(),
    };
    protobuf(&msg)
}

fn encode_joints(joints: &[DrawnJoint], arrow_m: f64, stamp: Timestamp) -> Vec<u8> {
    let white = Color {
        r: 1.0,
        g: 1.0,
        b: 1.0,
        a: 1.0,
    };
    let entities = joints
        .iter()
        .map(|j| SceneEntity {
            timestamp: Some(stamp),
            frame_id: FRAME.into(),
            id: j.name.clone(),
            arrows: vec![ArrowPrimitive {
                pose: Some(Pose {
                    position: Some(Vector3 {
                        x: j.pivot_m[0],
                        y: j.pivot_m[1],
                        z: j.pivot_m[2],
                    }),
                    orientation: Some(x_to(j.axis)),
                }),
                shaft_length: 0.8 * arrow_m,
                shaft_diameter: 0.04 * arrow_m,
                head_length: 0.2 * arrow_m,
                head_diameter: 0.1 * arrow_m,
                color: Some(Color {
                    r: 1.0,
                    g: 0.2,
                    b: 0.2,
                    a: 1.0,
                }),
            }],
            spheres: vec![SpherePrimitive {
                pose: Some(identity_pose(j.pivot_m)),
                size: Some(Vector3 {
                    x: 0.08 * arrow_m,
                    y: 0.08 * arrow_m,
                    z: 0.08 * arrow_m,
                }),
                color: Some(white),
            }],
            texts: vec![TextPrimitive {
                pose: Some(identity_pose(j.pivot_m)),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: Some(white),
                text: j.label.clone(),
            }],
            ..Default::default()
        })
        .collect();
    let msg = SceneUpdate {
        deletions: Vec::new(),
        entities,
    };
    protobuf(&msg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arrows_turn_from_x_to_the_axis() {
        for axis in [
            [1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.0, -1.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.3, 0.4, -0.5],
        ] {
            let q = x_to(axis);
            let r = parry3d::na::UnitQuaternion::from_quaternion(parry3d::na::Quaternion::new(q.w, q.x, q.y, q.z));
            let v = r * parry3d::na::Vector3::x();
            let a = parry3d::na::Vector3::from(axis).normalize();
            assert!((v - a).norm() < 1e-9, "{axis:?} -> {v:?}");
        }
        assert_ne!(part_colour(0), part_colour(1));
    }
}
