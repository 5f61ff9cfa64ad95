//! Where training samples come from: dataset folders (bucket URLs mirrored first), and jobs of
//! `khfarm serve` (`http://HOST:PORT/jobs/ID`) that are read while they still run.
//!
//! A service job is followed on its own thread from the start; the first pass over its samples
//! takes each shard as the follower puts it in place, in the split's sample order, so the
//! trainer prepares its first stage while the job generates. Once the job is done the mirror
//! is a finished dataset folder, and every later pass reads it like any other.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender};
use std::sync::Mutex;
use std::thread::JoinHandle;

use crate::dataset::Split;
use crate::serve::client::{ArrivedShard, JobUrl};
use crate::shard::reader::StoredSample;
use crate::store::StoreError;

/// The `--data` locations of one run, in the order given.
pub struct Sources {
    sources: Vec<Source>,
}

enum Source {
    Folder(PathBuf),
    /// A service job and the folder it is mirrored into; the follower until its shards have
    /// been read once (or the job is waited for).
    Service {
        url: JobUrl,
        dir: PathBuf,
        follower: Mutex<Option<Follower>>,
    },
}

struct Follower {
    shards: Receiver<ArrivedShard>,
    thread: JoinHandle<Result<usize, StoreError>>,
}

/// Shards the follower may fetch ahead of the reader.
const AHEAD: usize = 64;

impl Sources {
    /// Opens every location: folders as they are, bucket URLs mirrored now, service jobs
    /// followed from now on in the background (every location is parsed before any of that).
    pub fn open(flag: &str, locations: &[PathBuf]) -> Result<Self, StoreError> {
        let mut jobs: Vec<(usize, JobUrl, PathBuf)> = Vec::new();
        for (i, location) in locations.iter().enumerate() {
            let text = location.to_string_lossy();
            if crate::serve::client::is_service_url(&text) {
                let url = crate::serve::client::parse_job_url(flag, &text)?;
                let dir = crate::serve::client::mirror_folder(&url);
                // Two followers of one job would write the same mirror at once.
                if jobs.iter().any(|(_, _, d)| *d == dir) {
                    return Err(StoreError::Usage(format!(
                        "{flag} {text}: the job is given twice (a job is followed once)"
                    )));
                }
                jobs.push((i, url, dir));
            } else {
                crate::store::parse_location(flag, location)?;
            }
        }
        let mut followed: Vec<Option<Source>> = locations.iter().map(|_| None).collect();
        for (i, url, dir) in jobs {
            let follower = spawn_follower(&url, &dir);
            followed[i] = Some(Source::Service {
                url,
                dir,
                follower: Mutex::new(Some(follower)),
            });
        }
        let sources = followed
            .into_iter()
            .zip(locations)
            .map(|(source, location)| match source {
                Some(source) => Ok(source),
                None => Ok(Source::Folder(crate::store::local_dataset(flag, location)?)),
            })
            .collect::<Result<_, StoreError>>()?;
        Ok(Self { sources })
    }

    /// The local folder of every location (a service job's mirror, finished once
    /// [`Sources::wait`] or a first pass has returned).
    pub fn folders(&self) -> Vec<PathBuf> {
        self.sources
            .iter()
            .map(|s| match s {
                Source::Folder(dir) | Source::Service { dir, .. } => dir.clone(),
            })
            .collect()
    }

    /// The folders that are finished datasets already (not service jobs still followed).
    pub fn finished_folders(&self) -> Vec<PathBuf> {
        self.sources
            .iter()
            .filter_map(|s| match s {
                Source::Folder(dir) => Some(dir.clone()),
                Source::Service { dir, follower, .. } => lock(follower).is_none().then(|| dir.clone()),
            })
            .collect()
    }

    /// Visits every sample of `split` of every location in order, one at a time: the same
    /// samples in the same order whether a service job is still running or long done.
    pub fn for_each_sample(
        &self,
        split: Split,
        mut visit: impl FnMut(StoredSample) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        for source in &self.sources {
            match source {
                Source::Folder(dir) => folder_samples(dir, split, &mut visit)?,
                Source::Service { url, dir, follower } => {
                    let pending = lock(follower).take();
                    match pending {
                        Some(follower) => live_samples(url, dir, follower, split, &mut visit)?,
                        None => folder_samples(dir, split, &mut visit)?,
                    }
                }
            }
        }
        Ok(())
    }

    /// Waits for every service job still followed to be done and fetched.
    pub fn wait(&self) -> anyhow::Result<()> {
        for source in &self.sources {
            if let Source::Service { url, dir, follower } = source {
                let pending = lock(follower).take();
                if let Some(follower) = pending {
                    drop(follower.shards);
                    finish(url, dir, follower.thread)?;
                }
            }
        }
        Ok(())
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn spawn_follower(url: &JobUrl, dir: &Path) -> Follower {
    let (tx, rx): (SyncSender<ArrivedShard>, _) = std::sync::mpsc::sync_channel(AHEAD);
    let (url, dir) = (url.clone(), dir.to_path_buf());
    let thread = std::thread::Builder::new()
        .name("khfarm-follow".into())
        .spawn(move || {
            // A reader that has stopped (or a wait that only needs the end) drops the receiver;
            // the follower then fetches on without telling anyone.
            let mut listening = true;
            crate::serve::client::follow_with(&url, &dir, &mut |shard| {
                if listening {
                    listening = tx.send(shard).is_ok();
                }
            })
        })
        .expect("a thread can be spawned");
    Follower { shards: rx, thread }
}

/// The follower's end: its error, or the finished mirror's manifest.
fn finish(
    url: &JobUrl,
    dir: &Path,
    thread: JoinHandle<Result<usize, StoreError>>,
) -> anyhow::Result<crate::shard::manifest::Manifest> {
    let fetched = match thread.join() {
        Ok(result) => result.map_err(anyhow::Error::from)?,
        Err(_) => anyhow::bail!("{url}: the follower thread panicked"),
    };
    eprintln!("khfarm: {url}: done; {fetched} shards fetched into {}", dir.display());
    crate::shard::manifest::Manifest::read(&dir.join("manifest.json"))
}

fn folder_samples(
    dir: &Path,
    split: Split,
    visit: &mut impl FnMut(StoredSample) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    use burn::data::dataset::Dataset;
    let data = super::data::ShardDataset::open(dir, split)?;
    for i in 0..data.len() {
        visit(data.get(i)?)?;
    }
    Ok(())
}

/// The first pass over a followed job: each shard of `split` read whole as it arrives, which must be in sample order; then the finished manifest must hold
/// exactly the samples visited.
fn live_samples(
    url: &JobUrl,
    dir: &Path,
    follower: Follower,
    split: Split,
    visit: &mut impl FnMut(StoredSample) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let mut visited = 0u64;
    for shard in follower.shards.iter() {
        if shard.entry.split != split {
            continue;
        }
        anyhow::ensure!(
            shard.entry.first_sample == visited,
            "{url}: {} starts at sample {} of the {split:?} split, expected {visited}",
            shard.entry.path,
            shard.entry.first_sample
        );
        // (The follower has checked the file against the entry's sha256.)
        let samples = crate::shard::reader::read_shard(&shard.path, None)?;
        anyhow::ensure!(
            samples.len() as u64 == shard.entry.samples,
            "{}: {} samples, the manifest lists {}",
            shard.path.display(),
            samples.len(),
            shard.entry.samples
        );
        if let Some(progress) = &shard.while_running {
            eprintln!(
                "khfarm: {url}: read {} ({} samples) while the job runs ({progress})",
                shard.entry.path, shard.entry.samples
            );
        }
        for sample in samples {
            visit(sample)?;
        }
        visited += shard.entry.samples;
    }
    let manifest = finish(url, dir, follower.thread)?;
    let listed: u64 = manifest
        .shards
        .iter()
        .filter(|s| s.split == split)
        .map(|s| s.samples)
        .sum();
    anyhow::ensure!(
        listed == visited,
        "{url}: {visited} {split:?} samples arrived, the finished manifest lists {listed}"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    // Every location is checked before anything is fetched: a job given twice, or a bad URL
    // after a good one, is a usage error and no follower starts.
    #[test]
    fn locations_are_checked_before_any_follower_starts() {
        let job = PathBuf::from("http://127.0.0.1:9/jobs/job-000001");
        let twice = Sources::open("--data", &[job.clone(), job.clone()]).err().unwrap();
        assert!(
            matches!(&twice, StoreError::Usage(m) if m.contains("given twice")),
            "{twice}"
        );
        let bad = Sources::open("--data", &[job, PathBuf::from("http://127.0.0.1:9/nojob")])
            .err()
            .unwrap();
        assert!(
            matches!(&bad, StoreError::Usage(m) if m.contains("names a job")),
            "{bad}"
        );
    }
}
