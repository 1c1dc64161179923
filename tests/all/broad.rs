//! BROAD (`tests/data/broad/`, got by tools/fetch-data.sh): the Rust port of its error metric against the README's
//! figures and against `broad_error.py` itself, both filters' orientation RMSEs on the three
//! trials, the complementary filter's on all nine, and `sans replay --format broad` on a short
//! cut of a trial and on bad files.

use super::common::sans;
use sans::compare::{Split, BROAD_PEERS, BROAD_TRIALS};
use sans::params::Params;
use sans::replay::broad::{self, Quat, Rmse, Trial};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

const TRIALS: [&str; 3] = [
    "01_undisturbed_slow_rotation_A",
    "07_undisturbed_fast_rotation_B",
    "28_disturbed_stationary_magnet_A",
];

fn trial_path(name: &str) -> PathBuf {
    crate::common::data_file(&format!("broad/{name}.csv"))
}

/// The three trials, read once for every test of this module.
fn trials() -> &'static [Trial] {
    static T: OnceLock<Vec<Trial>> = OnceLock::new();
    T.get_or_init(|| {
        std::thread::scope(|s| {
            let handles: Vec<_> = TRIALS
                .iter()
                .map(|n| s.spawn(move || broad::read(&trial_path(n)).expect("the trial reads")))
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        })
    })
}

/// One filter on one trial.
struct Run {
    trial: usize,
    filter: f64,
    q_es: Vec<Quat>,
    rmse: Rmse,
}

fn filter_name(f: f64) -> &'static str {
    if f == 1.0 {
        "Kalman"
    } else {
        "complementary"
    }
}

/// Both filters (SANS_FILTER 0 and 1) on the three trials, with the replay's default
/// parameters, computed once (in parallel) for every test of this module.
fn runs() -> &'static [Run] {
    static R: OnceLock<Vec<Run>> = OnceLock::new();
    R.get_or_init(|| {
        let trials = trials();
        let jobs: Vec<(usize, f64)> = (0..3).flat_map(|t| [(t, 0.0), (t, 1.0)]).collect();
        let mut runs: Vec<Run> = in_two_threads(&jobs, |&(t, f)| {
            let q_es = broad::replay(&trials[t], &broad_params(f));
            let rmse = trials[t].rmse(&q_es).expect("movement with truth");
            Run {
                trial: t,
                filter: f,
                q_es,
                rmse,
            }
        });
        runs.sort_by(|a, b| {
            (a.filter, a.trial)
                .partial_cmp(&(b.filter, b.trial))
                .unwrap()
        });
        for r in &runs {
            eprintln!(
                "BROAD {} {:>13}: total {:7.3}°, heading {:7.3}°, inclination {:7.3}°",
                &TRIALS[r.trial][..2],
                filter_name(r.filter),
                r.rmse.total_deg,
                r.rmse.heading_deg,
                r.rmse.inclination_deg
            );
        }
        runs
    })
}

#[test]
fn broad_metric_reproduces_the_readme_identity_figures_on_all_three_trials() {
    // README "Reference numbers": identity q = [1, 0, 0, 0], total / heading / inclination.
    let readme = [
        (114.009, 79.929, 93.799, 36_007, 35_855),
        (82.408, 76.057, 36.058, 33_617, 33_617),
        (111.595, 82.915, 88.323, 31_153, 30_790),
    ];
    for (t, (total, heading, incl, moving, used)) in trials().iter().zip(readme) {
        let identity = vec![[1.0, 0.0, 0.0, 0.0]; t.t_s.len()];
        let r = t.rmse(&identity).unwrap();
        eprintln!("{r:?}");
        assert!((r.total_deg - total).abs() < 1e-3, "{r:?}");
        assert!((r.heading_deg - heading).abs() < 1e-3, "{r:?}");
        assert!((r.inclination_deg - incl).abs() < 1e-3, "{r:?}");
        assert_eq!((r.movement_samples, r.used_samples), (moving, used));
    }
}

/// The project's Python: .venv's (tools/requirements.txt has numpy), else python3.
fn python() -> PathBuf {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    if venv.exists() {
        venv
    } else {
        PathBuf::from("python3")
    }
}

/// The number after `"key":` in broad_error.py's --json output.
fn json_number(json: &str, key: &str) -> f64 {
    let at = json
        .find(&format!("\"{key}\""))
        .unwrap_or_else(|| panic!("{key} in {json}"));
    let rest = json[at..].split_once(':').unwrap().1;
    let end = rest.find([',', '}', '\n']).unwrap();
    rest[..end].trim().parse().unwrap()
}

fn tmp_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sans-broad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn broad_error_py_on_our_output_agrees_with_the_rust_metric() {
    let dir = tmp_dir();
    for r in runs() {
        let name = TRIALS[r.trial];
        let out = dir.join(format!("{name}-{}.csv", r.filter));
        broad::write_estimates(
            &trials()[r.trial].t_s,
            &r.q_es,
            std::fs::File::create(&out).unwrap(),
        )
        .unwrap();
        let o = Command::new(python())
            .arg(crate::common::data_file("broad/broad_error.py"))
            .arg(trial_path(name))
            .arg(&out)
            .arg("--json")
            .output()
            .expect("python runs");
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(
            o.status.success(),
            "broad_error.py failed (numpy missing? tools/test-all.sh installs tools/requirements.txt into .venv): {stderr}"
        );
        // One estimate for every sample: nothing for the script to warn about.
        assert!(!stderr.contains("warning"), "{stderr}");
        let json = String::from_utf8_lossy(&o.stdout);
        for (key, rust) in [
            ("total_rmse_deg", r.rmse.total_deg),
            ("heading_rmse_deg", r.rmse.heading_deg),
            ("inclination_rmse_deg", r.rmse.inclination_deg),
        ] {
            let py = json_number(&json, key);
            eprintln!(
                "{name} {}: {key} python {py:.9} rust {rust:.9}",
                filter_name(r.filter)
            );
            assert!((py - rust).abs() < 1e-6, "{key}: python {py} rust {rust}");
        }
        assert_eq!(
            json_number(&json, "movement_samples_used") as usize,
            r.rmse.used_samples
        );
        std::fs::remove_file(&out).ok();
    }
}

/// The total RMSE (°) of `filter` (SANS_FILTER) on each of the nine shared trials, in
/// `sans::compare::BROAD_TRIALS`'s order (the README's fixed split is in it), two threads.
fn nine_trial_totals(filter: f64) -> Vec<f64> {
    in_two_threads(&BROAD_TRIALS, |(name, _)| {
        let trial = broad::read(&trial_path(name)).expect("the trial reads");
        let q_es = broad::replay(&trial, &broad_params(filter));
        trial.rmse(&q_es).expect("movement with truth").total_deg
    })
}

/// The replay's BROAD parameters (`broad::DEFAULT_PARAMS`) with SANS_FILTER = `filter`.
fn broad_params(filter: f64) -> Params {
    Params::with_values(
        broad::DEFAULT_PARAMS
            .iter()
            .chain(&[("SANS_FILTER", filter)]),
    )
    .expect("BROAD's parameters are registered")
}

/// `f` of each item, in order, on two threads (the machine's two cores): the trials take
/// seconds each.
fn in_two_threads<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let f = &f;
    std::thread::scope(|s| {
        let handles: Vec<_> = items
            .chunks(items.len().div_ceil(2).max(1))
            .map(|chunk| s.spawn(move || chunk.iter().map(f).collect::<Vec<_>>()))
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    })
}

#[test]
fn complementary_filter_reaches_the_issue_targets_on_the_nine_trials() {
    // Issue 16: mean total RMSE at most 4°, no trial over 10°. Measured with the quaternion
    // attitude (docs/complementary-attitude.md): 2.68° mean, the worst 3.95° (28); with the
    // Euler angles it was 15.64°, 51.38° in 07 (pitch through ±90°).
    let totals = nine_trial_totals(0.0);
    for ((name, split), total) in BROAD_TRIALS.iter().zip(&totals) {
        eprintln!("{name} ({}): total {total:.3}°", split.name());
        assert!(*total <= 10.0, "{name}: total {total:.3}° > 10°");
    }
    let mean = |set: Option<Split>| {
        let v: Vec<f64> = BROAD_TRIALS
            .iter()
            .zip(&totals)
            .filter(|((_, s), _)| set.is_none_or(|want| *s == want))
            .map(|(_, t)| *t)
            .collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let all = mean(None);
    eprintln!(
        "complementary: tuning {:.3}°, report {:.3}°, all nine {all:.3}°",
        mean(Some(Split::Tuning)),
        mean(Some(Split::Report))
    );
    assert!(all <= 4.0, "mean total RMSE {all:.3}° > 4°");
    // The fast rotations through pitch ±90° are no longer the worst.
    let at07 = BROAD_TRIALS.iter().position(|(n, _)| n.starts_with("07_"));
    let t07 = totals[at07.expect("trial 07 is shared")];
    assert!(t07 <= 2.5, "07: {t07:.3}°");
}

#[test]
fn kalman_filter_broad_mean_total_rmse_reaches_the_causal_vqf() {
    // The issue's target: the causal (online) VQF's mean total RMSE over these three trials,
    // (1.986 + 1.755 + 4.042) / 3 = 2.594°, README "Reference numbers".
    let totals: Vec<f64> = runs()
        .iter()
        .filter(|r| r.filter == 1.0)
        .map(|r| r.rmse.total_deg)
        .collect();
    assert_eq!(totals.len(), 3);
    let mean = totals.iter().sum::<f64>() / 3.0;
    eprintln!("Kalman mean total RMSE {mean:.3}° ({totals:.3?})");
    assert!(mean <= 2.59, "Kalman mean total RMSE {mean:.3}° > 2.59°");
}

/// The first `n` lines (header included) of trial 01, written to the temp dir.
fn cut(n: usize, name: &str) -> PathBuf {
    let text = std::fs::read_to_string(trial_path(TRIALS[0])).unwrap();
    let mut out: String = text.lines().take(n).collect::<Vec<_>>().join("\n");
    out.push('\n');
    let path = tmp_dir().join(name);
    std::fs::write(&path, out).unwrap();
    path
}

/// Rotates a sensor-frame vector into ENU with q_ES = [w, x, y, z].
fn to_enu(q: &[f64], v: [f64; 3]) -> nalgebra::Vector3<f64> {
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        q[0], q[1], q[2], q[3],
    ));
    q * nalgebra::Vector3::from(v)
}

#[test]
fn replay_format_broad_writes_sensor_to_enu_quaternions_for_every_sample() {
    let input = cut(400, "cut.csv");
    let lines: Vec<Vec<f64>> = std::fs::read_to_string(&input)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    // Means over the rest: one sample's field is noisy (3.6° of azimuth, 1σ).
    let mean = |c: usize| lines.iter().map(|l| l[c]).sum::<f64>() / lines.len() as f64;
    let (acc, mag) = ([mean(4), mean(5), mean(6)], [mean(7), mean(8), mean(9)]);
    // (filter, --set SANS_DECL_DEG, the horizontal field's expected azimuth from +y toward +x)
    for (filter, decl, want_azimuth_deg) in [("0", "0", 0.0), ("1", "0", 0.0), ("1", "10", 10.0)] {
        let out = tmp_dir().join(format!("cut-{filter}-{decl}.csv"));
        let o = sans(&[
            "replay",
            input.to_str().unwrap(),
            "--format",
            "broad",
            "--set",
            &format!("SANS_FILTER={filter}"),
            "--set",
            &format!("SANS_DECL_DEG={decl}"),
            "--out",
            out.to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{stderr}");
        assert!(stderr.contains("399 samples"), "{stderr}");
        // The first 400 lines are at rest: no movement sample to score.
        assert!(stderr.contains("no movement sample"), "{stderr}");
        let text = std::fs::read_to_string(&out).unwrap();
        let mut rows = text.lines();
        assert_eq!(rows.next(), Some("t_s,qw,qx,qy,qz"));
        let rows: Vec<Vec<f64>> = rows
            .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
            .collect();
        assert_eq!(rows.len(), 399);
        for (r, l) in rows.iter().zip(&lines) {
            assert_eq!(r.len(), 5);
            assert_eq!(r[0], l[0], "t_s as given");
            let norm = r[1..].iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!((norm - 1.0).abs() < 1e-9 && r[1] >= 0.0, "{r:?}");
        }
        // At rest the estimate turns the mean specific force up (ENU +z) and the mean
        // horizontal field toward magnetic north (+y), or the declination east of it when one
        // is set.
        let q = &rows.last().unwrap()[1..];
        let up = to_enu(q, acc);
        let tilt_deg = (up.z / up.norm()).acos().to_degrees();
        let b = to_enu(q, mag);
        let azimuth_deg = b.x.atan2(b.y).to_degrees();
        eprintln!(
            "filter {filter} decl {decl}: tilt {tilt_deg:.2}°, field azimuth {azimuth_deg:.2}°"
        );
        assert!(tilt_deg < 0.5, "tilt {tilt_deg}°");
        assert!(
            (azimuth_deg - want_azimuth_deg).abs() < 1.0,
            "azimuth {azimuth_deg}°"
        );
    }
}

#[test]
fn replay_format_broad_refuses_bad_files_with_one_line_naming_the_place() {
    let good = cut(20, "good.csv");
    let text = std::fs::read_to_string(&good).unwrap();
    // A missing column: mag_y_ut (the 9th) cut out of every line.
    let no_column: String = text
        .lines()
        .map(|l| {
            let mut f: Vec<&str> = l.split(',').collect();
            f.remove(8);
            f.join(",") + "\n"
        })
        .collect();
    // A non-numeric value: line 5 (the 4th sample), column acc_z_m_s2.
    let not_number: String = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            let mut f: Vec<String> = l.split(',').map(String::from).collect();
            if i == 4 {
                f[6] = "9.8.1".into();
            }
            f.join(",") + "\n"
        })
        .collect();
    let dir = tmp_dir();
    for (name, content, wants) in [
        ("no-column.csv", no_column, vec!["no column 'mag_y_ut'"]),
        (
            "not-number.csv",
            not_number,
            vec!["line 5", "'acc_z_m_s2'", "'9.8.1' is not a number"],
        ),
    ] {
        let path = dir.join(name);
        std::fs::write(&path, content).unwrap();
        let p = path.to_str().unwrap();
        let out = dir.join(format!("{name}.out"));
        let o = sans(&[
            "replay",
            p,
            "--format",
            "broad",
            "--out",
            out.to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{stderr}");
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        assert!(
            stderr.starts_with("sans: error: ") && stderr.contains(p),
            "{stderr}"
        );
        for w in wants {
            assert!(stderr.contains(w), "{w} not in {stderr}");
        }
    }
    // No GPS to withhold.
    let o = sans(&[
        "replay",
        good.to_str().unwrap(),
        "--format",
        "broad",
        "--gps-outage",
        "1:2",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("GPS"));
}

/// Issue 16's targets for the Kalman filter on the nine shared trials, with causal VQF's
/// total RMSE on each (vqf 2.1.2, defaults, as measured for the issue): the mean at most VQF
/// offline's 2.34°, and no trial more than 2° worse than causal VQF. The Kalman filter's noises
/// were chosen on 01, 07, 28 and 32 only (docs/kalman-accuracy.md); the others are reported.
#[test]
fn kalman_filter_on_the_nine_trials_reaches_vqf_offline_and_stays_within_2_deg_of_causal_vqf() {
    // Causal VQF's total RMSE per trial: BROAD_PEERS's "VQF online 9D" row.
    let (_, causal) = BROAD_PEERS
        .iter()
        .find(|(name, _)| name.starts_with("VQF online"))
        .expect("causal VQF is a peer");
    let totals = nine_trial_totals(1.0);
    for (((name, _), [vqf, ..]), total) in BROAD_TRIALS.iter().zip(causal).zip(&totals) {
        eprintln!("{}: Kalman {total:.3}°, causal VQF {vqf:.3}°", &name[..2]);
        assert!(
            *total <= vqf + 2.0,
            "{name}: {total:.3}° against causal VQF's {vqf:.3}°"
        );
    }
    let mean = totals.iter().sum::<f64>() / 9.0;
    eprintln!("Kalman mean total RMSE over the nine trials {mean:.3}°");
    // Measured: 2.066°.
    assert!(mean <= 2.34, "mean {mean:.3}° above VQF offline's 2.34°");
}
