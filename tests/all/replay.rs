//! Real logs and real-sensor inputs: the sailing boat's NMEA log (dead reckoning against plain
//! dead reckoning), a .tlog, recordings replayed bit for bit, and garbage on every input.

use rand::{Rng, SeedableRng};
use sans::config::Config;
use sans::inputs::{InputDecoder, InputSpec, Tuning};
use sans::mavlink::dialect::sans::*;
use sans::measurement::{Sample, Sensor};
use sans::params::Params;
use sans::replay::record::Recorder;
use sans::replay::{self, Event, Runner};
use std::path::{Path, PathBuf};

fn sailing_log() -> PathBuf {
    crate::common::data_file(crate::common::SAILING_LOG)
}

fn params_of(config: &str) -> Params {
    let root = env!("CARGO_MANIFEST_DIR");
    let mut p = Params::default();
    for (n, v) in Config::load(Path::new(&format!("{root}/configs/{config}")))
        .unwrap()
        .params
    {
        p.set(&n, v).unwrap();
    }
    p
}

#[test]
fn sailing_log_dead_reckoning_beats_plain_dead_reckoning_over_3_2_minute_windows() {
    let params = params_of("sailing-log.toml");
    let log = replay::read_log(&sailing_log(), &params, Default::default()).unwrap();
    let windows = replay::dr_windows(&log, &params, 300.0, 192.0).unwrap();
    for w in &windows {
        eprintln!(
            "window {:5.0}-{:5.0} s, {:4.0} m covered: filter {:5.1} m, plain {:5.1} m",
            w.start_s, w.end_s, w.distance_m, w.filter_err_m, w.plain_err_m
        );
    }
    // 3857 s of log, windows from 300 s: 18 whole ones.
    assert_eq!(windows.len(), 18);
    let mean = |f: fn(&replay::Window) -> f64| windows.iter().map(f).sum::<f64>() / 18.0;
    let (filter, plain) = (mean(|w| w.filter_err_m), mean(|w| w.plain_err_m));
    let better = windows
        .iter()
        .filter(|w| w.filter_err_m < w.plain_err_m)
        .count();
    eprintln!("mean: filter {filter:.1} m, plain {plain:.1} m, better in {better}/18");
    assert!(
        filter < 0.5 * plain,
        "filter {filter:.1} m vs plain {plain:.1} m"
    );
    assert!(better >= 15, "filter better in only {better} of 18 windows");
    // The paper's filter alone (no log calibration, no scale learning) cannot absorb the log
    // wheel's scale error.
    let mut paper = params.clone();
    paper.set("SANS_LC_EN", 0.0).unwrap();
    paper.set("SANS_K5", 0.0).unwrap();
    let w0 = replay::dr_windows(&log, &paper, 300.0, 192.0).unwrap();
    let paper_mean = w0.iter().map(|w| w.filter_err_m).sum::<f64>() / w0.len() as f64;
    eprintln!("paper's filter (K5 = 0): mean {paper_mean:.1} m");
    assert!(paper_mean > 1.5 * filter);
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// The issue's figure on one shared log (`tests/data/nmea/NAME.nmea`), with the one
/// surface-boat config: the median error at the end of back-to-back 192 s windows without GPS
/// from 300 s, over plain dead reckoning's median (`sans replay LOG --config
/// configs/sailing-log.toml --dr-windows 192`).
fn dr_ratio_of_shared_log(name: &str, windows_expected: usize) -> f64 {
    let path = crate::common::data_file(&format!("nmea/{name}.nmea"));
    let params = params_of("sailing-log.toml");
    let log = replay::read_log(&path, &params, Default::default()).unwrap();
    let windows = replay::dr_windows(&log, &params, 300.0, 192.0).unwrap();
    assert_eq!(windows.len(), windows_expected, "{name}");
    let filter = median(windows.iter().map(|w| w.filter_err_m).collect());
    let plain = median(windows.iter().map(|w| w.plain_err_m).collect());
    let ratio = filter / plain;
    eprintln!("{name}: median filter {filter:.1} m, plain {plain:.1} m: {ratio:.3} x plain");
    ratio
}

// The SANS_LC_* noise figures and the turn-rate gate (LOGCAL_TURN_MAX_RAD_S) were chosen on the
// two Irene logs; the two Psaros 33 logs (another boat) are the report. Each bound is the figure
// reached, rounded up in the second decimal: 0.222, 0.226, 0.498, 0.471. Before the gate, which
// keeps the calibration from learning over tacks and turns, they were 0.244, 0.226, 0.563, 0.494.

#[test]
fn irene_2014_06_18_dead_reckons_within_0_23_of_plain_with_the_one_surface_boat_config() {
    assert!(dr_ratio_of_shared_log("irene-2014-06-18", 18) <= 0.23);
}

#[test]
fn irene_2013_08_01_dead_reckons_within_0_23_of_plain_with_the_one_surface_boat_config() {
    assert!(dr_ratio_of_shared_log("irene-2013-08-01", 23) <= 0.23);
}

#[test]
fn psaros33_2014_06_24_dead_reckons_within_0_50_of_plain_with_the_one_surface_boat_config() {
    assert!(dr_ratio_of_shared_log("psaros33-2014-06-24", 33) <= 0.50);
}

#[test]
fn psaros33_2014_08_21_dead_reckons_within_0_48_of_plain_with_the_one_surface_boat_config() {
    assert!(dr_ratio_of_shared_log("psaros33-2014-08-21", 22) <= 0.48);
}

#[test]
fn sailing_log_replays_from_its_first_fix_and_follows_every_fix() {
    let params = params_of("sailing-log.toml");
    let log = replay::read_log(&sailing_log(), &params, Default::default()).unwrap();
    assert!(log.summary.contains("0 malformed"), "{}", log.summary);
    assert!(
        log.summary.contains("233 repeated fixes"),
        "{}",
        log.summary
    );
    // 2014-06-18 16:36:46 UTC.
    assert_eq!(log.utc_at_t0_s, Some(1_403_109_406.0));
    let out = replay::replay(&log, &params, &[]).unwrap();
    assert_eq!(out.rows[0].t_s, 0.0);
    // 3417 RMCs less the 233 byte-identical repeats.
    assert_eq!(out.fixes.len(), 3184);
    assert_eq!(out.last.gps_fixes_used, 3184);
    let mut errs: Vec<f64> = out.fixes.iter().filter_map(|f| f.err_m).collect();
    errs.sort_by(f64::total_cmp);
    let (median, p95) = (errs[errs.len() / 2], errs[errs.len() * 95 / 100]);
    eprintln!("error at each fix before it is used: median {median:.2} m, 95 % {p95:.2} m");
    // The log's positions are 1.9 m by 1.3 m squares: one fix ahead is within about that.
    assert!(median < 1.5 && p95 < 3.0, "median {median} m, 95 % {p95} m");
    // The learnt log scale: GPS speed over water speed is about 1.23 on this log.
    let scale = out.last.speed_scale;
    eprintln!("learnt speed scale at the end of the log: {scale:.3}");
    assert!((1.15..1.32).contains(&scale), "speed scale {scale}");
    // The headings are the HDG's, with its variation of 1° E: heading source counted, no
    // duplicates of VHW's heading reaching the filter.
    let compass = out.last.counters.of(Sensor::Compass);
    assert!(
        compass.accepted >= 3400 && compass.rejected <= 3,
        "{compass:?}"
    );
}

#[test]
fn replay_command_withholds_gps_in_its_window_and_writes_the_gps_columns() {
    let dir = std::env::temp_dir().join(format!("sans-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv_path = dir.join("out.csv");
    let root = env!("CARGO_MANIFEST_DIR");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_sans"))
        .args(["replay"])
        .arg(sailing_log())
        .args(["--config", &format!("{root}/configs/sailing-log.toml")])
        .args([
            "--gps-outage",
            "1000:1192",
            "--set",
            "SANS_OUT_HZ=1",
            "--out",
        ])
        .arg(&csv_path)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("NMEA 0183 log"), "{err}");
    let mut rdr = csv::Reader::from_path(&csv_path).unwrap();
    let header: Vec<String> = rdr.headers().unwrap().iter().map(String::from).collect();
    assert_eq!(header.len(), 26);
    assert_eq!(
        &header[22..],
        ["compass_deg", "gps_lat_deg", "gps_lon_deg", "err_m"]
    );
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let (t, used, err_m, true_yaw) = (
        col("t_s"),
        col("gps_used"),
        col("err_m"),
        col("true_yaw_deg"),
    );
    let rows: Vec<csv::StringRecord> = rdr.records().map(|r| r.unwrap()).collect();
    let tv = |r: &csv::StringRecord| r[t].parse::<f64>().unwrap();
    let inside: Vec<_> = rows
        .iter()
        .filter(|r| (1001.0..1192.0).contains(&tv(r)))
        .collect();
    assert!(inside.len() > 150);
    assert!(
        inside.iter().all(|r| &r[used] == "0"),
        "a fix was used inside the outage"
    );
    assert!(
        rows.iter().all(|r| r[true_yaw].is_empty()),
        "a log has no truth"
    );
    // The error grows through the window, and the first fix after it shows how far.
    let e = |r: &csv::StringRecord| r[err_m].parse::<f64>().ok();
    let before: Vec<f64> = rows
        .iter()
        .filter(|r| (900.0..1000.0).contains(&tv(r)))
        .filter_map(e)
        .collect();
    let after = rows
        .iter()
        .find(|r| tv(r) >= 1192.0 && e(r).is_some())
        .unwrap();
    let worst_before = before.iter().cloned().fold(0.0, f64::max);
    eprintln!(
        "error before the outage at most {worst_before:.1} m, after 192 s {:.1} m",
        e(after).unwrap()
    );
    assert!(worst_before < 8.0 && e(after).unwrap() > 2.0 * worst_before);
    let withheld: u32 = err
        .split("withheld ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap();
    // About one fix a second, less the log's skipped seconds.
    assert!((140..=192).contains(&withheld), "{withheld} fixes withheld");
    // The raw heading beside the filtered one: the log's HDG, corrected, on every row after the
    // first sentence, and near the filter's heading (which follows it without an IMU).
    let (yaw, compass) = (col("yaw_deg"), col("compass_deg"));
    let gaps: Vec<f64> = rows[10..]
        .iter()
        .map(|r| {
            let d = r[compass].parse::<f64>().expect("compass_deg on every row")
                - r[yaw].parse::<f64>().unwrap();
            (d + 180.0).rem_euclid(360.0) - 180.0
        })
        .collect();
    let median = {
        let mut g: Vec<f64> = gaps.iter().map(|d| d.abs()).collect();
        g.sort_by(f64::total_cmp);
        g[g.len() / 2]
    };
    assert!(
        median < 2.0,
        "compass_deg {median:.2}° from yaw_deg (median)"
    );
}

/// An input of the given format fed from a [[input]] table.
fn input(toml_text: &str) -> InputSpec {
    let t: toml::Table = toml_text.parse().unwrap();
    InputSpec::from_toml(0, &t).unwrap()
}

#[test]
fn a_line_cut_off_by_a_reconnect_is_dropped_not_glued_to_the_next() {
    let tuning = Tuning::from_params(&Params::default());
    let hdg = b"$HCHDG,45.0,,,,*73\r\n";
    for format in ["nmea", "line"] {
        let mut d = InputDecoder::new(input(&format!(
            "url = \"serial:/dev/ttyUSB0:4800\"\nformat = \"{format}\""
        )));
        let (line, cut): (&[u8], &[u8]) = if format == "nmea" {
            (hdg, b"$GPGGA,100000.00,3636.0")
        } else {
            (b"SPEED,2.0\n", b"DEPTH,3")
        };
        let mut out = Vec::new();
        d.feed(1.0, line, false, &tuning, &mut out);
        d.feed(1.1, cut, false, &tuning, &mut out);
        // The device goes away mid-line and comes back: the link says a new stream began.
        d.feed(3.0, b"", false, &tuning, &mut out);
        d.feed(3.1, line, false, &tuning, &mut out);
        assert_eq!(out.len(), 2, "{format}: {out:?}");
        assert_eq!((d.stats.used, d.stats.malformed), (2, 1), "{format}");
        // A new stream with nothing held counts nothing.
        d.feed(4.0, b"", false, &tuning, &mut out);
        assert_eq!(d.stats.malformed, 1, "{format}");
    }
}

#[test]
fn inputs_apply_their_mounting_and_calibration() {
    let tuning = Tuning::from_params(&Params::default());
    let mut d = InputDecoder::new(input(
        r#"url = "udpin:127.0.0.1:1"
format = "line"
axes = ["x", "-y", "-z"]
speed_scale = 1.1
depth_offset_m = 0.25
hard_iron = [10.0, 0.0, 0.0]"#,
    ));
    let mut out = Vec::new();
    d.feed(
        1.0,
        b"IMU,0.1,0.2,0.3,0.0,0.0,9.8\nSPEED,2.0\nDEPTH,3.0\nMAG,30,0,-40\nPRESS,201325\n",
        false,
        &tuning,
        &mut out,
    );
    assert_eq!(out.len(), 5, "{out:?}");
    let Sample::Imu(imu) = out[0].sample else {
        panic!()
    };
    // Upside down: sensor y and z point to body −y and −z.
    assert_eq!(imu.gyro_rad_s, nalgebra::Vector3::new(0.1, -0.2, -0.3));
    assert_eq!(imu.accel_m_s2.z, -9.8);
    let Sample::WaterSpeed(w) = out[1].sample else {
        panic!()
    };
    assert!((w.speed_m_s - 2.2).abs() < 1e-12);
    let Sample::Depth(dep) = out[2].sample else {
        panic!()
    };
    assert!((dep.depth_m - 3.25).abs() < 1e-12);
    let Sample::Magnetometer(m) = out[3].sample else {
        panic!()
    };
    assert_eq!(m.field_body, nalgebra::Vector3::new(20.0, 0.0, 40.0));
    // 100 kPa over the surface in sea water: 9.95 m, plus the offset.
    let Sample::Depth(p) = out[4].sample else {
        panic!()
    };
    assert!((p.depth_m - (100_000.0 / (1025.0 * 9.80665) + 0.25)).abs() < 1e-9);
    // Only what `use` names feeds the filter.
    let mut d = InputDecoder::new(input(
        "url = \"udpin:127.0.0.1:1\"\nformat = \"line\"\nuse = [\"depth\"]",
    ));
    out.clear();
    d.feed(1.0, b"SPEED,2.0\nDEPTH,3.0\n", false, &tuning, &mut out);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].sample.sensor(), Sensor::Depth);
}

#[test]
fn a_bad_input_table_is_refused_with_its_name_and_key() {
    let err = |body: &str| {
        Config::parse(&format!("[[input]]\nname = \"gps\"\n{body}\n"), "x.toml")
            .unwrap_err()
            .to_string()
    };
    let e = err("url = \"serial:/dev/ttyUSB0:4800\"\nformat = \"nmea\"\nbaud = 4800");
    assert!(
        e.contains("input 'gps'") && e.contains("unknown key 'baud'"),
        "{e}"
    );
    let e = err("url = \"serial:/dev/ttyUSB0:4800\"\nformat = \"garmin\"");
    assert!(e.contains("unknown format 'garmin'"), "{e}");
    let e = err("url = \"udpout:127.0.0.1:10110\"\nformat = \"nmea\"");
    assert!(e.contains("udpin"), "{e}");
    let e = err("url = \"serial:/dev/x:4800\"\nformat = \"line\"\naxes = [\"x\", \"x\", \"z\"]");
    assert!(e.contains("axes"), "{e}");
    let e = err("url = \"serial:/dev/x:4800\"\nformat = \"line\"\naxes = [\"x\", \"y\", \"-z\"]");
    assert!(e.contains("reflection"), "{e}");
    let e = err("url = \"serial:/dev/x:4800\"\nformat = \"tcm2\"\nuse = [\"gps\"]");
    assert!(e.contains("a tcm2 input gives no gps"), "{e}");
    let e = err("url = \"link:0\"\nformat = \"nmea\"");
    assert!(e.contains("link:N carries MAVLink"), "{e}");
    let e = err("url = \"link:x\"\nformat = \"mavlink\"");
    assert!(e.contains("link:N takes the number of a --link"), "{e}");
    let e = err("format = \"nmea\"");
    assert!(e.contains("url is missing"), "{e}");
    let two = "[[input]]\nname = \"a\"\nurl = \"udpin:127.0.0.1:1\"\nformat = \"nmea\"\n";
    let e = Config::parse(&format!("{two}{two}"), "x.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("two inputs have this name"), "{e}");
}

#[test]
fn garbage_on_every_input_is_counted_and_never_reaches_the_filter_as_nan() {
    let tuning = Tuning::from_params(&Params::default());
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(7);
    for format in ["nmea", "tcm2", "line", "mavlink"] {
        let mut d = InputDecoder::new(input(&format!(
            "url = \"udpin:127.0.0.1:1\"\nformat = \"{format}\""
        )));
        let mut out = Vec::new();
        for k in 0..2000 {
            let n = rng.random_range(1..200);
            let mut junk: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            if k % 3 == 0 {
                junk.push(b'\n');
            }
            d.feed(k as f64 * 0.01, &junk, k % 2 == 0, &tuning, &mut out);
        }
        assert!(d.stats.malformed > 100, "{format}: {:?}", d.stats);
        for m in &out {
            // Whatever random bytes happened to decode must be numbers the filter can judge.
            let finite = match &m.sample {
                Sample::Imu(s) => s
                    .gyro_rad_s
                    .iter()
                    .chain(s.accel_m_s2.iter())
                    .all(|x| x.is_finite()),
                Sample::Magnetometer(s) => s.field_body.iter().all(|x| x.is_finite()),
                Sample::Compass(c) => c.heading_rad.is_finite(),
                Sample::WaterSpeed(w) => w.speed_m_s.is_finite(),
                Sample::Depth(x) => x.depth_m.is_finite(),
                Sample::Gps(g) => g.lat_deg.is_finite() && g.lon_deg.is_finite(),
            };
            assert!(finite, "{format}: {m:?}");
        }
    }
}

/// A recording made by the runner as `sans run` drives it, then read back.
#[test]
fn a_recording_replays_bit_for_bit() {
    let text = std::fs::read(sailing_log()).unwrap();
    let specs = vec![
        input("name = \"nmea\"\nurl = \"udpin:127.0.0.1:1\"\nformat = \"nmea\""),
        {
            let t: toml::Table = "name = \"imu\"\nurl = \"serial:/dev/x:115200\"\nformat = \"line\"\naxes = [\"x\", \"-y\", \"-z\"]"
                .parse()
                .unwrap();
            InputSpec::from_toml(1, &t).unwrap()
        },
    ];
    let params = params_of("sailing-log.toml");
    let base = sans::estimator::FilterConfig {
        utc_at_t0_s: Some(1_403_109_406.0),
        ..sans::estimator::FilterConfig::from_params(&params)
    };
    let mut live = Runner::new(params.clone(), base.clone(), specs.clone(), Vec::new());
    let mut file = Vec::new();
    let mut rec = Recorder::start(&mut file, "test", 1_403_109_406.0, &params, &specs).unwrap();
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(3);
    let (mut p, mut t_s) = (0, 0.0);
    let mut k = 0;
    while p < text.len() {
        // Serial reads end anywhere, mid-line included.
        let n = rng.random_range(1..120).min(text.len() - p);
        t_s += rng.random_range(0.001..0.05);
        let mut events = vec![Event::Bytes {
            t_s,
            input: 0,
            bytes: text[p..p + n].to_vec(),
            datagram: false,
        }];
        p += n;
        k += 1;
        if k % 5 == 0 {
            let imu = format!(
                "IMU,0.01,0.0,{:.4},0.1,0.0,9.80665\n",
                (k as f64 * 0.1).sin() * 0.01
            );
            events.push(Event::Bytes {
                t_s: t_s + 1e-4,
                input: 1,
                bytes: imu.into_bytes(),
                datagram: false,
            });
        }
        if k == 4000 {
            events.push(Event::Param {
                t_s,
                name: "SANS_K4".into(),
                value: 0.01,
            });
        }
        if k % 997 == 0 {
            events.push(Event::Bytes {
                t_s,
                input: 0,
                bytes: vec![0, 0xff, b'$', b'G', 0x80, b'\n'],
                datagram: false,
            });
        }
        for e in &events {
            rec.event(e).unwrap();
            live.event(e).unwrap();
        }
    }
    rec.flush().unwrap();
    let live = live.finish();
    assert!(live.rows.len() > 300, "{} rows", live.rows.len());
    let path = std::env::temp_dir().join(format!("sans-rec-{}.txt", std::process::id()));
    std::fs::write(&path, &file).unwrap();
    let log = replay::read_log(&path, &Params::default(), Default::default()).unwrap();
    let mut replay_params = Params::default();
    for (n, v) in &log.params {
        replay_params.set(n, *v).unwrap();
    }
    for _ in 0..2 {
        let again = replay::replay(&log, &replay_params, &[]).unwrap();
        assert_eq!(again.rows.len(), live.rows.len());
        for (a, b) in again.rows.iter().zip(&live.rows) {
            // Bit for bit (NaN truth columns compared by their bits).
            assert_eq!(format!("{a:?}"), format!("{b:?}"));
        }
        assert_eq!(again.last.counters, live.last.counters);
        assert_eq!(again.inputs, live.inputs);
    }
    assert!(live.inputs[0].1.malformed >= 4, "{:?}", live.inputs);
}

/// The UTC time, µs, of t = 0 in the .tlogs written here: 2024-06-18 08:40 UTC.
const T0_US: u64 = 1_718_700_000_000_000;

/// Appends `msg` to a .tlog as QGroundControl writes one: the UTC time in µs (big-endian), then
/// the frame; `t_s` is from [`T0_US`].
fn tlog_push(tlog: &mut Vec<u8>, t_s: f64, msg: &MavMessage) {
    tlog_push_raw(
        tlog,
        t_s,
        &sans::mavlink::frame::encode(Default::default(), msg),
    );
}

/// A simulated fix as a receiver's GPS_RAW_INT (DGPS, 9 satellites, no velocity).
fn gps_raw_int(t_s: f64, g: &sans::measurement::GpsFix) -> GPS_RAW_INT_DATA {
    GPS_RAW_INT_DATA {
        time_usec: T0_US + (t_s * 1e6) as u64,
        fix_type: GpsFixType::GPS_FIX_TYPE_DGPS,
        lat: (g.lat_deg * 1e7).round() as i32,
        lon: (g.lon_deg * 1e7).round() as i32,
        eph: 90,
        satellites_visible: 9,
        vel: u16::MAX,
        cog: u16::MAX,
        ..Default::default()
    }
}

/// The field (gauss, NED 0.2 north, 0.45 down) the body sees at its true attitude `e` (roll,
/// pitch, yaw from magnetic north, rad).
fn field_body(e: &nalgebra::Vector3<f64>) -> nalgebra::Vector3<f64> {
    nalgebra::Rotation3::from_euler_angles(e.x, e.y, e.z).transpose()
        * nalgebra::Vector3::new(0.2, 0.0, 0.45)
}

/// GPS_RAW_INT, HIGHRES_IMU and SCALED_PRESSURE of a simulated drive, written as a .tlog.
#[test]
fn a_tlog_replays_through_the_mavlink_decoders() {
    let spec = sans::sim::find_scenario("golf-cart").unwrap().build();
    let mut sim = sans::sim::Simulation::new(spec, 1);
    let mut tlog = Vec::new();
    let push = |tlog: &mut Vec<u8>, t_s: f64, msg: MavMessage| tlog_push(tlog, t_s, &msg);
    let mut buf = Vec::new();
    let mut last_truth = None;
    let mut last_depth_m = f64::NAN;
    let (mut fixes_s, mut foreign_frames) = (Vec::new(), 0u64);
    for _ in 0..(120.0 / sim.dt_s()) as usize {
        buf.clear();
        let truth = sim.step(&mut buf);
        let e = truth.vehicle.euler_rad;
        for m in &buf {
            match &m.sample {
                Sample::Imu(s) => {
                    let b = field_body(&e);
                    push(
                        &mut tlog,
                        m.t_s,
                        MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
                            xacc: s.accel_m_s2.x as f32,
                            yacc: s.accel_m_s2.y as f32,
                            zacc: s.accel_m_s2.z as f32,
                            xgyro: s.gyro_rad_s.x as f32,
                            ygyro: s.gyro_rad_s.y as f32,
                            zgyro: s.gyro_rad_s.z as f32,
                            xmag: b.x as f32,
                            ymag: b.y as f32,
                            zmag: b.z as f32,
                            fields_updated: HighresImuUpdatedFlags::from_bits_truncate(0x1FF),
                            ..Default::default()
                        }),
                    )
                }
                Sample::Gps(g) => {
                    push(
                        &mut tlog,
                        m.t_s,
                        MavMessage::GPS_RAW_INT(gps_raw_int(m.t_s, g)),
                    );
                    fixes_s.push(m.t_s);
                    // The autopilot's own GPS_RAW_INT with no GPS fitted (no fix, at 0°, 0°)
                    // every other second, and a message of its own dialect (AHRS) each second.
                    if fixes_s.len() % 2 == 0 {
                        let no_fix = GPS_RAW_INT_DATA {
                            time_usec: (m.t_s * 1e6) as u64,
                            fix_type: GpsFixType::GPS_FIX_TYPE_NO_FIX,
                            ..Default::default()
                        };
                        push(&mut tlog, m.t_s + 0.01, MavMessage::GPS_RAW_INT(no_fix));
                    }
                    foreign_frames += 1;
                    tlog_push_raw(&mut tlog, m.t_s + 0.02, &ahrs_frame(foreign_frames as u8));
                }
                Sample::Depth(d) => {
                    last_depth_m = d.depth_m;
                    push(
                        &mut tlog,
                        m.t_s,
                        MavMessage::SCALED_PRESSURE(SCALED_PRESSURE_DATA {
                            press_abs: ((101_325.0 + 1025.0 * 9.80665 * (d.depth_m + 2.0)) / 100.0)
                                as f32,
                            ..Default::default()
                        }),
                    )
                }
                _ => {}
            }
        }
        last_truth = Some(truth);
    }
    // Garbage between records, as a truncated write leaves it.
    tlog.extend_from_slice(&[0x12, 0x34, 0xFD, 0x01]);
    let path = std::env::temp_dir().join(format!("sans-{}.tlog", std::process::id()));
    std::fs::write(&path, &tlog).unwrap();
    let mut params = Params::default();
    params.set("SANS_DECL_AUTO", 0.0).unwrap();
    let log = replay::read_log(&path, &params, Default::default()).unwrap();
    assert_eq!(log.kind, "MAVLink telemetry log");
    let out = replay::replay(&log, &params, &[]).unwrap();
    let c = out.last.counters;
    assert!(c.of(Sensor::Imu).accepted > 11_000, "{c:?}");
    assert!(c.of(Sensor::Gps).accepted > 100, "{c:?}");
    let mut errs: Vec<f64> = out.fixes.iter().filter_map(|f| f.err_m).collect();
    errs.sort_by(f64::total_cmp);
    let median = errs[errs.len() / 2];
    eprintln!("tlog: error at fixes median {median:.2} m");
    // Inertial between 1 Hz fixes (no water speed in these messages) with 1–2 m GPS noise.
    assert!(median < 5.0, "median {median} m");
    // Depth from pressure: the sensor's last reading, written 2 m deeper, in sea water.
    let truth = last_truth.unwrap();
    let d = out.last.depth_m - (last_depth_m + 2.0);
    assert!(d.abs() < 0.001, "depth off by {d} m");
    // Heading from the levelled magnetometer (declination 0: the field's north is true north).
    let yaw_err = sans::estimator::angles::wrap_pi(out.last.yaw_rad - truth.vehicle.euler_rad.z);
    assert!(
        yaw_err.abs().to_degrees() < 2.0,
        "yaw error {:.2}°",
        yaw_err.to_degrees()
    );
    // The autopilot's no-fix messages are rejected by the filter, never fused, and its own
    // dialect's messages are not damage: only the garbage at the end is.
    let no_fixes = (fixes_s.len() / 2) as u64;
    assert_eq!(c.of(Sensor::Gps).accepted, fixes_s.len() as u64, "{c:?}");
    assert_eq!(c.of(Sensor::Gps).rejected, no_fixes, "{c:?}");
    assert!(
        out.fixes.iter().all(|f| f.lat_deg != 0.0),
        "no (0°, 0°) among the scored fixes"
    );
    // "… frames: U with sensor data, O other messages, M malformed, …"
    let count = |what: &str| -> u64 {
        let before = log.summary.split(what).next().unwrap();
        before.rsplit(' ').next().unwrap().parse().unwrap()
    };
    assert_eq!(count(" malformed"), 0, "{}", log.summary);
    assert!(
        count(" other messages") >= foreign_frames,
        "{}",
        log.summary
    );
    // GPS withheld from 60 s after the first fix: only the receiver's fixes are withheld, and a
    // no-fix message is no fix to withhold (or to score, 0° 0° being thousands of km off).
    let withheld = replay::replay(
        &log,
        &params,
        &[sans::offline::Outage {
            start_s: 60.0,
            end_s: f64::INFINITY,
        }],
    )
    .unwrap();
    let after: Vec<f64> = fixes_s
        .iter()
        .filter(|t| **t - fixes_s[0] >= 60.0)
        .copied()
        .collect();
    assert_eq!(withheld.gps_withheld, after.len() as u64);
    let worst = withheld
        .fixes
        .iter()
        .filter(|f| f.withheld)
        .filter_map(|f| f.err_m);
    assert!(worst.fold(0.0, f64::max) < 500.0);
}

/// A MAVLink 2 frame of ArduPilot's AHRS (id 163), a message this dialect does not have, with
/// its sender's checksum.
fn ahrs_frame(seq: u8) -> Vec<u8> {
    let mut f = vec![0xFD, 28, 0, 0, seq, 1, 1, 163, 0, 0];
    f.extend_from_slice(&[0u8; 28]);
    let crc = mavlink_core::calculate_crc(&f[1..], 127);
    f.extend_from_slice(&crc.to_le_bytes());
    f
}

fn tlog_push_raw(tlog: &mut Vec<u8>, t_s: f64, frame: &[u8]) {
    tlog.extend_from_slice(&(T0_US + (t_s * 1e6) as u64).to_be_bytes());
    tlog.extend_from_slice(frame);
}

/// An ArduSub's .tlog as QGroundControl writes it: the autopilot's HEARTBEAT, its RAW_IMU (which
/// ArduPilot fills in mG, mrad/s and mgauss, not counts) and a water-speed log's AIRSPEED. The
/// IMU is scaled as ArduPilot's and the log's speed reaches the filter.
#[test]
fn an_ardupilot_tlog_has_its_raw_imu_scaled_and_airspeed_as_water_speed() {
    let spec = sans::sim::find_scenario("auv-survey").unwrap().build();
    let mut sim = sans::sim::Simulation::new(spec, 1);
    let mut tlog = Vec::new();
    let mut push = |t_s: f64, msg: MavMessage| tlog_push(&mut tlog, t_s, &msg);
    push(
        0.0,
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_SUBMARINE,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            ..Default::default()
        }),
    );
    let mut buf = Vec::new();
    let mut last_truth = None;
    let (mut speeds, mut imus, mut fixes) = (0u64, 0u64, 0u64);
    let milli = |v: f64| (v * 1000.0).round() as i16;
    for _ in 0..(80.0 / sim.dt_s()) as usize {
        buf.clear();
        let truth = sim.step(&mut buf);
        let e = truth.vehicle.euler_rad;
        for m in &buf {
            match &m.sample {
                Sample::Imu(s) => {
                    let b = field_body(&e);
                    let a = s.accel_m_s2 / 9.80665;
                    imus += 1;
                    push(
                        m.t_s,
                        MavMessage::RAW_IMU(RAW_IMU_DATA {
                            xacc: milli(a.x),
                            yacc: milli(a.y),
                            zacc: milli(a.z),
                            xgyro: milli(s.gyro_rad_s.x),
                            ygyro: milli(s.gyro_rad_s.y),
                            zgyro: milli(s.gyro_rad_s.z),
                            xmag: milli(b.x),
                            ymag: milli(b.y),
                            zmag: milli(b.z),
                            ..Default::default()
                        }),
                    )
                }
                Sample::WaterSpeed(w) => {
                    speeds += 1;
                    push(
                        m.t_s,
                        MavMessage::AIRSPEED(AIRSPEED_DATA {
                            airspeed: w.speed_m_s as f32,
                            temperature: i16::MAX,
                            raw_press: f32::NAN,
                            id: 0,
                            flags: AirspeedSensorFlags::empty(),
                        }),
                    )
                }
                Sample::Gps(g) => {
                    // The fix, then a navigation unit's repeat of it a second later (same
                    // UTC time): one fix once.
                    fixes += 1;
                    let raw = gps_raw_int(m.t_s, g);
                    push(m.t_s, MavMessage::GPS_RAW_INT(raw.clone()));
                    push(m.t_s + 1.0, MavMessage::GPS_RAW_INT(raw));
                }
                _ => {}
            }
        }
        last_truth = Some(truth);
    }
    let path = std::env::temp_dir().join(format!("sans-ardupilot-{}.tlog", std::process::id()));
    std::fs::write(&path, &tlog).unwrap();
    let mut params = Params::default();
    params.set("SANS_DECL_AUTO", 0.0).unwrap();
    let log = replay::read_log(&path, &params, Default::default()).unwrap();
    let out = replay::replay(&log, &params, &[]).unwrap();
    let c = out.last.counters;
    assert!(
        c.of(Sensor::Imu).accepted as f64 > 0.99 * imus as f64,
        "{c:?}"
    );
    assert!(
        speeds > 300 && c.of(Sensor::WaterSpeed).accepted as f64 > 0.9 * speeds as f64,
        "{c:?}"
    );
    assert!(fixes > 20, "{fixes} fixes");
    assert!(
        log.summary
            .contains(&format!("{fixes} GPS_RAW_INT repeating a fix taken")),
        "{}",
        log.summary
    );
    assert!(c.of(Sensor::Gps).accepted <= fixes, "{c:?}");
    // Read as MPU6000 counts (the default) the heading would not hold: the gyro would be 0.06
    // of the truth and gravity 0.5 g. Here it is the truth's within the compass's 2°.
    let truth = last_truth.unwrap();
    let yaw_err = sans::estimator::angles::wrap_pi(out.last.yaw_rad - truth.vehicle.euler_rad.z);
    assert!(
        yaw_err.abs().to_degrees() < 2.0,
        "yaw error {:.2}°",
        yaw_err.to_degrees()
    );
    let tilt = (out.last.roll_rad - truth.vehicle.euler_rad.x)
        .abs()
        .to_degrees();
    assert!(tilt < 2.0, "roll error {tilt:.2}°");
    std::fs::remove_file(&path).ok();
}
