//! `khfarm inspect PATH [--json] [--joint NAME=VALUE]...`: the parsed model of one URDF.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context};
use serde_json::json;

use super::Outcome;
use crate::cli::InspectArgs;
use crate::kinematics::{iso_to_rows, JointValues, KinematicModel};
use crate::urdf::object::ObjectSource;

pub fn run(args: &InspectArgs) -> anyhow::Result<Outcome> {
    let (_, model, category, filled) = load(&args.path)?;
    let q = joint_values(&model, &args.joints)?;
    let world_from_link = model.forward(&q);
    if args.json {
        let links: BTreeMap<&str, [[f64; 4]; 4]> = model
            .links
            .iter()
            .zip(&world_from_link)
            .map(|(l, w)| (l.name.as_str(), iso_to_rows(w)))
            .collect();
        let joints: Vec<_> = model
            .joints
            .iter()
            .enumerate()
            .map(|(i, j)| {
                json!({
                    "name": j.name, "type": j.kind.name(),
                    "parent": model.links[j.parent.0].name, "child": model.links[j.child.0].name,
                    "axis": [j.axis.x, j.axis.y, j.axis.z],
                    "limits": if j.is_moving() { json!([j.lower, j.upper]) } else { json!(null) },
                    "value": q.0[i],
                    "mimic": j.mimic.map(|m| model.joints[m.joint.0].name.clone()),
                })
            })
            .collect();
        let parts: Vec<_> = model
            .parts
            .iter()
            .map(|p| {
                json!({
                    "id": p.id.0, "links": p.links.iter().map(|l| &model.links[l.0].name).collect::<Vec<_>>(),
                    "motion": p.motion.name(), "parent": p.parent.map(|x| x.0),
                    "joints": p.joints.iter().map(|j| &model.joints[j.0].name).collect::<Vec<_>>(),
                    "has_geometry": p.has_geometry,
                })
            })
            .collect();
        let out = json!({
            "name": model.name, "source": model.source, "category": category,
            "links": links, "joints": joints, "parts": parts, "root": model.root_part().0,
            "filled_defaults": filled,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "{} ({category}): {} links, {} joints, {} parts",
            model.name,
            model.links.len(),
            model.joints.len(),
            model.parts.len()
        );
        print_tree(&model, model.root_part().0, 0);
        for f in &filled {
            println!("  filled: {f}");
        }
    }
    Ok(Outcome::Success)
}

fn print_tree(model: &KinematicModel, part: usize, depth: usize) {
    let p = &model.parts[part];
    let joints: Vec<String> = p
        .joints
        .iter()
        .map(|j| format!("{} ({})", model.joints[j.0].name, model.joints[j.0].kind.name()))
        .collect();
    let links: Vec<&str> = p.links.iter().map(|l| model.links[l.0].name.as_str()).collect();
    println!(
        "{}part {} [{}] links: {}{}",
        "  ".repeat(depth + 1),
        p.id.0,
        p.motion.name(),
        links.join(", "),
        if joints.is_empty() {
            String::new()
        } else {
            format!(" via {}", joints.join(" -> "))
        }
    );
    for child in model.parts.iter().filter(|c| c.parent.map(|x| x.0) == Some(part)) {
        print_tree(model, child.id.0, depth + 1);
    }
}

/// Reads a URDF file or an object folder into its source, model, category and filled defaults.
pub fn load(path: &Path) -> anyhow::Result<(ObjectSource, KinematicModel, String, Vec<String>)> {
    let objects = crate::urdf::object::discover(path).with_context(|| format!("cannot read {}", path.display()))?;
    if objects.len() > 1 {
        bail!(
            "{} holds {} objects; give one URDF or object folder",
            path.display(),
            objects.len()
        );
    }
    let Some(obj) = objects.into_iter().next() else {
        bail!("no URDF found in {}", path.display())
    };
    let urdf = crate::urdf::read_file(&obj.urdf, &Default::default())?;
    let model = KinematicModel::from_urdf(&urdf)?;
    let category = crate::urdf::object::category(&obj.urdf);
    Ok((obj, model, category, urdf.filled_defaults))
}

/// Rest values with `NAME=VALUE` overrides; mimic joints follow their masters.
pub fn joint_values(model: &KinematicModel, overrides: &[(String, f64)]) -> anyhow::Result<JointValues> {
    let mut q = model.rest_values();
    for (name, value) in overrides {
        let Some(j) = model.joint_by_name(name) else {
            bail!("no joint named '{name}' in {}", model.source.display())
        };
        let joint = &model.joints[j.0];
        if let Some(m) = joint.mimic {
            bail!(
                "joint '{name}' is a mimic joint: set its master '{}' instead",
                model.joints[m.joint.0].name
            );
        }
        q.0[j.0] = *value;
    }
    model.apply_mimic(&mut q);
    Ok(q)
}
