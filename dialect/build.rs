//! Compiles the MAVLink dialect (sans.xml and the pinned upstream XML it includes, beside it).

fn main() {
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    let root = std::path::PathBuf::from(
        std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"),
    );
    let xml = root.join("sans.xml");
    let bindings =
        mavlink_bindgen::generate(mavlink_bindgen::XmlDefinitions::Files(vec![xml]), &out)
            .expect("dialect/sans.xml compiles");
    mavlink_bindgen::emit_cargo_build_messages(&bindings);
    // emit_cargo_build_messages covers the top XML only; the included ones live beside it.
    for f in ["sans.xml", "common.xml", "standard.xml", "minimal.xml"] {
        println!("cargo::rerun-if-changed={f}");
    }
    println!("cargo::rerun-if-changed=build.rs");
    // The generated code tests features this crate does not have.
    println!("cargo::rustc-check-cfg=cfg(feature, values(\"serde\", \"arbitrary\", \"ts-rs\", \"mav2-message-extensions\"))");
}
