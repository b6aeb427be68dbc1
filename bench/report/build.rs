//! Embeds `git describe` of the build, so that every report says which
//! commit measured it (`bench trend` orders by it).

fn main() {
    println!("cargo:rerun-if-env-changed=PUMA_BUILD_ID");
    // `bench ci --against` builds an exported tree, which has no .git: it
    // names the commit itself.
    if let Ok(id) = std::env::var("PUMA_BUILD_ID") {
        println!(
            "cargo:rustc-env=PUMA_GIT_DESCRIBE={}",
            &id[..id.len().min(10)]
        );
        return;
    }
    let commit = git(&["describe", "--always", "--tags"]).filter(|d| !d.is_empty());
    let describe = match (commit, dirty()) {
        (Some(d), Some(true)) => format!("{d}-dirty"),
        (Some(d), _) => d,
        (None, _) => "unknown".into(),
    };
    println!("cargo:rustc-env=PUMA_GIT_DESCRIBE={describe}");
    for p in ["../../.git/HEAD", "../../.git/index", "../../.git/refs"] {
        println!("cargo:rerun-if-changed={p}");
    }
}

/// What `git args` printed, trimmed; None when git fails.
fn git(args: &[&str]) -> Option<String> {
    std::process::Command::new("git")
        .args(args)
        // Read the index, never write it: see `dirty`.
        .env("GIT_OPTIONAL_LOCKS", "0")
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
}

/// Whether a tracked file differs from HEAD. `git status` with optional
/// locks off, not `git describe --dirty`: describe writes the refreshed
/// index back (as it does after every fresh checkout), the index is then
/// newer than this script's run, and the next cargo command would run it
/// and rebuild bench again.
fn dirty() -> Option<bool> {
    git(&["status", "--porcelain", "--untracked-files=no"]).map(|s| !s.is_empty())
}
