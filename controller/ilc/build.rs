//! docs/new-law.md's two Rust blocks, for the test that compiles the page
//! as written (`laws::tests`).

fn main() {
    let page = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/new-law.md");
    doc_blocks::emit(&page, "offset", "new_law_doc.rs");
}
