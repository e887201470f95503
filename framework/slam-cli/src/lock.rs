//! One sweep at a time in an output directory: two sweeps on the same `--out` would run every
//! run twice at once and write the same records. A sweep holds an exclusive lock on
//! `DIR/sweep.lock` for as long as it runs; the shards of one sweep (`--shard K/N`, the Slurm
//! array's tasks) share it and each holds its own `DIR/shard-K-of-N.lock`. The locks are the
//! operating system's (`flock`): they end with the process, however it ends. They are tested across processes
//! (`tests/sweep.rs`): within one process, filesystems that emulate `flock` with POSIX record
//! locks (NFS among them) let a second descriptor take a lock the first holds.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::Path;

use slam_sweep::Shard;

/// Held for the sweep's lifetime.
pub struct SweepLock {
    _files: Vec<File>,
}

fn open(path: &Path) -> Result<File, String> {
    OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .map_err(|e| format!("{}: {e}", path.display()))
}

/// Who holds a lock, as its holder wrote it.
fn holder(file: &mut File) -> String {
    let mut text = String::new();
    let _ = file.rewind().and_then(|_| file.read_to_string(&mut text));
    let text = text.trim();
    if text.is_empty() {
        "another sweep".to_owned()
    } else {
        text.to_owned()
    }
}

/// Writes who holds the (exclusive) lock of `file`.
fn claim(file: &mut File) -> Result<(), String> {
    let who = format!(
        "pid {} on {} since {}: {}",
        std::process::id(),
        crate::report::host_name(),
        humantime::format_rfc3339_seconds(std::time::SystemTime::now()),
        std::env::args().collect::<Vec<_>>().join(" ")
    );
    file.set_len(0)
        .and_then(|_| file.rewind())
        .and_then(|_| file.write_all(who.as_bytes()))
        .map_err(|e| format!("cannot record the sweep's lock holder: {e}"))
}

/// Takes the directory's lock (shared by the shards of one sweep), or says who holds it.
pub fn lock_sweep_dir(out: &Path, shard: Option<Shard>) -> Result<SweepLock, String> {
    let path = out.join("sweep.lock");
    let mut main = open(&path)?;
    let busy = |who: String| {
        format!(
            "{} is in use by {who}; wait for it to finish, or give another --out",
            out.display()
        )
    };
    match shard {
        None => match main.try_lock() {
            Ok(()) => {
                claim(&mut main)?;
                Ok(SweepLock { _files: vec![main] })
            }
            Err(TryLockError::WouldBlock) => {
                let who = holder(&mut main);
                // Shards share the lock and leave it empty; their own files name them.
                Err(busy(if who == "another sweep" {
                    "shards of a sweep (see its shard-*.lock files)".to_owned()
                } else {
                    who
                }))
            }
            Err(TryLockError::Error(e)) => Err(format!("{}: {e}", path.display())),
        },
        Some(s) => {
            match main.try_lock_shared() {
                // An earlier exclusive holder's name no longer applies.
                Ok(()) => {
                    let _ = main.set_len(0);
                }
                Err(TryLockError::WouldBlock) => return Err(busy(holder(&mut main))),
                Err(TryLockError::Error(e)) => return Err(format!("{}: {e}", path.display())),
            }
            let shard_path = out.join(format!("shard-{}-of-{}.lock", s.index, s.count));
            let mut own = open(&shard_path)?;
            match own.try_lock() {
                Ok(()) => {
                    claim(&mut own)?;
                    Ok(SweepLock {
                        _files: vec![main, own],
                    })
                }
                Err(TryLockError::WouldBlock) => Err(busy(holder(&mut own))),
                Err(TryLockError::Error(e)) => Err(format!("{}: {e}", shard_path.display())),
            }
        }
    }
}
