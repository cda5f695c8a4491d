//! The one way tests and benches reach the shared fixtures
//! (`../shared/fixtures` beside the repo, or `$MUSCLESPACE_SHARED/fixtures`).
//! A missing fixture skips the caller with a message, except under `CI=true`,
//! where it fails. With `MUSCLESPACE_SKIP_LOG` set, each skip appends a line
//! (`<test> <fixture>`) to that file, so a run can prove what it skipped.

use std::path::{Path, PathBuf};

/// The shared folder the fixtures are read from.
pub fn shared_dir() -> PathBuf {
    std::env::var_os("MUSCLESPACE_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| default_shared_dir())
}

/// `../shared` beside the repository: where the shipped configs point.
pub fn default_shared_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared")
}

/// `<shared>/fixtures/<name>`, or `None` after a skip message.
pub fn fixture(name: &str) -> Option<PathBuf> {
    let p = shared_dir().join("fixtures").join(name);
    if p.is_dir() {
        Some(p)
    } else {
        skip(&format!(
            "fixture {} not found (expected ../shared beside the repo, or MUSCLESPACE_SHARED)",
            p.display()
        ));
        None
    }
}

/// Skips the calling test (or panics under `CI=true`) with `why`.
pub fn skip(why: &str) {
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!("CI=true but {why}");
    }
    let test = std::thread::current()
        .name()
        .unwrap_or("(unnamed)")
        .to_string();
    eprintln!("SKIP {test}: {why}");
    if let Some(log) = std::env::var_os("MUSCLESPACE_SKIP_LOG") {
        use std::io::Write;
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
        {
            let _ = writeln!(f, "{test}\t{why}");
        }
    }
}
