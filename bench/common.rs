//! What the Rust benches share: their flags, and the objects of a folder parsed.

use std::path::Path;

use khfarm::kinematics::KinematicModel;
use khfarm::urdf::object::ObjectSource;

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
