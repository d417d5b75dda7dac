//! Crash-safe file writes, in one place: every file a sacmrl process writes for another process
//! or for its own restart (checkpoints, the scheduler's state file, policy weights, ready and
//! discovery files) goes through [`write_atomic`] or [`write_atomic_with`].
//!
//! Design decisions:
//! - A write creates a temporary file with a unique name beside the target (`tempfile`, so two
//!   writers of the same file never share a temporary), writes it, fsyncs it, renames it over
//!   the target and fsyncs the directory. A reader, or a process killed at any instant, sees
//!   the old file or the new one, never a mix; after the directory fsync the new one survives
//!   a power loss too. A failed write (a full disk) leaves the old file and no temporary.
//! - Files get mode 0644 (what `std::fs::write` gives under the usual umask), so readers in
//!   other processes and containers of the same user keep working; secrets get 0600 from the
//!   start ([`write_atomic_private`]).
//! - Checksums are SHA-256 in lowercase hex ([`sha256_hex`], [`sha256_file`]): what checkpoint
//!   manifests record per file.
//! - Tests inject a failing disk with [`inject_write_failure`]: every write under a directory
//!   then fails with ENOSPC before touching it.
//!
//! Depends on `tempfile` and `sha2` only, so every crate can use it (`sacmrl-infer`,
//! `sacmrl-learner`, `sacmrl-train`, `sacmrl-runtime` and the services).

use std::fs::File;
use std::io::{self, Read as _, Write as _};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use sha2::{Digest as _, Sha256};

/// The directory a file lives in (`.` for a bare file name).
fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Directories under which writes fail (tests only; see [`inject_write_failure`]).
static FAILING: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// Makes every [`write_atomic`]/[`write_atomic_with`] under `dir` fail with ENOSPC (a full disk)
/// while `fail` is true, for tests of what a process does when its disk fills up.
#[doc(hidden)]
pub fn inject_write_failure(dir: &Path, fail: bool) {
    let mut f = FAILING.lock().unwrap_or_else(|p| p.into_inner());
    f.retain(|d| d != dir);
    if fail {
        f.push(dir.to_path_buf());
    }
}

fn injected_failure(path: &Path) -> io::Result<()> {
    let f = FAILING.lock().unwrap_or_else(|p| p.into_inner());
    if f.iter().any(|d| path.starts_with(d)) {
        // ENOSPC on Linux.
        return Err(io::Error::from_raw_os_error(28));
    }
    Ok(())
}

/// fsyncs directory `dir`, so that renames and creations in it survive a crash.
pub fn sync_dir(dir: &Path) -> io::Result<()> {
    File::open(dir)?.sync_all()
}

/// Writes `bytes` to `path` atomically and durably (see the crate docs). Creates the parent
/// directory when it is missing.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic_with(path, |f| f.write_all(bytes))
}

/// [`write_atomic`] for a file only its owner may read (mode 0600 from creation on: tokens,
/// keys, the discovery file that names them).
pub fn write_atomic_private(path: &Path, bytes: &[u8]) -> io::Result<()> {
    use std::os::unix::fs::PermissionsExt as _;
    write_atomic_mode(path, std::fs::Permissions::from_mode(0o600), |f| {
        f.write_all(bytes)
    })
}

/// [`write_atomic`] with the contents written by `write` into the temporary file.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut File) -> io::Result<()>,
) -> io::Result<()> {
    write_atomic_mode(path, permissions(), write)
}

fn write_atomic_mode(
    path: &Path,
    mode: std::fs::Permissions,
    write: impl FnOnce(&mut File) -> io::Result<()>,
) -> io::Result<()> {
    let (dir, mut tmp) = temporary_beside(path, mode, false)?;
    write(tmp.as_file_mut())?;
    tmp.as_file_mut().flush()?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    sync_dir(&dir)
}

/// [`write_atomic`] for a writer that takes a file path rather than a file (an image encoder
/// that picks its format by the extension): `write` writes the temporary path, which is in
/// `path`'s directory and ends with `path`'s extension; then fsync, rename, fsync of the
/// directory as for every other write.
pub fn write_atomic_via_path(
    path: &Path,
    write: impl FnOnce(&Path) -> io::Result<()>,
) -> io::Result<()> {
    let (dir, tmp) = temporary_beside(path, permissions(), true)?;
    write(tmp.path())?;
    File::open(tmp.path())?.sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    sync_dir(&dir)
}

/// A new temporary file with a unique name in `path`'s directory (created when missing):
/// `.<name>.XXXXXX.tmp`, or `.<stem>.XXXXXX.tmp.<extension>` with `keep_extension`. Also where
/// the test hook fails a write.
fn temporary_beside(
    path: &Path,
    mode: std::fs::Permissions,
    keep_extension: bool,
) -> io::Result<(PathBuf, tempfile::NamedTempFile)> {
    injected_failure(path)?;
    let dir = parent_dir(path);
    std::fs::create_dir_all(&dir)?;
    let no_name = || io::Error::new(io::ErrorKind::InvalidInput, "a file path has a name");
    let (name, suffix) = match (keep_extension, path.extension()) {
        (true, Some(ext)) => (
            path.file_stem().ok_or_else(no_name)?,
            format!(".tmp.{}", ext.to_string_lossy()),
        ),
        _ => (path.file_name().ok_or_else(no_name)?, ".tmp".to_owned()),
    };
    let tmp = tempfile::Builder::new()
        .prefix(&format!(".{}.", name.to_string_lossy()))
        .suffix(&suffix)
        .permissions(mode)
        .tempfile_in(&dir)?;
    Ok((dir, tmp))
}

/// Mode 0644 (the project runs on Linux only).
fn permissions() -> std::fs::Permissions {
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::Permissions::from_mode(0o644)
}

/// Renames `from` to `to` and fsyncs the directories of both.
pub fn rename_durably(from: &Path, to: &Path) -> io::Result<()> {
    std::fs::rename(from, to)?;
    let (a, b) = (parent_dir(from), parent_dir(to));
    sync_dir(&b)?;
    if a != b {
        sync_dir(&a)?;
    }
    Ok(())
}

/// SHA-256 of `bytes`, lowercase hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

/// SHA-256 of the file at `path`, lowercase hex.
pub fn sha256_file(path: &Path) -> io::Result<String> {
    let mut f = File::open(path)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hex(&hasher.finalize()))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_write_through_a_path_keeps_the_extension_and_the_old_file_on_failure() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("training.png");
        write_atomic_via_path(&file, |tmp| {
            assert_eq!(tmp.parent(), Some(dir.path()));
            assert_eq!(tmp.extension().and_then(|e| e.to_str()), Some("png"));
            std::fs::write(tmp, b"first")
        })
        .unwrap();
        let failed = write_atomic_via_path(&file, |tmp| {
            std::fs::write(tmp, b"half")?;
            Err(io::Error::other("encoder failed"))
        });
        assert!(failed.is_err());
        assert_eq!(std::fs::read(&file).unwrap(), b"first");
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("training.png")]);
    }

    #[test]
    fn a_write_replaces_the_file_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("sub/state.json");
        write_atomic(&file, b"one").unwrap();
        write_atomic(&file, b"two").unwrap();
        assert_eq!(std::fs::read(&file).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(dir.path().join("sub"))
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("state.json")]);
    }

    #[test]
    fn a_failed_write_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("state.json");
        write_atomic(&file, b"good").unwrap();
        // A writer that fails half-way (what a full disk does to `write`).
        let err = write_atomic_with(&file, |f| {
            f.write_all(b"half")?;
            Err(io::Error::from_raw_os_error(28))
        })
        .unwrap_err();
        assert_eq!(err.raw_os_error(), Some(28));
        assert_eq!(std::fs::read(&file).unwrap(), b"good");
        // The injected full disk, then the disk freed again.
        inject_write_failure(dir.path(), true);
        let err = write_atomic(&file, b"new").unwrap_err();
        assert_eq!(err.raw_os_error(), Some(28));
        assert_eq!(std::fs::read(&file).unwrap(), b"good");
        inject_write_failure(dir.path(), false);
        write_atomic(&file, b"new").unwrap();
        assert_eq!(std::fs::read(&file).unwrap(), b"new");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn concurrent_writers_of_one_file_never_collide() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("state.json");
        std::thread::scope(|s| {
            for t in 0..4u8 {
                let file = &file;
                s.spawn(move || {
                    for _ in 0..50 {
                        write_atomic(file, &[t; 4096]).unwrap();
                    }
                });
            }
        });
        let got = std::fs::read(&file).unwrap();
        assert_eq!(got.len(), 4096);
        assert!(got.iter().all(|&b| b == got[0]), "a mix of two writes");
    }

    #[test]
    fn sha256_of_known_inputs() {
        // FIPS 180-2 test vector.
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("f");
        std::fs::write(&file, b"abc").unwrap();
        assert_eq!(sha256_file(&file).unwrap(), sha256_hex(b"abc"));
    }
}
