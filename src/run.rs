//! `sans run`, the main job: the real-time loop around the pure parts (the filter, the replay's
//! [`Runner`], the MAVLink [`Component`]). It owns what they do not: the clock, the parameter
//! layers and the parameter file, the recording and `--out`, signing's timestamps, the web page
//! and the log. One core task owns the simulation or the real inputs' runner, the filter and
//! the component; links and inputs are tasks of their own that it talks to through bounded
//! queues, so a slow or absent peer never stalls the filter.
//!
//! ```text
//! sim (real time × speedup) --Measurement--> filter --NavState--> component.tick --> every link
//! links --Incoming--> component.handle --> replies, effects (params -> filter, param file)
//! ```

use crate::config::Config;
use crate::estimator::{Estimator, FilterConfig, NavFilter, NavState, Rejection};
use crate::inputs::{InputStats, Source};
use crate::link::{self, Chunk, Link, LinkSpec, Sink};
use crate::mavlink::component::{Component, Dest, Effect, Identity};
use crate::mavlink::dialect::sans::{MavMessage, MavSeverity};
use crate::mavlink::frame::encode;
use crate::mavlink::signing::{self, Signer, Verdict};
use crate::measurement::{Measurement, Sample, Sensor};
use crate::offline::{prepare, RunRequest};
use crate::param_file::{self, Loaded, ParamFile, Saved};
use crate::params::Params;
use crate::replay::record::Recorder;
use crate::replay::{Event, Runner};
use std::path::PathBuf;
use std::sync::atomic::Ordering::Relaxed;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// Everything `sans run` was asked.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub scenario: String,
    pub seed: u64,
    /// Simulated seconds per wall-clock second.
    pub speedup: f64,
    /// `--set NAME=VALUE`, checked: applied over the config and over the values saved in the
    /// parameter file (at the start, and whenever the layers are applied again: a reset or a
    /// load of the file), never saved themselves. With the simulation, `SIM_…` values shape
    /// the simulated sensors.
    pub sets: Vec<(String, f64)>,
    /// Stop after this many simulated seconds; `None`: run until Ctrl-C.
    pub duration_s: Option<f64>,
    pub links: Vec<LinkSpec>,
    pub identity: Identity,
    pub config: Option<PathBuf>,
    pub param_file: PathBuf,
    /// Record every input to this file (real sensors only).
    pub record: Option<PathBuf>,
    /// Write the output rows here when the run stops (real sensors only).
    pub out: Option<PathBuf>,
    /// The web page: where to serve it, and whether the user asked for that address (then a
    /// failure to bind stops the start; the default's only warns).
    pub http: Option<(std::net::SocketAddr, bool)>,
}

#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(transparent)]
    Run(#[from] crate::offline::RunError),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error(transparent)]
    Link(#[from] link::LinkError),
    #[error("cannot start the runtime: {0}")]
    Runtime(std::io::Error),
    #[error("{0}")]
    Input(String),
    #[error("{0}")]
    Signing(String),
    #[error("--http {0}: {1}")]
    Http(std::net::SocketAddr, std::io::Error),
    #[error("--record and --out need real sensors: declare [[input]] tables in the --config file")]
    NoInputs,
}

/// The core loop's period: 100 Hz, the IMU's rate.
const TICK: Duration = Duration::from_millis(10);

/// Runs until the duration is over or Ctrl-C; saves the parameters on the way out.
pub fn run(opts: RunOptions) -> Result<(), StartError> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(StartError::Runtime)?;
    rt.block_on(run_async(opts))
}

/// What produces the measurements: the built-in simulation, or real sensors.
enum Core {
    Sim {
        prepared: Box<crate::offline::Prepared>,
        filter: NavFilter,
        sim_t_s: f64,
        buf: Vec<Measurement>,
    },
    Real(Box<RealSensors>),
}

/// Real inputs: their decoders (inside the runner), the last time each sensor delivered, the
/// recording.
struct RealSensors {
    runner: Runner,
    recorder: Option<Recorder<std::io::BufWriter<std::fs::File>>>,
    record_path: Option<PathBuf>,
    /// Arrival (s since start) of the newest measurement of each sensor.
    last_arrival_s: [Option<f64>; 5],
    /// Counts already shown in the log, to print only what changed.
    shown: Vec<InputStats>,
    shown_rejected: u64,
    frozen: Vec<bool>,
    /// The output rows, written as they come.
    csv: Option<crate::offline::CsvRows<std::io::BufWriter<std::fs::File>>>,
}

impl RealSensors {
    fn record(&mut self, e: &Event) {
        if let Some(r) = self.recorder.as_mut() {
            if let Err(err) = r.event(e) {
                eprintln!(
                    "sans: recording stopped ({err}); {} is kept up to here",
                    self.record_path
                        .as_ref()
                        .map_or(String::new(), |p| p.display().to_string())
                );
                self.recorder = None;
            }
        }
    }
}

impl RealSensors {
    /// Bytes input `input` received at `t_s` (s since the start): recorded, decoded, fed to the
    /// filter; the sensors heard and the raw fixes noted.
    fn take_bytes(
        &mut self,
        component: &mut Component,
        t_s: f64,
        input: usize,
        bytes: Vec<u8>,
        datagram: bool,
    ) {
        let e = Event::Bytes {
            t_s,
            input,
            bytes,
            datagram,
        };
        self.record(&e);
        if let Event::Bytes { bytes, .. } = e {
            for m in self.runner.bytes(t_s, input, &bytes, datagram) {
                self.last_arrival_s[m.sample.sensor() as usize] = Some(t_s);
                if let Sample::Gps(fix) = &m.sample {
                    component.note_gps(*fix, m.t_s, (t_s * 1e6) as u64);
                }
            }
        }
    }

    /// Writes the rows made since the last call to --out.
    fn write_rows(&mut self) -> std::io::Result<()> {
        let rows = self.runner.take_rows();
        match self.csv.as_mut() {
            Some(c) => c.write(&rows),
            None => Ok(()),
        }
    }
}

impl Core {
    fn state(&self) -> NavState {
        match self {
            Core::Sim { filter, .. } => filter.state(),
            Core::Real(r) => r.runner.state(),
        }
    }
}

async fn run_async(opts: RunOptions) -> Result<(), StartError> {
    let config = match &opts.config {
        Some(path) => Config::load(path)?,
        None => Config::default(),
    };
    let real = !config.inputs.is_empty();
    if !real && (opts.record.is_some() || opts.out.is_some()) {
        return Err(StartError::NoInputs);
    }
    // The parameters the saved file is applied over: the scenario's (registry defaults, the
    // experiment's values) with the simulation, the registry's with real sensors; then the
    // config file and --set (which is applied over the saved file too). The simulation is
    // built with them, so that a SIM_ value of either shapes its sensors.
    let mut req = RunRequest::new(&opts.scenario).seed(opts.seed);
    req.sets = config.params.iter().chain(&opts.sets).cloned().collect();
    let prepared = if real { None } else { Some(prepare(&req)?) };
    let base = match &prepared {
        Some(p) => p.params.clone(),
        None => {
            let mut p = Params::default();
            for (name, value) in &req.sets {
                p.set(name, *value)
                    .expect("Config::load and the command line validated every value");
            }
            p
        }
    };
    let param_file = ParamFile::new(&opts.param_file);
    let mut component = Component::new(opts.identity, base.clone());
    // The values set through MAVLink, the parameter file's, over the base (param_file.rs has
    // the layers); `dirty` when the file does not hold them yet (a save failed).
    let mut saved = Saved::new();
    let mut dirty = false;
    load_saved(
        &param_file,
        &base,
        &opts.sets,
        &mut saved,
        &mut component,
        true,
    );
    // With a key: our frames signed, the timestamps kept beside the parameter file.
    let mut signer = match &config.signing_key {
        Some(key) => Some(
            Signer::with_file(key.clone(), signing::timestamp_path(&opts.param_file))
                .map_err(StartError::Signing)?,
        ),
        None => None,
    };
    let save_signing = |signer: &mut Option<Signer>| {
        if let Some(Err(e)) = signer.as_mut().map(Signer::save) {
            eprintln!("sans: cannot save the signing timestamps ({e}); the old file is kept");
        }
    };
    let mut last_signing_save = Instant::now();

    let boot = Instant::now();
    let utc_at_start_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    let (in_tx, mut in_rx) = mpsc::channel(4096);
    let (chunk_tx, mut chunk_rx) = mpsc::channel::<Chunk>(4096);
    let mut links: Vec<Link> = Vec::new();
    for (i, spec) in opts.links.iter().enumerate() {
        links.push(
            link::open(
                spec.clone(),
                Sink::Mavlink {
                    link: i,
                    tx: in_tx.clone(),
                    stats: Default::default(),
                },
            )
            .await?,
        );
    }
    drop(in_tx);
    // Sensor inputs are links that only receive; their handles are kept so they live.
    let mut inputs: Vec<Link> = Vec::new();
    for (i, spec) in config.inputs.iter().enumerate() {
        match &spec.url {
            Source::Url(url) => {
                let sink = Sink::Raw {
                    input: i,
                    tx: chunk_tx.clone(),
                    stats: Default::default(),
                };
                inputs.push(
                    link::open(url.clone(), sink).await.map_err(|e| {
                        StartError::Input(format!("input '{}': {}", spec.name, e.why))
                    })?,
                );
            }
            Source::Link(n) if *n < links.len() => {}
            Source::Link(n) => {
                return Err(StartError::Input(format!(
                    "input '{}': link:{n}, but there are {} --link(s), numbered from 0",
                    spec.name,
                    links.len()
                )))
            }
            // Only a replayed log's decoder has this source; a config never gives it.
            Source::Log => {}
        }
    }
    drop(chunk_tx);

    let mut core = match prepared {
        Some(prepared) => Core::Sim {
            filter: (NavFilter::new(prepared.config_for(&component.params))),
            prepared: Box::new(prepared),
            sim_t_s: 0.0,
            buf: Vec::with_capacity(8),
        },
        None => {
            let base_cfg = FilterConfig {
                utc_at_t0_s: Some(utc_at_start_s),
                ..FilterConfig::from_params(&component.params)
            };
            let recorder = match &opts.record {
                None => None,
                Some(path) => {
                    let file = std::fs::File::create(path).map_err(|e| {
                        StartError::Input(format!(
                            "cannot write the recording '{}': {e}",
                            path.display()
                        ))
                    })?;
                    let comment = format!(
                        "sans run, started {utc_at_start_s:.3} s after 1970 (UTC); replay with `sans replay {}`",
                        path.display()
                    );
                    Some(
                        Recorder::start(
                            std::io::BufWriter::new(file),
                            &comment,
                            utc_at_start_s,
                            &component.params,
                            &config.inputs,
                        )
                        .map_err(|e| {
                            StartError::Input(format!(
                                "cannot write the recording '{}': {e}",
                                path.display()
                            ))
                        })?,
                    )
                }
            };
            let n = config.inputs.len();
            // Opened now: an unwritable path fails before the run, not after hours of it.
            let csv = match &opts.out {
                None => None,
                Some(path) => Some(
                    std::fs::File::create(path)
                        .and_then(|f| {
                            crate::offline::CsvRows::new(
                                std::io::BufWriter::new(f),
                                crate::replay::gps_columns(&config.inputs),
                            )
                        })
                        .map_err(|e| {
                            StartError::Input(format!("cannot write '{}': {e}", path.display()))
                        })?,
                ),
            };
            let mut runner = Runner::new(
                component.params.clone(),
                base_cfg,
                config.inputs.clone(),
                Vec::new(),
            );
            runner.forget_fixes();
            Core::Real(Box::new(RealSensors {
                runner,
                recorder,
                record_path: opts.record.clone(),
                last_arrival_s: [None; 5],
                shown: vec![InputStats::default(); n],
                shown_rejected: 0,
                frozen: vec![false; n],
                csv,
            }))
        }
    };
    let (web, mut web_in) = match start_web(&opts, &config, &core)? {
        Some((w, i)) => (Some(w), Some(i)),
        None => (None, None),
    };
    let mut last_publish: Option<Instant> = None;
    let mut ticks: u64 = 0;
    eprintln!(
        "sans: running {} as system {} component {} on {} link(s); parameters in {}",
        if real {
            format!(
                "on {} real input(s) ({})",
                config.inputs.len(),
                config
                    .inputs
                    .iter()
                    .map(|i| format!("{} {} {}", i.name, i.format.name(), i.url))
                    .collect::<Vec<_>>()
                    .join("; ")
            )
        } else {
            format!("{} ({}x real time)", opts.scenario, opts.speedup)
        },
        component.id.system_id,
        component.id.component_id,
        links.len(),
        opts.param_file.display()
    );

    let mut ticker = tokio::time::interval(TICK);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut last_log = Instant::now();
    // Ctrl-C, or SIGTERM from a service manager: both stop cleanly with the parameters saved.
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .map_err(StartError::Runtime)?;
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);

    let send = |component: &mut Component,
                links: &[Link],
                signer: &mut Option<Signer>,
                out: Vec<(Dest, MavMessage)>| {
        for (dest, msg) in out {
            let header = component.next_header();
            if let Some(s) = signer.as_mut() {
                // Signed per link: the link id is part of the signature.
                let now = signing::now_timestamp();
                let targets: Vec<usize> = match dest {
                    Dest::All => (0..links.len()).collect(),
                    Dest::Link(i) => vec![i],
                };
                for i in targets {
                    if let Some(l) = links.get(i) {
                        l.send(s.sign(header, &msg, i as u8, now).into());
                    }
                }
                continue;
            }
            let frame: Arc<[u8]> = encode(header, &msg).into();
            match dest {
                Dest::All => links.iter().for_each(|l| l.send(frame.clone())),
                Dest::Link(i) => {
                    if let Some(l) = links.get(i) {
                        l.send(frame)
                    }
                }
            }
        }
    };
    let end_s = opts.duration_s.unwrap_or(f64::INFINITY);
    let mut inputs_open = real;
    let mut drops = DropReport::default();
    // The water-speed log was judged stuck at the last tick (said once when it changes).
    let mut log_stuck = false;

    loop {
        tokio::select! {
            _ = ticker.tick() => {
                let now = boot.elapsed();
                let now_s = now.as_secs_f64();
                let nav = match &mut core {
                    Core::Sim { prepared, filter, sim_t_s, buf } => {
                        let target_s = now_s * opts.speedup;
                        // Bounded catch-up: at most 10 s of simulation per tick, so a stalled
                        // machine never makes the core unresponsive.
                        let mut steps = 0;
                        while *sim_t_s < target_s.min(end_s) && steps < 1000 {
                            buf.clear();
                            prepared.sim.step(buf);
                            for m in buf.iter() {
                                if let Sample::Gps(fix) = &m.sample {
                                    component.note_gps(*fix, m.t_s, now.as_micros() as u64);
                                }
                                filter.handle(m);
                            }
                            *sim_t_s += prepared.sim.dt_s();
                            steps += 1;
                        }
                        filter.state()
                    }
                    Core::Real(r) => {
                        let silent_s = component.params.get("SANS_SILENT_S");
                        let mut nav = r.runner.state();
                        for s in Sensor::ALL {
                            // The filter's own clock stops when every input does: silence is
                            // judged on the wall clock.
                            let heard = r.last_arrival_s[s as usize].is_some_and(|t| now_s - t <= silent_s);
                            nav.live[s as usize] &= heard;
                        }
                        // Undecodable input counts against the sensor the input is for.
                        for d in &r.runner.decoders {
                            if let Some(s) = d.spec.feeds.first() {
                                nav.counters.sensors[*s as usize].rejected += d.stats.malformed;
                            }
                        }
                        for (i, d) in r.runner.decoders.iter().enumerate() {
                            let frozen = d.gps_frozen();
                            if frozen != r.frozen[i] {
                                r.frozen[i] = frozen;
                                let (sev, text) = if frozen {
                                    (MavSeverity::MAV_SEVERITY_WARNING, format!("{}: GPS frozen, fixes ignored", d.spec.name))
                                } else {
                                    (MavSeverity::MAV_SEVERITY_INFO, format!("{}: GPS time advancing again", d.spec.name))
                                };
                                eprintln!("sans: {text}");
                                component.say(sev, text);
                            }
                        }
                        if let Err(e) = r.write_rows() {
                            eprintln!("sans: --out stopped ({e}); what was written is kept");
                            r.csv = None;
                        }
                        if last_log.elapsed() >= LOG_EVERY {
                            last_log = Instant::now();
                            log_counts(r, &nav, false);
                        }
                        nav
                    }
                };
                if nav.speed_log_stuck_m_s.is_some() != log_stuck {
                    log_stuck = !log_stuck;
                    let (sev, text) = match nav.speed_log_stuck_m_s {
                        Some((stuck, held)) => (MavSeverity::MAV_SEVERITY_WARNING, format!("water speed log stuck at {stuck:.2} m/s, using {held:.2} m/s")),
                        None => (MavSeverity::MAV_SEVERITY_INFO, "water speed log turning again".to_string()),
                    };
                    eprintln!("sans: {text}");
                    component.say(sev, text);
                }
                // With real sensors the state is valid at its last measurement's arrival; the
                // simulation is stepped up to now.
                component.state_valid_us = match &core {
                    Core::Real(_) => Some((nav.t_s.max(0.0) * 1e6) as u64),
                    Core::Sim { .. } => None,
                };
                drops.report(&links, &inputs, &mut component);
                let out = component.tick(now.as_micros() as u64, &nav);
                send(&mut component, &links, &mut signer, out);
                ticks += 1;
                if let Some(w) = &web {
                    if last_publish.is_none_or(|t| t.elapsed().as_secs_f64() >= crate::web::PUBLISH_PERIOD_S) {
                        last_publish = Some(Instant::now());
                        publish(w, &mut core, &component, &links, &nav, now_s, ticks, !dirty);
                    }
                }
                if last_signing_save.elapsed().as_secs() >= signing::SAVE_PERIOD_S {
                    last_signing_save = Instant::now();
                    save_signing(&mut signer);
                }
                let t_s = match &core {
                    Core::Sim { sim_t_s, .. } => *sim_t_s,
                    Core::Real(_) => now_s,
                };
                if t_s >= end_s {
                    break;
                }
            }
            chunk = chunk_rx.recv(), if inputs_open => {
                // Every input task gone (cannot happen while their handles live): stop polling.
                let Some(chunk) = chunk else { inputs_open = false; continue };
                let Core::Real(r) = &mut core else { continue };
                let t_s = chunk.arrival.saturating_duration_since(boot).as_secs_f64();
                r.take_bytes(&mut component, t_s, chunk.input, chunk.bytes, chunk.datagram);
            }
            incoming = crate::web::next_incoming(&mut in_rx, &mut web_in, (component.id.system_id, component.id.component_id), component.texts_said) => {
                let Some(inc) = incoming else { break };
                let now_us = boot.elapsed().as_micros() as u64;
                let now_s = now_us as f64 * 1e-6;
                // A web write was authenticated by the page's token, not by a signature.
                if let (Some(s), false) = (signer.as_mut(), inc.link == crate::web::WEB_LINK) {
                    let frame = inc.signed.as_deref().unwrap_or(&[]);
                    match s.admit(frame, &inc.msg, signing::now_timestamp()) {
                        Err((_, text)) => {
                            if let Some(t) = text {
                                eprintln!("sans: {t} (link {}, from {}/{})", inc.link, inc.header.system_id, inc.header.component_id);
                                component.say(MavSeverity::MAV_SEVERITY_WARNING, t);
                            }
                            continue;
                        }
                        Ok(Verdict::Good) if signing::is_write(&inc.msg) => {
                            // At once, so that a crash right after cannot re-open this write
                            // to a replay.
                            save_signing(&mut signer);
                            if matches!(inc.msg, MavMessage::SETUP_SIGNING(_)) {
                                component.say(MavSeverity::MAV_SEVERITY_WARNING, "SETUP_SIGNING ignored: key is set in config");
                            }
                        }
                        Ok(_) => {}
                    }
                }
                let nav = core.state();
                let before = component.params.clone();
                if let Core::Real(r) = &mut core {
                    // An autopilot's sensors on this link, for an input of url link:N: framed
                    // again, so that the recording holds them as bytes like any input's.
                    let wanted: Vec<usize> = config.inputs.iter().enumerate()
                        .filter(|(_, i)| i.url == Source::Link(inc.link))
                        .map(|(k, _)| k)
                        .collect();
                    for k in wanted {
                        r.take_bytes(&mut component, now_s, k, encode(inc.header, &inc.msg), true);
                    }
                }
                let (out, effects) = component.handle(&inc.header, &inc.msg, inc.link, now_us, &nav);
                send(&mut component, &links, &mut signer, out);
                for e in effects {
                    let changed = match e {
                        Effect::ParamsChanged => {
                            note_set(&mut saved, &before, &component.params);
                            dirty = !save(&param_file, &saved, &mut component);
                            true
                        }
                        Effect::ResetParams => {
                            saved.clear();
                            component.params = base.clone();
                            dirty = !save(&param_file, &saved, &mut component);
                            true
                        }
                        Effect::LoadParams => {
                            load_saved(&param_file, &base, &opts.sets, &mut saved, &mut component, false);
                            true
                        }
                        Effect::SaveParams => {
                            dirty = !save(&param_file, &saved, &mut component);
                            false
                        }
                        _ => false,
                    };
                    if changed {
                        match &mut core {
                            Core::Sim { prepared, filter, .. } => filter.set_config(prepared.config_for(&component.params)),
                            Core::Real(r) => {
                                for (def, value) in component.params.iter() {
                                    if before.get(def.name).to_bits() != value.to_bits() {
                                        r.record(&Event::Param { t_s: now_s, name: def.name.to_string(), value });
                                    }
                                }
                                r.runner.set_params(component.params.clone());
                            }
                        }
                    }
                    match e {
                        Effect::RestartFilter => {
                            match &mut core {
                                Core::Sim { prepared, filter, .. } => *filter = NavFilter::new(prepared.config_for(&component.params)),
                                Core::Real(r) => {
                                    r.record(&Event::Restart { t_s: now_s });
                                    let _ = r.runner.event(&Event::Restart { t_s: now_s });
                                }
                            }
                            component.say(MavSeverity::MAV_SEVERITY_NOTICE, "filter restarted");
                        }
                        Effect::CalibrateGyros => {
                            match &mut core {
                                Core::Sim { filter, .. } => filter.begin_calibration(),
                                Core::Real(r) => {
                                    r.record(&Event::Calibrate { t_s: now_s });
                                    let _ = r.runner.event(&Event::Calibrate { t_s: now_s });
                                }
                            }
                            component.say(MavSeverity::MAV_SEVERITY_NOTICE, "gyro calibration: hold still");
                        }
                        _ => {}
                    }
                }
                if let Some(w) = web_in.as_mut() {
                    answer_web(w, &component, &before, !dirty);
                }
            }
            _ = &mut ctrl_c => break,
            _ = sigterm.recv() => break,
        }
    }
    // Everything set was saved when it was set; only a save that failed is tried again.
    if dirty {
        dirty = !save(&param_file, &saved, &mut component);
    }
    let saved = if dirty {
        "parameters NOT saved (the old file is intact)".to_string()
    } else if saved.is_empty() {
        "no parameter set through MAVLink".to_string()
    } else {
        format!("parameters saved ({} set through MAVLink)", saved.len())
    };
    save_signing(&mut signer);
    if let Some(s) = &signer {
        eprintln!("sans: frames refused by signing {}", s.refused);
    }
    let c = core.state().counters;
    let count = |f: fn(&link::LinkStats) -> u64| links.iter().map(|l| f(&l.stats)).sum::<u64>();
    let dropped = count(|s| s.dropped_frames.load(Relaxed));
    let undecodable = count(|s| s.undecodable.load(Relaxed));
    let dropped_in = count(|s| s.dropped_in.load(Relaxed));
    let input_chunks_dropped: u64 = inputs
        .iter()
        .map(|l| l.stats.dropped_in.load(Relaxed))
        .sum();
    let ran = match &core {
        Core::Sim { sim_t_s, .. } => format!("{sim_t_s:.1} s simulated"),
        Core::Real(_) => format!("{:.1} s", boot.elapsed().as_secs_f64()),
    };
    eprintln!(
        "sans: stopped after {ran}; {saved}; inputs rejected {}; frames dropped on full link queues {dropped}; \
         received frames dropped: {undecodable} undecodable (a value the dialect lacks), {dropped_in} on a full queue; \
         sensor input chunks dropped on a full queue {input_chunks_dropped}",
        c.total_rejected(),
    );
    if let Core::Real(mut r) = core {
        let nav = r.runner.state();
        log_counts(&mut r, &nav, true);
        if let Some(rec) = r.recorder.as_mut() {
            if let Err(e) = rec.flush() {
                eprintln!("sans: the recording could not be completed: {e}");
            }
        }
        if let Err(e) = r
            .write_rows()
            .and_then(|_| r.csv.as_mut().map_or(Ok(()), |c| c.flush()))
        {
            let path = opts
                .out
                .as_ref()
                .map_or(String::new(), |p| p.display().to_string());
            return Err(StartError::Input(format!("cannot write '{path}': {e}")));
        }
    }
    drop(inputs);
    Ok(())
}

/// Frames the links received and dropped, and chunks of bytes the sensor inputs received and
/// dropped, reported on the log (and an undecodable frame as STATUSTEXT) when their counts
/// change: the first time at once, then at most every [`LOG_EVERY`].
#[derive(Default)]
struct DropReport {
    /// Per link: undecodable and queue-full counts as last reported.
    shown: Vec<(u64, u64)>,
    /// Per sensor input with a URL: queue-full count as last reported.
    shown_inputs: Vec<u64>,
    last: Option<Instant>,
}

impl DropReport {
    fn report(&mut self, links: &[Link], inputs: &[Link], component: &mut Component) {
        component.received_dropped = link::received_dropped(links, inputs);
        if self.last.is_some_and(|t| t.elapsed() < LOG_EVERY) {
            return;
        }
        self.shown_inputs.resize(inputs.len(), 0);
        for (i, l) in inputs.iter().enumerate() {
            let now = l.stats.dropped_in.load(Relaxed);
            if now != self.shown_inputs[i] {
                self.last = Some(Instant::now());
                eprintln!(
                    "sans: input {}: {now} received chunks dropped on a full queue so far (the core fell behind)",
                    l.spec
                );
                self.shown_inputs[i] = now;
            }
        }
        self.shown.resize(links.len(), (0, 0));
        for (i, l) in links.iter().enumerate() {
            let now = (
                l.stats.undecodable.load(Relaxed),
                l.stats.dropped_in.load(Relaxed),
            );
            if now == self.shown[i] {
                continue;
            }
            self.last = Some(Instant::now());
            if now.0 != self.shown[i].0 {
                let newest = l
                    .stats
                    .last_undecodable
                    .lock()
                    .ok()
                    .and_then(|d| d.clone())
                    .unwrap_or_default();
                eprintln!(
                    "sans: link {i} ({}): {} undecodable frames dropped so far; newest: {newest}",
                    l.spec, now.0
                );
                component.say(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    format!("dropped {newest}"),
                );
            }
            if now.1 != self.shown[i].1 {
                eprintln!(
                    "sans: link {i} ({}): {} received frames dropped on a full queue so far",
                    l.spec, now.1
                );
            }
            self.shown[i] = now;
        }
    }
}

/// How often `sans run` logs its inputs' counts when they change.
const LOG_EVERY: Duration = Duration::from_secs(10);

/// One line per input whose counts changed (every input when `all`), and the filter's
/// rejections.
fn log_counts(r: &mut RealSensors, nav: &NavState, all: bool) {
    for (i, d) in r.runner.decoders.iter().enumerate() {
        let s = d.stats;
        if all || s != r.shown[i] {
            eprintln!(
                "sans: input {}: {} bytes, {} used, {} unused, {} malformed",
                d.spec.name, s.bytes, s.used, s.unused, s.malformed
            );
            r.shown[i] = s;
        }
    }
    let c = nav.counters;
    if c.total_rejected() != r.shown_rejected {
        r.shown_rejected = c.total_rejected();
        let per: Vec<String> = Sensor::ALL
            .iter()
            .filter(|s| c.of(**s).rejected > 0)
            .map(|s| format!("{} {}", s.name(), c.of(*s).rejected))
            .collect();
        let why: Vec<String> = Rejection::ALL
            .iter()
            .filter(|r| c.reasons[**r as usize] > 0)
            .map(|r| format!("{} {}", r.name(), c.reasons[*r as usize]))
            .collect();
        eprintln!(
            "sans: filter rejected {} inputs ({}; {})",
            c.total_rejected(),
            per.join(", "),
            why.join(", ")
        );
    }
}

/// Saves the values set through MAVLink; false (said on the links and the log) if they could
/// not be.
fn save(file: &ParamFile, saved: &Saved, component: &mut Component) -> bool {
    let result = file.save(saved);
    if let Err(e) = &result {
        eprintln!(
            "sans: parameters not saved to {}: {e}; the old file is intact",
            file.path.display()
        );
        component.say(
            MavSeverity::MAV_SEVERITY_ERROR,
            "params not saved: old file kept",
        );
    }
    result.is_ok()
}

/// The parameters that differ between `before` and `after` (a PARAM_SET), noted as set:
/// updated in place if set before, else added.
fn note_set(saved: &mut Saved, before: &Params, after: &Params) {
    for (def, value) in after.iter() {
        if before.get(def.name).to_bits() == value.to_bits() {
            continue;
        }
        match saved.iter_mut().find(|(n, _)| n == def.name) {
            Some(entry) => entry.1 = value,
            None => saved.push((def.name.to_string(), value)),
        }
    }
}

/// The parameter file read (at the start, and on MAV_CMD_PREFLIGHT_STORAGE "read"): its values
/// over `base` become the component's, and `sets` (`--set`) over them; what overrides the
/// config is said on standard error. A corrupt file has been moved aside: where to is said
/// there and as STATUSTEXT.
fn load_saved(
    file: &ParamFile,
    base: &Params,
    sets: &[(String, f64)],
    saved: &mut Saved,
    component: &mut Component,
    at_start: bool,
) {
    let shown = file.path.display();
    match file.load() {
        Loaded::Values(values) => {
            let mut p = base.clone();
            for (name, value) in &values {
                p.set(name, *value)
                    .expect("ParamFile::load validated every value");
            }
            let (hidden, used): (Saved, Saved) = values
                .iter()
                .cloned()
                .partition(|(n, _)| sets.iter().any(|(s, _)| s == n));
            if !used.is_empty() {
                eprintln!(
                    "sans: {shown} holds {} value(s) set through MAVLink, used over the config and defaults: {}",
                    used.len(),
                    param_file::describe(&used, base).join(", ")
                );
            }
            for (name, value) in sets {
                p.set(name, *value)
                    .expect("the command line validated every --set");
            }
            if at_start && !hidden.is_empty() {
                let over: Vec<String> = hidden
                    .iter()
                    .map(|(n, v)| format!("{n} = {} (over {v})", p.get(n)))
                    .collect();
                eprintln!(
                    "sans: --set for this run over the value(s) set through MAVLink in {shown}, which stay saved: {}",
                    over.join(", ")
                );
            }
            component.params = p;
            *saved = values;
        }
        Loaded::Missing => {
            if !at_start {
                component.say(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "no parameter file to load",
                );
            }
        }
        Loaded::Corrupt { error, moved_to } => {
            let kept = match &moved_to {
                Ok(m) => format!("kept as {}", m.display()),
                Err(why) => format!("left in place ({why})"),
            };
            eprintln!(
                "sans: parameter file unusable ({error}); {kept}; parameters not loaded from it"
            );
            component.say(
                MavSeverity::MAV_SEVERITY_WARNING,
                if at_start {
                    "param file corrupt: defaults used"
                } else {
                    "param file corrupt: not loaded"
                },
            );
            if let Ok(m) = &moved_to {
                component.say(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    format!("kept as {}", param_file::file_name(m)),
                );
            }
            if at_start {
                // base holds the --set values already.
                component.params = base.clone();
                saved.clear();
            }
        }
    }
}

/// Starts the web page, if asked; the default address only warns when it is taken (another
/// unit may be serving there), an address the user gave stops the start.
fn start_web(
    opts: &RunOptions,
    config: &Config,
    core: &Core,
) -> Result<Option<(crate::web::WebCore, crate::web::WebIn)>, StartError> {
    let Some((addr, explicit)) = opts.http else {
        return Ok(None);
    };
    let describe = match core {
        Core::Sim { .. } => format!("simulation {} ({}x real time)", opts.scenario, opts.speedup),
        Core::Real(_) => format!("{} real input(s)", config.inputs.len()),
    };
    let web_opts = crate::web::WebOptions {
        addr,
        write_token: config
            .signing_key
            .as_ref()
            .map(|k| crate::web::write_token(&k.0)),
        record: opts.record.clone(),
        out: opts.out.clone(),
        describe,
    };
    match crate::web::start(web_opts) {
        Ok((w, i)) => {
            eprintln!("sans: web page on http://{}/", w.addr);
            Ok(Some((w, i)))
        }
        Err(e) if !explicit => {
            eprintln!("sans: web page not served: {addr}: {e} (--http ADDR:PORT for another)");
            Ok(None)
        }
        Err(e) => Err(StartError::Http(addr, e)),
    }
}

/// The page's snapshot, replaced in the watch (never waits); with real sensors the recording
/// and the output CSV are flushed too, so that their downloads hold what came until now.
#[allow(clippy::too_many_arguments)]
fn publish(
    web: &crate::web::WebCore,
    core: &mut Core,
    component: &Component,
    links: &[Link],
    nav: &NavState,
    now_s: f64,
    ticks: u64,
    params_saved: bool,
) {
    let inputs = match core {
        Core::Sim { .. } => Vec::new(),
        Core::Real(r) => {
            if let Some(rec) = r.recorder.as_mut() {
                let _ = rec.flush();
            }
            if let Some(c) = r.csv.as_mut() {
                let _ = c.flush();
            }
            r.runner
                .decoders
                .iter()
                .map(|d| crate::web::InputHealth {
                    name: d.spec.name.clone(),
                    format: d.spec.format.name().to_string(),
                    bytes: d.stats.bytes,
                    used: d.stats.used,
                    unused: d.stats.unused,
                    malformed: d.stats.malformed,
                })
                .collect()
        }
    };
    let snapshot = crate::web::Snapshot {
        wall_s: now_s,
        ticks,
        nav: nav.clone(),
        params: component.params.iter().map(|(_, v)| v).collect(),
        texts: component.recent_texts.iter().cloned().collect(),
        last_fix: component.last_gps(),
        inputs,
        sent_dropped: links
            .iter()
            .map(|l| l.stats.dropped_frames.load(Relaxed))
            .sum(),
        received_dropped: component.received_dropped,
        params_saved,
        simulated: matches!(core, Core::Sim { .. }),
    };
    web.snapshot.send_replace(Some(Arc::new(snapshot)));
}

/// Tells the page what its write did, once the core has handled it as a PARAM_SET.
fn answer_web(web: &mut crate::web::WebIn, component: &Component, before: &Params, saved: bool) {
    let Some(name) = web.pending.as_ref().map(|(n, _)| n.clone()) else {
        return;
    };
    let changed = crate::params::index_of(&name)
        .filter(|_| before.get(&name).to_bits() != component.params.get(&name).to_bits())
        .map(|_| component.params.get(&name));
    // A value equal to the one held is applied too (PARAM_SET answers it with PARAM_VALUE).
    let same = crate::params::index_of(&name).is_some()
        && component
            .recent_texts
            .back()
            .is_none_or(|(n, _, _)| *n <= web.texts_before);
    let applied = changed.or(same.then(|| component.params.get(&name)));
    let texts: Vec<(u64, String)> = component
        .recent_texts
        .iter()
        .map(|(n, _, t)| (*n, t.clone()))
        .collect();
    web.answer(applied, saved, &texts);
}
