//! Ingest: a URDF file on disk to a faithful, validated `UrdfModel`.
//!
//! Reading happens in two passes over the same text. First `roxmltree` walks the document to
//! reject hostile or malformed input with a message that names the file, line and element
//! (DTDs and entity declarations, non-numeric or non-finite numbers, oversized files) and to fill
//! the URDF specification's defaults that `urdf-rs` insists on (`<limit>` without `effort` or
//! `velocity`, as every PartNet-Mobility file has). The same document then gives `urdf-rs`'s
//! `Robot` directly (`document`, checked against `urdf-rs` on every real URDF of the workplace);
//! what it leaves (URDF 1.1 and 1.2 conversions, anything serde would read its own way) goes
//! through `urdf-rs`, the parser of record, as filled-in text. Mesh file names are resolved here
//! too (relative, `./`, `../`, `package://`, `file://`) and confined to the allowed roots.
//!
//! This module does no kinematics and loads no mesh bytes: it only says what the file says.
//!
//! ## Limitations
//! - `<transmission>`, `<gazebo>`, `<collision>` and `<inertial>` are parsed by urdf-rs but not
//!   used downstream; khfarm samples visual geometry only.
//! - xacro files are not expanded.

mod document;
pub mod mesh;
pub mod object;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub use mesh::{resolve_mesh_path, MeshPathError};

/// Limits applied while reading a URDF. Every field documents its default.
#[derive(Debug, Clone)]
pub struct ReadOptions {
    /// Largest URDF file accepted, in bytes. Default: 16 MiB.
    pub max_urdf_bytes: u64,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            max_urdf_bytes: 16 << 20,
        }
    }
}

/// Why a URDF could not be read. Every variant names the file; most name the element and line.
#[derive(Debug, thiserror::Error)]
pub enum UrdfError {
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: file is {size} bytes, over the {limit}-byte limit for URDF files")]
    TooLarge { path: PathBuf, size: u64, limit: u64 },
    #[error("{path}:{line}: malformed XML: {msg}")]
    Xml { path: PathBuf, line: u32, msg: String },
    #[error("{path}:{line}: {element}: {msg}")]
    Invalid {
        path: PathBuf,
        line: u32,
        element: String,
        msg: String,
    },
    #[error("{path}: urdf-rs rejected the file: {msg}")]
    Parse { path: PathBuf, msg: String },
}

/// A parsed URDF plus what normalisation had to fill in and where each element sits in the file.
#[derive(Debug, Clone)]
pub struct UrdfModel {
    pub path: PathBuf,
    pub robot: urdf_rs::Robot,
    /// One human-readable line per default that was filled in, e.g.
    /// `joint 'joint_0' <limit>: velocity="0" (URDF default)`. Sorted.
    pub filled_defaults: Vec<String>,
    /// Line of each `<link name=...>` in the file, for error messages further down.
    pub link_lines: HashMap<String, u32>,
    /// Line of each `<joint name=...>` in the file.
    pub joint_lines: HashMap<String, u32>,
}

impl UrdfModel {
    pub fn joint_line(&self, name: &str) -> u32 {
        self.joint_lines.get(name).copied().unwrap_or(0)
    }
    pub fn link_line(&self, name: &str) -> u32 {
        self.link_lines.get(name).copied().unwrap_or(0)
    }
}

/// Reads and validates one URDF file.
pub fn read_file(path: &Path, opts: &ReadOptions) -> Result<UrdfModel, UrdfError> {
    let io = |source| UrdfError::Io {
        path: path.to_path_buf(),
        source,
    };
    let size = std::fs::metadata(path).map_err(io)?.len();
    if size > opts.max_urdf_bytes {
        return Err(UrdfError::TooLarge {
            path: path.to_path_buf(),
            size,
            limit: opts.max_urdf_bytes,
        });
    }
    let bytes = std::fs::read(path).map_err(io)?;
    let text = String::from_utf8(bytes).map_err(|e| UrdfError::Xml {
        path: path.to_path_buf(),
        line: 0,
        msg: format!("not UTF-8 text ({e})"),
    })?;
    read_str(&text, path)
}

/// Reads and validates URDF text; `path` is used for messages only.
pub fn read_str(text: &str, path: &Path) -> Result<UrdfModel, UrdfError> {
    let p = || path.to_path_buf();
    // Entity expansion ("billion laughs") and external entities live in the DTD. URDF never
    // needs one, so any DOCTYPE is refused before an XML parser sees the text.
    if let Some(pos) = find_ascii_ci(text, "<!DOCTYPE").or_else(|| find_ascii_ci(text, "<!ENTITY")) {
        return Err(UrdfError::Invalid {
            path: p(),
            line: line_of(text, pos),
            element: "<!DOCTYPE>".into(),
            msg: "DTDs and entity declarations are not allowed in URDF".into(),
        });
    }
    let doc = roxmltree::Document::parse(text).map_err(|e| UrdfError::Xml {
        path: p(),
        line: e.pos().row,
        msg: e.to_string(),
    })?;
    let root = doc.root_element();
    if root.tag_name().name() != "robot" {
        return Err(UrdfError::Invalid {
            path: p(),
            line: line_of(text, root.range().start),
            element: format!("<{}>", root.tag_name().name()),
            msg: "the document element must be <robot>".into(),
        });
    }

    let newlines: Vec<usize> = text
        .bytes()
        .enumerate()
        .filter(|(_, b)| *b == b'\n')
        .map(|(i, _)| i)
        .collect();
    let version = document::urdf_version(root);
    let line_at = |byte: usize| 1 + newlines.partition_point(|&n| n < byte) as u32;
    let mut inserts: Vec<(usize, String)> = Vec::new();
    let mut filled = Vec::new();
    let mut link_lines = HashMap::new();
    let mut joint_lines = HashMap::new();

    for node in root.descendants().filter(|n| n.is_element()) {
        let line = line_at(node.range().start);
        let tag = node.tag_name().name();
        let invalid = |msg: String| UrdfError::Invalid {
            path: p(),
            line,
            element: element_context(&node),
            msg,
        };
        match tag {
            "link" if node.parent_element() == Some(root) => {
                let name = node
                    .attribute("name")
                    .ok_or_else(|| invalid("missing attribute name".into()))?;
                if link_lines.insert(name.to_string(), line).is_some() {
                    return Err(invalid(format!("duplicate link name '{name}'")));
                }
            }
            "joint" if node.parent_element() == Some(root) => {
                let name = node
                    .attribute("name")
                    .ok_or_else(|| invalid("missing attribute name".into()))?;
                if joint_lines.insert(name.to_string(), line).is_some() {
                    return Err(invalid(format!("duplicate joint name '{name}'")));
                }
                let ty = node.attribute("type").unwrap_or("");
                let has_limit = node.children().any(|c| c.has_tag_name("limit"));
                if (ty == "revolute" || ty == "prismatic") && !has_limit {
                    return Err(invalid(format!(
                        "{ty} joint has no <limit lower upper> (required by the URDF spec)"
                    )));
                }
            }
            _ => {}
        }
        for attr in numeric_attributes(tag) {
            let Some(value) = node.attribute(*attr) else { continue };
            let count = if matches!(*attr, "xyz" | "rpy" | "scale" | "size") {
                3
            } else if *attr == "rgba" {
                4
            } else {
                1
            };
            check_numbers(value, count).map_err(|why| invalid(format!("attribute {attr}=\"{value}\" {why}")))?;
        }
        if tag == "limit" && node.parent_element().is_some_and(|j| j.has_tag_name("joint")) {
            let lower = node
                .attribute("lower")
                .map(|v| v.trim().parse::<f64>().unwrap_or(0.0))
                .unwrap_or(0.0);
            let upper = node
                .attribute("upper")
                .map(|v| v.trim().parse::<f64>().unwrap_or(0.0))
                .unwrap_or(0.0);
            let joint = node.parent_element().and_then(|j| j.attribute("name")).unwrap_or("?");
            if lower > upper {
                return Err(invalid(format!("lower={lower} is greater than upper={upper}")));
            }
            // Insert the missing required attributes right after `<limit`. (From URDF 1.2 a
            // missing one means no limit, and urdf-rs fills it in itself.)
            let mut add = String::new();
            for key in ["effort", "velocity"] {
                if node.attribute(key).is_none() && version < (1, 2) {
                    add.push_str(&format!(" {key}=\"0\""));
                    filled.push(format!("joint '{joint}' <limit>: {key}=\"0\" (URDF default)"));
                }
            }
            if !add.is_empty() {
                inserts.push((node.range().start + "<limit".len(), add));
            }
        }
    }

    // The document already parsed gives urdf-rs's `Robot` directly where its meaning is plain
    // (`document`); elsewhere the filled-in text goes through urdf-rs's serde parse.
    let robot = match document::robot_from_document(&doc) {
        Some(robot) => robot,
        None => robot_from_normalised(&splice(text, &inserts)).map_err(|e| UrdfError::Parse {
            path: p(),
            msg: one_line(&e),
        })?,
    };
    filled.sort();
    Ok(UrdfModel {
        path: p(),
        robot,
        filled_defaults: filled,
        link_lines,
        joint_lines,
    })
}

/// urdf-rs's `Robot` from text whose `<limit>`s hold their required attributes: what
/// `urdf_rs::read_from_string` gives (tested against it on every URDF of ../shared/data),
/// without its xml-rs parse-and-print where `sorted_for_serde` can sort the text itself.
fn robot_from_normalised(normalised: &str) -> Result<urdf_rs::Robot, String> {
    match sorted_for_serde(normalised) {
        Some(sorted) => serde_xml_rs::from_str::<urdf_rs::Robot>(&sorted).map_err(|e| e.to_string()),
        None => urdf_rs::read_from_string(normalised).map_err(|e| e.to_string()),
    }
}

/// `text` as urdf-rs's `sort_link_joint` hands it to serde-xml-rs (which cannot read a list whose
/// items are interleaved with other elements): the `<robot>` start tag, every `<link>` with its
/// `<visual>` and `<inertial>` children before its `<collision>` ones, then every `<joint>`,
/// then every `<material>`, each element's own text as written; comments and other elements
/// are left out, as there. None where urdf-rs's own pass must run: text that does not parse,
/// or whose meaning depends on the URDF version (a `quat_xyzw`, a URDF 1.2 robot, a limit's
/// `acceleration`, `deceleration` or `jerk`).
fn sorted_for_serde(text: &str) -> Option<String> {
    let doc = roxmltree::Document::parse(text).ok()?;
    let root = doc.root_element();
    // urdf-rs converts these by the URDF version before its serde parse (`convert_versioned`):
    // quaternions to rpy from 1.1, limits' defaults and checks from 1.2, and before 1.2 it
    // drops the limits' `acceleration`, `deceleration` and `jerk`.
    let versioned = |n: roxmltree::Node| {
        n.attribute("quat_xyzw").is_some()
            || (n.has_tag_name("limit")
                && ["acceleration", "deceleration", "jerk"]
                    .iter()
                    .any(|a| n.attribute(*a).is_some()))
    };
    if document::urdf_version(root) >= (1, 2) || doc.descendants().any(versioned) {
        return None;
    }
    let start_tag = |node: roxmltree::Node| -> &str {
        // Up to the first '>' outside a quoted attribute value.
        let tag = &text[node.range()];
        let mut quote = None;
        for (i, b) in tag.bytes().enumerate() {
            match (quote, b) {
                (None, b'"' | b'\'') => quote = Some(b),
                (Some(q), _) if b == q => quote = None,
                (None, b'>') => return &tag[..=i],
                _ => {}
            }
        }
        tag
    };
    // The end tag of the element whose start tag is `open` (its name as written, prefix kept).
    let close = |out: &mut String, open: &str| {
        let name = &open[1..open.find(|c: char| c.is_whitespace() || c == '>').unwrap_or(open.len())];
        out.push_str("</");
        out.push_str(name);
        out.push('>');
    };
    let open = start_tag(root);
    if open.ends_with("/>") {
        return None;
    }
    let mut out = String::with_capacity(text.len());
    out.push_str(open);
    let elements = |name: &'static str| root.children().filter(move |c| c.has_tag_name(name));
    for link in elements("link") {
        let open = start_tag(link);
        if open.ends_with("/>") {
            out.push_str(open);
            continue;
        }
        out.push_str(open);
        for kinds in [&["visual", "inertial"][..], &["collision"][..]] {
            for child in link.children().filter(|c| kinds.iter().any(|k| c.has_tag_name(*k))) {
                out.push_str(&text[child.range()]);
            }
        }
        close(&mut out, open);
    }
    for name in ["joint", "material"] {
        for node in elements(name) {
            out.push_str(&text[node.range()]);
        }
    }
    close(&mut out, open);
    Some(out)
}

/// The numeric attributes of each URDF element that khfarm validates.
fn numeric_attributes(tag: &str) -> &'static [&'static str] {
    match tag {
        "origin" => &["xyz", "rpy"],
        "axis" => &["xyz"],
        "limit" => &["lower", "upper", "effort", "velocity"],
        "mesh" => &["scale"],
        "box" => &["size"],
        "cylinder" | "capsule" => &["radius", "length"],
        "sphere" => &["radius"],
        "mimic" => &["multiplier", "offset"],
        "color" => &["rgba"],
        "mass" => &["value"],
        "inertia" => &["ixx", "ixy", "ixz", "iyy", "iyz", "izz"],
        _ => &[],
    }
}

fn check_numbers(value: &str, count: usize) -> Result<(), String> {
    let parts: Vec<&str> = value.split_whitespace().collect();
    if parts.len() != count {
        return Err(format!("must hold {count} number(s), found {}", parts.len()));
    }
    for part in parts {
        let x: f64 = part.parse().map_err(|_| format!("is not a number ('{part}')"))?;
        if !x.is_finite() {
            return Err(format!("is not finite ('{part}')"));
        }
    }
    Ok(())
}

/// `<limit> in <joint name="j">`, the way a person finds the element in the file.
fn element_context(node: &roxmltree::Node) -> String {
    let describe = |n: &roxmltree::Node| match n.attribute("name") {
        Some(name) => format!("<{} name=\"{}\">", n.tag_name().name(), name),
        None => format!("<{}>", n.tag_name().name()),
    };
    let mut out = describe(node);
    let mut up = node.parent_element();
    while let Some(parent) = up {
        if parent.has_tag_name("robot") {
            break;
        }
        if parent.attribute("name").is_some() && (parent.has_tag_name("joint") || parent.has_tag_name("link")) {
            out = format!("{out} in {}", describe(&parent));
            break;
        }
        up = parent.parent_element();
    }
    out
}

fn splice(text: &str, inserts: &[(usize, String)]) -> String {
    let mut out = String::with_capacity(text.len() + inserts.len() * 32);
    let mut last = 0;
    let mut sorted: Vec<&(usize, String)> = inserts.iter().collect();
    sorted.sort_by_key(|(at, _)| *at);
    for (at, add) in sorted {
        out.push_str(&text[last..*at]);
        out.push_str(add);
        last = *at;
    }
    out.push_str(&text[last..]);
    out
}

fn line_of(text: &str, byte: usize) -> u32 {
    1 + text.as_bytes()[..byte.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count() as u32
}

fn find_ascii_ci(haystack: &str, needle: &str) -> Option<usize> {
    let n = needle.len();
    haystack
        .as_bytes()
        .windows(n)
        .position(|w| w.eq_ignore_ascii_case(needle.as_bytes()))
}

pub(crate) fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Every URDF under the workplace's `../shared/data` (PartNet-Mobility objects, the corpus,
/// robots' URDFs) that parses as XML, each `<limit>`'s missing `effort` and `velocity` filled
/// in as `read_str` fills them (urdf-rs requires them); `None` when the data is absent.
#[cfg(test)]
pub(crate) fn real_urdf_texts() -> Option<Vec<(PathBuf, String)>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if !root.is_dir() {
        return None;
    }
    let mut out = Vec::new();
    let mut stack = vec![root];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()) {
            if entry.is_dir() {
                stack.push(entry);
                continue;
            }
            if entry.extension().is_none_or(|e| e != "urdf") {
                continue;
            }
            let Ok(text) = std::fs::read_to_string(&entry) else {
                continue;
            };
            let Ok(doc) = roxmltree::Document::parse(&text) else {
                continue;
            };
            let inserts: Vec<(usize, String)> = doc
                .descendants()
                .filter(|n| n.has_tag_name("limit"))
                .map(|n| {
                    let add: String = ["effort", "velocity"]
                        .iter()
                        .filter(|k| n.attribute(**k).is_none())
                        .map(|k| format!(" {k}=\"0\""))
                        .collect();
                    (n.range().start + "<limit".len(), add)
                })
                .collect();
            let filled = splice(&text, &inserts);
            out.push((entry, filled));
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Result<UrdfModel, UrdfError> {
        read_str(text, Path::new("test.urdf"))
    }

    // The sorted text gives urdf-rs's own Robot, field for field, on every URDF of the
    // workplace's real data (PartNet-Mobility objects, the corpus, robots' URDFs); the limits
    // of PartNet-Mobility files get the attributes khfarm fills in, for both.
    #[test]
    fn sorted_parse_is_urdf_rs_on_every_real_urdf() {
        let Some(urdfs) = real_urdf_texts() else {
            eprintln!("SKIP: ../shared/data is absent");
            return;
        };
        let (mut compared, mut sorted) = (0, 0);
        for (path, text) in &urdfs {
            let (ours, theirs) = (robot_from_normalised(text), urdf_rs::read_from_string(text));
            match (&ours, &theirs) {
                (Ok(a), Ok(b)) => assert_eq!(format!("{a:?}"), format!("{b:?}"), "{}", path.display()),
                (Err(_), Err(_)) => {}
                _ => panic!(
                    "{}: ours {:?}, urdf-rs {:?}",
                    path.display(),
                    ours.is_ok(),
                    theirs.is_ok()
                ),
            }
            compared += 1;
            sorted += sorted_for_serde(text).is_some() as usize;
        }
        assert!(
            compared >= 190 && sorted >= 190,
            "{compared} URDFs compared, {sorted} sorted by khfarm"
        );
    }

    // What depends on the URDF version reads as urdf-rs reads it: a limit's acceleration is
    // dropped before 1.2; from 1.2 a missing limit is infinite; a 1.1 quaternion becomes rpy.
    #[test]
    fn versioned_urdfs_read_as_urdf_rs_reads_them() {
        let robot = |version: &str, limit: &str, origin: &str| {
            format!(
                r#"<robot name="r" {version}><link name="a"/><link name="b"/><joint name="j" type="revolute">
                <origin {origin}/><parent link="a"/><child link="b"/><limit {limit}/></joint></robot>"#
            )
        };
        for text in [
            robot(
                "",
                r#"lower="-1" upper="1" effort="1" velocity="1" acceleration="5""#,
                "",
            ),
            robot(r#"version="1.2""#, r#"lower="-1" velocity="1" acceleration="5""#, ""),
            robot(
                r#"version="1.1""#,
                r#"lower="-1" upper="1" velocity="1""#,
                r#"quat_xyzw="0 0 0.7071068 0.7071068""#,
            ),
        ] {
            let ours = read(&text).unwrap().robot;
            let theirs = urdf_rs::read_from_string(&text).unwrap();
            assert_eq!(format!("{ours:?}"), format!("{theirs:?}"), "{text}");
        }
    }

    // Guards: PartNet-Mobility's `<limit lower upper/>` (no velocity) must load, and the fill is reported.
    #[test]
    fn fills_missing_velocity_and_effort() {
        let m = read(
            r#"<robot name="r"><link name="a"/><link name="b"/>
            <joint name="j" type="revolute"><parent link="a"/><child link="b"/><limit lower="-1" upper="1"/></joint></robot>"#,
        )
        .unwrap();
        assert_eq!(m.robot.joints[0].limit.upper, 1.0);
        assert_eq!(m.filled_defaults.len(), 2);
        assert!(m.filled_defaults[0].contains("effort"));
    }

    #[test]
    fn non_numeric_limit_names_line_and_element() {
        let e = read("<robot name=\"r\">\n<link name=\"a\"/><link name=\"b\"/>\n<joint name=\"j\" type=\"prismatic\"><parent link=\"a\"/><child link=\"b\"/>\n<limit lower=\"0\" upper=\"-z0.008\"/></joint></robot>")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("test.urdf:4: <limit> in <joint name=\"j\">"), "{e}");
        assert!(e.contains("upper=\"-z0.008\" is not a number"), "{e}");
    }

    #[test]
    fn nan_and_infinity_are_rejected() {
        for bad in ["nan", "inf", "-Infinity"] {
            let e = read(&format!(r#"<robot name="r"><link name="a"><visual><origin xyz="0 {bad} 0"/><geometry><box size="1 1 1"/></geometry></visual></link></robot>"#))
                .unwrap_err()
                .to_string();
            assert!(e.contains("not finite"), "{e}");
        }
    }

    #[test]
    fn entity_expansion_is_refused() {
        let e = read(r#"<?xml version="1.0"?><!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;">]><robot name="&lol2;"/>"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("DTDs and entity declarations are not allowed"), "{e}");
    }

    #[test]
    fn lower_above_upper_is_rejected() {
        let e = read(r#"<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="revolute"><parent link="a"/><child link="b"/><limit lower="1" upper="-1"/></joint></robot>"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("lower=1 is greater than upper=-1"), "{e}");
    }

    #[test]
    fn malformed_xml_gives_a_line() {
        let e = read("<robot name=\"r\">\n<link name=\"a\">\n</robot>")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("test.urdf:3: malformed XML"), "{e}");
    }

    #[test]
    fn revolute_without_limit_is_rejected() {
        let e = read(r#"<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="revolute"><parent link="a"/><child link="b"/></joint></robot>"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("revolute joint has no <limit"), "{e}");
    }
}
