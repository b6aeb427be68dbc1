//! Every code-formatted Rust path in docs/ and the README names something
//! that exists: `crate::module::Item`, `module::Item` (any module of the
//! workspace by that name), a method as `Type::method`, a test as
//! `module::tests::name`. The check is textual (module files, `mod`
//! blocks, `pub use` re-exports, item definitions), so it needs no build
//! of the docs and runs in milliseconds.

use crate::support;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Crates outside the workspace that docs may name.
const EXTERNAL: &[&str] = &[
    "std",
    "core",
    "alloc",
    "iceoryx2",
    "zenoh",
    "zenoh_link_tls",
    "nalgebra",
    "serde",
    "serde_json",
    "tokio",
    "hdrhistogram",
    "core_affinity",
    "clap",
    "anyhow",
    "thiserror",
    "loom",
    "proptest",
    "mcap",
    "rustls",
    "libc",
    "rustix",
    "toml",
    "cargo",
    "quinn",
    // Primitive types.
    "u8",
    "u16",
    "u32",
    "u64",
    "usize",
    "i32",
    "i64",
    "f32",
    "f64",
];

/// Types of other crates that docs name by their type alone (`Type::method`).
const EXTERNAL_TYPES: &[&str] = &[
    "Listener",
    "Publisher",
    "Subscriber",
    "Notifier",
    "ChunkMutSharedState",
    "Node",
];

/// The `pub use` statements of a module, each expanded to its paths:
/// `pub use a::{b, c::d as e};` gives `a::b` and `a::c::d` (under `e`).
fn reexports(text: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for (at, _) in text.match_indices("pub use ") {
        let Some(end) = text[at..].find(';') else {
            continue;
        };
        let stmt: String = text[at + 8..at + end].split_whitespace().collect();
        expand(&stmt, &mut out);
    }
    out
}

fn expand(stmt: &str, out: &mut Vec<(String, String)>) {
    if let Some(open) = stmt.find('{') {
        let prefix = &stmt[..open];
        let inner = stmt[open + 1..]
            .strip_suffix('}')
            .unwrap_or(&stmt[open + 1..]);
        let mut depth = 0;
        let mut start = 0;
        for (i, c) in inner.char_indices() {
            match c {
                '{' => depth += 1,
                '}' => depth -= 1,
                ',' if depth == 0 => {
                    expand(&format!("{prefix}{}", &inner[start..i]), out);
                    start = i + 1;
                }
                _ => {}
            }
        }
        if start < inner.len() {
            expand(&format!("{prefix}{}", &inner[start..]), out);
        }
        return;
    }
    let (path, name) = match stmt.split_once("as") {
        Some((p, n)) if !n.is_empty() && !p.ends_with(':') => (p.to_string(), n.to_string()),
        _ => {
            let last = stmt.rsplit("::").next().unwrap_or(stmt).to_string();
            (stmt.to_string(), last)
        }
    };
    out.push((path, name));
}

/// The workspace's crates: identifier → the folder holding `lib.rs` (or `main.rs`).
fn crates(root: &Path) -> BTreeMap<String, PathBuf> {
    let mut out = BTreeMap::new();
    let mut manifests = Vec::new();
    for entry in walk(root, &|p| p.ends_with("Cargo.toml")) {
        manifests.push(entry);
    }
    for m in manifests {
        let text = std::fs::read_to_string(&m).unwrap();
        let Some(name) = text
            .lines()
            .skip_while(|l| l.trim() != "[package]")
            .find_map(|l| l.trim().strip_prefix("name = "))
        else {
            continue;
        };
        let src = m.parent().unwrap().join("src");
        if src.join("lib.rs").is_file() || src.join("main.rs").is_file() {
            out.insert(name.trim_matches('"').replace('-', "_"), src);
        }
    }
    out
}

/// Every file under `root` (target and hidden folders left out) that `keep` takes.
fn walk(root: &Path, keep: &dyn Fn(&Path) -> bool) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            let p = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') || name == "target" {
                continue;
            }
            if p.is_dir() {
                stack.push(p);
            } else if keep(&p) {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// A module's text: a file, or the body of a `mod name {` block in one.
#[derive(Clone)]
struct Module {
    file: PathBuf,
    text: String,
}

fn module_of_file(file: &Path) -> Module {
    Module {
        file: file.to_path_buf(),
        text: std::fs::read_to_string(file).unwrap_or_default(),
    }
}

/// The submodule `name` of `m`: `mod name;` beside it, or `mod name { ... }` inside.
fn submodule(m: &Module, name: &str) -> Option<Module> {
    let inline = format!("mod {name} {{");
    if let Some(at) = m.text.find(&inline) {
        return Some(Module {
            file: m.file.clone(),
            text: m.text[at..].to_string(),
        });
    }
    if !m.text.contains(&format!("mod {name};")) {
        return None;
    }
    let dir = match m.file.file_name().and_then(|f| f.to_str()) {
        Some("lib.rs" | "main.rs" | "mod.rs") => m.file.parent().unwrap().to_path_buf(),
        _ => m.file.with_extension(""),
    };
    [
        dir.join(format!("{name}.rs")),
        dir.join(name).join("mod.rs"),
    ]
    .into_iter()
    .find(|p| p.is_file())
    .map(|p| module_of_file(&p))
}

/// Does `m` define or re-export `name` (an item, a method, a variant, a field)?
fn defines(m: &Module, name: &str, all: &BTreeMap<String, PathBuf>, depth: usize) -> bool {
    let word = |t: &str| {
        t.match_indices(name).any(|(i, _)| {
            let before = t[..i].chars().last();
            let after = t[i + name.len()..].chars().next();
            let ident = |c: Option<char>| c.is_some_and(|c| c.is_alphanumeric() || c == '_');
            !ident(before) && !ident(after)
        })
    };
    let kinds = [
        "fn", "struct", "enum", "trait", "type", "const", "static", "mod", "union",
    ];
    if kinds
        .iter()
        .any(|k| m.text.contains(&format!("{k} {name}")) && word(&m.text))
    {
        return true;
    }
    if m.text.contains(&format!("macro_rules! {name}")) {
        return true;
    }
    let uses = reexports(&m.text);
    if uses.iter().any(|(_, n)| n == name) {
        return true;
    }
    // A glob re-export: look inside it.
    if depth < 4 {
        for (path, n) in &uses {
            if n != "*" {
                continue;
            }
            let path = path.trim_end_matches("::*");
            if let Some(target) = resolve_module(path, m, all, depth + 1) {
                if defines(&target, name, all, depth + 1) {
                    return true;
                }
            }
        }
    }
    false
}

/// The module a `use` path names, from `m`.
fn resolve_module(
    path: &str,
    m: &Module,
    all: &BTreeMap<String, PathBuf>,
    depth: usize,
) -> Option<Module> {
    let segs: Vec<&str> = path.split("::").collect();
    let (mut cur, rest) = match segs[0] {
        "crate" => (crate_root_of(&m.file, all)?, &segs[1..]),
        "self" => (m.clone(), &segs[1..]),
        s => (root_module(all.get(s)?), &segs[1..]),
    };
    for s in rest {
        cur = step(&cur, s, all, depth)?;
    }
    Some(cur)
}

fn root_module(src: &Path) -> Module {
    let lib = src.join("lib.rs");
    let file = if lib.is_file() {
        lib
    } else {
        src.join("main.rs")
    };
    module_of_file(&file)
}

fn crate_root_of(file: &Path, all: &BTreeMap<String, PathBuf>) -> Option<Module> {
    all.values()
        .filter(|src| file.starts_with(src))
        .max_by_key(|src| src.components().count())
        .map(|src| root_module(src))
}

/// One step down a path: a submodule, or a module re-exported under that name.
fn step(m: &Module, seg: &str, all: &BTreeMap<String, PathBuf>, depth: usize) -> Option<Module> {
    if let Some(sub) = submodule(m, seg) {
        return Some(sub);
    }
    if depth > 4 {
        return None;
    }
    for (path, name) in reexports(&m.text) {
        if name == seg {
            if let Some(t) = resolve_module(&path, m, all, depth + 1) {
                return Some(t);
            }
        }
    }
    None
}

/// Whether `path` names something in the workspace (None: an external crate's).
fn resolves(path: &str, all: &BTreeMap<String, PathBuf>, modules: &[PathBuf]) -> Option<bool> {
    let segs: Vec<&str> = path.split("::").collect();
    if segs[0].starts_with(|c: char| c.is_ascii_uppercase()) {
        return type_member(&segs, all, modules);
    }
    let starts: Vec<Module> = match all.get(segs[0]) {
        Some(src) => vec![root_module(src)],
        None => {
            let named: Vec<Module> = modules
                .iter()
                .filter(|p| {
                    p.file_stem().is_some_and(|s| s == segs[0])
                        || (p.ends_with("mod.rs")
                            && p.parent()
                                .unwrap()
                                .file_name()
                                .is_some_and(|d| d == segs[0]))
                })
                .map(|p| module_of_file(p))
                .chain(
                    modules
                        .iter()
                        .map(|p| module_of_file(p))
                        .filter_map(|m| submodule(&m, segs[0]).filter(|s| s.file == m.file)),
                )
                .collect();
            if named.is_empty() && EXTERNAL.contains(&segs[0]) {
                return None;
            }
            named
        }
    };
    let found = starts.iter().any(|start| {
        let mut cur = start.clone();
        let (last, middle) = segs[1..].split_last().expect("a path has two segments");
        for (i, s) in middle.iter().enumerate() {
            match step(&cur, s, all, 0) {
                Some(next) => cur = next,
                // `Type::method`: the type is here, the method is in this file.
                None if i == middle.len() - 1 && defines(&cur, s, all, 0) => break,
                None => return false,
            }
        }
        defines(&cur, last, all, 0)
    });
    Some(found)
}

/// `Type::member`: some file of the workspace defines the type and the member.
fn type_member(
    segs: &[&str],
    all: &BTreeMap<String, PathBuf>,
    modules: &[PathBuf],
) -> Option<bool> {
    let (ty, member) = (segs[0], segs[segs.len() - 1]);
    let mut defined = false;
    for p in modules {
        let m = module_of_file(p);
        let has_type = ["struct", "enum", "trait", "type", "union"]
            .iter()
            .any(|k| {
                m.text.contains(&format!("{k} {ty} "))
                    || m.text.contains(&format!("{k} {ty}<"))
                    || m.text.contains(&format!("{k} {ty};"))
                    || m.text.contains(&format!("{k} {ty} {{"))
            });
        if has_type {
            defined = true;
            if defines(&m, member, all, 0)
                || m.text.contains(&format!("{member}("))
                || m.text.contains(&format!("{member},"))
                || m.text.contains(&format!("{member} {{"))
            {
                return Some(true);
            }
        }
    }
    if !defined && EXTERNAL_TYPES.contains(&ty) {
        return None;
    }
    Some(false)
}

/// The code-formatted paths of a Markdown text: `a::b` spans whose
/// segments are Rust identifiers (optionally ending in `()`).
fn code_paths(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for (i, span) in text.split('`').enumerate() {
        if i % 2 == 0 {
            continue;
        }
        let p = span.trim_end_matches("()");
        let segs: Vec<&str> = p.split("::").collect();
        let ident = |s: &str| {
            !s.is_empty()
                && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                && !s.starts_with(|c: char| c.is_ascii_digit())
        };
        if segs.len() >= 2 && segs.iter().all(|s| ident(s)) {
            out.push(p.to_string());
        }
    }
    out
}

#[test]
fn every_rust_path_the_docs_name_exists() {
    let _shared = support::shared();
    let root = support::repo();
    let all = crates(&root);
    assert!(
        all.contains_key("bench_gate") && all.contains_key("loop_core"),
        "{all:?}"
    );
    let modules = walk(&root, &|p| p.extension().is_some_and(|e| e == "rs"));
    let docs: Vec<PathBuf> = walk(&root.join("docs"), &|p| {
        p.extension().is_some_and(|e| e == "md")
    })
    .into_iter()
    .filter(|p| !p.starts_with(root.join("docs/notes")))
    .chain([root.join("README.md")])
    .collect();
    let (mut checked, mut missing) = (0, Vec::new());
    for doc in &docs {
        let text = std::fs::read_to_string(doc).unwrap();
        for path in code_paths(&text) {
            match resolves(&path, &all, &modules) {
                None => {}
                Some(true) => checked += 1,
                Some(false) => missing.push(format!(
                    "{}: `{path}`",
                    doc.strip_prefix(&root).unwrap().display()
                )),
            }
        }
    }
    assert!(
        missing.is_empty(),
        "docs name {} Rust paths that do not exist:\n  {}",
        missing.len(),
        missing.join("\n  ")
    );
    assert!(
        checked >= 20,
        "only {checked} paths checked: is the extraction broken?"
    );
}

#[test]
fn the_symbol_check_refuses_a_path_that_moved() {
    let _shared = support::shared();
    let root = support::repo();
    let all = crates(&root);
    let modules = walk(&root, &|p| p.extension().is_some_and(|e| e == "rs"));
    let r = |p: &str| resolves(p, &all, &modules);
    assert_eq!(r("bench_gate::judge::TIMING_RULES"), Some(true));
    assert_eq!(r("bench::ab::judge::TIMING_RULES"), Some(false));
    assert_eq!(r("bench_report::side::SideReport"), Some(true));
    assert_eq!(r("bench::ab::side::SideReport"), Some(false));
    assert_eq!(
        r("loop_core::cycle::PlantCycle"),
        Some(true),
        "a re-exported module"
    );
    assert_eq!(r("thread_counters::tests"), Some(true), "an inline module");
    assert_eq!(r("zenoh_link_tls::unicast::LinkUnicastTls"), None);
}
