//! The zlib level of depth EXRs (`output::exr_zip::LEVEL`): each given EXR's depth (what `khfarm
//! scan --depth-compression none` writes) encoded as a ZIP-16 EXR at levels 1 to 6 by khfarm's
//! writer (zlib-rs), and by the exr crate's (miniz_oxide, level 4), best of 5 encodes each, one
//! thread.
//!
//!     cargo run --release --example depth_exr_levels -- SCAN_DIR/view_*_depth.exr
//!
//! Prints a table: encoder, total bytes, ms per view, both against the exr crate.

use std::time::Instant;

use exr::prelude::*;

fn best_of_5(mut encode: impl FnMut() -> usize) -> (usize, f64) {
    let mut best = f64::INFINITY;
    let mut bytes = 0;
    for _ in 0..5 {
        let clock = Instant::now();
        bytes = encode();
        best = best.min(clock.elapsed().as_secs_f64());
    }
    (bytes, best)
}

fn main() -> anyhow::Result<()> {
    let paths: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(!paths.is_empty(), "usage: depth_exr_levels VIEW_depth.exr...");
    let mut frames = Vec::new();
    for path in &paths {
        let image = read_first_flat_layer_from_file(path)?;
        let layer = &image.layer_data;
        let (w, h) = (layer.size.width(), layer.size.height());
        let FlatSamples::F32(depth) = &layer.channel_data.list[0].sample_data else {
            anyhow::bail!("{path}: channel is not f32");
        };
        frames.push((w, h, depth.clone()));
    }
    let mut rows = Vec::new();
    let (mut bytes, mut secs) = (0, 0.0);
    for (w, h, depth) in &frames {
        let (b, s) = best_of_5(|| {
            khfarm::output::exr_crate_bytes(*w, *h, depth, exr::compression::Compression::ZIP16)
                .expect("encode")
                .len()
        });
        bytes += b;
        secs += s;
    }
    let reference = (bytes, secs);
    rows.push(("exr crate (miniz_oxide 4)".to_string(), bytes, secs));
    for level in 1..=6 {
        let (mut bytes, mut secs) = (0, 0.0);
        for (w, h, depth) in &frames {
            let (b, s) = best_of_5(|| {
                khfarm::output::exr_zip::encode(*w, *h, depth, khfarm::output::exr_zip::Zip::Lines16, level).len()
            });
            bytes += b;
            secs += s;
        }
        rows.push((format!("khfarm exr_zip, zlib-rs level {level}"), bytes, secs));
    }
    println!(
        "| encoder ({} views) | bytes | vs exr crate | ms per view | vs exr crate |",
        frames.len()
    );
    println!("|---|---:|---:|---:|---:|");
    for (name, bytes, secs) in rows {
        println!(
            "| {name} | {bytes} | {:.4}x | {:.1} | {:.2}x |",
            bytes as f64 / reference.0 as f64,
            1e3 * secs / frames.len() as f64,
            secs / reference.1
        );
    }
    Ok(())
}
