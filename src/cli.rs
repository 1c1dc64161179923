//! The command line: the clap definitions, and [`error_line`], a parse error as one line. What
//! each value must be is said by its parser ([`seconds`], [`whole`], ...), whose refusal
//! [`error_line`] turns into `--NAME 'VALUE' is not …`.

use clap::{Args, Parser, Subcommand, ValueEnum};

/// Any finite or infinite number (ranges are checked where the value is used, with the reason).
pub fn number(s: &str) -> Result<f64, String> {
    s.trim().parse().map_err(|_| "a number".to_string())
}

/// A number of seconds.
pub fn seconds(s: &str) -> Result<f64, String> {
    s.trim()
        .parse()
        .map_err(|_| "a number of seconds".to_string())
}

/// A whole number >= 0 (a seed, a count).
pub fn whole(s: &str) -> Result<u64, String> {
    s.trim()
        .parse()
        .map_err(|_| format!("a whole number from 0 to {}", u64::MAX))
}

/// A count of threads.
pub fn threads(s: &str) -> Result<usize, String> {
    s.trim()
        .parse()
        .map_err(|_| "a whole number of threads (1 or more)".to_string())
}

/// A MAVLink system or component id.
pub fn mavlink_id(s: &str) -> Result<u8, String> {
    s.trim()
        .parse()
        .map_err(|_| "a whole number from 1 to 255".to_string())
}

/// An address and port to listen on.
pub fn socket_addr(s: &str) -> Result<std::net::SocketAddr, String> {
    s.trim()
        .parse()
        .map_err(|_| "ADDR:PORT (an IP address and a port, e.g. 127.0.0.1:8750)".to_string())
}

/// What `sans sim` and `sans replay` change of a run.
#[derive(Debug, Args)]
pub struct Overrides {
    /// A TOML configuration file whose [params] are applied before --set (see configs/).
    #[arg(long, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// Set a parameter, NAME=VALUE (repeatable; see `sans params`; K1 is short for SANS_K1).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    pub sets: Vec<String>,
    /// Withhold GPS from the filter in this window, START_S:END_S: simulated time, or seconds
    /// from a log's first fix (repeatable).
    #[arg(long = "gps-outage", value_name = "START_S:END_S")]
    pub gps_outages: Vec<String>,
}

/// What kind of file `sans replay` reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LogFormat {
    /// A recording, an NMEA 0183 log or a .tlog, told apart by content.
    Auto,
    /// A BROAD IMU recording (CSV).
    Broad,
}

/// What `sans tune` minimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TuneObjective {
    /// Dead reckoning with GPS withheld: mean error at the first fix after each window, m.
    Dr,
    /// RMS total attitude error against --reference, deg.
    Attitude,
}

const TUNE_HELP: &str = "\
Objectives:
  dr        GPS withheld in each window (--outage, or back-to-back --dr-windows from
            --dr-start); the error is the horizontal distance from the estimate, carried to
            the fix's time, to the first logged fix used after the window; the mean over
            the windows, m.
  attitude  The RMS over the output rows from SANS_CAL_S on (inside the reference's span)
            of the total rotation angle between the filter's attitude and the reference's
            (roll and pitch interpolated linearly, yaw across its wrap), deg.

Values are searched inside their registry ranges (value = min + (max - min) * logistic(u));
the result is rounded to 4 significant digits and kept only if it beats the start.
The search is deterministic: the same log and arguments give the same gains.";

#[derive(Debug, Parser)]
#[command(
    name = "sans",
    version,
    about = "SANS: a navigation unit for small autonomous underwater vehicles"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a scenario offline through the filter, as fast as the machine allows, to a CSV.
    Sim(SimArgs),
    /// The main job: the unit as a MAVLink component, on the real sensors of the config's
    /// [[input]] tables, or on its built-in simulation in real time when there are none.
    Run(RunArgs),
    /// Replay a log through the filter as fast as the machine allows: a recording of
    /// `sans run --record`, an NMEA 0183 log, or a MAVLink telemetry log (.tlog); or, with
    /// `--format broad`, a BROAD IMU recording (CSV) to its orientation estimates.
    Replay(ReplayArgs),
    /// Both filters side by side, on the same inputs, as one markdown table on standard output:
    /// every scenario over seeds (attitude, heading, dead reckoning, current, the Kalman
    /// filter's 1σ honesty), the real NMEA logs' dead-reckoning windows, the BROAD recordings
    /// with the published peers' figures.
    #[command(after_long_help = sans::compare::METRICS)]
    Compare(CompareArgs),
    /// Calibrate the compass's deviation table, a magnetometer's hard and soft iron, or the
    /// gyro biases from your own data (the paper's section III.C), each in the format the unit
    /// loads.
    Calibrate {
        #[command(subcommand)]
        what: Calibrate,
    },
    /// Draw a run's CSV (of `sans sim` or `sans replay`) as figures like the paper's, PNG and
    /// SVG: the north/east track, heading, current, attitude and horizontal error. Figures
    /// whose columns the CSV lacks are skipped with a note; the files written are listed.
    Plot(PlotArgs),
    /// Find the gains that minimise an error on a log (a recording, an NMEA 0183 log, a .tlog)
    /// with Nelder-Mead: the dead-reckoning error with GPS withheld, or the attitude error
    /// against a reference. Prints the gains and the error before and after.
    #[command(after_long_help = TUNE_HELP)]
    Tune(TuneArgs),
    /// List the scenarios, one line each.
    Scenarios,
    /// List every parameter with its default, range, unit and description.
    Params(ParamsArgs),
}

/// `sans sim`'s arguments.
#[derive(Debug, Args)]
pub struct SimArgs {
    /// A scenario name (see `sans scenarios`).
    pub scenario: String,
    /// Seed of every random error; the same seed gives the same output, bit for bit.
    #[arg(long, default_value_t = 1, value_name = "N", value_parser = whole, allow_negative_numbers = true)]
    pub seed: u64,
    /// Simulated seconds (default: the scenario's own length).
    #[arg(long, value_name = "SECONDS", value_parser = seconds, allow_negative_numbers = true)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub overrides: Overrides,
    /// The output CSV ("-" for standard output).
    #[arg(long, value_name = "FILE.csv", required_unless_present = "record")]
    pub out: Option<String>,
    /// Also write the simulated sensors' output as a SANS-RECORD recording (the line
    /// protocol for the IMU, compass, water speed and depth; NMEA ZDA and GGA for GPS), for
    /// `sans replay` and `sans tune`. Every fix is recorded, --gps-outage or not.
    #[arg(long, value_name = "FILE")]
    pub record: Option<std::path::PathBuf>,
}

/// `sans run`'s arguments.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// A TOML configuration file: its [[input]] tables are the real sensors, its [params]
    /// are applied before the saved parameters and --set.
    #[arg(long, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// Set a parameter for this run, NAME=VALUE (repeatable; K1 is short for SANS_K1):
    /// over --config and over the values saved in --param-file, but not saved itself (a
    /// later PARAM_SET of the same name wins, and is saved).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    pub sets: Vec<String>,
    /// A MAVLink link (repeatable): udpout:HOST:PORT, udpin:ADDR:PORT, tcpin:ADDR:PORT,
    /// tcpout:HOST:PORT, serial:DEVICE:BAUD. Default: udpout:127.0.0.1:14550 (QGroundControl).
    #[arg(long = "link", value_name = "URL")]
    pub links: Vec<String>,
    /// The scenario to simulate when the config has no [[input]] tables (default:
    /// auv-survey; see `sans scenarios`).
    #[arg(long, value_name = "SCENARIO")]
    pub sim: Option<String>,
    /// Seed of the simulation (default 1).
    #[arg(long, value_name = "N", value_parser = whole, allow_negative_numbers = true)]
    pub seed: Option<u64>,
    /// Simulated seconds per wall-clock second (default 1).
    #[arg(long, value_name = "X", value_parser = number, allow_negative_numbers = true)]
    pub speedup: Option<f64>,
    /// Stop after this many seconds of the unit's own data: simulated seconds with the
    /// simulation (as `sans sim --duration`), seconds since the start with real sensors
    /// (default: until Ctrl-C).
    #[arg(long, value_name = "SECONDS", value_parser = seconds, allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Pose as the vehicle (system 1, component 1, MAV_AUTOPILOT_GENERIC, MAV_TYPE_SUBMARINE)
    /// so that a ground station with no autopilot shows it. The default.
    #[arg(long, conflicts_with = "peripheral")]
    pub standalone: bool,
    /// A component beside an autopilot: MAV_AUTOPILOT_INVALID, MAV_TYPE_IMU, the autopilot's
    /// system id (latched from its heartbeat unless --sysid is given).
    #[arg(long)]
    pub peripheral: bool,
    /// System id (1-255).
    #[arg(long, value_name = "N", value_parser = mavlink_id, allow_negative_numbers = true)]
    pub sysid: Option<u8>,
    /// Component id in peripheral mode (default 200, MAV_COMP_ID_IMU; never 1).
    #[arg(long, value_name = "N", value_parser = mavlink_id, allow_negative_numbers = true)]
    pub compid: Option<u8>,
    /// Where the values set through MAVLink are kept, over --config and the defaults; only
    /// those, so a changed --config takes effect (default:
    /// ~/.local/state/sans/params.toml).
    #[arg(long, value_name = "FILE")]
    pub param_file: Option<std::path::PathBuf>,
    /// Record every input as received, for `sans replay` (with the simulation, its sensors'
    /// bytes, as `sans sim --record` writes them).
    #[arg(long, value_name = "FILE")]
    pub record: Option<std::path::PathBuf>,
    /// Write the output rows as they come, as `sans replay` does (with the simulation, the
    /// truth beside them, as `sans sim --out` does).
    #[arg(long, value_name = "FILE.csv")]
    pub out: Option<std::path::PathBuf>,
    /// Serve the unit's web page here (default 127.0.0.1:8750, this machine only; an
    /// address beyond loopback shows the page and its parameter writes to that network).
    #[arg(long, value_name = "ADDR:PORT", value_parser = socket_addr, conflicts_with = "no_http")]
    pub http: Option<std::net::SocketAddr>,
    /// Do not serve the web page.
    #[arg(long)]
    pub no_http: bool,
    /// Print the web page's write token and exit: with a [signing] key in --config, a
    /// parameter write over HTTP needs it (SHA-256 of "sans-http-token:" and the key).
    #[arg(long)]
    pub print_http_token: bool,
}

/// `sans replay`'s arguments.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The log (its kind is told from its content, unless --format says it).
    #[arg(value_name = "LOG")]
    pub log: std::path::PathBuf,
    /// `auto`: a recording, an NMEA log or a .tlog, told by content. `broad`: a CSV in the
    /// layout of tests/data/broad/ (where tools/fetch-data.sh puts the BROAD trials;
    /// columns by header name: t_s, gyr_*_rad_s, acc_*_m_s2, mag_*_ut, optionally opt_q*
    /// and movement), IMU axes z up, turned into body FRD by 180° about x; parameters start from a magnetic-north frame
    /// (SANS_DECL_AUTO=0, SANS_DECL_DEG=0, SANS_DEV_EN=0) under --config and --set; --out
    /// writes t_s,qw,qx,qy,qz per sample, sensor to ENU, for broad_error.py; with truth the
    /// BROAD RMSEs are printed.
    #[arg(long, value_enum, default_value_t = LogFormat::Auto)]
    pub format: LogFormat,
    #[command(flatten)]
    pub overrides: Overrides,
    /// The output CSV ("-" for standard output).
    #[arg(long, value_name = "FILE.csv")]
    pub out: Option<String>,
    /// Dead-reckoning evaluation: withhold GPS in back-to-back windows of this many seconds,
    /// each replayed on its own, and print the filter's and plain dead reckoning's error at
    /// the end of each (a CSV table on standard output).
    #[arg(long, value_name = "SECONDS", value_parser = seconds, allow_negative_numbers = true)]
    pub dr_windows: Option<f64>,
    /// With --dr-windows: where the first window starts, s on the log's clock (an NMEA
    /// log's from its first fix; default 300: the filter needs GPS first to learn the
    /// current).
    #[arg(long, value_name = "SECONDS", value_parser = seconds, allow_negative_numbers = true)]
    pub dr_start: Option<f64>,
}

/// `sans compare`'s arguments.
#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Seeds 1..=N of every scenario (Monte Carlo).
    #[arg(long, default_value_t = 10, value_name = "N", value_parser = whole, allow_negative_numbers = true)]
    pub seeds: u64,
    /// The scenarios, comma-separated (default: every one; see `sans scenarios`).
    #[arg(long, value_delimiter = ',', value_name = "NAME,...")]
    pub scenarios: Vec<String>,
    /// Simulated seconds of every scenario (default: each one's own length).
    #[arg(long, value_name = "SECONDS", value_parser = seconds, allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// The data directory, holding nmea/ and broad/ (default: $SANS_DATA when set, else
    /// tests/data in the current directory, i.e. the repository's when run from its root;
    /// tools/fetch-data.sh puts the BROAD trials there).
    #[arg(long, value_name = "DIR")]
    pub data: Option<std::path::PathBuf>,
    /// An NMEA log (repeatable; default: every DATA/nmea/*.nmea, DATA as for --data).
    #[arg(long, value_name = "FILE")]
    pub nmea_log: Vec<std::path::PathBuf>,
    /// The directory of the nine BROAD trials (default: DATA/broad, DATA as for --data).
    #[arg(long, value_name = "DIR")]
    pub broad_dir: Option<std::path::PathBuf>,
    /// Leave the NMEA log out.
    #[arg(long, conflicts_with = "nmea_log")]
    pub no_nmea: bool,
    /// Leave the BROAD recordings out.
    #[arg(long, conflicts_with = "broad_dir")]
    pub no_broad: bool,
    /// Worker threads (default: the machine's cores).
    #[arg(long, value_name = "N", value_parser = threads, allow_negative_numbers = true)]
    pub threads: Option<usize>,
    /// A TOML configuration whose [params] apply to every source (after the scenario's, the
    /// log's or BROAD's own), before --set; SANS_FILTER is then set to 0 and to 1.
    #[arg(long, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// Set a parameter for every source, NAME=VALUE (repeatable; K1 is short for SANS_K1).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    pub sets: Vec<String>,
}

/// `sans plot`'s arguments.
#[derive(Debug, Args)]
pub struct PlotArgs {
    /// The CSV (columns by header name, as `sans sim --out` and `sans replay --out` write
    /// them; see docs/cli.md).
    #[arg(value_name = "RUN.csv")]
    pub csv: std::path::PathBuf,
    /// The directory for the figures (created if need be).
    #[arg(long, value_name = "DIR")]
    pub out: std::path::PathBuf,
}

/// `sans params`'s arguments.
#[derive(Debug, Args)]
pub struct ParamsArgs {
    /// Print a configuration file of every default instead (as configs/default.toml).
    #[arg(long)]
    pub toml: bool,
    /// Print the Markdown reference page instead (as docs/parameters.md).
    #[arg(long, conflicts_with = "toml")]
    pub markdown: bool,
}

/// `sans tune`'s arguments.
#[derive(Debug, Args)]
pub struct TuneArgs {
    /// The log, as `sans replay` reads it.
    #[arg(value_name = "LOG")]
    pub log: std::path::PathBuf,
    /// What to minimise: `dr`, the mean dead-reckoning error (m) at the first fix after
    /// each window without GPS; `attitude`, the RMS total attitude error (deg) against
    /// --reference.
    #[arg(long, value_enum, default_value_t = TuneObjective::Dr)]
    pub objective: TuneObjective,
    /// Withhold GPS in this window, START_S:END_S, s on the log's clock (repeatable; all in
    /// one replay). Without it, --dr-windows.
    #[arg(long = "outage", value_name = "START_S:END_S")]
    pub outages: Vec<String>,
    /// Without --outage: back-to-back windows of this many seconds, each replayed on its
    /// own, as `sans replay --dr-windows` (default 192).
    #[arg(long, value_name = "SECONDS", value_parser = seconds, allow_negative_numbers = true)]
    pub dr_windows: Option<f64>,
    /// Without --outage: where the first window starts, s on the log's clock (an NMEA log's
    /// from its first fix; default 300).
    #[arg(long, value_name = "SECONDS", value_parser = seconds, allow_negative_numbers = true)]
    pub dr_start: Option<f64>,
    /// The reference attitude of --objective attitude: a CSV with t_s and roll_deg,
    /// pitch_deg, yaw_deg (or the true_* columns of a `sans sim --out` CSV).
    #[arg(long, value_name = "FILE.csv")]
    pub reference: Option<std::path::PathBuf>,
    /// The parameters to tune, comma-separated registry names (K1 is short for SANS_K1).
    /// Default: K3,K4 for dr (the paper's bench gains), K1,K2 for attitude (the tilt table's
    /// and the compass's).
    #[arg(long, value_delimiter = ',', value_name = "K1,K2,...")]
    pub tune: Vec<String>,
    /// Nelder-Mead iterations at most (each replays the log once to three times).
    #[arg(long, value_name = "N", default_value_t = sans::tune::DEFAULT_MAX_ITERS, value_parser = whole, allow_negative_numbers = true)]
    pub max_iters: u64,
    /// Write the tuned parameters to this file in the [params] format of --config.
    #[arg(long, value_name = "FILE")]
    pub write_params: Option<std::path::PathBuf>,
    /// A TOML configuration whose [params] apply after the log's own, before --set.
    #[arg(long, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// Set a parameter, NAME=VALUE (repeatable; K1 is short for SANS_K1): the tuning starts
    /// from these values.
    #[arg(long = "set", value_name = "NAME=VALUE")]
    pub sets: Vec<String>,
}

/// What `sans calibrate` calibrates.
#[derive(Debug, Subcommand)]
pub enum Calibrate {
    /// The compass deviation table SANS_DEV_000..350 (magnetic = reading + deviation), fitted as
    /// A + B sin ψ + C cos ψ + D sin 2ψ + E cos 2ψ of the reading ψ: from a swing (a CSV with
    /// columns reference_deg, the magnetic heading of a transit or pelorus, and compass_deg,
    /// what the compass read), or with --from-gps from any log `sans replay` reads, against GPS
    /// course over ground at speed (which includes leeway and the current's set).
    Compass(CompassArgs),
    /// Hard and soft iron of a magnetometer from an ellipsoid fit of raw readings taken while
    /// turning it through every orientation: a CSV with columns mx,my,mz (any one unit) or
    /// BROAD's mag_x_ut,mag_y_ut,mag_z_ut. Prints the hard_iron and soft_iron keys of its
    /// [[input]] table (corrected = soft_iron · (raw − hard_iron), sensor axes).
    Mag(MagArgs),
    /// Gyro biases from a recording at rest: any log `sans replay` reads with IMU samples
    /// (body axes), or a CSV with t_s,gx,gy,gz[,ax,ay,az] (rad/s, m/s²) or BROAD's columns
    /// (sensor axes). Refused when the rates or the specific force say it moved.
    Gyro(GyroArgs),
}

/// `sans calibrate compass`'s arguments.
#[derive(Debug, Args)]
pub struct CompassArgs {
    /// The swing CSV, or with --from-gps the log.
    #[arg(value_name = "FILE")]
    pub file: std::path::PathBuf,
    /// Compare the log's compass readings with GPS course over ground.
    #[arg(long)]
    pub from_gps: bool,
    /// --from-gps: fixes slower over ground than this are not used, m/s (default 1).
    #[arg(long, value_name = "M_S", value_parser = number, allow_negative_numbers = true)]
    pub min_speed: Option<f64>,
    /// --from-gps: fixes whose course turns faster than this are not used, deg/s
    /// (default 3).
    #[arg(long, value_name = "DEG_S", value_parser = number, allow_negative_numbers = true)]
    pub max_turn: Option<f64>,
    /// --from-gps: the magnetic declination, degrees east (default: the heading sentence's
    /// variation, else the World Magnetic Model at the fix's position and date).
    #[arg(long, value_name = "DEG", value_parser = number, allow_negative_numbers = true)]
    pub decl_deg: Option<f64>,
    /// --from-gps: a config whose first NMEA [[input]] mounts an NMEA log's instruments (as
    /// for `sans replay`).
    #[arg(long, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// Write SANS_DEV_EN = 1 and the table into this config file ([params], as --config
    /// loads it; an existing config keeps its other values).
    #[arg(long, value_name = "FILE")]
    pub write_params: Option<std::path::PathBuf>,
}

/// `sans calibrate mag`'s arguments.
#[derive(Debug, Args)]
pub struct MagArgs {
    /// The CSV of raw readings.
    #[arg(value_name = "RAW.csv")]
    pub file: std::path::PathBuf,
    /// Also write the snippet to this file.
    #[arg(long, value_name = "FILE")]
    pub write: Option<std::path::PathBuf>,
}

/// `sans calibrate gyro`'s arguments.
#[derive(Debug, Args)]
pub struct GyroArgs {
    /// The recording.
    #[arg(value_name = "LOG")]
    pub log: std::path::PathBuf,
    /// A config whose [params] give SANS_CAL_S (the unit's own calibration at rest).
    #[arg(long, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
}

/// The words that name the command being parsed ("sans", "sans sim", "sans calibrate compass"),
/// read from the arguments as clap would, and that command's definition.
fn command_of(args: &[String]) -> (String, clap::Command) {
    use clap::CommandFactory;
    let mut cmd = Cli::command();
    cmd.build();
    let mut words = vec!["sans".to_string()];
    for a in args.iter().skip(1) {
        match cmd.find_subcommand(a) {
            Some(sub) if !a.starts_with('-') => {
                words.push(a.clone());
                let sub = sub.clone();
                cmd = sub;
            }
            _ => break,
        }
    }
    (words.join(" "), cmd)
}

/// `--out <FILE.csv>` as the user types it: `--out FILE.csv`; `<LOG>`: `LOG`.
fn plain(arg: &str) -> String {
    arg.replace(['<', '>'], "")
}

/// The option's name alone (`--out`), or the positional's (`LOG`).
fn flag(arg: &str) -> String {
    plain(arg).split(' ').next().unwrap_or("").to_string()
}

/// The first sentence of an argument's help, lower-cased at its start, as a gloss.
fn gloss(cmd: &clap::Command, arg: &str) -> Option<String> {
    let f = flag(arg);
    let a = cmd.get_arguments().find(|a| match f.strip_prefix("--") {
        Some(long) => a.get_long() == Some(long),
        None => {
            a.is_positional()
                && a.get_value_names()
                    .and_then(|v| v.first())
                    .is_some_and(|v| v.as_str() == f)
        }
    })?;
    let help = a.get_help()?.to_string();
    let first = help.split(". ").next()?.trim_end_matches('.').to_string();
    let mut c = first.chars();
    let head = c.next()?;
    Some(format!("{}{}", head.to_lowercase(), c.as_str()))
}

/// The subcommands of `cmd`, without clap's `help`.
fn subcommands(cmd: &clap::Command) -> Vec<String> {
    cmd.get_subcommands()
        .map(|s| s.get_name().to_string())
        .filter(|n| n != "help")
        .collect()
}

/// A value of a parse error's context, as strings (none when clap gave none).
fn context(e: &clap::Error, k: clap::error::ContextKind) -> Vec<String> {
    use clap::error::ContextValue;
    match e.get(k) {
        Some(ContextValue::String(s)) => vec![s.clone()],
        Some(ContextValue::Strings(v)) => v.clone(),
        Some(ContextValue::StyledStr(s)) => vec![s.to_string()],
        Some(ContextValue::StyledStrs(v)) => v.iter().map(|s| s.to_string()).collect(),
        _ => Vec::new(),
    }
}

/// The first value of a parse error's context, or "".
fn context_one(e: &clap::Error, k: clap::error::ContextKind) -> String {
    context(e, k).into_iter().next().unwrap_or_default()
}

/// A parse error of clap as the one line `sans` prints after `sans: error: `: what is wrong,
/// naming the argument, and what would work. `args` are the program's arguments.
pub fn error_line(e: &clap::Error, args: &[String]) -> String {
    use clap::error::{ContextKind, ErrorKind};
    let (name, cmd) = command_of(args);
    let help = format!("`{name} --help`");
    match e.kind() {
        ErrorKind::UnknownArgument => unknown_argument(e, &name, &help),
        ErrorKind::InvalidSubcommand => unknown_command(e, &name, &cmd),
        ErrorKind::MissingSubcommand | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            format!(
                "{name} needs a command: {} ({help} says what each does)",
                subcommands(&cmd).join(", ")
            )
        }
        ErrorKind::MissingRequiredArgument => missing_required(e, &name, &cmd, &help),
        ErrorKind::ArgumentConflict => {
            let a = context_one(e, ContextKind::InvalidArg);
            let b = context_one(e, ContextKind::PriorArg);
            if b.is_empty() || flag(&a) == flag(&b) {
                format!("{} is given more than once; give it once", flag(&a))
            } else {
                format!(
                    "{} cannot be used with {}; give one of them",
                    flag(&a),
                    flag(&b)
                )
            }
        }
        ErrorKind::InvalidValue => invalid_value(e),
        ErrorKind::ValueValidation => {
            let arg = context_one(e, ContextKind::InvalidArg);
            let value = context_one(e, ContextKind::InvalidValue);
            let why = std::error::Error::source(e)
                .map(|s| s.to_string())
                .unwrap_or_else(|| "valid".to_string());
            format!("{} '{value}' is not {why}", flag(&arg))
        }
        ErrorKind::InvalidUtf8 => format!("an argument of {name} is not valid UTF-8"),
        _ => {
            // Kinds the definitions above cannot produce; clap's own first line, without its
            // "error: ".
            let text = e.render().to_string();
            let first = text.lines().next().unwrap_or("").trim();
            format!(
                "{} (see {help})",
                first.strip_prefix("error: ").unwrap_or(first)
            )
        }
    }
}

/// An option or argument `name` does not take, with clap's suggestions and where to look.
fn unknown_argument(e: &clap::Error, name: &str, help: &str) -> String {
    use clap::error::ContextKind;
    let arg = context_one(e, ContextKind::InvalidArg);
    let mut hints: Vec<String> = context(e, ContextKind::SuggestedArg)
        .into_iter()
        .map(|s| format!("did you mean '{s}'?"))
        .collect();
    hints.extend(context(e, ContextKind::Suggested));
    if arg.starts_with('-') {
        hints.push(format!("{help} lists the options"));
        format!("unknown option '{arg}' for {name} ({})", hints.join(" "))
    } else {
        hints.push(format!("{help} says what it takes"));
        format!(
            "unexpected argument '{arg}' for {name} ({})",
            hints.join(" ")
        )
    }
}

/// A command that `name` does not have, with the ones it has.
fn unknown_command(e: &clap::Error, name: &str, cmd: &clap::Command) -> String {
    use clap::error::ContextKind;
    let bad = context_one(e, ContextKind::InvalidSubcommand);
    let mut hints: Vec<String> = context(e, ContextKind::SuggestedSubcommand)
        .into_iter()
        .map(|s| format!("did you mean '{s}'?"))
        .collect();
    hints.push(format!("the commands are {}", subcommands(cmd).join(", ")));
    let of = if name == "sans" {
        String::new()
    } else {
        format!(" for {name}")
    };
    format!("unknown command '{bad}'{of} ({})", hints.join(" "))
}

/// The arguments `name` needs and did not get, each with its help's first sentence.
fn missing_required(e: &clap::Error, name: &str, cmd: &clap::Command, help: &str) -> String {
    use clap::error::ContextKind;
    let wanted: Vec<String> = context(e, ContextKind::InvalidArg)
        .iter()
        .map(|a| {
            let extra = match (name, flag(a).as_str()) {
                // `--record` alone is a run too: the recording without the CSV.
                ("sans sim", "--out") => ", or --record FILE",
                _ => "",
            };
            match gloss(cmd, a) {
                Some(g) => format!("{}, {g}{extra}", plain(a)),
                None => format!("{}{extra}", plain(a)),
            }
        })
        .collect();
    format!("{name} needs {}; see {help}", wanted.join("; and "))
}

/// A value outside an option's choices (with clap's suggestion), or an option without its
/// value.
fn invalid_value(e: &clap::Error) -> String {
    use clap::error::ContextKind;
    let arg = context_one(e, ContextKind::InvalidArg);
    let value = context_one(e, ContextKind::InvalidValue);
    let valid = context(e, ContextKind::ValidValue);
    let what = plain(&arg);
    let value_name = what.split_once(' ').map(|(_, v)| v.to_string());
    if value.is_empty() && valid.is_empty() {
        match value_name {
            Some(v) => format!("{} needs a value, {v}", flag(&arg)),
            None => format!("{} needs a value", flag(&arg)),
        }
    } else {
        let mut line = format!(
            "{} '{value}' is not one of: {}",
            flag(&arg),
            valid.join(", ")
        );
        if let Some(s) = context(e, ContextKind::SuggestedValue).first() {
            line += &format!(" (did you mean '{s}'?)");
        }
        line
    }
}
