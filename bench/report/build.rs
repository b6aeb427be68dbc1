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
    let describe = std::process::Command::new("git")
        .args(["describe", "--always", "--dirty", "--tags"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=PUMA_GIT_DESCRIBE={describe}");
    for p in ["../../.git/HEAD", "../../.git/index", "../../.git/refs"] {
        println!("cargo:rerun-if-changed={p}");
    }
}
