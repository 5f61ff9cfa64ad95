//! A predicted object as a URDF: one link per part with a mesh made from the part's points,
//! one joint per tree edge.
//!
//! Meshes are voxel shells: the points are binned into a grid shared by all parts (cell
//! `voxel_m`), and every face between an occupied cell and an empty one becomes two triangles,
//! outward. Unlike a convex hull, a shell keeps a cabinet body hollow, so that a drawer inside it
//! does not start out buried in its parent's collision shape, and contact depths in the
//! simulation check mean something. Link frames are all parallel to the object frame: the root
//! link's frame is the object frame, every other link's origin is its joint's pivot, so a
//! joint's `<origin>` is the offset between pivots and its `<axis>` the axis in the object frame.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::Path;

use super::joint::JointKind;
use super::{PredictedJoint, Prediction};

/// Density for the links' inertia (kg/m^3 of each part's bounding box): furniture-like.
const DENSITY_KG_M3: f64 = 100.0;

/// What `write_urdf` wrote: the URDF's path, each mesh's file name, and the joint names.
#[derive(Debug, Clone, serde::Serialize)]
pub struct UrdfFiles {
    pub urdf: String,
    pub meshes: Vec<String>,
    pub joints: Vec<String>,
    pub voxel_m: f64,
}

/// Writes `out/object.urdf` and `out/meshes/part_K.obj` (atomically, each).
pub fn write_urdf(out: &Path, points: &[[f32; 3]], prediction: &Prediction, voxel_m: f64) -> anyhow::Result<UrdfFiles> {
    let meshes_dir = out.join("meshes");
    std::fs::create_dir_all(&meshes_dir).map_err(|e| anyhow::anyhow!("cannot create {}: {e}", meshes_dir.display()))?;
    let parts = prediction.parts.len();
    let mut members: Vec<Vec<[f32; 3]>> = vec![Vec::new(); parts];
    for (p, &label) in points.iter().zip(&prediction.labels) {
        if (label as usize) < parts {
            members[label as usize].push(*p);
        }
    }
    // Each part's link origin (object frame): the root at the object origin, others at the
    // pivot of the joint that moves them.
    let mut origin = vec![[0.0f64; 3]; parts];
    for j in &prediction.joints {
        origin[j.child] = match &j.estimate {
            Some(e) => e.pivot_m,
            // A fixed joint: at the child's centre.
            None => {
                let (lo, hi) = bounds(&members[j.child]);
                [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]))
            }
        };
    }
    let mut urdf = String::from("<?xml version=\"1.0\"?>\n<!-- khfarm infer: one link per predicted part, one joint per tree edge; object frame, metres, z up -->\n<robot name=\"khfarm_inferred\">\n");
    let mut meshes = Vec::new();
    for (k, pts) in members.iter().enumerate() {
        if pts.is_empty() {
            // A part without points (hidden in this view): a link without geometry.
            link_xml(&mut urdf, &format!("part_{k}"), None, pts, origin[k]);
            continue;
        }
        let name = format!("part_{k}.obj");
        let obj = voxel_shell_obj(pts, voxel_m, origin[k]);
        crate::shard::write_atomic(&meshes_dir.join(&name), obj.as_bytes())?;
        link_xml(
            &mut urdf,
            &format!("part_{k}"),
            Some(&format!("meshes/{name}")),
            pts,
            origin[k],
        );
        meshes.push(name);
    }
    // Joints parents first: loaders that place each child from its parent's pose in file order
    // (rapier3d-urdf 0.12) need the parent placed first.
    let mut joints = Vec::new();
    let links: Vec<(usize, usize)> = prediction.joints.iter().map(|j| (j.parent, j.child)).collect();
    for k in super::simulate::parents_first(&links) {
        joint_xml(&mut urdf, &prediction.joints[k], &origin, &members, &mut joints);
    }
    urdf.push_str("</robot>\n");
    let path = out.join("object.urdf");
    crate::shard::write_atomic(&path, urdf.as_bytes())?;
    Ok(UrdfFiles {
        urdf: path.display().to_string(),
        meshes,
        joints,
        voxel_m,
    })
}

fn link_xml(urdf: &mut String, name: &str, mesh: Option<&str>, pts: &[[f32; 3]], origin: [f64; 3]) {
    let (lo, hi) = bounds(pts);
    let size = [0, 1, 2].map(|k| (hi[k] - lo[k]).max(0.01));
    let centre = [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]) - origin[k]);
    let mass = (DENSITY_KG_M3 * size[0] * size[1] * size[2]).max(0.05);
    let i = |a: f64, b: f64| mass * (a * a + b * b) / 12.0;
    let _ = writeln!(urdf, "  <link name=\"{name}\">");
    let _ = writeln!(
        urdf,
        "    <inertial>\n      <origin xyz=\"{}\" rpy=\"0 0 0\"/>\n      <mass value=\"{mass:.6}\"/>\n      <inertia ixx=\"{:.6e}\" ixy=\"0\" ixz=\"0\" iyy=\"{:.6e}\" iyz=\"0\" izz=\"{:.6e}\"/>\n    </inertial>",
        xyz(centre),
        i(size[1], size[2]),
        i(size[0], size[2]),
        i(size[0], size[1])
    );
    if let Some(mesh) = mesh {
        for tag in ["visual", "collision"] {
            let _ = writeln!(
                urdf,
                "    <{tag}>\n      <origin xyz=\"0 0 0\" rpy=\"0 0 0\"/>\n      <geometry>\n        <mesh filename=\"{mesh}\"/>\n      </geometry>\n    </{tag}>"
            );
        }
    }
    urdf.push_str("  </link>\n");
}

fn joint_xml(
    urdf: &mut String,
    j: &PredictedJoint,
    origin: &[[f64; 3]],
    members: &[Vec<[f32; 3]>],
    names: &mut Vec<String>,
) {
    let (parent, child) = (format!("part_{}", j.parent), format!("part_{}", j.child));
    let offset = [0, 1, 2].map(|k| origin[j.child][k] - origin[j.parent][k]);
    // An axis towards -x is written towards +x with its limits negated (the same joint):
    // rapier3d-urdf 0.12 turns such a joint the wrong way. Found by `--simulate`, first for -x
    // itself (the frame completion finds no rotation between opposite vectors), then for a
    // chair's back hinged along (-0.94, -0.35, 0), which reached -2.37 rad of a 1.49 target.
    let raw = j.estimate.as_ref().map_or([1.0, 0.0, 0.0], |e| e.axis);
    let flip = raw[0] < 0.0;
    let axis = xyz(if flip { raw.map(|c| -c) } else { raw });
    let limit = |l: Option<[f64; 2]>| match l {
        Some([lo, hi]) => format!("    <limit lower=\"{lo:.6}\" upper=\"{hi:.6}\" effort=\"100\" velocity=\"1\"/>\n"),
        None => "    <limit effort=\"100\" velocity=\"1\"/>\n".into(),
    };
    let limits = j
        .estimate
        .as_ref()
        .and_then(|e| e.limits)
        .map(|[lo, hi]| if flip { [-hi, -lo] } else { [lo, hi] });
    let mut one = |urdf: &mut String,
                   name: String,
                   kind: &str,
                   parent: &str,
                   child: &str,
                   offset: [f64; 3],
                   moving: Option<Option<[f64; 2]>>| {
        let _ = write!(
            urdf,
            "  <joint name=\"{name}\" type=\"{kind}\">\n    <parent link=\"{parent}\"/>\n    <child link=\"{child}\"/>\n    <origin xyz=\"{}\" rpy=\"0 0 0\"/>\n",
            xyz(offset)
        );
        if let Some(limits) = moving {
            let _ = writeln!(urdf, "    <axis xyz=\"{axis}\"/>");
            urdf.push_str(&limit(limits));
        }
        urdf.push_str("  </joint>\n");
        names.push(name);
    };
    match j.estimate.as_ref().map(|e| e.kind) {
        None => one(
            urdf,
            format!("joint_{}", j.child),
            "fixed",
            &parent,
            &child,
            offset,
            None,
        ),
        Some(JointKind::PrismaticContinuous) => {
            // The helper link between the slide and the turn weighs what the child weighs: at
            // 0.05 kg against a seat's 12 (inertia 1e-6 against 0.1) rapier's impulse joints
            // let the pair spin off its axes (142 degrees, found by `--simulate` on a swivel
            // chair). The check's multibody passes the light one too; a simulator with joints
            // as constraints between free bodies, as impulse joints are, may not.
            let slider = format!("part_{}_slider", j.child);
            link_xml(urdf, &slider, None, &members[j.child], origin[j.child]);
            one(
                urdf,
                format!("joint_{}_slide", j.child),
                "prismatic",
                &parent,
                &slider,
                offset,
                Some(limits),
            );
            one(
                urdf,
                format!("joint_{}_turn", j.child),
                "continuous",
                &slider,
                &child,
                [0.0; 3],
                Some(None),
            );
        }
        Some(kind) => one(
            urdf,
            format!("joint_{}", j.child),
            kind.name(),
            &parent,
            &child,
            offset,
            Some(limits),
        ),
    }
}

/// Three numbers as a URDF `xyz`, to the micrometre. A value that rounds to zero is written
/// `0.000000`, never `-0.000000`: rapier3d-urdf 0.12 builds a joint's two frames from the axis
/// once as written and once turned by the joint's origin (which makes -0 into +0), and with a
/// -0 in the axis the two frames differ by a turn about it (a lamp's hinge with z = -0 sat
/// 0.38 rad off its zero; found by `--simulate`).
fn xyz(v: [f64; 3]) -> String {
    let v = v.map(|c| if c.abs() < 5e-7 { 0.0 } else { c });
    format!("{:.6} {:.6} {:.6}", v[0], v[1], v[2])
}

fn bounds(pts: &[[f32; 3]]) -> ([f64; 3], [f64; 3]) {
    if pts.is_empty() {
        return ([0.0; 3], [0.0; 3]);
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in pts {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k] as f64);
            hi[k] = hi[k].max(p[k] as f64);
        }
    }
    (lo, hi)
}

/// The voxel shell of `pts` (grid cell `voxel_m`, anchored at the object origin) as Wavefront
/// OBJ text, vertices relative to `origin`.
pub fn voxel_shell_obj(pts: &[[f32; 3]], voxel_m: f64, origin: [f64; 3]) -> String {
    let cells: BTreeSet<[i64; 3]> = pts
        .iter()
        .map(|p| [0, 1, 2].map(|k| (p[k] as f64 / voxel_m).floor() as i64))
        .collect();
    let mut vertex_index: BTreeMap<[i64; 3], usize> = BTreeMap::new();
    let mut vertices: Vec<[i64; 3]> = Vec::new();
    let mut faces: Vec<[usize; 3]> = Vec::new();
    let mut index = |c: [i64; 3], vertices: &mut Vec<[i64; 3]>| {
        *vertex_index.entry(c).or_insert_with(|| {
            vertices.push(c);
            vertices.len()
        })
    };
    for cell in &cells {
        for d in 0..3 {
            let (u, w) = ((d + 1) % 3, (d + 2) % 3);
            for side in [1i64, 0] {
                let mut neighbour = *cell;
                neighbour[d] += if side == 1 { 1 } else { -1 };
                if cells.contains(&neighbour) {
                    continue;
                }
                let mut v0 = *cell;
                v0[d] += side;
                let mut v1 = v0;
                v1[u] += 1;
                let mut v2 = v1;
                v2[w] += 1;
                let mut v3 = v0;
                v3[w] += 1;
                let quad = [v0, v1, v2, v3].map(|c| index(c, &mut vertices));
                if side == 1 {
                    faces.push([quad[0], quad[1], quad[2]]);
                    faces.push([quad[0], quad[2], quad[3]]);
                } else {
                    faces.push([quad[0], quad[2], quad[1]]);
                    faces.push([quad[0], quad[3], quad[2]]);
                }
            }
        }
    }
    let mut obj = format!(
        "# khfarm infer: voxel shell of {} points, cell {voxel_m:.4} m\n",
        pts.len()
    );
    for c in &vertices {
        let _ = writeln!(
            obj,
            "v {:.6} {:.6} {:.6}",
            c[0] as f64 * voxel_m - origin[0],
            c[1] as f64 * voxel_m - origin[1],
            c[2] as f64 * voxel_m - origin[2]
        );
    }
    for f in &faces {
        let _ = writeln!(obj, "f {} {} {}", f[0], f[1], f[2]);
    }
    obj
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A part's summary as `write_urdf` reads it (only the count of parts matters to it).
    fn part(id: usize, points: usize) -> crate::infer::PartSummary {
        crate::infer::PartSummary {
            id,
            points,
            score: 1.0,
            motion: 0,
            motion_name: "static",
            seg_motion: 0,
            sleeve: false,
            centroid_m: [0.0; 3],
            extent_m: [0.1; 3],
        }
    }

    // Three parts in a chain 2 -> 1 -> 0, the joints listed child 0's first: the URDF writes
    // them parents first, as loaders that place links in file order need (rapier3d-urdf 0.12).
    #[test]
    fn joints_are_written_parents_first() {
        use crate::infer::{PredictedJoint, Prediction};
        let points: Vec<[f32; 3]> = (0..30).map(|i| [0.01 * i as f32, 0.0, 0.0]).collect();
        let joint = |parent: usize, child: usize| PredictedJoint {
            parent,
            child,
            p_exist: 1.0,
            p_direction: 1.0,
            estimate: None,
        };
        let prediction = Prediction {
            parts: (0..3).map(|id| part(id, 10)).collect(),
            labels: (0..30).map(|i| (i / 10) as u16).collect(),
            root: 2,
            parent: vec![Some(1), Some(2), None],
            edges: Vec::new(),
            joints: vec![joint(1, 0), joint(2, 1)],
        };
        let dir = tempfile::tempdir().unwrap();
        let files = write_urdf(dir.path(), &points, &prediction, 0.02).unwrap();
        assert_eq!(files.joints, ["joint_1", "joint_0"]);
        let text = std::fs::read_to_string(&files.urdf).unwrap();
        let at = |name: &str| text.find(&format!("<joint name=\"{name}\"")).unwrap();
        assert!(at("joint_1") < at("joint_0"), "{text}");
    }

    // A chair's parts as `infer` made them from a scan: a base, a seat that slides and swivels
    // on it, a back hinged towards -x. Written, the back's axis points towards +x with its
    // limits negated, the slider link weighs what the seat weighs, and every joint passes the
    // rapier check (before: the back reached -2.37 rad of a 1.49 target, the slide spun 142
    // degrees off its axis).
    #[test]
    fn a_swivel_chair_with_a_back_towards_minus_x_simulates() {
        use crate::infer::joint::{JointEstimate, JointKind, LimitSource};
        use crate::infer::{PredictedJoint, Prediction};
        let block = |lo: [f32; 3], hi: [f32; 3]| -> Vec<[f32; 3]> {
            let mut pts = Vec::new();
            for i in 0..6 {
                for j in 0..6 {
                    for k in 0..6 {
                        let t = [i, j, k].map(|n| n as f32 / 5.0);
                        pts.push([0, 1, 2].map(|c| lo[c] + t[c] * (hi[c] - lo[c])));
                    }
                }
            }
            pts
        };
        let base = block([-0.05, -0.05, 0.0], [0.05, 0.05, 0.4]);
        let seat = block([-0.25, -0.25, 0.45], [0.25, 0.25, 0.5]);
        let back = block([-0.25, 0.3, 0.5], [0.25, 0.32, 0.9]);
        let points: Vec<[f32; 3]> = [base.clone(), seat.clone(), back.clone()].concat();
        let labels: Vec<u16> = [(0u16, &base), (1, &seat), (2, &back)]
            .iter()
            .flat_map(|(l, pts)| std::iter::repeat_n(*l, pts.len()))
            .collect();
        let estimate = |kind, axis, pivot_m, limits| JointEstimate {
            kind,
            axis,
            pivot_m,
            limits,
            limit_source: LimitSource::ObservedExtent,
            axis_confidence: 1.0,
            kind_confidence: None,
            contact_points: 10,
            contact_m: 0.01,
        };
        let axis_back = [-0.936029, -0.351922, 0.0];
        let prediction = Prediction {
            parts: (0..3).map(|id| part(id, 216)).collect(),
            labels,
            root: 0,
            parent: vec![None, Some(0), Some(1)],
            edges: Vec::new(),
            joints: vec![
                PredictedJoint {
                    parent: 0,
                    child: 1,
                    p_exist: 1.0,
                    p_direction: 1.0,
                    estimate: Some(estimate(
                        JointKind::PrismaticContinuous,
                        [0.0, 0.0, 1.0],
                        [0.0, 0.0, 0.45],
                        Some([0.0, 0.15]),
                    )),
                },
                PredictedJoint {
                    parent: 1,
                    child: 2,
                    p_exist: 1.0,
                    p_direction: 1.0,
                    estimate: Some(estimate(
                        JointKind::Revolute,
                        axis_back,
                        [0.0, 0.31, 0.5],
                        Some([-0.084712, 1.486084]),
                    )),
                },
            ],
        };
        let dir = tempfile::tempdir().unwrap();
        let files = write_urdf(dir.path(), &points, &prediction, 0.04).unwrap();
        let text = std::fs::read_to_string(&files.urdf).unwrap();
        assert!(
            text.contains(
                "<axis xyz=\"0.936029 0.351922 0.000000\"/>\n    <limit lower=\"-1.486084\" upper=\"0.084712\""
            ),
            "{text}"
        );
        let mass = |link: &str| -> String {
            let at = text.find(&format!("<link name=\"{link}\">")).unwrap();
            let m = text[at..].find("<mass value=\"").unwrap() + at + 13;
            text[m..m + text[m..].find('"').unwrap()].to_string()
        };
        assert_eq!(mass("part_1_slider"), mass("part_1"));
        let checks = crate::infer::simulate::check_urdf(Path::new(&files.urdf), 0.06).unwrap();
        assert_eq!(checks.len(), 3, "{checks:?}");
        for c in &checks {
            assert!(c.passed, "{c:?}");
        }
    }

    #[test]
    fn no_negative_zero_is_written() {
        assert_eq!(xyz([-0.0, -1e-9, 0.187738]), "0.000000 0.000000 0.187738");
        assert_eq!(xyz([-0.25, 1e-6, -0.000001]), "-0.250000 0.000001 -0.000001");
    }

    #[test]
    fn one_voxel_is_a_closed_outward_cube() {
        let obj = voxel_shell_obj(&[[0.05, 0.05, 0.05]], 0.1, [0.0; 3]);
        let v: Vec<[f64; 3]> = obj
            .lines()
            .filter_map(|l| l.strip_prefix("v "))
            .map(|l| {
                let x: Vec<f64> = l.split(' ').map(|s| s.parse().unwrap()).collect();
                [x[0], x[1], x[2]]
            })
            .collect();
        let f: Vec<[usize; 3]> = obj
            .lines()
            .filter_map(|l| l.strip_prefix("f "))
            .map(|l| {
                let x: Vec<usize> = l.split(' ').map(|s| s.parse().unwrap()).collect();
                [x[0] - 1, x[1] - 1, x[2] - 1]
            })
            .collect();
        assert_eq!((v.len(), f.len()), (8, 12));
        // Signed volume (divergence theorem) is +0.001 m^3: closed and outward.
        let vol: f64 = f
            .iter()
            .map(|t| {
                let (a, b, c) = (v[t[0]], v[t[1]], v[t[2]]);
                (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                    + a[2] * (b[0] * c[1] - b[1] * c[0]))
                    / 6.0
            })
            .sum();
        assert!((vol - 0.001).abs() < 1e-9, "{vol}");
        // Two neighbouring cells share a face, which neither keeps.
        let two = voxel_shell_obj(&[[0.05, 0.05, 0.05], [0.15, 0.05, 0.05]], 0.1, [0.0; 3]);
        assert_eq!(two.lines().filter(|l| l.starts_with("f ")).count(), 20);
    }
}
