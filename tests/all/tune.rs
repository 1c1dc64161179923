//! `sans tune` and `sans sim --record`: the tuner recovers the gains that made a reference, never
//! ends worse than it started, writes a file that loads back to the same error, and refuses bad
//! arguments by name.

use super::common::{sans, text};
use sans::offline::{run, RunRequest};
use sans::params::Params;
use sans::replay::{read_log, replay};
use sans::tune::sim_record;

fn tmp(name: &str) -> std::path::PathBuf {
    super::common::tmp_file("tune", name)
}

/// The value of `name` in the "after" column of `sans tune`'s table, and the same for "before".
fn table_value(stdout: &str, name: &str, column: usize) -> f64 {
    let line = stdout
        .lines()
        .find(|l| l.starts_with(name))
        .unwrap_or_else(|| panic!("no line {name} in\n{stdout}"));
    let fields: Vec<&str> = line.split_whitespace().collect();
    fields[fields.len() - 2 + column].parse().unwrap()
}

/// A recording of a simulated run, made with the library (as `sans sim --record` does).
fn record(req: &RunRequest, name: &str) -> std::path::PathBuf {
    let path = tmp(name);
    let mut bytes = Vec::new();
    sim_record::record(req, &mut bytes).unwrap().unwrap();
    std::fs::write(&path, bytes).unwrap();
    path
}

#[test]
fn a_simulated_recording_replays_as_the_simulation_ran() {
    let req = RunRequest::new("tilt-table").seed(3);
    let path = record(&req, "tilt-sim.txt");
    let sim = run(&req).unwrap();
    let log = read_log(&path, &Params::default(), Default::default()).unwrap();
    assert_eq!(log.inputs.len(), 2);
    let mut params = Params::default();
    for (n, v) in &log.params {
        params.set(n, *v).unwrap();
    }
    assert_eq!(
        params, sim.params,
        "the recording carries the run's parameters"
    );
    let out = replay(&log, &params, &[]).unwrap();
    assert_eq!(
        out.last.gps_fixes_used, sim.last.gps_fixes_used,
        "every fix replayed"
    );
    assert_eq!(out.last.counters.total_rejected(), 0);
    // Rows at the same instants: the replay's is made at the instant's IMU sample, the
    // simulation's after all of that instant's samples, one compass step apart: during the
    // calibration at rest that is the first heading, after it a 0.1 s correction.
    let mut worst_deg: f64 = 0.0;
    let mut worst_m: f64 = 0.0;
    let mut matched = 0;
    for r in out
        .rows
        .iter()
        .filter(|r| r.t_s >= params.get("SANS_CAL_S"))
    {
        if let Some(s) = sim.rows.iter().find(|s| (s.t_s - r.t_s).abs() < 1e-9) {
            matched += 1;
            for (a, b) in [
                (r.roll_deg, s.roll_deg),
                (r.pitch_deg, s.pitch_deg),
                (r.yaw_deg, s.yaw_deg),
            ] {
                worst_deg = worst_deg.max(crate::common::wrap_deg(a - b).abs());
            }
            // A fix of that instant is in the simulation's row and not yet in the replay's.
            if !s.gps_used {
                worst_m = worst_m.max((r.pos_n_m - s.pos_n_m).hypot(r.pos_e_m - s.pos_e_m));
            }
        }
    }
    assert!(matched > sim.rows.len() * 3 / 4, "{matched} rows matched");
    assert!(worst_deg < 1e-9, "attitude differs by {worst_deg} deg");
    // NMEA's minutes to 1e-9 and the filter's own arithmetic: micrometres.
    assert!(worst_m < 1e-4, "position differs by {worst_m} m");
    eprintln!(
        "replay against simulation: {matched} rows, worst {worst_deg:.2e} deg, {worst_m:.2e} m"
    );
}

#[test]
fn tuning_recovers_the_gains_that_made_the_reference_and_the_file_loads_back() {
    // The reference: the filter's own attitude at K1* = 0.3, K2* = 0.5 on a tilt-table run; the
    // tuner starts from the recording's K1 = K2 = 0.1.
    let rec = record(&RunRequest::new("tilt-table").seed(1), "tilt.txt");
    let rec_s = rec.to_str().unwrap();
    let reference = tmp("tilt-ref.csv");
    let made = sans(&[
        "replay",
        rec_s,
        "--set",
        "SANS_K1=0.3",
        "--set",
        "SANS_K2=0.5",
        "--out",
        reference.to_str().unwrap(),
    ]);
    assert!(made.status.success(), "{}", text(&made.stderr));
    let params_file = tmp("tuned.toml");
    let args = [
        "tune",
        rec_s,
        "--objective",
        "attitude",
        "--reference",
        reference.to_str().unwrap(),
        "--tune",
        "K1,K2",
        "--write-params",
        params_file.to_str().unwrap(),
    ];
    let o = sans(&args);
    let (stdout, stderr) = (text(&o.stdout), text(&o.stderr));
    assert!(o.status.success(), "{stderr}");
    let k1 = table_value(&stdout, "SANS_K1", 1);
    let k2 = table_value(&stdout, "SANS_K2", 1);
    assert_eq!(table_value(&stdout, "SANS_K1", 0), 0.1);
    assert!(
        (k1 / 0.3 - 1.0).abs() < 0.02,
        "K1 {k1} not within 2 % of 0.3\n{stderr}"
    );
    assert!(
        (k2 / 0.5 - 1.0).abs() < 0.02,
        "K2 {k2} not within 2 % of 0.5\n{stderr}"
    );
    let before = table_value(&stdout, "error, deg", 0);
    let after = table_value(&stdout, "error, deg", 1);
    assert!(
        before > 0.1,
        "the start is not already the answer: {before}"
    );
    assert!(after < 0.01, "the error after is {after} deg\n{stderr}");
    // Deterministic: the same arguments print the same table.
    let again = sans(&args);
    assert_eq!(text(&again.stdout), stdout);
    // The file loads with --config and gives the error printed after tuning, as the start.
    let file = std::fs::read_to_string(&params_file).unwrap();
    assert!(
        file.contains("[params]") && file.contains("SANS_K1 = "),
        "{file}"
    );
    let loaded = sans(&[
        "tune",
        rec_s,
        "--objective",
        "attitude",
        "--reference",
        reference.to_str().unwrap(),
        "--config",
        params_file.to_str().unwrap(),
        "--max-iters",
        "1",
    ]);
    assert!(loaded.status.success(), "{}", text(&loaded.stderr));
    let loaded_out = text(&loaded.stdout);
    assert_eq!(table_value(&loaded_out, "SANS_K1", 0), k1);
    assert_eq!(table_value(&loaded_out, "error, deg", 0), after);
}

#[test]
fn tuning_dead_reckoning_never_ends_worse_and_learns_the_current_faster() {
    // The paper's bench with 10 ft/s typed in: the current (-10 ft/s north) is learnt through
    // K4; with the paper's slow K4 = 0.01 it is still far off when GPS goes.
    let rec = record(
        &RunRequest::new("bench-current").duration(700.0),
        "bench.txt",
    );
    let o = sans(&[
        "tune",
        rec.to_str().unwrap(),
        "--set",
        "SANS_K4=0.01",
        "--tune",
        "K4",
        "--outage",
        "150:250",
        "--outage",
        "400:500",
        "--outage",
        "600:690",
    ]);
    let (stdout, stderr) = (text(&o.stdout), text(&o.stderr));
    assert!(o.status.success(), "{stderr}");
    let before = table_value(&stdout, "error, m", 0);
    let after = table_value(&stdout, "error, m", 1);
    assert!(after <= before, "{after} > {before}");
    assert!(
        before > 50.0 && after < 10.0,
        "before {before} m, after {after} m\n{stderr}"
    );
    let k4 = table_value(&stdout, "SANS_K4", 1);
    assert!(k4 > 0.01, "K4 {k4}");
}

#[test]
fn bad_arguments_are_refused_with_one_line_naming_them() {
    let rec = record(&RunRequest::new("bench-still").duration(60.0), "still.txt");
    let rec = rec.to_str().unwrap();
    let bad_ref = tmp("bad-ref.csv");
    std::fs::write(&bad_ref, "t_s,roll_deg,pitch_deg\n0,0,0\n1,0,0\n").unwrap();
    let nan_ref = tmp("nan-ref.csv");
    std::fs::write(
        &nan_ref,
        "t_s,roll_deg,pitch_deg,yaw_deg\n0,0,0,0\n1,x,0,0\n",
    )
    .unwrap();
    for (args, expected) in [
        (vec!["--tune", "K9"], "--tune K9: unknown parameter"),
        (
            vec!["--tune", "FILTER"],
            "SANS_FILTER: a whole-number setting",
        ),
        (vec!["--tune", "K1,SANS_K1"], "SANS_K1: named twice"),
        (
            vec!["--tune", "RHO"],
            "SANS_RHO: applied when the log is decoded",
        ),
        (
            vec!["--set", "SANS_K1=50"],
            "SANS_K1 = 50 is out of range [0, 10]",
        ),
        (
            vec!["--outage", "20:10"],
            "--outage '20:10' is not START_S:END_S",
        ),
        (vec!["--max-iters", "0"], "--max-iters must be at least 1"),
        (vec!["--objective", "attitude"], "needs --reference"),
        (
            vec![
                "--objective",
                "attitude",
                "--reference",
                bad_ref.to_str().unwrap(),
            ],
            "no column 'yaw_deg'",
        ),
        (
            vec![
                "--objective",
                "attitude",
                "--reference",
                nan_ref.to_str().unwrap(),
            ],
            "line 3: column 'roll_deg': 'x' is not a finite number",
        ),
        (
            vec!["--dr-windows", "-5"],
            "--dr-windows -5 is not a positive number",
        ),
        // 60 s of bench: no 192 s window fits.
        (
            vec![],
            "no 192 s window from 300 s ends before the log's last fix",
        ),
        (
            vec!["--outage", "50:100"],
            "--outage 50:100: no fix used after it",
        ),
    ] {
        let mut full = vec!["tune", rec];
        full.extend(args.iter().copied());
        let o = sans(&full);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{full:?}: {err}");
        assert!(err.contains(expected), "{full:?}: {err}");
        assert!(!err.contains("panicked"), "{full:?}: {err}");
    }
    let o = sans(&["tune", "/nonexistent/log.txt"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("cannot read '/nonexistent/log.txt'"));
    let o = sans(&["tune", rec, "--write-params", "/nonexistent-dir/p.toml"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o.stderr).contains("cannot write '/nonexistent-dir/p.toml'"));
}

#[test]
fn the_dr_objective_is_sans_replays_dr_windows_and_decoding_once_changes_nothing() {
    use sans::replay::predecode;
    use sans::tune::{evaluate, DrWindows, Objective};
    let path = record(
        &RunRequest::new("bench-current").duration(500.0),
        "bench-windows.txt",
    );
    let log = read_log(&path, &Params::default(), Default::default()).unwrap();
    let mut params = Params::default();
    for (n, v) in &log.params {
        params.set(n, *v).unwrap();
    }
    let objective = Objective::DeadReckoning(DrWindows::BackToBack {
        first_s: 150.0,
        length_s: 100.0,
    });
    let (raw, n) = evaluate(&log, &params, &objective).unwrap();
    let decoded = predecode(&log, &params);
    assert!(decoded.inputs.is_empty());
    assert_eq!(evaluate(&decoded, &params, &objective).unwrap(), (raw, n));
    let windows = sans::replay::dr_windows(&log, &params, 150.0, 100.0).unwrap();
    assert_eq!(n, windows.len());
    assert_eq!(n, 3, "150-250, 250-350, 350-450 s end before the last fix");
    let mean = windows.iter().map(|w| w.filter_err_m).sum::<f64>() / n as f64;
    assert_eq!(raw, mean);
    assert!(raw.is_finite() && raw > 0.0);
}
