//! The figures: what each one shows (built from a [`Table`] into a [`Figure`], plain data), and
//! one renderer that draws any [`Figure`] with `plotters` to PNG and to SVG.
//!
//! Text is drawn with a font embedded in the binary (Ubuntu Light from `epaint_default_fonts`,
//! through plotters' `ab_glyph` feature), so that the figures look the same on a headless
//! machine without fontconfig or any system font.

use super::{PlotError, Table};
use crate::estimator::geo::{GeoPoint, LocalFrame};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::{Drawable, PointCollection};
use plotters::prelude::*;
use plotters_backend::{BackendCoord, DrawingErrorKind};
use std::path::{Path, PathBuf};

/// Every figure's size, px: readable at a glance on a laptop screen and in a report.
pub const FIGURE_PX: (u32, u32) = (1200, 800);
/// The track's: taller, for an equal-aspect map.
pub const TRACK_PX: (u32, u32) = (1200, 1000);

/// A gap between fused GPS fixes longer than this (s) is dead reckoning, unless fixes come
/// slower than that anyway (then three of their intervals: see [`dead_reckoning`]).
pub const DR_GAP_S: f64 = 5.0;

const FONT: &str = "sans-serif";
const TITLE_PT: u32 = 30;
const CAPTION_PT: u32 = 22;
const LABEL_PT: u32 = 18;
const AXIS_DESC_PT: u32 = 20;
const MARGIN_PX: u32 = 12;
const X_LABEL_AREA_PX: u32 = 55;
const Y_LABEL_AREA_PX: u32 = 80;

/// The colours (a colour-blind-safe subset of the Tableau palette, and black for the truth).
pub const ESTIMATE: RGBColor = RGBColor(31, 119, 180);
pub const DEAD_RECKONING: RGBColor = RGBColor(214, 39, 40);
pub const TRUTH: RGBColor = RGBColor(0, 0, 0);
pub const FIX_FUSED: RGBColor = RGBColor(44, 160, 44);
pub const FIX_WITHHELD: RGBColor = RGBColor(255, 127, 14);
pub const EAST: RGBColor = RGBColor(148, 103, 189);
/// The raw compass heading: grey, under the filtered line.
pub const RAW: RGBColor = RGBColor(150, 150, 150);

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mark {
    /// A line, px wide.
    Line(u32),
    /// A filled dot of this radius, px.
    Dot(u32),
    /// An open circle of this radius, px.
    Ring(u32),
}

/// One legend entry: lines (each a polyline of its own: a gap, a wrap of 360° or a change of
/// colour breaks it) or dots.
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub color: RGBColor,
    pub mark: Mark,
    pub parts: Vec<Vec<(f64, f64)>>,
}

impl Series {
    /// The number of points drawn.
    pub fn points(&self) -> usize {
        self.parts.iter().map(Vec::len).sum()
    }
}

/// One chart of a figure.
#[derive(Debug, Clone)]
pub struct Panel {
    /// Above the chart, when a figure has several.
    pub caption: Option<String>,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Spans of x shaded behind the series (dead reckoning), with the legend's label.
    pub shaded: Vec<(f64, f64)>,
    pub shaded_label: String,
    /// A metre on the x axis as long as one on the y axis (the track).
    pub equal_aspect: bool,
}

impl Panel {
    fn new(x_label: &str, y_label: &str) -> Panel {
        Panel {
            caption: None,
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            shaded: Vec::new(),
            shaded_label: String::new(),
            equal_aspect: false,
        }
    }

    /// Adds a series if it has a point.
    fn push(&mut self, s: Series) {
        if s.points() > 0 {
            self.series.push(s);
        }
    }
}

/// A figure: a title over one or more panels stacked vertically.
#[derive(Debug, Clone)]
pub struct Figure {
    /// The file name without extension.
    pub name: &'static str,
    pub title: String,
    pub size_px: (u32, u32),
    pub panels: Vec<Panel>,
}

/// The names of the figures, in the order they are built.
pub const FIGURES: [&str; 5] = ["track", "heading", "current", "attitude", "error"];

/// Every figure of the table, or why it is left out (the columns it lacks).
pub fn build_all(t: &Table) -> Vec<(&'static str, Result<Figure, String>)> {
    let ctx = Context::new(t);
    vec![
        ("track", track(t, &ctx)),
        ("heading", heading(t, &ctx)),
        ("current", current(t, &ctx)),
        ("attitude", attitude(t, &ctx)),
        ("error", error(t, &ctx)),
    ]
}

/// What several figures share: the GPS fixes and the dead-reckoning spans.
struct Context {
    /// Fixes logged in the CSV (a replay).
    fixes: Vec<Fix>,
    /// Rows whose `gps_used` is 1.
    fused_rows: Vec<usize>,
    /// Spans of t (s) without a fused fix for longer than the dead-reckoning gap.
    dr_spans: Vec<(f64, f64)>,
    /// The gap that makes dead reckoning, s.
    dr_gap_s: f64,
}

impl Context {
    fn new(t: &Table) -> Context {
        let time = t.t_s();
        let fused_rows: Vec<usize> = t
            .col("gps_used")
            .map(|g| (0..g.len()).filter(|&i| g[i] == 1.0).collect())
            .unwrap_or_default();
        let (dr_spans, dr_gap_s) = if t.col("gps_used").is_some() {
            let fused_t: Vec<f64> = fused_rows.iter().map(|&i| time[i]).collect();
            dead_reckoning(&fused_t, time[time.len() - 1])
        } else {
            (Vec::new(), DR_GAP_S)
        };
        Context {
            fixes: gps_fixes(t),
            fused_rows,
            dr_spans,
            dr_gap_s,
        }
    }

    fn in_dr(&self, t_s: f64) -> bool {
        self.dr_spans.iter().any(|&(a, b)| t_s > a && t_s < b)
    }

    fn dr_label(&self) -> String {
        format!("no GPS fix for > {:.0} s (dead reckoning)", self.dr_gap_s)
    }
}

/// The spans without a fused fix for longer than the gap, and that gap: [`DR_GAP_S`], or three
/// median intervals between fixes if they come slower (a 1 Hz receiver: 5 s; one fix a minute:
/// 3 min). The time after the last fix counts up to `end_s`; the time before the first one is
/// the filter waiting for an origin, not dead reckoning.
pub fn dead_reckoning(fused_t_s: &[f64], end_s: f64) -> (Vec<(f64, f64)>, f64) {
    let mut dt: Vec<f64> = fused_t_s.windows(2).map(|w| w[1] - w[0]).collect();
    dt.sort_by(f64::total_cmp);
    let gap_s = dt
        .get(dt.len() / 2)
        .map_or(DR_GAP_S, |m| DR_GAP_S.max(3.0 * m));
    let mut spans: Vec<(f64, f64)> = fused_t_s
        .windows(2)
        .filter(|w| w[1] - w[0] > gap_s)
        .map(|w| (w[0], w[1]))
        .collect();
    if let Some(&last) = fused_t_s.last() {
        if end_s - last > gap_s {
            spans.push((last, end_s));
        }
    }
    (spans, gap_s)
}

/// A GPS fix of a replay's CSV.
#[derive(Debug, Clone, Copy)]
struct Fix {
    /// The row it is on (the first after it).
    row: usize,
    t_s: f64,
    /// In the filter's frame, m.
    n_m: f64,
    e_m: f64,
    fused: bool,
}

/// The fixes of a replay's `gps_lat_deg`/`gps_lon_deg` in the filter's north/east metres: each
/// one placed from its row's estimate (`pos_*` and `lat_deg`/`lon_deg` are the same point), so
/// that the filter's origin need not be known.
fn gps_fixes(t: &Table) -> Vec<Fix> {
    let Ok([time, glat, glon, lat, lon, n, e]) = t.cols([
        "t_s",
        "gps_lat_deg",
        "gps_lon_deg",
        "lat_deg",
        "lon_deg",
        "pos_n_m",
        "pos_e_m",
    ]) else {
        return Vec::new();
    };
    let used = t.col("gps_used");
    (0..time.len())
        .filter(|&i| {
            [glat[i], glon[i], lat[i], lon[i], n[i], e[i]]
                .iter()
                .all(|v| v.is_finite())
        })
        .filter_map(|i| {
            let here = LocalFrame::new(GeoPoint::new(lat[i], lon[i], 0.0));
            let fix = GeoPoint::new(glat[i], glon[i], 0.0);
            fix.is_valid().then(|| {
                let d = here.to_ned(&fix);
                Fix {
                    row: i,
                    t_s: time[i],
                    n_m: n[i] + d[0],
                    e_m: e[i] + d[1],
                    fused: used.is_some_and(|u| u[i] == 1.0),
                }
            })
        })
        .collect()
}

/// Angles (deg) made continuous: each value the one of its 360° turns nearest the one before,
/// so that a vehicle heading north does not jump between 0 and 360 at every wiggle; then the
/// whole series turned by whole turns to a mean in [0, 360).
pub fn unwrap_deg(y: &[f64]) -> Vec<f64> {
    let mut prev: Option<f64> = None;
    let mut out: Vec<f64> = y
        .iter()
        .map(|&a| match prev {
            Some(p) if a.is_finite() => {
                let v = a + 360.0 * ((p - a) / 360.0).round();
                prev = Some(v);
                v
            }
            _ => {
                if a.is_finite() {
                    prev = Some(a);
                }
                a
            }
        })
        .collect();
    let finite: Vec<f64> = out.iter().copied().filter(|v| v.is_finite()).collect();
    if !finite.is_empty() {
        let mean = finite.iter().sum::<f64>() / finite.len() as f64;
        let turns = 360.0 * (mean / 360.0).floor();
        out.iter_mut().for_each(|v| *v -= turns);
    }
    out
}

/// Each angle of `y` turned by whole turns to the one nearest `reference` on the same row (a
/// truth drawn beside the unwrapped estimate).
fn near_deg(reference: &[f64], y: &[f64]) -> Vec<f64> {
    y.iter()
        .zip(reference)
        .map(|(&a, &r)| {
            if a.is_finite() && r.is_finite() {
                a + 360.0 * ((r - a) / 360.0).round()
            } else {
                a
            }
        })
        .collect()
}

/// An unwrapped heading spanning more than this (°) is drawn wrapped in [0, 360) instead: an
/// hour of tacking would otherwise climb to headings of −600° that no one reads at a glance.
const MAX_UNWRAPPED_SPAN_DEG: f64 = 540.0;

/// Headings as drawn: unwrapped ([`unwrap_deg`]) unless that spans more than
/// [`MAX_UNWRAPPED_SPAN_DEG`], then as they are in [0, 360); and whether they were unwrapped.
fn display_deg(y: &[f64]) -> (Vec<f64>, bool) {
    let u = unwrap_deg(y);
    let finite = u.iter().copied().filter(|v| v.is_finite());
    let (lo, hi) = finite.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    if hi - lo <= MAX_UNWRAPPED_SPAN_DEG {
        (u, true)
    } else {
        (y.to_vec(), false)
    }
}

/// A reference heading drawn beside [`display_deg`]'s: turned to the estimate when that was
/// unwrapped, as it is otherwise.
fn beside_deg(estimate: &[f64], y: &[f64], unwrapped: bool) -> Vec<f64> {
    if unwrapped {
        near_deg(estimate, y)
    } else {
        y.to_vec()
    }
}

/// Points (x[i], y[i]) where both are numbers, split at gaps (NaN).
fn lines(x: &[f64], y: &[f64]) -> Vec<Vec<(f64, f64)>> {
    split_lines(x, y, false)
}

/// [`lines`], also split where an angle in [0, 360) wraps (a jump of over 180°) when `wraps`,
/// so that no line crosses the chart.
fn split_lines(x: &[f64], y: &[f64], wraps: bool) -> Vec<Vec<(f64, f64)>> {
    let mut parts: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    for (&a, &b) in x.iter().zip(y) {
        if !(a.is_finite() && b.is_finite()) {
            if !cur.is_empty() {
                parts.push(std::mem::take(&mut cur));
            }
            continue;
        }
        if wraps && cur.last().is_some_and(|p| (b - p.1).abs() > 180.0) {
            parts.push(std::mem::take(&mut cur));
        }
        cur.push((a, b));
    }
    if !cur.is_empty() {
        parts.push(cur);
    }
    parts
}

fn line(label: &str, color: RGBColor, width: u32, parts: Vec<Vec<(f64, f64)>>) -> Series {
    Series {
        label: label.into(),
        color,
        mark: Mark::Line(width),
        parts,
    }
}

const TIME: &str = "time (s)";

/// The north/east track: the filter's (red where it dead-reckons), the truth, the fixes.
fn track(t: &Table, ctx: &Context) -> Result<Figure, String> {
    let [time, n, e] = t
        .cols(["t_s", "pos_n_m", "pos_e_m"])
        .map_err(|c| format!("no {c} column"))?;
    let mut p = Panel::new("east (m)", "north (m)");
    p.equal_aspect = true;
    if let Ok([tn, te]) = t.cols(["true_pos_n_m", "true_pos_e_m"]) {
        p.push(line("truth", TRUTH, 1, lines(te, tn)));
    }
    // The filter's track in runs of GPS-aided and dead-reckoned rows; a run shares its end
    // point with the next so that the line is unbroken where its colour changes.
    let (mut aided, mut dr) = (Vec::new(), Vec::new());
    let mut cur: Vec<(f64, f64)> = Vec::new();
    let mut cur_dr = false;
    for i in 0..time.len() {
        if !(n[i].is_finite() && e[i].is_finite()) {
            continue;
        }
        let is_dr = ctx.in_dr(time[i]);
        if is_dr != cur_dr && !cur.is_empty() {
            let joint = *cur.last().unwrap_or(&(e[i], n[i]));
            let part = std::mem::replace(&mut cur, vec![joint]);
            if cur_dr { &mut dr } else { &mut aided }.push(part);
        }
        cur_dr = is_dr;
        cur.push((e[i], n[i]));
    }
    if !cur.is_empty() {
        if cur_dr { &mut dr } else { &mut aided }.push(cur);
    }
    // The fixes under the filter's line, so that it shows where they are dense.
    if ctx.fixes.is_empty() {
        // A simulation's CSV has no fixes, only where one was fused: the filter's position then.
        let dots: Vec<(f64, f64)> = ctx
            .fused_rows
            .iter()
            .filter(|&&i| n[i].is_finite() && e[i].is_finite())
            .map(|&i| (e[i], n[i]))
            .collect();
        p.push(Series {
            label: "GPS fix fused here".into(),
            color: FIX_FUSED,
            mark: Mark::Dot(2),
            parts: vec![dots],
        });
    } else {
        for (fused, label, color, mark) in [
            (true, "GPS fix, fused", FIX_FUSED, Mark::Dot(3)),
            (false, "GPS fix, withheld", FIX_WITHHELD, Mark::Ring(4)),
        ] {
            let dots = ctx
                .fixes
                .iter()
                .filter(|f| f.fused == fused)
                .map(|f| (f.e_m, f.n_m))
                .collect();
            p.push(Series {
                label: label.into(),
                color,
                mark,
                parts: vec![dots],
            });
        }
    }
    p.push(line("filter, GPS-aided", ESTIMATE, 2, aided));
    p.push(line(
        &format!("filter, {}", ctx.dr_label()),
        DEAD_RECKONING,
        3,
        dr,
    ));
    Ok(Figure {
        name: "track",
        title: "Track, north against east".into(),
        size_px: TRACK_PX,
        panels: vec![p],
    })
}

/// Course over ground between consecutive fixes (the later one's row, degrees), where they are
/// at most 10 s and at least 5 m apart: closer ones are the receiver's resolution, not a course.
fn courses(fixes: &[Fix]) -> Vec<(usize, f64)> {
    fixes
        .windows(2)
        .filter_map(|w| {
            let (dn, de) = (w[1].n_m - w[0].n_m, w[1].e_m - w[0].e_m);
            let ok = w[1].t_s - w[0].t_s <= 10.0 && dn.hypot(de) >= 5.0;
            ok.then(|| (w[1].row, de.atan2(dn).to_degrees().rem_euclid(360.0)))
        })
        .collect()
}

/// The filter's heading against the references there are: the truth, the GPS course.
fn heading(t: &Table, ctx: &Context) -> Result<Figure, String> {
    let [time, yaw] = t
        .cols(["t_s", "yaw_deg"])
        .map_err(|c| format!("no {c} column"))?;
    let truth = t.col("true_yaw_deg");
    let raw = t.col("compass_deg");
    let course = courses(&ctx.fixes);
    if truth.is_none() && raw.is_none() && course.is_empty() {
        return Err(
            "no reference heading: no compass_deg, no true_yaw_deg, no GPS fixes (gps_lat_deg, \
             gps_lon_deg) to take a course from"
                .into(),
        );
    }
    let (yaw, unwrapped) = display_deg(yaw);
    let mut p = Panel::new(
        TIME,
        if unwrapped {
            "heading (deg from true north, unwrapped)"
        } else {
            "heading (deg from true north)"
        },
    );
    // The fixes first, under the lines.
    let mut course_deg = vec![f64::NAN; time.len()];
    for &(row, deg) in &course {
        course_deg[row] = deg;
    }
    let course_deg = beside_deg(&yaw, &course_deg, unwrapped);
    p.push(Series {
        label: "GPS course over ground (fix to fix)".into(),
        color: FIX_FUSED,
        mark: Mark::Dot(2),
        parts: vec![course
            .iter()
            .map(|&(row, _)| (time[row], course_deg[row]))
            .collect()],
    });
    let wraps = !unwrapped;
    if let Some(raw) = raw {
        // The compass as read (corrected to true north), under the filtered line: its noise
        // and spikes are what the filter smooths.
        let raw = beside_deg(&yaw, raw, unwrapped);
        p.push(line(
            "raw compass (compass_deg)",
            RAW,
            1,
            split_lines(time, &raw, wraps),
        ));
    }
    p.push(line(
        "filtered (yaw_deg)",
        ESTIMATE,
        3,
        split_lines(time, &yaw, wraps),
    ));
    if let Some(ty) = truth {
        let ty = beside_deg(&yaw, ty, unwrapped);
        p.push(line("truth", TRUTH, 1, split_lines(time, &ty, wraps)));
    }
    Ok(Figure {
        name: "heading",
        title: "Heading: raw compass and filtered, against the reference".into(),
        size_px: FIGURE_PX,
        panels: vec![p],
    })
}

/// The current estimate, north and east, against the truth.
fn current(t: &Table, ctx: &Context) -> Result<Figure, String> {
    let [time, cn, ce] = t
        .cols(["t_s", "cur_n_m_s", "cur_e_m_s"])
        .map_err(|c| format!("no {c} column"))?;
    let mut panels = Vec::new();
    for (est, truth, what, color) in [
        (cn, "true_cur_n_m_s", "north", ESTIMATE),
        (ce, "true_cur_e_m_s", "east", EAST),
    ] {
        let mut p = Panel::new(TIME, &format!("current {what} (m/s)"));
        p.caption = Some(format!("Current toward {what}"));
        p.shaded = ctx.dr_spans.clone();
        p.shaded_label = ctx.dr_label();
        p.push(line("estimate", color, 3, lines(time, est)));
        if let Some(tc) = t.col(truth) {
            p.push(line("truth", TRUTH, 1, lines(time, tc)));
        }
        panels.push(p);
    }
    Ok(Figure {
        name: "current",
        title: "Water current estimate".into(),
        size_px: FIGURE_PX,
        panels,
    })
}

/// Roll, pitch and yaw against the truth.
fn attitude(t: &Table, _ctx: &Context) -> Result<Figure, String> {
    let [time, roll, pitch, yaw] = t
        .cols(["t_s", "roll_deg", "pitch_deg", "yaw_deg"])
        .map_err(|c| format!("no {c} column"))?;
    let mut panels = Vec::new();
    for (est, truth, what, wraps) in [
        (roll, "true_roll_deg", "roll", false),
        (pitch, "true_pitch_deg", "pitch", false),
        (yaw, "true_yaw_deg", "yaw", true),
    ] {
        let mut p = Panel::new(
            TIME,
            &format!("{what} (deg{})", if wraps { ", unwrapped" } else { "" }),
        );
        p.caption = Some(what.into());
        let est = if wraps { unwrap_deg(est) } else { est.to_vec() };
        p.push(line("filter", ESTIMATE, 3, lines(time, &est)));
        if let Some(tv) = t.col(truth) {
            let tv = if wraps {
                near_deg(&est, tv)
            } else {
                tv.to_vec()
            };
            p.push(line("truth", TRUTH, 1, lines(time, &tv)));
        }
        panels.push(p);
    }
    let title = if t.col("true_roll_deg").is_some() {
        "Attitude against the truth"
    } else {
        "Attitude (no truth in this CSV)"
    };
    Ok(Figure {
        name: "attitude",
        title: title.into(),
        size_px: (FIGURE_PX.0, 1000),
        panels,
    })
}

/// The horizontal error: against the truth, and at each logged fix.
fn error(t: &Table, ctx: &Context) -> Result<Figure, String> {
    let time = t.t_s();
    let mut p = Panel::new(TIME, "horizontal error (m)");
    p.shaded = ctx.dr_spans.clone();
    p.shaded_label = ctx.dr_label();
    if let Ok([n, e, tn, te]) = t.cols(["pos_n_m", "pos_e_m", "true_pos_n_m", "true_pos_e_m"]) {
        let err: Vec<f64> = (0..time.len())
            .map(|i| (n[i] - tn[i]).hypot(e[i] - te[i]))
            .collect();
        p.push(line("|estimate - truth|", ESTIMATE, 2, lines(time, &err)));
    }
    if let Some(err) = t.col("err_m") {
        let used = t.col("gps_used");
        for (fused, label, color, mark) in [
            (true, "at a fused fix (err_m)", FIX_FUSED, Mark::Dot(3)),
            (
                false,
                "at a withheld fix (err_m)",
                FIX_WITHHELD,
                Mark::Ring(4),
            ),
        ] {
            let dots = (0..time.len())
                .filter(|&i| err[i].is_finite() && used.is_some_and(|u| u[i] == 1.0) == fused)
                .map(|i| (time[i], err[i]))
                .collect();
            p.push(Series {
                label: label.into(),
                color,
                mark,
                parts: vec![dots],
            });
        }
    }
    if p.series.is_empty() {
        return Err(
            "no error to show: no truth (true_pos_n_m, true_pos_e_m) and no err_m column".into(),
        );
    }
    Ok(Figure {
        name: "error",
        title: "Horizontal position error".into(),
        size_px: FIGURE_PX,
        panels: vec![p],
    })
}

/// How lines wider than a pixel are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LineDrawing {
    /// As the backend strokes a polyline: an SVG's, whose joins the viewer draws.
    Polyline,
    /// As a round brush dragged along the 1-px line. plotters' bitmap backend strokes a wide
    /// polyline as one polygon whose corners are the miters of its joins, and the miter of a
    /// sharp reversal (a noisy series, hundreds of samples per pixel column) lies far outside
    /// the line: the spikes that crossed the title and the next panel. A brush never draws
    /// farther from the line than its radius.
    Brush,
}

/// A polyline of a series, drawn by [`LineDrawing`] after [`thin_px`].
struct Stroke {
    points: Vec<(f64, f64)>,
    color: RGBColor,
    width_px: u32,
    drawing: LineDrawing,
}

impl<'a> PointCollection<'a, (f64, f64)> for &'a Stroke {
    type Point = &'a (f64, f64);
    type IntoIter = &'a [(f64, f64)];
    fn point_iter(self) -> Self::IntoIter {
        &self.points
    }
}

impl<DB: DrawingBackend> Drawable<DB> for Stroke {
    fn draw<I: Iterator<Item = BackendCoord>>(
        &self,
        pos: I,
        backend: &mut DB,
        _: (u32, u32),
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        let px = thin_px(pos);
        if self.drawing == LineDrawing::Polyline || self.width_px <= 1 || px.len() < 2 {
            return backend.draw_path(px, &self.color.stroke_width(self.width_px));
        }
        let style = self.color.stroke_width(1);
        for (dx, dy) in brush_px(self.width_px) {
            for w in px.windows(2) {
                backend.draw_line(
                    (w[0].0 + dx, w[0].1 + dy),
                    (w[1].0 + dx, w[1].1 + dy),
                    &style,
                )?;
            }
        }
        Ok(())
    }
}

/// The offsets (px) of a round brush `width_px` across: the pixels whose centres lie within
/// half the width of the brush's centre (a 2×2 or 3×3 square, a rounded one above).
pub fn brush_px(width_px: u32) -> Vec<(i32, i32)> {
    let w = width_px.max(1) as i32;
    let (lo, hi) = (-(w - 1) / 2, w / 2);
    let c = f64::from(lo + hi) / 2.0;
    let r2 = (f64::from(w) / 2.0).powi(2);
    (lo..=hi)
        .flat_map(|dx| (lo..=hi).map(move |dy| (dx, dy)))
        .filter(|&(dx, dy)| (f64::from(dx) - c).powi(2) + (f64::from(dy) - c).powi(2) <= r2)
        .collect()
}

/// A polyline in pixels thinned to what a 1-px line through it draws: each run of consecutive
/// points in one pixel column is kept as its first, lowest, highest and last point, in their
/// order, and repeated pixels are dropped. An hour of samples at 10 Hz then takes at most four
/// points a column, with every spike and the whole envelope still drawn (thinning by a number of
/// points would lose or move them), and an SVG of a long run stays a few hundred kB.
pub fn thin_px(points: impl IntoIterator<Item = (i32, i32)>) -> Vec<(i32, i32)> {
    let mut out: Vec<(i32, i32)> = Vec::new();
    let mut run: Vec<(i32, i32)> = Vec::new();
    let flush = |run: &mut Vec<(i32, i32)>, out: &mut Vec<(i32, i32)>| {
        if run.is_empty() {
            return;
        }
        let lo = (0..run.len()).min_by_key(|&i| run[i].1).unwrap_or(0);
        let hi = (0..run.len()).max_by_key(|&i| run[i].1).unwrap_or(0);
        let mut idx = [0, lo, hi, run.len() - 1];
        idx.sort_unstable();
        for i in idx {
            if out.last() != Some(&run[i]) {
                out.push(run[i]);
            }
        }
        run.clear();
    };
    for p in points {
        if run.last().is_some_and(|q| q.0 != p.0) {
            flush(&mut run, &mut out);
        }
        run.push(p);
    }
    flush(&mut run, &mut out);
    out
}

/// Registers the embedded font once (plotters' `ab_glyph` backend looks fonts up by family).
fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bytes are a known-good TrueType file, so this cannot fail; if it ever did, text
        // would fail to draw and the error would name the figure.
        let _ = plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            epaint_default_fonts::UBUNTU_LIGHT,
        );
    });
}

/// A panel's plotting area in the image: the pixels inside its axes, where its series are drawn
/// (x from the left, y from the top, ends excluded).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlotArea {
    pub x_px: std::ops::Range<i32>,
    pub y_px: std::ops::Range<i32>,
}

impl PlotArea {
    pub fn contains(&self, x_px: i32, y_px: i32) -> bool {
        self.x_px.contains(&x_px) && self.y_px.contains(&y_px)
    }
}

/// What [`write`] wrote.
#[derive(Debug, Clone)]
pub struct Written {
    /// The PNG, then the SVG.
    pub files: Vec<PathBuf>,
    /// Each panel's plotting area, in the order of [`Figure::panels`]: the same in both files,
    /// which are laid out alike (so that a test can tell a series drawn outside its frame).
    pub plot_areas: Vec<PlotArea>,
}

/// Writes `figure` as `<name>.png` and `<name>.svg` in `dir`.
pub fn write(figure: &Figure, dir: &Path) -> Result<Written, PlotError> {
    register_font();
    let png = dir.join(format!("{}.png", figure.name));
    let svg = dir.join(format!("{}.svg", figure.name));
    let fail = |path: &Path, e: &dyn std::fmt::Display| PlotError::Write {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let plot_areas = render(
        BitMapBackend::new(&png, figure.size_px).into_drawing_area(),
        figure,
        LineDrawing::Brush,
    )
    .map_err(|e| fail(&png, &e))?;
    render(
        SVGBackend::new(&svg, figure.size_px).into_drawing_area(),
        figure,
        LineDrawing::Polyline,
    )
    .map_err(|e| fail(&svg, &e))?;
    // The SVG backend writes its file when dropped and swallows the error there: check it.
    let meta = std::fs::metadata(&svg).map_err(|e| fail(&svg, &e))?;
    if meta.len() == 0 {
        return Err(fail(&svg, &"nothing written"));
    }
    Ok(Written {
        files: vec![png, svg],
        plot_areas,
    })
}

/// x and y limits of a panel: its data with 4 % room, and for the track stretched so that a
/// metre is as long on both axes of a plotting area of `area_px`.
fn limits(p: &Panel, area_px: (u32, u32)) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for s in &p.series {
        for &(x, y) in s.parts.iter().flatten() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    for &(a, b) in &p.shaded {
        x0 = x0.min(a);
        x1 = x1.max(b);
    }
    let pad = |lo: f64, hi: f64| {
        if !(lo.is_finite() && hi.is_finite()) || lo > hi {
            (0.0, 1.0)
        } else if hi - lo < 1e-9 {
            // One value (a current held at zero): a unit span around it.
            (lo - 0.5, hi + 0.5)
        } else {
            let r = 0.04 * (hi - lo);
            (lo - r, hi + r)
        }
    };
    let (mut x, mut y) = (pad(x0, x1), pad(y0, y1));
    if p.equal_aspect {
        let (w, h) = (area_px.0.max(1) as f64, area_px.1.max(1) as f64);
        let m_per_px = ((x.1 - x.0) / w).max((y.1 - y.0) / h);
        let (cx, cy) = ((x.0 + x.1) / 2.0, (y.0 + y.1) / 2.0);
        x = (cx - m_per_px * w / 2.0, cx + m_per_px * w / 2.0);
        y = (cy - m_per_px * h / 2.0, cy + m_per_px * h / 2.0);
    }
    (x, y)
}

/// The legend corner with the fewest points under it.
fn legend_corner(p: &Panel, x: (f64, f64), y: (f64, f64)) -> SeriesLabelPosition {
    let corners = [
        (SeriesLabelPosition::UpperRight, true, true),
        (SeriesLabelPosition::UpperLeft, false, true),
        (SeriesLabelPosition::LowerRight, true, false),
        (SeriesLabelPosition::LowerLeft, false, false),
    ];
    let count = |right: bool, upper: bool| {
        let (fx, fy) = ((x.1 - x.0) * 0.4, (y.1 - y.0) * 0.35);
        p.series
            .iter()
            .flat_map(|s| s.parts.iter().flatten())
            .filter(|&&(a, b)| {
                (if right { a > x.1 - fx } else { a < x.0 + fx })
                    && (if upper { b > y.1 - fy } else { b < y.0 + fy })
            })
            .count()
    };
    let mut best = (usize::MAX, SeriesLabelPosition::UpperRight);
    for (pos, right, upper) in corners {
        let c = count(right, upper);
        if c < best.0 {
            best = (c, pos);
        }
    }
    best.1
}

/// A tick label: as many decimals as the value has (to the micro-unit), "350" not "350.0".
fn tick(v: &f64) -> String {
    let r = (v * 1e6).round() / 1e6 + 0.0; // + 0.0 turns −0 into 0
    format!("{r}")
}

/// Draws a figure on any plotters backend, its wide lines as `drawing` says; each panel's
/// plotting area.
fn render<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    fig: &Figure,
    drawing: LineDrawing,
) -> Result<Vec<PlotArea>, DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let mut plot_areas = Vec::with_capacity(fig.panels.len());
    let body = root.titled(&fig.title, (FONT, TITLE_PT).into_font().color(&BLACK))?;
    let areas = body.split_evenly((fig.panels.len().max(1), 1));
    for (area, p) in areas.iter().zip(&fig.panels) {
        plot_areas.push(render_panel(area, p, drawing)?);
    }
    root.present()?;
    Ok(plot_areas)
}

/// The chart of one panel: f64 on both axes.
type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Draws one panel in `area`: its mesh, shaded spans, series and legend; its plotting area.
fn render_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    p: &Panel,
    drawing: LineDrawing,
) -> Result<PlotArea, DrawingAreaErrorKind<DB::ErrorType>> {
    let (w, h) = area.dim_in_pixel();
    let caption_px = if p.caption.is_some() {
        CAPTION_PT + 10
    } else {
        0
    };
    let plot_px = (
        w.saturating_sub(2 * MARGIN_PX + Y_LABEL_AREA_PX),
        h.saturating_sub(2 * MARGIN_PX + X_LABEL_AREA_PX + caption_px),
    );
    let (x, y) = limits(p, plot_px);
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(MARGIN_PX)
        .x_label_area_size(X_LABEL_AREA_PX)
        .y_label_area_size(Y_LABEL_AREA_PX);
    if let Some(c) = &p.caption {
        builder.caption(c, (FONT, CAPTION_PT));
    }
    let mut chart = builder.build_cartesian_2d(x.0..x.1, y.0..y.1)?;
    let (x_px, y_px) = chart.plotting_area().get_pixel_range();
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(&p.x_label)
        .y_desc(&p.y_label)
        .label_style((FONT, LABEL_PT))
        .axis_desc_style((FONT, AXIS_DESC_PT))
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .x_max_light_lines(2)
        .y_max_light_lines(2)
        .light_line_style(RGBColor(238, 238, 238))
        .bold_line_style(RGBColor(205, 205, 205));
    mesh.draw()?;
    for (k, &(a, b)) in p.shaded.iter().enumerate() {
        let style = DEAD_RECKONING.mix(0.12).filled();
        let drawn =
            chart.draw_series(std::iter::once(Rectangle::new([(a, y.0), (b, y.1)], style)))?;
        if k == 0 {
            drawn
                .label(&p.shaded_label)
                .legend(move |(lx, ly)| Rectangle::new([(lx, ly - 6), (lx + 20, ly + 6)], style));
        }
    }
    for s in &p.series {
        draw_series(&mut chart, s, drawing)?;
    }
    chart
        .configure_series_labels()
        .position(legend_corner(p, x, y))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(120, 120, 120))
        .label_font((FONT, LABEL_PT))
        .draw()?;
    Ok(PlotArea { x_px, y_px })
}

/// Draws one series (lines as `drawing` says, or dots or rings) with its legend entry.
fn draw_series<DB: DrawingBackend>(
    chart: &mut Chart<DB>,
    s: &Series,
    drawing: LineDrawing,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let color = s.color;
    match s.mark {
        Mark::Line(width) => {
            let style = color.stroke_width(width);
            for (k, part) in s.parts.iter().enumerate() {
                let drawn = chart.draw_series(std::iter::once(Stroke {
                    points: part.clone(),
                    color,
                    width_px: width,
                    drawing,
                }))?;
                if k == 0 {
                    drawn.label(&s.label).legend(move |(lx, ly)| {
                        PathElement::new(vec![(lx, ly), (lx + 20, ly)], style)
                    });
                }
            }
        }
        Mark::Dot(r) | Mark::Ring(r) => {
            let style = if matches!(s.mark, Mark::Dot(_)) {
                color.filled()
            } else {
                color.stroke_width(2)
            };
            let points = s.parts.iter().flatten().copied();
            chart
                .draw_series(points.map(|pt| Circle::new(pt, r, style)))?
                .label(&s.label)
                .legend(move |(lx, ly)| Circle::new((lx + 10, ly), r + 1, style));
        }
    }
    Ok(())
}
