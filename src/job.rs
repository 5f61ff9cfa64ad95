//! Generation job specs (`jobs/*.toml`) and their resolution with command-line flags into one
//! `GenerateConfig`: flags override the job file, which overrides the defaults below.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use serde::{Deserialize, Serialize};

use crate::cli::GenerateArgs;

/// A job file. Every key is optional; unknown keys are an error (a typo must not be ignored).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobSpec {
    /// Free text naming the job.
    pub name: Option<String>,
    pub input: Option<Vec<PathBuf>>,
    pub out: Option<PathBuf>,
    pub categories: Option<Vec<String>>,
    pub storage_style: Option<crate::catalog::StorageStyle>,
    pub objects: Option<usize>,
    pub poses: Option<usize>,
    pub points: Option<usize>,
    pub seed: Option<u64>,
    pub test_fraction: Option<f64>,
    pub shard_samples: Option<usize>,
    pub graph_threshold: Option<f64>,
    pub penetration_tolerance: Option<f64>,
    pub max_draws: Option<usize>,
    pub min_part_points: Option<usize>,
    pub noisy: Option<bool>,
    pub save_depth: Option<bool>,
    pub views: Option<usize>,
    /// Rig camera distance range to the object's centre, m: [min, max].
    pub distance_m: Option<[f64; 2]>,
    /// Rig camera elevation range, degrees: [min, max].
    pub elevation_deg: Option<[f64; 2]>,
    pub renderer: Option<crate::render::RendererKind>,
    pub sensor: Option<crate::sensor::SensorKind>,
    pub compression: Option<crate::shard::ShardCompression>,
    pub zstd_level: Option<i32>,
    pub mesh_root: Option<Vec<PathBuf>>,
    pub cache: Option<PathBuf>,
}

impl JobSpec {
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read job file {}", path.display()))?;
        toml::from_str(&text).with_context(|| format!("invalid job file {}", path.display()))
    }
}

/// The resolved configuration of a `generate` run. It is written into the manifest, so it holds
/// nothing that may differ between runs that must give the same bytes (no thread count, no
/// absolute paths that were not given).
#[derive(Debug, Clone, Serialize)]
pub struct GenerateConfig {
    pub name: String,
    /// Inputs as given; empty means the embedded catalog.
    pub input: Vec<PathBuf>,
    /// The output folder: the dataset itself, or the staging folder of `remote`.
    #[serde(skip)]
    pub out: PathBuf,
    /// `--out` was an object-storage URL: where the staged units are uploaded.
    #[serde(skip)]
    pub remote: Option<crate::store::RemoteUrl>,
    /// The catalog's categories (unused with inputs, where they stay the default).
    pub categories: Vec<String>,
    /// With inputs, `--categories`: only the objects whose `meta.json` `model_cat` is one of
    /// these. Recorded only when given, so earlier manifests are what they were.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub input_categories: Option<Vec<String>>,
    /// Recorded only when not the default, so earlier manifests are what they were.
    #[serde(skip_serializing_if = "crate::catalog::StorageStyle::is_default")]
    pub storage_style: crate::catalog::StorageStyle,
    pub objects: Option<usize>,
    pub poses: usize,
    pub points: usize,
    pub seed: u64,
    pub test_fraction: f64,
    pub shard_samples: usize,
    pub graph_threshold: f64,
    /// Deepest interpenetration a sampled pose may have, as a fraction of the rest diagonal:
    /// 0 for the procedural catalog (exact solids), `PENETRATION_TOLERANCE_REL` for inputs.
    pub penetration_tolerance: f64,
    pub max_draws: usize,
    pub min_part_points: usize,
    pub noisy: bool,
    pub save_depth: bool,
    pub views: usize,
    pub distance_m: [f64; 2],
    pub elevation_deg: [f64; 2],
    pub renderer: crate::render::RendererKind,
    /// `renderer` was asked for (`--renderer`, the job file): no falling back from wgpu to
    /// the ray caster, whose scans' bytes differ.
    #[serde(skip)]
    pub exact_renderer: bool,
    pub sensor: crate::sensor::SensorKind,
    /// Recorded only when not the default, so the manifests of zstd jobs are what they were.
    #[serde(skip_serializing_if = "crate::shard::ShardCompression::is_default")]
    pub compression: crate::shard::ShardCompression,
    /// Recorded only when not the default (1), for the same reason.
    #[serde(skip_serializing_if = "is_default_zstd_level")]
    pub zstd_level: i32,
    pub mesh_root: Vec<PathBuf>,
    #[serde(skip)]
    pub cache: PathBuf,
    #[serde(skip)]
    pub threads: usize,
    #[serde(skip)]
    pub timings: bool,
}

pub const DEFAULT_CATALOG_OBJECTS: usize = 30;

impl GenerateConfig {
    pub fn resolve(args: &GenerateArgs) -> anyhow::Result<Self> {
        let job = match &args.job {
            Some(path) => JobSpec::read(path)?,
            None => JobSpec::default(),
        };
        let input = if !args.input.is_empty() {
            args.input.clone()
        } else {
            job.input.unwrap_or_default()
        };
        let catalog = input.is_empty();
        let given_out = args.out.clone().or(job.out).unwrap_or_else(|| PathBuf::from("data"));
        let (out, remote) = match crate::store::parse_location("--out", &given_out)? {
            crate::store::Location::Local(dir) => (dir, None),
            crate::store::Location::Remote(url) => (crate::store::staging_folder(&url), Some(url)),
        };
        let given_categories = args.categories.clone().or(job.categories);
        // With inputs the list filters by PartNet-Mobility's category; "all" keeps every object.
        let input_categories = match &given_categories {
            Some(list) if !catalog && !list.iter().any(|c| c.eq_ignore_ascii_case("all")) => Some(list.clone()),
            _ => None,
        };
        let categories = if catalog { given_categories } else { None };
        let config = Self {
            name: job.name.unwrap_or_else(|| {
                if input.is_empty() {
                    "default".into()
                } else {
                    "custom".into()
                }
            }),
            input,
            out,
            remote,
            categories: crate::catalog::expand_all(categories.unwrap_or_else(|| {
                crate::catalog::DEFAULT_CATEGORIES
                    .iter()
                    .map(|s| s.to_string())
                    .collect()
            })),
            input_categories,
            storage_style: args.storage_style.or(job.storage_style).unwrap_or_default(),
            objects: args.objects.or(job.objects),
            poses: args.poses.or(job.poses).unwrap_or(18),
            points: args.points.or(job.points).unwrap_or(10_000),
            seed: args.seed.or(job.seed).unwrap_or(0),
            test_fraction: args.test_fraction.or(job.test_fraction).unwrap_or(0.2),
            shard_samples: args.shard_samples.or(job.shard_samples).unwrap_or(256),
            graph_threshold: args.graph_threshold.or(job.graph_threshold).unwrap_or(0.05),
            penetration_tolerance: args
                .penetration_tolerance
                .or(job.penetration_tolerance)
                .unwrap_or(if catalog {
                    0.0
                } else {
                    crate::scene::PENETRATION_TOLERANCE_REL
                }),
            max_draws: args.max_draws.or(job.max_draws).unwrap_or(20),
            min_part_points: args.min_part_points.or(job.min_part_points).unwrap_or(50),
            noisy: args.noisy || job.noisy.unwrap_or(false),
            save_depth: args.save_depth || job.save_depth.unwrap_or(false),
            views: args.views.or(job.views).unwrap_or(8),
            distance_m: job.distance_m.unwrap_or([1.0, 2.5]),
            elevation_deg: job.elevation_deg.unwrap_or([15.0, 45.0]),
            renderer: args
                .renderer
                .or(job.renderer)
                .unwrap_or(crate::render::RendererKind::Wgpu),
            exact_renderer: args.renderer.or(job.renderer).is_some(),
            sensor: args.sensor.or(job.sensor).unwrap_or(crate::sensor::SensorKind::Kinect),
            compression: args.compression.or(job.compression).unwrap_or_default(),
            zstd_level: args
                .zstd_level
                .or(job.zstd_level)
                .unwrap_or(crate::shard::ZSTD_DEFAULT_LEVEL),
            mesh_root: if !args.mesh_root.is_empty() {
                args.mesh_root.clone()
            } else {
                job.mesh_root.unwrap_or_default()
            },
            cache: args
                .cache
                .clone()
                .or(job.cache)
                .unwrap_or_else(|| PathBuf::from("urdf_cache")),
            threads: args.threads.unwrap_or(0),
            timings: args.timings,
        };
        // A level given at all (even zstd's default, 1) with another compression is a mistake
        // the user should hear of, not a choice silently dropped.
        if args.zstd_level.or(job.zstd_level).is_some() && config.compression != crate::shard::ShardCompression::Zstd {
            bail!("--zstd-level needs --compression zstd");
        }
        config.validate()?;
        Ok(config)
    }

    fn validate(&self) -> anyhow::Result<()> {
        if self.poses == 0 {
            bail!("--poses must be at least 1");
        }
        if self.points == 0 || self.points > 10_000_000 {
            bail!("--points must be between 1 and 10,000,000");
        }
        if self.shard_samples == 0 {
            bail!("--shard-samples must be at least 1");
        }
        if !(0.0..1.0).contains(&self.test_fraction) {
            bail!("--test-fraction must be in [0, 1)");
        }
        if !(self.graph_threshold > 0.0 && self.graph_threshold.is_finite()) {
            bail!("--graph-threshold must be a positive number");
        }
        if self.save_depth && !self.noisy {
            bail!("--save-depth needs --noisy");
        }
        if self.views == 0 || self.views > 64 {
            bail!("--views must be between 1 and 64");
        }
        if !(self.distance_m[0] > 0.0 && self.distance_m[0] <= self.distance_m[1] && self.distance_m[1].is_finite()) {
            bail!("distance_m must be [min, max] with 0 < min <= max");
        }
        if !(-90.0..=90.0).contains(&self.elevation_deg[0])
            || !(-90.0..=90.0).contains(&self.elevation_deg[1])
            || self.elevation_deg[0] > self.elevation_deg[1]
        {
            bail!("elevation_deg must be [min, max] within [-90, 90]");
        }
        if !(0.0..0.1).contains(&self.penetration_tolerance) {
            bail!("--penetration-tolerance must be in [0, 0.1) (a fraction of the object's diagonal)");
        }
        if !(crate::shard::ZSTD_MIN_LEVEL..=crate::shard::ZSTD_MAX_LEVEL).contains(&self.zstd_level) {
            bail!(
                "zstd_level must be between {} and {}",
                crate::shard::ZSTD_MIN_LEVEL,
                crate::shard::ZSTD_MAX_LEVEL
            );
        }
        if self.max_draws == 0 {
            bail!("--max-draws must be at least 1");
        }
        if self.input.is_empty() {
            crate::catalog::parse_categories(&self.categories).map_err(anyhow::Error::msg)?;
        }
        if let Some(list) = &self.input_categories {
            if list.is_empty() || list.iter().any(|c| c.trim().is_empty()) {
                bail!("--categories must name at least one category, without empty names");
            }
        }
        Ok(())
    }
}

fn is_default_zstd_level(level: &i32) -> bool {
    *level == crate::shard::ZSTD_DEFAULT_LEVEL
}
