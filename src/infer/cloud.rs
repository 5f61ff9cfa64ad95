//! Point clouds to infer from: PLY (ASCII or binary, what `khfarm scan` writes and what
//! Open3D, PCL and most scanners export) and PCD (ASCII or binary), x, y, z in metres. Parse
//! errors name the file and the element or field at fault.

use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum CloudError {
    #[error("{path}: {message}")]
    Bad { path: String, message: String },
    #[error("cannot read {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// Which way is up in the file (the networks want z up, gravity along -z).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum UpAxis {
    #[value(name = "z-up")]
    ZUp,
    /// y up (many camera and graphics conventions): turned so that +y becomes +z.
    #[value(name = "y-up")]
    YUp,
}

/// Which way the object's front faces in the file, about z once it is z up. The segmentation
/// network is trained on objects whose front faces -x, PartNet-Mobility's heading (the catalog
/// is written so): it segments real cabinets at mAP 0.792 so and at 0.015-0.440 turned away
/// (README, "Real objects").
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Front {
    #[value(name = "-x")]
    MinusX,
    #[value(name = "+x")]
    PlusX,
    #[value(name = "-y")]
    MinusY,
    #[value(name = "+y")]
    PlusY,
}

impl Front {
    /// `object_point` turned about z by the quarter turns that bring this front to -x. Exact:
    /// coordinates are only swapped and negated.
    pub fn to_minus_x(self, [x, y, z]: [f32; 3]) -> [f32; 3] {
        match self {
            Front::MinusX => [x, y, z],
            Front::PlusX => [-x, -y, z],
            Front::MinusY => [y, -x, z],
            Front::PlusY => [-y, x, z],
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Front::MinusX => "-x",
            Front::PlusX => "+x",
            Front::MinusY => "-y",
            Front::PlusY => "+y",
        }
    }
}

/// The cloud's points, z up, every one finite; at least one.
pub fn read_cloud(path: &Path, up: UpAxis) -> Result<Vec<[f32; 3]>, CloudError> {
    let bad = |message: String| CloudError::Bad {
        path: path.display().to_string(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|source| CloudError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let points = if bytes.starts_with(b"ply") {
        parse_ply(&bytes).map_err(bad)?
    } else if bytes.starts_with(b"#") || bytes.starts_with(b"VERSION") || bytes.starts_with(b"FIELDS") {
        parse_pcd(&bytes).map_err(bad)?
    } else {
        return Err(bad("neither a PLY (no 'ply' magic) nor a PCD file".into()));
    };
    if points.is_empty() {
        return Err(bad("the cloud holds no point".into()));
    }
    if let Some(i) = points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(bad(format!("point {i} is not finite ({:?})", points[i])));
    }
    Ok(match up {
        UpAxis::ZUp => points,
        UpAxis::YUp => points.into_iter().map(|[x, y, z]| [x, -z, y]).collect(),
    })
}

/// How much larger than the largest training cloud a cloud may be before `check_scale`
/// refuses it: real objects vary, a cloud in millimetres is a thousand times off.
pub const SCALE_MARGIN: f64 = 4.0;

/// The largest training cloud assumed for a run that did not record its own (trained before
/// `largest_cloud_diagonal_m` was recorded): khfarm's catalog and PartNet-Mobility's objects
/// are at most about 2.5 m across.
pub const FALLBACK_LARGEST_DIAGONAL_M: f64 = 2.5;

/// Refuses a cloud whose bounding-box diagonal is more than `SCALE_MARGIN` times the largest
/// training cloud's (`largest_trained_m`, else the fallback): the networks know parts in
/// metres, and such a cloud is in other units or is not one object.
pub fn check_scale(path: &Path, diagonal_m: f64, largest_trained_m: Option<f64>) -> Result<(), CloudError> {
    let largest_m = largest_trained_m.unwrap_or(FALLBACK_LARGEST_DIAGONAL_M);
    if diagonal_m <= SCALE_MARGIN * largest_m {
        return Ok(());
    }
    Err(CloudError::Bad {
        path: path.display().to_string(),
        message: format!(
            "the cloud is {diagonal_m:.3} m across (bounding-box diagonal), more than {SCALE_MARGIN} times the \
             largest cloud the run was trained on ({largest_m:.3} m): give x, y, z in metres (millimetres?) and one object"
        ),
    })
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn read(self, b: &[u8], big_endian: bool) -> f64 {
        macro_rules! get {
            ($t:ty, $n:expr) => {{
                let a: [u8; $n] = b[..$n].try_into().expect("sized");
                (if big_endian {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                }) as f64
            }};
        }
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => get!(i16, 2),
            Scalar::U16 => get!(u16, 2),
            Scalar::I32 => get!(i32, 4),
            Scalar::U32 => get!(u32, 4),
            Scalar::F32 => get!(f32, 4),
            Scalar::F64 => get!(f64, 8),
        }
    }
}

/// The header lines up to and with the one whose first word is `end` (PLY's `end_header`,
/// PCD's `DATA`), and the body's offset.
fn split_header<'a>(bytes: &'a [u8], end: &str) -> Result<(Vec<&'a str>, usize), String> {
    let mut lines = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let stop = bytes[at..]
            .iter()
            .position(|&b| b == b'\n')
            .map(|p| at + p)
            .unwrap_or(bytes.len());
        let line = std::str::from_utf8(&bytes[at..stop]).map_err(|_| "the header is not text".to_string())?;
        let line = line.trim_end_matches('\r');
        at = stop + 1;
        lines.push(line);
        if line.split_whitespace().next() == Some(end) {
            return Ok((lines, at.min(bytes.len())));
        }
    }
    Err(format!("no '{end}' line ends the header"))
}

/// A PLY element: name, count, and its properties (name, scalar type; `None` for a list).
type PlyElement = (String, usize, Vec<(String, Option<Scalar>)>);

fn parse_ply(bytes: &[u8]) -> Result<Vec<[f32; 3]>, String> {
    let (lines, body) = split_header(bytes, "end_header")?;
    let mut format = None;
    // (element name, count, properties as (name, scalar or None for a list))
    let mut elements: Vec<PlyElement> = Vec::new();
    for line in &lines[1..lines.len() - 1] {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", f, _] => format = Some(f.to_string()),
            ["element", name, count] => elements.push((
                name.to_string(),
                count
                    .parse()
                    .map_err(|_| format!("element {name}: count '{count}' is not a number"))?,
                Vec::new(),
            )),
            ["property", "list", _, _, name] => {
                let e = elements.last_mut().ok_or("a property comes before any element")?;
                e.2.push((name.to_string(), None));
            }
            ["property", kind, name] => {
                let e = elements.last_mut().ok_or("a property comes before any element")?;
                let s = Scalar::parse(kind)
                    .ok_or_else(|| format!("element {}: property {name} has unknown type '{kind}'", e.0))?;
                e.2.push((name.to_string(), Some(s)));
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            _ => return Err(format!("header line '{line}' is not PLY")),
        }
    }
    let format = format.ok_or("no 'format' line")?;
    let (vi, (_, count, props)) = elements
        .iter()
        .enumerate()
        .find(|(_, e)| e.0 == "vertex")
        .ok_or("no 'element vertex'")?;
    let field = |n: &str| props.iter().position(|p| p.0 == n);
    let (Some(x), Some(y), Some(z)) = (field("x"), field("y"), field("z")) else {
        return Err("element vertex lacks an x, y or z property".into());
    };
    if props.iter().any(|p| p.1.is_none()) {
        return Err("element vertex has a list property".into());
    }
    let scalars: Vec<Scalar> = props.iter().map(|p| p.1.expect("checked")).collect();
    match format.as_str() {
        "ascii" => {
            let text = std::str::from_utf8(&bytes[body..]).map_err(|_| "the ASCII body is not text")?;
            let mut rows = text.lines().filter(|l| !l.trim().is_empty());
            // Rows of the elements before the vertices.
            for (name, n, _) in &elements[..vi] {
                for _ in 0..*n {
                    rows.next()
                        .ok_or_else(|| format!("element {name}: the file ends early"))?;
                }
            }
            (0..*count)
                .map(|i| {
                    let row = rows
                        .next()
                        .ok_or_else(|| format!("element vertex: the file ends at vertex {i} of {count}"))?;
                    let v: Vec<&str> = row.split_whitespace().collect();
                    let get = |k: usize| -> Result<f32, String> {
                        v.get(k)
                            .and_then(|s| s.parse::<f64>().ok())
                            .map(|f| f as f32)
                            .ok_or_else(|| {
                                format!("element vertex: vertex {i} has no number for property {}", props[k].0)
                            })
                    };
                    Ok([get(x)?, get(y)?, get(z)?])
                })
                .collect()
        }
        "binary_little_endian" | "binary_big_endian" => {
            let big = format == "binary_big_endian";
            if elements[..vi].iter().any(|e| e.2.iter().any(|p| p.1.is_none())) {
                return Err("elements with list properties come before element vertex".into());
            }
            let skip: usize = elements[..vi]
                .iter()
                .map(|e| e.1 * e.2.iter().map(|p| p.1.expect("checked").size()).sum::<usize>())
                .sum();
            let offsets: Vec<usize> = scalars
                .iter()
                .scan(0, |o, s| {
                    let at = *o;
                    *o += s.size();
                    Some(at)
                })
                .collect();
            let stride: usize = scalars.iter().map(|s| s.size()).sum();
            let data = &bytes[body..];
            let need = skip + count * stride;
            if data.len() < need {
                return Err(format!(
                    "element vertex: {count} vertices need {need} bytes, the body holds {}",
                    data.len()
                ));
            }
            Ok((0..*count)
                .map(|i| {
                    let row = &data[skip + i * stride..];
                    [x, y, z].map(|k| scalars[k].read(&row[offsets[k]..], big) as f32)
                })
                .collect())
        }
        other => Err(format!(
            "format '{other}' is not ascii, binary_little_endian or binary_big_endian"
        )),
    }
}

fn parse_pcd(bytes: &[u8]) -> Result<Vec<[f32; 3]>, String> {
    let (lines, body) = split_header(bytes, "DATA")?;
    let mut fields: Vec<String> = Vec::new();
    let (mut sizes, mut types, mut counts): (Vec<usize>, Vec<String>, Vec<usize>) = Default::default();
    let mut points = None;
    let mut data = String::new();
    for line in &lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        let Some((key, rest)) = words.split_first() else {
            continue;
        };
        let nums = |what: &str| {
            rest.iter()
                .map(|w| w.parse::<usize>().map_err(|_| format!("{what} '{w}' is not a number")))
                .collect::<Result<Vec<_>, _>>()
        };
        match *key {
            "FIELDS" => fields = rest.iter().map(|s| s.to_string()).collect(),
            "SIZE" => sizes = nums("SIZE")?,
            "TYPE" => types = rest.iter().map(|s| s.to_string()).collect(),
            "COUNT" => counts = nums("COUNT")?,
            "POINTS" => points = Some(nums("POINTS")?.first().copied().ok_or("POINTS has no value")?),
            "DATA" => data = rest.first().unwrap_or(&"").to_string(),
            _ => {}
        }
    }
    if counts.is_empty() {
        counts = vec![1; fields.len()];
    }
    if sizes.len() != fields.len() || types.len() != fields.len() || counts.len() != fields.len() {
        return Err("FIELDS, SIZE, TYPE and COUNT differ in length".into());
    }
    let n = points.ok_or("no POINTS line")?;
    let index = |name: &str| fields.iter().position(|f| f == name);
    let (Some(x), Some(y), Some(z)) = (index("x"), index("y"), index("z")) else {
        return Err("FIELDS lacks x, y or z".into());
    };
    // Column of each field's first value (ASCII) and byte offset (binary).
    let columns: Vec<usize> = counts
        .iter()
        .scan(0, |o, c| {
            let at = *o;
            *o += c;
            Some(at)
        })
        .collect();
    let offsets: Vec<usize> = sizes
        .iter()
        .zip(&counts)
        .scan(0, |o, (s, c)| {
            let at = *o;
            *o += s * c;
            Some(at)
        })
        .collect();
    match data.as_str() {
        "ascii" => {
            let text = std::str::from_utf8(&bytes[body..]).map_err(|_| "the ASCII body is not text")?;
            let mut rows = text.lines().filter(|l| !l.trim().is_empty());
            (0..n)
                .map(|i| {
                    let row: Vec<&str> = rows
                        .next()
                        .ok_or_else(|| format!("DATA ends at point {i} of {n}"))?
                        .split_whitespace()
                        .collect();
                    let get = |k: usize| {
                        row.get(columns[k])
                            .and_then(|s| s.parse::<f64>().ok())
                            .map(|f| f as f32)
                            .ok_or_else(|| format!("point {i} has no number for field {}", fields[k]))
                    };
                    Ok([get(x)?, get(y)?, get(z)?])
                })
                .collect()
        }
        "binary" => {
            let scalar = |k: usize| -> Result<Scalar, String> {
                Ok(match (types[k].as_str(), sizes[k]) {
                    ("F", 4) => Scalar::F32,
                    ("F", 8) => Scalar::F64,
                    ("I", 1) => Scalar::I8,
                    ("I", 2) => Scalar::I16,
                    ("I", 4) => Scalar::I32,
                    ("U", 1) => Scalar::U8,
                    ("U", 2) => Scalar::U16,
                    ("U", 4) => Scalar::U32,
                    (t, s) => return Err(format!("field {} has unsupported TYPE {t} SIZE {s}", fields[k])),
                })
            };
            let (sx, sy, sz) = (scalar(x)?, scalar(y)?, scalar(z)?);
            let stride: usize = sizes.iter().zip(&counts).map(|(s, c)| s * c).sum();
            let body = &bytes[body..];
            if body.len() < n * stride {
                return Err(format!(
                    "{n} points need {} bytes, DATA holds {}",
                    n * stride,
                    body.len()
                ));
            }
            Ok((0..n)
                .map(|i| {
                    let row = &body[i * stride..];
                    [(x, sx), (y, sy), (z, sz)].map(|(k, s)| s.read(&row[offsets[k]..], false) as f32)
                })
                .collect())
        }
        other => Err(format!(
            "DATA '{other}' is not ascii or binary (binary_compressed is not read)"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(bytes: &[u8], up: UpAxis) -> Result<Vec<[f32; 3]>, String> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c");
        std::fs::write(&path, bytes).unwrap();
        read_cloud(&path, up).map_err(|e| e.to_string())
    }

    #[test]
    fn reads_what_scan_writes_and_ascii_ply() {
        let cloud = crate::scene::LabelledCloud {
            points: vec![[0.5, -1.0, 2.0], [3.0, 4.0, 5.0]],
            part: vec![1, 2],
            motion: vec![0, 1],
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fused.ply");
        crate::output::write_ply(&path, &cloud).unwrap();
        assert_eq!(read_cloud(&path, UpAxis::ZUp).unwrap(), cloud.points);
        let ascii = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty double y\nproperty double x\nproperty double z\nend_header\n1 2 3\n4 5 6\n";
        assert_eq!(
            read(ascii, UpAxis::ZUp).unwrap(),
            vec![[2.0, 1.0, 3.0], [5.0, 4.0, 6.0]]
        );
        assert_eq!(
            read(ascii, UpAxis::YUp).unwrap(),
            vec![[2.0, -3.0, 1.0], [5.0, -6.0, 4.0]]
        );
    }

    // Each front is brought to -x by a turn about z: a point on the front's side ends up on
    // -x, lengths and z are kept, and the turn is exact.
    #[test]
    fn each_front_is_turned_to_minus_x() {
        for (front, ahead) in [
            (Front::MinusX, [-1.0, 0.0]),
            (Front::PlusX, [1.0, 0.0]),
            (Front::MinusY, [0.0, -1.0]),
            (Front::PlusY, [0.0, 1.0]),
        ] {
            let p: [f32; 3] = [ahead[0] * 2.0, ahead[1] * 2.0, 0.5];
            assert_eq!(front.to_minus_x(p), [-2.0, 0.0, 0.5], "{}", front.name());
            let q = [0.3f32, -0.7, 1.1];
            let t = front.to_minus_x(q);
            assert_eq!(t[0] * t[0] + t[1] * t[1], q[0] * q[0] + q[1] * q[1]);
            assert_eq!(t[2], q[2]);
        }
    }

    #[test]
    fn reads_pcd() {
        let ascii = b"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3 0\n4 5 6 0\n";
        assert_eq!(
            read(ascii, UpAxis::ZUp).unwrap(),
            vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
        );
        let mut binary =
            b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 8\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 1\nDATA binary\n".to_vec();
        binary.extend_from_slice(&1.5f32.to_le_bytes());
        binary.extend_from_slice(&2.5f32.to_le_bytes());
        binary.extend_from_slice(&(-3.0f64).to_le_bytes());
        assert_eq!(read(&binary, UpAxis::ZUp).unwrap(), vec![[1.5, 2.5, -3.0]]);
    }

    #[test]
    fn bad_clouds_say_what_is_wrong() {
        let no_z = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n";
        assert!(
            read(no_z, UpAxis::ZUp).unwrap_err().contains("lacks an x, y or z"),
            "{:?}",
            read(no_z, UpAxis::ZUp)
        );
        let empty = b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
        assert!(read(empty, UpAxis::ZUp).unwrap_err().contains("no point"));
        let nan = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\nnan 1 1\n";
        assert!(read(nan, UpAxis::ZUp).unwrap_err().contains("point 1 is not finite"));
        let short = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n\0\0\0\0";
        assert!(read(short, UpAxis::ZUp).unwrap_err().contains("need 36 bytes"));
        assert!(read(b"solid stl\n", UpAxis::ZUp).unwrap_err().contains("neither a PLY"));
    }

    #[test]
    fn clouds_far_beyond_the_training_scale_are_refused_with_their_size() {
        let path = Path::new("scan.ply");
        assert!(check_scale(path, 2.0, Some(1.5)).is_ok());
        assert!(check_scale(path, 6.0, Some(1.5)).is_ok());
        let err = check_scale(path, 1800.0, Some(1.5)).unwrap_err().to_string();
        assert!(err.starts_with("scan.ply: the cloud is 1800.000 m across"), "{err}");
        assert!(err.contains("(1.500 m)") && !err.contains('\n'), "{err}");
        // A run without the record: the fallback bound.
        assert!(check_scale(path, 9.9, None).is_ok());
        assert!(check_scale(path, 10.1, None).is_err());
    }
}
