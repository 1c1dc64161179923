//! Helpers shared by the test modules.

use sans::offline::{run, Row, RunOutput, RunRequest};

pub const FT: f64 = 0.3048;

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
