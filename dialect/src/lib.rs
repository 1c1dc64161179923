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

/// The MAV_CMD a raw command id names, `None` for an id this dialect does not list (a user-range
/// id, another dialect's command). The command fields are plain `u16` (build.rs says why).
pub fn mav_cmd(id: u16) -> Option<sans::MavCmd> {
    num_traits::FromPrimitive::from_u16(id)
}
