//! urdf-rs's `Robot` straight from the `roxmltree` document that `read_str` has already parsed
//! and validated: the same value `urdf_rs::read_from_string` gives, field for field, without
//! urdf-rs's two more passes over the text (its xml-rs sort-and-print, then serde-xml-rs, which
//! was most of the parse stage: about 10 of 11-22 ms for the 13 URDFs of
//! `../shared/data/partnet-mobility`, against 1 ms for roxmltree).
//!
//! It converts the subset of URDF whose meaning under urdf-rs's serde derive is plain: every
//! element and attribute where that derive reads it, each single field at most once, no text
//! content, no namespaces, no URDF 1.1 quaternions. Anything else gives `None`, and the caller
//! takes urdf-rs's own path, which then decides (and words any error) as before. Unit tests
//! compare the two on every URDF of `../shared/data` and on edge cases of the subset's border.

use urdf_rs::{
    Axis, Calibration, Collision, Color, Dynamics, Geometry, Inertia, Inertial, Joint, JointLimit, JointType, Link,
    LinkName, Mass, Material, Mimic, Pose, Robot, SafetyController, Texture, Vec3, Vec4, Visual,
};

type Node<'a, 'input> = roxmltree::Node<'a, 'input>;

/// The `Robot` urdf-rs reads from `doc`, whose `<limit>`s without `effort` or `velocity` take
/// 0 for them (what `read_str` splices into the text for urdf-rs); `None` where the document
/// leaves the subset this module converts.
pub(super) fn robot_from_document(doc: &roxmltree::Document) -> Option<Robot> {
    let root = doc.root_element();
    // urdf-rs reads the root's `<link>`, `<joint>` and `<material>` elements and nothing else
    // of the document (its sort drops the rest: `<gazebo>`, `<transmission>`, comments).
    let read = |c: &Node| ["link", "joint", "material"].iter().any(|name| c.has_tag_name(*name));
    // XML normalises white space in attribute values and roxmltree does, xml-rs (under urdf-rs)
    // keeps a raw tab or line break: values written with one, or with a character reference,
    // are left to urdf-rs.
    let raw = doc.input_text();
    let verbatim = |a: &roxmltree::Attribute| {
        let value = &raw[a.range_value()];
        !value.contains(['\t', '\n', '\r']) && !value.contains("&#")
    };
    let plain = |n: Node| match n.node_type() {
        roxmltree::NodeType::Root | roxmltree::NodeType::Comment => true,
        roxmltree::NodeType::Element => {
            n.tag_name().namespace().is_none()
                && n.attributes()
                    .all(|a| a.namespace().is_none() && a.name() != "quat_xyzw" && verbatim(&a))
        }
        roxmltree::NodeType::Text => n.text().is_some_and(|t| t.trim().is_empty()),
        roxmltree::NodeType::PI => false,
    };
    if !plain(root) || !root.children().filter(read).all(|c| c.descendants().all(plain)) {
        return None;
    }
    fields(root, &["name", "version"], &[], &["link", "joint", "material"])?;
    // URDF 1.2 changes the defaults and validation of limits and geometries (urdf-rs's
    // `convert_versioned`); those files take urdf-rs's path.
    if urdf_version(root) >= (1, 2) {
        return None;
    }
    let elements = |name: &'static str| root.children().filter(move |c| c.has_tag_name(name));
    Some(Robot {
        name: root.attribute("name").unwrap_or_default().to_string(),
        version: root.attribute("version").map(str::to_string),
        links: elements("link").map(link).collect::<Option<_>>()?,
        joints: elements("joint").map(joint).collect::<Option<_>>()?,
        materials: elements("material").map(material).collect::<Option<_>>()?,
    })
}

/// The `<robot version>` as urdf-rs reads it: `major.minor`, 1.0 when absent or malformed.
pub(super) fn urdf_version(root: Node) -> (u32, u32) {
    root.attribute("version")
        .and_then(|v| {
            let (major, minor) = v.trim().split_once('.')?;
            Some((major.parse().ok()?, minor.parse().ok()?))
        })
        .unwrap_or((1, 0))
}

/// Checks `node` against a struct of urdf-rs: `attributes` are its scalar fields, `single` and
/// `many` its struct-typed fields (one element, or a list). serde-xml-rs reads a field from an
/// attribute or a child element alike, so a scalar field's name on a child element, a struct
/// field's on an attribute, or a single field's element twice has a meaning (or an error) of
/// serde's own: `None`.
fn fields(node: Node, attributes: &[&str], single: &[&str], many: &[&str]) -> Option<()> {
    if node
        .attributes()
        .any(|a| single.contains(&a.name()) || many.contains(&a.name()))
    {
        return None;
    }
    let elements = || node.children().filter(|c| c.is_element());
    if elements().any(|c| attributes.contains(&c.tag_name().name())) {
        return None;
    }
    if single
        .iter()
        .any(|s| elements().filter(|c| c.has_tag_name(*s)).count() > 1)
    {
        return None;
    }
    Some(())
}

fn child<'a, 'input>(node: Node<'a, 'input>, name: &str) -> Option<Node<'a, 'input>> {
    node.children().find(|c| c.has_tag_name(name))
}

/// A required number (urdf-rs's `de_f64`).
fn number(node: Node, name: &str) -> Option<f64> {
    node.attribute(name)?.trim().parse().ok()
}

/// A number with a default when absent; `None` when present but not a number.
fn number_or(node: Node, name: &str, default: f64) -> Option<f64> {
    match node.attribute(name) {
        None => Some(default),
        Some(v) => v.trim().parse().ok(),
    }
}

/// An optional number (urdf-rs's `de_opt_f64`): `Some(None)` when absent.
fn optional_number(node: Node, name: &str) -> Option<Option<f64>> {
    match node.attribute(name) {
        None => Some(None),
        Some(v) => v.trim().parse().ok().map(Some),
    }
}

/// `N` numbers separated by white space, as urdf-rs's `Vec3` and `Vec4` read them (words that do
/// not parse are skipped; exactly `N` must).
fn numbers<const N: usize>(text: &str) -> Option<[f64; N]> {
    let mut out = [0.0; N];
    let mut count = 0;
    for value in text.split_whitespace().filter_map(|s| s.parse::<f64>().ok()) {
        if count == N {
            return None;
        }
        out[count] = value;
        count += 1;
    }
    (count == N).then_some(out)
}

fn vec3(node: Node, name: &str) -> Option<Vec3> {
    numbers::<3>(node.attribute(name)?).map(Vec3)
}

fn vec3_or_zero(node: Node, name: &str) -> Option<Vec3> {
    match node.attribute(name) {
        None => Some(Vec3::default()),
        Some(v) => numbers::<3>(v).map(Vec3),
    }
}

/// A struct field with `#[serde(default)]`: its default when the element is absent.
fn or_default<T: Default>(node: Node, name: &str, read: impl Fn(Node) -> Option<T>) -> Option<T> {
    match child(node, name) {
        None => Some(T::default()),
        Some(c) => read(c),
    }
}

/// An `Option` struct field: `Some(None)` when the element is absent.
fn optional<T>(node: Node, name: &str, read: impl Fn(Node) -> Option<T>) -> Option<Option<T>> {
    match child(node, name) {
        None => Some(None),
        Some(c) => read(c).map(Some),
    }
}

fn pose(node: Node) -> Option<Pose> {
    fields(node, &["xyz", "rpy"], &[], &[])?;
    Some(Pose {
        xyz: vec3_or_zero(node, "xyz")?,
        rpy: vec3_or_zero(node, "rpy")?,
    })
}

fn link(node: Node) -> Option<Link> {
    fields(node, &["name"], &["inertial"], &["visual", "collision"])?;
    let elements = |name: &'static str| node.children().filter(move |c| c.has_tag_name(name));
    Some(Link {
        name: node.attribute("name")?.to_string(),
        inertial: or_default(node, "inertial", inertial)?,
        visual: elements("visual").map(visual).collect::<Option<_>>()?,
        collision: elements("collision").map(collision).collect::<Option<_>>()?,
    })
}

fn inertial(node: Node) -> Option<Inertial> {
    fields(node, &[], &["origin", "mass", "inertia"], &[])?;
    let mass = child(node, "mass")?;
    fields(mass, &["value"], &[], &[])?;
    let inertia = child(node, "inertia")?;
    let names = ["ixx", "ixy", "ixz", "iyy", "iyz", "izz"];
    fields(inertia, &names, &[], &[])?;
    let [ixx, ixy, ixz, iyy, iyz, izz] = names.map(|n| number(inertia, n));
    Some(Inertial {
        origin: or_default(node, "origin", pose)?,
        mass: Mass {
            value: number(mass, "value")?,
        },
        inertia: Inertia {
            ixx: ixx?,
            ixy: ixy?,
            ixz: ixz?,
            iyy: iyy?,
            iyz: iyz?,
            izz: izz?,
        },
    })
}

fn visual(node: Node) -> Option<Visual> {
    fields(node, &["name"], &["origin", "geometry", "material"], &[])?;
    Some(Visual {
        name: node.attribute("name").map(str::to_string),
        origin: or_default(node, "origin", pose)?,
        geometry: geometry(child(node, "geometry")?)?,
        material: optional(node, "material", material)?,
    })
}

fn collision(node: Node) -> Option<Collision> {
    fields(node, &["name"], &["origin", "geometry"], &[])?;
    Some(Collision {
        name: node.attribute("name").map(str::to_string),
        origin: or_default(node, "origin", pose)?,
        geometry: geometry(child(node, "geometry")?)?,
    })
}

/// `<geometry>` with exactly one shape element (serde reads the enum's variant from it).
fn geometry(node: Node) -> Option<Geometry> {
    if node.attributes().len() != 0 {
        return None;
    }
    let mut shapes = node.children().filter(|c| c.is_element());
    let shape = shapes.next()?;
    if shapes.next().is_some() {
        return None;
    }
    let scalars: &[&str] = match shape.tag_name().name() {
        "box" => &["size"],
        "cylinder" | "capsule" => &["radius", "length"],
        "sphere" => &["radius"],
        "mesh" => &["filename", "scale"],
        _ => return None,
    };
    fields(shape, scalars, &[], &[])?;
    Some(match shape.tag_name().name() {
        "box" => Geometry::Box {
            size: vec3(shape, "size")?,
        },
        "cylinder" => Geometry::Cylinder {
            radius: number(shape, "radius")?,
            length: number(shape, "length")?,
        },
        "capsule" => Geometry::Capsule {
            radius: number(shape, "radius")?,
            length: number(shape, "length")?,
        },
        "sphere" => Geometry::Sphere {
            radius: number(shape, "radius")?,
        },
        _ => Geometry::Mesh {
            filename: shape.attribute("filename")?.to_string(),
            scale: match shape.attribute("scale") {
                None => None,
                Some(v) => Some(Vec3(numbers::<3>(v)?)),
            },
        },
    })
}

fn material(node: Node) -> Option<Material> {
    fields(node, &["name"], &["color", "texture"], &[])?;
    Some(Material {
        name: node.attribute("name")?.to_string(),
        color: optional(node, "color", |c| {
            fields(c, &["rgba"], &[], &[])?;
            Some(Color {
                rgba: Vec4(numbers::<4>(c.attribute("rgba")?)?),
            })
        })?,
        texture: optional(node, "texture", |t| {
            fields(t, &["filename"], &[], &[])?;
            Some(Texture {
                filename: t.attribute("filename")?.to_string(),
            })
        })?,
    })
}

fn joint(node: Node) -> Option<Joint> {
    fields(
        node,
        &["name", "type"],
        &[
            "origin",
            "parent",
            "child",
            "axis",
            "limit",
            "calibration",
            "dynamics",
            "mimic",
            "safety_controller",
        ],
        &[],
    )?;
    let joint_type = match node.attribute("type")? {
        "revolute" => JointType::Revolute,
        "continuous" => JointType::Continuous,
        "prismatic" => JointType::Prismatic,
        "fixed" => JointType::Fixed,
        "floating" => JointType::Floating,
        "planar" => JointType::Planar,
        "spherical" => JointType::Spherical,
        _ => return None,
    };
    let link_name = |c: Node| {
        fields(c, &["link"], &[], &[])?;
        Some(LinkName {
            link: c.attribute("link")?.to_string(),
        })
    };
    Some(Joint {
        name: node.attribute("name")?.to_string(),
        joint_type,
        origin: or_default(node, "origin", pose)?,
        parent: link_name(child(node, "parent")?)?,
        child: link_name(child(node, "child")?)?,
        axis: or_default(node, "axis", |a| {
            fields(a, &["xyz"], &[], &[])?;
            Some(Axis { xyz: vec3(a, "xyz")? })
        })?,
        limit: or_default(node, "limit", limit)?,
        calibration: optional(node, "calibration", |c| {
            fields(c, &["rising", "falling"], &[], &[])?;
            Some(Calibration {
                rising: optional_number(c, "rising")?,
                falling: optional_number(c, "falling")?,
            })
        })?,
        dynamics: optional(node, "dynamics", |d| {
            fields(d, &["damping", "friction"], &[], &[])?;
            Some(Dynamics {
                damping: number_or(d, "damping", 0.0)?,
                friction: number_or(d, "friction", 0.0)?,
            })
        })?,
        mimic: optional(node, "mimic", |m| {
            fields(m, &["joint", "multiplier", "offset"], &[], &[])?;
            Some(Mimic {
                joint: m.attribute("joint")?.to_string(),
                multiplier: optional_number(m, "multiplier")?,
                offset: optional_number(m, "offset")?,
            })
        })?,
        safety_controller: optional(node, "safety_controller", |s| {
            let names = ["soft_lower_limit", "soft_upper_limit", "k_position", "k_velocity"];
            fields(s, &names, &[], &[])?;
            Some(SafetyController {
                soft_lower_limit: number_or(s, "soft_lower_limit", 0.0)?,
                soft_upper_limit: number_or(s, "soft_upper_limit", 0.0)?,
                k_position: number_or(s, "k_position", 0.0)?,
                k_velocity: number(s, "k_velocity")?,
            })
        })?,
    })
}

/// `<limit>`; a missing `effort` or `velocity` is 0, as `read_str` fills it for urdf-rs. Before
/// URDF 1.2, urdf-rs drops `acceleration`, `deceleration` and `jerk` (as urdfdom ignores them):
/// they stay infinite.
fn limit(node: Node) -> Option<JointLimit> {
    let names = [
        "lower",
        "upper",
        "effort",
        "velocity",
        "acceleration",
        "deceleration",
        "jerk",
    ];
    fields(node, &names, &[], &[])?;
    Some(JointLimit {
        lower: number_or(node, "lower", 0.0)?,
        upper: number_or(node, "upper", 0.0)?,
        effort: number_or(node, "effort", 0.0)?,
        velocity: number_or(node, "velocity", 0.0)?,
        acceleration: f64::INFINITY,
        deceleration: f64::INFINITY,
        jerk: f64::INFINITY,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `Some(Debug of the Robot)` from the document, beside urdf-rs's own result on the text.
    fn both(text: &str) -> (Option<String>, Result<String, String>) {
        let doc = roxmltree::Document::parse(text).unwrap();
        let ours = robot_from_document(&doc).map(|r| format!("{r:?}"));
        let theirs = urdf_rs::read_from_string(text)
            .map(|r| format!("{r:?}"))
            .map_err(|e| e.to_string());
        (ours, theirs)
    }

    // Every URDF of the workplace's real data (PartNet-Mobility objects, the corpus, robots'
    // URDFs) converts, to urdf-rs's own Robot field for field; the limits of
    // PartNet-Mobility files get the attributes khfarm fills in, for urdf-rs.
    #[test]
    fn document_robot_is_urdf_rs_on_every_real_urdf() {
        let Some(urdfs) = crate::urdf::real_urdf_texts() else {
            eprintln!("SKIP: ../shared/data is absent");
            return;
        };
        let (mut compared, mut converted) = (0, 0);
        for (path, text) in &urdfs {
            compared += 1;
            let Some(ours) = robot_from_document(&roxmltree::Document::parse(text).unwrap()) else {
                continue;
            };
            converted += 1;
            let theirs = urdf_rs::read_from_string(text)
                .unwrap_or_else(|e| panic!("{}: converted, but urdf-rs rejects it: {e}", path.display()));
            assert_eq!(format!("{ours:?}"), format!("{theirs:?}"), "{}", path.display());
        }
        assert!(
            compared >= 190 && converted >= 190,
            "{compared} URDFs compared, {converted} converted"
        );
    }

    // Every field urdf-rs reads, with and without its defaults: the same Robot (the limit's
    // `acceleration` dropped before URDF 1.2, as urdf-rs drops it).
    #[test]
    fn every_field_is_read_as_urdf_rs_reads_it() {
        let text = r#"<?xml version="1.0"?>
<!-- a comment -->
<robot name="r" version="1.0">
  <material name="grey"><color rgba="0.5 0.5 0.5 1"/></material>
  <link name="a">
    <inertial><origin xyz="0 0 0.1"/><mass value="2.5"/>
      <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
    <visual name="v"><origin xyz="1 2 3" rpy="0.1 0.2 0.3"/>
      <geometry><mesh filename="package://p/m.obj" scale="1 2 3"/></geometry>
      <material name="m"><texture filename="t.png"/></material></visual>
    <visual><geometry><box size="1 2 3"/></geometry></visual>
    <collision name="c"><geometry><cylinder radius="0.1" length="2"/></geometry></collision>
    <collision><origin rpy="0 0 1"/><geometry><sphere radius="0.5"/></geometry></collision>
    <visual><geometry><capsule radius="0.1" length="0.3"/></geometry></visual>
  </link>
  <link name="b"/>
  <link name="c"></link>
  <joint name="j0" type="revolute"><origin xyz="0 0 1"/><parent link="a"/><child link="b"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="3" velocity="4" acceleration="5"/>
    <dynamics damping="0.2"/><calibration rising="0.5"/>
    <safety_controller k_velocity="10" soft_upper_limit="0.9"/></joint>
  <joint name="j1" type="continuous"><parent link="a"/><child link="c"/>
    <mimic joint="j0" multiplier="2"/></joint>
  <gazebo reference="a"><material>Gazebo/Grey</material></gazebo>
</robot>"#;
        let (ours, theirs) = both(text);
        assert_eq!(ours.expect("converted"), theirs.unwrap());
        // A vector's words that are not numbers are skipped, as urdf-rs skips them.
        let skipped = r#"<robot name="r"><link name="a"><visual><origin xyz="1 x 2 3"/>
            <geometry><box size="1 1 1"/></geometry></visual></link></robot>"#;
        let (ours, theirs) = both(skipped);
        assert_eq!(ours.expect("converted"), theirs.unwrap());
        // Entity references expanded, as urdf-rs expands them.
        let escaped = r#"<robot name="r&amp;d"><link name="a"><visual>
            <geometry><mesh filename="&lt;c&gt; &quot;d&apos;.obj"/></geometry></visual></link></robot>"#;
        let (ours, theirs) = both(escaped);
        assert_eq!(ours.expect("converted"), theirs.unwrap());
    }

    // A missing `<limit>` velocity or effort is 0, as `read_str` fills it in for urdf-rs.
    #[test]
    fn missing_limit_velocity_and_effort_are_zero() {
        let bare = r#"<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="prismatic">
            <parent link="a"/><child link="b"/><limit lower="0" upper="0.5"/></joint></robot>"#;
        let doc = roxmltree::Document::parse(bare).unwrap();
        let ours = format!("{:?}", robot_from_document(&doc).unwrap());
        let filled = bare.replace("<limit ", "<limit effort=\"0\" velocity=\"0\" ");
        assert_eq!(ours, format!("{:?}", urdf_rs::read_from_string(&filled).unwrap()));
    }

    // Beyond the subset, serde's own reading decides (an error or a value of its own): the
    // conversion gives None, so `read_str` takes urdf-rs's path.
    #[test]
    fn documents_beyond_the_subset_are_left_to_urdf_rs() {
        let cases = [
            // A single field twice.
            r#"<robot name="r"><link name="a"><visual><origin xyz="1 0 0"/><origin xyz="2 0 0"/>
               <geometry><box size="1 1 1"/></geometry></visual></link></robot>"#,
            // A scalar field as an element.
            r#"<robot name="r"><link name="a"><visual><origin><xyz/></origin>
               <geometry><box size="1 1 1"/></geometry></visual></link></robot>"#,
            // Two shapes in one geometry.
            r#"<robot name="r"><link name="a"><visual><geometry><box size="1 1 1"/>
               <sphere radius="1"/></geometry></visual></link></robot>"#,
            // Text content.
            r#"<robot name="r"><link name="a">text</link></robot>"#,
            // A joint type urdf-rs does not know.
            r#"<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="hinge">
               <parent link="a"/><child link="b"/></joint></robot>"#,
            // A required field missing.
            r#"<robot name="r"><link name="a"><visual><origin/></visual></link></robot>"#,
            // A number that is not one.
            r#"<robot name="r"><link name="a"><inertial><mass value="heavy"/>
               <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link></robot>"#,
            // A namespace, a processing instruction, a URDF 1.1 quaternion.
            r#"<robot name="r" xmlns:x="urn:x"><x:link name="a"/></robot>"#,
            r#"<robot name="r"><link name="a"><?pi data?></link></robot>"#,
            // A raw line break or tab in an attribute (XML normalises it, xml-rs keeps it), a
            // character reference.
            "<robot name=\"r\"><link name=\"a\"><visual><geometry><mesh filename=\"a\nb.obj\"/>\
             </geometry></visual></link></robot>",
            "<robot name=\"r\"><link name=\"a\"><visual><origin xyz=\"1\t2 3\"/><geometry>\
             <box size=\"1 1 1\"/></geometry></visual></link></robot>",
            r#"<robot name="r"><link name="a&#65;"/></robot>"#,
            // URDF 1.2, whose limits and geometries urdf-rs reads by other rules.
            r#"<robot name="r" version="1.2"><link name="a"/></robot>"#,
            r#"<robot name="r"><link name="a"><visual><origin quat_xyzw="0 0 0 1"/>
               <geometry><box size="1 1 1"/></geometry></visual></link></robot>"#,
        ];
        for text in cases {
            let (ours, _) = both(text);
            assert_eq!(ours, None, "{text}");
        }
    }
}
