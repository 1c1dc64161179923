//! The `sans` command line, run as a user runs it.

use super::common::{sans, stderr};
use crate::common;
use std::process::Command;

fn tmp(name: &str) -> std::path::PathBuf {
    super::common::tmp_file("cli", name)
}

#[test]
fn scenarios_lists_one_line_each() {
    let o = sans(&["scenarios"]);
    assert!(o.status.success());
    let text = String::from_utf8(o.stdout).unwrap();
    let names: Vec<&str> = text
        .lines()
        .map(|l| l.split_whitespace().next().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "tilt-table",
            "bench-still",
            "bench-current",
            "golf-cart",
            "golf-cart-dr",
            "auv-survey"
        ]
    );
}

#[test]
fn params_lists_every_parameter_with_default_range_unit_and_description() {
    let o = sans(&["params"]);
    assert!(o.status.success());
    let text = String::from_utf8(o.stdout).unwrap();
    let k2 = text
        .lines()
        .find(|l| l.starts_with("SANS_K2 "))
        .expect("SANS_K2 listed");
    assert!(
        k2.contains("0.1")
            && k2.contains("[0, 10]")
            && k2.contains("1/s")
            && k2.contains("compass"),
        "{k2}"
    );
    for name in [
        "SANS_K1",
        "SANS_K3",
        "SANS_K4",
        "SANS_KP",
        "SANS_BIAS_TAU",
        "SANS_DEV_350",
    ] {
        assert!(text.lines().any(|l| l.starts_with(name)), "{name} missing");
    }
    assert_eq!(text.lines().count(), 1 + sans::params::registry().len());
}

#[test]
fn sim_writes_the_documented_csv_at_10_hz() {
    let path = tmp("golf.csv");
    let o = sans(&[
        "sim",
        "golf-cart",
        "--seed",
        "3",
        "--duration",
        "60",
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut r = csv::Reader::from_path(&path).unwrap();
    let header: Vec<String> = r.headers().unwrap().iter().map(str::to_string).collect();
    for col in [
        "t_s",
        "roll_deg",
        "pitch_deg",
        "yaw_deg",
        "vel_n_m_s",
        "vel_e_m_s",
        "pos_n_m",
        "pos_e_m",
        "depth_m",
        "lat_deg",
        "lon_deg",
        "cur_n_m_s",
        "cur_e_m_s",
        "gps_used",
        "true_roll_deg",
        "true_pitch_deg",
        "true_yaw_deg",
        "true_pos_n_m",
        "true_pos_e_m",
        "true_depth_m",
        "true_cur_n_m_s",
        "true_cur_e_m_s",
        "compass_deg",
    ] {
        assert!(header.iter().any(|h| h == col), "column {col} missing");
    }
    let rows: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 600);
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let t: Vec<f64> = rows
        .iter()
        .map(|x| x[col("t_s")].parse().unwrap())
        .collect();
    assert!((t[1] - t[0] - 0.1).abs() < 1e-9);
    for x in &rows {
        let yaw: f64 = x[col("yaw_deg")].parse().unwrap();
        assert!((0.0..360.0).contains(&yaw));
        assert!(["0", "1"].contains(&&x[col("gps_used")]));
    }
    // Latitude appears with the first fix, near Monterey.
    let lat: f64 = rows.last().unwrap()[col("lat_deg")].parse().unwrap();
    assert!((lat - 36.6).abs() < 0.01);
    assert!(stderr(&o).contains("horizontal error RMS"));
}

#[test]
fn gps_outage_withholds_fixes_in_its_window_only() {
    let path = tmp("outage.csv");
    let o = sans(&[
        "sim",
        "bench-still",
        "--gps-outage",
        "60:120",
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut r = csv::Reader::from_path(&path).unwrap();
    let used: Vec<(f64, bool)> = r
        .records()
        .map(|x| {
            let x = x.unwrap();
            (x[0].parse().unwrap(), &x[13] == "1")
        })
        .collect();
    assert!(used
        .iter()
        .filter(|(t, _)| (60.0..120.0).contains(t))
        .all(|(_, u)| !u));
    assert!(used.iter().filter(|(t, _)| *t >= 120.0).any(|(_, u)| *u));
    assert!(used.iter().filter(|(t, _)| *t < 60.0).any(|(_, u)| *u));
}

#[test]
fn bad_arguments_get_a_one_line_error_naming_the_problem_and_a_nonzero_exit() {
    let out = tmp("bad.csv");
    let out = out.to_str().unwrap();
    for (args, needle) in [
        (
            vec!["sim", "submarine", "--out", out],
            "unknown scenario 'submarine'",
        ),
        (
            vec!["sim", "golf-cart", "--set", "SANS_K9=1", "--out", out],
            "unknown parameter 'SANS_K9'",
        ),
        (
            vec!["sim", "golf-cart", "--set", "SANS_K1=50", "--out", out],
            "SANS_K1 = 50 is out of range [0, 10]",
        ),
        (
            vec!["sim", "golf-cart", "--set", "SANS_K1=abc", "--out", out],
            "'SANS_K1=abc' is not NAME=VALUE",
        ),
        (
            vec!["sim", "golf-cart", "--set", "SANS_K1=NaN", "--out", out],
            "SANS_K1 = NaN is not a finite number",
        ),
        (
            vec!["sim", "golf-cart", "--duration", "-5", "--out", out],
            "--duration -5 is not a positive number of seconds",
        ),
        (
            vec!["sim", "golf-cart", "--gps-outage", "50:10", "--out", out],
            "--gps-outage '50:10' is not START_S:END_S",
        ),
        (
            vec!["sim", "golf-cart", "--out", "/nonexistent-dir/x.csv"],
            "cannot write '/nonexistent-dir/x.csv'",
        ),
        // Rows are written as they come: a disk that fills mid-run stops it with the error.
        (
            vec!["sim", "golf-cart", "--out", "/dev/full"],
            "cannot write '/dev/full': No space left on device",
        ),
    ] {
        let o = sans(&args);
        assert!(!o.status.success(), "{args:?} succeeded");
        let e = stderr(&o);
        assert_eq!(e.trim_end().lines().count(), 1, "{args:?}: {e}");
        assert!(e.contains(needle), "{args:?}: {e}");
    }
}

#[test]
fn configs_load_and_default_toml_is_the_registry() {
    let o = sans(&["params", "--toml"]);
    assert!(o.status.success());
    let generated = String::from_utf8(o.stdout).unwrap();
    let root = env!("CARGO_MANIFEST_DIR");
    let committed = std::fs::read_to_string(format!("{root}/configs/default.toml")).unwrap();
    assert_eq!(
        generated, committed,
        "configs/default.toml is stale: regenerate with `sans params --toml`"
    );
    let defaults = sans::config::Config::parse(&committed, "default.toml").unwrap();
    assert_eq!(defaults.params.len(), sans::params::registry().len());
    for entry in std::fs::read_dir(format!("{root}/configs")).unwrap() {
        let path = entry.unwrap().path();
        sans::config::Config::load(&path).unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn a_config_file_sets_parameters_like_set_does_and_set_wins() {
    let root = env!("CARGO_MANIFEST_DIR");
    let cfg = format!("{root}/configs/paper-bench.toml");
    let (a, b, c) = (tmp("cfg-a.csv"), tmp("cfg-b.csv"), tmp("cfg-c.csv"));
    let run = |extra: &[&str], out: &std::path::Path| {
        let mut args = vec![
            "sim",
            "bench-current",
            "--duration",
            "120",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let o = sans(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        std::fs::read(out).unwrap()
    };
    let via_config = run(&["--config", &cfg, "--set", "SANS_K4=0.3"], &a);
    let via_set = run(&["--set", "SANS_K4=0.3"], &b);
    let other = run(&["--config", &cfg], &c);
    assert_eq!(
        via_config, via_set,
        "the bench config holds the bench scenario's own gains"
    );
    assert_ne!(via_config, other, "--set after --config wins");

    let bad = tmp("bad.toml");
    std::fs::write(&bad, "[params]\nSANS_K3 = -1\n").unwrap();
    let o = sans(&[
        "sim",
        "bench-still",
        "--config",
        bad.to_str().unwrap(),
        "--out",
        a.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert_eq!(e.trim_end().lines().count(), 1, "{e}");
    assert!(
        e.contains("bad.toml") && e.contains("SANS_K3 = -1 is out of range"),
        "{e}"
    );
}

#[test]
fn sim_gps_int_spaces_the_fixes_as_the_paper_did_in_fig_8() {
    let path = tmp("fig8.csv");
    let o = sans(&[
        "sim",
        "golf-cart",
        "--set",
        "SIM_GPS_INT=10",
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut r = csv::Reader::from_path(&path).unwrap();
    let fixes: Vec<f64> = r
        .records()
        .map(Result::unwrap)
        .filter(|x| &x[13] == "1")
        .map(|x| x[0].parse().unwrap())
        .collect();
    assert!(fixes.len() >= 12, "{fixes:?}");
    for w in fixes.windows(2) {
        assert!((w[1] - w[0] - 10.0).abs() < 0.15, "fixes at {fixes:?}");
    }
}

#[test]
fn run_refuses_bad_links_and_identities_with_one_line() {
    let busy = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let busy_url = format!("udpin:{}", busy.local_addr().unwrap());
    let pf = tmp("run-params.toml");
    let pf = pf.to_str().unwrap();
    // An input whose port is taken is refused at start, naming the input.
    let cfg_path = tmp("busy-input.toml");
    std::fs::write(
        &cfg_path,
        format!(
            "[[input]]\nname = \"nmea\"\nurl = \"udpin:{}\"\nformat = \"nmea\"\n",
            busy.local_addr().unwrap()
        ),
    )
    .unwrap();
    let busy_input_cfg = cfg_path.to_str().unwrap().to_string();
    for (args, needle) in [
        (vec!["run", "--link", "bogus:1"], "unknown scheme"),
        (
            vec!["run", "--link", "udpin:127.0.0.1:99999"],
            "port is not a number",
        ),
        (
            vec!["run", "--link", "serial:/dev/ttyS0"],
            "serial:DEVICE:BAUD",
        ),
        (
            vec!["run", "--peripheral", "--compid", "1"],
            "--compid 1 is not for a peripheral",
        ),
        (vec!["run", "--sysid", "0"], "--sysid 0"),
        (vec!["run", "--speedup", "0"], "--speedup 0"),
        (vec!["run", "--sim", "nope"], "unknown scenario 'nope'"),
        (vec!["run", "--link", &busy_url], "Address already in use"),
        (
            vec!["run", "--record", "/nonexistent-dir/x.rec"],
            "cannot write the recording '/nonexistent-dir/x.rec'",
        ),
        (
            vec![
                "run",
                "--config",
                &busy_input_cfg,
                "--link",
                "udpout:127.0.0.1:14999",
            ],
            "input 'nmea'",
        ),
    ] {
        let mut args = args.clone();
        args.extend(["--param-file", pf, "--duration", "1"]);
        let o = sans(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        let e = stderr(&o);
        assert_eq!(e.trim_end().lines().count(), 1, "{args:?}: {e}");
        assert!(e.contains(needle), "{args:?}: {e}");
    }
}

#[test]
fn replay_refuses_what_it_cannot_read_with_one_line() {
    let garbage = tmp("garbage.bin");
    std::fs::write(&garbage, [0u8, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10]).unwrap();
    let no_fix = tmp("nofix.nmea");
    std::fs::write(&no_fix, "$HCHDG,101.1,,,3.5,E*3C\n").unwrap();
    for (args, needle) in [
        (
            vec!["replay", "/nonexistent/log.nmea"],
            "cannot read '/nonexistent/log.nmea'",
        ),
        (
            vec!["replay", garbage.to_str().unwrap()],
            "not a recording, an NMEA log or a .tlog",
        ),
        (
            vec!["replay", no_fix.to_str().unwrap()],
            "the log has no clock",
        ),
        (
            vec!["replay", garbage.to_str().unwrap(), "--gps-outage", "5:1"],
            "--gps-outage '5:1' is not START_S:END_S",
        ),
        (
            vec!["replay", garbage.to_str().unwrap(), "--dr-windows", "-3"],
            "--dr-windows -3",
        ),
    ] {
        let o = sans(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        let e = stderr(&o);
        assert_eq!(e.trim_end().lines().count(), 1, "{args:?}: {e}");
        assert!(e.contains(needle), "{args:?}: {e}");
    }
}

/// `sans ARGS` with its status, standard output and standard error.
fn run_sans(args: &[&str]) -> (Option<i32>, String, String) {
    let o = sans(args);
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr(&o),
    )
}

/// Each case is refused with exit 2, nothing on standard output, and exactly `line` on
/// standard error.
fn refused_with(cases: &[(Vec<&str>, String)]) {
    for (args, line) in cases {
        let (code, out, err) = run_sans(args);
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(out.is_empty(), "{args:?}: {out}");
        assert_eq!(err, format!("{line}\n"), "{args:?}");
    }
}

#[test]
fn parse_errors_are_one_line_naming_the_argument_and_what_works_with_exit_2() {
    let x = tmp("parse.csv");
    let x = x.to_str().unwrap();
    let l = |s: &str| format!("sans: error: {s}");
    refused_with(&[
        (
            vec!["sim", "golf-cart"],
            l("sans sim needs --out FILE.csv, the output CSV (\"-\" for standard output), or --record FILE; see `sans sim --help`"),
        ),
        (
            vec!["sim", "golf-cart", "--duration", "abc", "--out", x],
            l("--duration 'abc' is not a number of seconds"),
        ),
        (
            vec!["sim", "golf-cart", "--seed", "-1", "--out", x],
            l("--seed '-1' is not a whole number from 0 to 18446744073709551615"),
        ),
        (
            vec!["run", "--standalone", "--peripheral"],
            l("--standalone cannot be used with --peripheral; give one of them"),
        ),
        (
            vec!["run", "--sed", "3"],
            l("unknown option '--sed' for sans run (did you mean '--seed'? `sans run --help` lists the options)"),
        ),
        (
            vec!["simm"],
            l("unknown command 'simm' (did you mean 'sim'? the commands are sim, run, replay, compare, calibrate, plot, tune, scenarios, params)"),
        ),
        (
            vec![],
            l("sans needs a command: sim, run, replay, compare, calibrate, plot, tune, scenarios, params (`sans --help` says what each does)"),
        ),
        (
            vec!["calibrate"],
            l("sans calibrate needs a command: compass, mag, gyro (`sans calibrate --help` says what each does)"),
        ),
        (
            vec!["replay"],
            l("sans replay needs LOG, the log (its kind is told from its content, unless --format says it); see `sans replay --help`"),
        ),
        (
            vec!["replay", x, "--format", "bread"],
            l("--format 'bread' is not one of: auto, broad (did you mean 'broad'?)"),
        ),
        (
            vec!["sim", "golf-cart", "--out"],
            l("--out needs a value, FILE.csv"),
        ),
        (
            vec!["sim", "golf-cart", "--out", x, "--out", x],
            l("--out is given more than once; give it once"),
        ),
        (
            vec!["sim", "golf-cart", "extra", "--out", x],
            l("unexpected argument 'extra' for sans sim (`sans sim --help` says what it takes)"),
        ),
        (
            vec!["run", "--sysid", "300"],
            l("--sysid '300' is not a whole number from 1 to 255"),
        ),
        (
            vec!["run", "--http", "localhost"],
            l("--http 'localhost' is not ADDR:PORT (an IP address and a port, e.g. 127.0.0.1:8750)"),
        ),
        (
            vec!["run", "--print-http-token"],
            l("--print-http-token needs --config FILE, the config with the [signing] key the token is made from"),
        ),
        (
            vec!["tune", x, "--max-iters", "many"],
            l("--max-iters 'many' is not a whole number from 0 to 18446744073709551615"),
        ),
        (
            vec!["sim", "golf-cart", "--set", "K9=1", "--out", x],
            l("--set K9=1: unknown parameter 'K9' (see `sans params`)"),
        ),
    ]);
}

#[test]
fn help_and_version_print_and_exit_0_wrapped_to_the_terminal() {
    let commands: &[&[&str]] = &[
        &[],
        &["sim"],
        &["run"],
        &["replay"],
        &["compare"],
        &["calibrate"],
        &["calibrate", "compass"],
        &["calibrate", "mag"],
        &["calibrate", "gyro"],
        &["plot"],
        &["tune"],
        &["scenarios"],
        &["params"],
    ];
    for c in commands {
        let mut args = c.to_vec();
        args.push("--help");
        // COLUMNS stands for the terminal's width when there is no terminal (clap's wrap_help).
        let o = Command::new(env!("CARGO_BIN_EXE_sans"))
            .args(&args)
            .env("COLUMNS", "80")
            .output()
            .unwrap();
        let out = String::from_utf8(o.stdout).unwrap();
        assert_eq!(o.status.code(), Some(0), "{args:?}");
        assert!(o.stderr.is_empty(), "{args:?}");
        assert!(out.contains("Usage: sans"), "{args:?}: {out}");
        for line in out.lines() {
            assert!(line.chars().count() <= 80, "{args:?}: {line}");
        }
        assert!(
            !out.contains("../"),
            "{args:?} names a path outside the repository"
        );
    }
    let (code, out, err) = run_sans(&["--version"]);
    assert_eq!(
        (code, out, err),
        (
            Some(0),
            format!("sans {}\n", env!("CARGO_PKG_VERSION")),
            String::new()
        )
    );
}

/// A config with one real input, which makes `sans run` run on it instead of the simulation.
fn config_with_an_input() -> String {
    let path = tmp("one-input.toml");
    std::fs::write(
        &path,
        "[[input]]\nname = \"nmea\"\nurl = \"udpin:127.0.0.1:1\"\nformat = \"nmea\"\n",
    )
    .unwrap();
    path.to_str().unwrap().to_string()
}

#[test]
fn options_that_cannot_take_effect_are_refused() {
    let log = common::data_file(common::SAILING_LOG);
    let log = log.to_str().unwrap();
    let out = tmp("no-effect.csv");
    let out = out.to_str().unwrap();
    let rec = tmp("no-effect.rec");
    let rec = rec.to_str().unwrap();
    let cfg = config_with_an_input();
    let pf = tmp("no-effect-params.toml");
    let pf = pf.to_str().unwrap();
    let l = |s: &str| format!("sans: error: {s}");
    let no_sim = |place: &str| {
        l(&format!("--set SIM_GPS_INT=10: SIM_GPS_INT changes the simulated sensors, and {place} has none (it is for sans sim, sans compare and sans run without [[input]] tables)"))
    };
    refused_with(&[
        (
            vec!["replay", log, "--dr-start", "100"],
            l("--dr-start is where the first --dr-windows window starts: give --dr-windows SECONDS too, or leave --dr-start out"),
        ),
        (vec!["replay", log, "--set", "SIM_GPS_INT=10"], no_sim("sans replay")),
        (vec!["tune", log, "--set", "SIM_GPS_INT=10"], no_sim("sans tune")),
        (
            vec!["tune", log, "--tune", "K1,SIM_GPS_INT"],
            l("--tune SIM_GPS_INT: a simulator parameter, and a log replays no simulation: the error cannot depend on it"),
        ),
        (
            vec!["run", "--config", &cfg, "--set", "SIM_GPS_INT=10", "--param-file", pf],
            no_sim(&format!("a run on the [[input]] tables of {cfg}")),
        ),
        (
            vec!["run", "--config", &cfg, "--sim", "auv-survey", "--param-file", pf],
            l(&format!("--sim is for the built-in simulation, but {cfg} has [[input]] tables: the unit runs on those sensors (leave it out, or use a config without [[input]])")),
        ),
        (
            vec!["run", "--config", &cfg, "--seed", "2", "--speedup", "5"],
            l(&format!("--seed, --speedup are for the built-in simulation, but {cfg} has [[input]] tables: the unit runs on those sensors (leave them out, or use a config without [[input]])")),
        ),
        (
            vec!["replay", log, "--out", "-", "--dr-windows", "192"],
            l("--out - and --dr-windows would both write to standard output: give --out a file"),
        ),
        (
            vec!["tune", log, "--outage", "100:200", "--dr-windows", "100"],
            l("--dr-windows and --dr-start place back-to-back windows, which --outage replaces: give one or the other"),
        ),
        (
            vec!["tune", log, "--objective", "attitude", "--dr-start", "10"],
            l("--dr-windows and --dr-start are for --objective dr; attitude is measured with GPS"),
        ),
        (
            vec!["sim", "golf-cart", "--gps-outage", "5000:6000", "--out", out],
            l("--gps-outage 5000:6000 starts at or after the run's end (135.3 s simulated): it would withhold nothing"),
        ),
        (
            vec!["sim", "golf-cart", "--gps-outage", "10:20", "--record", rec],
            l("--gps-outage withholds GPS from the filter, which runs only for --out; the recording of --record holds every fix"),
        ),
        (
            vec!["calibrate", "compass", log, "--min-speed", "2"],
            l("--min-speed is for --from-gps (a log's compass against GPS course over ground): add --from-gps, or leave --min-speed out for a swing CSV"),
        ),
        (
            vec!["compare", "--data", "/tmp", "--no-nmea", "--no-broad"],
            l("--data is where the NMEA log and the BROAD trials are found, and neither is read from it here (--nmea-log/--no-nmea and --broad-dir/--no-broad): leave --data out"),
        ),
    ]);
    assert!(!std::path::Path::new(rec).exists(), "nothing recorded");
    // Refused after the log is read, before anything is written: the line says what the log
    // holds (its fixes' span on its clock).
    for (args, start, end) in [
        (
            vec!["replay", log, "--gps-outage", "5000:6000"],
            format!("sans: error: --gps-outage 5000:6000 withholds no fix of {log}: its "),
            " s on its clock\n",
        ),
        // Where `sans replay` said "0 windows ... -0.0 m" and exit 0.
        (
            vec!["replay", log, "--dr-windows", "192", "--dr-start", "5000"],
            "sans: error: no 192 s window from 5000 s (--dr-windows, --dr-start) ends before the last fix of ".to_string(),
            " s on its clock; give a smaller --dr-windows or --dr-start\n",
        ),
    ] {
        let (code, out, err) = run_sans(&args);
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(out.is_empty(), "{args:?}: {out}");
        assert!(err.starts_with(&start) && err.ends_with(end), "{args:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
    }
}

#[test]
fn a_file_of_another_kind_gets_a_hint_and_its_header_as_it_is() {
    let broad = tmp("trial.csv");
    std::fs::write(
        &broad,
        "t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2\n0,0,0,0,9.8\n",
    )
    .unwrap();
    let broad = broad.to_str().unwrap();
    let log = common::data_file(common::SAILING_LOG);
    let log = log.to_str().unwrap();
    let (code, _, err) = run_sans(&["replay", broad]);
    assert_eq!(code, Some(2));
    assert_eq!(
        err,
        format!("sans: error: '{broad}': not a recording, an NMEA log or a .tlog (no timestamped MAVLink frame found); its first line 't_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2' says it is a BROAD recording: add --format broad\n")
    );
    let (code, _, err) = run_sans(&["calibrate", "compass", log]);
    assert_eq!(code, Some(2));
    assert_eq!(
        err,
        format!("sans: error: '{log}': no column reference_deg in the header ($IIRMC,163646,A,4630.081,N,00641.062,E,00.0,135,180614,01,E,A*0F); a swing CSV has the columns reference_deg and compass_deg, and a log (NMEA, a recording, a .tlog) needs --from-gps\n")
    );
    let (code, _, err) = run_sans(&["replay", log, "--format", "broad"]);
    assert_eq!(code, Some(2));
    assert!(
        err.ends_with("; it looks like an NMEA log: leave --format broad out\n")
            && err.lines().count() == 1,
        "{err}"
    );
}

#[test]
fn set_takes_short_names_as_tune_does() {
    let (a, b) = (tmp("short-a.csv"), tmp("short-b.csv"));
    for (set, path) in [("SANS_K4=0.3", &a), ("k4=0.3", &b)] {
        let o = sans(&[
            "sim",
            "bench-current",
            "--duration",
            "60",
            "--set",
            set,
            "--out",
            path.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let (a, b) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert!(!a.is_empty());
    assert_eq!(a, b, "K4=0.3 and SANS_K4=0.3 are the same run");
}

#[test]
fn run_set_reaches_the_running_unit_over_the_saved_value_and_is_not_saved() {
    use sans::mavlink::dialect::sans::{MavMessage, PARAM_REQUEST_READ_DATA};
    use sans::mavlink::frame::{encode, parse_datagram};
    use sans::params::index_of;
    let gcs = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    gcs.set_read_timeout(Some(std::time::Duration::from_secs(30)))
        .unwrap();
    let pf = tmp("run-set-params.toml");
    let saved = "[params]\nSANS_K1 = 0.7\nSANS_K2 = 0.4\n";
    std::fs::write(&pf, saved).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_sans"))
        .args(["run", "--sim", "tilt-table", "--duration", "6", "--no-http"])
        .args(["--set", "K1=0.3", "--set", "SANS_K3=4"])
        .args(["--param-file", pf.to_str().unwrap()])
        .arg("--link")
        .arg(format!("udpout:{}", gcs.local_addr().unwrap()))
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut buf = [0u8; 4096];
    let (_, unit) = gcs.recv_from(&mut buf).expect("the unit's first frame");
    let names = ["SANS_K1", "SANS_K2", "SANS_K3"];
    for (seq, name) in names.iter().enumerate() {
        let ask = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: index_of(name).unwrap() as i16,
            target_system: 1,
            target_component: 1,
            param_id: [0u8; 16].into(),
        });
        let header = mavlink_core::MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: seq as u8,
        };
        gcs.send_to(&encode(header, &ask), unit).unwrap();
    }
    let mut got = std::collections::HashMap::new();
    while got.len() < names.len() {
        let Ok((n, _)) = gcs.recv_from(&mut buf) else {
            break;
        };
        for (_, m) in parse_datagram(&buf[..n]).0 {
            if let MavMessage::PARAM_VALUE(v) = m {
                got.insert(v.param_index as usize, v.param_value);
            }
        }
    }
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let value = |name: &str| got.get(&index_of(name).unwrap()).copied();
    // --set wins over the saved value; a saved value nobody --set is used as before.
    assert_eq!(value("SANS_K1"), Some(0.3), "{err}");
    assert_eq!(value("SANS_K2"), Some(0.4), "{err}");
    assert_eq!(value("SANS_K3"), Some(4.0), "{err}");
    assert!(
        err.contains(&format!(
            "sans: --set for this run over the value(s) set through MAVLink in {}, which stay saved: SANS_K1 = 0.3 (over 0.7)\n",
            pf.display()
        )),
        "{err}"
    );
    assert!(
        err.contains("holds 1 value(s) set through MAVLink, used over the config and defaults: SANS_K2 = 0.4 (over 0.1)"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(&pf).unwrap(),
        saved,
        "--set is not saved"
    );
}

/// `sans ARGS` with its standard output read for one line, then closed, as `| head -1` does.
fn first_line_then_close(args: &[&str]) -> (Option<i32>, String, String) {
    use std::io::BufRead;
    let mut child = Command::new(env!("CARGO_BIN_EXE_sans"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    {
        let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
        out.read_line(&mut line).unwrap();
    }
    let o = child.wait_with_output().unwrap();
    (o.status.code(), line, stderr(&o))
}

#[test]
fn output_into_a_closed_pipe_ends_quietly_with_status_0() {
    // A day's survey: far more rows than a pipe holds, so the writes meet the closed pipe.
    let (code, line, err) =
        first_line_then_close(&["sim", "auv-survey", "--duration", "86400", "--out", "-"]);
    assert!(line.starts_with("t_s,roll_deg,"), "{line}");
    assert_eq!((code, err.as_str()), (Some(0), ""));
    let log = common::data_file(common::SAILING_LOG);
    let (code, line, err) = first_line_then_close(&["replay", log.to_str().unwrap(), "--out", "-"]);
    assert!(line.starts_with("t_s,roll_deg,"), "{line}");
    assert_eq!(code, Some(0), "{err}");
    assert!(!err.contains("error"), "{err}");
    let (code, line, err) = first_line_then_close(&["params"]);
    assert!(line.starts_with("name "), "{line}");
    assert_eq!((code, err.as_str()), (Some(0), ""));
}

#[test]
fn tune_warns_of_a_gain_on_its_bound_and_of_one_window() {
    let req = sans::offline::RunRequest::new("bench-current").duration(700.0);
    let rec = tmp("tune-warn.txt");
    let mut bytes = Vec::new();
    sans::tune::sim_record::record(&req, &mut bytes)
        .unwrap()
        .unwrap();
    std::fs::write(&rec, bytes).unwrap();
    let (code, out, err) = run_sans(&[
        "tune",
        rec.to_str().unwrap(),
        "--set",
        "SANS_K4=0.01",
        "--tune",
        "K4,KP",
        "--outage",
        "150:250",
        "--max-iters",
        "40",
    ]);
    assert_eq!(code, Some(0), "{err}");
    let kp: f64 = out
        .lines()
        .find(|l| l.starts_with("SANS_KP "))
        .and_then(|l| l.split_whitespace().last())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{out}"));
    assert!(kp > 0.99, "the paper's bench wants a hard reset: {kp}");
    let warnings: Vec<&str> = err
        .lines()
        .filter(|l| l.starts_with("sans: warning: "))
        .collect();
    assert_eq!(
        warnings,
        [
            format!("sans: warning: SANS_KP ended at {kp}, within 1 % of its range [0.01, 1] from the bound 1: the best value may lie beyond it, or the error not depend on SANS_KP").as_str(),
            "sans: warning: the error is one window's: the gains fit that window and may not hold on others; give more windows (a smaller --dr-windows or --dr-start, or more --outage)",
        ],
        "{err}"
    );
}
