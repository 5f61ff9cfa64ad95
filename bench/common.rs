//! What the Rust benches share: their arguments, and the objects of a folder parsed or loaded.

use std::path::{Path, PathBuf};

use khfarm::kinematics::KinematicModel;
use khfarm::scene::ObjectGeometry;
use khfarm::urdf::mesh::MeshLimits;
use khfarm::urdf::object::ObjectSource;

/// The folder the bench reads: its first argument (`usage` when there is none).
pub fn input_dir(args: &[String], usage: &str) -> anyhow::Result<PathBuf> {
    Ok(PathBuf::from(
        args.first().ok_or_else(|| anyhow::anyhow!("usage: {usage}"))?,
    ))
}

/// The number after `name` in `args`, or `default` when the flag is absent.
pub fn flag(args: &[String], name: &str, default: usize) -> anyhow::Result<usize> {
    Ok(match args.iter().position(|a| a == name) {
        Some(i) => args
            .get(i + 1)
            .ok_or_else(|| anyhow::anyhow!("{name} needs a number"))?
            .parse()?,
        None => default,
    })
}

/// Every object under `input` whose URDF reads and converts (the others are left out, as
/// `generate` skips them).
pub fn parsed_objects(input: &Path) -> anyhow::Result<Vec<(ObjectSource, KinematicModel)>> {
    let mut objects = Vec::new();
    for source in khfarm::urdf::object::discover(input)? {
        let Ok(urdf) = khfarm::urdf::read_file(&source.urdf, &Default::default()) else {
            continue;
        };
        let Ok(model) = KinematicModel::from_urdf(&urdf) else {
            continue;
        };
        objects.push((source, model));
    }
    Ok(objects)
}

/// Every object under `input` that parses and whose meshes load (as `generate` loads them), with
/// its id.
pub fn loaded_objects(input: &Path) -> anyhow::Result<Vec<(String, KinematicModel, ObjectGeometry)>> {
    let mut objects = Vec::new();
    for (source, model) in parsed_objects(input)? {
        let Ok(geometry) =
            khfarm::scene::load_geometry(&model, std::slice::from_ref(&source.root), &MeshLimits::default())
        else {
            continue;
        };
        objects.push((source.id, model, geometry));
    }
    Ok(objects)
}
