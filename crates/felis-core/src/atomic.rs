//! Atomic file writes: a reader sees the old file or the new one, never a part of either.
use crate::error::{Error, Result};
use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` atomically and durably: a temporary file beside it
/// (`.<name>.tmp<pid>`, as felis's Python writes do), flushed to disk, renamed over the target,
/// then the folder flushed so that the rename survives a power cut. A write killed midway
/// leaves the previous file whole and its temporary file, which the next write of `path`
/// removes.
pub fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    let io = |e: std::io::Error| Error::Io(format!("cannot write {}: {e}", path.display()));
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| Error::Io(format!("{} is not a file path", path.display())))?;
    let tmp = path.with_file_name(format!(".{name}.tmp{}", std::process::id()));
    remove_stale_temporaries(path, name);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io)?;
    sync_folder(path).map_err(io)
}

/// Deletes the temporary files that writes of `path` by processes no longer running left
/// (`.<name>.tmp<pid>`, and `<name>.tmp<pid>` of earlier felis). A live process's one is
/// kept: it may be writing. Best effort: what cannot be listed or deleted stays.
fn remove_stale_temporaries(path: &Path, name: &str) {
    let Ok(entries) = std::fs::read_dir(folder_of(path)) else {
        return;
    };
    for entry in entries.flatten() {
        let file = entry.file_name();
        let Some(file) = file.to_str() else { continue };
        let stem = file.strip_prefix('.').unwrap_or(file);
        let pid = stem
            .strip_prefix(name)
            .and_then(|rest| rest.strip_prefix(".tmp"))
            .and_then(|digits| digits.parse::<u32>().ok());
        if pid.is_some_and(|pid| !running(pid)) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// Whether process `pid` runs, as /proc tells; without /proc only this process counts as
/// running (two processes saving to one path at once is not supported there).
fn running(pid: u32) -> bool {
    if pid == std::process::id() {
        return true; // its own temporary file is about to be overwritten anyway
    }
    let proc = Path::new("/proc");
    proc.join("self").exists() && proc.join(pid.to_string()).exists()
}

fn folder_of(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Flushes the folder of `path` (its entry for the file). Windows cannot open a folder as a
/// file, and some file systems cannot flush one (they say so with `InvalidInput` or
/// `Unsupported`): there the rename is as durable as the platform makes it.
fn sync_folder(path: &Path) -> std::io::Result<()> {
    use std::io::ErrorKind::{InvalidInput, Unsupported};
    let dir = folder_of(path);
    if !cfg!(unix) {
        return Ok(());
    }
    match std::fs::File::open(dir)?.sync_all() {
        Err(e) if matches!(e.kind(), InvalidInput | Unsupported) => Ok(()),
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_whole_and_leaves_no_temporary_file() {
        let dir = std::env::temp_dir().join(format!("felis-atomic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.bin");
        write(&path, b"first").unwrap();
        write(&path, b"second, longer").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second, longer");
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["a.bin"]);
        // Temporary files of killed writes of a.bin are removed (not those of other files,
        // nor of running processes: this one's pid is taken by the write itself).
        let dead = u32::MAX; // above any pid_max
        let stale = [format!(".a.bin.tmp{dead}"), format!("a.bin.tmp{dead}")];
        let kept = [format!(".b.bin.tmp{dead}"), ".a.bin.tmp1".to_string()];
        for n in stale.iter().chain(&kept) {
            std::fs::write(dir.join(n), b"partial").unwrap();
        }
        write(&path, b"third").unwrap();
        let mut names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names, [".a.bin.tmp1", &kept[0], "a.bin"]);
        // A folder that does not exist: an error naming the path, and nothing written.
        let err = write(&dir.join("missing").join("b.bin"), b"x").unwrap_err();
        assert!(err.to_string().contains("missing"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
