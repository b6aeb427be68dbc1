//! Files that are never left half-written.

use std::io::Write;
use std::path::Path;

/// Writes a file atomically: a temporary beside it, fsync, rename over the
/// target, fsync of the folder. A crash leaves the old file or the new one,
/// never a mix; a failed write (disk full) leaves the old file and no
/// temporary.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    replace_atomic(path, "tmp", |tmp| {
        let mut f = std::fs::File::create(tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })
}

/// Writes `path` atomically through `write`, which must fill the temporary
/// it is given (named `<name>.<tmp_suffix>`, beside the target; a writer that
/// picks its format from the extension can be given e.g. `tmp.png`). On any
/// error the temporary is removed and the old file is left as it was.
pub fn replace_atomic(
    path: &Path,
    tmp_suffix: &str,
    write: impl FnOnce(&Path) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let mut tmp_name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    tmp_name.push(".");
    tmp_name.push(tmp_suffix);
    let tmp = path.with_file_name(tmp_name);
    let result = write(&tmp)
        .and_then(|()| std::fs::File::open(&tmp)?.sync_all())
        .and_then(|()| std::fs::rename(&tmp, path));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return result;
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
    }
    Ok(())
}

/// What went wrong with `path`, for a message: the OS's words and, when it
/// refused access, who owns the file (or, if it does not exist, its
/// folder) and with which mode: another user's file says so.
pub fn io_reason(path: &Path, e: &std::io::Error) -> String {
    use std::os::unix::fs::MetadataExt;
    if e.kind() != std::io::ErrorKind::PermissionDenied {
        return e.to_string();
    }
    let owned = std::iter::once(path)
        .chain(path.ancestors().skip(1))
        .find_map(|p| std::fs::symlink_metadata(p).ok().map(|m| (p, m)));
    match owned {
        Some((p, m)) => {
            let uid = m.uid();
            let owner = crate::sys::user_name(uid).unwrap_or_else(|| uid.to_string());
            let mode = m.mode() & 0o7777;
            format!(
                "{e}: {} belongs to {owner} (uid {uid}), mode {mode:04o}",
                p.display()
            )
        }
        None => e.to_string(),
    }
}

/// Writes a process's report: to standard output when `path` is `-` (how
/// the bench harness collects it, through a pipe, so that a full disk cannot
/// lose it), otherwise atomically to the file.
pub fn write_report(path: &Path, text: &str) -> std::io::Result<()> {
    if path.as_os_str() == "-" {
        let mut out = std::io::stdout().lock();
        out.write_all(text.as_bytes())?;
        out.write_all(b"\n")?;
        out.flush()
    } else {
        write_atomic(path, text.as_bytes())
    }
}

/// Bytes available to an unprivileged writer on the file system holding `path`.
pub fn free_bytes(path: &Path) -> std::io::Result<u64> {
    let st = rustix::fs::statvfs(path)?;
    Ok(st.f_bavail * st.f_frsize)
}

/// An append-only file of lines, rotated to `<name>.1` once it holds
/// `keep` lines (0: never rotated), so the two hold at most 2 × `keep` lines
/// between them. Lines already in the file (a restart) count.
#[derive(Debug)]
pub struct RotatingLines {
    path: std::path::PathBuf,
    file: std::fs::File,
    keep: u64,
    lines: u64,
    rotations: u32,
}

impl RotatingLines {
    /// Opens (or creates) `path` for appending.
    pub fn open(path: &Path, keep: u64) -> std::io::Result<Self> {
        let lines = match std::fs::read(path) {
            Ok(b) => b.iter().filter(|&&c| c == b'\n').count() as u64,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
            Err(e) => return Err(e),
        };
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)?;
        Ok(RotatingLines {
            path: path.to_path_buf(),
            file,
            keep,
            lines,
            rotations: 0,
        })
    }

    /// Appends one line (and flushes), rotating first when the file is full.
    pub fn append(&mut self, line: &str) -> std::io::Result<()> {
        if self.keep > 0 && self.lines >= self.keep {
            let mut old = self.path.as_os_str().to_os_string();
            old.push(".1");
            std::fs::rename(&self.path, &old)?;
            self.file = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&self.path)?;
            self.lines = 0;
            self.rotations += 1;
        }
        writeln!(self.file, "{line}")?;
        self.file.flush()?;
        self.lines += 1;
        Ok(())
    }

    /// Rotations so far.
    pub fn rotations(&self) -> u32 {
        self.rotations
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn replaces_and_leaves_no_temporary() {
        let p = std::env::temp_dir().join(format!("atomic-{}.json", std::process::id()));
        super::write_atomic(&p, b"one").unwrap();
        super::write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        assert!(!p
            .with_file_name(format!("atomic-{}.json.tmp", std::process::id()))
            .exists());
    }

    #[test]
    fn failed_write_keeps_the_old_file_and_no_temporary() {
        let p = std::env::temp_dir().join(format!("atomic-fail-{}.json", std::process::id()));
        super::write_atomic(&p, b"old").unwrap();
        let e = super::replace_atomic(&p, "tmp", |tmp| {
            std::fs::write(tmp, b"half")?;
            Err(std::io::Error::from_raw_os_error(libc::ENOSPC))
        })
        .unwrap_err();
        assert_eq!(e.raw_os_error(), Some(libc::ENOSPC));
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert!(!p
            .with_file_name(format!("atomic-fail-{}.json.tmp", std::process::id()))
            .exists());
        assert!(super::free_bytes(&std::env::temp_dir()).unwrap() > 0);
        let _ = std::fs::remove_file(&p);
    }

    #[test]
    fn rotated_lines_stay_within_two_files_of_keep_lines_across_reopens() {
        let dir = std::env::temp_dir().join(format!("rotate-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("trials.jsonl");
        let count =
            |p: &std::path::Path| std::fs::read_to_string(p).map_or(0, |t| t.lines().count());
        let mut f = super::RotatingLines::open(&p, 10).unwrap();
        for i in 0..25 {
            f.append(&format!("line {i}")).unwrap();
        }
        assert_eq!(f.rotations(), 2);
        drop(f);
        // A restart continues the count of the file it finds.
        let mut f = super::RotatingLines::open(&p, 10).unwrap();
        for i in 25..31 {
            f.append(&format!("line {i}")).unwrap();
        }
        assert_eq!(f.rotations(), 1);
        let old = dir.join("trials.jsonl.1");
        assert_eq!((count(&p), count(&old)), (1, 10));
        assert!(std::fs::read_to_string(&p).unwrap().starts_with("line 30"));
        assert!(std::fs::read_to_string(&old)
            .unwrap()
            .starts_with("line 20"));
        // keep = 0: one file, never rotated.
        let q = dir.join("all.jsonl");
        let mut f = super::RotatingLines::open(&q, 0).unwrap();
        for i in 0..25 {
            f.append(&format!("line {i}")).unwrap();
        }
        assert_eq!((f.rotations(), count(&q)), (0, 25));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
