//! Mesh file names as URDFs write them, resolved to files on disk and loaded.
//!
//! Every resolved path must stay inside one of the allowed roots (the input folder given on the
//! command line, plus any `--mesh-root`): a URDF cannot make khfarm read `/etc/passwd` through an
//! absolute path, `..`, or a symbolic link. Auxiliary files a mesh refers to (OBJ `mtllib`) are
//! never read: khfarm uses geometry only.

use std::path::{Component, Path, PathBuf};

/// Why a mesh could not be had.
#[derive(Debug, thiserror::Error)]
pub enum MeshPathError {
    #[error("mesh '{filename}': package '{package}' not found above {urdf_dir}")]
    PackageNotFound {
        filename: String,
        package: String,
        urdf_dir: PathBuf,
    },
    #[error(
        "mesh '{filename}' resolves to {resolved}, outside the input root(s) {roots} (use --mesh-root to allow it)"
    )]
    OutsideRoot {
        filename: String,
        resolved: PathBuf,
        roots: String,
    },
    #[error("mesh file not found: {0}")]
    NotFound(PathBuf),
    #[error("mesh file is empty: {0}")]
    Empty(PathBuf),
    #[error("mesh file is {size} bytes, over the {limit}-byte limit: {path}")]
    TooLarge { path: PathBuf, size: u64, limit: u64 },
    #[error("mesh holds no triangles: {0}")]
    NoTriangles(PathBuf),
    #[error("mesh has {count} triangles, over the limit of {limit}: {path}")]
    TooManyTriangles { path: PathBuf, count: usize, limit: usize },
    #[error("mesh has a non-finite vertex or an out-of-range index: {0}")]
    BadValues(PathBuf),
    #[error("unsupported mesh format (OBJ, STL and COLLADA .dae are supported): {0}")]
    Unsupported(PathBuf),
    #[error("cannot load mesh {path}: {msg}")]
    Load { path: PathBuf, msg: String },
}

/// Limits applied to mesh files. Every field documents its default.
#[derive(Debug, Clone)]
pub struct MeshLimits {
    /// Largest mesh file accepted, in bytes. Default: 256 MiB.
    pub max_bytes: u64,
    /// Most triangles accepted in one mesh file. Default: 5,000,000.
    pub max_triangles: usize,
}

impl Default for MeshLimits {
    fn default() -> Self {
        Self {
            max_bytes: 256 << 20,
            max_triangles: 5_000_000,
        }
    }
}

/// Vertices (in the mesh file's own frame and units) and triangles of one mesh file.
#[derive(Debug, Clone, Default)]
pub struct TriangleSoup {
    pub vertices: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

/// Canonical forms of the folders meshes were found in, kept across one object's meshes (most
/// share a folder or two): a mesh that is not itself a symbolic link is its canonical folder
/// joined with its name, which spares `canonicalize`'s readlink of every path component per
/// mesh (a third of the system calls of a clean `generate` over real objects).
#[derive(Debug, Default)]
pub struct CanonicalDirs(std::collections::HashMap<PathBuf, Option<PathBuf>>);

impl CanonicalDirs {
    /// `std::fs::canonicalize(path)`, or `path` itself when that fails (a missing file).
    #[cfg(test)]
    fn canonicalize(&mut self, path: &Path) -> PathBuf {
        self.canonicalize_file(path).0
    }

    /// `canonicalize`, and whether the path is a regular file where the one `lstat` it made
    /// already tells (the path is no symbolic link); `None` where it does not.
    fn canonicalize_file(&mut self, path: &Path) -> (PathBuf, Option<bool>) {
        let full = || (std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf()), None);
        let (Some(parent), Some(name)) = (path.parent(), path.file_name()) else {
            return full();
        };
        let dir = self
            .0
            .entry(parent.to_path_buf())
            .or_insert_with(|| std::fs::canonicalize(parent).ok());
        match (dir, std::fs::symlink_metadata(path)) {
            (Some(dir), Ok(meta)) if !meta.file_type().is_symlink() => (dir.join(name), Some(meta.is_file())),
            _ => full(),
        }
    }
}

/// Resolves a URDF `<mesh filename>` against the URDF's folder and checks it against `roots`.
/// Roots must be canonical paths.
pub fn resolve_mesh_path(filename: &str, urdf_dir: &Path, roots: &[PathBuf]) -> Result<PathBuf, MeshPathError> {
    resolve_mesh_path_in(filename, urdf_dir, roots, &mut CanonicalDirs::default())
}

/// `resolve_mesh_path` with the folders canonicalised so far.
pub fn resolve_mesh_path_in(
    filename: &str,
    urdf_dir: &Path,
    roots: &[PathBuf],
    dirs: &mut CanonicalDirs,
) -> Result<PathBuf, MeshPathError> {
    let candidate = if let Some(rest) = filename.strip_prefix("package://") {
        let (package, inner) = rest.split_once('/').unwrap_or((rest, ""));
        let mut found = None;
        for dir in urdf_dir.ancestors() {
            if dir.file_name().is_some_and(|n| n == package) {
                found = Some(dir.join(inner));
                break;
            }
            if dir.join(package).is_dir() {
                found = Some(dir.join(package).join(inner));
                break;
            }
        }
        found.ok_or_else(|| MeshPathError::PackageNotFound {
            filename: filename.into(),
            package: package.into(),
            urdf_dir: urdf_dir.into(),
        })?
    } else if let Some(rest) = filename.strip_prefix("file://") {
        PathBuf::from(rest)
    } else {
        urdf_dir.join(filename)
    };
    let lexical = normalise_lexically(&candidate);
    // Canonicalise to see through symbolic links; a missing file is reported as missing only
    // once it is known to lie inside a root, so the message never reveals files outside.
    let (resolved, is_file) = dirs.canonicalize_file(&lexical);
    if !roots.iter().any(|root| resolved.starts_with(root)) {
        return Err(MeshPathError::OutsideRoot {
            filename: filename.into(),
            resolved,
            roots: roots
                .iter()
                .map(|r| r.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
        });
    }
    if !is_file.unwrap_or_else(|| resolved.is_file()) {
        return Err(MeshPathError::NotFound(resolved));
    }
    Ok(resolved)
}

/// `a/b/../c/./d` to `a/c/d` without touching the file system.
fn normalise_lexically(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}

/// Loads one mesh file (OBJ, STL or COLLADA) into a single triangle soup. `path` is opened
/// before its size is checked, so it must be a regular file, as `resolve_mesh_path` makes sure
/// (a FIFO would block the open).
pub fn load_mesh(path: &Path, limits: &MeshLimits) -> Result<TriangleSoup, MeshPathError> {
    use std::io::Read;
    // One open and one fstat for the size check and the read.
    let mut file = std::fs::File::open(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => MeshPathError::NotFound(path.into()),
        _ => MeshPathError::Load {
            path: path.into(),
            msg: e.to_string(),
        },
    })?;
    let size = file.metadata().map_err(|_| MeshPathError::NotFound(path.into()))?.len();
    if size == 0 {
        return Err(MeshPathError::Empty(path.into()));
    }
    if size > limits.max_bytes {
        return Err(MeshPathError::TooLarge {
            path: path.into(),
            size,
            limit: limits.max_bytes,
        });
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if !matches!(ext.as_str(), "obj" | "stl" | "dae") {
        return Err(MeshPathError::Unsupported(path.into()));
    }
    let mut bytes = Vec::with_capacity(size as usize);
    // Through `Take`, the generic read to the end: `File`'s own asks the kernel for the size
    // and the position again (a statx and an lseek a file) to size a buffer already sized.
    (&mut file)
        .take(u64::MAX)
        .read_to_end(&mut bytes)
        .map_err(|e| MeshPathError::Load {
            path: path.into(),
            msg: e.to_string(),
        })?;
    let loader = mesh_loader::Loader::default();
    let main = path.to_path_buf();
    // Only the mesh itself is read; material libraries come back empty.
    let scene = loader
        .load_from_slice_with_reader(
            &bytes,
            path,
            |p: &Path| if p == main { Ok(bytes.clone()) } else { Ok(Vec::new()) },
        )
        .map_err(|e| MeshPathError::Load {
            path: path.into(),
            msg: super::one_line(&e.to_string()),
        })?;
    let mut soup = TriangleSoup::default();
    for mesh in scene.meshes {
        let base = soup.vertices.len() as u32;
        let n = mesh.vertices.len() as u32;
        if mesh.faces.iter().flatten().any(|&i| i >= n) || mesh.vertices.iter().flatten().any(|v| !v.is_finite()) {
            return Err(MeshPathError::BadValues(path.into()));
        }
        if soup.triangles.is_empty() && soup.vertices.is_empty() {
            // The first (often the only) mesh of the file: its lists as they are.
            (soup.vertices, soup.triangles) = (mesh.vertices, mesh.faces);
        } else {
            soup.triangles
                .extend(mesh.faces.iter().map(|f| [f[0] + base, f[1] + base, f[2] + base]));
            soup.vertices.extend_from_slice(&mesh.vertices);
        }
        if soup.triangles.len() > limits.max_triangles {
            return Err(MeshPathError::TooManyTriangles {
                path: path.into(),
                count: soup.triangles.len(),
                limit: limits.max_triangles,
            });
        }
    }
    if soup.triangles.is_empty() {
        return Err(MeshPathError::NoTriangles(path.into()));
    }
    Ok(soup)
}

#[cfg(test)]
mod tests {
    use super::*;

    // Against std::fs::canonicalize: plain files, a file behind a symlinked folder, a file that
    // is a symlink (out of its folder), a missing file; later paths in a folder go through the
    // folder already resolved.
    #[test]
    fn canonical_dirs_agree_with_canonicalize() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        std::fs::create_dir_all(root.join("real/meshes")).unwrap();
        std::fs::create_dir_all(root.join("elsewhere")).unwrap();
        std::fs::write(root.join("real/meshes/a.obj"), "").unwrap();
        std::fs::write(root.join("real/meshes/b.obj"), "").unwrap();
        std::fs::write(root.join("elsewhere/secret.obj"), "").unwrap();
        std::os::unix::fs::symlink(root.join("real"), root.join("alias")).unwrap();
        std::os::unix::fs::symlink(root.join("elsewhere/secret.obj"), root.join("real/meshes/c.obj")).unwrap();
        let mut dirs = CanonicalDirs::default();
        for rel in [
            "real/meshes/a.obj",
            "real/meshes/b.obj",
            "alias/meshes/a.obj",
            "alias/meshes/c.obj",
            "real/meshes/c.obj",
            "real/meshes/missing.obj",
            "nowhere/x.obj",
        ] {
            let path = root.join(rel);
            let expected = std::fs::canonicalize(&path).unwrap_or_else(|_| path.clone());
            assert_eq!(dirs.canonicalize(&path), expected, "{rel}");
        }
        assert_eq!(
            dirs.canonicalize(&root.join("real/meshes/c.obj")),
            root.canonicalize().unwrap().join("elsewhere/secret.obj")
        );
    }

    #[test]
    fn escapes_are_refused_and_package_paths_resolve() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().canonicalize().unwrap();
        let pkg = root.join("mypkg");
        std::fs::create_dir_all(pkg.join("urdf")).unwrap();
        std::fs::create_dir_all(pkg.join("meshes")).unwrap();
        std::fs::write(pkg.join("meshes/a.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
        let urdf_dir = pkg.join("urdf");
        let roots = vec![urdf_dir.clone()];
        // `../meshes` leaves the URDF's own folder: refused with only that folder as root.
        let e = resolve_mesh_path("../meshes/a.obj", &urdf_dir, &roots).unwrap_err();
        assert!(matches!(e, MeshPathError::OutsideRoot { .. }), "{e}");
        let e = resolve_mesh_path("/etc/passwd", &urdf_dir, &roots).unwrap_err();
        assert!(e.to_string().contains("outside the input root"), "{e}");
        let wide = vec![root.clone()];
        assert_eq!(
            resolve_mesh_path("../meshes/a.obj", &urdf_dir, &wide).unwrap(),
            pkg.join("meshes/a.obj")
        );
        assert_eq!(
            resolve_mesh_path("package://mypkg/meshes/a.obj", &urdf_dir, &wide).unwrap(),
            pkg.join("meshes/a.obj")
        );
        assert_eq!(
            resolve_mesh_path("./../meshes/./a.obj", &urdf_dir, &wide).unwrap(),
            pkg.join("meshes/a.obj")
        );
        let e = resolve_mesh_path("../meshes/missing.obj", &urdf_dir, &wide).unwrap_err();
        assert!(matches!(e, MeshPathError::NotFound(_)), "{e}");
        let soup = load_mesh(&pkg.join("meshes/a.obj"), &MeshLimits::default()).unwrap();
        assert_eq!(soup.triangles, vec![[0, 1, 2]]);
        std::fs::write(pkg.join("meshes/empty.obj"), "").unwrap();
        assert!(matches!(
            load_mesh(&pkg.join("meshes/empty.obj"), &MeshLimits::default()),
            Err(MeshPathError::Empty(_))
        ));
        let tight = MeshLimits {
            max_bytes: 10,
            max_triangles: 5_000_000,
        };
        assert!(matches!(
            load_mesh(&pkg.join("meshes/a.obj"), &tight),
            Err(MeshPathError::TooLarge { .. })
        ));
        let few = MeshLimits {
            max_bytes: 1 << 20,
            max_triangles: 0,
        };
        assert!(matches!(
            load_mesh(&pkg.join("meshes/a.obj"), &few),
            Err(MeshPathError::TooManyTriangles { .. })
        ));
        std::fs::write(pkg.join("meshes/x.ply"), "ply").unwrap();
        assert!(matches!(
            load_mesh(&pkg.join("meshes/x.ply"), &MeshLimits::default()),
            Err(MeshPathError::Unsupported(_))
        ));
    }
}
