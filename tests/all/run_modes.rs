//! `sans run`'s options mean the same with the simulation and with real sensors (issue 17,
//! item 2): `--out`, `--record` and `--duration` on the simulation give what `sans sim` gives,
//! and `--duration` is the unit's own seconds of data in both modes.

use super::common::{sans, stderr};
use std::net::UdpSocket;
use std::path::PathBuf;
use std::process::{Command, Output};

fn tmp(name: &str) -> std::path::PathBuf {
    super::common::tmp_file("run-modes", name)
}

fn s(p: &std::path::Path) -> &str {
    p.to_str().unwrap()
}

/// `sans run` on the simulation, unpaced enough to be quick, its frames sent to a socket the
/// test holds (nobody else's port), without the web page.
fn run_sim(scenario: &str, extra: &[&str], param_file: &std::path::Path) -> Output {
    let sink = UdpSocket::bind("127.0.0.1:0").unwrap();
    let link = format!("udpout:{}", sink.local_addr().unwrap());
    let mut args = vec![
        "run",
        "--sim",
        scenario,
        "--speedup",
        "1000",
        "--link",
        &link,
        "--no-http",
        "--param-file",
        s(param_file),
    ];
    args.extend_from_slice(extra);
    let o = sans(&args);
    assert!(o.status.success(), "sans {args:?}: {}", stderr(&o));
    o
}

/// The CSV's rows, each as its fields.
fn rows(path: &std::path::Path) -> Vec<Vec<String>> {
    csv::Reader::from_path(path)
        .unwrap()
        .records()
        .map(|r| r.unwrap().iter().map(str::to_string).collect())
        .collect()
}

#[test]
fn run_sim_out_is_the_rows_of_sans_sim_bit_for_bit() {
    let live = tmp("live.csv");
    let offline = tmp("offline.csv");
    let o = run_sim(
        "golf-cart",
        &["--duration", "60", "--out", s(&live)],
        &tmp("out-params.toml"),
    );
    assert!(
        stderr(&o).contains("stopped after 60.0 s simulated"),
        "{}",
        stderr(&o)
    );
    let o = sans(&["sim", "golf-cart", "--duration", "60", "--out", s(&offline)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (a, b) = (
        std::fs::read(&live).unwrap(),
        std::fs::read(&offline).unwrap(),
    );
    // 10 rows a second, the truth columns filled: the same file as `sans sim` writes.
    let r = rows(&live);
    assert_eq!(r.len(), 600);
    assert!(r.iter().all(|row| !row[14].is_empty()), "truth columns");
    assert!(a == b, "sans run --sim --out differs from sans sim --out");
}

#[test]
fn run_sim_record_is_the_recording_of_sans_sim_and_replays_to_the_same_rows() {
    let live = tmp("live.rec");
    let live_csv = tmp("live-rows.csv");
    let offline = tmp("offline.rec");
    run_sim(
        "golf-cart",
        &[
            "--duration",
            "60",
            "--record",
            s(&live),
            "--out",
            s(&live_csv),
        ],
        &tmp("record-params.toml"),
    );
    let o = sans(&[
        "sim",
        "golf-cart",
        "--duration",
        "60",
        "--record",
        s(&offline),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Apart from the comment saying which command made it, the same bytes.
    let body = |p: &PathBuf| -> Vec<String> {
        std::fs::read_to_string(p)
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with('#'))
            .map(str::to_string)
            .collect()
    };
    let (a, b) = (body(&live), body(&offline));
    assert!(a.len() > 6000, "{} lines", a.len());
    assert!(a == b, "the recordings differ");
    let replayed_csv = tmp("replay-live.csv");
    let o = sans(&["replay", s(&live), "--out", s(&replayed_csv)]);
    assert!(o.status.success(), "{}", stderr(&o));
    // `sans replay` reads it back to the rows the run wrote: every estimate column, to the
    // CSV's resolution; the bytes' own rounding (headings through degrees, positions through
    // NMEA minutes to 1e-9') moves a printed value by at most its last digit.
    let (run, replayed) = (rows(&live_csv), rows(&replayed_csv));
    assert_eq!(run.len(), 600);
    assert_eq!(replayed.len(), 600);
    assert!(replayed.iter().any(|r| !r[23].is_empty()), "logged fixes");
    // Column: its resolution (t_s and gps_used exactly).
    let resolution = [
        0.0, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-3, 1e-3, 1e-3, 1e-8, 1e-8, 1e-4, 1e-4, 0.0,
    ];
    let mut moved = 0;
    for (x, y) in run.iter().zip(&replayed) {
        for (k, res) in resolution.iter().enumerate() {
            if x[k] == y[k] {
                continue;
            }
            let (a, b): (f64, f64) = (x[k].parse().unwrap(), y[k].parse().unwrap());
            let d = if k == 3 {
                (a - b).abs().min(360.0 - (a - b).abs())
            } else {
                (a - b).abs()
            };
            assert!(
                d <= res * 1.5,
                "t {} column {k}: {} vs {}",
                x[0],
                x[k],
                y[k]
            );
            moved += 1;
        }
    }
    assert!(moved <= 10, "{moved} values moved by their last digit");
}

#[test]
fn run_duration_is_the_units_own_seconds_in_both_modes() {
    // The simulation: 12.5 simulated seconds at 1000x, whatever the machine's speed.
    let out = tmp("duration-sim.csv");
    let o = run_sim(
        "bench-still",
        &["--duration", "12.5", "--out", s(&out)],
        &tmp("duration-sim-params.toml"),
    );
    assert!(
        stderr(&o).contains("stopped after 12.5 s simulated"),
        "{}",
        stderr(&o)
    );
    let t: Vec<f64> = rows(&out).iter().map(|r| r[0].parse().unwrap()).collect();
    assert_eq!(t.len(), 125);
    assert_eq!(t.last().copied(), Some(12.4));

    // Real sensors: the unit's clock is the inputs' arrival clock (s since the start). Lines
    // are sent for longer than the duration; no row is later than it.
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let cfg = tmp("duration-real.toml");
    std::fs::write(
        &cfg,
        format!("[[input]]\nname = \"imu\"\nurl = \"udpin:127.0.0.1:{port}\"\nformat = \"line\"\n"),
    )
    .unwrap();
    let sink = UdpSocket::bind("127.0.0.1:0").unwrap();
    let link = format!("udpout:{}", sink.local_addr().unwrap());
    let out = tmp("duration-real.csv");
    let pf = tmp("duration-real-params.toml");
    let mut child = Command::new(env!("CARGO_BIN_EXE_sans"))
        .args([
            "run",
            "--config",
            s(&cfg),
            "--link",
            &link,
            "--no-http",
            "--param-file",
            s(&pf),
            "--duration",
            "2",
            "--out",
            s(&out),
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut sent = 0;
    // Until the unit has stopped (its port closed, or at most 30 s of sending).
    while child.try_wait().unwrap().is_none() && sent < 3000 {
        let _ = tx.send_to(b"IMU,0,0,0,0,0,-9.81\n", ("127.0.0.1", port));
        sent += 1;
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let t: Vec<f64> = rows(&out).iter().map(|r| r[0].parse().unwrap()).collect();
    assert!(t.len() >= 2, "{} rows: {}", t.len(), stderr(&o));
    assert!(
        t.iter().all(|t| *t <= 2.0),
        "rows after the duration: {t:?}"
    );
}

#[test]
fn a_predecoded_recording_replays_to_the_rows_of_the_raw_one() {
    // `sans tune` decodes a recording once (predecode) and replays the measurements; its
    // attitude objective scores the rows, which must be the raw replay's.
    let path = tmp("predecode.rec");
    let req = sans::offline::RunRequest::new("golf-cart").duration(30.0);
    let mut bytes = Vec::new();
    sans::tune::sim_record::record(&req, &mut bytes)
        .unwrap()
        .unwrap();
    std::fs::write(&path, bytes).unwrap();
    let log = sans::replay::read_log(&path, &sans::params::Params::default(), Default::default())
        .unwrap();
    let mut params = sans::params::Params::default();
    for (n, v) in &log.params {
        params.set(n, *v).unwrap();
    }
    let raw = sans::replay::replay(&log, &params, &[]).unwrap();
    let decoded = sans::replay::predecode(&log, &params);
    assert!(decoded.inputs.is_empty());
    let once = sans::replay::replay(&decoded, &params, &[]).unwrap();
    assert_eq!(raw.rows.len(), 300);
    // Bit for bit (NaN truth columns compared as bits).
    let bits = |rows: &[sans::offline::Row]| -> Vec<String> {
        rows.iter().map(|r| format!("{r:?}")).collect()
    };
    assert_eq!(bits(&raw.rows), bits(&once.rows));
}
