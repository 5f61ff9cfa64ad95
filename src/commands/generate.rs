//! `khfarm generate`: plan (resolve the job, find and parse every object, assign splits), then
//! run (per object in parallel: load meshes, draw poses, sample, build the graph; write each
//! unit's shards in plan order, half as many units side by side as threads), then write the
//! manifest.
//!
//! Determinism: the plan is sorted by object id; each object's samples depend only on the
//! object, the options and the seed; each unit's shards hold its objects in plan order. Threads
//! change speed, never bytes.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rayon::prelude::*;

use super::{store_error, Outcome, UsageError};
use crate::catalog::{write_catalog, CatalogOptions};
use crate::cli::GenerateArgs;
use crate::dataset::noisy::ScanOptions;
use crate::dataset::{
    assign_splits, pose_samples, Cloud, ObjectInfo, ObjectSetup, ObjectTally, PoseSamples, SampleOptions, Split,
    StageTimes,
};
use crate::job::{GenerateConfig, DEFAULT_CATALOG_OBJECTS};
use crate::kinematics::KinematicModel;
use crate::plan::{assemble, JobPlan, PlanError, PlannedObject, UnitRecord, PLAN_FILE, UNITS_DIR};
use crate::render::{open as open_renderer, open_exact, Renderer, RendererKind};
use crate::scene::load_geometry;
use crate::sensor::SensorModel;
use crate::shard::manifest::{Manifest, ObjectEntry, SkippedObject, SkippedSample, Totals, FORMAT, FORMAT_VERSION};
use crate::shard::{write_atomic, ShardOptions, SplitWriter};
use crate::store::{Remote, UploadBatch, Uploader};
use crate::urdf::mesh::MeshLimits;
use crate::urdf::object::{category, discover, ObjectSource};

/// An object that parsed: ready for the sampling stage.
struct Planned {
    source: ObjectSource,
    /// URDF path relative to the input root, as recorded in samples and the manifest.
    rel_source: String,
    category: String,
    model: KinematicModel,
    filled_defaults: Vec<String>,
    split: Split,
}

pub fn run(args: &GenerateArgs) -> anyhow::Result<Outcome> {
    let config = GenerateConfig::resolve(args).map_err(|e| UsageError::new(format!("{e:#}")))?;
    let shard = ShardSelection::resolve(args.shard_index, args.shard_count, |k| std::env::var(k).ok())?;
    let threads = if config.threads == 0 {
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    } else {
        config.threads
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("cannot start worker threads")?;
    pool.install(|| generate(&config, args.resume, shard, threads))
}

fn generate(config: &GenerateConfig, resume: bool, shard: ShardSelection, threads: usize) -> anyhow::Result<Outcome> {
    let started = Instant::now();
    let remote = match &config.remote {
        Some(url) => Some(Arc::new(Remote::open(url).map_err(store_error)?)),
        None => None,
    };
    let plan = plan(config)?;
    let digest = prepare_output(config, &plan.job, resume, remote.as_deref())?;
    let selected = plan.job.units_of_shard(shard.index, shard.count);
    let finished: BTreeMap<usize, UnitRecord> = if resume {
        finished_units(config, remote.as_deref(), &plan.job, &selected, &digest)?
    } else {
        BTreeMap::new()
    };
    if shard.count > 1 {
        eprintln!(
            "khfarm: shard {} of {}: {} of the plan's {} work units",
            shard.index,
            shard.count,
            selected.len(),
            plan.job.units.len()
        );
    }
    if resume {
        eprintln!(
            "khfarm: resuming {}: {} of {} work units already finished",
            output_name(config),
            finished.len(),
            selected.len()
        );
    }
    let to_run: Vec<usize> = selected.iter().copied().filter(|u| !finished.contains_key(u)).collect();
    let uploader = remote.clone().map(|r| Uploader::start(r, config.out.clone()));
    let mut run = run_plan(config, &plan, &to_run, &digest, threads, uploader)?;
    if let Some(uploader) = run.uploader.take() {
        let stats = uploader.finish().map_err(store_error)?;
        eprintln!(
            "khfarm: uploaded {} files ({:.1} MB) to {} in {:.1} s of upload time",
            stats.files,
            stats.bytes as f64 / 1e6,
            output_name(config),
            stats.busy.as_secs_f64()
        );
    }
    report(
        config,
        remote.as_deref(),
        &plan.job,
        &digest,
        run,
        finished,
        started,
        threads,
    )
}

/// The output as the user named it: the folder, or the URL of a staged output.
fn output_name(config: &GenerateConfig) -> String {
    match &config.remote {
        Some(url) => url.to_string(),
        None => config.out.display().to_string(),
    }
}

/// The records of the `selected` units that a previous run finished: in OUT, or for a URL in
/// the bucket (a record there is uploaded after its shards; each shard's size is checked
/// against the listing, and the record is copied into the staging folder).
fn finished_units(
    config: &GenerateConfig,
    remote: Option<&Remote>,
    job: &JobPlan,
    selected: &[usize],
    digest: &str,
) -> anyhow::Result<BTreeMap<usize, UnitRecord>> {
    let Some(remote) = remote else {
        return Ok(selected
            .iter()
            .filter_map(|&u| UnitRecord::read_finished(&config.out, &job.units[u].id, digest).map(|r| (u, r)))
            .collect());
    };
    let listing = remote.list().map_err(store_error)?;
    let mut found = BTreeMap::new();
    for &u in selected {
        if let Some(record) = UnitRecord::read_finished_remote(remote, &listing, &job.units[u].id, digest)? {
            record
                .write(&config.out)
                .with_context(|| format!("cannot stage the record of {} in {}", record.unit, config.out.display()))?;
            found.insert(u, record);
        }
    }
    Ok(found)
}

/// Which of N processes this is (`--shard-index`/`--shard-count`, else a Kubernetes Indexed
/// Job's `JOB_COMPLETION_INDEX` with `--shard-count`, else a Slurm array's
/// `SLURM_ARRAY_TASK_ID` - `SLURM_ARRAY_TASK_MIN` of `SLURM_ARRAY_TASK_COUNT`; else 0 of 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShardSelection {
    pub index: usize,
    pub count: usize,
}

impl ShardSelection {
    pub fn resolve(
        index: Option<usize>,
        count: Option<usize>,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<Self, UsageError> {
        let number = |name: &str, value: String| -> Result<usize, UsageError> {
            value
                .trim()
                .parse::<usize>()
                .map_err(|_| UsageError::new(format!("{name}={value} is not a whole number")))
        };
        let (index, count) = match (index, count) {
            (Some(i), Some(n)) => (i, n),
            (Some(_), None) => return Err(UsageError::new("--shard-index needs --shard-count")),
            (None, count) => {
                if let Some(i) = env("JOB_COMPLETION_INDEX") {
                    let n = count.ok_or_else(|| {
                        UsageError::new(
                            "JOB_COMPLETION_INDEX is set (a Kubernetes Indexed Job): give --shard-count, the Job's completions",
                        )
                    })?;
                    (number("JOB_COMPLETION_INDEX", i)?, n)
                } else if let Some(id) = env("SLURM_ARRAY_TASK_ID") {
                    let id = number("SLURM_ARRAY_TASK_ID", id)?;
                    let min = env("SLURM_ARRAY_TASK_MIN")
                        .map(|v| number("SLURM_ARRAY_TASK_MIN", v))
                        .transpose()?
                        .unwrap_or(0);
                    let n = match count {
                        Some(n) => n,
                        None => number(
                            "SLURM_ARRAY_TASK_COUNT",
                            env("SLURM_ARRAY_TASK_COUNT").ok_or_else(|| {
                                UsageError::new(
                                    "SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not: give --shard-count",
                                )
                            })?,
                        )?,
                    };
                    let index = id.checked_sub(min).ok_or_else(|| {
                        UsageError::new(format!("SLURM_ARRAY_TASK_ID {id} is below SLURM_ARRAY_TASK_MIN {min}"))
                    })?;
                    (index, n)
                } else if let Some(n) = count {
                    return Err(UsageError::new(format!(
                        "--shard-count {n} needs --shard-index (or JOB_COMPLETION_INDEX / SLURM_ARRAY_TASK_ID)"
                    )));
                } else {
                    (0, 1)
                }
            }
        };
        if count == 0 {
            return Err(UsageError::new("--shard-count must be at least 1"));
        }
        if index >= count {
            return Err(UsageError::new(format!(
                "shard index {index} is not below the shard count {count}"
            )));
        }
        Ok(Self { index, count })
    }
}

/// Writes `OUT/plan.json` (a new run), or checks that it is this job's (a resume: refused,
/// naming the setting, when the configuration or the objects found differ). Returns the plan's
/// digest, which every unit record carries.
fn prepare_output(
    config: &GenerateConfig,
    job: &JobPlan,
    resume: bool,
    remote: Option<&Remote>,
) -> anyhow::Result<String> {
    std::fs::create_dir_all(&config.out).with_context(|| format!("cannot create {}", config.out.display()))?;
    let path = config.out.join(PLAN_FILE);
    if resume {
        if let Some(remote) = remote {
            // The bucket's plan is the one to resume; the staging folder may be new.
            match remote.get(PLAN_FILE).map_err(store_error)? {
                Some(bytes) => {
                    write_atomic(&path, &bytes).with_context(|| format!("cannot write {}", path.display()))?
                }
                None => {
                    return Err(UsageError::new(format!(
                        "nothing to resume in {}: it has no {PLAN_FILE} (run without --resume)",
                        remote.url
                    ))
                    .into())
                }
            }
        }
        let stored = match JobPlan::read(&path) {
            Ok(p) => p,
            Err(PlanError::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => {
                return Err(UsageError::new(format!(
                    "nothing to resume in {}: it has no {PLAN_FILE} (run without --resume)",
                    output_name(config)
                ))
                .into())
            }
            Err(e) => return Err(e.into()),
        };
        if let Some((key, was, now)) = stored.config_difference(job) {
            return Err(UsageError::new(format!(
                "cannot resume {}: setting '{key}' was {was} in its {PLAN_FILE}, is {now} now",
                output_name(config)
            ))
            .into());
        }
        if stored != *job {
            let was: Vec<&str> = stored.objects.iter().map(|o| o.id.as_str()).collect();
            let now: Vec<&str> = job.objects.iter().map(|o| o.id.as_str()).collect();
            return Err(UsageError::new(format!(
                "cannot resume {}: the objects found now ({} ) differ from its {PLAN_FILE}'s ({}): the inputs changed",
                output_name(config),
                now.len(),
                was.len()
            ))
            .into());
        }
    } else {
        write_atomic(&path, &job.to_json()).with_context(|| format!("cannot write {}", path.display()))?;
        if let Some(remote) = remote {
            // A new run: an old manifest must not make the prefix look finished meanwhile.
            remote.delete("manifest.json").map_err(store_error)?;
            remote.put(PLAN_FILE, &job.to_json()).map_err(store_error)?;
        }
    }
    Ok(job.digest())
}

/// A parsed URDF: the model and the defaults ingest filled in.
type ParsedObject = (KinematicModel, Vec<String>);

/// A work item's samples, or why its object was skipped.
type ItemResult = Result<PoseSamples, String>;

/// Poses a work item holds at most: an object's poses are split into items of this many, so
/// that memory holds a few items' samples whatever the number of poses (saved depth is about
/// 10 MB a sample), while the object's set-up (meshes, collision structures) is made once.
const POSES_PER_ITEM: usize = 6;

/// A work item: poses `poses` of object `object` of unit `unit`, `last` when they are the
/// object's last.
#[derive(Clone)]
struct Item {
    unit: usize,
    object: usize,
    poses: std::ops::Range<u32>,
    last: bool,
}

/// Every object's poses as work items: each unit's in plan order, `lanes` units at a time
/// interleaved item by item (a unit that runs out hands its lane to the next unit in the
/// order given), so that a batch holds items of several units and their shards are written
/// side by side, one zstd stream a thread; one lane is plan order.
fn work_items(plan: &Plan, units: &[usize], poses: usize, lanes: usize) -> Vec<Item> {
    let per = poses.div_ceil(poses.div_ceil(POSES_PER_ITEM).max(1)).max(1);
    let unit_items = |u: usize| {
        let mut items = Vec::new();
        for &i in &plan.job.units[u].objects {
            let mut p0 = 0;
            loop {
                let p1 = (p0 + per).min(poses);
                items.push(Item {
                    unit: u,
                    object: i,
                    poses: p0 as u32..p1 as u32,
                    last: p1 == poses,
                });
                if p1 == poses {
                    break;
                }
                p0 = p1;
            }
        }
        items.into_iter()
    };
    let mut waiting = units.iter().copied();
    let mut running: Vec<_> = waiting.by_ref().take(lanes.max(1)).map(unit_items).collect();
    let mut items = Vec::new();
    while !running.is_empty() {
        let mut k = 0;
        while k < running.len() {
            match running[k].next() {
                Some(item) => {
                    items.push(item);
                    k += 1;
                }
                None => match waiting.next() {
                    Some(u) => running[k] = unit_items(u),
                    None => {
                        running.remove(k);
                    }
                },
            }
        }
    }
    items
}

/// The inputs' objects whose category (`meta.json`'s `model_cat`) is one of `wanted`, in their
/// order. A name that no object has is a usage error listing the categories found, so that a
/// misspelt category (`Fridge` for `Refrigerator`) does not quietly drop its objects.
fn keep_categories(sources: Vec<ObjectSource>, wanted: &[String]) -> Result<Vec<ObjectSource>, UsageError> {
    let with_category: Vec<(ObjectSource, String)> = sources
        .into_iter()
        .map(|s| {
            let c = category(&s.urdf);
            (s, c)
        })
        .collect();
    let found: std::collections::BTreeSet<&str> = with_category.iter().map(|(_, c)| c.as_str()).collect();
    if let Some(missing) = wanted.iter().find(|w| !found.contains(w.as_str())) {
        let found: Vec<&str> = found.into_iter().collect();
        return Err(UsageError::new(format!(
            "--categories: no input object has category '{missing}' (meta.json model_cat; the inputs have {})",
            found.join(", ")
        )));
    }
    Ok(with_category
        .into_iter()
        .filter(|(_, c)| wanted.contains(c))
        .map(|(s, _)| s)
        .collect())
}

/// The job plan (`plan.json`) and, index for index with its objects, the parsed models.
struct Plan {
    job: JobPlan,
    objects: Vec<Planned>,
    /// `--mesh-root` folders, canonical.
    mesh_roots: Vec<PathBuf>,
    /// Thread time spent parsing URDFs.
    parse_time: std::time::Duration,
}

/// What the run wrote and counted.
struct RunOutput {
    /// The record of every unit this process ran, by unit index.
    records: BTreeMap<usize, UnitRecord>,
    times: StageTimes,
    /// The uploads still in flight (an output URL).
    uploader: Option<Uploader>,
}

/// The plan: every object found (the catalog written first when there is no input), parsed
/// (no meshes), and assigned its split; objects that did not parse are skipped with a reason.
fn plan(config: &GenerateConfig) -> anyhow::Result<Plan> {
    let mut sources = Vec::new();
    if config.input.is_empty() {
        let opts = CatalogOptions {
            objects: config.objects.unwrap_or(DEFAULT_CATALOG_OBJECTS),
            seed: config.seed,
            categories: config.categories.clone(),
            storage_style: config.storage_style,
        };
        let written = write_catalog(&config.cache, &opts)
            .with_context(|| format!("cannot write the procedural catalog under {}", config.cache.display()))?;
        eprintln!(
            "khfarm: {} procedural objects in {}",
            opts.objects,
            written.root.display()
        );
        // Only this catalog's objects: the folder may hold more from an earlier, larger run.
        let canonical = |p: &std::path::Path| p.canonicalize().unwrap_or_else(|_| p.to_path_buf());
        let ours: std::collections::BTreeSet<PathBuf> = written.objects.iter().map(|p| canonical(p)).collect();
        sources.extend(
            discover(&written.root)
                .with_context(|| format!("cannot list {}", written.root.display()))?
                .into_iter()
                .filter(|s| s.urdf.parent().is_some_and(|dir| ours.contains(&canonical(dir)))),
        );
    } else {
        for input in &config.input {
            let found = discover(input).with_context(|| format!("cannot read input {}", input.display()))?;
            if found.is_empty() {
                bail!("no URDF found under {}", input.display());
            }
            sources.extend(found);
        }
        sources.sort();
        if let Some(wanted) = &config.input_categories {
            sources = keep_categories(sources, wanted)?;
        }
        if let Some(n) = config.objects {
            sources.truncate(n);
        }
    }
    let mut seen = std::collections::BTreeSet::new();
    for s in &sources {
        if !seen.insert(&s.id) {
            bail!(
                "two inputs give the object id '{}' ({}); pass distinct folders",
                s.id,
                s.urdf.display()
            );
        }
    }
    let mesh_roots: Vec<PathBuf> = config
        .mesh_root
        .iter()
        .map(|r| {
            r.canonicalize()
                .with_context(|| format!("--mesh-root {} does not exist", r.display()))
        })
        .collect::<anyhow::Result<_>>()?;

    // Parse every URDF (cheap, no meshes) so splits can be assigned over the good objects.
    let parsed: Vec<(Result<ParsedObject, String>, std::time::Duration)> = sources
        .par_iter()
        .map(|s| {
            let clock = Instant::now();
            let result = crate::urdf::read_file(&s.urdf, &Default::default())
                .map_err(|e| e.to_string())
                .and_then(|urdf| {
                    KinematicModel::from_urdf(&urdf)
                        .map(|m| (m, urdf.filled_defaults))
                        .map_err(|e| e.to_string())
                });
            (result, clock.elapsed())
        })
        .collect();
    let parse_time = parsed.iter().map(|(_, t)| *t).sum();
    let parsed = parsed.into_iter().map(|(r, _)| r);
    let mut skipped_objects: Vec<SkippedObject> = Vec::new();
    let mut planned = Vec::new();
    for (source, result) in sources.into_iter().zip(parsed) {
        let rel_source = relative(&source.urdf, &source.root);
        match result {
            Ok((model, filled_defaults)) => {
                let category = category(&source.urdf);
                planned.push(Planned {
                    source,
                    rel_source,
                    category,
                    model,
                    filled_defaults,
                    split: Split::Train,
                });
            }
            Err(reason) => skipped_objects.push(SkippedObject {
                id: source.id.clone(),
                source: rel_source,
                reason,
            }),
        }
    }
    let ids: Vec<(String, String)> = planned
        .iter()
        .map(|p| (p.source.id.clone(), p.category.clone()))
        .collect();
    let splits = assign_splits(&ids, config.seed, config.test_fraction);
    for p in &mut planned {
        p.split = splits[&p.source.id];
    }
    for s in &skipped_objects {
        eprintln!("khfarm: skipped {}: {}", s.id, s.reason);
    }
    if planned.is_empty() {
        bail!(
            "none of the {} objects could be read (see above)",
            skipped_objects.len()
        );
    }
    let job = JobPlan::new(
        serde_json::to_value(config)?,
        planned
            .iter()
            .map(|p| PlannedObject {
                id: p.source.id.clone(),
                source: p.rel_source.clone(),
                category: p.category.clone(),
                split: p.split,
                parts: p.model.parts.len(),
            })
            .collect(),
        skipped_objects,
        config.poses,
        config.shard_samples,
    );
    Ok(Plan {
        job,
        objects: planned,
        mesh_roots,
        parse_time,
    })
}

/// The run: the units given, `threads / 2` at a time interleaved (`work_items`), in batches of
/// two items per thread; a batch's items are sampled in parallel (load meshes, draw poses,
/// sample clean clouds or noisy scans, build the graphs) while the previous batch's units are
/// written side by side, each into its own shards and then its record (`units/<id>.json`,
/// durable), so a crash loses only the units without a record.
fn run_plan(
    config: &GenerateConfig,
    plan: &Plan,
    units: &[usize],
    digest: &str,
    threads: usize,
    uploader: Option<Uploader>,
) -> anyhow::Result<RunOutput> {
    let sample_opts = SampleOptions {
        poses: config.poses,
        points: config.points,
        max_draws: config.max_draws,
        graph_threshold_rel: config.graph_threshold,
        penetration_tolerance_rel: config.penetration_tolerance,
        min_part_points: config.min_part_points,
        seed: config.seed,
    };
    let shard_opts = ShardOptions {
        shard_samples: config.shard_samples,
        compression: config.compression,
        zstd_level: config.zstd_level,
        save_depth: config.save_depth,
        ..Default::default()
    };
    let total_samples: u64 = units
        .iter()
        .map(|&u| (plan.job.units[u].count() * config.poses) as u64)
        .sum();
    let progress = progress_bar(total_samples);
    // Units written side by side: half the threads, so that two cores keep plan order (there
    // one thread writing while the other samples already keeps both busy, and interleaved
    // units would finish together at the end, their syncs waited for instead of overlapped),
    // while many cores get about as many zstd streams as the write stage's share of the work
    // needs (36 % of the thread time on the corpus at 18 poses).
    let lanes = (threads / 2).max(1);
    let mut state = RunState {
        out: &config.out,
        shard_opts,
        digest,
        records: BTreeMap::new(),
        times: StageTimes {
            parse: plan.parse_time,
            ..Default::default()
        },
        progress: &progress,
        units_done: 0,
        total_units: units.len(),
        uploader,
        open: BTreeMap::new(),
        renderer: None,
        committing: std::collections::VecDeque::new(),
        lanes,
    };
    // Renderers (a GPU device each) are made once per worker and handed back after each item.
    let scan_opts = ScanOptions {
        views: config.views,
        distance_m: (config.distance_m[0], config.distance_m[1]),
        elevation_deg: (config.elevation_deg[0], config.elevation_deg[1]),
        sensor: SensorModel::of_kind(config.sensor),
        ..Default::default()
    };
    let renderers: Mutex<Vec<Renderer>> = Mutex::new(Vec::new());
    let setup_times: Mutex<StageTimes> = Mutex::new(StageTimes::default());
    // Every simulated view, and every clean batch's clouds and encoded chunks, allocates and
    // frees the same large buffers.
    crate::memory::keep_freed_buffers();
    // The first renderer decides the process's: every later one is of its kind, opened
    // exactly (a wgpu device that cannot be had then skips the item's object, reported), so
    // that the name each unit's record carries is the one that made all its scans.
    let mut renderer_kind = RendererKind::Raycast;
    if config.noisy && !units.is_empty() {
        let first = if config.exact_renderer {
            open_exact(config.renderer).map_err(|e| {
                anyhow::anyhow!("--renderer wgpu: {e} (without --renderer, khfarm falls back to the CPU ray caster)")
            })?
        } else {
            open_renderer(config.renderer)
        };
        eprintln!(
            "khfarm: noisy scans: {} views, sensor {:?}, renderer {}",
            config.views,
            config.sensor,
            first.name()
        );
        renderer_kind = first.kind();
        state.renderer = Some(first.name());
        renderers.lock().unwrap().push(first);
    }
    // An object's set-up, made once for all its items (the batch that holds its first item
    // makes it, beside that batch's other new objects) and dropped after its last item.
    let setup = |i: usize| -> Result<Arc<ObjectSetup>, String> {
        let p = &plan.objects[i];
        let mut roots = vec![p.source.root.clone()];
        roots.extend(plan.mesh_roots.iter().cloned());
        let clock = Instant::now();
        let geometry = load_geometry(&p.model, &roots, &MeshLimits::default()).map_err(|e| e.to_string())?;
        let load_meshes = clock.elapsed();
        let setup = ObjectSetup::new(&p.model, geometry, &p.source.id, &sample_opts);
        let mut times = setup_times.lock().unwrap();
        times.load_meshes += load_meshes;
        times.collision_setup += setup.collision_setup;
        Ok(Arc::new(setup))
    };
    let compute = |items: &[Item], setups: &BTreeMap<usize, Result<Arc<ObjectSetup>, String>>| -> Vec<ItemResult> {
        items
            .par_iter()
            .map(|item| {
                let p = &plan.objects[item.object];
                let setup = setups[&item.object].as_ref().map_err(Clone::clone)?;
                let info = ObjectInfo {
                    id: &p.source.id,
                    category: &p.category,
                    source: &p.rel_source,
                    split: p.split,
                };
                let poses = item.poses.clone();
                Ok(if config.noisy {
                    let taken = renderers.lock().unwrap().pop();
                    let mut renderer = match taken {
                        Some(r) => r,
                        None => open_exact(renderer_kind).map_err(|e| format!("another renderer: {e}"))?,
                    };
                    let result = pose_samples(
                        &p.model,
                        setup,
                        &info,
                        &sample_opts,
                        poses,
                        Cloud::Noisy {
                            opts: &scan_opts,
                            renderer: &mut renderer,
                            save_depth: config.save_depth,
                        },
                    );
                    renderers.lock().unwrap().push(renderer);
                    result
                } else {
                    pose_samples(&p.model, setup, &info, &sample_opts, poses, Cloud::Clean)
                })
            })
            .collect()
    };
    // Batches of `batch` items in `work_items`' order, across object and unit boundaries.
    // Memory holds two batches' samples, the set-ups of the objects they touch and one open
    // unit a lane, whatever the size of the job, of its units or of its objects' pose counts.
    let batch = if config.save_depth { threads } else { threads * 2 }.max(1);
    let items = work_items(plan, units, config.poses, lanes);
    let mut setups: BTreeMap<usize, Result<Arc<ObjectSetup>, String>> = BTreeMap::new();
    // Pipelined: batch k is written (its units side by side, each unit's items in plan order)
    // while batch k+1 is computed.
    let mut pending: Option<(&[Item], Vec<ItemResult>)> = None;
    for items in items.chunks(batch) {
        let (written, results) = rayon::join(
            || pending.take().map_or(Ok(()), |(o, r)| state.write_items(plan, o, r)),
            || {
                let new: Vec<usize> = items
                    .iter()
                    .map(|item| item.object)
                    .filter(|i| !setups.contains_key(i))
                    .collect::<std::collections::BTreeSet<_>>()
                    .into_iter()
                    .collect();
                let made: Vec<_> = new.par_iter().map(|&i| (i, setup(i))).collect();
                setups.extend(made);
                let results = compute(items, &setups);
                for item in items.iter().filter(|item| item.last) {
                    setups.remove(&item.object);
                }
                results
            },
        );
        written?;
        pending = Some((items, results));
    }
    if let Some((o, r)) = pending.take() {
        state.write_items(plan, o, r)?;
    }
    while !state.committing.is_empty() {
        state.settle()?;
    }
    state.times += setup_times.into_inner().unwrap();
    debug_assert!(state.open.is_empty(), "every unit finished");
    progress.finish_and_clear();
    Ok(RunOutput {
        records: state.records,
        times: state.times,
        uploader: state.uploader,
    })
}

/// The report: when every unit of the plan has its record in OUT (this process's and any
/// other's), the manifest (assembled from the records in plan order, written last,
/// atomically), stale shards removed; else what is left to run. Then the summary lines and the
/// outcome.
#[allow(clippy::too_many_arguments)]
fn report(
    config: &GenerateConfig,
    remote: Option<&Remote>,
    job: &JobPlan,
    digest: &str,
    run: RunOutput,
    finished: BTreeMap<usize, UnitRecord>,
    started: Instant,
    threads: usize,
) -> anyhow::Result<Outcome> {
    let RunOutput { mut records, times, .. } = run;
    let ran_here = records.len();
    // Units a resume found finished were checked already; the others' records may have been
    // written by other processes sharing OUT (or the bucket).
    records.extend(finished);
    let others: Vec<usize> = (0..job.units.len()).filter(|u| !records.contains_key(u)).collect();
    records.extend(finished_units(config, remote, job, &others, digest)?);
    let missing: Vec<&str> = others
        .iter()
        .filter(|u| !records.contains_key(u))
        .map(|&u| job.units[u].id.as_str())
        .collect();
    let secs = started.elapsed().as_secs_f64();
    if !missing.is_empty() {
        eprintln!(
            "khfarm: {ran_here} work units written in {secs:.1} s ({threads} threads); {} of {} units are not in {} yet ({}{}): the manifest is written once every unit has run (`khfarm merge` gathers the parts of other machines)",
            missing.len(),
            job.units.len(),
            output_name(config),
            missing.iter().take(3).copied().collect::<Vec<_>>().join(", "),
            if missing.len() > 3 { ", ..." } else { "" }
        );
        let skipped = records
            .values()
            .any(|r| !r.skipped_objects.is_empty() || !r.skipped_samples.is_empty());
        return Ok(if skipped { Outcome::Partial } else { Outcome::Success });
    }
    let records: Vec<UnitRecord> = records.into_values().collect();
    let (manifest_path, totals) = write_manifest(&config.out, job, &records)?;
    let manifest_name = match remote {
        Some(remote) => {
            publish_manifest(remote, &config.out, &records)?;
            remote.url.join("manifest.json")
        }
        None => manifest_path.display().to_string(),
    };
    let samples = totals.train_samples + totals.test_samples;
    eprintln!(
        "khfarm: {} objects ({} train, {} test), {} samples ({} train, {} test) in {:.1} s ({:.1} samples/s, {} threads) -> {}",
        totals.objects,
        totals.train_objects,
        totals.test_objects,
        samples,
        totals.train_samples,
        totals.test_samples,
        secs,
        samples as f64 / secs.max(1e-9),
        threads,
        manifest_name
    );
    eprintln!(
        "khfarm: {} pose draws rejected for interpenetration, {} tree edges missing from part graphs, {} objects and {} samples skipped",
        totals.rejected_draws, totals.graph_violations, totals.skipped_objects, totals.skipped_samples
    );
    if config.timings {
        let total: f64 = times.rows().iter().map(|r| r.1).sum();
        eprintln!("khfarm: thread time by stage (all threads, summed; units run by this process):");
        for (stage, secs) in times.rows() {
            eprintln!(
                "  {stage:<36} {secs:>9.3} s {:>6.1}%  {:>8.3} ms/sample",
                100.0 * secs / total.max(1e-12),
                1e3 * secs / (samples.max(1) as f64)
            );
        }
    }
    if samples == 0 {
        bail!(
            "no sample was written: every object or pose was skipped (reasons in {})",
            manifest_name
        );
    }
    Ok(if totals.skipped_objects + totals.skipped_samples > 0 {
        Outcome::Partial
    } else {
        Outcome::Success
    })
}

/// Assembles `OUT/manifest.json` from every unit's record (plan order) and writes it
/// atomically, after removing shards that no record names; returns its path and totals.
/// Shared by `generate` and `merge`.
pub fn write_manifest(out: &Path, job: &JobPlan, records: &[UnitRecord]) -> anyhow::Result<(PathBuf, Totals)> {
    let (shards, mut objects, unit_skips, mut skipped_samples) = assemble(records);
    // Objects in plan order (sorted by id), whichever split's unit holds them.
    let order: std::collections::HashMap<&str, usize> = job
        .objects
        .iter()
        .enumerate()
        .map(|(i, o)| (o.id.as_str(), i))
        .collect();
    objects.sort_by_key(|o| order.get(o.id.as_str()).copied());
    skipped_samples.sort_by_key(|s| (order.get(s.object.as_str()).copied(), s.pose));
    remove_stale_shards(out, &shards, records)?;
    let mut skipped_objects = job.skipped_objects.clone();
    skipped_objects.extend(unit_skips);
    skipped_objects.sort_by(|a, b| a.id.cmp(&b.id));
    let split_samples = |s: Split| shards.iter().filter(|x| x.split == s).map(|x| x.samples).sum::<u64>();
    let totals = Totals {
        objects: objects.len(),
        train_objects: objects.iter().filter(|o| o.split == Split::Train).count(),
        test_objects: objects.iter().filter(|o| o.split == Split::Test).count(),
        train_samples: split_samples(Split::Train),
        test_samples: split_samples(Split::Test),
        rejected_draws: objects.iter().map(|o| o.rejected_draws).sum(),
        graph_violations: objects.iter().map(|o| o.graph_violations).sum(),
        skipped_objects: skipped_objects.len(),
        skipped_samples: skipped_samples.len(),
    };
    let renderers: Vec<String> = records
        .iter()
        .filter_map(|r| r.renderer.clone())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    if renderers.len() > 1 {
        eprintln!(
            "khfarm: warning: the scans were made by {} renderers ({}): their bytes depend on which machine ran which unit",
            renderers.len(),
            renderers.join("; ")
        );
    }
    let manifest = Manifest {
        format: FORMAT.into(),
        format_version: FORMAT_VERSION,
        khfarm_version: env!("CARGO_PKG_VERSION").into(),
        seed: job.config.get("seed").and_then(|s| s.as_u64()).unwrap_or(0),
        config: job.config.clone(),
        totals: totals.clone(),
        shards,
        objects,
        skipped_objects,
        skipped_samples,
        renderers,
    };
    let manifest_path = out.join("manifest.json");
    let mut text = serde_json::to_string_pretty(&manifest)?;
    text.push('\n');
    write_atomic(&manifest_path, text.as_bytes())
        .with_context(|| format!("cannot write {}", manifest_path.display()))?;
    Ok((manifest_path, totals))
}

/// The last step of an output URL: objects under the prefix that no record names (a shard of
/// an earlier run, the record of a unit no longer planned) are deleted, then the manifest
/// written in the staging folder is uploaded.
fn publish_manifest(remote: &Remote, staging: &Path, records: &[UnitRecord]) -> anyhow::Result<()> {
    let keep: std::collections::BTreeSet<String> = records
        .iter()
        .flat_map(|r| {
            r.shards
                .iter()
                .map(|s| s.path.clone())
                .chain(std::iter::once(format!("{UNITS_DIR}/{}.json", r.unit)))
        })
        .chain([PLAN_FILE.to_string(), "manifest.json".to_string()])
        .collect();
    for old in remote.list().map_err(store_error)? {
        if !keep.contains(&old.rel) {
            remote.delete(&old.rel).map_err(store_error)?;
        }
    }
    remote
        .put_file("manifest.json", &staging.join("manifest.json"))
        .map_err(store_error)
}

/// What the writing side of the run accumulates (records by unit, in plan order).
struct RunState<'a> {
    out: &'a Path,
    shard_opts: ShardOptions,
    digest: &'a str,
    records: BTreeMap<usize, UnitRecord>,
    times: StageTimes,
    progress: &'a ProgressBar,
    units_done: usize,
    total_units: usize,
    /// Takes each finished unit to the bucket (an output URL).
    uploader: Option<Uploader>,
    /// The units being written (their shards open), when a batch ended inside them: one a
    /// lane (`work_items`).
    open: BTreeMap<usize, OpenUnit>,
    /// The renderer of this process's noisy scans (`Renderer::name`), for the units' records.
    renderer: Option<String>,
    /// The finished units whose shards and records are being made durable meanwhile, in the
    /// order they finished; at most `lanes`.
    committing: std::collections::VecDeque<Committing>,
    /// Units written side by side (`work_items`).
    lanes: usize,
}

/// A finished unit whose shards are being synced and renamed into place, then its record
/// written, on a thread of their own: the wait on the disk overlaps the next unit's sampling.
/// The thread computes nothing (the shards' bytes, sizes and sha256 are all made before it
/// starts), so `--threads` still counts the cores that work. At most one a lane is in
/// flight, and records are taken in the order the units finished: a unit's record exists only
/// once its shards are durable, and its files go to the uploader only after that.
struct Committing {
    unit: usize,
    thread: std::thread::JoinHandle<anyhow::Result<UnitRecord>>,
}

impl RunState<'_> {
    /// Writes a batch's items (`results` in the same order) into their units' shards, the units
    /// side by side (each unit's items in their order: a unit's bytes do not depend on which
    /// others share its batches); an item that ends its object adds the object's entry to its
    /// unit's record, and a unit whose last object that is is finished: its shards closed, then
    /// made durable and its record written (and both handed to the uploader).
    fn write_items(&mut self, plan: &Plan, items: &[Item], results: Vec<ItemResult>) -> anyhow::Result<()> {
        // The batch's items by unit, units in the order of their first item.
        let mut groups: Vec<(usize, UnitItems)> = Vec::new();
        for (item, result) in items.iter().zip(results) {
            match groups.iter_mut().find(|(u, _)| *u == item.unit) {
                Some((_, entries)) => entries.push((item, result)),
                None => groups.push((item.unit, vec![(item, result)])),
            }
        }
        let lanes: Vec<(usize, UnitItems, OpenUnit)> = groups
            .into_iter()
            .map(|(u, entries)| {
                let open = self.open.remove(&u).unwrap_or_else(|| OpenUnit {
                    writer: SplitWriter::numbered_from(
                        self.out,
                        plan.job.units[u].split,
                        self.shard_opts.clone(),
                        plan.job.units[u].first_shard,
                    ),
                    record: UnitRecord {
                        unit: plan.job.units[u].id.clone(),
                        plan: self.digest.to_string(),
                        shards: Vec::new(),
                        objects: Vec::new(),
                        skipped_objects: Vec::new(),
                        skipped_samples: Vec::new(),
                        renderer: self.renderer.clone(),
                    },
                    tally: None,
                });
                (u, entries, open)
            })
            .collect();
        let progress = self.progress;
        let written: Vec<_> = lanes
            .into_par_iter()
            .map(|(u, entries, mut open)| {
                let mut notes = Vec::new();
                let mut times = StageTimes::default();
                for (item, result) in entries {
                    progress.inc(item.poses.len() as u64);
                    let objects = &plan.job.units[u].objects;
                    open.write_item(
                        objects,
                        &plan.objects[item.object],
                        item,
                        result,
                        &mut notes,
                        &mut times,
                    )?;
                }
                Ok((u, open, notes, times))
            })
            .collect::<anyhow::Result<_>>()?;
        for (u, open, notes, times) in written {
            for note in notes {
                progress.suspend(|| eprintln!("{note}"));
            }
            self.times += times;
            let unit = &plan.job.units[u];
            if open.record.objects.len() + open.record.skipped_objects.len() == unit.objects.len() {
                self.finish_unit(u, open.writer, open.record)?;
            } else {
                self.open.insert(u, open);
            }
        }
        Ok(())
    }

    /// Closes unit `u`'s shards and starts making them durable, then its record, on a thread
    /// of their own ([`Committing`]); the commits already done are settled first.
    fn finish_unit(&mut self, u: usize, writer: SplitWriter, mut record: UnitRecord) -> anyhow::Result<()> {
        let clock = Instant::now();
        let closed = writer
            .close()
            .with_context(|| format!("writing work unit {}", record.unit))?;
        record.shards = closed.entries().to_vec();
        self.times.write += clock.elapsed();
        // The commits already done are taken; a full queue waits for its oldest.
        while self.committing.front().is_some_and(|c| c.thread.is_finished()) || self.committing.len() >= self.lanes {
            self.settle()?;
        }
        let out = self.out.to_path_buf();
        let thread = std::thread::Builder::new()
            .name(format!("commit {}", record.unit))
            .spawn(move || {
                closed
                    .commit()
                    .with_context(|| format!("writing work unit {}", record.unit))?;
                record
                    .write(&out)
                    .with_context(|| format!("cannot record work unit {} in {}", record.unit, out.display()))?;
                Ok(record)
            })
            .context("cannot start a thread to commit a work unit")?;
        self.committing.push_back(Committing { unit: u, thread });
        Ok(())
    }

    /// Waits for the oldest unit in flight (if any) to be durable, then takes its record and
    /// queues its files for upload.
    fn settle(&mut self) -> anyhow::Result<()> {
        let Some(Committing { unit: u, thread }) = self.committing.pop_front() else {
            return Ok(());
        };
        let clock = Instant::now();
        let record = match thread.join() {
            Ok(record) => record?,
            Err(panic) => std::panic::resume_unwind(panic),
        };
        if let Some(uploader) = &mut self.uploader {
            let shards: Vec<String> = record.shards.iter().map(|s| s.path.clone()).collect();
            let mut files = shards.clone();
            files.push(format!("{UNITS_DIR}/{}.json", record.unit));
            uploader
                .send(UploadBatch { files, remove: shards })
                .map_err(store_error)?;
        }
        self.times.write += clock.elapsed();
        self.records.insert(u, record);
        self.units_done += 1;
        self.progress
            .set_message(format!("{}/{} units", self.units_done, self.total_units));
        Ok(())
    }
}

/// One unit's items of a batch with their results, in order.
type UnitItems<'a> = Vec<(&'a Item, ItemResult)>;

/// A unit being written: its shards, its record so far, and the object it is in the middle of.
struct OpenUnit {
    writer: SplitWriter,
    record: UnitRecord,
    /// The object being written, when a batch ended inside it.
    tally: Option<ObjectTally>,
}

impl OpenUnit {
    /// Writes one item's samples; the item that ends its object adds the object's entry (or
    /// its skip) to the record. Lines for the terminal go to `notes`.
    fn write_item(
        &mut self,
        unit_objects: &[usize],
        p: &Planned,
        item: &Item,
        result: ItemResult,
        notes: &mut Vec<String>,
        times: &mut StageTimes,
    ) -> anyhow::Result<()> {
        debug_assert_eq!(
            unit_objects[self.record.objects.len() + self.record.skipped_objects.len()],
            item.object,
            "a unit's objects in plan order"
        );
        let tally = match result {
            // Every item of a skipped object carries the reason: the last one records it.
            Err(reason) => {
                if item.last {
                    notes.push(format!("khfarm: skipped {}: {}", p.source.id, reason));
                    self.record.skipped_objects.push(SkippedObject {
                        id: p.source.id.clone(),
                        source: p.rel_source.clone(),
                        reason,
                    });
                    self.tally = None;
                }
                return Ok(());
            }
            Ok(chunk) => {
                let tally = self.tally.get_or_insert_with(ObjectTally::default);
                let clock = Instant::now();
                for sample in &tally.add(chunk) {
                    self.writer
                        .write(sample)
                        .with_context(|| format!("writing {}", p.source.id))?;
                }
                tally.times.write += clock.elapsed();
                if !item.last {
                    return Ok(());
                }
                self.tally.take().unwrap()
            }
        };
        *times += tally.times;
        let record = &mut self.record;
        for (pose, reason) in &tally.skipped {
            record.skipped_samples.push(SkippedSample {
                object: p.source.id.clone(),
                pose: *pose,
                reason: reason.clone(),
            });
        }
        let missing_tree_edges = tally.missing_tree_edges(&p.model);
        for m in &missing_tree_edges {
            notes.push(format!(
                "khfarm: {}: tree edge '{}' -> '{}' missing from {} of {} part graphs: {}",
                p.source.id, m.parent_link, m.child_link, m.samples, tally.samples, m.reason
            ));
        }
        record.objects.push(ObjectEntry {
            id: p.source.id.clone(),
            category: p.category.clone(),
            source: p.rel_source.clone(),
            split: p.split,
            parts: p.model.parts.len(),
            samples: tally.samples,
            rejected_draws: tally.rejected_draws,
            graph_violations: tally.graph_violations,
            missing_tree_edges,
            touching_pairs_at_rest: tally.touching_pairs_at_rest,
            checked_pairs: tally.checked_pairs,
            filled_defaults: p.filled_defaults.clone(),
        });
        Ok(())
    }
}

fn progress_bar(len: u64) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} samples {per_sec} ETA {eta} {msg}")
            .unwrap()
            .progress_chars("=> "),
    );
    bar
}

fn relative(path: &Path, root: &Path) -> String {
    let rel = path.strip_prefix(root).unwrap_or(path);
    let root_name = root
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    format!("{root_name}/{}", rel.display())
}

/// Shards a previous run left behind that this run did not write, and the temporary files of
/// writes whose writer is gone (`shard::temp::is_stale`: a crash interrupted them).
fn remove_stale_shards(out: &Path, shards: &[crate::shard::ShardEntry], records: &[UnitRecord]) -> anyhow::Result<()> {
    let stale = |dir: &str, name: &str, entry: &std::fs::DirEntry| {
        let rel = format!("{dir}/{name}");
        if name.starts_with('.') && name.ends_with(".tmp") {
            // A temporary of a live writer (a duplicate of a finished unit, still writing the
            // same bytes) stays: removing it would fail that writer's rename.
            let age = entry
                .metadata()
                .and_then(|m| m.modified())
                .ok()
                .and_then(|t| t.elapsed().ok())
                .unwrap_or_default();
            return crate::shard::temp::is_stale(name, age);
        }
        if dir == UNITS_DIR {
            return !name.starts_with('.') && !records.iter().any(|r| format!("{}.json", r.unit) == name);
        }
        name.starts_with("shard-") && name.ends_with(".mcap") && !shards.iter().any(|s| s.path == rel)
    };
    for dir in [Split::Train.name(), Split::Test.name(), UNITS_DIR] {
        let Ok(entries) = std::fs::read_dir(out.join(dir)) else {
            continue;
        };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if stale(dir, &name, &e) {
                std::fs::remove_file(e.path())
                    .with_context(|| format!("cannot remove stale file {}", e.path().display()))?;
            }
        }
    }
    Ok(())
}
