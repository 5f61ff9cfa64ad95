//! The service's jobs: on disk (`DATA_DIR/jobs/<id>/`: job.json, spec.toml, out/, log.txt), a
//! queue in id order, each job run as `khfarm generate --job spec.toml --out out [--resume]`
//! (the same plan and work units, so the same bytes), and its progress read back from the
//! unit records that process writes. A killed service finds its running jobs on disk and runs
//! them again with `--resume`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use crate::dataset::Split;
use crate::plan::{JobPlan, UnitRecord, PLAN_FILE};
use crate::shard::manifest::{ShardEntry, SkippedObject};

const JOBS_DIR: &str = "jobs";
const JOB_FILE: &str = "job.json";
const SPEC_FILE: &str = "spec.toml";
const OUT_DIR: &str = "out";
const CACHE_DIR: &str = "urdf_cache";
const LOG_FILE: &str = "log.txt";

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    Queued,
    Running,
    Done,
    Failed,
    Cancelled,
}

impl JobState {
    pub const ALL: [JobState; 5] = [
        JobState::Queued,
        JobState::Running,
        JobState::Done,
        JobState::Failed,
        JobState::Cancelled,
    ];

    pub fn name(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running => "running",
            JobState::Done => "done",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
    }
}

/// `job.json`: what the service knows of a job beyond its output folder.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JobRecord {
    pub id: String,
    pub name: String,
    pub state: JobState,
    pub planned_samples: u64,
    pub submitted_unix_s: u64,
    pub started_unix_s: Option<u64>,
    pub finished_unix_s: Option<u64>,
    /// generate's exit code (3: finished with skipped objects).
    pub exit_code: Option<i32>,
    pub error: Option<String>,
    /// How many times the job was started (more than 1 after a restart of the service).
    pub runs: u32,
}

/// What the job's own process has finished, read from its folder.
#[derive(Debug, Default)]
struct Progress {
    /// plan.json's digest, units (id, split) and skipped objects, once it exists.
    plan: Option<PlanView>,
    /// Units whose record is there and whose shards match it (size and sha256), by plan index.
    verified: BTreeMap<usize, UnitRecord>,
    /// Samples done when this run started, and when: the rate counts this run only.
    run_start: Option<(Instant, u64)>,
}

#[derive(Debug)]
struct PlanView {
    digest: String,
    units: Vec<(String, Split)>,
    skipped_objects: Vec<SkippedObject>,
}

impl Progress {
    fn samples(&self) -> u64 {
        self.verified.values().flat_map(|r| &r.shards).map(|s| s.samples).sum()
    }
}

pub struct Job {
    pub dir: PathBuf,
    record: Mutex<JobRecord>,
    progress: Mutex<Progress>,
    /// Held for a whole refresh (file reads, hashing), so `progress` is only held briefly.
    refreshing: Mutex<()>,
    /// Set by a cancel while the job runs; the runner kills the process.
    pub cancel_requested: tokio::sync::Notify,
}

/// A job's status as `GET /jobs/{id}` shows it.
#[derive(Debug, Clone, Serialize)]
pub struct JobStatus {
    #[serde(flatten)]
    pub record: JobRecord,
    pub units_done: usize,
    pub units_total: Option<usize>,
    pub samples: u64,
    pub samples_per_s: Option<f64>,
    pub eta_s: Option<f64>,
    pub shards_ready: usize,
    pub bytes_ready: u64,
    pub skipped_objects: Vec<SkippedObject>,
}

pub fn unix_now() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

impl Job {
    fn new(dir: PathBuf, record: JobRecord) -> Self {
        Self {
            dir,
            record: Mutex::new(record),
            progress: Mutex::default(),
            refreshing: Mutex::new(()),
            cancel_requested: tokio::sync::Notify::new(),
        }
    }

    pub fn spec_path(&self) -> PathBuf {
        self.dir.join(SPEC_FILE)
    }
    pub fn out_dir(&self) -> PathBuf {
        self.dir.join(OUT_DIR)
    }
    pub fn cache_dir(&self) -> PathBuf {
        self.dir.join(CACHE_DIR)
    }
    pub fn log_path(&self) -> PathBuf {
        self.dir.join(LOG_FILE)
    }

    pub fn record(&self) -> JobRecord {
        self.record.lock().expect("job lock").clone()
    }

    pub fn state(&self) -> JobState {
        self.record.lock().expect("job lock").state
    }

    /// Changes the record and writes job.json (atomically) before anyone sees the change.
    pub fn update(&self, change: impl FnOnce(&mut JobRecord)) -> std::io::Result<()> {
        let mut record = self.record.lock().expect("job lock");
        Self::write_change(&self.dir, &mut record, change)
    }

    fn write_change(dir: &Path, record: &mut JobRecord, change: impl FnOnce(&mut JobRecord)) -> std::io::Result<()> {
        let mut next = record.clone();
        change(&mut next);
        write_record(dir, &next)?;
        *record = next;
        Ok(())
    }

    /// Queued -> running (job.json written first); false when it is no longer queued.
    pub fn start_if_queued(&self) -> std::io::Result<bool> {
        let mut record = self.record.lock().expect("job lock");
        if record.state != JobState::Queued {
            return Ok(false);
        }
        Self::write_change(&self.dir, &mut record, |r| {
            r.state = JobState::Running;
            r.started_unix_s = Some(unix_now());
            r.runs += 1;
        })?;
        Ok(true)
    }

    /// Cancels a queued job at once (true), or asks a running one's runner to (true: the
    /// runner records it); false for a finished job.
    pub fn cancel(&self) -> std::io::Result<bool> {
        let mut record = self.record.lock().expect("job lock");
        match record.state {
            JobState::Queued => {
                Self::write_change(&self.dir, &mut record, |r| {
                    r.state = JobState::Cancelled;
                    r.finished_unix_s = Some(unix_now());
                })?;
                Ok(true)
            }
            JobState::Running => {
                self.cancel_requested.notify_one();
                Ok(true)
            }
            _ => Ok(false),
        }
    }

    /// Marks the start of a run: the rate counts from here.
    pub fn mark_run_start(&self) {
        self.refresh();
        let mut p = self.progress.lock().expect("progress lock");
        let samples = p.samples();
        p.run_start = Some((Instant::now(), samples));
    }

    /// Reads what the job's process finished since the last look: plan.json once, then each
    /// new unit record (its shards checked against it once). Blocking: file reads and hashing,
    /// done without holding the progress that status requests read.
    pub fn refresh(&self) {
        let _one_at_a_time = self.refreshing.lock().expect("refresh lock");
        let out = self.out_dir();
        if self.progress.lock().expect("progress lock").plan.is_none() {
            let Ok(plan) = JobPlan::read(&out.join(PLAN_FILE)) else {
                return;
            };
            self.progress.lock().expect("progress lock").plan = Some(PlanView {
                digest: plan.digest(),
                units: plan.units.iter().map(|u| (u.id.clone(), u.split)).collect(),
                skipped_objects: plan.skipped_objects.clone(),
            });
        }
        let (digest, unchecked): (String, Vec<(usize, String)>) = {
            let p = self.progress.lock().expect("progress lock");
            let plan = p.plan.as_ref().expect("set above");
            let unchecked = plan
                .units
                .iter()
                .enumerate()
                .filter(|(index, (unit, _))| {
                    !p.verified.contains_key(index) && crate::plan::unit_record_path(&out, unit).exists()
                })
                .map(|(index, (unit, _))| (index, unit.clone()))
                .collect();
            (plan.digest.clone(), unchecked)
        };
        let found: Vec<(usize, UnitRecord)> = unchecked
            .into_iter()
            .filter_map(|(index, unit)| UnitRecord::read_finished(&out, &unit, &digest).map(|r| (index, r)))
            .collect();
        self.progress.lock().expect("progress lock").verified.extend(found);
    }

    /// `refresh` off the async threads.
    pub async fn refreshed(self: &Arc<Self>) {
        let job = self.clone();
        let _ = tokio::task::spawn_blocking(move || job.refresh()).await;
    }

    pub fn status(&self) -> JobStatus {
        let record = self.record();
        let p = self.progress.lock().expect("progress lock");
        let samples = p.samples();
        let live = live_shards(&p);
        let samples_per_s = match (record.state, p.run_start) {
            (JobState::Running, Some((t0, s0))) => {
                let dt = t0.elapsed().as_secs_f64();
                (dt > 0.0).then(|| samples.saturating_sub(s0) as f64 / dt)
            }
            _ => None,
        };
        let eta_s = samples_per_s
            .filter(|r| *r > 0.0)
            .map(|r| record.planned_samples.saturating_sub(samples) as f64 / r);
        let mut skipped_objects: Vec<SkippedObject> =
            p.plan.iter().flat_map(|v| v.skipped_objects.iter().cloned()).collect();
        skipped_objects.extend(p.verified.values().flat_map(|r| r.skipped_objects.iter().cloned()));
        JobStatus {
            units_done: p.verified.len(),
            units_total: p.plan.as_ref().map(|v| v.units.len()),
            samples,
            samples_per_s,
            eta_s,
            shards_ready: live.len(),
            bytes_ready: live.iter().map(|s| s.bytes).sum(),
            skipped_objects,
            record,
        }
    }

    /// The shards a reader may take now, each exactly as the final manifest will list it: per
    /// split, those of the finished units before the split's first unfinished one.
    pub fn ready_shards(&self) -> Vec<ShardEntry> {
        live_shards(&self.progress.lock().expect("progress lock"))
    }

    /// The recorded size and sha256 of `rel` if it is a shard of a finished unit.
    pub fn finished_shard(&self, rel: &str) -> Option<ShardEntry> {
        let p = self.progress.lock().expect("progress lock");
        p.verified
            .values()
            .flat_map(|r| &r.shards)
            .find(|s| s.path == rel)
            .cloned()
    }

    pub fn units_done(&self) -> usize {
        self.progress.lock().expect("progress lock").verified.len()
    }

    pub fn samples(&self) -> u64 {
        self.progress.lock().expect("progress lock").samples()
    }
}

fn live_shards(p: &Progress) -> Vec<ShardEntry> {
    let Some(plan) = &p.plan else {
        return Vec::new();
    };
    let mut shards = Vec::new();
    for split in [Split::Train, Split::Test] {
        let mut next = 0;
        for (index, (_, unit_split)) in plan.units.iter().enumerate() {
            if *unit_split != split {
                continue;
            }
            let Some(record) = p.verified.get(&index) else {
                break;
            };
            for s in &record.shards {
                let mut s = s.clone();
                s.first_sample += next;
                shards.push(s);
            }
            next += record.shards.iter().map(|s| s.samples).sum::<u64>();
        }
    }
    shards
}

fn write_record(dir: &Path, record: &JobRecord) -> std::io::Result<()> {
    let mut text = serde_json::to_vec_pretty(record).expect("records serialise");
    text.push(b'\n');
    crate::shard::write_atomic(&dir.join(JOB_FILE), &text)
}

/// Every job of the service, by id (ids sort in submission order).
pub struct JobStore {
    pub root: PathBuf,
    jobs: Mutex<BTreeMap<String, Arc<Job>>>,
    /// Serialises id allocation.
    next_id: Mutex<u64>,
}

impl JobStore {
    /// Opens `DATA_DIR/jobs`, creating it; jobs found running (the service was killed) are
    /// queued again to resume. Hidden folders (a submission cut short) are removed. Nothing
    /// is verified here: each job's progress is read by its first refresh.
    pub fn open(data_dir: &Path) -> std::io::Result<Self> {
        let root = data_dir.join(JOBS_DIR);
        std::fs::create_dir_all(&root)?;
        let mut jobs = BTreeMap::new();
        let mut max_id = 0;
        for entry in std::fs::read_dir(&root)? {
            let entry = entry?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let dir = entry.path();
            if name.starts_with('.') {
                std::fs::remove_dir_all(&dir)?;
                continue;
            }
            let Some(n) = parse_id(&name) else { continue };
            let Ok(text) = std::fs::read(dir.join(JOB_FILE)) else {
                continue;
            };
            let mut record: JobRecord = serde_json::from_slice(&text)
                .map_err(|e| std::io::Error::other(format!("{}: {e}", dir.join(JOB_FILE).display())))?;
            if record.state == JobState::Running {
                record.state = JobState::Queued;
                write_record(&dir, &record)?;
            }
            max_id = max_id.max(n);
            jobs.insert(name, Arc::new(Job::new(dir, record)));
        }
        Ok(Self {
            root,
            jobs: Mutex::new(jobs),
            next_id: Mutex::new(max_id + 1),
        })
    }

    pub fn get(&self, id: &str) -> Option<Arc<Job>> {
        self.jobs.lock().expect("jobs lock").get(id).cloned()
    }

    pub fn all(&self) -> Vec<Arc<Job>> {
        self.jobs.lock().expect("jobs lock").values().cloned().collect()
    }

    /// The oldest queued job.
    pub fn next_queued(&self) -> Option<Arc<Job>> {
        self.all().into_iter().find(|j| j.state() == JobState::Queued)
    }

    pub fn count(&self, state: JobState) -> usize {
        self.all().iter().filter(|j| j.state() == state).count()
    }

    /// A new job folder, filled by `fill` (spec checks, spec.toml) in a hidden folder and
    /// renamed into place with its job.json, so a crash never leaves half a job.
    pub fn create<E>(
        &self,
        fill: impl FnOnce(&Path, &Path, &Path) -> Result<(String, u64), E>,
    ) -> Result<Result<Arc<Job>, E>, std::io::Error> {
        let mut next = self.next_id.lock().expect("id lock");
        let id = format!("job-{:06}", *next);
        let staging = self.root.join(format!(".new-{id}"));
        let _ = std::fs::remove_dir_all(&staging);
        std::fs::create_dir_all(&staging)?;
        // Paths as the job will have them once renamed: the generate command line names them.
        let dir = self.root.join(&id);
        let filled = fill(&staging.join(SPEC_FILE), &dir.join(OUT_DIR), &dir.join(CACHE_DIR));
        let (name, planned_samples) = match filled {
            Ok(v) => v,
            Err(e) => {
                std::fs::remove_dir_all(&staging)?;
                return Ok(Err(e));
            }
        };
        let record = JobRecord {
            id: id.clone(),
            name,
            state: JobState::Queued,
            planned_samples,
            submitted_unix_s: unix_now(),
            started_unix_s: None,
            finished_unix_s: None,
            exit_code: None,
            error: None,
            runs: 0,
        };
        write_record(&staging, &record)?;
        std::fs::rename(&staging, &dir)?;
        *next += 1;
        let job = Arc::new(Job::new(dir, record));
        self.jobs.lock().expect("jobs lock").insert(id, job.clone());
        Ok(Ok(job))
    }
}

fn parse_id(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("job-")?;
    (digits.len() == 6 && digits.bytes().all(|b| b.is_ascii_digit()))
        .then(|| digits.parse().ok())
        .flatten()
}

/// A path a request or a manifest names: relative, plain segments only (no `..`, `.`, empty
/// segments, backslashes or NULs), so joined to a folder it stays inside it.
pub fn confined(rel: &str) -> bool {
    !rel.is_empty() && !rel.contains(['\\', '\0']) && rel.split('/').all(|c| !c.is_empty() && c != "." && c != "..")
}

/// A job id as a request names it: only the service's own form, so it can never name a path.
pub fn valid_id(id: &str) -> bool {
    parse_id(id).is_some()
}

/// The `generate` command line of one run of `job`.
pub fn generate_command(exe: &Path, job: &Job, threads: usize) -> std::process::Command {
    let mut cmd = std::process::Command::new(exe);
    cmd.arg("generate")
        .arg("--job")
        .arg(job.spec_path())
        .arg("--out")
        .arg(job.out_dir())
        .arg("--cache")
        .arg(job.cache_dir());
    if threads > 0 {
        cmd.arg("--threads").arg(threads.to_string());
    }
    if job.out_dir().join(PLAN_FILE).exists() {
        cmd.arg("--resume");
    }
    // A scheduler's array index must not make the job take a share of its units.
    cmd.env_remove("JOB_COMPLETION_INDEX").env_remove("SLURM_ARRAY_TASK_ID");
    cmd
}

/// The error line a failed generate printed last, from its log.
pub fn last_error(log: &Path) -> Option<String> {
    let text = std::fs::read_to_string(log).ok()?;
    text.lines()
        .rev()
        .find(|l| l.starts_with("khfarm: error:"))
        .map(|l| l.trim_start_matches("khfarm: error:").trim().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_the_services_own_form_only() {
        assert!(valid_id("job-000001"));
        for bad in [
            "job-1",
            "../job-000001",
            "job-00000a",
            "job-0000001",
            "",
            "job-000001/..",
        ] {
            assert!(!valid_id(bad), "{bad}");
        }
    }

    #[test]
    fn live_shards_stop_at_each_splits_first_unfinished_unit() {
        let shard = |path: &str, split, samples| ShardEntry {
            path: path.into(),
            split,
            samples,
            first_sample: 0,
            bytes: 10,
            sha256: "x".into(),
        };
        let record = |unit: &str, shards| UnitRecord {
            unit: unit.into(),
            plan: "d".into(),
            shards,
            objects: vec![],
            skipped_objects: vec![],
            skipped_samples: vec![],
            renderer: None,
        };
        let mut p = Progress {
            plan: Some(PlanView {
                digest: "d".into(),
                units: vec![
                    ("train-00000".into(), Split::Train),
                    ("train-00001".into(), Split::Train),
                    ("train-00002".into(), Split::Train),
                    ("test-00000".into(), Split::Test),
                ],
                skipped_objects: vec![],
            }),
            ..Default::default()
        };
        p.verified
            .insert(0, record("train-00000", vec![shard("train/a", Split::Train, 4)]));
        p.verified
            .insert(2, record("train-00002", vec![shard("train/c", Split::Train, 4)]));
        p.verified
            .insert(3, record("test-00000", vec![shard("test/a", Split::Test, 3)]));
        let live: Vec<(String, u64)> = live_shards(&p).into_iter().map(|s| (s.path, s.first_sample)).collect();
        assert_eq!(live, [("train/a".to_string(), 0), ("test/a".to_string(), 0)]);
        p.verified
            .insert(1, record("train-00001", vec![shard("train/b", Split::Train, 5)]));
        let live: Vec<(String, u64)> = live_shards(&p).into_iter().map(|s| (s.path, s.first_sample)).collect();
        assert_eq!(
            live,
            [
                ("train/a".to_string(), 0),
                ("train/b".to_string(), 4),
                ("train/c".to_string(), 9),
                ("test/a".to_string(), 0)
            ]
        );
        assert_eq!(p.samples(), 16);
    }
}
