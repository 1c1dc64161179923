//! `sans run`, the main job: the real-time loop around the [`unit::Unit`], which owns the
//! pipeline (the [`Runner`](crate::replay::Runner): decoders -> filter -> rows), its source
//! (real inputs, or the simulation paced at real time × speedup), the MAVLink component, the
//! parameter layers and their file, the recording and `--out`, signing and the web page. This
//! file starts it and runs its loop: the clock ticks, sensor bytes and MAVLink messages arrive,
//! and each is one call into the unit. Links and inputs are tasks of their own that it talks to
//! through bounded queues, so a slow or absent peer never stalls the filter.
//!
//! ```text
//! sim (real time × speedup) --Measurement--+
//! inputs --bytes--> decoders --Measurement--+--> Runner (filter, rows) --NavState--> component.tick --> every link
//! links --Incoming--> component.handle --> replies, effects (params -> runner, param file)
//! ```

mod unit;

use crate::config::Config;
use crate::inputs::Source;
use crate::link::{self, Chunk, Link, LinkSpec, Sink};
use crate::mavlink::component::Identity;
use std::path::PathBuf;
use std::time::Duration;
use tokio::sync::mpsc;
use unit::Unit;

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
    /// Stop after this many seconds of the unit's own data: simulated seconds with the
    /// simulation, seconds since the start (the inputs' arrival clock) with real sensors;
    /// `None`: run until Ctrl-C.
    pub duration_s: Option<f64>,
    pub links: Vec<LinkSpec>,
    pub identity: Identity,
    pub config: Option<PathBuf>,
    pub param_file: PathBuf,
    /// Record every input to this file (the simulation's sensors as the bytes of
    /// `sans sim --record`), for `sans replay`.
    pub record: Option<PathBuf>,
    /// Write the output rows here as they come (with the simulation, the truth beside them, as
    /// `sans sim --out` writes them).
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

// Long (84 lines): the links opened, then the select! loop whose arms are one call each into
// the Unit; the loop and what it selects on read best together.
async fn run_async(opts: RunOptions) -> Result<(), StartError> {
    let config = match &opts.config {
        Some(path) => Config::load(path)?,
        None => Config::default(),
    };
    // The unit's clock, and the UTC time its recording and filter are dated by.
    let boot = std::time::Instant::now();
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
    let mut inputs_open = !inputs.is_empty();

    let (mut unit, mut web_in) = Unit::start(&opts, config, links, inputs, (boot, utc_at_start_s))?;
    let mut ticker = tokio::time::interval(TICK);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    // Ctrl-C, or SIGTERM from a service manager: both stop cleanly with the parameters saved.
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .map_err(StartError::Runtime)?;
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    loop {
        tokio::select! {
            _ = ticker.tick() => if unit.tick() { break },
            chunk = chunk_rx.recv(), if inputs_open => match chunk {
                Some(chunk) => unit.chunk(chunk),
                // Every input task gone (cannot happen while their handles live).
                None => inputs_open = false,
            },
            incoming = crate::web::next_incoming(&mut in_rx, &mut web_in, unit.target(), unit.texts_said()) => match incoming {
                Some(inc) => unit.incoming(inc, web_in.as_mut()),
                None => break,
            },
            _ = &mut ctrl_c => break,
            _ = sigterm.recv() => break,
        }
    }
    unit.stop()
}

/// Starts the web page, if asked; the default address only warns when it is taken (another
/// unit may be serving there), an address the user gave stops the start.
fn start_web(
    opts: &RunOptions,
    config: &Config,
    simulated: bool,
) -> Result<Option<(crate::web::WebCore, crate::web::WebIn)>, StartError> {
    let Some((addr, explicit)) = opts.http else {
        return Ok(None);
    };
    let describe = if simulated {
        format!("simulation {} ({}x real time)", opts.scenario, opts.speedup)
    } else {
        format!("{} real input(s)", config.inputs.len())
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
