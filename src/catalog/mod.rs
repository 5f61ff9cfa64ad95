//! The embedded default: a seeded procedural catalog of novel articulated instances, written
//! to disk as real PartNet-Mobility-style folders (`mobility.urdf`, `textured_objs/*.obj`,
//! `meta.json`) so that they are ingested through exactly the same path as real data.
//! Categories are named as PartNet-Mobility's meta.json names them; the default is the
//! method's three.
//!
//! - StorageFurniture: a body with an R x C grid of cells, each a drawer (prismatic), a door
//!   (revolute, hinged left, right, top or bottom) or open; handles are separate links fixed to
//!   their drawer or door; some doors carry a nested rotating knob. `StorageStyle::Kitchen`
//!   builds it with the corpus's proportions instead (`cabinets`: one or two large doors,
//!   shallow drawers), `Mixed` half of each.
//! - Lamp: a base, optionally a swivelling turret (continuous), 1 to 4 chained revolute arms,
//!   optionally a prismatic telescoping sleeve, and a head that rotates.
//! - Chair: a base (star with optional swivel casters, or four legs), a seat that lifts
//!   (prismatic) and swivels (continuous) either through a visible column or through an empty
//!   helper link (PartNet-Mobility's `slider+`, one rotating+translating part), a back that
//!   reclines (revolute) or is fixed, optional armrests (fixed or flip-up).
//! - Refrigerator, Oven, Microwave, Dishwasher, Safe (`appliances`) and Table, Laptop, Box,
//!   Bucket, Faucet (`household`): the PartNet-Mobility corpus's main categories, their
//!   structure matched to it (`scripts/structure_table.py`).
//!
//! Moving parts keep a few millimetres of clearance from their neighbours at rest, so the
//! interpenetration test can judge every pair that does not touch by design. Z is up, lengths
//! are metres. The generators build every object with its front facing -y; the base joint
//! then turns it -90 degrees about z (`BASE_YAW_RAD`), so that the written object faces -x as
//! PartNet-Mobility's objects do (every real drawer slides along -x; README, "Real objects").

mod appliances;
mod cabinets;
mod fronts;
mod household;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::kinematics::pose::{derive_seed, hash_str};
use crate::scene::cylinder_soup;

/// Every category the catalog builds, with the short name its object ids carry.
pub const CATEGORIES: [(&str, &str); 13] = [
    ("StorageFurniture", "storage"),
    ("Lamp", "lamp"),
    ("Chair", "chair"),
    ("Refrigerator", "fridge"),
    ("Oven", "oven"),
    ("Microwave", "microwave"),
    ("Dishwasher", "dishwasher"),
    ("Table", "table"),
    ("Laptop", "laptop"),
    ("Box", "box"),
    ("Bucket", "bucket"),
    ("Safe", "safe"),
    ("Faucet", "faucet"),
];

/// The categories a catalog has when none are asked for: the method's three (the catalog's
/// measured tables use them).
pub const DEFAULT_CATEGORIES: [&str; 3] = ["StorageFurniture", "Lamp", "Chair"];

/// Every category's name.
pub fn category_names() -> impl Iterator<Item = &'static str> {
    CATEGORIES.iter().map(|(name, _)| *name)
}

/// `all` in a category list replaced by every category, in `CATEGORIES` order (so a job
/// records the names it built).
pub fn expand_all(list: Vec<String>) -> Vec<String> {
    list.into_iter()
        .flat_map(|name| {
            if name == "all" {
                category_names().map(str::to_string).collect()
            } else {
                vec![name]
            }
        })
        .collect()
}

/// `--categories` as given: names separated by commas, `all` for every category. Unknown
/// names are an error naming them and the catalog's categories.
pub fn parse_categories(list: &[String]) -> Result<Vec<String>, String> {
    let mut out = Vec::new();
    for name in list {
        if name == "all" {
            out.extend(category_names().map(str::to_string));
        } else if category_names().any(|c| c == name) {
            out.push(name.clone());
        } else {
            return Err(format!(
                "unknown category '{name}' (the catalog has {}, or all)",
                category_names().collect::<Vec<_>>().join(", ")
            ));
        }
    }
    if out.is_empty() {
        return Err("--categories is empty".into());
    }
    Ok(out)
}

/// How the catalog builds storage furniture (`generate --storage-style`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum StorageStyle {
    /// The method's generator: a grid of cells, each a drawer, a door or open (ids
    /// `storage-N`; the measured tables of the three-category catalog use it).
    #[default]
    Method,
    /// Kitchen units with the PartNet-Mobility corpus's proportions (ids `cabinet-N`).
    Kitchen,
    /// Each storage object either, by a seeded coin per object.
    Mixed,
}

impl StorageStyle {
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// Options of the catalog. Every field documents its default.
#[derive(Debug, Clone)]
pub struct CatalogOptions {
    /// Number of objects, spread round-robin over `categories`. Default: 30.
    pub objects: usize,
    /// Seed of the catalog (the job seed). Default: 0.
    pub seed: u64,
    /// Categories to build, names of `CATEGORIES`. Default: `DEFAULT_CATEGORIES`.
    pub categories: Vec<String>,
    /// How storage furniture is built. Default: `StorageStyle::Method`.
    pub storage_style: StorageStyle,
}

impl Default for CatalogOptions {
    fn default() -> Self {
        Self {
            objects: 30,
            seed: 0,
            categories: DEFAULT_CATEGORIES.iter().map(|s| s.to_string()).collect(),
            storage_style: StorageStyle::Method,
        }
    }
}

/// What `write_catalog` wrote: its folder and exactly the object folders of this catalog
/// (the folder may hold more from an earlier, larger run with the same seed; they are not
/// part of this one).
pub struct WrittenCatalog {
    pub root: PathBuf,
    pub objects: Vec<PathBuf>,
}

/// Writes the catalog under `cache_dir/procedural/seed-S/`.
pub fn write_catalog(cache_dir: &Path, opts: &CatalogOptions) -> std::io::Result<WrittenCatalog> {
    let root = cache_dir.join("procedural").join(format!("seed-{}", opts.seed));
    std::fs::create_dir_all(&root)?;
    let mut objects = Vec::with_capacity(opts.objects);
    for i in 0..opts.objects {
        let category = opts.categories[i % opts.categories.len()].as_str();
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(opts.seed, &[hash_str("catalog"), i as u64]));
        let kitchen = category == "StorageFurniture"
            && match opts.storage_style {
                StorageStyle::Method => false,
                StorageStyle::Kitchen => true,
                StorageStyle::Mixed => {
                    ChaCha8Rng::seed_from_u64(derive_seed(opts.seed, &[hash_str("storage-style"), i as u64]))
                        .random_bool(0.5)
                }
            };
        let object = match category {
            "StorageFurniture" if kitchen => cabinets::kitchen_cabinet(&mut rng),
            "StorageFurniture" => storage(&mut rng),
            "Lamp" => lamp(&mut rng),
            "Chair" => chair(&mut rng),
            "Refrigerator" => appliances::refrigerator(&mut rng),
            "Oven" => appliances::oven(&mut rng),
            "Microwave" => appliances::microwave(&mut rng),
            "Dishwasher" => appliances::dishwasher(&mut rng),
            "Safe" => appliances::safe(&mut rng),
            "Table" => household::table(&mut rng),
            "Laptop" => household::laptop(&mut rng),
            "Box" => household::storage_box(&mut rng),
            "Bucket" => household::bucket(&mut rng),
            "Faucet" => household::faucet(&mut rng),
            other => {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::InvalidInput,
                    format!(
                        "unknown catalog category '{other}' (use {})",
                        category_names().collect::<Vec<_>>().join(", ")
                    ),
                ))
            }
        };
        // A kitchen unit has its own ids: the cache folder is shared by every style.
        let short = if kitchen {
            "cabinet"
        } else {
            CATEGORIES
                .iter()
                .find(|(name, _)| *name == category)
                .map(|(_, s)| *s)
                .unwrap()
        };
        let id = format!("{short}-{i:05}");
        object.write(&root.join(&id), &id, category)?;
        objects.push(root.join(&id));
    }
    Ok(WrittenCatalog { root, objects })
}

/// Triangles in one link's frame.
#[derive(Default, Clone)]
struct Mesh {
    vertices: Vec<[f64; 3]>,
    triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// An axis-aligned box from `lo` to `hi`.
    fn cuboid(&mut self, lo: [f64; 3], hi: [f64; 3]) -> &mut Self {
        let soup = crate::scene::box_soup([hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]]);
        let c = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, (lo[2] + hi[2]) / 2.0];
        self.append(&soup, |v| [v[0] + c[0], v[1] + c[1], v[2] + c[2]])
    }
    /// A cylinder of `radius` from `z0` to `z1` along z at (x, y).
    fn cylinder_z(&mut self, x: f64, y: f64, radius: f64, z0: f64, z1: f64) -> &mut Self {
        let soup = cylinder_soup(radius, z1 - z0, 24);
        let zc = (z0 + z1) / 2.0;
        self.append(&soup, |v| [v[0] + x, v[1] + y, v[2] + zc])
    }
    /// A cylinder along y (for knobs and wheels) of `radius` from `y0` to `y1` at (x, z).
    fn cylinder_y(&mut self, x: f64, z: f64, radius: f64, y0: f64, y1: f64) -> &mut Self {
        let soup = cylinder_soup(radius, y1 - y0, 24);
        let yc = (y0 + y1) / 2.0;
        self.append(&soup, |v| [v[0] + x, -v[2] + yc, v[1] + z])
    }
    /// A cylinder along x (for bars and hinge pins) of `radius` from `x0` to `x1` at (y, z).
    fn cylinder_x(&mut self, y: f64, z: f64, radius: f64, x0: f64, x1: f64) -> &mut Self {
        self.rod([x0, y, z], [x1, y, z], radius)
    }
    /// A closed round rod of `radius` from `p0` to `p1` (16 sides): bar handles, bails, spouts.
    fn rod(&mut self, p0: [f64; 3], p1: [f64; 3], radius: f64) -> &mut Self {
        let d = [p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]];
        let length = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let w = d.map(|c| c / length);
        // Any unit vector across the rod, then the third completing a right-handed frame.
        let helper = if w[2].abs() < 0.9 {
            [0.0, 0.0, 1.0]
        } else {
            [1.0, 0.0, 0.0]
        };
        let u = normalize(cross(helper, w));
        let v = cross(w, u);
        let mid = [(p0[0] + p1[0]) / 2.0, (p0[1] + p1[1]) / 2.0, (p0[2] + p1[2]) / 2.0];
        let soup = cylinder_soup(radius, length, 16);
        self.append(&soup, |p| {
            let mut out = mid;
            for k in 0..3 {
                out[k] += u[k] * p[0] + v[k] * p[1] + w[k] * p[2];
            }
            out
        })
    }
    /// A box from `lo` to `hi` whose four edges along `axis` are bevelled by `bevel` (an
    /// octagonal prism): bevelled grips and rounded panels.
    fn bevelled_box(&mut self, lo: [f64; 3], hi: [f64; 3], axis: usize, bevel: f64) -> &mut Self {
        let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
        let (a0, a1, b0, b1) = (lo[a], hi[a], lo[b], hi[b]);
        let e = bevel.min((a1 - a0) / 2.0).min((b1 - b0) / 2.0);
        let outline = [
            [a0 + e, b0],
            [a1 - e, b0],
            [a1, b0 + e],
            [a1, b1 - e],
            [a1 - e, b1],
            [a0 + e, b1],
            [a0, b1 - e],
            [a0, b0 + e],
        ];
        self.prism(axis, &outline, lo[axis], hi[axis])
    }
    /// A closed prism of the convex `outline` (counter-clockwise in the (axis + 1, axis + 2)
    /// plane) from `s0` to `s1` along `axis`.
    fn prism(&mut self, axis: usize, outline: &[[f64; 2]], s0: f64, s1: f64) -> &mut Self {
        let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
        let base = self.vertices.len() as u32;
        for s in [s0, s1] {
            for q in outline {
                let mut v = [0.0; 3];
                (v[axis], v[a], v[b]) = (s, q[0], q[1]);
                self.vertices.push(v);
            }
        }
        let n = outline.len() as u32;
        for i in 1..n - 1 {
            self.triangles.push([base, base + i + 1, base + i]);
            self.triangles.push([base + n, base + n + i, base + n + i + 1]);
        }
        for i in 0..n {
            let j = (i + 1) % n;
            self.triangles.push([base + i, base + j, base + n + i]);
            self.triangles.push([base + n + i, base + j, base + n + j]);
        }
        self
    }
    /// The open side wall of a frustum about the vertical line at (x, y): radius `r0` at `z0`,
    /// `r1` at `z1`, no caps (buckets, bowls).
    fn wall_z(&mut self, x: f64, y: f64, r0: f64, r1: f64, z0: f64, z1: f64) -> &mut Self {
        const SIDES: u32 = 32;
        let base = self.vertices.len() as u32;
        for i in 0..SIDES {
            let t = std::f64::consts::TAU * i as f64 / SIDES as f64;
            self.vertices.push([x + r0 * t.cos(), y + r0 * t.sin(), z0]);
            self.vertices.push([x + r1 * t.cos(), y + r1 * t.sin(), z1]);
        }
        for i in 0..SIDES {
            let (b0, t0) = (base + 2 * i, base + 2 * i + 1);
            let (b1, t1) = (base + 2 * ((i + 1) % SIDES), base + 2 * ((i + 1) % SIDES) + 1);
            self.triangles.extend([[b0, b1, t0], [t0, b1, t1]]);
        }
        self
    }
    /// A flat ring between radii `r_in` and `r_out` at height `z` about (x, y); a disc when
    /// `r_in` is 0.
    fn ring_z(&mut self, x: f64, y: f64, r_in: f64, r_out: f64, z: f64) -> &mut Self {
        const SIDES: u32 = 32;
        let base = self.vertices.len() as u32;
        for i in 0..SIDES {
            let t = std::f64::consts::TAU * i as f64 / SIDES as f64;
            self.vertices.push([x + r_in * t.cos(), y + r_in * t.sin(), z]);
            self.vertices.push([x + r_out * t.cos(), y + r_out * t.sin(), z]);
        }
        for i in 0..SIDES {
            let (i0, o0) = (base + 2 * i, base + 2 * i + 1);
            let (i1, o1) = (base + 2 * ((i + 1) % SIDES), base + 2 * ((i + 1) % SIDES) + 1);
            self.triangles.extend([[i0, o0, i1], [i1, o0, o1]]);
        }
        self
    }
    fn append(&mut self, soup: &crate::urdf::mesh::TriangleSoup, f: impl Fn([f64; 3]) -> [f64; 3]) -> &mut Self {
        let base = self.vertices.len() as u32;
        self.vertices
            .extend(soup.vertices.iter().map(|v| f([v[0] as f64, v[1] as f64, v[2] as f64])));
        self.triangles
            .extend(soup.triangles.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
        self
    }
    /// Moves every vertex by `-origin`, to express body coordinates in a link frame.
    fn relative_to(mut self, origin: [f64; 3]) -> Self {
        for v in &mut self.vertices {
            for k in 0..3 {
                v[k] -= origin[k];
            }
        }
        self
    }
    fn to_obj(&self, name: &str) -> String {
        let mut s = String::with_capacity(self.vertices.len() * 40 + self.triangles.len() * 20);
        let _ = writeln!(s, "# khfarm procedural catalog\no {name}");
        for v in &self.vertices {
            let _ = writeln!(s, "v {:.6} {:.6} {:.6}", v[0], v[1], v[2]);
        }
        for t in &self.triangles {
            let _ = writeln!(s, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
        }
        s
    }
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    a.map(|c| c / n)
}

struct LinkSpec {
    name: String,
    mesh: Option<Mesh>,
}

struct JointSpec {
    name: String,
    kind: &'static str,
    parent: String,
    child: String,
    xyz: [f64; 3],
    rpy: [f64; 3],
    axis: [f64; 3],
    limits: Option<(f64, f64)>,
}

/// The base joint's turn about z: the generators' -y fronts to PartNet-Mobility's -x. A
/// segmentation network trained on the catalog scores real cabinets at mAP 0.765 in the
/// catalog's heading and 0.208 in the corpus's (README, "Real objects"): it does not generalise
/// across headings, so the catalog is written in the real objects' one.
pub const BASE_YAW_RAD: f64 = -std::f64::consts::FRAC_PI_2;

#[derive(Default)]
struct Object {
    links: Vec<LinkSpec>,
    joints: Vec<JointSpec>,
}

impl Object {
    fn new(body: Mesh) -> Self {
        let mut o = Object::default();
        o.links.push(LinkSpec {
            name: "base".into(),
            mesh: None,
        });
        o.link("link_0", Some(body));
        o.joint(
            "fixed",
            "base",
            "link_0",
            [0.0; 3],
            [0.0, 0.0, BASE_YAW_RAD],
            [1.0, 0.0, 0.0],
            None,
        );
        o
    }
    fn link(&mut self, name: &str, mesh: Option<Mesh>) -> String {
        self.links.push(LinkSpec {
            name: name.into(),
            mesh,
        });
        name.into()
    }
    /// Adds a new link `link_N` (or `link_N_helper` when `mesh` is None) under `parent`.
    // The arguments are a URDF joint's own fields (type, parent, child mesh, origin xyz and
    // rpy, axis, limits), in the order the file writes them: a struct would only rename them.
    #[allow(clippy::too_many_arguments)]
    fn child(
        &mut self,
        kind: &'static str,
        parent: &str,
        mesh: Option<Mesh>,
        xyz: [f64; 3],
        rpy: [f64; 3],
        axis: [f64; 3],
        limits: Option<(f64, f64)>,
    ) -> String {
        let n = self.links.len() - 1;
        let name = if mesh.is_some() {
            format!("link_{n}")
        } else {
            format!("link_{n}_helper")
        };
        self.link(&name, mesh);
        self.joint(kind, parent, &name, xyz, rpy, axis, limits);
        name
    }
    /// A new link fixed to `parent` in `parent`'s frame (a handle on its door): one part
    /// with it.
    fn attach(&mut self, parent: &str, mesh: Mesh) -> String {
        let n = self.links.len() - 1;
        let name = self.link(&format!("link_{n}"), Some(mesh));
        self.joint("fixed", parent, &name, [0.0; 3], [0.0; 3], [1.0, 0.0, 0.0], None);
        name
    }
    #[allow(clippy::too_many_arguments)]
    fn joint(
        &mut self,
        kind: &'static str,
        parent: &str,
        child: &str,
        xyz: [f64; 3],
        rpy: [f64; 3],
        axis: [f64; 3],
        limits: Option<(f64, f64)>,
    ) {
        let name = format!("joint_{}", self.joints.len());
        self.joints.push(JointSpec {
            name,
            kind,
            parent: parent.into(),
            child: child.into(),
            xyz,
            rpy,
            axis,
            limits,
        });
    }

    fn write(&self, dir: &Path, id: &str, category: &str) -> std::io::Result<()> {
        std::fs::create_dir_all(dir.join("textured_objs"))?;
        let mut urdf = format!("<?xml version=\"1.0\"?>\n<robot name=\"{id}\">\n");
        for link in &self.links {
            match &link.mesh {
                None => {
                    let _ = writeln!(urdf, "  <link name=\"{}\"/>", link.name);
                }
                Some(mesh) => {
                    let file = format!("textured_objs/{}.obj", link.name);
                    crate::shard::write_atomic_unless_same(&dir.join(&file), mesh.to_obj(&link.name).as_bytes())?;
                    let _ = writeln!(
                        urdf,
                        "  <link name=\"{0}\">\n    <visual name=\"{0}\">\n      <origin xyz=\"0 0 0\"/>\n      <geometry>\n        <mesh filename=\"{1}\"/>\n      </geometry>\n    </visual>\n  </link>",
                        link.name, file
                    );
                }
            }
        }
        for j in &self.joints {
            let f = |v: [f64; 3]| format!("{:.6} {:.6} {:.6}", v[0], v[1], v[2]);
            // An angle that six decimals would round (the base's quarter turn) in full, so that
            // the written axes are exactly the turned ones.
            let angle = |a: f64| {
                if ((a * 1e6).round() / 1e6) == a {
                    format!("{a:.6}")
                } else {
                    format!("{a}")
                }
            };
            let rpy = format!("{} {} {}", angle(j.rpy[0]), angle(j.rpy[1]), angle(j.rpy[2]));
            let _ = writeln!(urdf, "  <joint name=\"{}\" type=\"{}\">", j.name, j.kind);
            let _ = writeln!(urdf, "    <origin xyz=\"{}\" rpy=\"{}\"/>", f(j.xyz), rpy);
            if j.kind != "fixed" {
                let _ = writeln!(urdf, "    <axis xyz=\"{}\"/>", f(j.axis));
            }
            let _ = writeln!(
                urdf,
                "    <parent link=\"{}\"/>\n    <child link=\"{}\"/>",
                j.parent, j.child
            );
            if let Some((lo, hi)) = j.limits {
                // PartNet-Mobility style: only lower and upper.
                let _ = writeln!(urdf, "    <limit lower=\"{lo:.6}\" upper=\"{hi:.6}\"/>");
            }
            let _ = writeln!(urdf, "  </joint>");
        }
        urdf.push_str("</robot>\n");
        crate::shard::write_atomic_unless_same(&dir.join("mobility.urdf"), urdf.as_bytes())?;
        let meta = serde_json::json!({ "model_cat": category, "anno_id": id, "source": "khfarm procedural catalog" });
        crate::shard::write_atomic_unless_same(
            &dir.join("meta.json"),
            serde_json::to_string_pretty(&meta).unwrap().as_bytes(),
        )
    }
}

const GAP: f64 = 0.004;

fn storage<R: Rng>(rng: &mut R) -> Object {
    let (w, h, d) = (
        rng.random_range(0.5..1.4),
        rng.random_range(0.45..1.6),
        rng.random_range(0.35..0.6),
    );
    let t = 0.018;
    let rows = rng.random_range(1..=4usize).min((h / 0.2) as usize).max(1);
    let cols = rng.random_range(1..=3usize).min((w / 0.3) as usize).max(1);
    let front = -d / 2.0;
    let mut body = Mesh::default();
    body.cuboid([-w / 2.0, -d / 2.0, 0.0], [-w / 2.0 + t, d / 2.0, h])
        .cuboid([w / 2.0 - t, -d / 2.0, 0.0], [w / 2.0, d / 2.0, h])
        .cuboid([-w / 2.0 + t, -d / 2.0, 0.0], [w / 2.0 - t, d / 2.0, t])
        .cuboid([-w / 2.0 + t, -d / 2.0, h - t], [w / 2.0 - t, d / 2.0, h])
        .cuboid([-w / 2.0 + t, d / 2.0 - t, t], [w / 2.0 - t, d / 2.0, h - t]);
    let cw = (w - 2.0 * t - (cols - 1) as f64 * t) / cols as f64;
    let ch = (h - 2.0 * t - (rows - 1) as f64 * t) / rows as f64;
    for c in 1..cols {
        let x = -w / 2.0 + t + c as f64 * (cw + t) - t;
        body.cuboid([x, -d / 2.0, t], [x + t, d / 2.0 - t, h - t]);
    }
    for r in 1..rows {
        let z = t + r as f64 * (ch + t) - t;
        body.cuboid([-w / 2.0 + t, -d / 2.0, z], [w / 2.0 - t, d / 2.0 - t, z + t]);
    }
    let mut o = Object::new(body);
    // Decide every cell first so that the object has at least one moving part.
    let mut kinds: Vec<u8> = (0..rows * cols)
        .map(|_| {
            if rng.random_bool(0.12) {
                0
            } else if rng.random_bool(0.5) {
                1
            } else {
                2
            }
        })
        .collect();
    if kinds.iter().all(|&k| k == 0) {
        kinds[0] = 1;
    }
    for r in 0..rows {
        for c in 0..cols {
            let (x0, z0) = (-w / 2.0 + t + c as f64 * (cw + t), t + r as f64 * (ch + t));
            let (x1, z1) = (x0 + cw, z0 + ch);
            let (xc, zc) = ((x0 + x1) / 2.0, (z0 + z1) / 2.0);
            match kinds[r * cols + c] {
                1 => {
                    // Drawer: front panel just in front of the body, tray inside the cell.
                    let tray_d = (d - 2.0 * t) * rng.random_range(0.75..0.9);
                    let tray_h = (ch - 2.0 * GAP) * rng.random_range(0.5..0.85);
                    let ft = 0.016;
                    let origin = [xc, front, zc];
                    let mut m = Mesh::default();
                    let opening = fronts::Opening { x0, x1, z0, z1 };
                    fronts::drawer_mesh(&mut m, opening, front, ft, tray_d, tray_h, 0.01);
                    let drawer = o.child(
                        "prismatic",
                        "link_0",
                        Some(m.relative_to(origin)),
                        origin,
                        [0.0; 3],
                        [0.0, -1.0, 0.0],
                        Some((0.0, tray_d * rng.random_range(0.6..0.9))),
                    );
                    let hw = (cw * rng.random_range(0.25..0.6)).min(0.3);
                    let mut hm = Mesh::default();
                    hm.cuboid(
                        [xc - hw / 2.0, front - GAP - ft - 0.025, zc - 0.008],
                        [xc + hw / 2.0, front - GAP - ft, zc + 0.008],
                    );
                    let n = o.links.len() - 1;
                    let handle = o.link(&format!("link_{n}"), Some(hm.relative_to(origin)));
                    o.joint("fixed", &drawer, &handle, [0.0; 3], [0.0; 3], [1.0, 0.0, 0.0], None);
                }
                2 => {
                    let ft = 0.016;
                    let hinge = rng.random_range(0..4u8); // left, right, bottom, top
                    let pivot_y = front - GAP;
                    let (pivot, axis, upper) = match hinge {
                        0 => ([x0 + GAP, pivot_y, zc], [0.0, 0.0, -1.0], rng.random_range(1.3..1.75)),
                        1 => ([x1 - GAP, pivot_y, zc], [0.0, 0.0, 1.0], rng.random_range(1.3..1.75)),
                        2 => ([xc, pivot_y, z0 + GAP], [1.0, 0.0, 0.0], rng.random_range(1.2..1.6)),
                        _ => ([xc, pivot_y, z1 - GAP], [-1.0, 0.0, 0.0], rng.random_range(1.2..1.6)),
                    };
                    let mut m = Mesh::default();
                    m.cuboid(
                        [x0 + GAP, front - GAP - ft, z0 + GAP],
                        [x1 - GAP, front - GAP, z1 - GAP],
                    );
                    let door = o.child(
                        "revolute",
                        "link_0",
                        Some(m.relative_to(pivot)),
                        pivot,
                        [0.0; 3],
                        axis,
                        Some((0.0, upper)),
                    );
                    // The grip sits on the edge away from the hinge.
                    let (gx, gz) = match hinge {
                        0 => (x1 - GAP - 0.04, zc),
                        1 => (x0 + GAP + 0.04, zc),
                        2 => (xc, z1 - GAP - 0.04),
                        _ => (xc, z0 + GAP + 0.04),
                    };
                    let y_face = front - GAP - ft;
                    if rng.random_bool(0.3) {
                        // A nested rotating knob (a latch) on the door: a third tree level.
                        let mut km = Mesh::default();
                        // The knob's stem sinks 4 mm into the door: in contact by design.
                        km.cylinder_y(gx, gz, 0.018, y_face - 0.025, y_face + 0.004).cuboid(
                            [gx - 0.004, y_face - 0.03, gz - 0.025],
                            [gx + 0.004, y_face - 0.024, gz + 0.025],
                        );
                        let at = [gx, y_face, gz];
                        let door_origin = pivot;
                        let rel = [at[0] - door_origin[0], at[1] - door_origin[1], at[2] - door_origin[2]];
                        o.child(
                            "revolute",
                            &door,
                            Some(km.relative_to(at)),
                            rel,
                            [0.0; 3],
                            [0.0, -1.0, 0.0],
                            Some((-LATCH_LIMIT_RAD, LATCH_LIMIT_RAD)),
                        );
                    } else {
                        let mut hm = Mesh::default();
                        let vertical = hinge < 2;
                        let l = if vertical {
                            (ch * 0.3).min(0.25)
                        } else {
                            (cw * 0.3).min(0.25)
                        };
                        if vertical {
                            hm.cuboid(
                                [gx - 0.008, y_face - 0.025, gz - l / 2.0],
                                [gx + 0.008, y_face, gz + l / 2.0],
                            );
                        } else {
                            hm.cuboid(
                                [gx - l / 2.0, y_face - 0.025, gz - 0.008],
                                [gx + l / 2.0, y_face, gz + 0.008],
                            );
                        }
                        let n = o.links.len() - 1;
                        let handle = o.link(&format!("link_{n}"), Some(hm.relative_to(pivot)));
                        o.joint("fixed", &door, &handle, [0.0; 3], [0.0; 3], [1.0, 0.0, 0.0], None);
                    }
                }
                _ => {}
            }
        }
    }
    o
}

fn lamp<R: Rng>(rng: &mut R) -> Object {
    let rb = rng.random_range(0.08..0.16);
    let hb = rng.random_range(0.02..0.045);
    let mut base = Mesh::default();
    base.cylinder_z(0.0, 0.0, rb, 0.0, hb)
        .cylinder_z(0.0, 0.0, 0.02, hb, hb + 0.03);
    let mut o = Object::new(base);
    let mut parent = "link_0".to_string();
    let mut at = [0.0, 0.0, hb + 0.03 + GAP];
    if rng.random_bool(0.5) {
        // A swivelling turret.
        let mut m = Mesh::default();
        m.cylinder_z(0.0, 0.0, 0.03, 0.0, 0.04);
        parent = o.child("continuous", &parent, Some(m), at, [0.0; 3], [0.0, 0.0, 1.0], None);
        at = [0.0, 0.0, 0.04 + GAP];
    }
    let arms = rng.random_range(1..=4usize);
    let telescope = rng.random_bool(0.4).then(|| rng.random_range(0..arms));
    let width = rng.random_range(0.018..0.03);
    for a in 0..arms {
        let len = rng.random_range(0.15..0.4);
        // Bends stay moderate so that most poses do not fold an arm into its neighbour.
        let tilt = if a == 0 {
            rng.random_range(-0.4..0.4)
        } else {
            rng.random_range(-0.9..0.9)
        };
        let mut m = Mesh::default();
        m.cuboid(
            [-width / 2.0, -width / 2.0, 0.01],
            [width / 2.0, width / 2.0, len - 0.01],
        );
        let limit = rng.random_range(0.4..0.9);
        parent = o.child(
            "revolute",
            &parent,
            Some(m),
            at,
            [0.0, tilt, 0.0],
            [0.0, 1.0, 0.0],
            Some((-limit, limit)),
        );
        at = [0.0, 0.0, len];
        if telescope == Some(a) {
            // A thinner sleeve sliding out of the arm's end; it pokes out of the arm at rest, so
            // the pair is in contact by design and only other parts can block it.
            let sl = len * rng.random_range(0.5..0.9);
            let mut s = Mesh::default();
            s.cuboid(
                [-width * 0.35, -width * 0.35, -sl + 0.02],
                [width * 0.35, width * 0.35, 0.025],
            );
            parent = o.child(
                "prismatic",
                &parent,
                Some(s),
                [0.0, 0.0, len - 0.015],
                [0.0; 3],
                [0.0, 0.0, 1.0],
                Some((0.0, sl * 0.8)),
            );
            at = [0.0, 0.0, 0.025 + GAP];
        }
    }
    // The head: a shade hanging off the last joint, rotating about y or about its own axis.
    let (hs, hh) = (rng.random_range(0.06..0.12), rng.random_range(0.06..0.14));
    let mut head = Mesh::default();
    head.cylinder_z(0.0, 0.0, 0.015, 0.01, 0.04)
        .cuboid([-hs, -hs, 0.04], [hs, hs, 0.04 + hh]);
    let (axis, limits) = if rng.random_bool(0.7) {
        ([0.0, 1.0, 0.0], (-1.2, 1.2))
    } else {
        ([0.0, 0.0, 1.0], (-3.0, 3.0))
    };
    o.child(
        "revolute",
        &parent,
        Some(head),
        at,
        [0.0, rng.random_range(-0.8..0.8), 0.0],
        axis,
        Some(limits),
    );
    o
}

/// Written into the URDF as is: `FRAC_PI_2` would change every catalog object's bytes, and
/// every measured run used this value.
#[allow(clippy::approx_constant)]
const LATCH_LIMIT_RAD: f64 = 1.5708;

fn chair<R: Rng>(rng: &mut R) -> Object {
    let seat_w = rng.random_range(0.4..0.55);
    let seat_d = rng.random_range(0.38..0.5);
    let seat_t = rng.random_range(0.04..0.08);
    let office = rng.random_bool(0.7);
    let mut base = Mesh::default();
    let mut casters = Vec::new();
    // The top of whatever carries the seat.
    let seat_z = if office {
        let legs = 5;
        let r = rng.random_range(0.25..0.33);
        let wheel = 0.025;
        let leg_z = 2.0 * wheel + 0.02;
        base.cylinder_z(0.0, 0.0, 0.045, leg_z, leg_z + 0.12);
        for k in 0..legs {
            let a = std::f64::consts::TAU * k as f64 / legs as f64;
            // Legs as boxes stepped outward (axis-aligned pieces along the direction a).
            for s in 0..6 {
                let f0 = s as f64 / 6.0;
                let (x, y) = (r * (f0 + 1.0 / 12.0) * a.cos(), r * (f0 + 1.0 / 12.0) * a.sin());
                base.cuboid([x - 0.025, y - 0.025, leg_z], [x + 0.025, y + 0.025, leg_z + 0.025]);
            }
            casters.push((r * a.cos(), r * a.sin(), leg_z));
        }
        leg_z + 0.12
    } else {
        let lh = rng.random_range(0.38..0.48);
        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
            let (x, y) = (sx * (seat_w / 2.0 - 0.03), sy * (seat_d / 2.0 - 0.03));
            base.cuboid([x - 0.02, y - 0.02, 0.0], [x + 0.02, y + 0.02, lh]);
        }
        lh
    };
    let mut o = Object::new(base);
    let with_casters = office && rng.random_bool(0.6);
    if with_casters {
        for (x, y, leg_z) in &casters {
            let mut m = Mesh::default();
            m.cylinder_z(0.0, 0.0, 0.008, -0.015, 0.0)
                .cylinder_y(0.02, -0.02 - 0.025 + 0.005, 0.025, -0.012, 0.012);
            o.child(
                "continuous",
                "link_0",
                Some(m),
                [*x, *y, leg_z - GAP],
                [0.0; 3],
                [0.0, 0.0, 1.0],
                None,
            );
        }
    }
    let mut seat = Mesh::default();
    let seat_bottom = 0.03; // the seat's own frame sits below its cushion
    seat.cuboid(
        [-seat_w / 2.0, -seat_d / 2.0, seat_bottom],
        [seat_w / 2.0, seat_d / 2.0, seat_bottom + seat_t],
    );
    let armrests = rng.random_range(0..3u8); // none, fixed, flip-up
    let arm_h = rng.random_range(0.18..0.26);
    let arm_boxes = |m: &mut Mesh, side: f64| {
        let x = side * (seat_w / 2.0 + 0.02);
        m.cuboid(
            [x - 0.02, -seat_d / 2.0 + 0.05, seat_bottom + seat_t + arm_h - 0.03],
            [x + 0.02, seat_d / 2.0 - 0.04, seat_bottom + seat_t + arm_h],
        )
        .cuboid(
            [x - 0.012, seat_d / 2.0 - 0.09, seat_bottom + 0.01],
            [x + 0.012, seat_d / 2.0 - 0.06, seat_bottom + seat_t + arm_h - 0.03],
        );
    };
    if armrests == 1 {
        arm_boxes(&mut seat, -1.0);
        arm_boxes(&mut seat, 1.0);
    }
    let seat_link = if office {
        let lift = rng.random_range(0.06..0.14);
        if rng.random_bool(0.5) {
            // A visible gas column that lifts, and a seat that swivels on it.
            let mut col = Mesh::default();
            col.cylinder_z(0.0, 0.0, 0.025, -0.1, 0.02);
            let column = o.child(
                "prismatic",
                "link_0",
                Some(col),
                [0.0, 0.0, seat_z],
                [0.0; 3],
                [0.0, 0.0, 1.0],
                Some((0.0, lift)),
            );
            o.child(
                "continuous",
                &column,
                Some(seat),
                [0.0, 0.0, 0.02 + GAP - seat_bottom],
                [0.0; 3],
                [0.0, 0.0, 1.0],
                None,
            )
        } else {
            // PartNet-Mobility's slider+: prismatic into an empty helper, continuous into the seat.
            seat.cylinder_z(0.0, 0.0, 0.025, seat_bottom - 0.12, seat_bottom);
            let helper = o.child(
                "prismatic",
                "link_0",
                None,
                [0.0, 0.0, seat_z + GAP],
                [0.0; 3],
                [0.0, 0.0, 1.0],
                Some((0.0, lift)),
            );
            o.child(
                "continuous",
                &helper,
                Some(seat),
                [0.0; 3],
                [0.0; 3],
                [0.0, 0.0, 1.0],
                None,
            )
        }
    } else {
        o.child(
            "fixed",
            "link_0",
            Some(seat),
            [0.0, 0.0, seat_z + GAP - seat_bottom],
            [0.0; 3],
            [1.0, 0.0, 0.0],
            None,
        )
    };
    if armrests == 2 {
        for side in [-1.0, 1.0] {
            let mut m = Mesh::default();
            arm_boxes(&mut m, side);
            // Hinged at the foot of its post, beside the seat, so it folds back and stays attached.
            let pivot = [side * (seat_w / 2.0 + 0.02), seat_d / 2.0 - 0.075, seat_bottom + 0.01];
            o.child(
                "revolute",
                &seat_link,
                Some(m.relative_to(pivot)),
                pivot,
                [0.0; 3],
                [-1.0, 0.0, 0.0],
                Some((0.0, 1.2)),
            );
        }
    }
    let back_h = rng.random_range(0.35..0.6);
    let mut back = Mesh::default();
    back.cuboid([-seat_w / 2.0 + 0.02, 0.0, 0.0], [seat_w / 2.0 - 0.02, 0.04, back_h]);
    let pivot = [0.0, seat_d / 2.0 + GAP, seat_bottom + seat_t + GAP];
    // A four-legged chair always reclines, so that every chair has a moving part.
    if !office || rng.random_bool(0.75) {
        o.child(
            "revolute",
            &seat_link,
            Some(back),
            pivot,
            [0.0; 3],
            [-1.0, 0.0, 0.0],
            Some((0.0, rng.random_range(0.25..0.45))),
        );
    } else {
        o.child("fixed", &seat_link, Some(back), pivot, [0.0; 3], [1.0, 0.0, 0.0], None);
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{KinematicModel, Motion};

    // The corpus's categories as the catalog builds them, against what the corpus shows
    // (scripts/structure_table.py over ../shared/data/partnet-mobility-corpus): the motion
    // types of their moving parts, how many parts, how deep the tree.
    #[test]
    fn every_category_has_the_structure_of_its_corpus_category() {
        use Motion::{Rotating as R, Translating as T};
        let tmp = tempfile::tempdir().unwrap();
        let per = 12;
        let categories: Vec<String> = category_names().map(str::to_string).collect();
        let written = write_catalog(
            tmp.path(),
            &CatalogOptions {
                objects: per * categories.len(),
                seed: 3,
                categories: categories.clone(),
                ..Default::default()
            },
        )
        .unwrap();
        // (category, motion types its objects must show, and may, parts per object, deepest
        // tree allowed)
        type Expected<'a> = (
            &'a str,
            &'a [Motion],
            &'a [Motion],
            std::ops::RangeInclusive<usize>,
            usize,
        );
        let expected: [Expected; 10] = [
            ("Refrigerator", &[R], &[T], 2..=3, 1),
            ("Oven", &[R], &[T], 2..=10, 1),
            ("Microwave", &[R, T], &[], 2..=14, 1),
            ("Dishwasher", &[R, T], &[], 2..=6, 1),
            ("Safe", &[R], &[T], 3..=7, 2),
            ("Table", &[R, T], &[], 2..=13, 2),
            ("Laptop", &[R], &[], 2..=2, 1),
            ("Box", &[R], &[], 2..=5, 2),
            ("Bucket", &[R], &[], 2..=2, 1),
            ("Faucet", &[R], &[], 2..=4, 1),
        ];
        let mut seen: std::collections::BTreeMap<String, (std::collections::BTreeSet<Motion>, Vec<usize>, usize)> =
            Default::default();
        for dir in &written.objects {
            let urdf_path = dir.join("mobility.urdf");
            let urdf = crate::urdf::read_file(&urdf_path, &Default::default()).unwrap();
            let model = KinematicModel::from_urdf(&urdf).unwrap();
            let category = crate::urdf::object::category(&urdf_path);
            let entry = seen.entry(category).or_default();
            entry.1.push(model.parts.len());
            for p in &model.parts {
                if p.parent.is_some() {
                    entry.0.insert(p.motion);
                }
                let mut depth = 0;
                let mut at = p;
                while let Some(parent) = at.parent {
                    at = &model.parts[parent.0];
                    depth += 1;
                }
                entry.2 = entry.2.max(depth);
            }
        }
        assert_eq!(seen.len(), 13, "{:?}", seen.keys());
        for (category, must, may, parts, depth) in expected {
            let (got_motions, got_parts, got_depth) = &seen[category];
            assert_eq!(got_parts.len(), per);
            assert!(
                must.iter().all(|m| got_motions.contains(m)),
                "{category}: {got_motions:?}"
            );
            assert!(
                got_motions.iter().all(|m| must.contains(m) || may.contains(m)),
                "{category}: {got_motions:?}"
            );
            assert!(got_parts.iter().all(|n| parts.contains(n)), "{category}: {got_parts:?}");
            assert!((1..=depth).contains(got_depth), "{category}: depth {got_depth}");
        }
        // Every safe's door carries its dial or lever: two levels below the body each time.
        assert!(written
            .objects
            .iter()
            .filter(|d| d.to_string_lossy().contains("/safe-"))
            .all(|d| {
                let urdf = crate::urdf::read_file(&d.join("mobility.urdf"), &Default::default()).unwrap();
                let model = KinematicModel::from_urdf(&urdf).unwrap();
                model
                    .parts
                    .iter()
                    .any(|p| p.parent.is_some_and(|q| model.parts[q.0].parent.is_some()))
            }));
        assert_eq!(parse_categories(&["all".into()]).unwrap(), categories);
        assert!(parse_categories(&["Oven".into(), "Fridge".into()])
            .unwrap_err()
            .contains("'Fridge'"));
    }

    // The catalog is written in PartNet-Mobility's heading: z up, the front facing -x, so that
    // every drawer slides along -x in the object frame at rest, as all 16 storage-furniture
    // and 52 table drawers of the corpus do (scripts/frames_table.py, README "Real objects").
    #[test]
    fn objects_face_minus_x_as_partnet_mobility_does() {
        let tmp = tempfile::tempdir().unwrap();
        let written = write_catalog(
            tmp.path(),
            &CatalogOptions {
                objects: 40,
                seed: 5,
                categories: vec!["StorageFurniture".into(), "Table".into()],
                storage_style: StorageStyle::Mixed,
            },
        )
        .unwrap();
        let mut drawers = 0;
        for dir in &written.objects {
            let urdf = crate::urdf::read_file(&dir.join("mobility.urdf"), &Default::default()).unwrap();
            let model = KinematicModel::from_urdf(&urdf).unwrap();
            let world_from_link = model.forward(&model.rest_values());
            for joint in &model.joints {
                if joint.kind != crate::kinematics::JointKind::Prismatic {
                    continue;
                }
                let world_from_joint = world_from_link[joint.parent.0] * joint.parent_from_joint;
                let axis = world_from_joint.rotation * joint.axis.into_inner();
                assert!(
                    (axis.x + 1.0).abs() < 1e-12 && axis.y.abs() < 1e-12 && axis.z.abs() < 1e-12,
                    "{}: {} slides along {axis:?}",
                    dir.display(),
                    joint.name
                );
                drawers += 1;
            }
        }
        assert!(drawers >= 20, "{drawers} drawers");
    }

    // Kitchen-style storage furniture has about the corpus's structure
    // (scripts/structure_table.py: 2.9 parts an object, 2 to 5, 81 % of moving parts
    // rotating, one level) and ingests;
    // mixed builds both styles, each under its own ids.
    #[test]
    fn kitchen_cabinets_have_the_structure_of_the_corpus_storage_furniture() {
        let tmp = tempfile::tempdir().unwrap();
        let opts = |style, objects| CatalogOptions {
            objects,
            seed: 11,
            categories: vec!["StorageFurniture".into()],
            storage_style: style,
        };
        let written = write_catalog(tmp.path(), &opts(StorageStyle::Kitchen, 60)).unwrap();
        let (mut parts, mut rotating, mut moving) = (Vec::new(), 0usize, 0usize);
        for dir in &written.objects {
            assert!(dir.file_name().unwrap().to_string_lossy().starts_with("cabinet-"));
            let urdf_path = dir.join("mobility.urdf");
            let urdf = crate::urdf::read_file(&urdf_path, &Default::default()).unwrap();
            assert_eq!(crate::urdf::object::category(&urdf_path), "StorageFurniture");
            let model = KinematicModel::from_urdf(&urdf).unwrap();
            parts.push(model.parts.len());
            for p in &model.parts {
                if let Some(parent) = p.parent {
                    assert!(
                        model.parts[parent.0].parent.is_none(),
                        "{}: a second level",
                        dir.display()
                    );
                    moving += 1;
                    rotating += usize::from(p.motion == Motion::Rotating);
                    assert!(matches!(p.motion, Motion::Rotating | Motion::Translating));
                }
            }
        }
        assert!(parts.iter().all(|n| (2..=5).contains(n)), "{parts:?}");
        let mean = parts.iter().sum::<usize>() as f64 / parts.len() as f64;
        assert!((2.4..=3.4).contains(&mean), "parts per object {mean}");
        let share = rotating as f64 / moving as f64;
        // The corpus's 81 %; the units' pull-out trays (prismatic, behind doors) take the
        // catalog to 70-76 % over 200 units, 69.6 % over these 60.
        assert!((0.68..=0.92).contains(&share), "rotating share {share}");
        let mixed = write_catalog(tmp.path(), &opts(StorageStyle::Mixed, 20)).unwrap();
        let kitchen = mixed
            .objects
            .iter()
            .filter(|d| d.file_name().unwrap().to_string_lossy().starts_with("cabinet-"))
            .count();
        assert!((4..=16).contains(&kitchen), "{kitchen} of 20 kitchen units");
        // The method's objects of a mixed catalog are the method catalog's objects of the same
        // index, byte for byte.
        let method = write_catalog(&tmp.path().join("m"), &opts(StorageStyle::Method, 20)).unwrap();
        for (a, b) in mixed.objects.iter().zip(&method.objects) {
            if a.file_name() == b.file_name() {
                assert_eq!(
                    std::fs::read(a.join("mobility.urdf")).unwrap(),
                    std::fs::read(b.join("mobility.urdf")).unwrap()
                );
            }
        }
    }

    // Every catalog object ingests through the real path, and the catalog covers all four
    // motion types and trees deeper than two levels.
    #[test]
    fn catalog_objects_ingest_and_cover_motion_types() {
        let tmp = tempfile::tempdir().unwrap();
        let root = write_catalog(
            tmp.path(),
            &CatalogOptions {
                objects: 30,
                seed: 5,
                ..Default::default()
            },
        )
        .unwrap()
        .root;
        // A smaller catalog written over it names only its own objects.
        let small = write_catalog(
            tmp.path(),
            &CatalogOptions {
                objects: 4,
                seed: 5,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(small.objects.len(), 4);
        let objects = crate::urdf::object::discover(&root).unwrap();
        assert_eq!(objects.len(), 30);
        let mut motions = std::collections::BTreeSet::new();
        let mut deep = false;
        for obj in &objects {
            let urdf = crate::urdf::read_file(&obj.urdf, &Default::default()).unwrap();
            let model = KinematicModel::from_urdf(&urdf).unwrap();
            assert!(model.parts.len() >= 2, "{}", obj.id);
            for p in &model.parts {
                motions.insert(p.motion);
                if let Some(parent) = p.parent {
                    deep |= model.parts[parent.0].parent.is_some();
                }
            }
            let cat = crate::urdf::object::category(&obj.urdf);
            assert!(DEFAULT_CATEGORIES.contains(&cat.as_str()));
        }
        assert_eq!(motions.len(), 4, "{motions:?}");
        assert!(motions.contains(&Motion::RotatingTranslating));
        assert!(deep);
    }
}
