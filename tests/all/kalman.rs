//! The Kalman filter on the simulated survey: outliers gated and counted, a persistent GPS
//! offset taken through a reset, late fixes fused at their own time, and SANS_FILTER switched
//! while running without a jump.

use crate::common::survey;
use nalgebra::Vector2;
use sans::estimator::NavState;
use sans::estimator::{Estimator, FilterKind, Rejection};
use sans::measurement::{Measurement, Sample};
use sans::offline::{prepare, RunRequest};

fn kalman() -> Vec<(&'static str, f64)> {
    vec![("SANS_FILTER", 1.0)]
}

/// Moves a GPS fix by `d_north_m`.
fn shift_fix(m: &mut Measurement, d_north_m: f64) {
    if let Sample::Gps(g) = &mut m.sample {
        g.lat_deg += d_north_m / 111_000.0;
    }
}

#[test]
fn a_40_m_gps_glitch_is_rejected_and_counted_and_the_position_does_not_follow() {
    let mut fixes = 0;
    let glitch_t = std::cell::Cell::new(f64::NAN);
    let mut worst_after = 0.0f64;
    let mut outliers = (0, 0);
    survey(
        &kalman(),
        900.0,
        &mut |m| {
            if matches!(m.sample, Sample::Gps(_)) {
                fixes += 1;
                if fixes == 150 {
                    // One fix 40 m north: wave splash, multipath at the surface.
                    shift_fix(m, 40.0);
                    glitch_t.set(m.t_s);
                }
            }
            true
        },
        &mut |_, s, truth_ne, _| {
            let out = s.counters.reasons[Rejection::Outlier as usize];
            if glitch_t.get().is_nan() {
                outliers.0 = out;
            } else if s.t_s < glitch_t.get() + 10.0 {
                outliers.1 = out;
                worst_after = worst_after.max((s.pos_ne_m - truth_ne).norm());
            }
        },
    );
    assert!(glitch_t.get().is_finite(), "the survey had 150 fixes");
    assert_eq!(
        outliers.1 - outliers.0,
        1,
        "the glitch, and only it, is rejected"
    );
    assert!(
        worst_after < 5.0,
        "the position stayed within {worst_after:.2} m of the truth"
    );
}

#[test]
fn a_persistent_30_m_offset_is_taken_through_a_reset_after_sans_kf_reset_s() {
    // From 700 s, at the surface between two dives (680–780 s) with fixes every second, every
    // fix is 30 m north of where it was. Returns the first shifted fix's time, the first reset's,
    // and the median distance at the surface after 1000 s from the truth moved as the fixes.
    let run = |offset_m: f64| {
        let offset_from_s = 700.0;
        let mut first_offset_fix = f64::NAN;
        let mut resets_before = 0;
        let mut reset_at = f64::NAN;
        let mut err = Vec::new();
        survey(
            &kalman(),
            1200.0,
            &mut |m| {
                if matches!(m.sample, Sample::Gps(_)) && m.t_s >= offset_from_s {
                    if first_offset_fix.is_nan() {
                        first_offset_fix = m.t_s;
                    }
                    shift_fix(m, offset_m);
                }
                true
            },
            &mut |_, s, truth_ne, _| {
                if s.t_s < offset_from_s {
                    resets_before = s.counters.resets;
                } else if reset_at.is_nan() && s.counters.resets > resets_before {
                    reset_at = s.t_s;
                }
                if s.t_s > 1000.0 && s.live[sans::measurement::Sensor::Gps as usize] {
                    err.push((s.pos_ne_m - (truth_ne + Vector2::new(offset_m, 0.0))).norm());
                }
            },
        );
        err.sort_by(f64::total_cmp);
        (first_offset_fix, reset_at, err[err.len() / 2])
    };
    let (_, no_reset, baseline_m) = run(0.0);
    assert!(
        no_reset.is_nan(),
        "a reset without an offset at {no_reset} s"
    );
    let (first, reset_at, median_m) = run(30.0);
    assert!(reset_at.is_finite(), "no reset");
    let waited = reset_at - first;
    assert!(
        (10.0..20.0).contains(&waited),
        "reset {waited:.1} s after the first offset fix (SANS_KF_RESET_S = 10)"
    );
    // Afterwards it follows the offset fixes as closely as it follows true ones.
    assert!(
        median_m < baseline_m + 1.0,
        "median {median_m:.2} m from the offset fixes, {baseline_m:.2} m without an offset"
    );
}

#[test]
fn compass_and_water_speed_spikes_are_rejected_and_leave_the_heading() {
    let mut spiked = 0;
    let mut outliers_before = 0;
    let mut outliers_after = 0;
    let mut worst_yaw_deg = 0.0f64;
    survey(
        &kalman(),
        400.0,
        &mut |m| {
            if m.t_s >= 300.0 && m.t_s < 301.0 {
                match &mut m.sample {
                    // A 60° spike on every compass sample for a second.
                    Sample::Compass(c) => {
                        c.heading_rad += 60f64.to_radians();
                        spiked += 1;
                    }
                    // The log reads 6 m/s.
                    Sample::WaterSpeed(w) => w.speed_m_s = 6.0,
                    _ => {}
                }
            }
            true
        },
        &mut |_, s, _, truth| {
            let out = s.counters.reasons[Rejection::Outlier as usize];
            if s.t_s < 300.0 {
                outliers_before = out;
            } else {
                outliers_after = out;
                if s.t_s < 320.0 {
                    let e = (s.yaw_rad - truth.vehicle.euler_rad.z).to_degrees();
                    let e = (e + 180.0).rem_euclid(360.0) - 180.0;
                    worst_yaw_deg = worst_yaw_deg.max(e.abs());
                }
            }
        },
    );
    assert!(spiked >= 10);
    // Every spiked compass sample and water speed, counted.
    assert!(
        outliers_after - outliers_before >= spiked as u64,
        "{} rejected for {spiked} spiked compass samples",
        outliers_after - outliers_before
    );
    assert!(
        worst_yaw_deg < 2.0,
        "heading stayed within {worst_yaw_deg:.2}°"
    );
}

#[test]
fn switching_the_filter_while_running_hands_over_without_a_jump() {
    let base = prepare(&RunRequest::new("auv-survey").seed(1))
        .expect("the scenario starts")
        .filter_config;
    let mut prev: Option<NavState> = None;
    let mut steps = Vec::new();
    let mut kinds = Vec::new();
    survey(&[], 660.0, &mut |_| true, &mut |f, s, _, _| {
        let t = s.t_s;
        // To the Kalman filter at 300 s (in a dive), back at 500 s.
        for (at, kind) in [
            (300.0, FilterKind::Kalman),
            (500.0, FilterKind::Complementary),
        ] {
            if (t - at).abs() < 1e-6 {
                let before = f.state();
                let mut cfg = base.clone();
                cfg.kind = kind;
                f.set_config(cfg);
                let after = f.state();
                steps.push((
                    (after.pos_ne_m - before.pos_ne_m).norm(),
                    after.attitude.angle_to(&before.attitude).to_degrees(),
                    (after.current_ne_m_s - before.current_ne_m_s).norm(),
                ));
                kinds.push(after.estimator);
            }
        }
        if let Some(p) = &prev {
            if (t - 380.1).abs() < 1e-6 || (t - 600.1).abs() < 1e-6 {
                // The first output after the switch carries on the motion: 0.1 s at 1.5 m/s.
                let moved = (s.pos_ne_m - p.pos_ne_m).norm();
                assert!(moved < 0.3, "moved {moved:.3} m in 0.1 s at {t:.1} s");
                let turned = s.attitude.angle_to(&p.attitude).to_degrees();
                assert!(turned < 1.0, "turned {turned:.3}° in 0.1 s at {t:.1} s");
            }
        }
        prev = Some(s.clone());
    });
    assert_eq!(kinds, [FilterKind::Kalman, FilterKind::Complementary]);
    for (dp, da, dc) in steps {
        assert!(
            dp < 1e-9 && da < 1e-6 && dc < 1e-9,
            "{dp} m, {da}°, {dc} m/s"
        );
    }
}

#[test]
fn fixes_three_seconds_late_are_fused_at_their_own_time() {
    // Position RMS over 20 minutes with the fixes on time, 3 s late with their own time stamp,
    // and 3 s late stamped on arrival (what a filter without a state buffer would do).
    let rms = |kind: f64, latency_s: f64, stamp_on_arrival: bool| {
        let (mut sum, mut n) = (0.0, 0.0);
        survey(
            &[("SANS_FILTER", kind), ("SIM_GPS_LAT", latency_s)],
            1200.0,
            &mut |m| {
                if stamp_on_arrival && matches!(m.sample, Sample::Gps(_)) {
                    m.t_s += latency_s;
                }
                true
            },
            &mut |_, s, truth_ne, _| {
                if s.t_s > 60.0 {
                    sum += (s.pos_ne_m - truth_ne).norm_squared();
                    n += 1.0;
                }
            },
        );
        (sum / n).sqrt()
    };
    for kind in [1.0, 0.0] {
        let on_time = rms(kind, 0.0, false);
        let late = rms(kind, 3.0, false);
        let naive = rms(kind, 3.0, true);
        assert!(
            late < on_time * 1.15 + 0.2,
            "SANS_FILTER={kind}: late {late:.2} m vs on time {on_time:.2} m"
        );
        assert!(
            naive > late + 1.0,
            "SANS_FILTER={kind}: stamped on arrival {naive:.2} m vs at their time {late:.2} m"
        );
    }
}
