//! The unit `sans run` runs: one object that owns the pipeline ([`Runner`]) and its source (real
//! inputs, or the simulation paced on the wall clock), the MAVLink component, the parameter
//! layers and their file, the recording, `--out`, signing, the web page and the input monitor.
//! The run loop calls it for each thing that happens: [`Unit::tick`] (the clock),
//! [`Unit::chunk`] (a sensor input's bytes), [`Unit::incoming`] (a MAVLink message or a web
//! write); [`Unit::stop`] at the end. The source differs in one place, [`Unit::advance`]:
//! everything after it is the same for both.

use super::{RunOptions, StartError};
use crate::config::Config;
use crate::estimator::{NavState, Rejection};
use crate::inputs::{InputSpec, InputStats, Source};
use crate::link::{self, Chunk, Link};
use crate::mavlink::component::{Component, Dest, Effect};
use crate::mavlink::dialect::sans::{MavMessage, MavSeverity};
use crate::mavlink::frame::encode;
use crate::mavlink::signing::{self, Signer, Verdict};
use crate::measurement::{Measurement, Sample, Sensor};
use crate::offline::{prepare, CsvRows, RunRequest, SimSource};
use crate::param_file::{self, Loaded, ParamFile, Saved};
use crate::params::Params;
use crate::replay::record::Recorder;
use crate::replay::{Event, Runner};
use crate::tune::sim_record;
use crate::web::{WebCore, WebIn};
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::atomic::Ordering::Relaxed;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How often `sans run` logs its inputs' counts when they change.
const LOG_EVERY: Duration = Duration::from_secs(10);

/// The most simulation steps one tick takes (10 s at the simulation's 10 ms): a bounded
/// catch-up, so that a stalled machine never makes the unit unresponsive.
const MAX_SIM_STEPS_PER_TICK: usize = 1000;

/// The simulation as the unit's source: stepped up to the wall clock × `speedup`.
struct PacedSim {
    source: SimSource,
    speedup: f64,
    scenario: String,
    /// The simulation's UTC at t = 0, for the recording's fixes.
    utc_at_t0_s: f64,
}

/// The parameter layers: `base` (the registry's or the scenario's, then the config's and
/// `--set`), the values set through MAVLink over it (`saved`, the parameter file's), and
/// `--set` again over those (param_file.rs has the layers).
struct ParamLayers {
    file: ParamFile,
    base: Params,
    sets: Vec<(String, f64)>,
    saved: Saved,
    /// The file does not hold `saved` yet (a save failed).
    dirty: bool,
}

/// A file the unit writes as it runs, and where (for the messages).
struct Output<T> {
    w: T,
    path: PathBuf,
}

/// What the unit watches on its inputs: when each sensor was last heard, the counts already
/// logged, the GPS-frozen flags, the stuck speed log, the dropped frames and chunks.
struct InputMonitor {
    /// Arrival (s since start) of the newest measurement of each sensor.
    last_arrival_s: [Option<f64>; 5],
    /// Counts already shown in the log, to print only what changed.
    shown: Vec<InputStats>,
    shown_rejected: u64,
    frozen: Vec<bool>,
    last_log: Instant,
    /// The water-speed log was judged stuck at the last tick (said once when it changes).
    log_stuck: bool,
    drops: DropReport,
}

pub(super) struct Unit {
    runner: Runner,
    /// `None`: the source is the real inputs of `inputs`.
    sim: Option<PacedSim>,
    /// The config's `[[input]]` tables (empty with the simulation).
    inputs: Vec<InputSpec>,
    component: Component,
    params: ParamLayers,
    signer: Option<Signer>,
    last_signing_save: Instant,
    recorder: Option<Output<Recorder<BufWriter<File>>>>,
    csv: Option<Output<CsvRows<BufWriter<File>>>>,
    monitor: InputMonitor,
    links: Vec<Link>,
    /// The sensor inputs' links (kept so that they live).
    input_links: Vec<Link>,
    web: Option<WebCore>,
    last_publish: Option<Instant>,
    boot: Instant,
    ticks: u64,
    /// The unit's own seconds at which it stops.
    end_s: f64,
}

fn create(path: &std::path::Path, what: &str) -> Result<BufWriter<File>, StartError> {
    File::create(path)
        .map(BufWriter::new)
        .map_err(|e| StartError::Input(format!("cannot write {what}'{}': {e}", path.display())))
}

impl Unit {
    /// Builds the unit (its clock started at `boot`, UTC `utc_at_start_s` s after 1970, before
    /// the links opened, so that their first bytes are dated after it): the parameter layers
    /// read, the source made, the recording and `--out` opened (an unwritable path fails
    /// before the run, not after hours of it), the web page started.
    // Long: the unit's parts built in the order they depend on each other, each step a few
    // lines with its own error; split, every part would take the ones before it as arguments.
    pub(super) fn start(
        opts: &RunOptions,
        config: Config,
        links: Vec<Link>,
        input_links: Vec<Link>,
        (boot, utc_at_start_s): (Instant, f64),
    ) -> Result<(Unit, Option<WebIn>), StartError> {
        let simulated = config.inputs.is_empty();
        // The parameters the saved file is applied over: the scenario's (registry defaults,
        // the experiment's values) with the simulation, the registry's with real sensors; then
        // the config file and --set (which is applied over the saved file too). The simulation
        // is built with them, so that a SIM_ value of either shapes its sensors.
        let mut req = RunRequest::new(&opts.scenario).seed(opts.seed);
        req.sets = config.params.iter().chain(&opts.sets).cloned().collect();
        let prepared = if simulated {
            Some(prepare(&req)?)
        } else {
            None
        };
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
        let mut component = Component::new(opts.identity, base.clone());
        let mut params = ParamLayers {
            file: ParamFile::new(&opts.param_file),
            base,
            sets: opts.sets.clone(),
            saved: Saved::new(),
            dirty: false,
        };
        params.load(&mut component, true);
        // With a key: our frames signed, the timestamps kept beside the parameter file.
        let signer = match &config.signing_key {
            Some(key) => Some(
                Signer::with_file(key.clone(), signing::timestamp_path(&opts.param_file))
                    .map_err(StartError::Signing)?,
            ),
            None => None,
        };
        let (runner, sim) = make_source(prepared, opts, &config, &component.params, utc_at_start_s);
        let recorder = open_recording(
            opts,
            sim.as_ref(),
            &config,
            &component.params,
            utc_at_start_s,
        )?;
        let csv = open_out(opts, sim.is_some(), &config)?;
        let (web, web_in) = match super::start_web(opts, &config, sim.is_some())? {
            Some((w, i)) => (Some(w), Some(i)),
            None => (None, None),
        };
        let n = config.inputs.len();
        eprintln!(
            "sans: running {} as system {} component {} on {} link(s); parameters in {}",
            describe(sim.as_ref(), &config),
            component.id.system_id,
            component.id.component_id,
            links.len(),
            opts.param_file.display()
        );
        let unit = Unit {
            runner,
            sim,
            inputs: config.inputs,
            component,
            params,
            signer,
            last_signing_save: Instant::now(),
            recorder,
            csv,
            monitor: InputMonitor {
                last_arrival_s: [None; 5],
                shown: vec![InputStats::default(); n],
                shown_rejected: 0,
                frozen: vec![false; n],
                last_log: Instant::now(),
                log_stuck: false,
                drops: DropReport::default(),
            },
            links,
            input_links,
            web,
            last_publish: None,
            boot,
            ticks: 0,
            end_s: opts.duration_s.unwrap_or(f64::INFINITY),
        };
        Ok((unit, web_in))
    }

    /// (system id, component id) that messages are for.
    pub(super) fn target(&self) -> (u8, u8) {
        (self.component.id.system_id, self.component.id.component_id)
    }

    pub(super) fn texts_said(&self) -> u64 {
        self.component.texts_said
    }

    /// The clock ticked: the source advanced, the rows written, the state handed to the
    /// component and its frames sent, the page and the signing timestamps refreshed. True when
    /// the duration is over.
    pub(super) fn tick(&mut self) -> bool {
        let now = self.boot.elapsed();
        let now_s = now.as_secs_f64();
        let nav = self.advance(now);
        if let Some(c) = self.csv.as_mut() {
            if let Err(e) = c.w.write(&self.runner.take_rows()) {
                eprintln!("sans: --out stopped ({e}); what was written is kept");
                self.csv = None;
            }
        }
        if nav.speed_log_stuck_m_s.is_some() != self.monitor.log_stuck {
            self.monitor.log_stuck = !self.monitor.log_stuck;
            let (sev, text) = match nav.speed_log_stuck_m_s {
                Some((stuck, held)) => (
                    MavSeverity::MAV_SEVERITY_WARNING,
                    format!("water speed log stuck at {stuck:.2} m/s, using {held:.2} m/s"),
                ),
                None => (
                    MavSeverity::MAV_SEVERITY_INFO,
                    "water speed log turning again".to_string(),
                ),
            };
            eprintln!("sans: {text}");
            self.component.say(sev, text);
        }
        // With real sensors the state is valid at its last measurement's arrival; the
        // simulation is stepped up to now.
        self.component.state_valid_us = match &self.sim {
            None => Some((nav.t_s.max(0.0) * 1e6) as u64),
            Some(_) => None,
        };
        self.monitor
            .drops
            .report(&self.links, &self.input_links, &mut self.component);
        let out = self.component.tick(now.as_micros() as u64, &nav);
        self.send(out);
        self.ticks += 1;
        if self.web.is_some()
            && self
                .last_publish
                .is_none_or(|t| t.elapsed().as_secs_f64() >= crate::web::PUBLISH_PERIOD_S)
        {
            self.last_publish = Some(Instant::now());
            self.publish(&nav, now_s);
        }
        if self.last_signing_save.elapsed().as_secs() >= signing::SAVE_PERIOD_S {
            self.last_signing_save = Instant::now();
            self.save_signing();
        }
        match &self.sim {
            Some(s) => s.source.finished() || s.source.t_s() >= self.end_s,
            None => now_s >= self.end_s,
        }
    }

    /// The source brought up to `now`: the simulation stepped to it (each step's measurements
    /// through the runner, its fixes to the component, its bytes to the recording), or the
    /// real inputs judged (silence on the wall clock, undecodable input, a frozen GPS). The
    /// state the component is given.
    fn advance(&mut self, now: Duration) -> NavState {
        let Unit {
            runner,
            sim,
            component,
            recorder,
            monitor,
            ..
        } = self;
        let Some(sim) = sim else {
            let nav = monitor.judge(runner, component, now.as_secs_f64());
            if monitor.last_log.elapsed() >= LOG_EVERY {
                monitor.last_log = Instant::now();
                monitor.log_counts(runner, &nav, false);
            }
            return nav;
        };
        let now_us = now.as_micros() as u64;
        let utc0 = sim.utc_at_t0_s;
        sim.source.step_until(
            now.as_secs_f64() * sim.speedup,
            MAX_SIM_STEPS_PER_TICK,
            runner,
            |ms: &[Measurement]| {
                for m in ms {
                    if let Sample::Gps(fix) = &m.sample {
                        component.note_gps(*fix, m.t_s, now_us);
                    }
                }
                record(recorder, || sim_record::events_of(ms, utc0));
            },
        );
        runner.state()
    }

    /// Bytes a sensor input received: recorded, decoded, fed to the filter.
    pub(super) fn chunk(&mut self, chunk: Chunk) {
        if self.sim.is_some() {
            return;
        }
        let t_s = chunk
            .arrival
            .saturating_duration_since(self.boot)
            .as_secs_f64();
        self.take_bytes(t_s, chunk.input, chunk.bytes, chunk.datagram);
    }

    /// Bytes input `input` received at `t_s` (s since the start): recorded, decoded, fed to the
    /// filter; the sensors heard and the raw fixes noted.
    fn take_bytes(&mut self, t_s: f64, input: usize, bytes: Vec<u8>, datagram: bool) {
        let e = Event::Bytes {
            t_s,
            input,
            bytes,
            datagram,
        };
        record(&mut self.recorder, || vec![e.clone()]);
        let Event::Bytes { bytes, .. } = e else {
            unreachable!("made above")
        };
        for m in self.runner.bytes(t_s, input, &bytes, datagram) {
            self.monitor.last_arrival_s[m.sample.sensor() as usize] = Some(t_s);
            if let Sample::Gps(fix) = &m.sample {
                self.component.note_gps(*fix, m.t_s, (t_s * 1e6) as u64);
            }
        }
    }

    /// A MAVLink message from a link (or a web write, as a PARAM_SET): signing checked, an
    /// autopilot's sensors taken as an input's bytes, the component's replies sent, its effects
    /// on the parameters and the filter applied.
    pub(super) fn incoming(&mut self, inc: crate::link::Incoming, web_in: Option<&mut WebIn>) {
        let now_us = self.boot.elapsed().as_micros() as u64;
        let own_s = match &self.sim {
            Some(s) => s.source.t_s(),
            None => now_us as f64 * 1e-6,
        };
        // A web write was authenticated by the page's token, not by a signature.
        if let (Some(s), false) = (self.signer.as_mut(), inc.link == crate::web::WEB_LINK) {
            let frame = inc.signed.as_deref().unwrap_or(&[]);
            match s.admit(frame, &inc.msg, signing::now_timestamp()) {
                Err((_, text)) => {
                    if let Some(t) = text {
                        eprintln!(
                            "sans: {t} (link {}, from {}/{})",
                            inc.link, inc.header.system_id, inc.header.component_id
                        );
                        self.component.say(MavSeverity::MAV_SEVERITY_WARNING, t);
                    }
                    return;
                }
                Ok(Verdict::Good) if signing::is_write(&inc.msg) => {
                    // At once, so that a crash right after cannot re-open this write to a
                    // replay.
                    self.save_signing();
                    if matches!(inc.msg, MavMessage::SETUP_SIGNING(_)) {
                        self.component.say(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            "SETUP_SIGNING ignored: key is set in config",
                        );
                    }
                }
                Ok(_) => {}
            }
        }
        let nav = self.runner.state();
        let before = self.component.params.clone();
        // An autopilot's sensors on this link, for an input of url link:N: framed again, so
        // that the recording holds them as bytes like any input's.
        let wanted: Vec<usize> = (0..self.inputs.len())
            .filter(|k| self.inputs[*k].url == Source::Link(inc.link))
            .collect();
        for k in wanted {
            self.take_bytes(own_s, k, encode(inc.header, &inc.msg), true);
        }
        let (out, effects) = self
            .component
            .handle(&inc.header, &inc.msg, inc.link, now_us, &nav);
        self.send(out);
        for e in effects {
            self.apply(e, &before, own_s);
        }
        if let Some(w) = web_in {
            answer_web(w, &self.component, &before, !self.params.dirty);
        }
    }

    /// One effect of a message on the unit: the parameter layers changed (saved, recorded,
    /// given to the runner), the filter restarted or calibrated (recorded, said). `before`:
    /// the parameters before the message; `own_s`: the unit's own time.
    fn apply(&mut self, e: Effect, before: &Params, own_s: f64) {
        let changed = match e {
            Effect::ParamsChanged => {
                note_set(&mut self.params.saved, before, &self.component.params);
                self.params.save(&mut self.component);
                true
            }
            Effect::ResetParams => {
                self.params.saved.clear();
                self.component.params = self.params.base.clone();
                self.params.save(&mut self.component);
                true
            }
            Effect::LoadParams => {
                self.params.load(&mut self.component, false);
                true
            }
            Effect::SaveParams => {
                self.params.save(&mut self.component);
                false
            }
            _ => false,
        };
        if changed {
            for (def, value) in self.component.params.iter() {
                if before.get(def.name).to_bits() != value.to_bits() {
                    let name = def.name.to_string();
                    record(&mut self.recorder, || {
                        vec![Event::Param {
                            t_s: own_s,
                            name,
                            value,
                        }]
                    });
                }
            }
            self.runner.set_params(self.component.params.clone());
        }
        let (event, text) = match e {
            Effect::RestartFilter => (Event::Restart { t_s: own_s }, "filter restarted"),
            Effect::CalibrateGyros => (
                Event::Calibrate { t_s: own_s },
                "gyro calibration: hold still",
            ),
            _ => return,
        };
        record(&mut self.recorder, || vec![event.clone()]);
        let _ = self.runner.event(&event);
        self.component.say(MavSeverity::MAV_SEVERITY_NOTICE, text);
    }

    /// Frames the component made, encoded (signed per link with a key) and queued on their
    /// links.
    fn send(&mut self, out: Vec<(Dest, MavMessage)>) {
        let links = &self.links;
        for (dest, msg) in out {
            let header = self.component.next_header();
            if let Some(s) = self.signer.as_mut() {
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
    }

    fn save_signing(&mut self) {
        if let Some(Err(e)) = self.signer.as_mut().map(Signer::save) {
            eprintln!("sans: cannot save the signing timestamps ({e}); the old file is kept");
        }
    }

    /// The page's snapshot, replaced in the watch (never waits); the recording and the output
    /// CSV are flushed too, so that their downloads hold what came until now.
    fn publish(&mut self, nav: &NavState, now_s: f64) {
        let Some(web) = &self.web else { return };
        if let Some(r) = self.recorder.as_mut() {
            let _ = r.w.flush();
        }
        if let Some(c) = self.csv.as_mut() {
            let _ = c.w.flush();
        }
        let inputs = self
            .runner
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
            .collect();
        let snapshot = crate::web::Snapshot {
            wall_s: now_s,
            ticks: self.ticks,
            nav: nav.clone(),
            params: self.component.params.iter().map(|(_, v)| v).collect(),
            texts: self.component.recent_texts.iter().cloned().collect(),
            last_fix: self.component.last_gps(),
            inputs,
            sent_dropped: self
                .links
                .iter()
                .map(|l| l.stats.dropped_frames.load(Relaxed))
                .sum(),
            received_dropped: self.component.received_dropped,
            params_saved: !self.params.dirty,
            simulated: self.sim.is_some(),
        };
        web.snapshot.send_replace(Some(Arc::new(snapshot)));
    }

    /// The end: a failed parameter save tried again, the counts said, the recording and the
    /// rows completed.
    pub(super) fn stop(mut self) -> Result<(), StartError> {
        // Everything set was saved when it was set; only a save that failed is tried again.
        if self.params.dirty {
            self.params.save(&mut self.component);
        }
        let saved = if self.params.dirty {
            "parameters NOT saved (the old file is intact)".to_string()
        } else if self.params.saved.is_empty() {
            "no parameter set through MAVLink".to_string()
        } else {
            format!(
                "parameters saved ({} set through MAVLink)",
                self.params.saved.len()
            )
        };
        self.save_signing();
        if let Some(s) = &self.signer {
            eprintln!("sans: frames refused by signing {}", s.refused);
        }
        let nav = self.runner.state();
        let links = &self.links;
        let count = |f: fn(&link::LinkStats) -> u64| links.iter().map(|l| f(&l.stats)).sum::<u64>();
        let dropped = count(|s| s.dropped_frames.load(Relaxed));
        let undecodable = count(|s| s.undecodable.load(Relaxed));
        let dropped_in = count(|s| s.dropped_in.load(Relaxed));
        let input_chunks_dropped: u64 = self
            .input_links
            .iter()
            .map(|l| l.stats.dropped_in.load(Relaxed))
            .sum();
        let ran = match &self.sim {
            Some(s) => format!("{:.1} s simulated", s.source.t_s()),
            None => format!("{:.1} s", self.boot.elapsed().as_secs_f64()),
        };
        eprintln!(
            "sans: stopped after {ran}; {saved}; inputs rejected {}; frames dropped on full link queues {dropped}; \
             received frames dropped: {undecodable} undecodable (a value the dialect lacks), {dropped_in} on a full queue; \
             sensor input chunks dropped on a full queue {input_chunks_dropped}",
            nav.counters.total_rejected(),
        );
        if self.sim.is_none() {
            self.monitor.log_counts(&self.runner, &nav, true);
        }
        if let Some(r) = self.recorder.as_mut() {
            if let Err(e) = r.w.flush() {
                eprintln!("sans: the recording could not be completed: {e}");
            }
        }
        self.runner.close_instant();
        if let Some(c) = self.csv.as_mut() {
            let rows = self.runner.take_rows();
            if let Err(e) = c.w.write(&rows).and_then(|_| c.w.flush()) {
                return Err(StartError::Input(format!(
                    "cannot write '{}': {e}",
                    c.path.display()
                )));
            }
        }
        Ok(())
    }
}

/// The runner and its source: the simulation `prepared` (paced), or the config's real inputs.
fn make_source(
    prepared: Option<crate::offline::Prepared>,
    opts: &RunOptions,
    config: &Config,
    params: &Params,
    utc_at_start_s: f64,
) -> (Runner, Option<PacedSim>) {
    match prepared {
        Some(prepared) => {
            let mut runner = Runner::new(
                params.clone(),
                prepared.filter_config.clone(),
                Vec::new(),
                Vec::new(),
            );
            runner.forget_fixes();
            let utc_at_t0_s = prepared.sim.utc_at_t0_s();
            let source = SimSource::new(prepared, opts.duration_s.map(Some));
            let sim = PacedSim {
                source,
                speedup: opts.speedup,
                scenario: opts.scenario.clone(),
                utc_at_t0_s,
            };
            (runner, Some(sim))
        }
        None => {
            let base_cfg = crate::estimator::FilterConfig {
                utc_at_t0_s: Some(utc_at_start_s),
                ..crate::estimator::FilterConfig::from_params(params)
            };
            let mut runner =
                Runner::new(params.clone(), base_cfg, config.inputs.clone(), Vec::new());
            runner.forget_fixes();
            (runner, None)
        }
    }
}

/// The recording, opened and its header written: the simulated sensors' inputs with the
/// simulation (its UTC at t = 0), the config's with real sensors (the start's UTC).
fn open_recording(
    opts: &RunOptions,
    sim: Option<&PacedSim>,
    config: &Config,
    params: &Params,
    utc_at_start_s: f64,
) -> Result<Option<Output<Recorder<BufWriter<File>>>>, StartError> {
    Ok(match &opts.record {
        None => None,
        Some(path) => {
            let w = create(path, "the recording ")?;
            let (comment, utc0, inputs) = match sim {
                Some(s) => (
                    format!(
                        "sans run --sim {} --seed {}, simulated (the input urls are placeholders); replay with `sans replay {}`",
                        s.scenario,
                        opts.seed,
                        path.display()
                    ),
                    s.utc_at_t0_s,
                    sim_record::inputs(),
                ),
                None => (
                    format!(
                        "sans run, started {utc_at_start_s:.3} s after 1970 (UTC); replay with `sans replay {}`",
                        path.display()
                    ),
                    utc_at_start_s,
                    config.inputs.clone(),
                ),
            };
            let r = Recorder::start(w, &comment, utc0, params, &inputs).map_err(|e| {
                StartError::Input(format!(
                    "cannot write the recording '{}': {e}",
                    path.display()
                ))
            })?;
            Some(Output {
                w: r,
                path: path.clone(),
            })
        }
    })
}

/// `--out`, opened and its header written.
fn open_out(
    opts: &RunOptions,
    simulated: bool,
    config: &Config,
) -> Result<Option<Output<CsvRows<BufWriter<File>>>>, StartError> {
    Ok(match &opts.out {
        None => None,
        Some(path) => {
            // The simulation's rows carry the truth, not a logged fix (as `sans sim`'s).
            let gps = !simulated && crate::replay::gps_columns(&config.inputs);
            let w = CsvRows::new(create(path, "")?, gps).map_err(|e| {
                StartError::Input(format!("cannot write '{}': {e}", path.display()))
            })?;
            Some(Output {
                w,
                path: path.clone(),
            })
        }
    })
}

/// What the unit runs on, for its first line.
fn describe(sim: Option<&PacedSim>, config: &Config) -> String {
    match sim {
        None => format!(
            "on {} real input(s) ({})",
            config.inputs.len(),
            config
                .inputs
                .iter()
                .map(|i| format!("{} {} {}", i.name, i.format.name(), i.url))
                .collect::<Vec<_>>()
                .join("; ")
        ),
        Some(s) => format!("{} ({}x real time)", s.scenario, s.speedup),
    }
}

/// Writes the events `make` gives to the recording, if there is one (made only then); a write
/// that fails stops the recording, said once, and keeps what was written.
fn record(
    recorder: &mut Option<Output<Recorder<BufWriter<File>>>>,
    make: impl FnOnce() -> Vec<Event>,
) {
    let Some(r) = recorder.as_mut() else { return };
    for e in make() {
        if let Err(err) = r.w.event(&e) {
            eprintln!(
                "sans: recording stopped ({err}); {} is kept up to here",
                r.path.display()
            );
            *recorder = None;
            return;
        }
    }
}

impl InputMonitor {
    /// The runner's state as the real inputs make it: a sensor not heard for SANS_SILENT_S on
    /// the wall clock is not live (the filter's own clock stops when every input does),
    /// undecodable input counts as rejected against the sensor its input is for, and a GPS
    /// input that froze or advances again is said.
    fn judge(&mut self, runner: &Runner, component: &mut Component, now_s: f64) -> NavState {
        let silent_s = component.params.get("SANS_SILENT_S");
        let mut nav = runner.state();
        for s in Sensor::ALL {
            let heard = self.last_arrival_s[s as usize].is_some_and(|t| now_s - t <= silent_s);
            nav.live[s as usize] &= heard;
        }
        for d in &runner.decoders {
            if let Some(s) = d.spec.feeds.first() {
                nav.counters.sensors[*s as usize].rejected += d.stats.malformed;
            }
        }
        for (i, d) in runner.decoders.iter().enumerate() {
            let frozen = d.gps_frozen();
            if frozen != self.frozen[i] {
                self.frozen[i] = frozen;
                let (sev, text) = if frozen {
                    (
                        MavSeverity::MAV_SEVERITY_WARNING,
                        format!("{}: GPS frozen, fixes ignored", d.spec.name),
                    )
                } else {
                    (
                        MavSeverity::MAV_SEVERITY_INFO,
                        format!("{}: GPS time advancing again", d.spec.name),
                    )
                };
                eprintln!("sans: {text}");
                component.say(sev, text);
            }
        }
        nav
    }

    /// One line per input whose counts changed (every input when `all`), and the filter's
    /// rejections.
    fn log_counts(&mut self, runner: &Runner, nav: &NavState, all: bool) {
        for (i, d) in runner.decoders.iter().enumerate() {
            let s = d.stats;
            if all || s != self.shown[i] {
                eprintln!(
                    "sans: input {}: {} bytes, {} used, {} unused, {} malformed",
                    d.spec.name, s.bytes, s.used, s.unused, s.malformed
                );
                self.shown[i] = s;
            }
        }
        let c = nav.counters;
        if c.total_rejected() != self.shown_rejected {
            self.shown_rejected = c.total_rejected();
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
}

impl ParamLayers {
    /// Saves the values set through MAVLink; `dirty` (said on the links and the log) when they
    /// could not be.
    fn save(&mut self, component: &mut Component) {
        self.dirty = !save(&self.file, &self.saved, component);
    }

    /// The parameter file read (at the start, and on MAV_CMD_PREFLIGHT_STORAGE "read").
    fn load(&mut self, component: &mut Component, at_start: bool) {
        load_saved(
            &self.file,
            &self.base,
            &self.sets,
            &mut self.saved,
            component,
            at_start,
        );
    }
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
// Long (82 lines): the file's three outcomes (read, absent, corrupt and moved aside), each
// with what it says on standard error and as STATUSTEXT.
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
