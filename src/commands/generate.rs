//! `khfarm generate`: plan (resolve the job, find and parse every object, assign splits), then
//! run (per object in parallel: load meshes, draw poses, sample, build the graph; write shards
//! in plan order), then write the manifest.
//!
//! Determinism: the plan is sorted by object id; each object's samples depend only on the
//! object, the options and the seed; shards are written in plan order. Threads change speed,
//! never bytes.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rayon::prelude::*;

use super::Outcome;
use crate::catalog::{write_catalog, CatalogOptions};
use crate::cli::GenerateArgs;
use crate::dataset::noisy::ScanOptions;
use crate::dataset::{
    assign_splits, object_samples, Cloud, ObjectInfo, ObjectSamples, SampleOptions, Split, StageTimes,
};
use crate::job::{GenerateConfig, DEFAULT_CATALOG_OBJECTS};
use crate::kinematics::KinematicModel;
use crate::render::{open as open_renderer, Renderer};
use crate::scene::load_geometry;
use crate::sensor::SensorModel;
use crate::shard::manifest::{Manifest, ObjectEntry, SkippedObject, SkippedSample, Totals, FORMAT, FORMAT_VERSION};
use crate::shard::{write_atomic, ShardOptions, SplitWriter};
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
    let config = GenerateConfig::resolve(args)?;
    let threads = if config.threads == 0 {
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    } else {
        config.threads
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("cannot start worker threads")?;
    pool.install(|| generate(&config, threads))
}

fn generate(config: &GenerateConfig, threads: usize) -> anyhow::Result<Outcome> {
    let started = Instant::now();
    let plan = plan(config)?;
    let run = run_plan(config, plan, threads)?;
    report(config, run, started, threads)
}

/// A parsed URDF: the model and the defaults ingest filled in.
type ParsedObject = (KinematicModel, Vec<String>);

/// One object's samples, or why it was skipped.
type ObjectResult = Result<ObjectSamples, String>;

/// Every object that will be sampled, in plan order, and what was skipped before sampling.
struct Plan {
    objects: Vec<Planned>,
    skipped_objects: Vec<SkippedObject>,
    /// `--mesh-root` folders, canonical.
    mesh_roots: Vec<PathBuf>,
    /// Thread time spent parsing URDFs.
    parse_time: std::time::Duration,
}

/// What the run wrote and counted.
struct RunOutput {
    shards: Vec<crate::shard::manifest::ShardEntry>,
    objects: Vec<ObjectEntry>,
    skipped_objects: Vec<SkippedObject>,
    skipped_samples: Vec<SkippedSample>,
    times: StageTimes,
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
        };
        let written = write_catalog(&config.cache, &opts)
            .with_context(|| format!("cannot write the procedural catalog under {}", config.cache.display()))?;
        eprintln!(
            "khfarm: wrote {} procedural objects to {}",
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
    Ok(Plan {
        objects: planned,
        skipped_objects,
        mesh_roots,
        parse_time,
    })
}

/// The run: per object in parallel batches, load meshes, draw poses, sample (clean, or noisy
/// scans) and build the graph; write every batch's samples in plan order while the next one is
/// computed; finish the shards.
fn run_plan(config: &GenerateConfig, plan: Plan, threads: usize) -> anyhow::Result<RunOutput> {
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
        save_depth: config.save_depth,
        ..Default::default()
    };
    std::fs::create_dir_all(&config.out).with_context(|| format!("cannot create {}", config.out.display()))?;
    let writers: BTreeMap<Split, SplitWriter> = [Split::Train, Split::Test]
        .into_iter()
        .map(|s| (s, SplitWriter::new(&config.out, s, shard_opts.clone())))
        .collect();
    let Plan {
        objects: planned,
        skipped_objects,
        mesh_roots,
        parse_time,
    } = plan;
    let total_samples = (planned.len() * config.poses) as u64;
    let progress = progress_bar(total_samples);
    let mut state = RunState {
        writers,
        objects: Vec::new(),
        skipped_objects,
        skipped_samples: Vec::new(),
        times: StageTimes {
            parse: parse_time,
            ..Default::default()
        },
        progress: &progress,
        objects_done: 0,
        total_objects: planned.len(),
        poses: config.poses,
    };
    // Renderers (a GPU device each) are made once per worker and handed back after each object.
    let scan_opts = ScanOptions {
        views: config.views,
        distance_m: (config.distance_m[0], config.distance_m[1]),
        elevation_deg: (config.elevation_deg[0], config.elevation_deg[1]),
        sensor: SensorModel::of_kind(config.sensor),
        ..Default::default()
    };
    let renderers: Mutex<Vec<Renderer>> = Mutex::new(Vec::new());
    if config.noisy {
        let first = open_renderer(config.renderer);
        eprintln!(
            "khfarm: noisy scans: {} views, sensor {:?}, renderer {}",
            config.views,
            config.sensor,
            first.name()
        );
        renderers.lock().unwrap().push(first);
    }
    let compute = |chunk: &[Planned]| -> Vec<ObjectResult> {
        chunk
            .par_iter()
            .map(|p| {
                let mut roots = vec![p.source.root.clone()];
                roots.extend(mesh_roots.iter().cloned());
                let clock = Instant::now();
                let geometry = load_geometry(&p.model, &roots, &MeshLimits::default()).map_err(|e| e.to_string())?;
                let load_meshes = clock.elapsed();
                let info = ObjectInfo {
                    id: &p.source.id,
                    category: &p.category,
                    source: &p.rel_source,
                    split: p.split,
                };
                let mut result = if config.noisy {
                    let taken = renderers.lock().unwrap().pop();
                    let mut renderer = taken.unwrap_or_else(|| open_renderer(config.renderer));
                    let result = object_samples(
                        &p.model,
                        &geometry,
                        &info,
                        &sample_opts,
                        Cloud::Noisy {
                            opts: &scan_opts,
                            renderer: &mut renderer,
                            save_depth: config.save_depth,
                        },
                    );
                    renderers.lock().unwrap().push(renderer);
                    result
                } else {
                    object_samples(&p.model, &geometry, &info, &sample_opts, Cloud::Clean)
                };
                result.times.load_meshes = load_meshes;
                Ok(result)
            })
            .collect()
    };
    // Pipelined: batch k is written (serially, in plan order) while batch k+1 is computed.
    // Saved depth is about 10 MB a sample: keep fewer objects in flight.
    let batch = if config.save_depth { threads } else { threads * 2 }.max(1);
    let mut pending: Option<(&[Planned], Vec<ObjectResult>)> = None;
    for chunk in planned.chunks(batch) {
        let (written, results) = rayon::join(
            || pending.take().map_or(Ok(()), |(c, r)| state.write_batch(c, r)),
            || compute(chunk),
        );
        written?;
        pending = Some((chunk, results));
    }
    if let Some((c, r)) = pending.take() {
        state.write_batch(c, r)?;
    }
    let RunState {
        writers,
        objects,
        skipped_objects,
        skipped_samples,
        mut times,
        ..
    } = state;
    progress.finish_and_clear();
    let clock = Instant::now();
    let mut shards = Vec::new();
    for (_, writer) in writers {
        shards.extend(writer.finish()?);
    }
    times.write += clock.elapsed();
    Ok(RunOutput {
        shards,
        objects,
        skipped_objects,
        skipped_samples,
        times,
    })
}

/// The report: the manifest (written last, atomically), the summary lines and the outcome.
fn report(config: &GenerateConfig, run: RunOutput, started: Instant, threads: usize) -> anyhow::Result<Outcome> {
    let RunOutput {
        shards,
        objects,
        mut skipped_objects,
        skipped_samples,
        times,
    } = run;
    remove_stale_shards(&config.out, &shards)?;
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
    let manifest = Manifest {
        format: FORMAT.into(),
        format_version: FORMAT_VERSION,
        khfarm_version: env!("CARGO_PKG_VERSION").into(),
        seed: config.seed,
        config: serde_json::to_value(config)?,
        totals: totals.clone(),
        shards,
        objects,
        skipped_objects,
        skipped_samples,
    };
    let manifest_path = config.out.join("manifest.json");
    let mut text = serde_json::to_string_pretty(&manifest)?;
    text.push('\n');
    write_atomic(&manifest_path, text.as_bytes())
        .with_context(|| format!("cannot write {}", manifest_path.display()))?;

    let secs = started.elapsed().as_secs_f64();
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
        manifest_path.display()
    );
    eprintln!(
        "khfarm: {} pose draws rejected for interpenetration, {} tree edges missing from part graphs, {} objects and {} samples skipped",
        totals.rejected_draws, totals.graph_violations, totals.skipped_objects, totals.skipped_samples
    );
    if config.timings {
        let total: f64 = times.rows().iter().map(|r| r.1).sum();
        eprintln!("khfarm: thread time by stage (all threads, summed):");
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
            manifest_path.display()
        );
    }
    Ok(if totals.skipped_objects + totals.skipped_samples > 0 {
        Outcome::Partial
    } else {
        Outcome::Success
    })
}

/// What the writing side of the run accumulates, in plan order.
struct RunState<'a> {
    writers: BTreeMap<Split, SplitWriter>,
    objects: Vec<ObjectEntry>,
    skipped_objects: Vec<SkippedObject>,
    skipped_samples: Vec<SkippedSample>,
    times: StageTimes,
    progress: &'a ProgressBar,
    objects_done: usize,
    total_objects: usize,
    poses: usize,
}

impl RunState<'_> {
    fn write_batch(&mut self, chunk: &[Planned], results: Vec<ObjectResult>) -> anyhow::Result<()> {
        for (p, result) in chunk.iter().zip(results) {
            self.objects_done += 1;
            match result {
                Err(reason) => {
                    self.progress
                        .suspend(|| eprintln!("khfarm: skipped {}: {}", p.source.id, reason));
                    self.skipped_objects.push(SkippedObject {
                        id: p.source.id.clone(),
                        source: p.rel_source.clone(),
                        reason,
                    });
                }
                Ok(mut result) => {
                    let clock = Instant::now();
                    let writer = self.writers.get_mut(&p.split).unwrap();
                    for sample in &result.samples {
                        writer
                            .write(sample)
                            .with_context(|| format!("writing {}", p.source.id))?;
                    }
                    result.times.write = clock.elapsed();
                    self.times += result.times;
                    for (pose, reason) in &result.skipped {
                        self.skipped_samples.push(SkippedSample {
                            object: p.source.id.clone(),
                            pose: *pose,
                            reason: reason.clone(),
                        });
                    }
                    for m in &result.missing_tree_edges {
                        self.progress.suspend(|| {
                            eprintln!(
                                "khfarm: {}: tree edge '{}' -> '{}' missing from {} of {} part graphs: {}",
                                p.source.id,
                                m.parent_link,
                                m.child_link,
                                m.samples,
                                result.samples.len(),
                                m.reason
                            )
                        });
                    }
                    self.objects.push(ObjectEntry {
                        id: p.source.id.clone(),
                        category: p.category.clone(),
                        source: p.rel_source.clone(),
                        split: p.split,
                        parts: p.model.parts.len(),
                        samples: result.samples.len() as u64,
                        rejected_draws: result.rejected_draws,
                        graph_violations: result.graph_violations,
                        missing_tree_edges: result.missing_tree_edges.clone(),
                        touching_pairs_at_rest: result.touching_pairs_at_rest,
                        checked_pairs: result.checked_pairs,
                        filled_defaults: p.filled_defaults.clone(),
                    });
                }
            }
            self.progress.inc(self.poses as u64);
            self.progress
                .set_message(format!("{}/{} objects", self.objects_done, self.total_objects));
        }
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

/// Shards a previous run left behind that this run did not write.
fn remove_stale_shards(out: &Path, shards: &[crate::shard::ShardEntry]) -> anyhow::Result<()> {
    for split in [Split::Train, Split::Test] {
        let dir = out.join(split.name());
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            let rel = format!("{}/{name}", split.name());
            if name.starts_with("shard-") && name.ends_with(".mcap") && !shards.iter().any(|s| s.path == rel) {
                std::fs::remove_file(e.path())
                    .with_context(|| format!("cannot remove stale shard {}", e.path().display()))?;
            }
        }
    }
    Ok(())
}
