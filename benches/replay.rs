//! Replay throughput (issue 8, item 5): a whole BROAD trial (trial 07, 184 s of 9-axis samples
//! at 285.7 Hz) through the complementary and the Kalman filter, in process, reported by
//! criterion as samples per second. Fails when the trial is not there (tools/fetch-data.sh gets
//! it). The NMEA log's throughput is a whole-process figure in tools/bench_all.sh.

use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use sans::params::Params;
use sans::replay::broad;
use std::path::Path;
use std::time::Duration;

/// Under the repository's tests/data, got by tools/fetch-data.sh.
const TRIAL: &str = "tests/data/broad/07_undisturbed_fast_rotation_B.csv";

fn replay(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(TRIAL);
    // `cargo test --all-targets` runs the benches once as tests: a missing trial fails them
    // with the command that gets it, rather than passing with nothing measured.
    assert!(path.is_file(), "{}", sans::data::missing(&path));
    let trial = broad::read(&path).unwrap_or_else(|e| panic!("{e}"));
    let mut g = c.benchmark_group("BROAD trial 07 replay");
    g.throughput(Throughput::Elements(trial.t_s.len() as u64));
    g.sample_size(10).measurement_time(Duration::from_secs(5));
    for (filter, name) in [(0.0, "complementary"), (1.0, "Kalman")] {
        let mut p = Params::default();
        for (n, v) in broad::DEFAULT_PARAMS {
            p.set(n, v).expect("a BROAD default parameter");
        }
        p.set("SANS_FILTER", filter).expect("SANS_FILTER");
        g.bench_function(name, |b| b.iter(|| black_box(broad::replay(&trial, &p))));
    }
    g.finish();
}

criterion_group!(benches, replay);
criterion_main!(benches);
