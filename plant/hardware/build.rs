//! docs/new-hardware.md's two Rust blocks, for the test that compiles the
//! page as written (`tests`).

fn main() {
    let page = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/new-hardware.md");
    doc_blocks::emit(&page, "encoder_mock", "new_hardware_doc.rs");
}
