//! `khfarm merge OUT PART...`: the work units of one job, run by several processes
//! (`generate --shard-index I --shard-count N`) into their own folders, gathered into OUT
//! (which may be one of the parts) with the manifest assembled exactly as a single process
//! assembles it: the same bytes. Parts of different jobs are refused.

use std::path::{Path, PathBuf};

use anyhow::Context;

use super::{store_error, Outcome, UsageError};
use crate::cli::MergeArgs;
use crate::plan::{JobPlan, UnitRecord, PLAN_FILE};
use crate::shard::write_atomic;

pub fn run(args: &MergeArgs) -> anyhow::Result<Outcome> {
    // Parts in buckets are mirrored; an OUT URL is merged in its staging folder, then uploaded
    // (the manifest last).
    let parts: Vec<PathBuf> = args
        .parts
        .iter()
        .map(|p| crate::store::local_dataset("merge", p).map_err(store_error))
        .collect::<anyhow::Result<_>>()?;
    let (out, remote) = match crate::store::parse_location("merge", &args.out).map_err(store_error)? {
        crate::store::Location::Local(dir) => (dir, None),
        crate::store::Location::Remote(url) => {
            let remote = crate::store::Remote::open(&url).map_err(store_error)?;
            let staging = crate::store::staging_folder(&url);
            if staging.exists() {
                std::fs::remove_dir_all(&staging).with_context(|| format!("cannot clear {}", staging.display()))?;
            }
            (staging, Some(remote))
        }
    };
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let local = MergeArgs { out, parts };
    let outcome = merge(&local)?;
    if let Some(remote) = remote {
        remote.upload_dataset(&local.out).map_err(store_error)?;
        eprintln!("khfarm: uploaded -> {}", remote.url.join("manifest.json"));
    }
    Ok(outcome)
}

fn merge(args: &MergeArgs) -> anyhow::Result<Outcome> {
    let mut plans = Vec::new();
    for part in &args.parts {
        let path = part.join(PLAN_FILE);
        let plan = JobPlan::read(&path)
            .map_err(|e| UsageError::new(format!("{e} (is {} a generate output?)", part.display())))?;
        plans.push(plan);
    }
    let job = &plans[0];
    for (part, plan) in args.parts.iter().zip(&plans).skip(1) {
        if let Some((key, a, b)) = job.config_difference(plan) {
            return Err(UsageError::new(format!(
                "{} and {} are parts of different jobs: setting '{key}' is {a} in one and {b} in the other",
                args.parts[0].display(),
                part.display()
            ))
            .into());
        }
        if plan != job {
            return Err(UsageError::new(format!(
                "{} and {} are parts of different jobs: their plans list different objects",
                args.parts[0].display(),
                part.display()
            ))
            .into());
        }
    }
    let out_plan = args.out.join(PLAN_FILE);
    if out_plan.exists() {
        let existing = JobPlan::read(&out_plan)?;
        if existing != *job {
            return Err(UsageError::new(format!(
                "{} holds another job's plan; merge into an empty folder or one of the parts",
                args.out.display()
            ))
            .into());
        }
    } else {
        write_atomic(&out_plan, &job.to_json()).with_context(|| format!("cannot write {}", out_plan.display()))?;
    }
    let digest = job.digest();
    let mut records = Vec::new();
    let mut missing = Vec::new();
    for unit in &job.units {
        let found = std::iter::once(args.out.as_path())
            .chain(args.parts.iter().map(|p| p.as_path()))
            .find_map(|dir| UnitRecord::read_finished(dir, &unit.id, &digest).map(|r| (dir, r)));
        match found {
            Some((dir, record)) => {
                if !same_folder(dir, &args.out) {
                    copy_unit(dir, &args.out, &record)?;
                }
                records.push(record);
            }
            None => missing.push(unit.id.as_str()),
        }
    }
    if !missing.is_empty() {
        anyhow::bail!(
            "{} of the job's {} work units are in none of the parts ({}{}): run the shards that hold them, then merge again",
            missing.len(),
            job.units.len(),
            missing.iter().take(5).copied().collect::<Vec<_>>().join(", "),
            if missing.len() > 5 { ", ..." } else { "" }
        );
    }
    let (manifest, _) = super::generate::write_manifest(&args.out, job, &records)?;
    let skipped = records
        .iter()
        .any(|r| !r.skipped_objects.is_empty() || !r.skipped_samples.is_empty())
        || !job.skipped_objects.is_empty();
    eprintln!(
        "khfarm: merged {} work units from {} parts -> {}",
        records.len(),
        args.parts.len(),
        manifest.display()
    );
    Ok(if skipped { Outcome::Partial } else { Outcome::Success })
}

fn same_folder(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

/// Copies a unit's shards (each through a temporary file and a rename) and then its record.
fn copy_unit(from: &Path, to: &Path, record: &UnitRecord) -> anyhow::Result<()> {
    for s in &record.shards {
        let bytes = std::fs::read(from.join(&s.path))
            .with_context(|| format!("cannot read {}", from.join(&s.path).display()))?;
        let dest = to.join(&s.path);
        write_atomic(&dest, &bytes).with_context(|| format!("cannot write {}", dest.display()))?;
    }
    record
        .write(to)
        .with_context(|| format!("cannot record work unit {} in {}", record.unit, to.display()))
}
