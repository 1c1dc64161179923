//! The unit keeps running with any sensor missing, is deterministic, and never holds a NaN.

use crate::common::*;
use sans::measurement::Sensor;
use sans::offline::RunRequest;

#[test]
fn same_seed_gives_bit_identical_rows_and_another_seed_does_not() {
    let a = go(RunRequest::new("auv-survey").seed(7).duration(600.0));
    let b = go(RunRequest::new("auv-survey").seed(7).duration(600.0));
    let c = go(RunRequest::new("auv-survey").seed(8).duration(600.0));
    assert_eq!(a.rows.len(), 6000);
    assert!(a.rows == b.rows, "same seed, different output");
    assert!(a.rows != c.rows, "the seed changes nothing");
    let mut csv_a = Vec::new();
    let mut csv_b = Vec::new();
    sans::offline::write_csv(&a.rows, false, &mut csv_a).unwrap();
    sans::offline::write_csv(&b.rows, false, &mut csv_b).unwrap();
    assert_eq!(csv_a, csv_b);
}

fn finite(rows: &[sans::offline::Row]) -> bool {
    rows.iter().all(|r| {
        [
            r.roll_deg,
            r.pitch_deg,
            r.yaw_deg,
            r.vel_n_m_s,
            r.vel_e_m_s,
            r.pos_n_m,
            r.pos_e_m,
            r.depth_m,
            r.cur_n_m_s,
            r.cur_e_m_s,
        ]
        .iter()
        .all(|v| v.is_finite())
            && (0.0..360.0).contains(&r.yaw_deg)
    })
}

#[test]
fn hours_without_gps_still_report_a_position_with_the_current_held() {
    let out = go(RunRequest::new("auv-survey")
        .duration(3.0 * 3600.0)
        .outage(300.0, 1e9));
    assert!(finite(&out.rows));
    let dark = after(&out.rows, 310.0);
    assert!(dark
        .iter()
        .all(|r| r.lat_deg.is_some() && r.lon_deg.is_some() && !r.gps_used));
    let c0 = (dark[0].cur_n_m_s, dark[0].cur_e_m_s);
    assert!(
        dark.iter().all(|r| (r.cur_n_m_s, r.cur_e_m_s) == c0),
        "current changed without GPS"
    );
    // The learned current (0.3 m/s true) keeps 3 h of dead reckoning near 1 % of ~16 km.
    let last = dark.last().unwrap().horizontal_error_m();
    assert!(last < 800.0, "{last:.0} m after 3 h");
    assert_eq!(out.counters.total_rejected(), 0);
}

#[test]
fn without_an_imu_attitude_comes_from_the_compass_and_navigation_goes_on() {
    let out = go(RunRequest::new("auv-survey")
        .duration(1800.0)
        .without(Sensor::Imu));
    let rows = after(&out.rows, 30.0);
    assert!(finite(&rows));
    assert!(!out.last.live[Sensor::Imu as usize] && out.last.live[Sensor::Compass as usize]);
    let yaw = rms(rows.iter().map(yaw_err_deg));
    let roll = rms(rows.iter().map(|r| r.roll_deg - r.true_roll_deg));
    assert!(
        yaw < 2.0 && roll < 1.0,
        "yaw RMS {yaw:.2}°, roll RMS {roll:.2}°"
    );
    let e = out.horizontal_rms_m(0.0);
    assert!(e < 10.0, "horizontal RMS {e:.2} m");
}

#[test]
fn without_water_speed_the_filter_goes_inertial_holds_the_current_and_gps_brings_it_back() {
    let out = go(RunRequest::new("auv-survey")
        .duration(1800.0)
        .without(Sensor::WaterSpeed));
    assert!(finite(&out.rows));
    assert!(out
        .rows
        .iter()
        .all(|r| r.cur_n_m_s == 0.0 && r.cur_e_m_s == 0.0));
    // Inertial only, a low-cost IMU drifts by hundreds of metres in a dive; each surfacing's
    // fixes pull the position back.
    let mut at_fix: Vec<f64> = out
        .rows
        .iter()
        .filter(|r| r.gps_used)
        .map(|r| r.horizontal_error_m())
        .collect();
    at_fix.sort_by(f64::total_cmp);
    let median = at_fix[at_fix.len() / 2];
    assert!(median < 10.0, "median error at fixes {median:.1} m");
}

#[test]
fn without_compass_or_depth_the_filter_runs_on() {
    let no_compass = go(RunRequest::new("auv-survey")
        .duration(1800.0)
        .without(Sensor::Compass));
    assert!(finite(&no_compass.rows));
    assert!(no_compass.horizontal_rms_m(0.0) < 20.0);
    let no_depth = go(RunRequest::new("auv-survey")
        .duration(1800.0)
        .without(Sensor::Depth));
    assert!(finite(&no_depth.rows));
    assert!(
        no_depth.rows.iter().all(|r| r.depth_m == 0.0),
        "depth is held, not invented"
    );
    assert!(!no_depth.last.live[Sensor::Depth as usize]);
}
