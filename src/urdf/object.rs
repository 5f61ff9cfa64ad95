//! Finding objects on disk: a PartNet-Mobility object folder (`mobility.urdf`, `meta.json`), a
//! folder of them searched recursively, or a single URDF file. Each found object has a stable id
//! (its folder name, or the URDF's file stem, de-duplicated) and a category.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One object to ingest.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct ObjectSource {
    /// Stable id: PartNet-Mobility's folder name, or the URDF stem; unique within a job.
    pub id: String,
    pub urdf: PathBuf,
    /// The input root this object was found under (canonical); meshes must stay inside it.
    pub root: PathBuf,
}

/// Lists the objects under `input`, sorted by id. A folder holding `mobility.urdf` is one
/// object; otherwise folders are searched recursively for `mobility.urdf`, and failing that
/// for `*.urdf` files.
pub fn discover(input: &Path) -> std::io::Result<Vec<ObjectSource>> {
    let canonical = input.canonicalize()?;
    if canonical.is_file() {
        let root = canonical.parent().unwrap_or(Path::new("/")).to_path_buf();
        let id = object_id(&canonical);
        return Ok(vec![ObjectSource {
            id,
            urdf: canonical,
            root,
        }]);
    }
    let mut mobility = Vec::new();
    let mut plain = Vec::new();
    walk(&canonical, 0, &mut mobility, &mut plain)?;
    let found = if mobility.is_empty() { plain } else { mobility };
    let mut by_id: BTreeMap<String, Vec<PathBuf>> = BTreeMap::new();
    for urdf in found {
        by_id.entry(object_id(&urdf)).or_default().push(urdf);
    }
    let mut out = Vec::new();
    for (id, mut paths) in by_id {
        paths.sort();
        let n = paths.len();
        for (k, urdf) in paths.into_iter().enumerate() {
            let id = if n == 1 { id.clone() } else { format!("{id}~{k}") };
            out.push(ObjectSource {
                id,
                urdf,
                root: canonical.clone(),
            });
        }
    }
    Ok(out)
}

fn walk(dir: &Path, depth: usize, mobility: &mut Vec<PathBuf>, plain: &mut Vec<PathBuf>) -> std::io::Result<()> {
    if depth > 12 {
        return Ok(());
    }
    // The entry's type as the folder listing gives it (no stat per file where the file system
    // records it), without following symbolic links.
    let mut entries: Vec<(PathBuf, std::fs::FileType)> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().and_then(|e| Some((e.path(), e.file_type().ok()?))))
        .collect();
    entries.sort_by(|a, b| a.0.cmp(&b.0));
    for (path, kind) in entries {
        if kind.is_dir() {
            walk(&path, depth + 1, mobility, plain)?;
        } else if kind.is_file() {
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if name == "mobility.urdf" {
                mobility.push(path);
            } else if name.ends_with(".urdf") {
                plain.push(path);
            }
        }
    }
    Ok(())
}

/// `.../40147/mobility.urdf` -> `40147`; `.../panda/panda.urdf` -> `panda`.
fn object_id(urdf: &Path) -> String {
    let stem = urdf.file_stem().and_then(|s| s.to_str()).unwrap_or("object");
    if stem == "mobility" {
        if let Some(dir) = urdf.parent().and_then(|d| d.file_name()).and_then(|d| d.to_str()) {
            return dir.to_string();
        }
    }
    stem.to_string()
}

/// The category from `meta.json`'s `model_cat` beside the URDF, or "Unknown".
pub fn category(urdf: &Path) -> String {
    let meta = urdf.with_file_name("meta.json");
    std::fs::read_to_string(meta)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v.get("model_cat").and_then(|c| c.as_str()).map(str::to_string))
        .unwrap_or_else(|| "Unknown".into())
}
