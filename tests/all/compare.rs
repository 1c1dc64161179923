//! `sans compare` on a quick configuration (auv-survey, 4 seeds of 25 minutes, the NMEA log
//! and BROAD): one table with every column, and the requirements of the Kalman filter
//! as numbers. These are the acceptance tests of its tuning.

use sans::compare::COLUMNS;
use std::process::Command;
use std::sync::OnceLock;

/// Seeds and duration of the quick configuration: long enough for the 10-minute dead
/// reckoning (from the last fix before 750 s), short enough for a test.
const SEEDS: &str = "4";
const DURATION_S: &str = "1500";

/// The table `sans compare` printed, run once for every test of this module.
fn table() -> &'static str {
    static T: OnceLock<String> = OnceLock::new();
    T.get_or_init(|| {
        // Each file checked here first, so that a missing one fails with the command that gets
        // it rather than with the table's absence.
        let log = crate::common::data_file(sans::compare::NMEA_LOG);
        for (t, _) in sans::compare::BROAD_TRIALS {
            crate::common::data_file(&format!("{}/{t}.csv", sans::compare::BROAD_DIR));
        }
        let data = log
            .parent()
            .and_then(|d| d.parent())
            .expect("DATA/nmea/LOG");
        let o = Command::new(env!("CARGO_BIN_EXE_sans"))
            .args([
                "compare",
                "--data",
                data.to_str().unwrap(),
                "--seeds",
                SEEDS,
                "--scenarios",
                "auv-survey",
                "--duration",
                DURATION_S,
            ])
            .output()
            .expect("sans runs");
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{stderr}");
        eprint!("{stderr}");
        let text = String::from_utf8(o.stdout).unwrap();
        eprint!("{text}");
        text
    })
}

/// The table's rows as (source, filter, cells after those two).
fn rows() -> Vec<(String, String, Vec<String>)> {
    table()
        .lines()
        .skip(2)
        .map(|l| {
            let cells: Vec<String> = l
                .trim_matches('|')
                .split('|')
                .map(|c| c.trim().to_string())
                .collect();
            (cells[0].clone(), cells[1].clone(), cells[2..].to_vec())
        })
        .collect()
}

/// The mean of a cell ("12.3 ± 4.5", "12.3", "30 (1 never)"); `None` for "—" or "never".
fn number(cell: &str) -> Option<f64> {
    cell.split([' ', '(']).next()?.parse().ok()
}

/// The cell of `column` in the row of `source` and `filter`.
fn cell(source: &str, filter: &str, column: &str) -> String {
    let i = COLUMNS
        .iter()
        .position(|c| *c == column)
        .unwrap_or_else(|| panic!("no column {column}"));
    let (_, _, cells) = rows()
        .into_iter()
        .find(|(s, f, _)| s == source && f == filter)
        .unwrap_or_else(|| panic!("no row {source} / {filter}"));
    cells[i - 2].clone()
}

fn value(source: &str, filter: &str, column: &str) -> f64 {
    let c = cell(source, filter, column);
    number(&c).unwrap_or_else(|| panic!("{source} / {filter} / {column}: '{c}' is no number"))
}

#[test]
fn compare_prints_one_markdown_table_with_every_column_and_source() {
    let text = table();
    let lines: Vec<&str> = text.lines().collect();
    let header: Vec<&str> = lines[0]
        .trim_matches('|')
        .split('|')
        .map(str::trim)
        .collect();
    assert_eq!(header, COLUMNS);
    assert!(lines[1].starts_with("|---|---|---:|"), "{}", lines[1]);
    // One table: every line a row of it, with every column.
    for l in &lines {
        assert_eq!(l.matches('|').count(), COLUMNS.len() + 1, "{l}");
    }
    let names: Vec<(String, String)> = rows().into_iter().map(|(s, f, _)| (s, f)).collect();
    let mut want = vec![("auv-survey", "complementary"), ("auv-survey", "Kalman")];
    // Every shared log, by name, then the ratios over them.
    for log in [
        "irene-2013-08-01.nmea",
        "irene-2014-06-18.nmea",
        "psaros33-2014-06-24.nmea",
        "psaros33-2014-08-21.nmea",
    ] {
        for filter in ["complementary", "Kalman", "plain dead reckoning"] {
            want.push((log, filter));
        }
    }
    want.push(("sailing logs (4)", "complementary"));
    want.push(("sailing logs (4)", "Kalman"));
    // Every shared trial, then the split's two means and the mean of all nine.
    for source in [
        "BROAD 01",
        "BROAD 06",
        "BROAD 07",
        "BROAD 16",
        "BROAD 26",
        "BROAD 28",
        "BROAD 30",
        "BROAD 32",
        "BROAD 35",
        "BROAD mean, tuning set (01 07 28 32)",
        "BROAD mean, report set (06 16 26 30 35)",
        "BROAD mean",
    ] {
        for filter in [
            "complementary",
            "Kalman",
            "VQF offline 9D (peer)",
            "VQF online 9D (peer)",
            "gyro-only strapdown from truth (peer)",
        ] {
            want.push((source, filter));
        }
    }
    let want: Vec<(String, String)> = want
        .into_iter()
        .map(|(s, f)| (s.to_string(), f.to_string()))
        .collect();
    assert_eq!(names, want);
    // The scenario rows have every metric (4 seeds: mean ± spread); only the Kalman filter has a
    // covariance to be honest about.
    for filter in ["complementary", "Kalman"] {
        for column in &COLUMNS[2..10] {
            let c = cell("auv-survey", filter, column);
            assert!(
                number(&c).is_some() && c.contains(" ± "),
                "{filter} {column}: {c}"
            );
        }
        for column in &COLUMNS[10..13] {
            let c = cell("auv-survey", filter, column);
            assert_eq!(
                number(&c).is_some(),
                filter == "Kalman",
                "{filter} {column}: {c}"
            );
        }
        // Magnetometer rejections are counted on the BROAD trials only (trial 28 has a magnet).
        assert_eq!(cell("auv-survey", filter, "mag rejected"), "—");
        let n = value("BROAD 28", filter, "mag rejected");
        assert!(n > 0.0 && n.fract() == 0.0, "{filter}: {n}");
    }
    // The log: 18 windows of 192 s, the README's 18.5 m (the log's calibration learnt online,
    // configs/sailing-log.toml) and 60.5 m for the complementary filter and plain dead reckoning.
    let c = cell("irene-2014-06-18.nmea", "complementary", "DR 3.2 min m");
    assert!(c.starts_with("18.5 ± 14.2 (median "), "{c}");
    assert_eq!(
        value(
            "irene-2014-06-18.nmea",
            "plain dead reckoning",
            "DR 3.2 min m"
        ),
        60.5
    );
    assert!(value("irene-2014-06-18.nmea", "Kalman", "DR 3.2 min m").is_finite());
    // The logs' row is the median of the four ratios of median errors shown per log.
    for filter in ["complementary", "Kalman"] {
        let mut r: Vec<f64> = [
            "irene-2013-08-01.nmea",
            "irene-2014-06-18.nmea",
            "psaros33-2014-06-24.nmea",
            "psaros33-2014-08-21.nmea",
        ]
        .iter()
        .map(|log| {
            let c = cell(log, filter, "DR 3.2 min m");
            let ratio = c.split(", ").nth(1).and_then(|x| x.split(' ').next());
            ratio
                .and_then(|x| x.parse().ok())
                .unwrap_or_else(|| panic!("{log}: {c}"))
        })
        .collect();
        r.sort_by(f64::total_cmp);
        let all = value("sailing logs (4)", filter, "DR 3.2 min m");
        assert!(
            (all - 0.5 * (r[1] + r[2])).abs() <= 0.01,
            "{filter}: {all} {r:?}"
        );
    }
    // BROAD: the peers as published, the mean of the causal VQF being the Kalman filter's target.
    assert_eq!(
        value("BROAD 01", "VQF offline 9D (peer)", "attitude RMS °"),
        3.372
    );
    assert_eq!(
        value("BROAD mean", "VQF online 9D (peer)", "attitude RMS °"),
        2.850
    );
    assert_eq!(
        value(
            "BROAD mean, report set (06 16 26 30 35)",
            "VQF online 9D (peer)",
            "attitude RMS °"
        ),
        2.038
    );
    for source in ["BROAD 01", "BROAD 35", "BROAD mean"] {
        for filter in ["complementary", "Kalman"] {
            for column in &COLUMNS[2..5] {
                assert!(value(source, filter, column).is_finite());
            }
        }
    }
}

#[test]
fn compare_kalman_filter_beats_the_complementary_on_dead_reckoning_in_auv_survey() {
    let all: Vec<(&str, f64, f64)> = ["DR 1 min m", "DR 3.2 min m", "DR 10 min m"]
        .into_iter()
        .map(|column| {
            (
                column,
                value("auv-survey", "Kalman", column),
                value("auv-survey", "complementary", column),
            )
        })
        .collect();
    let said: Vec<String> = all
        .iter()
        .map(|(c, kf, cf)| format!("{c}: Kalman {kf}, complementary {cf}"))
        .collect();
    eprintln!("{}", said.join("; "));
    // Every horizon said, whichever fails.
    assert!(all.iter().all(|(_, kf, cf)| kf < cf), "{}", said.join("; "));
}

#[test]
fn compare_kalman_filter_beats_the_complementary_on_current_error_in_auv_survey() {
    let (kf, cf) = (
        value("auv-survey", "Kalman", "current RMS m/s"),
        value("auv-survey", "complementary", "current RMS m/s"),
    );
    assert!(
        kf < cf,
        "current RMS: Kalman {kf} m/s, complementary {cf} m/s"
    );
}

#[test]
fn compare_kalman_filter_position_1_sigma_covers_55_to_80_percent() {
    let p = value("auv-survey", "Kalman", "1σ position %");
    eprintln!(
        "1σ coverage: position {p} %, heading {}, current {}",
        cell("auv-survey", "Kalman", "1σ heading %"),
        cell("auv-survey", "Kalman", "1σ current %")
    );
    assert!((55.0..=80.0).contains(&p), "position within 1σ: {p} %");
}

#[test]
fn compare_refuses_bad_arguments_before_running() {
    for (args, want) in [
        (
            &["--scenarios", "submarine"][..],
            "unknown scenario 'submarine'",
        ),
        (&["--seeds", "0"][..], "--seeds must be at least 1"),
        (&["--duration", "-5"][..], "duration -5 s"),
        (
            &["--nmea-log", "/nonexistent/log.nmea", "--no-broad"][..],
            "NMEA log '/nonexistent/log.nmea' does not exist",
        ),
        (&["--set", "SANS_K1=50"][..], "SANS_K1 = 50 is out of range"),
        // A data directory without the data: where it looked, and the command that fetches.
        (
            &["--data", "/nonexistent/data", "--no-nmea"][..],
            "BROAD trial '/nonexistent/data/broad/01_undisturbed_slow_rotation_A.csv' does not \
             exist: run tools/fetch-data.sh",
        ),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_sans"))
            .arg("compare")
            .args(args)
            .output()
            .expect("sans runs");
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(want), "{args:?}: {stderr}");
        assert!(o.stdout.is_empty(), "{args:?}");
    }
}

/// The data directory is found at run time: `--data`, else `SANS_DATA`, else `tests/data` in
/// the current directory (none of it compiled in).
#[test]
fn compare_finds_its_data_by_flag_then_environment_then_the_current_directory() {
    let trial = |dir: &str| format!("BROAD trial '{dir}/broad/01_undisturbed_slow_rotation_A.csv'");
    let empty = std::env::temp_dir().join(format!("sans-compare-nodata-{}", std::process::id()));
    std::fs::create_dir_all(&empty).unwrap();
    for (env, flag, cwd, want) in [
        (Some("/from/env"), None, None, trial("/from/env")),
        (
            Some("/from/env"),
            Some("/from/flag"),
            None,
            trial("/from/flag"),
        ),
        // An empty variable counts as unset.
        (Some(""), None, Some(&empty), trial("tests/data")),
        (None, None, Some(&empty), trial("tests/data")),
    ] {
        let mut c = Command::new(env!("CARGO_BIN_EXE_sans"));
        c.args([
            "compare",
            "--scenarios",
            "auv-survey",
            "--seeds",
            "1",
            "--no-nmea",
        ]);
        c.env_remove("SANS_DATA");
        if let Some(e) = env {
            c.env("SANS_DATA", e);
        }
        if let Some(f) = flag {
            c.args(["--data", f]);
        }
        if let Some(d) = cwd {
            c.current_dir(d);
        }
        let o = c.output().expect("sans runs");
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{env:?} {flag:?}: {stderr}");
        assert!(stderr.contains(&want), "{env:?} {flag:?}: {stderr}");
        assert!(stderr.contains("tools/fetch-data.sh"), "{stderr}");
    }
    std::fs::remove_dir_all(&empty).ok();
}

/// Compare's dead reckoning is the simulation's runner forked at a fix: until the next fix the
/// fork makes the original's rows bit for bit (the same filter, the same measurements), then it
/// fuses no more fixes while the original goes on fusing them; a runner with decoders does not
/// fork (their half-read frames are not copied).
#[test]
fn compare_dead_reckoning_fork_is_the_runner_until_the_next_fix_then_gets_no_gps() {
    use sans::measurement::Sample;
    use sans::offline::{prepare, RunRequest, SimSource};
    let req = RunRequest::new("golf-cart").duration(60.0);
    let prepared = prepare(&req).unwrap();
    let dt_s = prepared.sim.dt_s();
    let mut runner = prepared.runner(&prepared.params.clone(), &req);
    let mut source = SimSource::new(prepared, Some(req.duration_s));
    let mut fork = None;
    let (mut rows, mut fork_rows) = (Vec::new(), Vec::new());
    let mut fixes_after_fork = 0;
    let mut used_at_fork = 0;
    let mut after_fork = false;
    while let Some((truth, ms, sim)) = source.step_alone() {
        let fix = ms.iter().find(|m| matches!(m.sample, Sample::Gps(_)));
        runner.sim_step(truth, sim, ms);
        match fork.as_mut() {
            None if truth.t_s >= 20.0 && fix.is_some() => {
                let mut f: sans::replay::Runner = runner.fork().expect("no decoders");
                f.withhold_gps_from(fix.unwrap().t_s + 0.5 * dt_s);
                used_at_fork = runner.state().gps_fixes_used;
                assert_eq!(f.state(), runner.state(), "the fork is the runner");
                fork = Some(f);
                // The rows not taken yet stay with the original.
                assert!(fork.as_mut().unwrap().take_rows().is_empty());
            }
            None => {}
            Some(f) => {
                f.sim_step(truth, sim, ms);
                fork_rows.extend(f.take_rows());
                fixes_after_fork += usize::from(fix.is_some());
                if fixes_after_fork == 0 {
                    assert_eq!(f.state(), runner.state(), "t = {} s", truth.t_s);
                }
            }
        }
        // From the step after the fork on, the rows of the two side by side.
        let taken = runner.take_rows();
        if after_fork {
            rows.extend(taken);
        }
        after_fork = fork.is_some();
    }
    let fork = fork.expect("golf-cart has fixes after 20 s");
    assert!(
        fixes_after_fork >= 30,
        "{fixes_after_fork} fixes after 20 s"
    );
    assert_eq!(fork.state().gps_fixes_used, used_at_fork);
    assert!(runner.state().gps_fixes_used >= used_at_fork + 30);
    // Rows at the same instants (the output rate is the runner's), the same until the next fix.
    assert_eq!(
        rows.iter().map(|r| r.t_s).collect::<Vec<_>>(),
        fork_rows.iter().map(|r| r.t_s).collect::<Vec<_>>()
    );
    let first_apart = rows.iter().zip(&fork_rows).position(|(a, b)| a != b);
    assert!(first_apart.is_some_and(|i| i > 0), "{first_apart:?}");
    assert!(fork_rows.iter().all(|r| !r.gps_used));

    let t: toml::Table = "url = \"udpin:127.0.0.1:1\"\nformat = \"line\""
        .parse()
        .unwrap();
    let input = sans::inputs::InputSpec::from_toml(0, &t).unwrap();
    let params = sans::params::Params::default();
    let cfg = sans::estimator::FilterConfig::from_params(&params);
    let with_decoder = sans::replay::Runner::new(params, cfg, vec![input], Vec::new());
    assert!(with_decoder.fork().is_none());
}
