//! Temporary files of atomic writes: each writer's own name, and which leftovers are stale.
//!
//! Every file the farm writes goes to a temporary beside it first and is renamed into place.
//! Processes that share an output folder (the farm's tasks, a Kubernetes pod restarted on
//! another node while the first still runs, a `--resume` started beside a live job) may write
//! the same file at once; each writes a temporary of its own, `.NAME.HOST-PID-START-N.tmp`, so
//! that every rename moves a complete file (the bytes are the same, the job being
//! deterministic) and no two writers interleave in one inode. A sweep may remove a temporary
//! only when its writer is gone: a process of this host that has ended (dead, a zombie, or its
//! pid now another process's, told apart by START, the process's start time in clock ticks
//! since boot), one of another host left untouched for [`FOREIGN_TEMP_AGE`], or a name of an
//! older version.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// How long a temporary of another host must have been left untouched before a sweep takes it
/// for a crashed writer's: a live shard writer appends a chunk every few samples.
pub const FOREIGN_TEMP_AGE: Duration = Duration::from_secs(30 * 60);

/// This host's name as temporary names carry it: ASCII letters, digits and `_`, nothing else.
fn host() -> &'static str {
    static HOST: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    HOST.get_or_init(|| {
        let raw = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .ok()
            .or_else(|| std::env::var("HOSTNAME").ok())
            .unwrap_or_default();
        let name: String = raw
            .trim()
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
            .collect();
        if name.is_empty() {
            "host".into()
        } else {
            name
        }
    })
}

/// This process's start time, clock ticks after boot (`/proc/self/stat`), 0 where the
/// platform cannot say.
fn start_ticks() -> u64 {
    static START: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    *START.get_or_init(|| {
        std::fs::read_to_string("/proc/self/stat")
            .ok()
            .and_then(|s| stat_start(&s))
            .unwrap_or(0)
    })
}

/// A temporary path beside `path` that no other write, of this process or another, uses:
/// `.NAME.HOST-PID-START-N.tmp`.
pub fn temp_path(path: &Path) -> PathBuf {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    let dir = path.parent().unwrap_or(Path::new("."));
    dir.join(format!(
        ".{}.{}-{}-{}-{n}.tmp",
        path.file_name().map(|f| f.to_string_lossy()).unwrap_or_default(),
        host(),
        std::process::id(),
        start_ticks()
    ))
}

/// The writer a temporary's name names: its host, pid and start time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Owner<'a> {
    host: &'a str,
    pid: u32,
    /// Clock ticks after boot; 0 where the writer's platform could not say.
    start: u64,
}

/// The writer of a temporary named by [`temp_path`] (or by the version before it, which wrote
/// `.NAME.HOST-PID-N.tmp`: its start is 0), or `None` for any other name (an older version's).
fn owner(name: &str) -> Option<Owner<'_>> {
    let stem = name.strip_prefix('.')?.strip_suffix(".tmp")?;
    let tag = stem.rsplit('.').next()?;
    let fields: Vec<&str> = tag.split('-').collect();
    let (host, pid, start, n) = match fields[..] {
        [host, pid, start, n] => (host, pid, start.parse().ok()?, n),
        [host, pid, n] => (host, pid, 0, n),
        _ => return None,
    };
    n.parse::<u64>().ok()?;
    let pid = pid.parse().ok()?;
    (!host.is_empty()).then_some(Owner { host, pid, start })
}

/// Whether the process that started at `start` ticks with this id still runs on this host;
/// `None` where the platform cannot say. A zombie is not running: a killed writer whose parent
/// has not reaped it (a `serve` job child killed with its service, reparented to a container's
/// init that never reaps) writes no more. Nor is a process that holds the id now but started
/// at another time: the writer ended and its pid was given to a new process.
fn alive(pid: u32, start: u64) -> Option<bool> {
    if pid == std::process::id() && start == start_ticks() {
        return Some(true);
    }
    if !cfg!(target_os = "linux") {
        return None;
    }
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return Some(false);
    };
    if matches!(stat_state(&stat), Some('Z' | 'X' | 'x')) {
        return Some(false);
    }
    Some(start == 0 || stat_start(&stat) == Some(start))
}

/// The fields of a `/proc/PID/stat` line after the command name, which is in parentheses and
/// may itself hold spaces and parentheses: the state letter first.
fn stat_fields(stat: &str) -> Option<std::str::SplitWhitespace<'_>> {
    Some(stat.rsplit_once(')')?.1.split_whitespace())
}

/// The state letter of a `/proc/PID/stat` line.
fn stat_state(stat: &str) -> Option<char> {
    stat_fields(stat)?.next()?.chars().next()
}

/// The start time of a `/proc/PID/stat` line (field 22, clock ticks after boot).
fn stat_start(stat: &str) -> Option<u64> {
    stat_fields(stat)?.nth(22 - 3)?.parse().ok()
}

/// Whether the temporary file `name` (a dot file ending in `.tmp`), last modified `age` ago,
/// belongs to a writer that is gone and may be removed.
pub fn is_stale(name: &str, age: Duration) -> bool {
    let aged = age >= FOREIGN_TEMP_AGE;
    match owner(name) {
        Some(o) if o.host == host() => match alive(o.pid, o.start) {
            Some(alive) => !alive,
            None => aged,
        },
        Some(_) => aged,
        // Not a name this version writes: an older version's leftover.
        None => true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_names_are_each_writers_own_and_name_it() {
        let a = temp_path(Path::new("out/train/shard-00003.mcap"));
        let b = temp_path(Path::new("out/train/shard-00003.mcap"));
        assert_ne!(a, b, "two writes of one file get two temporaries");
        assert_eq!(a.parent(), Some(Path::new("out/train")));
        let name = a.file_name().unwrap().to_str().unwrap();
        assert!(
            name.starts_with(".shard-00003.mcap.") && name.ends_with(".tmp"),
            "{name}"
        );
        let me = Owner {
            host: host(),
            pid: std::process::id(),
            start: start_ticks(),
        };
        assert_eq!(owner(name), Some(me));
        if cfg!(target_os = "linux") {
            assert!(me.start > 0, "a Linux process knows when it started");
        }
    }

    #[test]
    fn only_gone_writers_temporaries_are_stale() {
        let fresh = Duration::from_secs(1);
        let old = FOREIGN_TEMP_AGE + Duration::from_secs(1);
        let mine = temp_path(Path::new("shard-00000.mcap"));
        let mine = mine.file_name().unwrap().to_str().unwrap();
        assert!(!is_stale(mine, fresh) && !is_stale(mine, old), "this process is alive");
        // A process id above Linux's pid_max (2^22) runs nowhere.
        let dead = format!(".shard-00000.mcap.{}-{}-5-0.tmp", host(), 1u32 << 23);
        assert_eq!(is_stale(&dead, fresh), cfg!(target_os = "linux"));
        assert!(is_stale(&dead, old));
        // This pid, but a writer that started at another time: the pid was reused.
        let reused = format!(
            ".shard-00000.mcap.{}-{}-{}-0.tmp",
            host(),
            std::process::id(),
            start_ticks() + 1
        );
        assert_eq!(is_stale(&reused, fresh), cfg!(target_os = "linux"));
        // Another host's writer may be alive: only an old temporary of it is stale.
        let other = ".train-00001.json.other_node-17-99-4.tmp";
        let other_owner = Owner {
            host: "other_node",
            pid: 17,
            start: 99,
        };
        assert_eq!(owner(other), Some(other_owner));
        assert!(!is_stale(other, fresh) && is_stale(other, old));
        let stat = "42 (a) b (c)) Z 1 42 42 0 -1 4194560 100 0 0 0 1 2 0 0 20 0 1 0 123456 9 1";
        assert_eq!(stat_state(stat), Some('Z'));
        assert_eq!(stat_start(stat), Some(123456));
        assert_eq!(stat_state("7 (khfarm) S 1 7"), Some('S'));
        // The version before this one named no start time: its writers are judged by pid.
        let previous = ".shard-00001.mcap.node_a-17-4.tmp";
        let previous_owner = Owner {
            host: "node_a",
            pid: 17,
            start: 0,
        };
        assert_eq!(owner(previous), Some(previous_owner));
        assert!(!is_stale(previous, fresh));
        // Names older versions wrote (`.NAME.tmp`, `.NAME.PID-N.tmp`) are leftovers.
        for legacy in [".shard-00003.mcap.tmp", ".plan.json.123-0.tmp"] {
            assert_eq!(owner(legacy), None, "{legacy}");
            assert!(is_stale(legacy, fresh), "{legacy}");
        }
    }

    // A running child is alive; once killed it is not, though its parent has not reaped it
    // yet (a zombie).
    #[cfg(target_os = "linux")]
    #[test]
    fn a_zombie_writer_is_gone() {
        let mut running = std::process::Command::new("sleep").arg("30").spawn().unwrap();
        let pid = running.id();
        let start = std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .ok()
            .and_then(|s| stat_start(&s))
            .unwrap();
        assert_eq!(alive(pid, start), Some(true));
        assert_eq!(alive(pid, start + 1), Some(false), "another process's pid");
        running.kill().unwrap();
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        while std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .ok()
            .and_then(|s| stat_state(&s))
            != Some('Z')
        {
            assert!(
                std::time::Instant::now() < deadline,
                "the killed child never became a zombie"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(alive(pid, start), Some(false), "a zombie writes no more");
        running.wait().unwrap();
    }
}
