//! Surface sampling alone (`scene::sample_surface`, the clean path's per-sample cost): every
//! object under a folder loaded once, then `--samples` clouds of `--points` points drawn from
//! each at its rest pose, each cloud from its own fixed seed (object and cloud index; not
//! `generate`'s seeds, so the digest compares builds, not datasets). One thread; the best of `--repeat`
//! passes over the objects. Prints ns per point and a digest of every point drawn, so that two
//! builds can be checked to draw the same clouds.
//!
//!     cargo run --release --example surface_sampling -- ../shared/data/partnet-mobility
//!         [--points 10000] [--samples 18] [--repeat 5]

use std::time::Instant;

// Each bench uses part of what they share.
#[path = "common.rs"]
#[allow(dead_code)]
mod common;

use khfarm::kinematics::Motion;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let input = common::input_dir(&args, "surface_sampling DIR [--points N] [--samples N] [--repeat N]")?;
    let points = common::flag(&args, "--points", 10_000)?;
    let samples = common::flag(&args, "--samples", 18)?;
    let repeat = common::flag(&args, "--repeat", 5)?;
    let mut objects = Vec::new();
    for (id, model, geometry) in common::loaded_objects(&input)? {
        let world_from_part = model.part_poses(&model.forward(&model.rest_values()));
        let motions = vec![Motion::Static; model.parts.len()];
        objects.push((id, geometry, world_from_part, motions));
    }
    let triangles: usize = objects.iter().map(|o| o.1.triangles.len()).sum();
    println!(
        "objects: {} from {} ({triangles} triangles); {samples} clouds of {points} points each; one thread, best of {repeat}",
        objects.len(),
        input.display()
    );
    let mut best = f64::MAX;
    let mut digest = String::new();
    for _ in 0..repeat {
        let mut sha = Sha256::new();
        let mut elapsed = 0.0;
        for (k, (_, geometry, world_from_part, motions)) in objects.iter().enumerate() {
            for s in 0..samples {
                let mut rng = ChaCha8Rng::seed_from_u64((k * 1000 + s) as u64);
                let clock = Instant::now();
                let (cloud, _) =
                    khfarm::scene::sample_surface(geometry, world_from_part, motions, points, 50, &mut rng);
                elapsed += clock.elapsed().as_secs_f64();
                for p in &cloud.points {
                    sha.update(point_bytes(p));
                }
                sha.update(cloud.part.iter().flat_map(|p| p.to_le_bytes()).collect::<Vec<u8>>());
            }
        }
        best = best.min(elapsed);
        digest = khfarm::shard::hex(&sha.finalize());
    }
    let total = (objects.len() * samples * points) as f64;
    println!(
        "| sampling s | ns per point | digest |\n|---:|---:|---|\n| {best:.4} | {:.1} | {} |",
        best / total * 1e9,
        &digest[..16]
    );
    Ok(())
}

fn point_bytes(p: &[f32; 3]) -> [u8; 12] {
    let mut out = [0u8; 12];
    for (k, v) in p.iter().enumerate() {
        out[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
    }
    out
}
