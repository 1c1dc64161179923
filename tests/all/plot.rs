//! `sans plot`: the figures of a simulation's and a replay's CSV, as a user runs it.

use super::common::{sans, text};
use sans::plot::figures::{self, DEAD_RECKONING, ESTIMATE, FIX_FUSED, FIX_WITHHELD, TRUTH};
use sans::plot::Table;
use std::path::{Path, PathBuf};

use std::sync::OnceLock;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir()
        .join(format!("sans-plot-{}", std::process::id()))
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A CSV and the figures drawn from it, made once for the tests that look at them.
struct Plotted {
    csv: PathBuf,
    out: PathBuf,
    /// `sans plot`'s standard output: the files written.
    listed: Vec<PathBuf>,
    stderr: String,
}

fn plot_into(csv: &Path, out: &Path) -> Plotted {
    let started = std::time::Instant::now();
    let o = sans(&["plot", s(csv), "--out", s(out)]);
    eprintln!(
        "sans plot {}: {:.2} s",
        csv.display(),
        started.elapsed().as_secs_f64()
    );
    assert!(o.status.success(), "sans plot failed: {}", text(&o.stderr));
    Plotted {
        csv: csv.into(),
        out: out.into(),
        listed: text(&o.stdout).lines().map(PathBuf::from).collect(),
        stderr: text(&o.stderr),
    }
}

/// `sans sim auv-survey --duration 600`, plotted: dives (GPS lost) between surfacings.
fn survey() -> &'static Plotted {
    static P: OnceLock<Plotted> = OnceLock::new();
    P.get_or_init(|| {
        let dir = tmp("survey");
        let csv = dir.join("run.csv");
        let o = sans(&["sim", "auv-survey", "--duration", "600", "--out", s(&csv)]);
        assert!(o.status.success(), "{}", text(&o.stderr));
        plot_into(&csv, &dir.join("figs"))
    })
}

/// The real sailing log replayed with GPS withheld for 5 minutes: fixes, no truth.
fn sailing() -> &'static Plotted {
    static P: OnceLock<Plotted> = OnceLock::new();
    P.get_or_init(|| {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let log = crate::common::data_file(crate::common::SAILING_LOG);
        let config = root.join("configs/sailing-log.toml");
        let dir = tmp("sailing");
        let csv = dir.join("replay.csv");
        let o = sans(&[
            "replay",
            s(&log),
            "--config",
            s(&config),
            "--gps-outage",
            "600:900",
            "--out",
            s(&csv),
        ]);
        assert!(o.status.success(), "{}", text(&o.stderr));
        plot_into(&csv, &dir.join("figs"))
    })
}

/// A column of a CSV by header name; empty cells are NaN.
fn column(csv: &Path, name: &str) -> Vec<f64> {
    let body = std::fs::read_to_string(csv).unwrap();
    let mut lines = body.lines();
    let j = lines
        .next()
        .unwrap()
        .split(',')
        .position(|c| c == name)
        .unwrap_or_else(|| panic!("no column {name}"));
    lines
        .map(|l| l.split(',').nth(j).unwrap().parse().unwrap_or(f64::NAN))
        .collect()
}

/// A decoded PNG: width, height, RGB pixels.
struct Image {
    width: u32,
    height: u32,
    rgb: Vec<[u8; 3]>,
}

fn decode(path: &Path) -> Image {
    let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().expect("a PNG header");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("a PNG frame");
    let channels = info.color_type.samples();
    assert_eq!(info.bit_depth, png::BitDepth::Eight, "{}", path.display());
    let rgb = buf[..info.buffer_size()]
        .chunks(channels)
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    Image {
        width: info.width,
        height: info.height,
        rgb,
    }
}

impl Image {
    fn distinct_colours(&self) -> usize {
        let mut c: Vec<[u8; 3]> = self.rgb.clone();
        c.sort_unstable();
        c.dedup();
        c.len()
    }
    /// The fraction of pixels that are not the white background.
    fn ink(&self) -> f64 {
        self.rgb.iter().filter(|p| **p != [255, 255, 255]).count() as f64 / self.rgb.len() as f64
    }
    /// Pixels of exactly this colour.
    fn count(&self, c: plotters::style::RGBColor) -> usize {
        self.rgb.iter().filter(|p| **p == [c.0, c.1, c.2]).count()
    }
}

/// Draws every figure of `csv` into `out` through the library (the code `sans plot` runs), which
/// tells where each panel's plotting area is, and checks that no series strays outside its
/// frame: every pixel of a series' colour lies in the plotting area of a panel that draws that
/// colour. Greys are not checked: text is anti-aliased into every grey and black, so the truth
/// (black) and the raw compass (grey) cannot be told from the labels by colour.
fn assert_drawn_inside_the_frames(csv: &Path, out: &Path) {
    let table = Table::read(csv).unwrap();
    std::fs::create_dir_all(out).unwrap();
    let mut strays = Vec::new();
    for (name, built) in figures::build_all(&table) {
        let Ok(fig) = built else { continue };
        let written = figures::write(&fig, out).unwrap();
        assert_eq!(written.plot_areas.len(), fig.panels.len(), "{name}");
        let img = decode(&written.files[0]);
        let mut colours: Vec<[u8; 3]> = fig
            .panels
            .iter()
            .flat_map(|p| &p.series)
            .map(|s| [s.color.0, s.color.1, s.color.2])
            .filter(|c| !(c[0] == c[1] && c[1] == c[2]))
            .collect();
        colours.sort_unstable();
        colours.dedup();
        for c in colours {
            let areas: Vec<_> = fig
                .panels
                .iter()
                .zip(&written.plot_areas)
                .filter(|(p, _)| {
                    p.series
                        .iter()
                        .any(|s| [s.color.0, s.color.1, s.color.2] == c)
                })
                .map(|(_, a)| a)
                .collect();
            let (mut inside, mut outside) = (0, Vec::new());
            for (i, px) in img.rgb.iter().enumerate() {
                if *px != c {
                    continue;
                }
                let (x, y) = ((i as u32 % img.width) as i32, (i as u32 / img.width) as i32);
                if areas.iter().any(|a| a.contains(x, y)) {
                    inside += 1;
                } else {
                    outside.push((x, y));
                }
            }
            eprintln!(
                "{name}.png {c:?}: {inside} px inside, {} outside {areas:?}",
                outside.len()
            );
            // Not a vacuous check: the series is there.
            assert!(inside > 100, "{name}.png: {inside} px of {c:?} drawn");
            if !outside.is_empty() {
                let first: Vec<_> = outside.iter().take(5).collect();
                strays.push(format!(
                    "{name}.png: {} px of {c:?} outside its panels, first at {first:?}",
                    outside.len()
                ));
            }
        }
    }
    assert!(
        strays.is_empty(),
        "series drawn outside their frames:\n{}",
        strays.join("\n")
    );
}

fn count(svg: &str, tag: &str) -> usize {
    svg.matches(&format!("<{tag} ")).count() + svg.matches(&format!("<{tag}>")).count()
}

/// Each PNG of `p` decodes at its size and is drawn on, not blank; each SVG is a whole
/// document with the figure's axis labels.
fn check_files(p: &Plotted, expected: &[(&str, (u32, u32), &[&str])]) {
    let want: Vec<PathBuf> = expected
        .iter()
        .flat_map(|(n, _, _)| ["png", "svg"].map(|e| p.out.join(format!("{n}.{e}"))))
        .collect();
    assert_eq!(p.listed, want, "the files listed; stderr: {}", p.stderr);
    for (name, (w, h), labels) in expected {
        let png = p.out.join(format!("{name}.png"));
        let img = decode(&png);
        assert_eq!((img.width, img.height), (*w, *h), "{name}.png size");
        let (colours, ink) = (img.distinct_colours(), img.ink());
        eprintln!(
            "{name}.png: {} kB, {colours} colours, {:.1} % ink",
            std::fs::metadata(&png).unwrap().len() / 1024,
            100.0 * ink
        );
        assert!(colours >= 5, "{name}.png has {colours} colours");
        assert!((0.01..0.6).contains(&ink), "{name}.png ink {ink}");
        let svg = std::fs::read_to_string(p.out.join(format!("{name}.svg"))).unwrap();
        assert!(svg.trim_start().starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(svg.contains(&format!("width=\"{w}\"")), "{name}.svg width");
        assert_eq!(count(&svg, "svg"), 1, "{name}.svg");
        for label in *labels {
            assert!(svg.contains(label), "{name}.svg lacks the label {label:?}");
        }
        // The axes, the series and the legend's samples: polylines, however few series.
        assert!(count(&svg, "polyline") >= 2, "{name}.svg polylines");
    }
}

#[test]
fn a_survey_is_drawn_as_five_figures_with_its_dives_marked() {
    let p = survey();
    check_files(
        p,
        &[
            (
                "track",
                figures::TRACK_PX,
                &["east (m)", "north (m)", "truth"],
            ),
            (
                "heading",
                figures::FIGURE_PX,
                &["time (s)", "heading (deg from true north, unwrapped)"],
            ),
            (
                "current",
                figures::FIGURE_PX,
                &["current north (m/s)", "current east (m/s)"],
            ),
            (
                "attitude",
                (1200, 1000),
                &["roll (deg)", "pitch (deg)", "yaw (deg, unwrapped)"],
            ),
            (
                "error",
                figures::FIGURE_PX,
                &["horizontal error (m)", "|estimate - truth|"],
            ),
        ],
    );
    // One dot per fused fix and one in the legend.
    let used = column(&p.csv, "gps_used");
    let fused = used.iter().filter(|&&u| u == 1.0).count();
    let track = std::fs::read_to_string(p.out.join("track.svg")).unwrap();
    assert!(fused > 100, "{fused} fixes fused in 600 s");
    assert_eq!(count(&track, "circle"), fused + 1);
    // The dives are dead reckoning: red in the track, shaded in the error figure.
    let img = decode(&p.out.join("track.png"));
    let (blue, red, black, green) = (
        img.count(ESTIMATE),
        img.count(DEAD_RECKONING),
        img.count(TRUTH),
        img.count(FIX_FUSED),
    );
    eprintln!("track.png: {blue} estimate, {red} dead-reckoning, {black} black, {green} fix px");
    assert!(
        blue > 1000 && red > 1000 && green > 300,
        "{blue} {red} {green}"
    );
    assert!(
        track.contains("no GPS fix for &gt; 5 s (dead reckoning)")
            || track.contains("no GPS fix for > 5 s (dead reckoning)")
    );
    let error = std::fs::read_to_string(p.out.join("error.svg")).unwrap();
    let dives = figures::dead_reckoning(
        &column(&p.csv, "t_s")
            .iter()
            .zip(&used)
            .filter(|(_, &u)| u == 1.0)
            .map(|(t, _)| *t)
            .collect::<Vec<_>>(),
        600.0,
    )
    .0
    .len();
    assert!(dives >= 2, "{dives} dives in 600 s");
    // A shaded rectangle per dive and one in the legend, over the frame and background.
    assert!(
        count(&error, "rect") > dives,
        "{} rects",
        count(&error, "rect")
    );
    assert!(p.stderr.contains("5 figures (10 files)"), "{}", p.stderr);
}

/// An hour of survey (the issue's `sans sim auv-survey`, its default hour): tens of thousands of
/// points per line, thinned to the pixels, with sharp reversals that a thick line's miter joins
/// once drew as spikes out of the frame and across the next panel.
#[test]
fn an_hours_survey_is_drawn_inside_its_frames() {
    let dir = tmp("hour");
    let csv = dir.join("full.csv");
    let o = sans(&["sim", "auv-survey", "--duration", "3600", "--out", s(&csv)]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_drawn_inside_the_frames(&csv, &dir.join("figs"));
}

#[test]
fn a_replay_of_the_sailing_log_is_drawn_inside_its_frames() {
    assert_drawn_inside_the_frames(&sailing().csv, &tmp("sailing-frames"));
}

#[test]
fn a_replay_of_the_sailing_log_shows_its_fixes_used_and_withheld() {
    let p = sailing();
    check_files(
        p,
        &[
            (
                "track",
                figures::TRACK_PX,
                &["east (m)", "north (m)", "GPS fix, withheld"],
            ),
            (
                "heading",
                figures::FIGURE_PX,
                // An hour of tacking: drawn in [0, 360), not unwrapped to -600 degrees.
                &[
                    "GPS course over ground (fix to fix)",
                    "\nheading (deg from true north)\n</text>",
                ],
            ),
            ("current", figures::FIGURE_PX, &["current north (m/s)"]),
            (
                "attitude",
                (1200, 1000),
                &["Attitude (no truth in this CSV)"],
            ),
            ("error", figures::FIGURE_PX, &["at a withheld fix (err_m)"]),
        ],
    );
    let lat = column(&p.csv, "gps_lat_deg");
    let used = column(&p.csv, "gps_used");
    let fixes = lat.iter().filter(|v| v.is_finite()).count();
    let t = column(&p.csv, "t_s");
    let fix_t: Vec<f64> = (0..t.len())
        .filter(|&i| lat[i].is_finite())
        .map(|i| t[i])
        .collect();
    let withheld_t: Vec<f64> = (0..t.len())
        .filter(|&i| lat[i].is_finite() && used[i] != 1.0)
        .map(|i| t[i] - fix_t[0])
        .collect();
    // 5 minutes withheld; the log has a fix on about three seconds in four.
    let withheld = withheld_t.len();
    assert!((200..=301).contains(&withheld), "{withheld} fixes withheld");
    assert!(
        withheld_t.iter().all(|&dt| (599.0..=901.0).contains(&dt)),
        "a fix withheld outside 600..900 s"
    );
    let track = std::fs::read_to_string(p.out.join("track.svg")).unwrap();
    assert_eq!(
        count(&track, "circle"),
        fixes + 2,
        "a dot per fix, two in the legend"
    );
    let img = decode(&p.out.join("track.png"));
    assert!(img.count(FIX_WITHHELD) > 200 && img.count(DEAD_RECKONING) > 200);
    // No truth: no black line of it in the track (black is text and the frame only).
    assert!(!track.contains(">truth<"), "a truth legend without truth");
    let error = std::fs::read_to_string(p.out.join("error.svg")).unwrap();
    let err_m = column(&p.csv, "err_m")
        .iter()
        .filter(|v| v.is_finite())
        .count();
    assert_eq!(count(&error, "circle"), err_m + 2);
}

#[test]
fn figures_whose_columns_are_absent_are_skipped_with_a_note() {
    let dir = tmp("partial");
    let csv = dir.join("attitude-only.csv");
    let mut body = String::from("t_s,roll_deg,pitch_deg,yaw_deg,gps_used\n");
    for i in 0..300 {
        let t = i as f64 * 0.1;
        body += &format!(
            "{t},{},{},{},0\n",
            5.0 * (t / 3.0).sin(),
            2.0 * (t / 5.0).cos(),
            (t * 20.0) % 360.0
        );
    }
    std::fs::write(&csv, body).unwrap();
    let out = dir.join("figs");
    let p = plot_into(&csv, &out);
    assert_eq!(
        p.listed,
        [out.join("attitude.png"), out.join("attitude.svg")]
    );
    for note in [
        "track skipped: no pos_n_m column",
        "heading skipped: no reference heading",
        "current skipped: no cur_n_m_s column",
        "error skipped: no error to show",
    ] {
        assert!(p.stderr.contains(note), "missing {note:?} in {}", p.stderr);
    }
    let mut files: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    files.sort();
    assert_eq!(files, ["attitude.png", "attitude.svg"]);
    // Columns whose every cell is empty (a replay's truth) count as absent too.
    let csv = dir.join("empty-truth.csv");
    std::fs::write(&csv, "t_s,yaw_deg,true_yaw_deg\n0,10,\n0.1,11,\n").unwrap();
    let p = plot_into(&csv, &dir.join("figs2"));
    assert!(p.listed.is_empty(), "{:?}", p.listed);
    assert!(
        p.stderr.contains("heading skipped: no reference heading"),
        "{}",
        p.stderr
    );
    assert!(
        p.stderr.contains("attitude skipped: no roll_deg column"),
        "{}",
        p.stderr
    );
}

#[test]
fn bad_input_is_refused_naming_the_file_line_and_column() {
    let dir = tmp("bad");
    let out = dir.join("figs");
    let refused = |name: &str, body: Option<&str>| -> String {
        let csv = dir.join(name);
        if let Some(b) = body {
            std::fs::write(&csv, b).unwrap();
        }
        let o = sans(&["plot", s(&csv), "--out", s(&out)]);
        assert_eq!(o.status.code(), Some(2), "{name}: {}", text(&o.stderr));
        assert!(o.stdout.is_empty());
        let e = text(&o.stderr);
        assert_eq!(e.lines().count(), 1, "{e}");
        assert!(e.starts_with("sans: error: ") && e.contains(s(&csv)), "{e}");
        e
    };
    let e = refused("missing.csv", None);
    assert!(
        e.contains("cannot read") && e.contains("No such file"),
        "{e}"
    );
    let e = refused("empty.csv", Some(""));
    assert!(e.contains("no header row"), "{e}");
    let e = refused("no-time.csv", Some("time,yaw_deg\n0,1\n"));
    assert!(
        e.contains("no t_s column (its header: time,yaw_deg)"),
        "{e}"
    );
    let e = refused("header-only.csv", Some("t_s,yaw_deg\n"));
    assert!(e.contains("no data rows"), "{e}");
    let e = refused("word.csv", Some("t_s,yaw_deg\n0,1\n0.1,abc\n"));
    assert!(
        e.contains("line 3, column 'yaw_deg': 'abc' is not a number"),
        "{e}"
    );
    let e = refused("inf.csv", Some("t_s,yaw_deg\n0,inf\n"));
    assert!(
        e.contains("line 2, column 'yaw_deg': 'inf' is not a number"),
        "{e}"
    );
    let e = refused("no-t.csv", Some("t_s,yaw_deg\n0,1\n,2\n"));
    assert!(e.contains("line 3, column 't_s': empty"), "{e}");
    let e = refused("ragged.csv", Some("t_s,yaw_deg\n0,1\n0.1,2,3\n"));
    assert!(e.contains("line 3: 3 fields where the header has 2"), "{e}");
    // Nothing was drawn from any of them.
    assert!(!out.exists() || std::fs::read_dir(&out).unwrap().next().is_none());
}

#[test]
fn dead_reckoning_is_a_gap_between_fused_fixes() {
    // 1 Hz fixes with a 17 s gap, and 9 s without a fix at the end.
    let t = [0.0, 1.0, 2.0, 3.0, 20.0, 21.0];
    let (spans, gap_s) = figures::dead_reckoning(&t, 30.0);
    assert_eq!(gap_s, 5.0);
    assert_eq!(spans, [(3.0, 20.0), (21.0, 30.0)]);
    // A fix a minute is not dead reckoning between fixes: three intervals are.
    let t: Vec<f64> = (0..10).map(|i| 60.0 * i as f64).collect();
    let (spans, gap_s) = figures::dead_reckoning(&t, 560.0);
    assert_eq!((spans.len(), gap_s), (0, 180.0));
}

#[test]
fn a_long_line_is_thinned_to_its_pixel_columns_with_its_spikes_kept() {
    // 100 000 samples over 1000 columns: a sine of 40 px, noise of ±3 px, one spike.
    let mut p: Vec<(i32, i32)> = (0..100_000)
        .map(|i| {
            let wave = 40.0 * (i as f64 / 5000.0).sin();
            (i / 100, 300 + wave as i32 + (i * 7919 % 7) - 3)
        })
        .collect();
    p[54_321].1 = 20;
    let d = figures::thin_px(p.clone());
    assert!(d.len() <= 4000, "{} points", d.len());
    assert!(d.len() >= 2000, "{} points", d.len());
    assert!(d.contains(&(543, 20)), "the spike was lost");
    assert_eq!((d[0], d[d.len() - 1]), (p[0], p[p.len() - 1]));
    assert!(d.windows(2).all(|w| w[0] != w[1]), "a repeated pixel");
    assert!(d.windows(2).all(|w| w[0].0 <= w[1].0), "out of order");
    // The envelope: each column's lowest and highest pixel, as drawn by every sample.
    for col in [0, 321, 999] {
        let ys = |v: &[(i32, i32)]| -> (i32, i32) {
            let c = v.iter().filter(|q| q.0 == col).map(|q| q.1);
            (c.clone().min().unwrap(), c.max().unwrap())
        };
        assert_eq!(ys(&d), ys(&p), "column {col}");
    }
    // A path (the track) that lingers in one pixel and comes back is kept in its order.
    let path = [(5, 5), (5, 5), (6, 5), (6, 9), (6, 5), (5, 5), (5, 6)];
    assert_eq!(
        figures::thin_px(path),
        [(5, 5), (6, 5), (6, 9), (6, 5), (5, 5), (5, 6)]
    );
}

#[test]
fn a_wide_line_is_a_round_brush_of_its_width() {
    assert_eq!(figures::brush_px(1), [(0, 0)]);
    assert_eq!(figures::brush_px(2).len(), 4);
    assert_eq!(figures::brush_px(3).len(), 9);
    let b = figures::brush_px(4);
    // 4×4 less its corners: never farther than 2 px from the line.
    assert_eq!(b.len(), 12);
    assert!(b.iter().all(|&(x, y)| x.abs() <= 2 && y.abs() <= 2));
}
