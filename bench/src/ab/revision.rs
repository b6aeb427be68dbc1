//! A revision to measure: resolved to a commit id, built once, cached by
//! that id.
//!
//! The source of a commit is exported with `git archive` into one fixed
//! folder, `<build-dir>/src`, and built there with its own
//! `Cargo.lock` (`--locked`) into `<build-dir>/target`; the `bench`
//! executable is kept as `<build-dir>/bin/<commit>/bench`. One fixed source
//! folder keeps the dependencies' build artefacts valid from one revision
//! to the next, so a new revision rebuilds only the workspace's own crates.
//! `git archive` works for any repository (a temporary clone's too) and
//! leaves nothing registered in it, unlike a worktree. A lock file keeps
//! two gates from building into the same folder at once.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// Why a revision cannot be measured (the gate exits 2).
#[derive(Debug, thiserror::Error)]
pub enum RevisionError {
    /// Not inside a git repository, or git is missing.
    #[error("`bench ci --against` needs a git repository: {0}")]
    NoRepository(String),
    /// The name resolves to nothing.
    #[error("unknown revision {name:?}: {why}")]
    Unknown {
        /// As given.
        name: String,
        /// What git said.
        why: String,
    },
    /// It names an object that is not a commit.
    #[error("{name:?} is a {kind}, not a commit")]
    NotACommit {
        /// As given.
        name: String,
        /// What git says it is.
        kind: String,
    },
    /// Its source could not be exported.
    #[error("cannot export {commit}: {why}")]
    Export {
        /// Commit id.
        commit: String,
        /// Why.
        why: String,
    },
    /// It does not build.
    #[error("revision {commit} does not build (cargo build --release --locked -p bench failed; its log: {log})")]
    Build {
        /// Commit id.
        commit: String,
        /// The build log.
        log: PathBuf,
    },
    /// Its bench has no `gate-side` command.
    #[error("revision {commit} predates `bench ci --against` (its bench has no gate-side command); choose a newer base")]
    TooOld {
        /// Commit id.
        commit: String,
    },
    /// I/O on the build folder.
    #[error("build folder {path}: {source}")]
    Io {
        /// Where.
        path: PathBuf,
        /// What.
        source: std::io::Error,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RevisionError + '_ {
    move |source| RevisionError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn git(repo: &Path, args: &[&str]) -> Result<String, String> {
    let out = Command::new("git")
        .arg("-C")
        .arg(repo)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("cannot run git: {e}"))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).trim().to_string())
    }
}

/// The top folder of the repository that holds `dir`.
pub fn repository_of(dir: &Path) -> Result<PathBuf, RevisionError> {
    git(dir, &["rev-parse", "--show-toplevel"])
        .map(PathBuf::from)
        .map_err(RevisionError::NoRepository)
}

/// The commit id `name` stands for: a commit, a tag, `HEAD~1`, anything
/// `git rev-parse` takes, or `merge-base:REF` for `git merge-base HEAD REF`
/// (where a branch forked from REF, e.g. `merge-base:origin/main`).
pub fn resolve(repo: &Path, name: &str) -> Result<String, RevisionError> {
    if let Some(other) = name
        .strip_prefix("merge-base:")
        .filter(|o| !o.starts_with('-'))
    {
        let id =
            git(repo, &["merge-base", "HEAD", other]).map_err(|why| RevisionError::Unknown {
                name: name.into(),
                why: format!("git merge-base HEAD {other}: {why}"),
            })?;
        return resolve(repo, &id);
    }
    let id = git(
        repo,
        &["rev-parse", "--verify", "--quiet", "--end-of-options", name],
    )
    .ok()
    .filter(|s| !s.is_empty())
    .ok_or_else(|| RevisionError::Unknown {
        name: name.into(),
        why: "git rev-parse finds no such object".into(),
    })?;
    let kind = git(repo, &["cat-file", "-t", &id]).map_err(|why| RevisionError::Unknown {
        name: name.into(),
        why,
    })?;
    match kind.as_str() {
        "commit" => Ok(id),
        "tag" => git(
            repo,
            &["rev-parse", "--verify", &format!("{id}^{{commit}}")],
        )
        .map_err(|_| RevisionError::NotACommit {
            name: name.into(),
            kind: "tag of a non-commit".into(),
        }),
        _ => Err(RevisionError::NotACommit {
            name: name.into(),
            kind,
        }),
    }
}

/// Built revisions kept in the cache (the most recently used); each is
/// about 75 MB.
pub const CACHED_BUILDS: usize = 6;

/// Where a built revision's executable is kept.
pub fn cached_binary(build_dir: &Path, commit: &str) -> PathBuf {
    build_dir.join("bin").join(commit).join("bench")
}

/// The `bench` executable of `commit`, built on first use (progress on stderr).
pub fn build(repo: &Path, commit: &str, build_dir: &Path) -> Result<PathBuf, RevisionError> {
    let bin = cached_binary(build_dir, commit);
    if bin.exists() {
        eprintln!(
            "bench ci: base build of {} cached at {}",
            short(commit),
            bin.display()
        );
        return Ok(bin);
    }
    std::fs::create_dir_all(build_dir).map_err(io(build_dir))?;
    let lock_path = build_dir.join("lock");
    let lock = File::create(&lock_path).map_err(io(&lock_path))?;
    lock.lock().map_err(io(&lock_path))?;
    if bin.exists() {
        return Ok(bin); // built by another gate while this one waited
    }
    let src = build_dir.join("src");
    export(repo, commit, &src)?;
    let log_path = build_dir.join(format!("build-{}.log", short(commit)));
    eprintln!(
        "bench ci: building {} (cargo build --release --locked -p bench in {}; log {})",
        short(commit),
        src.display(),
        log_path.display()
    );
    let log = File::create(&log_path).map_err(io(&log_path))?;
    let status = Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()))
        .current_dir(&src)
        .args([
            "build",
            "--release",
            "--locked",
            "-p",
            "bench",
            "--target-dir",
        ])
        .arg(build_dir.join("target"))
        .env("PUMA_BUILD_ID", commit)
        .stdin(Stdio::null())
        .stdout(Stdio::from(log.try_clone().map_err(io(&log_path))?))
        .stderr(Stdio::from(log))
        .status()
        .map_err(io(&src))?;
    if !status.success() {
        return Err(RevisionError::Build {
            commit: commit.into(),
            log: log_path,
        });
    }
    let built = build_dir.join("target/release/bench");
    let parent = bin.parent().expect("bin has a folder");
    std::fs::create_dir_all(parent).map_err(io(parent))?;
    let partial = parent.join("bench.partial");
    std::fs::copy(&built, &partial).map_err(io(&built))?;
    std::fs::rename(&partial, &bin).map_err(io(&bin))?;
    touch(&bin);
    prune(&build_dir.join("bin"), CACHED_BUILDS);
    Ok(bin)
}

/// Marks a cached build as just used (its modification time).
fn touch(bin: &Path) {
    if let Ok(f) = File::options().append(true).open(bin) {
        let _ = f.set_modified(std::time::SystemTime::now());
    }
}

/// Removes all but the `keep` most recently used builds under `bins`.
pub fn prune(bins: &Path, keep: usize) {
    let Ok(entries) = std::fs::read_dir(bins) else {
        return;
    };
    let mut builds: Vec<(std::time::SystemTime, PathBuf)> = entries
        .filter_map(|e| {
            let dir = e.ok()?.path();
            let used = std::fs::metadata(dir.join("bench")).ok()?.modified().ok()?;
            Some((used, dir))
        })
        .collect();
    builds.sort_by_key(|b| std::cmp::Reverse(b.0));
    for (_, dir) in builds.into_iter().skip(keep) {
        let _ = std::fs::remove_dir_all(dir);
    }
}

/// Replaces `src` with the tree of `commit`, every file dated now.
fn export(repo: &Path, commit: &str, src: &Path) -> Result<(), RevisionError> {
    let fail = |why: String| RevisionError::Export {
        commit: commit.into(),
        why,
    };
    if src.exists() {
        std::fs::remove_dir_all(src).map_err(io(src))?;
    }
    std::fs::create_dir_all(src).map_err(io(src))?;
    let mut archive = Command::new("git")
        .arg("-C")
        .arg(repo)
        .args(["archive", "--format=tar", commit])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| fail(format!("cannot run git archive: {e}")))?;
    // `-m`: the files get the time of extraction, not the commit's. With
    // the commit's, a revision older than the last one built would look
    // older than the artefacts already in the target folder, and cargo would
    // keep the previous revision's build.
    let tar = Command::new("tar")
        .args(["-x", "-m"])
        .arg("-C")
        .arg(src)
        .stdin(archive.stdout.take().expect("piped"))
        .output()
        .map_err(|e| fail(format!("cannot run tar: {e}")))?;
    let archived = archive
        .wait_with_output()
        .map_err(|e| fail(e.to_string()))?;
    if !archived.status.success() || !tar.status.success() {
        return Err(fail(format!(
            "{}{}",
            String::from_utf8_lossy(&archived.stderr),
            String::from_utf8_lossy(&tar.stderr)
        )));
    }
    Ok(())
}

/// Whether `bin` has the `gate-side` command that an A/B round needs.
pub fn check_supports_ab(bin: &Path, commit: &str) -> Result<(), RevisionError> {
    let ok = Command::new(bin)
        .args(["gate-side", "--help"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map_err(io(bin))?
        .success();
    if ok {
        Ok(())
    } else {
        Err(RevisionError::TooOld {
            commit: commit.into(),
        })
    }
}

/// The first 10 hex digits, for messages.
pub fn short(commit: &str) -> &str {
    &commit[..commit.len().min(10)]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn here() -> PathBuf {
        repository_of(Path::new(env!("CARGO_MANIFEST_DIR"))).unwrap()
    }

    #[test]
    fn names_resolve_to_commits_and_everything_else_is_refused_with_the_reason() {
        let repo = here();
        let head = resolve(&repo, "HEAD").unwrap();
        assert_eq!(head.len(), 40);
        assert_eq!(resolve(&repo, "merge-base:HEAD").unwrap(), head);
        let e = resolve(&repo, "merge-base:no-such-ref").unwrap_err();
        assert!(e.to_string().contains("unknown revision"), "{e}");
        let e = resolve(&repo, "HEAD^{tree}").unwrap_err();
        assert!(e.to_string().contains("is a tree, not a commit"), "{e}");
        let e = resolve(&repo, "--all").unwrap_err();
        assert!(e.to_string().contains("unknown revision"), "{e}");
        let e = repository_of(&std::env::temp_dir()).unwrap_err();
        assert!(e.to_string().contains("needs a git repository"), "{e}");
    }

    #[test]
    fn the_cache_keeps_the_most_recently_used_builds() {
        let bins = std::env::temp_dir().join(format!("ab-prune-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&bins);
        let t0 = std::time::SystemTime::now() - std::time::Duration::from_secs(100);
        for i in 0..5u64 {
            let d = bins.join(format!("c{i}"));
            std::fs::create_dir_all(&d).unwrap();
            let f = File::create(d.join("bench")).unwrap();
            f.set_modified(t0 + std::time::Duration::from_secs(i * 10))
                .unwrap();
        }
        touch(&bins.join("c0/bench")); // used just now: the newest
        prune(&bins, 3);
        let mut left: Vec<String> = std::fs::read_dir(&bins)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        left.sort();
        assert_eq!(left, ["c0", "c3", "c4"]);
    }
}
