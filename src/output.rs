//! Result files. Every file is written to a temporary name and renamed, so a
//! killed run never leaves a half-written table under the final name.
//! Temporary files are created exclusively (`O_EXCL`) with a fresh name in the
//! target folder, so an existing file or symlink is never written through;
//! one output folder has one writer at a time ([`OutputLock`]).

use crate::error::{Context, Result};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` atomically (exclusive temporary sibling, then
/// rename; the temporary file is removed if anything fails). The flush to
/// disk is deferred to the next [`flush_written`], which every command runs
/// before it marks a folder complete: flushed one by one, the 26 files of a
/// one-frame run took 20 ms of wall time; together the file system commits
/// them at once. A killed process never leaves a half-written file under
/// the final name either way.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let file = write_via_temporary(path, bytes, false)?;
    let full = {
        let mut pending = UNFLUSHED.lock().unwrap_or_else(|e| e.into_inner());
        pending.push(file);
        pending.len() >= MAX_UNFLUSHED
    };
    if full {
        flush_written();
    }
    Ok(())
}

/// [`write_atomic`], flushed to disk before the rename: for the files that
/// say what a folder holds (`run.json`, a shard's done marker).
pub fn write_durable(path: &Path, bytes: &[u8]) -> Result<()> {
    write_via_temporary(path, bytes, true).map(drop)
}

/// Files written by [`write_atomic`] and not yet flushed (open handles, so
/// a rename of their folder does not matter).
static UNFLUSHED: std::sync::Mutex<Vec<File>> = std::sync::Mutex::new(Vec::new());
/// Flushed early beyond this many, so a long process holds few descriptors.
const MAX_UNFLUSHED: usize = 256;
/// Threads that flush at once (the file system batches concurrent flushes
/// into one journal commit).
const FLUSH_THREADS: usize = 16;

/// Flushes every file [`write_atomic`] wrote so far to disk, concurrently.
/// Best effort, as a flush per file was (errors surface on the writes).
pub fn flush_written() {
    let files = std::mem::take(&mut *UNFLUSHED.lock().unwrap_or_else(|e| e.into_inner()));
    if files.is_empty() {
        return;
    }
    let per_thread = files.len().div_ceil(FLUSH_THREADS);
    std::thread::scope(|s| {
        for chunk in files.chunks(per_thread) {
            s.spawn(move || {
                for f in chunk {
                    f.sync_all().ok();
                }
            });
        }
    });
}

fn write_via_temporary(path: &Path, bytes: &[u8], flush: bool) -> Result<File> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("out");
    let prefix = format!(".{name}.");
    let mut b = tempfile::Builder::new();
    b.prefix(&prefix).suffix(".partial");
    // Mode 0666 for `open`, which the umask then restricts as for any file
    // a program creates; a temporary file's own 0600 would keep the results
    // from everyone else on a shared cluster.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        b.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let mut tmp = b.tempfile_in(dir).with_context(|| {
        format!(
            "creating a temporary file for {} in {}",
            path.display(),
            dir.display()
        )
    })?;
    tmp.write_all(bytes)
        .with_context(|| format!("writing {}", tmp.path().display()))?;
    if flush {
        tmp.as_file().sync_all().ok();
    }
    tmp.persist(path)
        .map_err(|e| e.error)
        .with_context(|| format!("renaming the temporary file to {}", path.display()))
}

/// Creates `path` for writing, never through an existing entry: a stale file
/// or symlink there is removed first (a link itself, never its target), then
/// the file is created exclusively.
pub fn create_fresh(path: &Path) -> Result<File> {
    let open = || OpenOptions::new().write(true).create_new(true).open(path);
    match open() {
        Ok(f) => Ok(f),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            std::fs::remove_file(path)
                .with_context(|| format!("removing the stale {}", path.display()))?;
            open().with_context(|| format!("creating {}", path.display()))
        }
        Err(e) => Err(e).with_context(|| format!("creating {}", path.display())),
    }
}

/// An exclusive lock on an output folder, held until dropped (the OS releases
/// it when the process ends, also on a crash). A second writer is refused.
pub struct OutputLock {
    _file: File,
    pub path: PathBuf,
}

impl OutputLock {
    pub const FILE: &'static str = ".musclespace.lock";

    /// Creates `dir` if needed and locks it, or says who holds it.
    pub fn acquire(dir: &Path) -> Result<OutputLock> {
        if let Ok(m) = std::fs::symlink_metadata(dir) {
            if m.file_type().is_symlink() && !dir.exists() {
                let target = std::fs::read_link(dir).unwrap_or_default();
                crate::bail!(
                    "--out {} is a symlink to {}, which does not exist; create it or choose another folder",
                    dir.display(),
                    target.display()
                );
            }
        }
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let path = dir.join(Self::FILE);
        match try_lock_file(&path)? {
            Some(file) => Ok(OutputLock { _file: file, path }),
            None => crate::bail!(
                "{} is in use: another musclespace process is writing there (it holds {}); \
                 wait for it or choose another --out",
                dir.display(),
                path.display()
            ),
        }
    }
}

/// Opens (creating) `path` and takes an exclusive OS lock on it without
/// waiting: `None` when another process (or another handle) holds it. The
/// lock is released when the file is closed, also when the process dies.
pub fn try_lock_file(path: &Path) -> Result<Option<File>> {
    if std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_symlink()) {
        std::fs::remove_file(path)
            .with_context(|| format!("removing the symlink {}", path.display()))?;
    }
    let file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .with_context(|| format!("opening the lock file {}", path.display()))?;
    match file.try_lock() {
        Ok(()) => Ok(Some(file)),
        Err(std::fs::TryLockError::WouldBlock) => Ok(None),
        Err(std::fs::TryLockError::Error(e)) => {
            Err(e).with_context(|| format!("locking {}", path.display()))
        }
    }
}

/// Refuses (without `force`) a folder whose `run.json` says another command
/// wrote it, for commands that add their own files to a folder instead of
/// claiming it whole.
pub fn refuse_other_command(dir: &Path, command: &str, force: bool) -> Result<()> {
    let manifest: Option<serde_json::Value> = std::fs::read(dir.join(RUN_MANIFEST))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    match manifest {
        Some(m) if m["command"] != command && !force => crate::bail!(
            "{} holds the output of `{}` ({RUN_MANIFEST}); choose another folder, or pass --force \
             to add to it",
            dir.display(),
            m["command"].as_str().unwrap_or("?")
        ),
        _ => Ok(()),
    }
}

/// `run.json`: which command and config a folder holds, and whether it finished.
pub const RUN_MANIFEST: &str = "run.json";

/// FNV-1a 64 of the config text (identifies "the same config").
pub fn config_hash(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// Makes `dir` this command's own output folder, before anything is written:
/// an empty folder is taken; a previous run of the same command and config
/// (its `run.json`) is replaced whole, so no stale file survives; another
/// musclespace output is replaced only with `force`; a folder with files
/// musclespace did not write (no `run.json`) is refused. Writes `run.json`
/// with status `partial`; [`finish_output`] marks it `complete`.
pub fn claim_output(
    dir: &Path,
    command: &str,
    config_text: &str,
    seed: Option<u64>,
    force: bool,
) -> Result<()> {
    for p in check_claim(dir, command, config_text, force)? {
        let res = match std::fs::symlink_metadata(&p) {
            Ok(md) if md.is_dir() => std::fs::remove_dir_all(&p),
            _ => std::fs::remove_file(&p),
        };
        res.with_context(|| format!("removing the previous {}", p.display()))?;
    }
    write_manifest(dir, command, &config_hash(config_text), seed, "partial")
}

/// What [`claim_output`] would refuse, without touching the folder; the
/// entries it would remove otherwise (a command that works long before it
/// writes checks first, and claims only when it has its results).
pub fn check_claim(
    dir: &Path,
    command: &str,
    config_text: &str,
    force: bool,
) -> Result<Vec<PathBuf>> {
    let entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().is_some_and(|n| n != OutputLock::FILE))
        .collect();
    let hash = config_hash(config_text);
    if !entries.is_empty() {
        let manifest: Option<serde_json::Value> = std::fs::read(dir.join(RUN_MANIFEST))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok());
        let Some(m) = manifest else {
            let names: Vec<String> = entries
                .iter()
                .take(5)
                .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
                .collect();
            crate::bail!(
                "{} is not empty ({}{}) and holds no {RUN_MANIFEST}, so musclespace did not write it; \
                 choose an empty or new folder",
                dir.display(),
                names.join(", "),
                if entries.len() > 5 { ", …" } else { "" }
            );
        };
        let same = m["command"] == command && m["config_hash"] == hash.as_str();
        if !same && !force {
            crate::bail!(
                "{} holds the output of another config or command ({} of config {}); \
                 choose another folder, or pass --force to replace it whole",
                dir.display(),
                m["command"].as_str().unwrap_or("?"),
                m["config_hash"].as_str().unwrap_or("?")
            );
        }
    }
    Ok(entries)
}

fn write_manifest(
    dir: &Path,
    command: &str,
    hash: &str,
    seed: Option<u64>,
    status: &str,
) -> Result<()> {
    let mut text = serde_json::to_string_pretty(&serde_json::json!({
            "command": command,
            "config_hash": hash,
            "seed": seed,
            "version": env!("CARGO_PKG_VERSION"),
            "status": status,
    }))
    .expect("serialisable");
    text.push('\n');
    write_durable(&dir.join(RUN_MANIFEST), text.as_bytes())
}

/// Marks the folder's `run.json` `complete` (or `partial`, e.g. skipped frames).
pub fn finish_output(
    dir: &Path,
    command: &str,
    config_text: &str,
    seed: Option<u64>,
    complete: bool,
) -> Result<()> {
    let status = if complete { "complete" } else { "partial" };
    flush_written();
    write_manifest(dir, command, &config_hash(config_text), seed, status)
}

/// CSV with header `time,<names...>`, one row per frame. Values use Rust's
/// shortest round-trip formatting; NaN marks a value that was not solved.
pub fn frame_table(times: &[f64], names: &[String], rows: &[Vec<f64>]) -> String {
    let mut s = String::from("time");
    for n in names {
        s.push(',');
        s.push_str(n);
    }
    s.push('\n');
    for (t, r) in times.iter().zip(rows) {
        s.push_str(&format!("{t:?}"));
        for v in r {
            s.push(',');
            s.push_str(&format!("{v:?}"));
        }
        s.push('\n');
    }
    s
}

pub fn write_frame_table(
    path: &Path,
    times: &[f64],
    names: &[String],
    rows: &[Vec<f64>],
) -> Result<()> {
    write_atomic(path, frame_table(times, names, rows).as_bytes())
}

pub fn write_json(path: &Path, v: &serde_json::Value) -> Result<()> {
    let mut s = serde_json::to_string_pretty(v).expect("serialisable");
    s.push('\n');
    write_atomic(path, s.as_bytes())
}

/// Reads a table written by [`frame_table`] back: (names, times, rows).
pub fn read_frame_table(path: &Path) -> Result<(Vec<String>, Vec<f64>, Vec<Vec<f64>>)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header = lines
        .next()
        .with_context(|| format!("{}: empty", path.display()))?;
    let names: Vec<String> = header.split(',').skip(1).map(str::to_string).collect();
    let mut times = Vec::new();
    let mut rows = Vec::new();
    for (i, l) in lines.enumerate() {
        let vals: Vec<f64> = l
            .split(',')
            .map(|v| v.parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(|| format!("{}: row {} is not numeric", path.display(), i + 1))?;
        times.push(vals[0]);
        rows.push(vals[1..].to_vec());
    }
    Ok((names, times, rows))
}

/// A CSV cell: quoted (inner quotes as ') when it holds a comma, quote or
/// newline.
pub fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "'"))
    } else {
        s.to_string()
    }
}
