//! A page's Rust blocks for a build script: the first is a registered
//! component's file, the second its registration line. [`emit`] writes
//! them to `OUT_DIR` as a module and a `registry!(@table ...)` of that one
//! line, for a test to `include!`.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

use std::path::Path;

/// Writes `OUT_DIR/<out_file>`: the page's first Rust block as
/// `pub mod <module>`, and `registry!(@table <second block>)`. A page
/// without two blocks gives an empty module, which the test then fails to
/// compile against.
pub fn emit(page: &Path, module: &str, out_file: &str) {
    println!("cargo:rerun-if-changed={}", page.display());
    let text = std::fs::read_to_string(page).unwrap_or_default();
    let blocks = rust_blocks(&text);
    let (file, line) = match blocks.as_slice() {
        [file, line, ..] => (file.as_str(), line.as_str()),
        _ => ("", ""),
    };
    let name = page
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    let text = format!(
        "// {name}, step 1.\npub mod {module} {{\n{file}}}\n\n// {name}, step 2.\nregistry!(@table {line});\n"
    );
    let out = std::env::var("OUT_DIR").expect("cargo sets OUT_DIR");
    std::fs::write(Path::new(&out).join(out_file), text).expect("OUT_DIR is writable");
}

/// The bodies of the page's ```rust blocks, in order.
pub fn rust_blocks(text: &str) -> Vec<String> {
    let mut blocks = Vec::new();
    let mut current: Option<String> = None;
    for line in text.lines() {
        match (&mut current, line.trim_end()) {
            (None, "```rust") => current = Some(String::new()),
            (Some(_), "```") => blocks.extend(current.take()),
            (Some(body), _) => {
                body.push_str(line);
                body.push('\n');
            }
            (None, _) => {}
        }
    }
    blocks
}
