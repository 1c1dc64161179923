//! `sans calibrate`: the deviation table from a swing and from GPS course, hard and soft iron
//! from an ellipsoid fit, gyro biases at rest; known values recovered, bad data refused.

use super::common::{sans, stderr};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use rand_xoshiro::Xoshiro256PlusPlus;
use sans::calibrate::compass::{self, Coefficients, Pair};
use sans::calibrate::{gyro, mag};
use sans::config::Config;
use std::path::Path;

fn tmp(name: &str) -> std::path::PathBuf {
    super::common::tmp_file("calib", name)
}

/// The paper's Fig. 11 in shape: the largest deviation north–south (a cos ψ term of 2°), a
/// second harmonic of 1°, a small offset.
const TRUE_DEV: Coefficients = Coefficients {
    a_deg: 0.4,
    b_deg: -0.8,
    c_deg: 2.0,
    d_deg: 0.6,
    e_deg: -0.8,
};

/// The reading a compass with `TRUE_DEV` gives at a magnetic heading: r with r + dev(r) = m.
fn reading_at(magnetic_deg: f64) -> f64 {
    let mut r = magnetic_deg;
    for _ in 0..20 {
        r = magnetic_deg - TRUE_DEV.deviation_deg(r);
    }
    r.rem_euclid(360.0)
}

fn swing(step_deg: f64, from_deg: f64, to_deg: f64, noise_deg: f64, seed: u64) -> Vec<Pair> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let noise = Normal::new(0.0, noise_deg).unwrap();
    let mut out = Vec::new();
    let mut m = from_deg;
    while m < to_deg {
        out.push(Pair {
            compass_deg: reading_at(m),
            // The reference (the paper's transit: 0.5°) has the noise.
            magnetic_deg: m + noise.sample(&mut rng),
        });
        m += step_deg;
    }
    out
}

fn write_swing(path: &Path, pairs: &[Pair]) {
    let mut s = String::from("# a synthetic swing\nreference_deg,compass_deg\n");
    for p in pairs {
        s.push_str(&format!("{:.3},{:.3}\n", p.magnetic_deg, p.compass_deg));
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn swing_recovers_a_known_deviation_table() {
    // The paper's swing: every 10°, against a transit of 0.5° accuracy.
    let f = compass::fit(&swing(10.0, 0.0, 360.0, 0.5, 11)).unwrap();
    let truth = TRUE_DEV.table_deg();
    let worst = f
        .table_deg
        .iter()
        .zip(&truth)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    // Five coefficients from 36 readings with 0.5° noise: each entry's standard error is
    // 0.5·√(1/36 + 2/18) = 0.19° (the design is nearly orthogonal); the tolerance is 4 of them.
    assert!(worst < 0.75, "worst table entry off by {worst:.3}°: {f:?}");
    assert!(
        f.before_rms_deg > 1.5 && f.after_rms_deg < 0.55,
        "RMS {:.3} -> {:.3}",
        f.before_rms_deg,
        f.after_rms_deg
    );
    assert!(f.after_max_deg < f.before_max_deg);
    assert_eq!(f.points, 36);
    // One reading per 10° of magnetic heading; the deviation moves a few across sector edges.
    assert!(f.sectors.len() >= 33, "{}", f.sectors.len());
    // Without noise the series is recovered to the table's interpolation.
    let exact = compass::fit(&swing(5.0, 2.5, 360.0, 1e-9, 1)).unwrap();
    for (a, b) in exact.table_deg.iter().zip(&truth) {
        assert!((a - b).abs() < 1e-6, "{a} {b}");
    }
    assert!(exact.after_rms_deg < 0.03, "{}", exact.after_rms_deg);
}

#[test]
fn swing_cli_writes_a_config_the_unit_loads_and_keeps_the_rest_of_it() {
    let csv = tmp("swing.csv");
    write_swing(&csv, &swing(10.0, 0.0, 360.0, 0.3, 5));
    let cfg = tmp("with-gains.toml");
    std::fs::write(
        &cfg,
        "[params]\nSANS_K2 = 0.2\nSANS_DEV_000 = 9.0\n\n[[input]]\nname = \"compass\"\nurl = \"udpin:127.0.0.1:5555\"\nformat = \"tcm2\"\n",
    )
    .unwrap();
    let o = sans(&[
        "calibrate",
        "compass",
        csv.to_str().unwrap(),
        "--write-params",
        cfg.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("without the table") && err.contains("with it"),
        "{err}"
    );
    let c = Config::load(&cfg).unwrap();
    let get = |n: &str| c.params.iter().find(|(k, _)| k == n).map(|(_, v)| *v);
    assert_eq!(get("SANS_K2"), Some(0.2));
    assert_eq!(get("SANS_DEV_EN"), Some(1.0));
    assert_eq!(c.inputs.len(), 1);
    let truth = TRUE_DEV.table_deg();
    for (i, t) in truth.iter().enumerate() {
        let v = get(sans::params::deviation_name(i)).unwrap();
        // 0.3° noise: standard error 0.11° per entry, the tolerance 4 of them.
        assert!((v - t).abs() < 0.45, "entry {i}: {v} against {t}");
    }
    // Standard output is the same table as a [params] snippet.
    let out = String::from_utf8(o.stdout).unwrap();
    let snippet = Config::parse(&out, "stdout").unwrap();
    assert_eq!(snippet.params.len(), 37);

    // A file that is not a config is refused and left as it was.
    let junk = tmp("junk.toml");
    std::fs::write(&junk, "this is not = = toml").unwrap();
    let o = sans(&[
        "calibrate",
        "compass",
        csv.to_str().unwrap(),
        "--write-params",
        junk.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("not overwritten"), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(&junk).unwrap(),
        "this is not = = toml"
    );
}

#[test]
fn too_little_or_poorly_covered_or_wrong_swing_data_is_refused_clearly() {
    let few = compass::fit(&swing(60.0, 0.0, 360.0, 0.1, 1)).unwrap_err();
    assert!(few.to_string().contains("at least 8"), "{few}");
    let half = compass::fit(&swing(10.0, 0.0, 180.0, 0.1, 1)).unwrap_err();
    assert!(half.to_string().contains("leave a gap of 18"), "{half}");
    // True headings against a compass 40° off (declination forgotten): not a deviation.
    let mut wrong = swing(10.0, 0.0, 360.0, 0.1, 1);
    for p in &mut wrong {
        p.magnetic_deg += 40.0;
    }
    let e = compass::fit(&wrong).unwrap_err();
    assert!(e.to_string().contains("more than the 30°"), "{e}");

    let bad = tmp("bad-swing.csv");
    std::fs::write(&bad, "heading,compass_deg\n10,12\n").unwrap();
    let o = sans(&["calibrate", "compass", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert_eq!(
        stderr(&o).trim(),
        format!(
            "sans: error: '{}': no column reference_deg in the header (heading,compass_deg); a swing CSV has the columns reference_deg and compass_deg, and a log (NMEA, a recording, a .tlog) needs --from-gps",
            bad.display()
        )
    );
    std::fs::write(&bad, "reference_deg,compass_deg\n10,12\n20,abc\n").unwrap();
    let o = sans(&["calibrate", "compass", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("line 3: compass_deg 'abc' is not a finite number"));
    let o = sans(&["calibrate", "compass", "/nonexistent/swing.csv"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("cannot read '/nonexistent/swing.csv'"));
    assert_eq!(stderr(&o).lines().count(), 1);
}

fn nmea(body: &str) -> String {
    let ck = body.bytes().fold(0u8, |a, b| a ^ b);
    format!("${body}*{ck:02X}\r\n")
}

/// A boat circling slowly (1°/s at 3 m/s) for three turns: RMC (course and speed over ground)
/// and HDG (the compass, with its variation of 13° E) once a second. No leeway, no current.
fn circling_log(path: &Path, seed: u64) {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let noise = Normal::new(0.0, 0.3).unwrap();
    let (mut lat, mut lon) = (36.6_f64, -121.9_f64);
    let mut s = String::new();
    for k in 0..1080u32 {
        let true_deg = (k as f64 * 1.0).rem_euclid(360.0);
        let speed = 3.0;
        lat += speed * true_deg.to_radians().cos() / 111_120.0;
        lon += speed * true_deg.to_radians().sin() / (111_120.0 * lat.to_radians().cos());
        let (hh, mm, ss) = (10 + k / 3600, (k / 60) % 60, k % 60);
        let lat_min = (lat.abs() - lat.abs().floor()) * 60.0;
        let lon_min = (lon.abs() - lon.abs().floor()) * 60.0;
        let rmc = format!(
            "GPRMC,{hh:02}{mm:02}{ss:02}.00,A,{:02}{:07.4},N,{:03}{:07.4},W,{:.2},{:.1},150626,,",
            lat.abs().floor(),
            lat_min,
            lon.abs().floor(),
            lon_min,
            speed / 0.514444,
            true_deg
        );
        let magnetic = true_deg - 13.0;
        let reading = reading_at(magnetic) + noise.sample(&mut rng);
        let hdg = format!("HCHDG,{:.1},,,13.0,E", reading.rem_euclid(360.0));
        s.push_str(&nmea(&rmc));
        s.push_str(&nmea(&hdg));
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn from_gps_recovers_the_table_from_a_circling_boat_and_refuses_a_straight_line() {
    let log = tmp("circling.nmea");
    circling_log(&log, 3);
    let o = sans(&[
        "calibrate",
        "compass",
        log.to_str().unwrap(),
        "--from-gps",
        "--write-params",
        tmp("gps-dev.toml").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("caveat: course over ground includes leeway"));
    let c = Config::load(&tmp("gps-dev.toml")).unwrap();
    let truth = TRUE_DEV.table_deg();
    let mut worst: f64 = 0.0;
    for (i, t) in truth.iter().enumerate() {
        let v = c
            .params
            .iter()
            .find(|(k, _)| k == sans::params::deviation_name(i))
            .unwrap()
            .1;
        worst = worst.max((v - t).abs());
    }
    // 30 pairs per 10° sector with 0.3° noise, HDG to 0.1°: the table within 0.25°.
    assert!(worst < 0.25, "worst entry off by {worst:.3}°");

    // The same boat on one course only: every reading in one sector.
    let straight = tmp("straight.nmea");
    let mut s = String::new();
    for k in 0..300u32 {
        s.push_str(&nmea(&format!(
            "GPRMC,10{:02}{:02}.00,A,3636.0000,N,12154.0000,W,6.00,45.0,150626,,",
            k / 60,
            k % 60
        )));
        s.push_str(&nmea("HCHDG,31.0,,,13.0,E"));
    }
    std::fs::write(&straight, s).unwrap();
    let o = sans(&[
        "calibrate",
        "compass",
        straight.to_str().unwrap(),
        "--from-gps",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("1 points (swing readings, or for --from-gps 10° sectors with enough pairs): at least 8"), "{}", stderr(&o));
}

/// A symmetric distortion (soft iron) and an offset (hard iron), µT.
fn distorted_sphere(n: usize, seed: u64) -> (Vec<[f64; 3]>, Matrix3<f64>, Vector3<f64>) {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let normal = Normal::new(0.0, 1.0).unwrap();
    let noise = Normal::new(0.0, 0.1).unwrap();
    let distortion = Matrix3::new(1.15, 0.05, -0.03, 0.05, 0.92, 0.04, -0.03, 0.04, 1.02);
    let hard = Vector3::new(12.0, -30.5, 45.2);
    let raw = (0..n)
        .map(|_| {
            let d = Vector3::new(
                normal.sample(&mut rng),
                normal.sample(&mut rng),
                normal.sample(&mut rng),
            )
            .normalize();
            let b = distortion * (d * 48.0) + hard;
            [
                b.x + noise.sample(&mut rng),
                b.y + noise.sample(&mut rng),
                b.z + noise.sample(&mut rng),
            ]
        })
        .collect();
    (raw, distortion, hard)
}

#[test]
fn mag_fit_recovers_known_hard_and_soft_iron() {
    let (raw, distortion, hard) = distorted_sphere(2000, 9);
    let f = mag::fit(&raw).unwrap();
    for i in 0..3 {
        assert!(
            (f.calibration.hard_iron[i] - hard[i]).abs() < 0.1,
            "hard iron {:?} against {hard:?}",
            f.calibration.hard_iron
        );
    }
    // The symmetric correction of a symmetric distortion is its inverse, scaled to det 1.
    let expected = distortion.try_inverse().unwrap() * distortion.determinant().cbrt();
    for i in 0..3 {
        for j in 0..3 {
            let got = f.calibration.soft_iron[i][j];
            assert!(
                (got - expected[(i, j)]).abs() < 0.003,
                "soft iron [{i}][{j}] {got} against {}",
                expected[(i, j)]
            );
        }
    }
    assert!(f.before.std_percent() > 3.0, "{:?}", f.before);
    assert!(f.after.std_percent() < 0.4, "{:?}", f.after);
    assert!((f.radius - 48.0 * distortion.determinant().cbrt()).abs() < 0.1);

    // The snippet is what an [[input]] table takes, and applies as the fit does.
    let text = mag::snippet(&f, "synthetic");
    let cfg = format!(
        "[[input]]\nname = \"imu\"\nurl = \"udpin:127.0.0.1:5556\"\nformat = \"line\"\n{text}"
    );
    let c = Config::parse(&cfg, "snippet").unwrap();
    let m = c.inputs[0].mounting.mag;
    for r in raw.iter().take(50) {
        let a = m.apply(*r);
        let b = f.calibration.apply(*r);
        for i in 0..3 {
            assert!((a[i] - b[i]).abs() < 1e-3, "{a:?} {b:?}");
        }
        assert!((Vector3::from(a).norm() - f.radius).abs() < 1.0);
    }
}

#[test]
fn mag_cli_on_a_broad_trial_narrows_the_field_strength_and_refuses_a_level_turn() {
    let trial = crate::common::data_file("broad/01_undisturbed_slow_rotation_A.csv");
    let out = tmp("mag.toml");
    let o = sans(&[
        "calibrate",
        "mag",
        trial.to_str().unwrap(),
        "--write",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let raw = mag::read_raw(&trial).unwrap();
    let f = mag::fit(&raw).unwrap();
    // Measured: 1.519 -> 1.196 µT (3.52 % -> 2.70 %).
    assert!(
        f.after.std < 0.85 * f.before.std,
        "{:?} {:?}",
        f.before,
        f.after
    );
    assert_eq!(
        std::fs::read_to_string(&out).unwrap(),
        String::from_utf8(o.stdout).unwrap()
    );

    // A level turn: the readings lie on a circle, which no ellipsoid is fitted to.
    let circle = tmp("circle.csv");
    let mut s = String::from("mx,my,mz\n");
    for k in 0..360 {
        let a = (k as f64).to_radians();
        s.push_str(&format!(
            "{},{},{}\n",
            20.0 * a.cos() + 3.0,
            20.0 * a.sin() - 1.0,
            44.0
        ));
    }
    std::fs::write(&circle, s).unwrap();
    let o = sans(&["calibrate", "mag", circle.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("too few orientations") || stderr(&o).contains("spread"),
        "{}",
        stderr(&o)
    );
    assert_eq!(stderr(&o).lines().count(), 1);
    let few = mag::fit(&raw[..10]).unwrap_err();
    assert!(few.to_string().contains("at least 30"), "{few}");
}

/// 30 s at rest at 100 Hz: biases plus white noise, gravity along −z; `motion` adds to rates.
fn rest_csv(path: &Path, bias: Vector3<f64>, motion: impl Fn(f64) -> (Vector3<f64>, Vector3<f64>)) {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
    let g_noise = Normal::new(0.0, 0.003).unwrap();
    let a_noise = Normal::new(0.0, 0.02).unwrap();
    let mut s = String::from("t_s,gx,gy,gz,ax,ay,az\n");
    for k in 0..3000 {
        let t = k as f64 * 0.01;
        let (w, a) = motion(t);
        let g = bias + w;
        let f = Vector3::new(0.0, 0.0, -9.81) + a;
        s.push_str(&format!(
            "{t},{},{},{},{},{},{}\n",
            g.x + g_noise.sample(&mut rng),
            g.y + g_noise.sample(&mut rng),
            g.z + g_noise.sample(&mut rng),
            f.x + a_noise.sample(&mut rng),
            f.y + a_noise.sample(&mut rng),
            f.z + a_noise.sample(&mut rng),
        ));
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn gyro_bias_is_recovered_at_rest_and_refused_when_moving() {
    let bias = Vector3::new(0.01, -0.005, 0.002);
    let still = tmp("still.csv");
    rest_csv(&still, bias, |_| (Vector3::zeros(), Vector3::zeros()));
    let d = gyro::from_csv(&still).unwrap();
    let b = gyro::estimate(&d, 20.0).unwrap();
    for i in 0..3 {
        // 3000 samples of 0.003 rad/s noise: standard error 5.5e-5 rad/s.
        assert!(
            (b.bias_rad_s[i] - bias[i]).abs() < 2e-4,
            "{:?} against {bias:?}",
            b.bias_rad_s
        );
        assert!(
            b.std_error_rad_s[i] > 1e-5 && b.std_error_rad_s[i] < 1.5e-4,
            "{:?}",
            b.std_error_rad_s
        );
        assert!((b.first_cal_s_bias_rad_s[i] - bias[i]).abs() < 3e-4);
    }
    let o = sans(&["calibrate", "gyro", still.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8(o.stdout).unwrap();
    assert!(out.contains("no parameter for a fixed gyro bias"), "{out}");
    assert!(out.contains("x +0.0100"), "{out}");

    // Turning back and forth, turning steadily, tilting slowly, vibrating: refused.
    type Motion = Box<dyn Fn(f64) -> (Vector3<f64>, Vector3<f64>)>;
    let cases: [(&str, Motion, &str); 4] = [
        (
            "rocking.csv",
            Box::new(|t: f64| {
                (
                    Vector3::new(0.0, 0.0, 0.2 * (t * 2.0).sin()),
                    Vector3::zeros(),
                )
            }),
            "the z rate varies",
        ),
        (
            "turning.csv",
            Box::new(|_| (Vector3::new(0.0, 0.0, 0.1), Vector3::zeros())),
            "the vehicle was turning",
        ),
        (
            "tilting.csv",
            Box::new(|t: f64| {
                let tilt = (2.0 * t / 30.0).to_radians();
                (
                    Vector3::zeros(),
                    Vector3::new(9.81 * tilt.sin(), 0.0, 9.81 * (1.0 - tilt.cos())),
                )
            }),
            "gravity's direction turned",
        ),
        (
            "vibrating.csv",
            Box::new(|t: f64| {
                (
                    Vector3::zeros(),
                    Vector3::new(0.0, 0.5 * (t * 60.0).sin(), 0.0),
                )
            }),
            "the y specific force varies",
        ),
    ];
    for (name, motion, why) in cases {
        let p = tmp(name);
        rest_csv(&p, bias, motion);
        let o = sans(&["calibrate", "gyro", p.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{name}");
        let e = stderr(&o);
        assert!(e.contains("not at rest") && e.contains(why), "{name}: {e}");
        assert_eq!(e.lines().count(), 1, "{e}");
    }
    // BROAD's slow rotation is not at rest either.
    let trial = crate::common::data_file("broad/01_undisturbed_slow_rotation_A.csv");
    let o = sans(&["calibrate", "gyro", trial.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("not at rest"));
    // An NMEA log has no IMU.
    let log = tmp("no-imu.nmea");
    let mut s = String::new();
    for k in 0..20 {
        s.push_str(&nmea(&format!(
            "GPRMC,1000{k:02}.00,A,3636.0000,N,12154.0000,W,0.00,45.0,150626,,"
        )));
        s.push_str(&nmea("HCHDG,31.0,,,13.0,E"));
    }
    std::fs::write(&log, s).unwrap();
    let o = sans(&["calibrate", "gyro", log.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("no IMU samples"), "{}", stderr(&o));
}
