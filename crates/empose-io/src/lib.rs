//! Output files for empose: one atomic writer and one overwrite policy, used by
//! every file the program writes. A write goes to a temporary file created
//! exclusively (a fresh random name, never a fixed `<out>.tmp` that an existing
//! symlink could redirect) in the output's folder, is flushed and synced, and is
//! renamed over the output only when complete, so a crash or a failed write
//! never leaves a half-written file or harms the one that was there. Only a
//! regular file is ever replaced: a symlink, folder, device or FIFO at the
//! output path is refused, with `--force` or without.
#![forbid(unsafe_code)]

use std::io::{self, Write};
use std::path::Path;

/// Why an output path cannot be written.
fn refuse(path: &Path, what: &str) -> io::Error {
    io::Error::new(io::ErrorKind::AlreadyExists, format!("{}: {what}", path.display()))
}

/// Checks that `path` may be written: nothing is there, or a regular file and
/// `force` is given. Anything else (a symlink, folder, device, FIFO) is refused.
pub fn check_output(path: &Path, force: bool) -> io::Result<()> {
    match std::fs::symlink_metadata(path) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(io::Error::new(e.kind(), format!("{}: {e}", path.display()))),
        Ok(m) if m.file_type().is_file() => {
            if force {
                Ok(())
            } else {
                Err(refuse(path, "exists; pass --force to overwrite it"))
            }
        }
        Ok(m) => Err(refuse(path, &format!("is a {}, not a regular file; refusing to replace it", kind(&m)))),
    }
}

fn kind(m: &std::fs::Metadata) -> &'static str {
    let t = m.file_type();
    if t.is_symlink() {
        "symbolic link"
    } else if t.is_dir() {
        "folder"
    } else {
        "special file (device, FIFO or socket)"
    }
}

/// Writes `path` atomically with `fill`, which writes through a buffer; an
/// existing regular file there is replaced (callers ask [`check_output`] first
/// where overwriting needs `--force`).
pub fn write_atomic(path: &Path, fill: impl FnOnce(&mut dyn Write) -> io::Result<()>) -> io::Result<()> {
    write_atomic_file(path, |file| {
        let mut w = io::BufWriter::new(file);
        fill(&mut w)?;
        w.flush()
    })
}

/// [`write_atomic`] for writers that need the file itself (to seek, as zip does).
pub fn write_atomic_file(path: &Path, fill: impl FnOnce(&std::fs::File) -> io::Result<()>) -> io::Result<()> {
    write_atomic_with(path, |file, _| fill(file))
}

/// [`write_atomic`] for libraries that write to a path: `fill` gets the
/// temporary file's path (a fresh regular file this process just created).
pub fn write_atomic_path(path: &Path, fill: impl FnOnce(&Path) -> io::Result<()>) -> io::Result<()> {
    write_atomic_with(path, |_, tmp| fill(tmp))
}

fn write_atomic_with(path: &Path, fill: impl FnOnce(&std::fs::File, &Path) -> io::Result<()>) -> io::Result<()> {
    let with_path = |e: io::Error| io::Error::new(e.kind(), format!("writing {}: {e}", path.display()));
    if let Ok(m) = std::fs::symlink_metadata(path) {
        if !m.file_type().is_file() {
            return Err(refuse(path, &format!("is a {}, not a regular file; refusing to replace it", kind(&m))));
        }
    }
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = tempfile::Builder::new()
        .prefix(&format!(".{name}."))
        .suffix(".tmp")
        .rand_bytes(RANDOM_LEN)
        .tempfile_in(dir)
        .map_err(with_path)?;
    fill(tmp.as_file(), tmp.path()).map_err(with_path)?;
    tmp.as_file().sync_all().map_err(with_path)?;
    // tempfile creates 0600; outputs are ordinary files.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(tmp.path(), std::fs::Permissions::from_mode(0o644)).map_err(with_path)?;
    }
    tmp.persist(path).map_err(|e| with_path(e.error))?;
    Ok(())
}

/// Whether `name` is a temporary of [`write_atomic`]: `.NAME.XXXXXX.tmp`.
fn is_temporary(name: &str) -> bool {
    let Some(inner) = name.strip_prefix('.').and_then(|n| n.strip_suffix(".tmp")) else { return false };
    inner.rsplit_once('.').is_some_and(|(stem, random)| {
        !stem.is_empty() && random.len() == RANDOM_LEN && random.chars().all(|c| c.is_ascii_alphanumeric())
    })
}

/// Random characters in a temporary's name.
const RANDOM_LEN: usize = 6;

/// Removes the temporaries that interrupted writes left in `dir` (a run that
/// was killed mid-write), for a resumed run; returns how many.
pub fn remove_stale_temporaries(dir: &Path) -> io::Result<usize> {
    let mut removed = 0;
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if is_temporary(&name) && entry.file_type()?.is_file() {
            std::fs::remove_file(entry.path())?;
            removed += 1;
        }
    }
    Ok(removed)
}

/// Writes `bytes` to `path` atomically.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic(path, |w| w.write_all(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_replace_regular_files_and_leave_no_temporaries() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("a.txt");
        write_bytes(&out, b"one").unwrap();
        assert!(check_output(&out, false).unwrap_err().to_string().contains("--force"));
        check_output(&out, true).unwrap();
        write_bytes(&out, b"two").unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, ["a.txt"]);
    }

    #[test]
    fn a_resumed_run_removes_only_the_temporaries_of_interrupted_writes() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("a.npz");
        // What a killed write leaves: the writer's own temporary.
        let mut tmp = tempfile::Builder::new();
        tmp.prefix(".a.npz.").suffix(".tmp").rand_bytes(RANDOM_LEN);
        let (_, left) = tmp.tempfile_in(dir.path()).unwrap().keep().unwrap();
        for keep in ["a.npz", ".hidden", "b.tmp", ".a.npz.tmp", ".x.toolong.tmp"] {
            std::fs::write(dir.path().join(keep), "mine").unwrap();
        }
        assert!(left.exists());
        assert_eq!(remove_stale_temporaries(dir.path()).unwrap(), 1);
        assert!(!left.exists() && out.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 5);
    }

    #[test]
    fn a_failed_write_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("a.txt");
        write_bytes(&out, b"kept").unwrap();
        let err = write_atomic(&out, |w| {
            w.write_all(b"half")?;
            Err(io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(err.to_string().contains("a.txt") && err.to_string().contains("disk full"), "{err}");
        assert_eq!(std::fs::read(&out).unwrap(), b"kept");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[cfg(unix)]
    #[test]
    fn symlinks_folders_and_fifos_are_never_replaced_or_followed() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("precious.txt");
        std::fs::write(&target, b"precious").unwrap();
        // A symlink at the output, and one where a fixed `<out>.tmp` would have gone.
        let link = dir.path().join("out.npz");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        std::os::unix::fs::symlink(&target, dir.path().join("out2.npz.tmp")).unwrap();
        for force in [false, true] {
            let err = check_output(&link, force).unwrap_err().to_string();
            assert!(err.contains("symbolic link") && err.contains("out.npz"), "{err}");
        }
        assert!(write_bytes(&link, b"x").unwrap_err().to_string().contains("symbolic link"));
        write_bytes(&dir.path().join("out2.npz"), b"new").unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"precious");
        let sub = dir.path().join("folder");
        std::fs::create_dir(&sub).unwrap();
        assert!(check_output(&sub, true).unwrap_err().to_string().contains("folder"));
        let fifo = dir.path().join("fifo");
        if std::process::Command::new("mkfifo").arg(&fifo).status().is_ok_and(|s| s.success()) {
            assert!(check_output(&fifo, true).unwrap_err().to_string().contains("special file"));
            assert!(write_bytes(&fifo, b"x").is_err());
        }
    }
}
