//! Reference outputs: the behaviour frozen before the tree is redesigned (issue 17, item 1).
//!
//! Each case runs the release binary (or, for the MAVLink stream, the library's component on the
//! simulation) and compares its whole output, bit for bit, with `tests/reference/CASE.txt`. That
//! file holds the output's SHA-256 and line count, then every `SAMPLE_EVERY`-th line of it, so a
//! difference is shown as the first sampled line that changed, not only as a hash.
//!
//! A change that is meant to change outputs (a filter's model, a default) regenerates them with
//! `SANS_BLESS_REFERENCE=1 cargo test --release --test all reference` and says in its commit
//! message which cases changed and why; a refactor leaves every file as it is.

use sans::mavlink::component::{Component, Identity};
use sans::mavlink::frame::encode;
use sans::measurement::Sample;
use sans::offline::{prepare, RunRequest, SimSource};
use sans::replay::Runner;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::process::Command;

/// One line in this many is kept in the reference file (and the header and the last line), when
/// an output has more than 500 (a shorter one is kept whole).
const SAMPLE_EVERY: usize = 250;

/// Lowercase hex SHA-256.
fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn reference_path(case: &str) -> PathBuf {
    root().join("tests/reference").join(format!("{case}.txt"))
}

/// The reference file's text for an output: hash, count, sampled lines.
fn summarize(output: &[u8], sample_every: usize) -> String {
    let text = String::from_utf8_lossy(output);
    let lines: Vec<&str> = text.lines().collect();
    let mut s = format!(
        "sha256 {}\nbytes {}\nlines {}\n",
        sha256_hex(output),
        output.len(),
        lines.len()
    );
    for (i, l) in lines.iter().enumerate() {
        if lines.len() <= 500 || i % sample_every == 0 || i + 1 == lines.len() {
            s.push_str(&format!("{i}: {l}\n"));
        }
    }
    s
}

/// Compares an output with its reference, or writes the reference when blessing.
fn check(case: &str, output: &[u8], sample_every: usize) {
    let path = reference_path(case);
    let now = summarize(output, sample_every);
    if std::env::var_os("SANS_BLESS_REFERENCE").is_some_and(|v| !v.is_empty()) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &now).unwrap();
        return;
    }
    let was = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e}; generate it with SANS_BLESS_REFERENCE=1 cargo test --release --test all reference",
            path.display()
        )
    });
    if was == now {
        return;
    }
    let first_diff = was
        .lines()
        .zip(now.lines())
        .find(|(a, b)| a != b)
        .map(|(a, b)| format!("reference: {a}\n      now: {b}"))
        .unwrap_or_else(|| "one file is a prefix of the other".into());
    panic!(
        "{case}: the output differs from {}\n{first_diff}\n(an intended change: bless with \
         SANS_BLESS_REFERENCE=1 and name it in the commit)",
        path.display()
    );
}

/// The binary's standard output and standard error, run from the repository's root with
/// relative paths so that no absolute path of this machine enters an output.
fn sans(args: &[&str]) -> Vec<u8> {
    let out = Command::new(env!("CARGO_BIN_EXE_sans"))
        .args(args)
        .current_dir(root())
        .output()
        .expect("sans runs");
    assert!(
        out.status.success(),
        "sans {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut all = out.stdout;
    all.extend_from_slice(b"--- stderr\n");
    all.extend_from_slice(&out.stderr);
    all
}

const SCENARIOS: [&str; 6] = [
    "tilt-table",
    "bench-still",
    "bench-current",
    "golf-cart",
    "golf-cart-dr",
    "auv-survey",
];

const LOGS: [&str; 4] = [
    "irene-2013-08-01",
    "irene-2014-06-18",
    "psaros33-2014-06-24",
    "psaros33-2014-08-21",
];

#[test]
fn reference_sim_every_scenario_both_filters() {
    for scenario in SCENARIOS {
        for filter in [0, 1] {
            let set = format!("SANS_FILTER={filter}");
            let out = sans(&["sim", scenario, "--set", &set, "--out", "-"]);
            check(
                &format!("sim-{scenario}-filter{filter}"),
                &out,
                SAMPLE_EVERY,
            );
        }
    }
}

#[test]
fn reference_replay_every_sailing_log_both_filters() {
    for log in LOGS {
        let path = format!("tests/data/nmea/{log}.nmea");
        for filter in [0, 1] {
            let set = format!("SANS_FILTER={filter}");
            let out = sans(&["replay", &path, "--set", &set, "--out", "-"]);
            check(&format!("replay-{log}-filter{filter}"), &out, SAMPLE_EVERY);
        }
        // The dead-reckoning windows' summary, the README's sailing-log figure.
        let out = sans(&["replay", &path, "--dr-windows", "192"]);
        check(&format!("replay-{log}-dr-windows"), &out, SAMPLE_EVERY);
    }
}

#[test]
fn reference_replay_broad_trial_both_filters() {
    let trial = super::common::data_file("broad/01_undisturbed_slow_rotation_A.csv");
    let rel = trial
        .strip_prefix(root())
        .unwrap()
        .to_str()
        .unwrap()
        .to_owned();
    for filter in [0, 1] {
        let set = format!("SANS_FILTER={filter}");
        let out = sans(&[
            "replay", &rel, "--format", "broad", "--set", &set, "--out", "-",
        ]);
        check(
            &format!("replay-broad01-filter{filter}"),
            &out,
            SAMPLE_EVERY,
        );
    }
}

/// `sans run --sim auv-survey`'s MAVLink byte stream over its first 300 simulated seconds, as
/// its unit makes it at one times real time: the simulation source stepped up to each 10 ms
/// tick through the runner, the state handed to the component, every frame it sends encoded.
/// The loop itself paces on the wall clock, so the stream of a real process is not
/// reproducible byte for byte; this is the same chain (src/run/unit.rs `Unit::advance`) without
/// the pacing.
#[test]
fn reference_run_sim_mavlink_stream() {
    let req = RunRequest::new("auv-survey").seed(1);
    let prepared = prepare(&req).unwrap();
    let mut component = Component::new(Identity::standalone(), prepared.params.clone());
    // The unit's chain on the simulation: the source stepped up to each tick, through the
    // runner (no decoders, no outages), its fixes noted by the component.
    let mut runner = Runner::new(
        component.params.clone(),
        prepared.filter_config.clone(),
        Vec::new(),
        Vec::new(),
    );
    runner.forget_fixes();
    let mut source = SimSource::new(prepared, None);
    let mut stream = Vec::new();
    for tick in 1..=30_000u64 {
        let now_us = tick * 10_000;
        source.step_until(now_us as f64 * 1e-6, usize::MAX, &mut runner, |ms| {
            for m in ms {
                if let Sample::Gps(fix) = &m.sample {
                    component.note_gps(*fix, m.t_s, now_us);
                }
            }
        });
        for (_, msg) in component.tick(now_us, &runner.state()) {
            let header = component.next_header();
            stream.extend_from_slice(&encode(header, &msg));
        }
    }
    // Bytes are not lines: the reference keeps the hash and the length, and one hex line per
    // 64 KiB block's hash so that the first block that differs is seen.
    let mut lines = String::new();
    for (i, block) in stream.chunks(65536).enumerate() {
        lines.push_str(&format!("block {i}: {}\n", sha256_hex(block)));
    }
    let mut out = format!("stream sha256 {}\n", sha256_hex(&stream)).into_bytes();
    out.extend_from_slice(lines.as_bytes());
    check("run-sim-auv-survey-mavlink-300s", &out, 1);
}

/// The outputs above are those of the test build of `sans`; users run `cargo build --release`'s.
/// The two are the same binary only while no dev-dependency changes a feature of what the unit
/// itself uses: ahrs (the peers bench) once turned on simba's `libm_force` and moved the BROAD
/// replay's last digits. So no feature of the unit's dependency tree, with the dev-dependencies,
/// may force libm's maths.
#[test]
fn no_dev_dependency_forces_libm_on_the_units_maths() {
    let out = Command::new(env!("CARGO"))
        .args([
            "tree",
            "--offline",
            "-p",
            "sans",
            "-e",
            "features",
            "--prefix",
            "none",
        ])
        .current_dir(root())
        .output()
        .expect("cargo tree runs");
    assert!(
        out.status.success(),
        "cargo tree: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let tree = String::from_utf8_lossy(&out.stdout);
    assert!(
        tree.contains("nalgebra feature"),
        "not a features tree: {tree}"
    );
    let forcing: Vec<&str> = tree
        .lines()
        .filter(|l| l.contains("libm-force") || l.contains("libm_force"))
        .collect();
    assert!(forcing.is_empty(), "libm forced: {forcing:?}");
}
