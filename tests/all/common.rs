//! Helpers shared by the test modules.

use nalgebra::Vector2;
use sans::estimator::geo::LocalFrame;
use sans::estimator::{Estimator, NavFilter, NavState};
use sans::measurement::Measurement;
use sans::offline::{prepare, run, Row, RunOutput, RunRequest};
use sans::sim::Truth;

pub const FT: f64 = 0.3048;

/// `rel` under the repository's `tests/data` (`nmea/...` is committed, `broad/...` is got by
/// tools/fetch-data.sh), or a panic that names that command: a test never skips for want of
/// data, since a skipped test would pass on a checkout that cannot show what it claims.
pub fn data_file(rel: &str) -> std::path::PathBuf {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(rel);
    assert!(path.exists(), "{}", sans::data::missing(&path));
    path
}

/// The NMEA sailing log of the README's tables (64 minutes on Lake Geneva).
pub const SAILING_LOG: &str = "nmea/irene-2014-06-18.nmea";

/// What is wrong with a solution, if anything: a NaN or infinite value anywhere in it (the
/// uncertainty and the positions included), or an angle out of its documented range.
pub fn state_problem(s: &NavState) -> Option<String> {
    use std::f64::consts::{FRAC_PI_2, PI, TAU};
    let mut v = vec![
        s.t_s,
        s.roll_rad,
        s.pitch_rad,
        s.yaw_rad,
        s.depth_m,
        s.speed_scale,
        s.declination_rad,
        s.compass_innovation_rad,
        s.water_speed_innovation_m_s,
    ];
    v.extend(s.attitude.coords.iter());
    v.extend(s.rates_rad_s.iter());
    v.extend(s.vel_ne_m_s.iter());
    v.extend(s.pos_ne_m.iter());
    v.extend(s.current_ne_m_s.iter());
    v.extend(s.gyro_bias_rad_s.iter());
    v.extend(s.gps_innovation_ne_m.iter());
    v.extend(s.compass_heading_rad);
    if let Some(u) = &s.uncertainty {
        v.extend(u.pose.iter());
        v.extend(u.vel_ned.iter());
        v.extend(u.current_ne.iter());
        v.extend(u.gyro_bias.iter());
        v.extend([u.gps_ratio, u.heading_ratio, u.speed_ratio, u.depth_ratio]);
    }
    for p in [s.origin, s.position].into_iter().flatten() {
        v.extend([p.lat_deg, p.lon_deg, p.alt_m]);
    }
    let in_range = |x: f64, ok: bool, what: &str| (!ok).then(|| format!("{what} {x}"));
    if !v.iter().all(|x| x.is_finite()) {
        return Some(format!("not finite: {s:?}"));
    }
    in_range(s.roll_rad, s.roll_rad > -PI && s.roll_rad <= PI, "roll")
        .or_else(|| {
            let p = s.pitch_rad;
            in_range(p, (-FRAC_PI_2..=FRAC_PI_2).contains(&p), "pitch")
        })
        .or_else(|| in_range(s.yaw_rad, (0.0..TAU).contains(&s.yaw_rad), "yaw"))
        .or_else(|| {
            let h = s.compass_heading_rad?;
            in_range(h, (0.0..TAU).contains(&h), "compass heading")
        })
}

pub fn go(req: RunRequest) -> RunOutput {
    run(&req).expect("the run starts")
}

/// Heading difference, degrees, in (−180, 180].
pub fn wrap_deg(a: f64) -> f64 {
    let w = a.rem_euclid(360.0);
    if w > 180.0 {
        w - 360.0
    } else {
        w
    }
}

pub fn yaw_err_deg(r: &Row) -> f64 {
    wrap_deg(r.yaw_deg - r.true_yaw_deg)
}

pub fn rms(v: impl IntoIterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v {
        s += x * x;
        n += 1;
    }
    assert!(n > 0, "rms of nothing");
    (s / n as f64).sqrt()
}

pub fn mean(v: &[f64]) -> f64 {
    assert!(!v.is_empty(), "mean of nothing");
    v.iter().sum::<f64>() / v.len() as f64
}

pub fn std_dev(v: &[f64]) -> f64 {
    let m = mean(v);
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
}

pub fn max(v: impl IntoIterator<Item = f64>) -> f64 {
    v.into_iter().fold(f64::NEG_INFINITY, f64::max)
}

/// Rows from `t0` on (after the calibration at rest).
pub fn after(rows: &[Row], t0: f64) -> Vec<Row> {
    rows.iter().filter(|r| r.t_s >= t0).copied().collect()
}

/// What a run hands to the filter: each measurement, changed or dropped by `edit`.
pub type Edit<'a> = &'a mut dyn FnMut(&mut Measurement) -> bool;
/// What a run shows at every tenth IMU tick: the filter (to reconfigure), its state, the true
/// horizontal position in the filter's frame, and the truth.
pub type Look<'a> = &'a mut dyn FnMut(&mut NavFilter, &NavState, Vector2<f64>, &Truth);

/// Runs auv-survey (seed 1) through a filter for `seconds`, every measurement through `edit`
/// (return false to drop it), and calls `look` at every IMU tick with the state and the truth's
/// horizontal position in the filter's frame.
pub fn survey(sets: &[(&str, f64)], seconds: f64, edit: Edit, look: Look) {
    let mut req = RunRequest::new("auv-survey").seed(1).duration(seconds);
    for (n, v) in sets {
        req = req.set(n, *v);
    }
    let prep = prepare(&req).expect("the scenario starts");
    let mut f = NavFilter::new(prep.filter_config.clone());
    let mut source = sans::offline::SimSource::new(prep, Some(None));
    let mut tick = 0u64;
    while let Some((truth, ms, sim)) = source.step_alone() {
        for m in ms {
            let mut m = m.clone();
            if edit(&mut m) {
                f.handle(&m);
            }
        }
        tick += 1;
        if (tick - 1) % 10 != 0 {
            continue;
        }
        let s = f.state();
        let v = truth.vehicle.pos_ned_m;
        let true_ne = match s.origin {
            Some(o) => {
                let g = sim.frame().to_geo([v.x, v.y, v.z]);
                let p = LocalFrame::new(o).to_ned(&g);
                Vector2::new(p[0], p[1])
            }
            None => Vector2::new(v.x, v.y),
        };
        look(&mut f, &s, true_ne, truth);
    }
}

/// `sans ARGS`, the binary under test, from the test's directory.
pub fn sans(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_sans"))
        .args(args)
        .output()
        .expect("sans runs")
}

/// Bytes of an output as text.
pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// A command's standard error as text.
pub fn stderr(o: &std::process::Output) -> String {
    text(&o.stderr)
}

/// `name` in a temp folder of this test process for `topic` (created).
pub fn tmp_file(topic: &str, name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("sans-{topic}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}
