//! Compiles the MAVLink dialect (sans.xml and the pinned upstream XML it includes, beside it).
//!
//! The XML is compiled from a copy in OUT_DIR in which the command-id fields (every field with
//! `enum="MAV_CMD"`) and COMMAND_INT's `frame` are plain integers. mavlink-bindgen turns an enum
//! field into a Rust enum that cannot hold a value the XML does not list, so a COMMAND_LONG
//! carrying ArduPilot's MAV_CMD_DO_SEND_BANNER (42428, sent by MAVProxy at every connect) or a
//! user-range id would fail to decode as a whole and go unanswered (rust-mavlink issue #112),
//! while the command protocol says every command addressed to a component gets a COMMAND_ACK.
//! The wire format does not change: a field's CRC_EXTRA contribution is its type and name only.

use std::path::Path;

/// The upstream files, as they are beside this script (dialect/README.md pins their sha256).
const XML: [&str; 4] = ["sans.xml", "common.xml", "standard.xml", "minimal.xml"];

fn main() {
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    let root = std::path::PathBuf::from(
        std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"),
    );
    let xml_dir = out.join("xml");
    std::fs::create_dir_all(&xml_dir).expect("OUT_DIR is writable");
    for f in XML {
        let text = std::fs::read_to_string(root.join(f)).expect("the dialect XML is readable");
        // Written only when it changed: mavlink-bindgen makes cargo watch these copies, and a
        // copy rewritten at every run is newer than the run, so every build rebuilt the dialect.
        let copy = xml_dir.join(f);
        let wanted = raw_command_fields(&text);
        if std::fs::read_to_string(&copy).ok().as_deref() != Some(wanted.as_str()) {
            std::fs::write(copy, wanted).expect("OUT_DIR is writable");
        }
    }
    let bindings = mavlink_bindgen::generate(
        mavlink_bindgen::XmlDefinitions::Files(vec![xml_dir.join("sans.xml")]),
        &out,
    )
    .expect("dialect/sans.xml compiles");
    mavlink_bindgen::emit_cargo_build_messages(&bindings);
    for f in XML {
        println!("cargo::rerun-if-changed={}", Path::new(f).display());
    }
    println!("cargo::rerun-if-changed=build.rs");
    // The generated code tests features this crate does not have.
    println!("cargo::rustc-check-cfg=cfg(feature, values(\"serde\", \"arbitrary\", \"ts-rs\", \"mav2-message-extensions\"))");
}

/// The XML with `enum="MAV_CMD"` taken off every field, and `enum="MAV_FRAME"` off
/// COMMAND_INT's `frame` (a frame the dialect lacks must not make a command unanswerable).
fn raw_command_fields(xml: &str) -> String {
    let mut out = String::with_capacity(xml.len());
    let mut in_command_int = false;
    for line in xml.split_inclusive('\n') {
        if line.contains("<message ") {
            in_command_int = line.contains("name=\"COMMAND_INT\"");
        }
        let is_field = line.trim_start().starts_with("<field");
        let mut l = line.to_string();
        if is_field {
            l = l.replace(" enum=\"MAV_CMD\"", "");
            if in_command_int && l.contains("name=\"frame\"") {
                l = l.replace(" enum=\"MAV_FRAME\"", "");
            }
        }
        out.push_str(&l);
    }
    out
}
