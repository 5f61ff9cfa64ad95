//! The validated kinematic model of one object: links in topological order, joints, forward
//! kinematics, and the *parts* the method reasons about, with their ground-truth kinematic tree.
//!
//! Built from a `UrdfModel` by a fallible `KinematicModel::from_urdf` (cycles, several roots,
//! unknown links, unsupported joints, zero axes are errors naming the file, line and element);
//! everything after that is infallible. This module reads no files and does no sampling of
//! geometry; `pose` draws joint values.
//!
//! Parts: links joined by fixed joints form one rigid group. A group without visual geometry
//! that is not the root (PartNet-Mobility's `link_N_helper`) is not a part: the parts below it
//! attach to the nearest part above, through the chain of moving joints in between, which is
//! how a continuous joint stacked on a prismatic helper becomes one rotating+translating part.
//! Empty leaf groups are dropped. The root group is always part 0, static.

pub mod pose;

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::path::PathBuf;

use parry3d::na::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::urdf::UrdfModel;

pub type Iso = Isometry3<f64>;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct LinkId(pub usize);
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct JointId(pub usize);
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct PartId(pub usize);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    Revolute,
    Continuous,
    Prismatic,
    Fixed,
}

impl JointKind {
    pub fn name(self) -> &'static str {
        match self {
            JointKind::Revolute => "revolute",
            JointKind::Continuous => "continuous",
            JointKind::Prismatic => "prismatic",
            JointKind::Fixed => "fixed",
        }
    }
    pub fn rotates(self) -> bool {
        matches!(self, JointKind::Revolute | JointKind::Continuous)
    }
}

/// How a part moves relative to its parent part. The numbers are the shard format's `motion`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[repr(u8)]
pub enum Motion {
    Static = 0,
    Rotating = 1,
    Translating = 2,
    RotatingTranslating = 3,
}

impl Motion {
    /// The motion class with the shard format's number `code`.
    pub fn from_code(code: u8) -> Option<Self> {
        [
            Motion::Static,
            Motion::Rotating,
            Motion::Translating,
            Motion::RotatingTranslating,
        ]
        .into_iter()
        .find(|m| *m as u8 == code)
    }

    pub fn name(self) -> &'static str {
        match self {
            Motion::Static => "static",
            Motion::Rotating => "rotating",
            Motion::Translating => "translating",
            Motion::RotatingTranslating => "rotating+translating",
        }
    }
}

/// Visual geometry as the URDF states it; mesh files are resolved and loaded by `scene`.
#[derive(Debug, Clone)]
pub enum Geometry {
    Mesh { filename: String, scale: [f64; 3] },
    Box { size: [f64; 3] },
    Cylinder { radius: f64, length: f64 },
    Sphere { radius: f64 },
}

#[derive(Debug, Clone)]
pub struct Visual {
    pub link_from_visual: Iso,
    pub geometry: Geometry,
}

#[derive(Debug, Clone)]
pub struct Link {
    pub name: String,
    pub visuals: Vec<Visual>,
    /// The joint whose child this link is; `None` only for the root link (index 0).
    pub parent_joint: Option<JointId>,
}

#[derive(Debug, Clone, Copy)]
pub struct Mimic {
    pub joint: JointId,
    pub multiplier: f64,
    pub offset: f64,
}

#[derive(Debug, Clone)]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    pub parent: LinkId,
    pub child: LinkId,
    pub parent_from_joint: Iso,
    /// Unit axis in the joint frame. URDF axes that are not unit length are normalised, as
    /// KDL and SAPIEN do; a prismatic value is therefore a distance in metres.
    pub axis: Unit<Vector3<f64>>,
    /// Limits in radians or metres; continuous joints get [-pi, pi].
    pub lower: f64,
    pub upper: f64,
    pub mimic: Option<Mimic>,
}

impl Joint {
    pub fn is_moving(&self) -> bool {
        self.kind != JointKind::Fixed
    }
    /// The value a joint takes when nothing else is said: 0, clamped into its limits (several
    /// PartNet-Mobility objects put 0 outside a prismatic range).
    pub fn rest_value(&self) -> f64 {
        if self.kind == JointKind::Fixed {
            0.0
        } else {
            0.0f64.clamp(self.lower, self.upper)
        }
    }
    /// joint_from_child for a joint value.
    pub fn motion(&self, q: f64) -> Iso {
        match self.kind {
            JointKind::Fixed => Iso::identity(),
            JointKind::Revolute | JointKind::Continuous => {
                Iso::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&self.axis, q))
            }
            JointKind::Prismatic => Iso::from_parts(
                Translation3::from(self.axis.into_inner() * q),
                UnitQuaternion::identity(),
            ),
        }
    }
}

#[derive(Debug, Clone)]
pub struct Part {
    pub id: PartId,
    /// Links of the rigid group, topological order; the first is the part's frame.
    pub links: Vec<LinkId>,
    pub parent: Option<PartId>,
    /// Moving joints from the parent part down to this part, top first.
    pub joints: Vec<JointId>,
    pub motion: Motion,
    pub has_geometry: bool,
}

impl Part {
    pub fn frame_link(&self) -> LinkId {
        self.links[0]
    }
}

/// A full assignment of joint values, indexed by `JointId` (fixed joints hold 0).
#[derive(Debug, Clone, PartialEq)]
pub struct JointValues(pub Vec<f64>);

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{path}:{line}: <joint name=\"{joint}\">: {msg}")]
    Joint {
        path: PathBuf,
        line: u32,
        joint: String,
        msg: String,
    },
    #[error("{path}:{line}: <link name=\"{link}\">: {msg}")]
    Link {
        path: PathBuf,
        line: u32,
        link: String,
        msg: String,
    },
    #[error("{path}: <robot>: {msg}")]
    Robot { path: PathBuf, msg: String },
}

#[derive(Debug, Clone)]
pub struct KinematicModel {
    pub name: String,
    pub source: PathBuf,
    /// Topological order: a link's parent comes before it; index 0 is the root.
    pub links: Vec<Link>,
    /// Ordered so that a joint's parent link comes before its child link.
    pub joints: Vec<Joint>,
    pub parts: Vec<Part>,
    /// The part each link belongs to; `None` for folded empty helper links.
    pub link_part: Vec<Option<PartId>>,
}

impl KinematicModel {
    pub fn from_urdf(urdf: &UrdfModel) -> Result<Self, ModelError> {
        let robot = &urdf.robot;
        let path = urdf.path.clone();
        let joint_err = |j: &urdf_rs::Joint, msg: String| ModelError::Joint {
            path: path.clone(),
            line: urdf.joint_line(&j.name),
            joint: j.name.clone(),
            msg,
        };
        if robot.links.is_empty() {
            return Err(ModelError::Robot {
                path,
                msg: "no <link> elements".into(),
            });
        }
        let by_name: HashMap<&str, usize> = robot
            .links
            .iter()
            .enumerate()
            .map(|(i, l)| (l.name.as_str(), i))
            .collect();
        let mut parent_of: Vec<Option<usize>> = vec![None; robot.links.len()]; // urdf joint index
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); robot.links.len()];
        for (ji, j) in robot.joints.iter().enumerate() {
            match j.joint_type {
                urdf_rs::JointType::Revolute
                | urdf_rs::JointType::Continuous
                | urdf_rs::JointType::Prismatic
                | urdf_rs::JointType::Fixed => {}
                ref other => {
                    return Err(joint_err(
                        j,
                        format!(
                            "{} joints are not supported (revolute, continuous, prismatic and fixed are)",
                            format!("{other:?}").to_lowercase()
                        ),
                    ))
                }
            }
            let parent = *by_name
                .get(j.parent.link.as_str())
                .ok_or_else(|| joint_err(j, format!("parent link '{}' is not defined", j.parent.link)))?;
            let child = *by_name
                .get(j.child.link.as_str())
                .ok_or_else(|| joint_err(j, format!("child link '{}' is not defined", j.child.link)))?;
            if parent == child {
                return Err(joint_err(
                    j,
                    format!("link '{}' is its own parent (a cycle)", j.parent.link),
                ));
            }
            if let Some(other) = parent_of[child] {
                return Err(joint_err(
                    j,
                    format!("link '{}' is already the child of joint '{}' (a link has one parent; this is a cycle or a second parent)", j.child.link, robot.joints[other].name),
                ));
            }
            parent_of[child] = Some(ji);
            children[parent].push(ji);
        }
        let roots: Vec<usize> = (0..robot.links.len()).filter(|&i| parent_of[i].is_none()).collect();
        if roots.is_empty() {
            return Err(ModelError::Robot {
                path,
                msg: "every link has a parent joint: the joints form a cycle".into(),
            });
        }
        if roots.len() > 1 {
            let names: Vec<&str> = roots.iter().map(|&i| robot.links[i].name.as_str()).collect();
            return Err(ModelError::Robot {
                path,
                msg: format!("several root links ({}): a URDF is one tree", names.join(", ")),
            });
        }
        // Breadth-first from the root gives the topological order.
        let mut order = Vec::with_capacity(robot.links.len());
        let mut queue = VecDeque::from([roots[0]]);
        while let Some(l) = queue.pop_front() {
            order.push(l);
            for &ji in &children[l] {
                queue.push_back(by_name[robot.joints[ji].child.link.as_str()]);
            }
        }
        if order.len() != robot.links.len() {
            let reached: std::collections::HashSet<usize> = order.iter().copied().collect();
            let stuck = (0..robot.links.len()).find(|i| !reached.contains(i)).unwrap();
            return Err(ModelError::Link {
                path: path.clone(),
                line: urdf.link_line(&robot.links[stuck].name),
                link: robot.links[stuck].name.clone(),
                msg: "not reachable from the root link: its joints form a cycle".into(),
            });
        }
        let new_link: HashMap<usize, LinkId> = order.iter().enumerate().map(|(n, &o)| (o, LinkId(n))).collect();

        // Joints in the order of their child links, so parents come first.
        let joint_order: Vec<usize> = order.iter().filter_map(|&l| parent_of[l]).collect();
        let new_joint: HashMap<&str, JointId> = joint_order
            .iter()
            .enumerate()
            .map(|(n, &o)| (robot.joints[o].name.as_str(), JointId(n)))
            .collect();
        let mut joints = Vec::with_capacity(joint_order.len());
        for &ji in &joint_order {
            let j = &robot.joints[ji];
            let kind = match j.joint_type {
                urdf_rs::JointType::Revolute => JointKind::Revolute,
                urdf_rs::JointType::Continuous => JointKind::Continuous,
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                _ => JointKind::Fixed,
            };
            let axis_v = Vector3::from(j.axis.xyz.0);
            let axis = if kind == JointKind::Fixed {
                Unit::new_normalize(if axis_v.norm() > 0.0 { axis_v } else { Vector3::x() })
            } else {
                if axis_v.norm() < 1e-12 {
                    return Err(joint_err(j, "<axis xyz> is the zero vector".into()));
                }
                Unit::new_normalize(axis_v)
            };
            let (lower, upper) = match kind {
                JointKind::Continuous => (-std::f64::consts::PI, std::f64::consts::PI),
                JointKind::Fixed => (0.0, 0.0),
                _ => (j.limit.lower, j.limit.upper),
            };
            // URDF 1.2 reads a missing lower or upper as no limit (urdf-rs: infinite); poses
            // are drawn within the limits, so they must be finite.
            if !(lower.is_finite() && upper.is_finite()) {
                return Err(joint_err(
                    j,
                    format!("<limit lower=\"{lower}\" upper=\"{upper}\">: poses need finite limits (URDF 1.2 reads a missing one as no limit)"),
                ));
            }
            let mimic = match &j.mimic {
                None => None,
                Some(m) => {
                    let target = *new_joint
                        .get(m.joint.as_str())
                        .ok_or_else(|| joint_err(j, format!("<mimic joint=\"{}\"> names no joint", m.joint)))?;
                    Some(Mimic {
                        joint: target,
                        multiplier: m.multiplier.unwrap_or(1.0),
                        offset: m.offset.unwrap_or(0.0),
                    })
                }
            };
            joints.push(Joint {
                name: j.name.clone(),
                kind,
                parent: new_link[&by_name[j.parent.link.as_str()]],
                child: new_link[&by_name[j.child.link.as_str()]],
                parent_from_joint: pose_to_iso(&j.origin),
                axis,
                lower,
                upper,
                mimic,
            });
        }
        for j in &joints {
            if let Some(m) = j.mimic {
                if joints[m.joint.0].mimic.is_some() {
                    let src = robot.joints.iter().find(|x| x.name == j.name).unwrap();
                    return Err(joint_err(
                        src,
                        format!(
                            "mimics '{}', which is itself a mimic joint (unsupported)",
                            joints[m.joint.0].name
                        ),
                    ));
                }
                if !joints[m.joint.0].is_moving() {
                    let src = robot.joints.iter().find(|x| x.name == j.name).unwrap();
                    return Err(joint_err(
                        src,
                        format!("mimics fixed joint '{}'", joints[m.joint.0].name),
                    ));
                }
            }
        }

        let mut links: Vec<Link> = order
            .iter()
            .map(|&o| {
                let l = &robot.links[o];
                Link {
                    name: l.name.clone(),
                    visuals: l
                        .visual
                        .iter()
                        .map(|v| Visual {
                            link_from_visual: pose_to_iso(&v.origin),
                            geometry: convert_geometry(&v.geometry),
                        })
                        .collect(),
                    parent_joint: None,
                }
            })
            .collect();
        for (n, j) in joints.iter().enumerate() {
            links[j.child.0].parent_joint = Some(JointId(n));
        }
        let (parts, link_part) = build_parts(&links, &joints);
        Ok(Self {
            name: robot.name.clone(),
            source: urdf.path.clone(),
            links,
            joints,
            parts,
            link_part,
        })
    }

    pub fn root_part(&self) -> PartId {
        PartId(0)
    }

    pub fn joint_by_name(&self, name: &str) -> Option<JointId> {
        self.joints.iter().position(|j| j.name == name).map(JointId)
    }

    /// Joints that are drawn independently when sampling poses: moving and not mimic.
    pub fn free_joints(&self) -> impl Iterator<Item = JointId> + '_ {
        self.joints
            .iter()
            .enumerate()
            .filter(|(_, j)| j.is_moving() && j.mimic.is_none())
            .map(|(i, _)| JointId(i))
    }

    pub fn rest_values(&self) -> JointValues {
        JointValues(self.joints.iter().map(Joint::rest_value).collect())
    }

    /// Mimic joints take their value from their master; call after setting free joints.
    pub fn apply_mimic(&self, q: &mut JointValues) {
        for (i, j) in self.joints.iter().enumerate() {
            if let Some(m) = j.mimic {
                q.0[i] = m.multiplier * q.0[m.joint.0] + m.offset;
            }
        }
    }

    /// Forward kinematics: `world_from_link` for every link, world being the root link's frame.
    pub fn forward(&self, q: &JointValues) -> Vec<Iso> {
        let mut world_from_link = vec![Iso::identity(); self.links.len()];
        for (i, j) in self.joints.iter().enumerate() {
            world_from_link[j.child.0] = world_from_link[j.parent.0] * j.parent_from_joint * j.motion(q.0[i]);
        }
        world_from_link
    }

    /// `world_from_part` (the part's frame link) for every part.
    pub fn part_poses(&self, world_from_link: &[Iso]) -> Vec<Iso> {
        self.parts.iter().map(|p| world_from_link[p.frame_link().0]).collect()
    }

    /// Ground-truth tree edges (parent part, child part), sorted by child.
    pub fn tree_edges(&self) -> Vec<(PartId, PartId)> {
        self.parts
            .iter()
            .filter_map(|p| p.parent.map(|parent| (parent, p.id)))
            .collect()
    }
}

fn build_parts(links: &[Link], joints: &[Joint]) -> (Vec<Part>, Vec<Option<PartId>>) {
    // Rigid groups: a link joins its parent's group through a fixed joint.
    let mut group_of = vec![0usize; links.len()];
    let mut group_links: Vec<Vec<LinkId>> = Vec::new();
    for (i, link) in links.iter().enumerate() {
        match link.parent_joint.map(|j| &joints[j.0]) {
            Some(j) if j.kind == JointKind::Fixed => {
                group_of[i] = group_of[j.parent.0];
                group_links[group_of[i]].push(LinkId(i));
            }
            _ => {
                group_of[i] = group_links.len();
                group_links.push(vec![LinkId(i)]);
            }
        }
    }
    let has_geometry: Vec<bool> = group_links
        .iter()
        .map(|ls| ls.iter().any(|l| !links[l.0].visuals.is_empty()))
        .collect();
    // Groups in creation order are topological (their top links are).
    let mut part_of_group: Vec<Option<PartId>> = vec![None; group_links.len()];
    let mut parts: Vec<Part> = Vec::new();
    for (g, ls) in group_links.iter().enumerate() {
        if g != 0 && !has_geometry[g] {
            continue;
        }
        let top = ls[0];
        // Walk up through empty groups, collecting the moving joints.
        let mut chain = Vec::new();
        let mut parent_part = None;
        let mut link = top;
        while let Some(jid) = links[link.0].parent_joint {
            let j = &joints[jid.0];
            if j.is_moving() {
                chain.push(jid);
            }
            let pg = group_of[j.parent.0];
            if let Some(p) = part_of_group[pg] {
                parent_part = Some(p);
                break;
            }
            link = group_links[pg][0];
        }
        chain.reverse();
        let rot = chain.iter().any(|j| joints[j.0].kind.rotates());
        let trans = chain.iter().any(|j| joints[j.0].kind == JointKind::Prismatic);
        let motion = match (rot, trans) {
            (false, false) => Motion::Static,
            (true, false) => Motion::Rotating,
            (false, true) => Motion::Translating,
            (true, true) => Motion::RotatingTranslating,
        };
        let id = PartId(parts.len());
        part_of_group[g] = Some(id);
        parts.push(Part {
            id,
            links: ls.clone(),
            parent: parent_part,
            joints: chain,
            motion,
            has_geometry: has_geometry[g],
        });
    }
    // Drop empty leaf helpers: nothing to do, they never became parts. Map links to parts.
    let link_part = (0..links.len()).map(|i| part_of_group[group_of[i]]).collect();
    (parts, link_part)
}

pub fn pose_to_iso(p: &urdf_rs::Pose) -> Iso {
    let [x, y, z] = p.xyz.0;
    let [r, pi, ya] = p.rpy.0;
    Iso::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(r, pi, ya))
}

fn convert_geometry(g: &urdf_rs::Geometry) -> Geometry {
    match g {
        urdf_rs::Geometry::Mesh { filename, scale } => Geometry::Mesh {
            filename: filename.clone(),
            scale: scale.as_ref().map(|s| s.0).unwrap_or([1.0; 3]),
        },
        urdf_rs::Geometry::Box { size } => Geometry::Box { size: size.0 },
        urdf_rs::Geometry::Cylinder { radius, length } | urdf_rs::Geometry::Capsule { radius, length } => {
            Geometry::Cylinder {
                radius: *radius,
                length: *length,
            }
        }
        urdf_rs::Geometry::Sphere { radius } => Geometry::Sphere { radius: *radius },
    }
}

/// Row-major 4x4 of an isometry, as `inspect` and the shard format write it.
pub fn iso_to_rows(iso: &Iso) -> [[f64; 4]; 4] {
    let m = iso.to_homogeneous();
    let mut out = [[0.0; 4]; 4];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[(r, c)];
        }
    }
    out
}

/// Counts of joints by type, for summaries: `{"fixed": 1, "revolute": 2}`.
pub fn joint_counts(model: &KinematicModel) -> BTreeMap<&'static str, usize> {
    let mut out = BTreeMap::new();
    for j in &model.joints {
        *out.entry(j.kind.name()).or_default() += 1;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn model(text: &str) -> Result<KinematicModel, String> {
        let urdf = crate::urdf::read_str(text, Path::new("t.urdf")).map_err(|e| e.to_string())?;
        KinematicModel::from_urdf(&urdf).map_err(|e| e.to_string())
    }

    const BOX: &str = r#"<visual><geometry><box size="1 1 1"/></geometry></visual>"#;

    // Guards: PartNet-Mobility's slider+ (continuous on a prismatic empty helper) is one
    // rotating+translating part whose parent is the body, and `base` merges into the body.
    #[test]
    fn slider_plus_is_one_rotating_translating_part() {
        let m = model(&format!(
            r#"<robot name="r"><link name="base"/><link name="body">{BOX}</link><link name="helper"/><link name="cap">{BOX}</link>
            <joint name="fix" type="fixed"><parent link="base"/><child link="body"/><origin rpy="1.5708 0 -1.5708"/></joint>
            <joint name="slide" type="prismatic"><parent link="body"/><child link="helper"/><axis xyz="0 1 0"/><limit lower="0" upper="0.1"/></joint>
            <joint name="spin" type="continuous"><parent link="helper"/><child link="cap"/><axis xyz="0 1 0"/></joint></robot>"#
        ))
        .unwrap();
        assert_eq!(m.parts.len(), 2);
        assert_eq!(m.parts[0].links.len(), 2);
        assert_eq!(m.parts[1].motion, Motion::RotatingTranslating);
        assert_eq!(m.parts[1].parent, Some(PartId(0)));
        assert_eq!(m.parts[1].joints.len(), 2);
        assert_eq!(
            m.link_part[m.links.iter().position(|l| l.name == "helper").unwrap()],
            None
        );
    }

    #[test]
    fn forward_kinematics_by_hand() {
        let m = model(&format!(
            r#"<robot name="r"><link name="a">{BOX}</link><link name="b">{BOX}</link>
            <joint name="j" type="revolute"><parent link="a"/><child link="b"/><origin xyz="1 0 0"/><axis xyz="0 0 2"/><limit lower="-3" upper="3"/></joint></robot>"#
        ))
        .unwrap();
        let mut q = m.rest_values();
        q.0[0] = std::f64::consts::FRAC_PI_2;
        let w = m.forward(&q);
        // b's x axis points along world y after a quarter turn about z, at (1, 0, 0).
        let p = w[1] * parry3d::na::Point3::new(1.0, 0.0, 0.0);
        assert!((p - parry3d::na::Point3::new(1.0, 1.0, 0.0)).norm() < 1e-12);
        assert_eq!(m.parts[1].motion, Motion::Rotating);
    }

    #[test]
    fn structural_errors_name_the_element() {
        let e = model(r#"<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="fixed"><parent link="a"/><child link="zz"/></joint></robot>"#).unwrap_err();
        assert!(e.contains("<joint name=\"j\">: child link 'zz' is not defined"), "{e}");
        let e = model(r#"<robot name="r"><link name="a"/><link name="b"/></robot>"#).unwrap_err();
        assert!(e.contains("several root links (a, b)"), "{e}");
        let e = model(
            r#"<robot name="r"><link name="r0"/><link name="a"/><link name="b"/>
            <joint name="j1" type="fixed"><parent link="a"/><child link="b"/></joint>
            <joint name="j2" type="fixed"><parent link="b"/><child link="a"/></joint></robot>"#,
        )
        .unwrap_err();
        assert!(e.contains("cycle"), "{e}");
        let e = model(r#"<robot name="r"><link name="a"/><link name="b"/><joint name="f" type="floating"><parent link="a"/><child link="b"/></joint></robot>"#).unwrap_err();
        assert!(e.contains("floating joints are not supported"), "{e}");
        let e = model(r#"<robot name="r"><link name="a"/><link name="b"/><joint name="p" type="prismatic"><parent link="a"/><child link="b"/><axis xyz="0 0 0"/><limit lower="0" upper="1"/></joint></robot>"#).unwrap_err();
        assert!(e.contains("zero vector"), "{e}");
        let e = model(r#"<robot name="r" version="1.2"><link name="a"/><link name="b"/><joint name="p" type="revolute"><parent link="a"/><child link="b"/><limit lower="0" effort="1" velocity="1"/></joint></robot>"#).unwrap_err();
        assert!(
            e.contains("<joint name=\"p\">") && e.contains("poses need finite limits"),
            "{e}"
        );
    }

    #[test]
    fn rest_value_is_clamped_into_limits() {
        let m = model(r#"<robot name="r"><link name="a"/><link name="b"/><joint name="p" type="prismatic"><parent link="a"/><child link="b"/><limit lower="0.1" upper="0.2"/></joint></robot>"#).unwrap();
        assert_eq!(m.rest_values().0, vec![0.1]);
    }
}
