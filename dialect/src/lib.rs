//! The SANS MAVLink dialect: common.xml plus SANS_CURRENT and SANS_FILTER_STATUS, generated from
//! `sans.xml` by mavlink-bindgen at build time. The module is `sans_dialect::sans`.
#![allow(
    clippy::all,
    unused,
    non_camel_case_types,
    non_snake_case,
    missing_docs,
    deprecated
)]

include!(concat!(env!("OUT_DIR"), "/mod.rs"));
