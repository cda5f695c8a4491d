//! A small tmpfs for disk-full tests (needs the right to mount; tests that
//! use it skip, saying so, where it cannot be mounted).

use std::path::{Path, PathBuf};
use std::process::Command;

pub struct Tmpfs {
    dir: tempfile::TempDir,
}

impl Tmpfs {
    /// Mounts a tmpfs of `bytes`, or says why not and returns None.
    pub fn mount(bytes: u64) -> Option<Tmpfs> {
        let dir = tempfile::tempdir().ok()?;
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={bytes}"), "tmpfs"])
            .arg(dir.path())
            .output();
        match out {
            Ok(o) if o.status.success() => Some(Tmpfs { dir }),
            Ok(o) => {
                eprintln!(
                    "skipped: cannot mount a tmpfs ({})",
                    String::from_utf8_lossy(&o.stderr).trim()
                );
                None
            }
            Err(e) => {
                eprintln!("skipped: cannot run mount ({e})");
                None
            }
        }
    }

    pub fn path(&self) -> &Path {
        self.dir.path()
    }

    fn filler(&self) -> PathBuf {
        self.path().join("filler")
    }

    /// Fills the file system until `keep` bytes are free (or it is full, when
    /// another process writes at the same time).
    pub fn fill_leaving(&self, keep: u64) {
        use std::io::Write;
        let free = musclespace::resources::free_disk(self.path()).expect("statvfs");
        let mut n = free.saturating_sub(keep) as usize;
        let mut f = std::fs::File::create(self.filler()).unwrap();
        let block = vec![1u8; 1 << 20];
        while n > 0 {
            let k = n.min(block.len());
            match f.write_all(&block[..k]) {
                Ok(()) => n -= k,
                Err(e) if e.kind() == std::io::ErrorKind::StorageFull => break,
                Err(e) => panic!("filling the tmpfs: {e}"),
            }
        }
        let _ = f.sync_all();
        let left = musclespace::resources::free_disk(self.path()).unwrap();
        assert!(left <= keep + (1 << 20), "{left} bytes left");
    }

    pub fn unfill(&self) {
        std::fs::remove_file(self.filler()).unwrap();
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.dir.path()).status();
    }
}
