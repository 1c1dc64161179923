//! `sans run`, the main job: wiring only. One core task owns the simulation, the filter and the
//! MAVLink component; links are tasks of their own that it talks to through bounded queues, so
//! a slow or absent peer never stalls the filter.
//!
//! ```text
//! sim (real time × speedup) --Measurement--> filter --NavState--> component.tick --> every link
//! links --Incoming--> component.handle --> replies, effects (params -> filter, param file)
//! ```

use crate::config::Config;
use crate::estimator::{ComplementaryFilter, Estimator};
use crate::link::{self, Link, LinkSpec};
use crate::mavlink::component::{Component, Dest, Effect, Identity};
use crate::mavlink::dialect::sans::{MavMessage, MavSeverity};
use crate::mavlink::frame::encode;
use crate::measurement::Sample;
use crate::offline::{prepare, RunRequest};
use crate::param_file::{Loaded, ParamFile};
use crate::params::Params;
use std::path::PathBuf;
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
    /// Stop after this many simulated seconds; `None`: run until Ctrl-C.
    pub duration_s: Option<f64>,
    pub links: Vec<LinkSpec>,
    pub identity: Identity,
    pub config: Option<PathBuf>,
    pub param_file: PathBuf,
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

/// The parameters the saved file is applied over: the scenario's (registry defaults, the
/// experiment's values), then the config file.
fn base_params(scenario: &Params, opts: &RunOptions) -> Result<Params, StartError> {
    let mut params = scenario.clone();
    if let Some(path) = &opts.config {
        for (name, value) in Config::load(path)?.params {
            params
                .set(&name, value)
                .expect("Config::load validated every value");
        }
    }
    Ok(params)
}

async fn run_async(opts: RunOptions) -> Result<(), StartError> {
    let req = RunRequest::new(&opts.scenario).seed(opts.seed);
    let mut prepared = prepare(&req)?;
    let base = base_params(&prepared.params, &opts)?;
    let param_file = ParamFile::new(&opts.param_file);
    let mut component = Component::new(opts.identity, base.clone());
    // At start and on MAV_CMD_PREFLIGHT_STORAGE "read": the saved file over the same base.
    let load = |component: &mut Component, at_start: bool| match param_file.load(&base) {
        Loaded::Values(p) => component.params = p,
        Loaded::Missing if at_start => {}
        Loaded::Missing => component.say(
            MavSeverity::MAV_SEVERITY_WARNING,
            "no parameter file to load",
        ),
        Loaded::Corrupt { error, moved_to } => {
            let aside = moved_to.map_or("left in place".to_string(), |m| {
                format!("moved to {}", m.display())
            });
            eprintln!(
                "sans: parameter file unusable ({error}); {aside}; parameters not loaded from it"
            );
            let text = if at_start {
                "param file corrupt: defaults used"
            } else {
                "param file corrupt: not loaded"
            };
            component.say(MavSeverity::MAV_SEVERITY_WARNING, text);
        }
    };
    load(&mut component, true);
    let mut filter = ComplementaryFilter::new(prepared.config_for(&component.params));

    let (in_tx, mut in_rx) = mpsc::channel(4096);
    let mut links: Vec<Link> = Vec::new();
    for (i, spec) in opts.links.iter().enumerate() {
        links.push(link::open(spec.clone(), i, in_tx.clone()).await?);
    }
    drop(in_tx);
    eprintln!(
        "sans: running {} ({}x real time) as system {} component {} on {} link(s); parameters in {}",
        opts.scenario,
        opts.speedup,
        component.id.system_id,
        component.id.component_id,
        links.len(),
        opts.param_file.display()
    );

    let boot = Instant::now();
    let mut ticker = tokio::time::interval(TICK);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut measurements = Vec::with_capacity(8);
    let dt_s = prepared.sim.dt_s();
    let mut sim_t_s = 0.0;
    // Ctrl-C, or SIGTERM from a service manager: both stop cleanly with the parameters saved.
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .map_err(StartError::Runtime)?;
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);

    let send = |component: &mut Component, links: &[Link], out: Vec<(Dest, MavMessage)>| {
        for (dest, msg) in out {
            let frame: Arc<[u8]> = encode(component.next_header(), &msg).into();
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

    loop {
        tokio::select! {
            _ = ticker.tick() => {
                let now = boot.elapsed();
                let target_s = now.as_secs_f64() * opts.speedup;
                let end_s = opts.duration_s.unwrap_or(f64::INFINITY);
                // Bounded catch-up: at most 10 s of simulation per tick, so a stalled machine
                // never makes the core unresponsive.
                let mut steps = 0;
                while sim_t_s < target_s.min(end_s) && steps < 1000 {
                    measurements.clear();
                    prepared.sim.step(&mut measurements);
                    for m in &measurements {
                        if let Sample::Gps(fix) = &m.sample {
                            component.note_gps(*fix, m.t_s);
                        }
                        filter.handle(m);
                    }
                    sim_t_s += dt_s;
                    steps += 1;
                }
                let nav = filter.state();
                let out = component.tick(now.as_micros() as u64, &nav);
                send(&mut component, &links, out);
                if sim_t_s >= end_s {
                    break;
                }
            }
            incoming = in_rx.recv() => {
                let Some(inc) = incoming else { break };
                let now_us = boot.elapsed().as_micros() as u64;
                let nav = filter.state();
                let (out, effects) = component.handle(&inc.header, &inc.msg, inc.link, now_us, &nav);
                send(&mut component, &links, out);
                for e in effects {
                    match e {
                        Effect::ParamsChanged => {
                            filter.set_config(prepared.config_for(&component.params));
                            save(&param_file, &mut component);
                        }
                        Effect::SaveParams => save(&param_file, &mut component),
                        Effect::LoadParams => {
                            load(&mut component, false);
                            filter.set_config(prepared.config_for(&component.params));
                        }
                        Effect::RestartFilter => {
                            filter = ComplementaryFilter::new(prepared.config_for(&component.params));
                            component.say(MavSeverity::MAV_SEVERITY_NOTICE, "filter restarted");
                        }
                        Effect::CalibrateGyros => {
                            filter.begin_calibration();
                            component.say(MavSeverity::MAV_SEVERITY_NOTICE, "gyro calibration: hold still");
                        }
                    }
                }
            }
            _ = &mut ctrl_c => break,
            _ = sigterm.recv() => break,
        }
    }
    save(&param_file, &mut component);
    let c = filter.state().counters;
    let dropped: u64 = links
        .iter()
        .map(|l| {
            l.stats
                .dropped_frames
                .load(std::sync::atomic::Ordering::Relaxed)
        })
        .sum();
    eprintln!(
        "sans: stopped after {:.1} s simulated; parameters saved; inputs rejected {}; frames dropped on full link queues {}",
        sim_t_s,
        c.total_rejected(),
        dropped
    );
    Ok(())
}

fn save(file: &ParamFile, component: &mut Component) {
    if let Err(e) = file.save(&component.params) {
        eprintln!(
            "sans: parameters not saved to {}: {e}; the old file is intact",
            file.path.display()
        );
        component.say(
            MavSeverity::MAV_SEVERITY_ERROR,
            "params not saved: old file kept",
        );
    }
}
