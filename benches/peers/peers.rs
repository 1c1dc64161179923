//! The attitude update of published Rust peers beside SANS's own, on the same BROAD trial
//! (issue 8, item 5): the `ahrs` crate's Madgwick and Mahony and `vqf-rs`'s VQF, each fed the
//! trial's 9-axis samples in the sensor frame at its 285.7 Hz. Times one update each; before
//! timing, prints each filter's BROAD total RMSE over the whole trial with
//! `sans::replay::broad`'s metric, for context only (the peers run with their crates' default
//! or textbook gains, untuned). Fails when the trial is not there (tools/fetch-data.sh gets it).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra034::{UnitQuaternion as Uq34, Vector3 as V34};
use sans::params::Params;
use sans::replay::broad::{self, Quat, Trial, SAMPLE_PERIOD_S};
use std::path::Path;

/// Under the repository's tests/data, got by tools/fetch-data.sh.
const TRIAL: &str = "tests/data/broad/07_undisturbed_fast_rotation_B.csv";

fn v34(v: &nalgebra::Vector3<f64>) -> V34<f64> {
    V34::new(v.x, v.y, v.z)
}

/// The `ahrs` filters estimate the sensor-to-earth rotation with earth x along the horizontal
/// magnetic field and z up (north-west-up); BROAD's world is east-north-up: a quarter turn
/// about z.
fn enu_from_nwu(q: &Uq34<f64>) -> Quat {
    let r = Uq34::from_axis_angle(&nalgebra034::Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
    let q = r * q;
    [q.w, q.i, q.j, q.k]
}

/// Runs one of the `ahrs` crate's filters (Madgwick, Mahony) over the trial.
fn ahrs_run(mut f: impl ahrs::Ahrs<f64>, trial: &Trial) -> Vec<Quat> {
    (0..trial.t_s.len())
        .map(|i| {
            let q = *f
                .update(
                    &v34(&trial.gyro_s_rad_s[i]),
                    &v34(&trial.accel_s_m_s2[i]),
                    &v34(&trial.mag_s_ut[i]),
                )
                .unwrap_or(&Uq34::identity());
            enu_from_nwu(&q)
        })
        .collect()
}

fn arr(v: &nalgebra::Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// VQF estimates the sensor-to-ENU rotation, BROAD's own convention (the same authors).
fn vqf(trial: &Trial) -> Vec<Quat> {
    let mut f = vqf_rs::VQF::new(SAMPLE_PERIOD_S, None, None, None);
    (0..trial.t_s.len())
        .map(|i| {
            f.update(
                arr(&trial.gyro_s_rad_s[i]),
                arr(&trial.accel_s_m_s2[i]),
                Some(arr(&trial.mag_s_ut[i])),
            );
            let q = f.quat_9d();
            [q.0, q.1, q.2, q.3]
        })
        .collect()
}

fn sans_params(filter: f64) -> Params {
    let mut p = Params::default();
    for (name, v) in broad::DEFAULT_PARAMS {
        p.set(name, v).expect("a BROAD default parameter");
    }
    p.set("SANS_FILTER", filter).expect("SANS_FILTER");
    p
}

fn peers(c: &mut Criterion) {
    // This crate is benches/peers/ of the repository.
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(TRIAL);
    // `cargo test --all-targets` runs the benches once as tests: a missing trial fails them
    // with the command that gets it, rather than passing with nothing measured.
    assert!(path.is_file(), "{}", sans::data::missing(&path));
    let trial = broad::read(&path).unwrap_or_else(|e| panic!("{e}"));
    let n = trial.t_s.len();
    for (name, q) in [
        (
            "SANS complementary (BROAD defaults)",
            broad::replay(&trial, &sans_params(0.0)),
        ),
        (
            "SANS Kalman (BROAD defaults)",
            broad::replay(&trial, &sans_params(1.0)),
        ),
        (
            "ahrs Madgwick (beta 0.1)",
            ahrs_run(ahrs::Madgwick::new(SAMPLE_PERIOD_S, 0.1), &trial),
        ),
        (
            "ahrs Mahony (kp 0.5, ki 0)",
            ahrs_run(ahrs::Mahony::new(SAMPLE_PERIOD_S, 0.5, 0.0), &trial),
        ),
        ("vqf-rs VQF (defaults)", vqf(&trial)),
    ] {
        match trial.rmse(&q) {
            Some(r) => eprintln!(
                "peers: BROAD trial 07, {n} samples, {name}: total RMSE {:.2} deg (heading {:.2}, inclination {:.2})",
                r.total_deg, r.heading_deg, r.inclination_deg
            ),
            None => eprintln!("peers: {name}: no RMSE (no truth)"),
        }
    }
    let mut i = 0usize;
    let mut next = || {
        i = (i + 1) % n;
        i
    };
    bench_ahrs(
        c,
        "peer ahrs Madgwick: one 9-axis update",
        ahrs::Madgwick::new(SAMPLE_PERIOD_S, 0.1),
        &trial,
        &mut next,
    );
    bench_ahrs(
        c,
        "peer ahrs Mahony: one 9-axis update",
        ahrs::Mahony::new(SAMPLE_PERIOD_S, 0.5, 0.0),
        &trial,
        &mut next,
    );
    let mut f = vqf_rs::VQF::new(SAMPLE_PERIOD_S, None, None, None);
    c.bench_function("peer vqf-rs VQF: one 9-axis update", |b| {
        b.iter(|| {
            let k = next();
            f.update(
                arr(&trial.gyro_s_rad_s[k]),
                arr(&trial.accel_s_m_s2[k]),
                Some(arr(&trial.mag_s_ut[k])),
            );
            black_box(f.quat_9d().0)
        })
    });
}

/// Times one update of an `ahrs` filter on the trial's sample `next()` gives.
fn bench_ahrs(
    c: &mut Criterion,
    name: &str,
    mut f: impl ahrs::Ahrs<f64>,
    trial: &Trial,
    next: &mut impl FnMut() -> usize,
) {
    c.bench_function(name, |b| {
        b.iter(|| {
            let k = next();
            let g = v34(&trial.gyro_s_rad_s[k]);
            let a = v34(&trial.accel_s_m_s2[k]);
            let m = v34(&trial.mag_s_ut[k]);
            black_box(f.update(&g, &a, &m).ok().copied())
        })
    });
}

criterion_group!(benches, peers);
criterion_main!(benches);
