//! The simulation check of an inferred URDF: loaded into rapier3d as a multibody
//! (rapier3d-urdf, reduced-coordinate joints, root fixed, no gravity, no contacts between the
//! object's own links), each moving joint in turn is driven by a position motor to its lower
//! and then its upper limit (a quarter turn for continuous joints) while the others hold at
//! zero. A joint passes when its child reached the target along the predicted axis (and not
//! about or along anything else), stayed on its pivot (which tests the frames rapier3d-urdf
//! builds from the file), and never went deeper into its parent's mesh than at rest plus a
//! tolerance (parry contact depth between the two links' meshes). NaN poses, a drift off the
//! pivot or a missed target are failures, not warnings.
//!
//! Why a multibody, never-sleeping bodies and eight solver iterations: with impulse joints a
//! chain of hinges carrying a heavy part (a lamp's arms and its shade, 26 times their mass)
//! crept at a third of a radian a second, so rapier put the bodies to sleep (under 0.5 rad/s for
//! 2 s) short of their targets; awake, impulse joints wobbled off their axes, and a multibody
//! driven against a limit at rapier's default four iterations swung across its whole range
//! (`a_chain_of_hinges_with_a_heavy_tip_reaches_every_limit` needs all three). A multibody
//! that sleeps also panicked in rapier 0.31 (an index out of range).

use std::path::Path;

use parry3d::na::{Isometry3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;
use rapier3d_urdf::{UrdfLoaderOptions, UrdfRobot};

/// Simulation step (s) and steps per target.
const DT: f32 = 1.0 / 120.0;
const STEPS: usize = 480;
/// Contact depth is sampled every this many steps.
const SAMPLE_EVERY: usize = 24;
/// Velocity solver iterations a step (rapier's default is 4).
const SOLVER_ITERATIONS: usize = 8;

#[derive(Debug, Clone, serde::Serialize)]
pub struct JointCheck {
    pub joint: String,
    #[serde(rename = "type")]
    pub kind: String,
    /// The targets driven to, and the joint value reached at each (rad or m).
    pub targets: [f64; 2],
    pub reached: [f64; 2],
    /// Angle (degrees) between the predicted axis and the child's observed motion: its rotation
    /// axis (rotating joints) or its translation (prismatic).
    pub motion_axis_error_deg: f64,
    /// Largest motion about or along what the joint should keep fixed: translation off the
    /// pivot (m, rotating joints) or rotation (degrees, prismatic).
    pub drift: f64,
    /// Deepest contact of child into parent during the sweep, and at rest (m).
    pub penetration_m: f64,
    pub rest_penetration_m: f64,
    pub passed: bool,
    /// Why it failed, when it did.
    pub reason: Option<String>,
}

/// Runs the check on `urdf` (meshes beside it); `tolerance_m` bounds the drift off the pivot
/// and the extra contact depth.
pub fn check_urdf(urdf: &Path, tolerance_m: f64) -> anyhow::Result<Vec<JointCheck>> {
    let mut robot = urdf_rs::read_file(urdf).map_err(|e| anyhow::anyhow!("{}: {e}", urdf.display()))?;
    // rapier3d-urdf 0.12 places each child link from its parent's pose as it is when the
    // child's joint comes up, so a joint listed before its parent's joint starts its child
    // away from where the joint holds it (the solver then snaps it over, past its limits).
    let order = parents_first(
        &robot
            .joints
            .iter()
            .map(|j| (j.parent.link.as_str(), j.child.link.as_str()))
            .collect::<Vec<_>>(),
    );
    robot.joints = order.iter().map(|&k| robot.joints[k].clone()).collect();
    // Its meshes loaded once (`from_robot` below); every joint's run starts from a copy.
    let options = UrdfLoaderOptions {
        create_colliders_from_collision_shapes: true,
        apply_imported_mass_props: true,
        make_roots_fixed: true,
        ..Default::default()
    };
    // rapier3d-urdf parses with its own urdf-rs (0.9); its joints get the same order. This
    // parse only reads the file: no colliders, so no meshes.
    let parse_only = UrdfLoaderOptions {
        create_colliders_from_collision_shapes: false,
        create_colliders_from_visual_shapes: false,
        ..options.clone()
    };
    let (_, mut theirs) = UrdfRobot::from_file(urdf, parse_only, None)
        .map_err(|e| anyhow::anyhow!("{}: rapier3d-urdf: {e}", urdf.display()))?;
    anyhow::ensure!(
        theirs.joints.len() == order.len()
            && order
                .iter()
                .zip(&robot.joints)
                .all(|(&k, j)| theirs.joints[k].name == j.name),
        "{}: rapier3d-urdf read the joints in another order than urdf-rs",
        urdf.display()
    );
    theirs.joints = order.iter().map(|&k| theirs.joints[k].clone()).collect();
    // An axis written with -0 (say `0.19 -0.98 -0`) gets two joint frames a turn apart in
    // rapier3d-urdf 0.12 (one built from the axis as written, one from it turned by the
    // origin, where -0 becomes +0): the joint's zero is then off its rest pose. +0 is the same
    // axis.
    for joint in &mut theirs.joints {
        for c in joint.axis.xyz.iter_mut() {
            if *c == 0.0 {
                *c = 0.0;
            }
        }
    }
    let mesh_dir = urdf
        .canonicalize()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| std::path::PathBuf::from("."));
    let loaded = UrdfRobot::from_robot(&theirs, options, &mesh_dir);
    let mut checks = Vec::new();
    for (j, joint) in robot.joints.iter().enumerate() {
        let kind = match joint.joint_type {
            urdf_rs::JointType::Revolute => "revolute",
            urdf_rs::JointType::Continuous => "continuous",
            urdf_rs::JointType::Prismatic => "prismatic",
            _ => continue,
        };
        let targets = match joint.joint_type {
            urdf_rs::JointType::Continuous => [-std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2],
            _ => [joint.limit.lower, joint.limit.upper],
        };
        checks.push(guarded(&robot.joints[j].name, kind, targets, || {
            check_joint(&loaded, &robot, j, kind, targets, tolerance_m)
        })?);
    }
    Ok(checks)
}

/// The order in which to take joints given as (parent link, child link) so that every joint
/// comes after the joint that moves its parent link (a root's joints first, then breadth
/// first); joints in no tree from a root (a cycle) keep their order at the end. The check
/// orders URDFs from anywhere so, and `urdf_out` writes its joints in this order.
pub fn parents_first<L: Copy + Eq + std::hash::Hash>(joints: &[(L, L)]) -> Vec<usize> {
    let children: std::collections::HashSet<L> = joints.iter().map(|j| j.1).collect();
    let mut placed = vec![false; joints.len()];
    let mut order = Vec::with_capacity(joints.len());
    let mut ready: std::collections::VecDeque<L> =
        joints.iter().map(|j| j.0).filter(|p| !children.contains(p)).collect();
    while let Some(link) = ready.pop_front() {
        for (k, j) in joints.iter().enumerate() {
            if !placed[k] && j.0 == link {
                placed[k] = true;
                order.push(k);
                ready.push_back(j.1);
            }
        }
    }
    order.extend((0..joints.len()).filter(|&k| !placed[k]));
    order
}

struct World {
    bodies: RigidBodySet,
    colliders: ColliderSet,
    multibodies: MultibodyJointSet,
    links: Vec<(RigidBodyHandle, Vec<ColliderHandle>)>,
    /// Per URDF joint; `None` where rapier could not add it to a multibody (a loop).
    joints: Vec<Option<MultibodyJointHandle>>,
}

/// A fresh world holding `robot`.
fn load(robot: &UrdfRobot) -> World {
    let mut bodies = RigidBodySet::new();
    let mut colliders = ColliderSet::new();
    let mut multibodies = MultibodyJointSet::new();
    let handles = robot.clone().insert_using_multibody_joints(
        &mut bodies,
        &mut colliders,
        &mut multibodies,
        rapier3d_urdf::UrdfMultibodyOptions::DISABLE_SELF_CONTACTS,
    );
    // The object's links may overlap (voxel shells of touching parts): no contacts among them.
    for (_, collider) in colliders.iter_mut() {
        collider.set_collision_groups(InteractionGroups::none());
    }
    for (_, body) in bodies.iter_mut() {
        *body.activation_mut() = RigidBodyActivation::cannot_sleep();
    }
    World {
        links: handles.links.into_iter().map(|l| (l.body, l.colliders)).collect(),
        joints: handles.joints.into_iter().map(|j| j.joint).collect(),
        bodies,
        colliders,
        multibodies,
    }
}

fn link_index(robot: &urdf_rs::Robot, name: &str) -> anyhow::Result<usize> {
    robot
        .links
        .iter()
        .position(|l| l.name == name)
        .ok_or_else(|| anyhow::anyhow!("joint names link '{name}', which the URDF does not have"))
}

fn check_joint(
    loaded: &UrdfRobot,
    robot: &urdf_rs::Robot,
    j: usize,
    kind: &str,
    targets: [f64; 2],
    tolerance_m: f64,
) -> anyhow::Result<JointCheck> {
    let joint = &robot.joints[j];
    let parent = link_index(robot, &joint.parent.link)?;
    let child = link_index(robot, &joint.child.link)?;
    let mut world = load(loaded);
    let axis_local = Vector3::new(
        joint.axis.xyz[0] as f32,
        joint.axis.xyz[1] as f32,
        joint.axis.xyz[2] as f32,
    )
    .normalize();
    let rotating = kind != "prismatic";
    let relative = |w: &World| -> Isometry3<f32> {
        let p = w.bodies[w.links[parent].0].position();
        let c = w.bodies[w.links[child].0].position();
        p.inverse() * c
    };
    let depth = |w: &World| -> f32 { penetration(w, parent, child) };
    let rest = relative(&world);
    let rest_depth = depth(&world);
    let mut pipeline = PhysicsPipeline::new();
    let params = IntegrationParameters {
        dt: DT,
        num_solver_iterations: SOLVER_ITERATIONS,
        ..Default::default()
    };
    let (mut islands, mut broad, mut narrow) = (IslandManager::new(), DefaultBroadPhase::new(), NarrowPhase::new());
    let (mut impulse_joints, mut ccd) = (ImpulseJointSet::new(), CCDSolver::new());
    if world.joints[j].is_none() {
        return Ok(failed(
            &joint.name,
            kind,
            targets,
            "rapier3d could not add the joint to a multibody (a loop of joints?)",
        ));
    }
    let mut reached = [0.0f64; 2];
    let mut deepest = rest_depth;
    let mut axis_error = 0.0f64;
    let mut drift = 0.0f64;
    for (t, &target) in targets.iter().enumerate() {
        // Every moving joint holds at 0 but this one, which goes to the target.
        for (k, handle) in world.joints.iter().enumerate() {
            let Some((multibody, link)) = handle.and_then(|h| world.multibodies.get_mut(h)) else {
                continue;
            };
            let Some(l) = multibody.link_mut(link).map(|l| &mut l.joint.data) else {
                continue;
            };
            let axis = match robot.joints[k].joint_type {
                urdf_rs::JointType::Prismatic => JointAxis::LinX,
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => JointAxis::AngX,
                _ => continue,
            };
            let goal = if k == j { target as f32 } else { 0.0 };
            l.set_motor_position(axis, goal, 200.0, 30.0);
            l.set_motor_max_force(axis, f32::MAX);
        }
        for step in 0..STEPS {
            // rapier panics on a NaN joint position (a clamp in its motor constraint): stop at
            // the first non-finite pose instead.
            if !world.links.iter().all(|l| finite(world.bodies[l.0].position())) {
                break;
            }
            pipeline.step(
                &Vector3::zeros(),
                &params,
                &mut islands,
                &mut broad,
                &mut narrow,
                &mut world.bodies,
                &mut world.colliders,
                &mut impulse_joints,
                &mut world.multibodies,
                &mut ccd,
                &(),
                &(),
            );
            if step % SAMPLE_EVERY == SAMPLE_EVERY - 1 {
                deepest = deepest.max(depth(&world));
            }
        }
        let delta = rest.inverse() * relative(&world);
        if !finite(&delta) {
            return Ok(failed(
                &joint.name,
                kind,
                targets,
                "the simulation produced a non-finite pose",
            ));
        }
        if rotating {
            let (angle, err) = rotation_about(&delta.rotation, &axis_local);
            reached[t] = angle;
            if angle.abs() > 0.05 {
                axis_error = axis_error.max(err);
            }
            drift = drift.max(delta.translation.vector.norm() as f64);
        } else {
            let v = delta.translation.vector;
            reached[t] = v.dot(&axis_local) as f64;
            if v.norm() > 1e-4 {
                axis_error = axis_error.max((v.dot(&axis_local).abs() / v.norm()).min(1.0).acos().to_degrees() as f64);
            }
            drift = drift.max(delta.rotation.angle().to_degrees() as f64);
        }
    }
    let mut reason = None;
    let span = (targets[1] - targets[0]).abs().max(1e-6);
    for t in 0..2 {
        if (reached[t] - targets[t]).abs() > 0.1 * span + 1e-3 {
            reason = Some(format!("reached {:.4} of target {:.4}", reached[t], targets[t]));
        }
    }
    if axis_error > 5.0 {
        reason = Some(format!("moved {axis_error:.1} degrees off its axis"));
    }
    if (rotating && drift > tolerance_m) || (!rotating && drift > 2.0) {
        reason = Some(format!(
            "drifted {drift:.4} {} off its joint",
            if rotating { "m" } else { "degrees" }
        ));
    }
    if (deepest - rest_depth) as f64 > tolerance_m {
        reason = Some(format!(
            "went {:.4} m into its parent ({:.4} m at rest)",
            deepest, rest_depth
        ));
    }
    Ok(JointCheck {
        joint: joint.name.clone(),
        kind: kind.into(),
        targets,
        reached,
        motion_axis_error_deg: axis_error,
        drift,
        penetration_m: deepest as f64,
        rest_penetration_m: rest_depth as f64,
        passed: reason.is_none(),
        reason,
    })
}

/// Whether every coordinate of `pose` is finite.
fn finite(pose: &Isometry3<f32>) -> bool {
    pose.translation
        .vector
        .iter()
        .chain(pose.rotation.coords.iter())
        .all(|c| c.is_finite())
}

/// `check`'s result, or a failed check when it panics: a panic inside rapier (on a state this
/// check did not foresee) fails the joint, as a non-finite pose does, instead of ending infer
/// after its files are written.
fn guarded(
    joint: &str,
    kind: &str,
    targets: [f64; 2],
    check: impl FnOnce() -> anyhow::Result<JointCheck>,
) -> anyhow::Result<JointCheck> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(check)) {
        Ok(result) => result,
        Err(panic) => {
            let what = panic
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| panic.downcast_ref::<&str>().copied())
                .unwrap_or("no message");
            Ok(failed(joint, kind, targets, &format!("rapier3d panicked: {what}")))
        }
    }
}

fn failed(joint: &str, kind: &str, targets: [f64; 2], reason: &str) -> JointCheck {
    JointCheck {
        joint: joint.into(),
        kind: kind.into(),
        targets,
        reached: [f64::NAN; 2],
        motion_axis_error_deg: f64::NAN,
        drift: f64::NAN,
        penetration_m: f64::NAN,
        rest_penetration_m: f64::NAN,
        passed: false,
        reason: Some(reason.into()),
    }
}

/// The signed angle of `r` about `axis` (rad), and the angle (degrees) between `r`'s own axis
/// and `axis`.
fn rotation_about(r: &UnitQuaternion<f32>, axis: &Vector3<f32>) -> (f64, f64) {
    match r.axis_angle() {
        None => (0.0, 0.0),
        Some((a, angle)) => {
            let c = a.dot(axis);
            let signed = if c < 0.0 { -angle } else { angle };
            (signed as f64, (c.abs().min(1.0)).acos().to_degrees() as f64)
        }
    }
}

/// Deepest contact between the two links' triangle meshes at their current poses (m).
fn penetration(w: &World, a: usize, b: usize) -> f32 {
    let mut deepest = 0.0f32;
    for &ca in &w.links[a].1 {
        for &cb in &w.links[b].1 {
            let (ca, cb) = (&w.colliders[ca], &w.colliders[cb]);
            if let (Some(ma), Some(mb)) = (ca.shape().as_trimesh(), cb.shape().as_trimesh()) {
                deepest = deepest.max(crate::scene::mesh_penetration_m(ma, ca.position(), mb, cb.position()));
            }
        }
    }
    deepest
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The check on a URDF given as text (no meshes), written to a temporary folder.
    fn check_text(urdf: &str, tolerance_m: f64) -> Vec<JointCheck> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("object.urdf");
        std::fs::write(&path, urdf).unwrap();
        check_urdf(&path, tolerance_m).unwrap()
    }

    // Root a, b fixed to it away from the origin, c sliding on b along x; the URDF lists c's
    // joint before b's. rapier3d-urdf 0.12 alone placed c from b's unset pose and the check
    // failed ("moved 75.3 degrees off its axis"); parents first, it passes.
    #[test]
    fn a_joint_listed_before_its_parents_joint_checks_as_it_should() {
        let inertial = |m: f64| {
            format!(
                r#"<inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="{m}"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>"#
            )
        };
        let urdf = format!(
            r#"<robot name="m">
  <link name="c">{}</link>
  <link name="b">{}</link>
  <link name="a">{}</link>
  <joint name="slide" type="prismatic"><parent link="b"/><child link="c"/><origin xyz="0.566 0.071 0.078" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-0.47" upper="0.11" effort="100" velocity="1"/></joint>
  <joint name="hold" type="fixed"><parent link="a"/><child link="b"/><origin xyz="-0.228 -0.289 0.351" rpy="0 0 0"/></joint>
</robot>
"#,
            inertial(11.0),
            inertial(16.0),
            inertial(60.0)
        );
        let checks = check_text(&urdf, 0.05);
        assert_eq!(checks.len(), 1);
        let slide = &checks[0];
        assert!(slide.passed, "{slide:?}");
        assert!(slide.motion_axis_error_deg < 1.0, "{slide:?}");
        for (reached, target) in slide.reached.iter().zip(slide.targets) {
            assert!((reached - target).abs() < 0.01, "{slide:?}");
        }
    }

    // A hinge whose axis is written with a negative zero reaches its limits from its rest
    // pose (before: 0.38 rad short at one end and past the other).
    #[test]
    fn an_axis_written_with_a_negative_zero_turns_from_its_rest_pose() {
        let urdf = r#"<robot name="m">
  <link name="a"><inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="20"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="b"><inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="5"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
  <joint name="hinge" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0.1 0.2 0.3" rpy="0 0 0"/><axis xyz="0.187738 -0.982219 -0.000000"/><limit lower="-1.009509" upper="0.561288" effort="100" velocity="1"/></joint>
</robot>
"#;
        let checks = check_text(urdf, 0.05);
        let hinge = &checks[0];
        assert!(hinge.passed, "{hinge:?}");
        for (reached, target) in hinge.reached.iter().zip(hinge.targets) {
            assert!((reached - target).abs() < 0.01, "{hinge:?}");
        }
    }

    // The chain of five hinges that infer wrote for a noisy catalog lamp (lamp-00019, pose 0,
    // its meshes left out), its shade 26 times as heavy as the arms that carry it.
    #[test]
    fn a_chain_of_hinges_with_a_heavy_tip_reaches_every_limit() {
        let urdf = r#"<robot name="khfarm_inferred">
  <link name="part_0">
    <inertial>
      <origin xyz="0.090005 0.004055 0.083358" rpy="0 0 0"/>
      <mass value="0.111940"/>
      <inertia ixx="2.722306e-4" ixy="0" ixz="0" iyy="5.621446e-4" iyz="0" izz="3.158203e-4"/>
    </inertial>
  </link>
  <link name="part_1">
    <inertial>
      <origin xyz="-0.050337 0.006597 0.110764" rpy="0 0 0"/>
      <mass value="0.083243"/>
      <inertia ixx="3.498579e-4" ixy="0" ixz="0" iyy="4.124857e-4" iyz="0" izz="8.148736e-5"/>
    </inertial>
  </link>
  <link name="part_2">
    <inertial>
      <origin xyz="0.024714 0.005937 0.110374" rpy="0 0 0"/>
      <mass value="0.050000"/>
      <inertia ixx="2.100715e-4" ixy="0" ixz="0" iyy="2.138795e-4" iyz="0" izz="1.786863e-5"/>
    </inertial>
  </link>
  <link name="part_3">
    <inertial>
      <origin xyz="-0.000283 0.001167 0.034911" rpy="0 0 0"/>
      <mass value="0.325142"/>
      <inertia ixx="1.266780e-3" ixy="0" ixz="0" iyy="1.228019e-3" iyz="0" izz="2.120549e-3"/>
    </inertial>
  </link>
  <link name="part_4">
    <inertial>
      <origin xyz="0.055935 -0.010860 0.021112" rpy="0 0 0"/>
      <mass value="1.293856"/>
      <inertia ixx="1.076043e-2" ixy="0" ixz="0" iyy="1.205343e-2" iyz="0" izz="1.345579e-2"/>
    </inertial>
  </link>
  <link name="part_5">
    <inertial>
      <origin xyz="-0.033824 0.009765 0.081188" rpy="0 0 0"/>
      <mass value="0.050000"/>
      <inertia ixx="1.160121e-4" ixy="0" ixz="0" iyy="1.362192e-4" iyz="0" izz="3.251369e-5"/>
    </inertial>
  </link>
  <joint name="joint_2" type="revolute">
    <parent link="part_3"/>
    <child link="part_2"/>
    <origin xyz="-0.015644 -0.005622 0.073768" rpy="0 0 0"/>
    <axis xyz="0.187738 -0.982219 0.000000"/>
    <limit lower="-1.009509" upper="0.561288" effort="100" velocity="1"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <parent link="part_2"/>
    <child link="part_5"/>
    <origin xyz="0.036468 -0.007367 0.211010" rpy="0 0 0"/>
    <axis xyz="0.337274 0.941406 0.000000"/>
    <limit lower="-0.444541" upper="1.126255" effort="100" velocity="1"/>
  </joint>
  <joint name="joint_1" type="revolute">
    <parent link="part_5"/>
    <child link="part_1"/>
    <origin xyz="-0.049089 0.004968 0.153255" rpy="0 0 0"/>
    <axis xyz="0.137202 0.990543 0.000000"/>
    <limit lower="-0.356091" upper="1.214705" effort="100" velocity="1"/>
  </joint>
  <joint name="joint_0" type="revolute">
    <parent link="part_1"/>
    <child link="part_0"/>
    <origin xyz="-0.091977 0.002595 0.244177" rpy="0 0 0"/>
    <axis xyz="0.048091 -0.998843 0.000000"/>
    <limit lower="-0.758962" upper="0.811834" effort="100" velocity="1"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <parent link="part_0"/>
    <child link="part_4"/>
    <origin xyz="0.155249 0.015475 0.200704" rpy="0 0 0"/>
    <axis xyz="0.018735 -0.999824 0.000000"/>
    <limit lower="-0.331001" upper="1.239795" effort="100" velocity="1"/>
  </joint>
</robot>
"#;
        let checks = check_text(urdf, 0.03);
        assert_eq!(checks.len(), 5);
        for check in &checks {
            assert!(check.passed, "{check:?}");
            for (reached, target) in check.reached.iter().zip(check.targets) {
                assert!((reached - target).abs() < 0.02, "{check:?}");
            }
        }
    }

    #[test]
    fn a_panic_in_the_simulation_fails_the_joint() {
        let joint = "hinge";
        let value = 0.5;
        let check = guarded(joint, "revolute", [0.0, 1.0], || {
            panic!("min > max, or either was NaN. min = {value}")
        })
        .unwrap();
        assert!(!check.passed);
        assert_eq!(check.joint, "hinge");
        assert_eq!(
            check.reason.as_deref(),
            Some("rapier3d panicked: min > max, or either was NaN. min = 0.5")
        );
        let check = guarded(joint, "revolute", [0.0, 1.0], || panic!("plain")).unwrap();
        assert_eq!(check.reason.as_deref(), Some("rapier3d panicked: plain"));
        // A check that returns is passed through as it is.
        let passed = guarded(joint, "revolute", [0.0, 1.0], || {
            Ok(JointCheck {
                passed: true,
                reason: None,
                ..failed(joint, "revolute", [0.0, 1.0], "")
            })
        })
        .unwrap();
        assert!(passed.passed);
    }

    #[test]
    fn parents_first_orders_a_chain_and_keeps_a_cycle() {
        assert_eq!(parents_first(&[("c", "d"), ("b", "c"), ("a", "b")]), [2, 1, 0]);
        // Two roots' trees, breadth first; a root listed twice takes its joints once.
        assert_eq!(
            parents_first(&[("b", "c"), ("a", "b"), ("x", "y"), ("a", "e")]),
            [1, 3, 2, 0]
        );
        assert_eq!(parents_first(&[("a", "b"), ("b", "a")]), [0, 1], "no root: as written");
    }
}
