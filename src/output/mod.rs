//! Files a person or another tool opens: depth as OpenEXR (one float channel `Z`, metres, 0
//! where invalid), part ids as 16-bit PNG, a PNG preview, and labelled clouds as binary PLY.
//! Every file is written atomically.

use std::io::Cursor;
use std::path::Path;

use anyhow::Context;

use crate::render::{Frame, FLOOR, NO_PART};
use crate::scene::LabelledCloud;
use crate::shard::write_atomic;

pub mod exr_zip;

/// How a depth EXR's scan lines are compressed (all lossless, all read by OpenEXR).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum DepthCompression {
    /// ZIP over blocks of 16 lines: the smallest files (about 0.68 MB a 640x480 view).
    #[default]
    Zip,
    /// ZIP line by line: a fifth larger.
    Zip1,
    /// Run-length: hardly smaller than raw on depth, written at almost raw speed.
    Rle,
    /// Uncompressed: 1.2 MB a view, the fastest.
    None,
}

pub fn write_depth_exr(path: &Path, frame: &Frame, compression: DepthCompression) -> anyhow::Result<()> {
    use exr::compression::Compression;
    let (w, h) = (frame.width as usize, frame.height as usize);
    let bytes = match compression {
        DepthCompression::Zip => Ok(exr_zip::encode(
            w,
            h,
            &frame.depth_m,
            exr_zip::Zip::Lines16,
            exr_zip::LEVEL,
        )),
        DepthCompression::Zip1 => Ok(exr_zip::encode(
            w,
            h,
            &frame.depth_m,
            exr_zip::Zip::Lines1,
            exr_zip::LEVEL,
        )),
        DepthCompression::Rle => exr_crate_bytes(w, h, &frame.depth_m, Compression::RLE),
        DepthCompression::None => exr_crate_bytes(w, h, &frame.depth_m, Compression::Uncompressed),
    }
    .with_context(|| format!("cannot encode {}", path.display()))?;
    write_atomic(path, &bytes).with_context(|| format!("cannot write {}", path.display()))
}

/// A depth map (row-major, `w` x `h`) as the exr crate encodes it with `compression`: blocks
/// in increasing order, written by one thread (its default encoding's unspecified block order
/// made the bytes differ from run to run).
pub fn exr_crate_bytes(
    w: usize,
    h: usize,
    depth_m: &[f32],
    compression: exr::compression::Compression,
) -> anyhow::Result<Vec<u8>> {
    use exr::prelude::*;
    let channels = SpecificChannels::build()
        .with_channel("Z")
        .with_pixel_fn(|p: Vec2<usize>| (depth_m[p.y() * w + p.x()],));
    let image = Image::from_encoded_channels(
        (w, h),
        Encoding {
            compression,
            ..Encoding::SMALL_LOSSLESS
        },
        channels,
    );
    let mut bytes = Cursor::new(Vec::new());
    image.write().non_parallel().to_buffered(&mut bytes)?;
    Ok(bytes.into_inner())
}

/// Part ids as 16-bit grey: the id itself, 65534 for the floor, 65535 for nothing.
pub fn write_part_png(path: &Path, frame: &Frame) -> anyhow::Result<()> {
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(frame.width, frame.height, frame.part.clone())
        .expect("frame size");
    png_bytes(path, image::DynamicImage::ImageLuma16(img))
}

/// Left: depth, near bright and far dark (invalid black); right: parts in distinct colours
/// (floor grey, nothing black).
pub fn write_preview_png(path: &Path, frame: &Frame) -> anyhow::Result<()> {
    let (w, h) = (frame.width, frame.height);
    let valid: Vec<f32> = frame.depth_m.iter().copied().filter(|&d| d > 0.0).collect();
    let (lo, hi) = valid
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &d| (a.min(d), b.max(d)));
    let mut img = image::RgbImage::new(2 * w, h);
    for j in 0..h {
        for i in 0..w {
            let n = (j * w + i) as usize;
            let d = frame.depth_m[n];
            let shade = if d > 0.0 {
                (255.0 * (1.0 - 0.85 * (d - lo) / (hi - lo).max(1e-6))) as u8
            } else {
                0
            };
            img.put_pixel(i, j, image::Rgb([shade, shade, shade]));
            let colour = match frame.part[n] {
                NO_PART => [0, 0, 0],
                FLOOR => [90, 90, 90],
                p if d <= 0.0 => dim(palette(p)),
                p => palette(p),
            };
            img.put_pixel(w + i, j, image::Rgb(colour));
        }
    }
    png_bytes(path, image::DynamicImage::ImageRgb8(img))
}

fn dim(c: [u8; 3]) -> [u8; 3] {
    c.map(|x| x / 3)
}

fn palette(part: u16) -> [u8; 3] {
    const COLOURS: [[u8; 3]; 10] = [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [188, 189, 34],
        [23, 190, 207],
        [255, 187, 120],
    ];
    COLOURS[part as usize % COLOURS.len()]
}

fn png_bytes(path: &Path, img: image::DynamicImage) -> anyhow::Result<()> {
    let mut bytes = Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .with_context(|| format!("cannot encode {}", path.display()))?;
    write_atomic(path, bytes.get_ref()).with_context(|| format!("cannot write {}", path.display()))
}

/// Binary little-endian PLY: x, y, z (float), part (ushort), motion (uchar).
pub fn write_ply(path: &Path, cloud: &LabelledCloud) -> anyhow::Result<()> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment khfarm labelled cloud, object frame, metres\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty ushort part\nproperty uchar motion\nend_header\n",
        cloud.points.len()
    );
    let mut bytes = header.into_bytes();
    for ((p, &part), &motion) in cloud.points.iter().zip(&cloud.part).zip(&cloud.motion) {
        for c in p {
            bytes.extend_from_slice(&c.to_le_bytes());
        }
        bytes.extend_from_slice(&part.to_le_bytes());
        bytes.push(motion);
    }
    write_atomic(path, &bytes).with_context(|| format!("cannot write {}", path.display()))
}
