//! A depth map as a single-part scan-line OpenEXR file with ZIP compression, one `FLOAT`
//! channel `Z`: the layout of the OpenEXR file-format spec ("OpenEXR File Layout"), written
//! here because the exr crate deflates at miniz_oxide's level 4, which was 43 % of a whole
//! `scan`'s CPU samples; this writer deflates with zlib-rs (through flate2) at `LEVEL`. RLE and
//! uncompressed files stay the exr crate's (`output::write_depth_exr`).
//!
//! ZIP blocks hold 16 scan lines (`ZIP_COMPRESSION`) or one (`ZIPS_COMPRESSION`). A block's
//! bytes are the lines' little-endian floats, split into the bytes at even and at odd offsets
//! (first all even, then all odd), each byte then replaced by its difference from the one
//! before plus 128 (mod 256), then zlib-deflated; a block that does not shrink is stored raw,
//! as OpenEXR's own writer does. The bytes depend on the frame alone.

use std::io::Write;

/// zlib level. `bench/depth_exr_levels.rs` on four 640x480 views of a real object: 0.5 % more
/// bytes than the exr crate's files, in 0.30x its time; level 4 (the exr crate's and OpenEXR's)
/// 0.1 % more in 0.48x, level 1 6 % more in 0.19x (README, "Performance").
pub const LEVEL: u32 = 2;

/// Lines per block and the compression attribute's value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Zip {
    /// One line a block (`ZIPS_COMPRESSION`, 2).
    Lines1,
    /// 16 lines a block (`ZIP_COMPRESSION`, 3).
    Lines16,
}

impl Zip {
    fn lines(self) -> usize {
        match self {
            Zip::Lines1 => 1,
            Zip::Lines16 => 16,
        }
    }

    fn attribute(self) -> u8 {
        match self {
            Zip::Lines1 => 2,
            Zip::Lines16 => 3,
        }
    }
}

/// The file's bytes: `depth_m` row-major, `width` x `height`, top row first.
pub fn encode(width: usize, height: usize, depth_m: &[f32], zip: Zip, level: u32) -> Vec<u8> {
    assert_eq!(depth_m.len(), width * height, "depth map size");
    assert!(width > 0 && height > 0, "empty depth map");
    let mut out = Vec::with_capacity(depth_m.len() * 2);
    out.extend_from_slice(&[0x76, 0x2f, 0x31, 0x01]);
    // Version 2, single-part scan lines, short names.
    out.extend_from_slice(&2u32.to_le_bytes());
    let mut channels = Vec::new();
    channels.extend_from_slice(b"Z\0");
    channels.extend_from_slice(&2i32.to_le_bytes()); // FLOAT
    channels.extend_from_slice(&[0, 0, 0, 0]); // pLinear, reserved
    channels.extend_from_slice(&1i32.to_le_bytes()); // x sampling
    channels.extend_from_slice(&1i32.to_le_bytes()); // y sampling
    channels.push(0);
    attribute(&mut out, "channels", "chlist", &channels);
    attribute(&mut out, "compression", "compression", &[zip.attribute()]);
    let bounds: Vec<u8> = [0i32, 0, width as i32 - 1, height as i32 - 1]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    attribute(&mut out, "dataWindow", "box2i", &bounds);
    attribute(&mut out, "displayWindow", "box2i", &bounds);
    attribute(&mut out, "lineOrder", "lineOrder", &[0]); // INCREASING_Y
    attribute(&mut out, "pixelAspectRatio", "float", &1f32.to_le_bytes());
    attribute(&mut out, "screenWindowCenter", "v2f", &[0; 8]);
    attribute(&mut out, "screenWindowWidth", "float", &1f32.to_le_bytes());
    out.push(0);

    let lines = zip.lines();
    let blocks = height.div_ceil(lines);
    let table_at = out.len();
    out.resize(table_at + 8 * blocks, 0);
    let mut raw = Vec::with_capacity(width * 4 * lines);
    let mut packed = vec![0u8; width * 4 * lines];
    for b in 0..blocks {
        let offset = out.len() as u64;
        out[table_at + 8 * b..table_at + 8 * b + 8].copy_from_slice(&offset.to_le_bytes());
        let (y0, y1) = (b * lines, ((b + 1) * lines).min(height));
        raw.clear();
        for v in &depth_m[y0 * width..y1 * width] {
            raw.extend_from_slice(&v.to_le_bytes());
        }
        let packed = &mut packed[..raw.len()];
        predict(&raw, packed);
        let mut z = flate2::write::ZlibEncoder::new(Vec::with_capacity(raw.len()), flate2::Compression::new(level));
        z.write_all(packed).expect("deflate into memory");
        let deflated = z.finish().expect("deflate into memory");
        let data: &[u8] = if deflated.len() < raw.len() { &deflated } else { &raw };
        out.extend_from_slice(&(y0 as i32).to_le_bytes());
        out.extend_from_slice(&(data.len() as i32).to_le_bytes());
        out.extend_from_slice(data);
    }
    out
}

fn attribute(out: &mut Vec<u8>, name: &str, kind: &str, value: &[u8]) {
    out.extend_from_slice(name.as_bytes());
    out.push(0);
    out.extend_from_slice(kind.as_bytes());
    out.push(0);
    out.extend_from_slice(&(value.len() as i32).to_le_bytes());
    out.extend_from_slice(value);
}

/// OpenEXR's ZIP predictor: even-offset bytes, then odd-offset ones, as differences + 128.
fn predict(raw: &[u8], packed: &mut [u8]) {
    let half = raw.len().div_ceil(2);
    let (first, second) = packed.split_at_mut(half);
    for (k, pair) in raw.chunks(2).enumerate() {
        first[k] = pair[0];
        if let Some(&odd) = pair.get(1) {
            second[k] = odd;
        }
    }
    let mut previous = packed[0];
    for p in packed.iter_mut().skip(1) {
        let value = *p;
        *p = value.wrapping_sub(previous).wrapping_add(128);
        previous = value;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A depth map like a view's: a floor ramp, a box in front, invalid (0) sky and holes.
    fn frame(width: usize, height: usize) -> Vec<f32> {
        (0..width * height)
            .map(|n| {
                let (x, y) = (n % width, n / width);
                if y < height / 4 || (x * 7 + y * 3) % 97 == 0 {
                    0.0
                } else if (width / 3..2 * width / 3).contains(&x) && y > height / 2 {
                    1.25 + 0.0001 * x as f32
                } else {
                    4.0 - 2.5 * y as f32 / height as f32
                }
            })
            .collect()
    }

    /// The exr crate (an independent reader) decodes the file to the same floats.
    fn read_back(bytes: &[u8]) -> (usize, usize, Vec<f32>, exr::compression::Compression) {
        use exr::prelude::*;
        let image = read()
            .no_deep_data()
            .largest_resolution_level()
            .all_channels()
            .first_valid_layer()
            .all_attributes()
            .from_buffered(std::io::Cursor::new(bytes))
            .unwrap();
        let layer = &image.layer_data;
        assert_eq!(layer.channel_data.list.len(), 1);
        let channel = &layer.channel_data.list[0];
        assert_eq!(channel.name, Text::from("Z"));
        let values = match &channel.sample_data {
            FlatSamples::F32(v) => v.clone(),
            other => panic!("not f32: {other:?}"),
        };
        (
            layer.size.width(),
            layer.size.height(),
            values,
            layer.encoding.compression,
        )
    }

    #[test]
    fn the_exr_crate_reads_back_every_float_and_the_compression() {
        // 480 lines (30 whole blocks) and 37 (a short last block), odd widths too.
        for (w, h) in [(640, 480), (33, 37), (1, 1)] {
            let depth = frame(w, h);
            for (zip, expected) in [
                (Zip::Lines16, exr::compression::Compression::ZIP16),
                (Zip::Lines1, exr::compression::Compression::ZIP1),
            ] {
                let bytes = encode(w, h, &depth, zip, LEVEL);
                let (rw, rh, values, compression) = read_back(&bytes);
                assert_eq!((rw, rh), (w, h));
                assert_eq!(compression, expected);
                assert!(values.iter().zip(&depth).all(|(a, b)| a.to_bits() == b.to_bits()));
                assert_eq!(
                    bytes,
                    encode(w, h, &depth, zip, LEVEL),
                    "bytes depend on the frame alone"
                );
            }
        }
    }

    #[test]
    fn zip_blocks_shrink_a_depth_map_and_noise_is_stored_raw() {
        let (w, h) = (640, 480);
        let depth = frame(w, h);
        let zip16 = encode(w, h, &depth, Zip::Lines16, LEVEL).len();
        let zip1 = encode(w, h, &depth, Zip::Lines1, LEVEL).len();
        assert!(zip16 < zip1 && zip1 < w * h * 4 / 2, "{zip16} {zip1}");
        // Random bits do not deflate: every block is stored as it is, and still reads back.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let noise: Vec<f32> = (0..64 * 32).map(|_| f32::from_bits(rng.random())).collect();
        let bytes = encode(64, 32, &noise, Zip::Lines16, LEVEL);
        let (_, _, values, _) = read_back(&bytes);
        assert!(values.iter().zip(&noise).all(|(a, b)| a.to_bits() == b.to_bits()));
        assert!(bytes.len() > 64 * 32 * 4);
    }
}
