//! Temporary files of atomic writes: each writer's own name, and which leftovers are stale.
//!
//! Every file the farm writes goes to a temporary beside it first and is renamed into place.
//! Processes that share an output folder (the farm's tasks, a Kubernetes pod restarted on
//! another node while the first still runs, a `--resume` started beside a live job) may write
//! the same file at once; each writes a temporary of its own, `.NAME.HOST-PID-N.tmp`, so that
//! every rename moves a complete file (the bytes are the same, the job being deterministic)
//! and no two writers interleave in one inode. A sweep may remove a temporary only when its
//! writer is gone: a dead process of this host, or one of another host (or a name of an older
//! version) left untouched for [`FOREIGN_TEMP_AGE`].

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

/// A temporary path beside `path` that no other write, of this process or another, uses:
/// `.NAME.HOST-PID-N.tmp`.
pub fn temp_path(path: &Path) -> PathBuf {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    let dir = path.parent().unwrap_or(Path::new("."));
    dir.join(format!(
        ".{}.{}-{}-{n}.tmp",
        path.file_name().map(|f| f.to_string_lossy()).unwrap_or_default(),
        host(),
        std::process::id()
    ))
}

/// The writer a temporary's name names, `(host, pid)`, or `None` for a name that is not
/// [`temp_path`]'s.
fn owner(name: &str) -> Option<(&str, u32)> {
    let stem = name.strip_prefix('.')?.strip_suffix(".tmp")?;
    let tag = stem.rsplit('.').next()?;
    let mut parts = tag.rsplitn(3, '-');
    parts.next()?.parse::<u64>().ok()?;
    let pid = parts.next()?.parse().ok()?;
    let host = parts.next().filter(|h| !h.is_empty())?;
    Some((host, pid))
}

/// Whether a process of this id runs on this host; `None` where the platform cannot say. A
/// zombie is not running: a killed writer whose parent has not reaped it (a `serve` job child
/// killed with its service, reparented to a container's init that never reaps) writes no more.
fn alive(pid: u32) -> Option<bool> {
    if pid == std::process::id() {
        return Some(true);
    }
    if !cfg!(target_os = "linux") {
        return None;
    }
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return Some(false);
    };
    Some(!matches!(stat_state(&stat), Some('Z' | 'X' | 'x')))
}

/// The state letter of a `/proc/PID/stat` line: the field after the command name, which is in
/// parentheses and may itself hold spaces and parentheses.
fn stat_state(stat: &str) -> Option<char> {
    stat.rsplit_once(')')?.1.trim_start().chars().next()
}

/// Whether the temporary file `name` (a dot file ending in `.tmp`), last modified `age` ago,
/// belongs to a writer that is gone and may be removed.
pub fn is_stale(name: &str, age: Duration) -> bool {
    let aged = age >= FOREIGN_TEMP_AGE;
    match owner(name) {
        Some((h, pid)) if h == host() => match alive(pid) {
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
        assert_eq!(owner(name), Some((host(), std::process::id())));
    }

    #[test]
    fn only_gone_writers_temporaries_are_stale() {
        let fresh = Duration::from_secs(1);
        let old = FOREIGN_TEMP_AGE + Duration::from_secs(1);
        let mine = temp_path(Path::new("shard-00000.mcap"));
        let mine = mine.file_name().unwrap().to_str().unwrap();
        assert!(!is_stale(mine, fresh) && !is_stale(mine, old), "this process is alive");
        // A process id above Linux's pid_max (2^22) runs nowhere.
        let dead = format!(".shard-00000.mcap.{}-{}-0.tmp", host(), 1u32 << 23);
        assert_eq!(is_stale(&dead, fresh), cfg!(target_os = "linux"));
        assert!(is_stale(&dead, old));
        // Another host's writer may be alive: only an old temporary of it is stale.
        let other = ".train-00001.json.other_node-17-4.tmp";
        assert_eq!(owner(other), Some(("other_node", 17)));
        assert!(!is_stale(other, fresh) && is_stale(other, old));
        assert_eq!(stat_state("42 (a) b (c)) Z 1 42 0"), Some('Z'));
        assert_eq!(stat_state("7 (khfarm) S 1 7"), Some('S'));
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
        assert_eq!(alive(running.id()), Some(true));
        running.kill().unwrap();
        let pid = running.id();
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
        assert_eq!(alive(pid), Some(false), "a zombie writes no more");
        running.wait().unwrap();
    }
}
