//! Mesh loading against the parser alone: for every object under a folder, the OBJ/STL/DAE
//! files its URDF's visuals name, parsed by `mesh-loader` from bytes already in memory (the
//! parser's own cost, as its benchmark measures it), against khfarm's reading of the same files
//! (`urdf::mesh::load_mesh` of each: open, size check, read, parse, the limits' checks) and
//! khfarm's whole load stage (`scene::load_geometry`: the files, then every triangle placed in
//! its part's frame, repeated faces dropped, area tables). One thread, best of `--repeat`
//! (default 5), files warm in the page cache.
//!
//!     cargo run --release --example mesh_load -- ../shared/data/partnet-mobility [--repeat 5]
//!
//! Prints a table: MB of mesh files, triangles, ms for the parser alone, for khfarm's reading
//! of the files and for the stage, and the last two against the parser.

use std::path::PathBuf;
use std::time::Instant;

// Each bench uses part of what they share.
#[path = "common.rs"]
#[allow(dead_code)]
mod common;

use khfarm::kinematics::Geometry;
use khfarm::urdf::mesh::{load_mesh, resolve_mesh_path, MeshLimits};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let input = common::input_dir(&args, "mesh_load DIR [--repeat N]")?;
    let repeat = common::flag(&args, "--repeat", 5)?;
    let mut objects = Vec::new();
    for (source, model) in common::parsed_objects(&input)? {
        let dir = source.urdf.parent().unwrap().to_path_buf();
        let roots = vec![source.root.clone()];
        let mut files: Vec<(PathBuf, Vec<u8>)> = Vec::new();
        for link in &model.links {
            for visual in &link.visuals {
                if let Geometry::Mesh { filename, .. } = &visual.geometry {
                    let path = resolve_mesh_path(filename, &dir, &roots)?;
                    if !files.iter().any(|(p, _)| *p == path) {
                        let bytes = std::fs::read(&path)?;
                        files.push((path, bytes));
                    }
                }
            }
        }
        objects.push((source.id, model, roots, files));
    }
    println!(
        "objects: {} from {}; one thread, best of {repeat}",
        objects.len(),
        input.display()
    );
    println!(
        "| object | mesh files | MB | triangles | mesh-loader parse (ms) | khfarm load_mesh of the files (ms) | khfarm load stage (ms) | files / parse | stage / parse |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    let (mut total_parse, mut total_files, mut total_stage, mut total_mb, mut total_tris) =
        (0.0, 0.0, 0.0, 0.0, 0usize);
    for (id, model, roots, files) in &objects {
        let loader = mesh_loader::Loader::default();
        let mut parse_s = f64::MAX;
        let mut triangles = 0;
        for _ in 0..repeat {
            let clock = Instant::now();
            triangles = 0;
            for (path, bytes) in files {
                let scene = loader.load_from_slice_with_reader(bytes, path, |_: &std::path::Path| Ok(Vec::new()))?;
                triangles += scene.meshes.iter().map(|m| m.faces.len()).sum::<usize>();
            }
            parse_s = parse_s.min(clock.elapsed().as_secs_f64());
        }
        // khfarm's reading of the same files from the page cache (open, size check, read,
        // parse, the limits' checks), without placing their triangles in the parts.
        let mut files_s = f64::MAX;
        for _ in 0..repeat {
            let clock = Instant::now();
            for (path, _) in files {
                std::hint::black_box(load_mesh(path, &MeshLimits::default())?);
            }
            files_s = files_s.min(clock.elapsed().as_secs_f64());
        }
        let mut stage_s = f64::MAX;
        for _ in 0..repeat {
            let clock = Instant::now();
            let geometry = khfarm::scene::load_geometry(model, roots, &MeshLimits::default())?;
            stage_s = stage_s.min(clock.elapsed().as_secs_f64());
            std::hint::black_box(geometry);
        }
        let mb = files.iter().map(|(_, b)| b.len()).sum::<usize>() as f64 / 1e6;
        println!(
            "| {id} | {} | {mb:.2} | {triangles} | {:.1} | {:.1} | {:.1} | {:.2}x | {:.2}x |",
            files.len(),
            parse_s * 1e3,
            files_s * 1e3,
            stage_s * 1e3,
            files_s / parse_s,
            stage_s / parse_s
        );
        (total_parse, total_files, total_stage, total_mb, total_tris) = (
            total_parse + parse_s,
            total_files + files_s,
            total_stage + stage_s,
            total_mb + mb,
            total_tris + triangles,
        );
    }
    println!(
        "| all | | {total_mb:.2} | {total_tris} | {:.1} ({:.0} MB/s) | {:.1} ({:.0} MB/s) | {:.1} ({:.0} MB/s) | {:.2}x | {:.2}x |",
        total_parse * 1e3,
        total_mb / total_parse,
        total_files * 1e3,
        total_mb / total_files,
        total_stage * 1e3,
        total_mb / total_stage,
        total_files / total_parse,
        total_stage / total_parse
    );
    Ok(())
}
