//! The `sans` command line, run as a user runs it.

use std::process::{Command, Output};

fn sans(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sans"))
        .args(args)
        .output()
        .expect("sans runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("sans-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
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
            "duration -5 s",
        ),
        (
            vec!["sim", "golf-cart", "--gps-outage", "50:10", "--out", out],
            "GPS outage '50:10'",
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
            vec!["run", "--record", "/tmp/x.rec"],
            "--record and --out need real sensors",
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
            "GPS outage '5:1'",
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
