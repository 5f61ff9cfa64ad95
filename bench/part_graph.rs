//! The part graph alone (`dataset::graph::proximity_pairs` then `connect_components`, the clean
//! path's per-sample graph cost): every object under a folder loaded once, `--samples` clouds of
//! `--points` points drawn from each at poses drawn within its joint limits (fixed per-object,
//! per-cloud seeds, so the digest compares builds, not datasets), the threshold as `generate`
//! sets it (`dataset::graph_threshold_m`: generate's default `--graph-threshold` of the rest diagonal, never below twice the mean
//! point spacing). One thread; the best of `--repeat` passes over the clouds. Prints us per
//! cloud and a digest of every graph, so that two builds can be checked to give the same pairs.
//!
//!     cargo run --release --example part_graph -- ../shared/data/partnet-mobility
//!         [--points 10000] [--samples 18] [--repeat 5]

use std::time::Instant;

// Each bench uses part of what they share.
#[path = "common.rs"]
#[allow(dead_code)]
mod common;

use khfarm::dataset::graph::{connect_components, proximity_pairs};
use khfarm::dataset::graph_threshold_m;
use khfarm::kinematics::pose::sample_joint_values;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let input = common::input_dir(&args, "part_graph DIR [--points N] [--samples N] [--repeat N]")?;
    let points = common::flag(&args, "--points", 10_000)?;
    let samples = common::flag(&args, "--samples", 18)?;
    let repeat = common::flag(&args, "--repeat", 5)?;
    let opts = khfarm::dataset::SampleOptions {
        points,
        ..Default::default()
    };
    let mut clouds = Vec::new();
    for (k, (_, model, geometry)) in common::loaded_objects(&input)?.into_iter().enumerate() {
        let threshold_m = graph_threshold_m(&geometry, &opts);
        let motions: Vec<_> = model.parts.iter().map(|p| p.motion).collect();
        for s in 0..samples {
            let mut rng = ChaCha8Rng::seed_from_u64((k * 1000 + s) as u64);
            // Drawn as generate draws them (interpenetration is not tested here: the graph's
            // cost does not depend on it).
            let q = sample_joint_values(&model, &mut rng);
            let world_from_part = model.part_poses(&model.forward(&q));
            let (cloud, _) = khfarm::scene::sample_surface(&geometry, &world_from_part, &motions, points, 50, &mut rng);
            clouds.push((cloud, model.parts.len(), threshold_m));
        }
    }
    println!(
        "clouds: {} of {points} points from {}; one thread, best of {repeat}",
        clouds.len(),
        input.display()
    );
    let mut best = f64::MAX;
    let mut digest = String::new();
    let mut edges = 0;
    for _ in 0..repeat {
        let mut sha = Sha256::new();
        let mut elapsed = 0.0;
        edges = 0;
        for (cloud, parts, threshold_m) in &clouds {
            let clock = Instant::now();
            let pairs = connect_components(cloud, *parts, &proximity_pairs(cloud, *parts, *threshold_m));
            elapsed += clock.elapsed().as_secs_f64();
            edges += pairs.len();
            for (a, b) in pairs {
                sha.update(a.to_le_bytes());
                sha.update(b.to_le_bytes());
            }
            sha.update(b"|");
        }
        best = best.min(elapsed);
        digest = khfarm::shard::hex(&sha.finalize());
    }
    println!(
        "| graph s | us per cloud | edges | digest |\n|---:|---:|---:|---|\n| {best:.4} | {:.1} | {edges} | {} |",
        best / clouds.len() as f64 * 1e6,
        &digest[..16]
    );
    Ok(())
}
