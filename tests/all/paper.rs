//! The paper's experiments (Yun et al., IEEE JOE 1999), each named after the figure or claim it
//! checks, with the paper's gains converted to SI. Numbers, not signs.

use crate::common::*;
use sans::offline::{Row, RunRequest};

/// Rows where the table has held still for the last 15 s (K1 = 0.1: 1.5 time constants).
fn settled(rows: &[Row]) -> Vec<Row> {
    let lag = 150; // rows at 10 Hz
    (lag..rows.len())
        .filter(|&i| rows[i].t_s >= 30.0)
        .filter(|&i| {
            let (a, b) = (&rows[i - lag], &rows[i]);
            a.true_roll_deg == b.true_roll_deg && a.true_pitch_deg == b.true_pitch_deg
        })
        .map(|i| rows[i])
        .collect()
}

#[test]
fn fig3_tilt_table_attitude_within_one_degree_once_each_excursion_has_settled() {
    for seed in 1..=8 {
        let out = go(RunRequest::new("tilt-table").seed(seed));
        let s = settled(&out.rows);
        // Every one of the 8 holds at ±45° and back contributes 15 s of settled rows.
        let tilted = s
            .iter()
            .filter(|r| r.true_roll_deg.abs() > 44.0 || r.true_pitch_deg.abs() > 44.0)
            .count();
        assert!(
            tilted >= 4 * 140,
            "seed {seed}: only {tilted} settled rows at 45°"
        );
        let roll = max(s.iter().map(|r| (r.roll_deg - r.true_roll_deg).abs()));
        let pitch = max(s.iter().map(|r| (r.pitch_deg - r.true_pitch_deg).abs()));
        let yaw = max(s.iter().map(|r| yaw_err_deg(r).abs()));
        assert!(
            roll <= 1.0,
            "seed {seed}: roll error {roll:.2}° once settled"
        );
        assert!(
            pitch <= 1.0,
            "seed {seed}: pitch error {pitch:.2}° once settled"
        );
        assert!(yaw <= 1.0, "seed {seed}: yaw error {yaw:.2}° once settled");
    }
}

#[test]
fn fig4_bench_still_position_stays_inside_a_10_by_10_ft_box_for_160_s() {
    // filter.md: the DGPS model keeps a still receiver inside the box "most of the time".
    let box_m = 10.0 * FT;
    let mut inside = 0;
    let mut extents = Vec::new();
    for seed in 1..=20 {
        let out = go(RunRequest::new("bench-still").seed(seed));
        let rows = after(&out.rows, 30.0);
        assert!(
            rows.last().unwrap().t_s >= 189.0,
            "the run lasts 160 s after the calibration"
        );
        let span = |f: fn(&Row) -> f64| max(rows.iter().map(f)) + max(rows.iter().map(|r| -f(r)));
        let extent = span(|r| r.pos_n_m).max(span(|r| r.pos_e_m));
        extents.push(extent);
        if extent <= box_m {
            inside += 1;
        }
    }
    extents.sort_by(f64::total_cmp);
    assert!(
        inside >= 14,
        "only {inside} of 20 runs inside the box; extents {extents:?}"
    );
    assert!(extents[10] <= 2.6, "median extent {:.2} m", extents[10]);
}

#[test]
fn fig5_bench_still_current_stays_near_zero() {
    for seed in 1..=5 {
        let out = go(RunRequest::new("bench-still").seed(seed));
        let rows = after(&out.rows, 30.0);
        let c = max(rows.iter().map(|r| r.cur_n_m_s.hypot(r.cur_e_m_s)));
        assert!(c < 0.05, "seed {seed}: current reached {c:.3} m/s at rest");
    }
}

/// Steady-state north and east current errors (from 300 s on) of a bench-current run.
fn bench_current(seed: u64, sets: &[(&str, f64)]) -> (Vec<Row>, Vec<f64>, Vec<f64>) {
    let mut req = RunRequest::new("bench-current").seed(seed);
    for (n, v) in sets {
        req = req.set(n, *v);
    }
    let out = go(req);
    let steady = after(&out.rows, 300.0);
    let en = steady.iter().map(|r| r.cur_n_m_s + 10.0 * FT).collect();
    let ee = steady.iter().map(|r| r.cur_e_m_s).collect();
    (out.rows, en, ee)
}

/// First time the north current is within 10 % of −10 ft/s.
fn t90(rows: &[Row]) -> f64 {
    rows.iter()
        .find(|r| r.cur_n_m_s <= -0.9 * 10.0 * FT)
        .map_or(f64::INFINITY, |r| r.t_s)
}

#[test]
fn fig6_bench_current_with_k4_0_1_converges_to_minus_10_ft_s_north_and_zero_east() {
    for seed in 1..=3 {
        let (rows, en, ee) = bench_current(seed, &[]);
        assert!(
            mean(&en).abs() < 0.05,
            "seed {seed}: north current off by {:.3} m/s",
            mean(&en)
        );
        assert!(
            mean(&ee).abs() < 0.1,
            "seed {seed}: east current {:.3} m/s",
            mean(&ee)
        );
        assert!(
            std_dev(&en) < 0.06,
            "seed {seed}: north current noise {:.3}",
            std_dev(&en)
        );
        let t = t90(&rows);
        assert!(t < 100.0, "seed {seed}: 90 % reached at {t} s");
    }
}

#[test]
fn fig6_k4_0_01_takes_about_400_s_to_converge() {
    let mut req = RunRequest::new("bench-current")
        .duration(900.0)
        .set("SANS_K4", 0.01);
    req.seed = 1;
    let out = go(req);
    let t = t90(&out.rows);
    assert!((300.0..=600.0).contains(&t), "90 % reached at {t} s");
    // Twenty times slower than K4 = 0.1, as the time constant Δt/K4 says.
    let fast = t90(&bench_current(1, &[]).0);
    assert!(
        t > 4.0 * fast,
        "K4 = 0.01 at {t} s against K4 = 0.1 at {fast} s"
    );
}

#[test]
fn fig6_larger_k4_is_noisier() {
    let (_, slow, _) = bench_current(1, &[]);
    let (_, fast, _) = bench_current(1, &[("SANS_K4", 0.5)]);
    assert!(
        std_dev(&fast) > 2.0 * std_dev(&slow),
        "K4 = 0.5: σ {:.3}, K4 = 0.1: σ {:.3}",
        std_dev(&fast),
        std_dev(&slow)
    );
}

#[test]
fn fig7_k3_0_5_does_worse_than_k3_2_0() {
    let mut ratios = Vec::new();
    for seed in 1..=5 {
        let err = |k3| {
            let (_, en, ee) = bench_current(seed, &[("SANS_K4", 0.5), ("SANS_K3", k3)]);
            rms(en.iter().zip(&ee).map(|(n, e)| n.hypot(*e)))
        };
        let (low, high) = (err(0.5), err(2.0));
        assert!(
            low > high,
            "seed {seed}: K3 = 0.5 error {low:.3} not above K3 = 2.0's {high:.3}"
        );
        ratios.push(low / high);
    }
    assert!(
        mean(&ratios) > 1.15,
        "K3 = 0.5 only {:.2}× worse",
        mean(&ratios)
    );
}

/// Rows of the golf cart on a leg held at `heading_deg`, from `settle_s` after the leg began.
fn leg(rows: &[Row], heading_deg: f64, settle_s: f64) -> Vec<Row> {
    let on: Vec<Row> = rows
        .iter()
        .filter(|r| r.t_s > 30.0 && wrap_deg(r.true_yaw_deg - heading_deg).abs() < 3.0)
        .copied()
        .collect();
    let t0 = on.first().expect("the cart drives that leg").t_s;
    on.into_iter().filter(|r| r.t_s >= t0 + settle_s).collect()
}

#[test]
fn fig17_golf_cart_north_current_on_the_downhill_leg_falls_after_the_u_turn_k4_0_05() {
    // The paper: +3.2 ft/s of "current" before the U-turn against a true excess of +3.4 ft/s
    // (15.0 ft/s driven, 11.6 told). Its Fig. 2 update cannot get there at K4 = 0.01 (filter.md),
    // so this runs K4 = 0.05. Back south the cart is 2.1 ft/s slower than told, which the
    // filter also sees as a northward current: the estimate falls toward +2.1 ft/s.
    let excess_north = (15.0 - 11.6) * FT;
    let excess_south = (11.6 - 9.5) * FT;
    for seed in 1..=3 {
        let out = go(RunRequest::new("golf-cart").seed(seed).set("SANS_K4", 0.05));
        let north = leg(&out.rows, 0.0, 0.0);
        let peak = max(north.iter().map(|r| r.cur_n_m_s));
        assert!(
            peak > 0.7 * excess_north && peak < 1.15 * excess_north,
            "seed {seed}: north current peaked at {:.2} ft/s",
            peak / FT
        );
        let south = leg(&out.rows, 180.0, 10.0);
        let back: Vec<f64> = south.iter().map(|r| r.cur_n_m_s).collect();
        assert!(
            mean(&back) < peak - 0.1,
            "seed {seed}: no fall after the U-turn"
        );
        assert!(
            (mean(&back) - excess_south).abs() < 0.2,
            "seed {seed}: south leg current {:.2} ft/s, slowdown {:.2} ft/s",
            mean(&back) / FT,
            excess_south / FT
        );
        let east = max(north.iter().map(|r| r.cur_e_m_s.abs()));
        assert!(
            east < 0.3,
            "seed {seed}: east current {east:.2} m/s on the north leg"
        );
    }
    let paper_k4 = go(RunRequest::new("golf-cart").set("SANS_K4", 0.01));
    let peak = max(leg(&paper_k4.rows, 0.0, 0.0).iter().map(|r| r.cur_n_m_s));
    assert!(
        peak < 0.4 * excess_north,
        "K4 = 0.01 reached {:.2} ft/s",
        peak / FT
    );
}

fn dead_reckoning(seed: u64, sets: &[(&str, f64)]) -> Vec<Row> {
    let mut req = RunRequest::new("golf-cart-dr").seed(seed).outage(0.0, 1e9);
    for (n, v) in sets {
        req = req.set(n, *v);
    }
    let out = go(req);
    assert_eq!(
        out.last.gps_fixes_used, 0,
        "GPS was withheld for the whole run"
    );
    assert!(out.gps_withheld > 190, "the scenario has GPS to withhold");
    out.rows
}

#[test]
fn fig18_golf_cart_dead_reckoning_without_gps_stays_within_10_m_for_3_2_minutes() {
    for seed in 1..=6 {
        let rows = dead_reckoning(seed, &[]);
        let driving = rows
            .iter()
            .filter(|r| r.t_s > 30.0 && r.vel_n_m_s.hypot(r.vel_e_m_s) > 1.0)
            .count();
        assert!(
            driving as f64 / 10.0 >= 3.2 * 60.0,
            "only {driving} rows of driving"
        );
        let far = max(rows.iter().map(|r| r.true_pos_n_m.hypot(r.true_pos_e_m)));
        assert!(
            far <= 160.0 && far > 100.0,
            "course reaches {far:.0} m from the start"
        );
        let worst = max(rows.iter().map(|r| r.horizontal_error_m()));
        assert!(
            worst <= 10.0,
            "seed {seed}: dead reckoning {worst:.2} m off"
        );
    }
}

#[test]
fn fig11_the_compass_deviation_table_measurably_reduces_heading_error() {
    for seed in 1..=3 {
        let with = dead_reckoning(seed, &[]);
        let without = dead_reckoning(seed, &[("SANS_DEV_EN", 0.0)]);
        let h = |rows: &[Row]| rms(after(rows, 30.0).iter().map(yaw_err_deg));
        let (a, b) = (h(&with), h(&without));
        assert!(
            a < 0.6 * b,
            "seed {seed}: heading RMS {a:.2}° with the table, {b:.2}° without"
        );
    }
}

#[test]
fn acceleration_compensation_removes_turn_and_speed_changes_from_roll_and_pitch() {
    // filter.md: the vehicle's own acceleration corrupts the tilt reference; subtracting du/dt
    // and u·r (and u·q) first is a choice beyond the paper, on by default.
    for seed in 1..=3 {
        let on = dead_reckoning(seed, &[]);
        let off = dead_reckoning(seed, &[("SANS_ACC_COMP", 0.0)]);
        let tilt = |rows: &[Row]| {
            rms(after(rows, 30.0)
                .iter()
                .map(|r| (r.roll_deg - r.true_roll_deg).hypot(r.pitch_deg - r.true_pitch_deg)))
        };
        let (a, b) = (tilt(&on), tilt(&off));
        assert!(
            a < 0.5 * b,
            "seed {seed}: tilt RMS {a:.2}° compensated, {b:.2}° not"
        );
    }
}

#[test]
fn auv_survey_one_hour_gps_only_at_surfacings_horizontal_rms_within_10_m() {
    for seed in 1..=3 {
        let out = go(RunRequest::new("auv-survey").seed(seed));
        let rows = &out.rows;
        assert_eq!(rows.len(), 36_000);
        // GPS only at the surface, dives of at most 3 minutes, deep enough to mean it.
        assert!(rows
            .iter()
            .filter(|r| r.gps_used)
            .all(|r| r.true_depth_m < 0.3));
        assert!(max(rows.iter().map(|r| r.true_depth_m)) > 4.5);
        let mut longest_gap = 0.0f64;
        let mut last = 0.0;
        for r in rows.iter().filter(|r| r.gps_used) {
            longest_gap = longest_gap.max(r.t_s - last);
            last = r.t_s;
        }
        assert!(
            longest_gap > 120.0 && longest_gap < 190.0,
            "longest GPS gap {longest_gap:.0} s"
        );
        let e = out.horizontal_rms_m(0.0);
        assert!(e <= 10.0, "seed {seed}: horizontal RMS {e:.2} m");
        // The current is learned: 0.3 m/s true.
        let late = after(rows, 1800.0);
        let cur_err = rms(late
            .iter()
            .map(|r| (r.cur_n_m_s - r.true_cur_n_m_s).hypot(r.cur_e_m_s - r.true_cur_e_m_s)));
        assert!(
            cur_err < 0.15,
            "seed {seed}: current error RMS {cur_err:.3} m/s"
        );
    }
}

/// End errors (m) of both filters, the same seed, on golf-cart-dr with GPS withheld throughout.
fn dead_reckoning_end_m(seed: u64) -> (f64, f64) {
    let end = |filter: f64| {
        let rows = dead_reckoning(seed, &[("SANS_FILTER", filter)]);
        rows.last().expect("rows").horizontal_error_m()
    };
    (end(0.0), end(1.0))
}

#[test]
fn fig18_the_kalman_filter_ends_dead_reckoning_no_further_off_than_the_papers_filter() {
    // Issue 16, item 5. Without GPS the current and the water-speed scale are unobservable:
    // the Kalman filter corrects them only with GPS (consider states otherwise), as the
    // paper's filter learns its current only from fixes. Before that change it took a wheel's
    // lag on the start for a current of 0.06 m/s and carried it through the outage (seeds
    // 1–8: mean end error 10.5 m against the complementary filter's 7.5 m; now 4.2 m, every
    // seed below the complementary filter's).
    let (mut comp, mut kalman) = (Vec::new(), Vec::new());
    for seed in 1..=8 {
        let (c, k) = dead_reckoning_end_m(seed);
        eprintln!("seed {seed}: end error complementary {c:.2} m, Kalman {k:.2} m");
        assert!(
            k <= c,
            "seed {seed}: Kalman {k:.2} m, complementary {c:.2} m"
        );
        comp.push(c);
        kalman.push(k);
    }
    let (c, k) = (mean(&comp), mean(&kalman));
    eprintln!("mean end error: complementary {c:.2} m, Kalman {k:.2} m");
    assert!(k <= c, "Kalman {k:.2} m against complementary {c:.2} m");
    assert!(
        max(kalman.iter().copied()) <= 10.0,
        "Kalman worst end error {:.2} m",
        max(kalman.iter().copied())
    );
}
