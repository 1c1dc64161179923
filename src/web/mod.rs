//! The unit's own web page (`sans run --http ADDR:PORT`): one page compiled into the binary,
//! live over server-sent events, parameters editable through the core's PARAM_SET path.
//!
//! ```text
//! core loop --Snapshot (watch, replaced, never awaited)--> web thread --SSE--> browsers
//! browsers --POST /api/param--> web thread --WebWrite (bounded, try_send)--> core loop
//!           <---------------- outcome (oneshot) ----------------------------/
//! ```
//!
//! The server runs on a thread and runtime of its own, so that serving, serializing and
//! reading files never takes the navigation thread's time; the core only replaces the
//! snapshot and polls a queue, neither of which can wait on the web side.

use crate::estimator::geo::LocalFrame;
use crate::estimator::{FilterKind, NavState};
use crate::link::Incoming;
use crate::mavlink::dialect::sans::{MavMessage, MavParamType, MavSeverity, PARAM_SET_DATA};
use crate::measurement::{GpsFix, Sensor};
use crate::params::registry;
use axum::extract::State;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use mavlink_core::MavHeader;
use serde::{Deserialize, Serialize};
use std::convert::Infallible;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{mpsc, oneshot, watch};

/// The page's default address: loopback only, so that nothing beyond the machine sees it
/// unless the user says so.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8750";

/// How often the core publishes a snapshot, s of wall clock (the page's update rate).
pub const PUBLISH_PERIOD_S: f64 = 0.2;

/// The link number a web write carries into the core: no real link has it, so replies meant
/// for it go nowhere (the page gets its outcome through the oneshot instead).
pub const WEB_LINK: usize = usize::MAX;

/// Track points kept for a page that connects late; past this every other one is dropped.
const TRACK_MAX_POINTS: usize = 20_000;

/// A sensor input's counts, as its decoder keeps them (real sensors only).
#[derive(Debug, Clone, Serialize)]
pub struct InputHealth {
    pub name: String,
    pub format: String,
    pub bytes: u64,
    pub used: u64,
    pub unused: u64,
    pub malformed: u64,
}

/// What the core publishes for the page, a few times a second.
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// Seconds since the unit started, wall clock.
    pub wall_s: f64,
    /// Core ticks since the start (the telemetry's own count, for the benchmark).
    pub ticks: u64,
    pub nav: NavState,
    /// The parameter values, in registry order.
    pub params: Vec<f64>,
    /// The last event texts: (number, severity, text).
    pub texts: Vec<(u64, MavSeverity, String)>,
    /// The newest raw GPS fix, with its time on the measurement clock, s.
    pub last_fix: Option<(GpsFix, f64)>,
    pub inputs: Vec<InputHealth>,
    /// Frames the links dropped: outgoing on full queues, received (undecodable or queue full,
    /// a sensor input's chunks on a full queue included).
    pub sent_dropped: u64,
    pub received_dropped: u64,
    /// The parameter file holds every value set (false after a failed save).
    pub params_saved: bool,
    pub simulated: bool,
}

/// A parameter write from the page, for the core to apply as a PARAM_SET.
#[derive(Debug)]
pub struct WebWrite {
    pub name: String,
    pub value: f64,
    pub reply: oneshot::Sender<WriteOutcome>,
}

/// What became of a web write.
#[derive(Debug, Clone, Serialize)]
pub struct WriteOutcome {
    pub name: String,
    /// Applied: the value now in the registry. Refused: `None`, and `error` says why.
    pub value: Option<f64>,
    pub error: Option<String>,
    /// The parameter file holds the value (false: the save failed, said on the log).
    pub saved: bool,
}

/// The core's end of the web side: the queue of writes and the one being applied.
pub struct WebIn {
    rx: mpsc::Receiver<WebWrite>,
    pub pending: Option<(String, oneshot::Sender<WriteOutcome>)>,
    /// Texts said before the pending write was handled: a refusal's error is the one after.
    pub texts_before: u64,
}

impl WebIn {
    /// Answers the pending write, if any, after the core handled it as a PARAM_SET.
    pub fn answer(&mut self, applied: Option<f64>, saved: bool, texts: &[(u64, String)]) {
        let Some((name, reply)) = self.pending.take() else {
            return;
        };
        let error = match applied {
            Some(_) => None,
            None => Some(
                texts
                    .iter()
                    .filter(|(n, _)| *n > self.texts_before)
                    .map(|(_, t)| t.clone())
                    .next()
                    .unwrap_or_else(|| format!("{name}: not changed")),
            ),
        };
        let _ = reply.send(WriteOutcome {
            name,
            value: applied,
            error,
            saved: applied.is_some() && saved,
        });
    }
}

/// The next frame for the core: from a link, or a web write dressed as the PARAM_SET a ground
/// station would send (so it takes exactly the same path: validation, the error text, the
/// filter, the parameter file, the recording). `None` when every link is gone.
pub async fn next_incoming(
    in_rx: &mut mpsc::Receiver<Incoming>,
    web: &mut Option<WebIn>,
    target: (u8, u8),
    texts_said: u64,
) -> Option<Incoming> {
    let Some(w) = web.as_mut() else {
        return in_rx.recv().await;
    };
    tokio::select! {
        biased;
        inc = in_rx.recv() => inc,
        Some(write) = w.rx.recv() => {
            let mut param_id = [0u8; 16];
            for (d, s) in param_id.iter_mut().zip(write.name.bytes()) {
                *d = s;
            }
            w.pending = Some((write.name.clone(), write.reply));
            w.texts_before = texts_said;
            Some(Incoming {
                link: WEB_LINK,
                // A ground station's ids (255, MAV_COMP_ID_MISSIONPLANNER), as QGroundControl
                // would write it.
                header: MavHeader { system_id: 255, component_id: 190, sequence: 0 },
                msg: MavMessage::PARAM_SET(PARAM_SET_DATA {
                    param_value: write.value as f32,
                    target_system: target.0,
                    target_component: target.1,
                    param_id: param_id.into(),
                    param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
                }),
                signed: None,
            })
        }
    }
}

/// What the web side is given at the start.
pub struct WebOptions {
    pub addr: SocketAddr,
    /// When set (MAVLink signing is configured), writes need `Authorization: Bearer <token>`.
    pub write_token: Option<String>,
    pub record: Option<PathBuf>,
    pub out: Option<PathBuf>,
    pub describe: String,
}

/// The core's handle on a running web side: where it publishes.
pub struct WebCore {
    pub snapshot: watch::Sender<Option<Arc<Snapshot>>>,
    pub addr: SocketAddr,
}

/// The write token of a signing key: hex SHA-256 of "sans-http-token:" and the key's 32 bytes.
/// Derived, not the key itself, so that a token seen on the wire (HTTP is plain text) does not
/// give away the key that signs MAVLink.
pub fn write_token(key: &[u8; 32]) -> String {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    h.update(b"sans-http-token:");
    h.update(key);
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// Binds the address now (an error is the caller's to report) and serves on a thread of its
/// own.
pub fn start(opts: WebOptions) -> std::io::Result<(WebCore, WebIn)> {
    let listener = std::net::TcpListener::bind(opts.addr)?;
    listener.set_nonblocking(true)?;
    let addr = listener.local_addr()?;
    let (snap_tx, snap_rx) = watch::channel(None);
    // Few writes are ever in flight: a page that floods is refused (503), never queued
    // without bound.
    let (write_tx, write_rx) = mpsc::channel(16);
    std::thread::Builder::new()
        .name("sans-web".into())
        .spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("the web thread's runtime");
            rt.block_on(serve(listener, opts, snap_rx, write_tx));
        })?;
    Ok((
        WebCore {
            snapshot: snap_tx,
            addr,
        },
        WebIn {
            rx: write_rx,
            pending: None,
            texts_before: 0,
        },
    ))
}

/// A point of the track, local frame (m north, east, down of the origin).
#[derive(Debug, Clone, Copy, Serialize)]
struct TrackPoint {
    t_s: f64,
    n_m: f64,
    e_m: f64,
    depth_m: f64,
    /// No fused fix for longer than the dead-reckoning gap (as `sans plot` marks it).
    dr: bool,
}

#[derive(Debug, Clone, Copy, Serialize)]
struct FixPoint {
    t_s: f64,
    n_m: f64,
    e_m: f64,
}

/// The track since the start, kept by the web thread from the snapshots.
#[derive(Default)]
struct Track {
    points: Vec<TrackPoint>,
    fixes: Vec<FixPoint>,
    /// Bumped when points are thinned: a page then takes the whole track again.
    generation: u64,
    last_fix_t_s: Option<f64>,
}

impl Track {
    fn add(&mut self, s: &Snapshot) {
        let nav = &s.nav;
        if self.points.last().is_some_and(|p| p.t_s >= nav.t_s) {
            return;
        }
        let dr = nav
            .last_gps_t_s
            .is_none_or(|t| nav.t_s - t > crate::plot::figures::DR_GAP_S);
        self.points.push(TrackPoint {
            t_s: nav.t_s,
            n_m: nav.pos_ne_m.x,
            e_m: nav.pos_ne_m.y,
            depth_m: nav.depth_m,
            dr,
        });
        if let (Some((fix, t_s)), Some(origin)) = (s.last_fix, nav.origin) {
            if self.last_fix_t_s != Some(t_s) {
                self.last_fix_t_s = Some(t_s);
                let ned = LocalFrame::new(origin).to_ned(&crate::estimator::geo::GeoPoint::new(
                    fix.lat_deg,
                    fix.lon_deg,
                    fix.alt_m,
                ));
                self.fixes.push(FixPoint {
                    t_s,
                    n_m: ned[0],
                    e_m: ned[1],
                });
            }
        }
        if self.points.len() > TRACK_MAX_POINTS {
            self.points = self.points.iter().step_by(2).copied().collect();
            self.fixes = self.fixes.iter().step_by(2).copied().collect();
            self.generation += 1;
        }
    }
}

#[derive(Clone)]
struct App {
    snap: watch::Receiver<Option<Arc<Snapshot>>>,
    track: Arc<Mutex<Track>>,
    writes: mpsc::Sender<WebWrite>,
    token: Option<String>,
    record: Option<PathBuf>,
    out: Option<PathBuf>,
    describe: Arc<str>,
}

async fn serve(
    listener: std::net::TcpListener,
    opts: WebOptions,
    snap: watch::Receiver<Option<Arc<Snapshot>>>,
    writes: mpsc::Sender<WebWrite>,
) {
    let track = Arc::new(Mutex::new(Track::default()));
    // The track is kept whether or not a page is open, so that one opened later has it all.
    {
        let mut rx = snap.clone();
        let track = track.clone();
        tokio::spawn(async move {
            while rx.changed().await.is_ok() {
                let s = rx.borrow_and_update().clone();
                if let Some(s) = s {
                    track.lock().expect("track lock").add(&s);
                }
            }
        });
    }
    let app = App {
        snap,
        track,
        writes,
        token: opts.write_token,
        record: opts.record,
        out: opts.out,
        describe: opts.describe.into(),
    };
    let router = Router::new()
        .route("/", get(page))
        .route("/register_service", get(register_service))
        .route("/api/events", get(events))
        .route("/api/state", get(state))
        .route("/api/params", get(param_defs))
        .route("/api/param", post(set_param))
        .route("/download/recording", get(download_recording))
        .route("/download/out.csv", get(download_out))
        .with_state(app);
    let listener = match tokio::net::TcpListener::from_std(listener) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("sans: web page not served: {e}");
            return;
        }
    };
    if let Err(e) = axum::serve(listener, router).await {
        eprintln!("sans: web page stopped: {e}");
    }
}

const PAGE_HTML: &str = include_str!("page.html");

/// BlueOS's extension discovery: its helper (core/services/helper/main.py) scans the TCP ports
/// listening on 0.0.0.0 or ::, reads the title of `/`, then takes this JSON as its
/// ServiceMetadata (name, description, icon, company, version, webpage and api are required
/// strings) and lists the page in BlueOS's menu.
async fn register_service() -> Json<serde_json::Value> {
    Json(serde_json::json!({
        "name": "SANS navigation",
        "description": "Navigation unit for small underwater vehicles: track, attitude, water current, sensor health and parameters",
        "icon": "mdi-compass-outline",
        "company": "SANS",
        "version": env!("CARGO_PKG_VERSION"),
        // No public address of the project is known to the binary; BlueOS shows nothing then.
        "webpage": "",
        "api": "",
        "route": "/",
        "new_page": false,
        "works_in_relative_paths": true,
    }))
}

async fn page() -> Html<&'static str> {
    Html(PAGE_HTML)
}

fn severity_name(s: MavSeverity) -> &'static str {
    use MavSeverity::*;
    match s {
        MAV_SEVERITY_EMERGENCY => "emergency",
        MAV_SEVERITY_ALERT => "alert",
        MAV_SEVERITY_CRITICAL => "critical",
        MAV_SEVERITY_ERROR => "error",
        MAV_SEVERITY_WARNING => "warning",
        MAV_SEVERITY_NOTICE => "notice",
        MAV_SEVERITY_INFO => "info",
        MAV_SEVERITY_DEBUG => "debug",
    }
}

/// How much of the track a page has been sent.
#[derive(Clone, Copy)]
struct Sent {
    generation: Option<u64>,
    points: usize,
    fixes: usize,
}

const NOTHING_SENT: Sent = Sent {
    generation: None,
    points: 0,
    fixes: 0,
};

/// The page's data at one instant, with the track points it has not been sent yet.
fn state_json(app: &App, s: &Snapshot, sent: &mut Sent) -> serde_json::Value {
    let nav = &s.nav;
    let (track, fixes, reset) = {
        let t = app.track.lock().expect("track lock");
        let reset = sent.generation != Some(t.generation);
        if reset {
            *sent = Sent {
                generation: Some(t.generation),
                ..NOTHING_SENT
            };
        }
        let track = t.points[sent.points.min(t.points.len())..].to_vec();
        let fixes = t.fixes[sent.fixes.min(t.fixes.len())..].to_vec();
        sent.points = t.points.len();
        sent.fixes = t.fixes.len();
        (track, fixes, reset)
    };
    let unc = nav.uncertainty.as_ref();
    let sensors: Vec<serde_json::Value> = Sensor::ALL
        .iter()
        .map(|&sensor| {
            let c = nav.counters.of(sensor);
            serde_json::json!({
                "name": sensor.name(),
                "live": nav.live[sensor as usize],
                "accepted": c.accepted,
                "rejected": c.rejected,
            })
        })
        .collect();
    serde_json::json!({
        "describe": &*app.describe,
        "simulated": s.simulated,
        "wall_s": s.wall_s,
        "ticks": s.ticks,
        "t_s": nav.t_s,
        "filter": match nav.estimator { FilterKind::Complementary => "complementary", FilterKind::Kalman => "kalman" },
        "aligned": nav.aligned,
        "roll_deg": nav.roll_rad.to_degrees(),
        "pitch_deg": nav.pitch_rad.to_degrees(),
        "yaw_deg": nav.yaw_rad.to_degrees(),
        "compass_heading_deg": nav.compass_heading_rad.map(f64::to_degrees),
        "n_m": nav.pos_ne_m.x,
        "e_m": nav.pos_ne_m.y,
        "depth_m": nav.depth_m,
        "vel_ne_m_s": [nav.vel_ne_m_s.x, nav.vel_ne_m_s.y],
        "current_ne_m_s": [nav.current_ne_m_s.x, nav.current_ne_m_s.y],
        // Covariances, m² and (m/s)², of north/east: the page draws their 1σ ellipses.
        "pos_cov_ne_m2": unc.map(|u| [u.pose[(0, 0)], u.pose[(0, 1)], u.pose[(1, 1)]]),
        "current_cov_ne_m2_s2": unc.map(|u| [u.current_ne[(0, 0)], u.current_ne[(0, 1)], u.current_ne[(1, 1)]]),
        "gps_fixes_used": nav.gps_fixes_used,
        "last_gps_t_s": nav.last_gps_t_s,
        "sensors": sensors,
        "inputs": s.inputs,
        "rejected_total": nav.counters.total_rejected(),
        "sent_dropped": s.sent_dropped,
        "received_dropped": s.received_dropped,
        "texts": s.texts.iter().map(|(n, sev, t)| serde_json::json!({"n": n, "severity": severity_name(*sev), "text": t})).collect::<Vec<_>>(),
        "params": s.params,
        "params_saved": s.params_saved,
        "writes_need_token": app.token.is_some(),
        "downloads": {
            "recording": app.record.is_some(),
            "out": app.out.is_some(),
        },
        "track_reset": reset,
        "track": track,
        "fixes": fixes,
    })
}

/// Server-sent events: the state at the core's publishing rate (a slow page skips states,
/// it never holds the core up: the watch keeps only the newest).
async fn events(
    State(app): State<App>,
) -> Sse<impl futures_util::Stream<Item = Result<Event, Infallible>>> {
    let rx = app.snap.clone();
    let stream = futures_util::stream::unfold(
        (app, rx, NOTHING_SENT, true),
        |(app, mut rx, mut from, first)| async move {
            if !first && rx.changed().await.is_err() {
                return None;
            }
            let s = rx.borrow_and_update().clone();
            let data = match s {
                Some(s) => state_json(&app, &s, &mut from).to_string(),
                None => "null".to_string(),
            };
            Some((Ok(Event::default().data(data)), (app, rx, from, false)))
        },
    );
    Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(10)))
}

/// The state once, whole track included (for scripts and the tests).
async fn state(State(app): State<App>) -> Response {
    let s = app.snap.borrow().clone();
    match s {
        Some(s) => Json(state_json(&app, &s, &mut NOTHING_SENT.clone())).into_response(),
        None => (StatusCode::SERVICE_UNAVAILABLE, "starting").into_response(),
    }
}

async fn param_defs() -> Json<serde_json::Value> {
    Json(serde_json::Value::Array(
        registry()
            .iter()
            .map(|d| {
                serde_json::json!({
                    "name": d.name, "default": d.default, "min": d.min, "max": d.max,
                    "integer": !matches!(d.kind, crate::params::ParamKind::Real),
                    "unit": d.unit, "description": d.description,
                })
            })
            .collect(),
    ))
}

#[derive(Deserialize)]
struct ParamWrite {
    name: String,
    /// A number, or the text typed in the page: what is not a number goes on as NaN, so that
    /// the registry refuses it in its own words ("not a finite number"), as a PARAM_SET's NaN.
    value: serde_json::Value,
}

impl ParamWrite {
    fn value(&self) -> f64 {
        match &self.value {
            serde_json::Value::Number(n) => n.as_f64().unwrap_or(f64::NAN),
            serde_json::Value::String(t) => t.trim().parse().unwrap_or(f64::NAN),
            _ => f64::NAN,
        }
    }
}

fn refuse(code: StatusCode, name: &str, error: String) -> Response {
    (
        code,
        Json(WriteOutcome {
            name: name.to_string(),
            value: None,
            error: Some(error),
            saved: false,
        }),
    )
        .into_response()
}

/// A parameter write: checked for the credential here, applied by the core as a PARAM_SET.
async fn set_param(
    State(app): State<App>,
    headers: HeaderMap,
    Json(w): Json<ParamWrite>,
) -> Response {
    if let Some(token) = &app.token {
        let given = headers
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .map(str::trim);
        if given.is_none_or(|g| !constant_time_eq(g.as_bytes(), token.as_bytes())) {
            return refuse(
                StatusCode::UNAUTHORIZED,
                &w.name,
                "refused: MAVLink signing is on, so a write needs the token derived from the signing key (README, \"The web page\")".into(),
            );
        }
    }
    let (reply, answer) = oneshot::channel();
    let name = w.name.clone();
    if app
        .writes
        .try_send(WebWrite {
            value: w.value(),
            name: w.name,
            reply,
        })
        .is_err()
    {
        return refuse(
            StatusCode::SERVICE_UNAVAILABLE,
            &name,
            "busy: too many writes in flight".into(),
        );
    }
    match tokio::time::timeout(Duration::from_secs(5), answer).await {
        Ok(Ok(outcome)) => {
            let code = if outcome.error.is_some() {
                StatusCode::UNPROCESSABLE_ENTITY
            } else {
                StatusCode::OK
            };
            (code, Json(outcome)).into_response()
        }
        _ => refuse(
            StatusCode::SERVICE_UNAVAILABLE,
            &name,
            "the unit did not answer".into(),
        ),
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

async fn download(path: &Option<PathBuf>, what: &str, mime: &'static str) -> Response {
    let Some(path) = path else {
        return (
            StatusCode::NOT_FOUND,
            format!("no {what}: `sans run` was not given one"),
        )
            .into_response();
    };
    match tokio::fs::read(path).await {
        Ok(bytes) => {
            let name = path
                .file_name()
                .map_or("download".into(), |n| n.to_string_lossy().into_owned());
            (
                [
                    (header::CONTENT_TYPE, mime.to_string()),
                    (
                        header::CONTENT_DISPOSITION,
                        format!("attachment; filename=\"{name}\""),
                    ),
                ],
                bytes,
            )
                .into_response()
        }
        Err(e) => (
            StatusCode::NOT_FOUND,
            format!("{what} {}: {e}", path.display()),
        )
            .into_response(),
    }
}

async fn download_recording(State(app): State<App>) -> Response {
    download(&app.record, "recording", "text/plain; charset=utf-8").await
}

async fn download_out(State(app): State<App>) -> Response {
    download(&app.out, "output CSV", "text/csv; charset=utf-8").await
}

#[cfg(test)]
mod tests {
    use super::*;

    fn snapshot(t_s: f64, last_gps_t_s: Option<f64>) -> Snapshot {
        use crate::estimator::Estimator;
        let mut nav = crate::estimator::ComplementaryFilter::new(Default::default()).state();
        nav.t_s = t_s;
        nav.last_gps_t_s = last_gps_t_s;
        Snapshot {
            wall_s: t_s,
            ticks: 0,
            nav,
            params: Vec::new(),
            texts: Vec::new(),
            last_fix: None,
            inputs: Vec::new(),
            sent_dropped: 0,
            received_dropped: 0,
            params_saved: true,
            simulated: true,
        }
    }

    #[test]
    fn the_track_marks_dead_reckoning_as_sans_plot_does_and_stays_bounded() {
        let mut t = Track::default();
        t.add(&snapshot(1.0, Some(0.5)));
        t.add(&snapshot(1.0, Some(0.5))); // the same instant again: not a new point
        t.add(&snapshot(
            1.0 + crate::plot::figures::DR_GAP_S + 1.0,
            Some(0.5),
        ));
        t.add(&snapshot(20.0, None));
        let dr: Vec<bool> = t.points.iter().map(|p| p.dr).collect();
        assert_eq!(dr, [false, true, true]);
        for i in 0..TRACK_MAX_POINTS as u32 {
            t.add(&snapshot(21.0 + f64::from(i), Some(0.0)));
        }
        assert!(t.points.len() <= TRACK_MAX_POINTS && t.points.len() > TRACK_MAX_POINTS / 2);
        assert_eq!(
            t.generation, 1,
            "a page is told to take the thinned track whole"
        );
    }

    #[test]
    fn the_write_token_is_the_documented_hash() {
        // Same as: (printf 'sans-http-token:'; printf '11%.0s' $(seq 32) | xxd -r -p) | sha256sum
        assert_eq!(
            write_token(&[0x11; 32]),
            "d310e9b9c10ba87fd2a5768e66948dd2cf5705295207a9fdca82b41b14b39049"
        );
    }
}
