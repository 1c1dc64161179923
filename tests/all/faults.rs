//! Fault injection on the simulated auv-survey (seed 1), through both filters: a GPS glitch,
//! two hours without GPS, compass spikes, an IMU that stalls and resumes, a water-speed log
//! stuck at zero. The clock jumping backwards is estimator.rs's
//! `a_clock_that_jumps_back_for_good_is_followed_after_fifty_samples`.

use crate::common::{state_problem, survey, wrap_deg};
use sans::estimator::NavState;
use sans::measurement::Sample;
use sans::sim::Truth;

const FILTERS: [(&str, f64); 2] = [("complementary", 0.0), ("kalman", 1.0)];

/// The largest of the roll, pitch and yaw errors, degrees.
fn attitude_err_deg(s: &NavState, t: &Truth) -> f64 {
    let e = t.vehicle.euler_rad;
    [
        wrap_deg((s.roll_rad - e.x).to_degrees()),
        wrap_deg((s.pitch_rad - e.y).to_degrees()),
        wrap_deg((s.yaw_rad - e.z).to_degrees()),
    ]
    .iter()
    .fold(0.0f64, |m, v| m.max(v.abs()))
}

#[test]
fn a_100_m_gps_glitch_is_rejected_by_both_filters_and_the_position_does_not_follow() {
    for (name, kind) in FILTERS {
        let mut fixes = 0;
        let glitch_t = std::cell::Cell::new(f64::NAN);
        let (mut rejected_before, mut rejected_after) = (0, 0);
        let (mut worst_before, mut worst_after) = (0.0f64, 0.0f64);
        survey(
            &[("SANS_FILTER", kind)],
            900.0,
            &mut |m| {
                if let Sample::Gps(g) = &mut m.sample {
                    fixes += 1;
                    if fixes == 150 {
                        g.lat_deg += 100.0 / 111_000.0;
                        glitch_t.set(m.t_s);
                    }
                }
                true
            },
            &mut |_, s, truth_ne, _| {
                let t0 = glitch_t.get();
                let e = (s.pos_ne_m - truth_ne).norm();
                if t0.is_nan() {
                    rejected_before = s.counters.total_rejected();
                    if s.t_s > 200.0 {
                        worst_before = worst_before.max(e);
                    }
                } else if s.t_s < t0 + 10.0 {
                    rejected_after = s.counters.total_rejected();
                    worst_after = worst_after.max(e);
                }
            },
        );
        eprintln!("glitch {name}: at {:.1} s rejected {} worst before {worst_before:.2} after {worst_after:.2}", glitch_t.get(), rejected_after - rejected_before);
        assert!(glitch_t.get().is_finite(), "{name}: 150 fixes");
        assert_eq!(
            rejected_after - rejected_before,
            1,
            "{name}: the glitch, and only it"
        );
        assert!(
            worst_after < 5.0,
            "{name}: {worst_after:.2} m from the truth after the glitch"
        );
    }
}

#[test]
fn two_hours_without_gps_report_a_position_every_row_with_a_growing_finite_accuracy() {
    let dark_from_s = 300.0;
    for (name, kind) in FILTERS {
        let mut rows = 0u64;
        let mut bad = 0u64;
        let mut prev_sd = f64::NAN;
        let mut worst_drop = 0.0f64;
        let (mut sd_start, mut sd_end, mut err_end, mut worst_err) = (f64::NAN, 0.0, 0.0, 0.0f64);
        survey(
            &[("SANS_FILTER", kind)],
            dark_from_s + 7200.0,
            &mut |m| !(matches!(m.sample, Sample::Gps(_)) && m.t_s >= dark_from_s),
            &mut |_, s, truth_ne, _| {
                if s.t_s < dark_from_s + 1.0 {
                    return;
                }
                rows += 1;
                let sd = s.horizontal_sd_m();
                if !(state_problem(s).is_none() && sd.is_finite() && s.position.is_some()) {
                    bad += 1;
                }
                if sd_start.is_nan() {
                    sd_start = sd;
                }
                if prev_sd.is_finite() {
                    worst_drop = worst_drop.max(prev_sd - sd);
                }
                prev_sd = sd;
                sd_end = sd;
                err_end = (s.pos_ne_m - truth_ne).norm();
                worst_err = worst_err.max(err_end);
            },
        );
        eprintln!("dark {name}: rows {rows} bad {bad} sd {sd_start:.2} -> {sd_end:.1} worst drop {worst_drop:.4} err end {err_end:.1} worst {worst_err:.1}");
        assert_eq!(
            bad, 0,
            "{name}: rows without a finite position and accuracy"
        );
        assert!(rows >= 71_990, "{name}: {rows} rows");
        assert!(
            worst_drop < 0.01,
            "{name}: the accuracy figure fell by {worst_drop:.3} m"
        );
        // Measured: 2.1 → 218 m (complementary), 1.6 → 449 m (Kalman); error 499 m, 862 m.
        assert!(
            sd_end > 100.0 * sd_start.max(1.0) / 2.0,
            "{name}: accuracy {sd_start:.2} → {sd_end:.1} m"
        );
        assert!(worst_err < 1000.0, "{name}: {worst_err:.0} m after 2 h");
        assert!(
            err_end < 3.0 * sd_end,
            "{name}: error {err_end:.0} m, 1σ {sd_end:.0} m"
        );
    }
}

#[test]
fn compass_spikes_leave_the_heading_of_both_filters() {
    for (name, kind) in FILTERS {
        // 90° on one compass sample in every ten seconds from 300 s, and a second of 60° at
        // 450 s; the worst heading error from 300 s, with and without them.
        let run = |spikes: bool| {
            let mut spiked = 0;
            let mut worst = 0.0f64;
            survey(
                &[("SANS_FILTER", kind)],
                600.0,
                &mut |m| {
                    if let Sample::Compass(c) = &mut m.sample {
                        let single = m.t_s >= 300.0 && m.t_s % 10.0 < 0.09;
                        let burst = (450.0..451.0).contains(&m.t_s);
                        if spikes && (single || burst) {
                            c.heading_rad += if burst { 60f64 } else { 90.0 }.to_radians();
                            spiked += 1;
                        }
                    }
                    true
                },
                &mut |_, s, _, truth| {
                    if s.t_s >= 300.0 {
                        let e = wrap_deg((s.yaw_rad - truth.vehicle.euler_rad.z).to_degrees());
                        worst = worst.max(e.abs());
                    }
                },
            );
            (spiked, worst)
        };
        let (_, base) = run(false);
        let (spiked, worst) = run(true);
        eprintln!("spikes {name}: {spiked} worst yaw {worst:.2} base {base:.2}");
        assert!(spiked >= 30, "{name}: {spiked}");
        // Both filters gate the spikes (the Kalman filter at SANS_KF_GATE σ, the complementary
        // filter beyond SANS_HDG_GATE = 30°, which without its gate was pulled to 5.45°).
        assert!(
            worst < base + 1.0,
            "{name}: heading within {worst:.2}°, {base:.2}° without spikes"
        );
    }
}

#[test]
fn an_imu_that_stalls_and_resumes_leaves_no_nan_and_attitude_comes_back() {
    for stall_s in [5.0, 30.0] {
        for (name, kind) in FILTERS {
            let from_s = 600.0;
            let to_s = from_s + stall_s;
            let mut bad = 0;
            let mut worst_in = 0.0f64;
            let mut worst_after = [0.0f64; 3];
            survey(
                &[("SANS_FILTER", kind)],
                to_s + 120.0,
                &mut |m| !(matches!(m.sample, Sample::Imu(_)) && (from_s..to_s).contains(&m.t_s)),
                &mut |_, s, _, truth| {
                    if state_problem(s).is_some() {
                        bad += 1;
                    }
                    let e = attitude_err_deg(s, truth);
                    if (from_s..to_s).contains(&s.t_s) {
                        worst_in = worst_in.max(e);
                    }
                    for (k, after) in [1.0, 5.0, 30.0].iter().enumerate() {
                        if s.t_s > to_s + after {
                            worst_after[k] = worst_after[k].max(e);
                        }
                    }
                },
            );
            eprintln!("stall {stall_s} {name}: bad {bad} worst in {worst_in:.2} after 1/5/30 s {worst_after:.2?}");
            assert_eq!(bad, 0, "{name}: non-finite states");
            // Measured: at most 1.5° from 1 s after the IMU resumes (2.2° during a 30 s stall).
            assert!(
                worst_after[0] < 2.5 && worst_in < 3.0,
                "{name}: {worst_in:.2}° in the stall, {:.2}° from 1 s after",
                worst_after[0]
            );
        }
    }
}

#[test]
fn water_speed_stuck_at_zero_for_five_minutes_is_detected_and_dead_reckoned_through() {
    use sans::estimator::Rejection;
    use sans::measurement::Sensor;
    for (name, kind) in FILTERS {
        // (worst error over 900–1500 s, m; stuck rejections; epochs with the log shown
        // healthy while stuck; non-finite states)
        let run = |stuck: bool, jump_m_s: f64| {
            let mut worst = 0.0f64;
            let (mut stuck_n, mut shown_healthy, mut bad) = (0, 0, 0);
            survey(
                &[("SANS_FILTER", kind), ("SANS_LOG_JUMP", jump_m_s)],
                1500.0,
                &mut |m| {
                    if let Sample::WaterSpeed(w) = &mut m.sample {
                        if stuck && (900.0..1200.0).contains(&m.t_s) {
                            w.speed_m_s = 0.0;
                        }
                    }
                    true
                },
                &mut |_, s, truth_ne, _| {
                    if state_problem(s).is_some() {
                        bad += 1;
                    }
                    if s.t_s >= 900.0 {
                        worst = worst.max((s.pos_ne_m - truth_ne).norm());
                    }
                    if (901.0..1199.0).contains(&s.t_s) && s.live[Sensor::WaterSpeed as usize] {
                        shown_healthy += 1;
                    }
                    stuck_n = s.counters.reasons[Rejection::Stuck as usize];
                },
            );
            (worst, stuck_n, shown_healthy, bad)
        };
        let (base, base_stuck, _, _) = run(false, 0.5);
        let (held, held_stuck, held_healthy, bad) = run(true, 0.5);
        let (off, off_stuck, _, off_bad) = run(true, 0.0);
        eprintln!(
            "stuck {name}: worst {held:.1} m ({held_stuck} readings held out, healthy {held_healthy}) \
             with the detector, {off:.1} m without, {base:.1} m with a working log \
             ({base_stuck} held out)"
        );
        assert_eq!(bad + off_bad, 0, "{name}: non-finite states");
        // A working log is never judged stuck.
        assert_eq!(base_stuck, 0, "{name}: a working log judged stuck");
        // The log reports at 5 Hz in auv-survey: 1500 readings of 0, every one held out, and
        // none after it turns again.
        assert!(
            (1499..=1501).contains(&held_stuck),
            "{name}: {held_stuck} readings held out"
        );
        assert_eq!(held_healthy, 0, "{name}: a stuck log shown healthy");
        // Measured: 14.1 m (complementary, learning the log's calibration by default) and
        // 10.4 m (Kalman) against 9.8 m and 9.0 m with a working log; without the detector
        // (SANS_LOG_JUMP = 0) the zeros are believed: 202.3 m and 198.6 m.
        assert!(held < base + 5.0, "{name}: {held:.1} m with the log stuck");
        assert!(
            off > 3.0 * base,
            "{name}: without the detector the zeros change nothing?"
        );
        assert_eq!(
            off_stuck, 0,
            "{name}: SANS_LOG_JUMP = 0 judged the log stuck"
        );
    }
}

#[test]
fn a_working_log_is_never_judged_stuck_in_any_scenario_nor_the_sailing_log() {
    use sans::estimator::Rejection;
    use sans::offline::{run, RunRequest};
    use sans::sim::SCENARIOS;
    let stuck = |sc: &str, kind: f64, seed: u64, sets: &[(&str, f64)]| {
        let mut req = RunRequest::new(sc).seed(seed).set("SANS_FILTER", kind);
        for (n, v) in sets {
            req = req.set(n, *v);
        }
        run(&req).expect("the scenario runs").counters.reasons[Rejection::Stuck as usize]
    };
    for sc in SCENARIOS {
        for (name, kind) in FILTERS {
            for seed in 1..=3 {
                // golf-cart-dr's wheel brakes to a stop at the end, one reading a revolution:
                // the drops are those the accelerometers saw.
                assert_eq!(
                    stuck(sc.name, kind, seed, &[]),
                    0,
                    "{} {name} seed {seed}",
                    sc.name
                );
            }
        }
    }
    // golf-cart's speed is typed, set back to 0 by hand as the cart brakes: that the detector
    // would take for a stuck log, which is why the scenario turns it off.
    let typed = stuck("golf-cart", 0.0, 1, &[("SANS_LOG_JUMP", 0.5)]);
    assert!(typed > 0, "the typed speed's drop to 0 not judged");
    // The four sailing logs: no IMU, so no accelerometers to tell a stuck wheel from a boat
    // slowing, and their wheels stall below about 1 kn (psaros33-2014-08-21 read 1.0 kn, then 0
    // at 4088 s as the boat drifted to rest: judged stuck, it was dead-reckoned on at 1.0 kn).
    for file in [
        "irene-2014-06-18",
        "irene-2013-08-01",
        "psaros33-2014-06-24",
        "psaros33-2014-08-21",
    ] {
        let log = crate::common::data_file(&format!("nmea/{file}.nmea"));
        for (name, kind) in FILTERS {
            let mut p = sans::params::Params::default();
            p.set("SANS_FILTER", kind).unwrap();
            let log = sans::replay::read_log(&log, &p, Default::default()).expect("the log");
            let out = sans::replay::replay(&log, &p, &[]).expect("it replays");
            let n = out.last.counters.reasons[Rejection::Stuck as usize];
            assert_eq!(n, 0, "{file}, {name}");
        }
    }
}
