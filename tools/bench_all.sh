#!/usr/bin/env bash
# The benchmarks as one suite (issue 8, item 5), each figure RUNS times (default 3) so that the
# spread shows: `cargo bench` (filter step of both filters, BROAD replay throughput, MAVLink
# latency p50/p99, the published peers Madgwick, Mahony and VQF), then whole-process figures:
# `sans replay` of the 64-minute NMEA log and of a BROAD trial (wall time, peak RSS, samples/s),
# `sans run` at the default rates (tools/bench_run.sh) and on a 100 Hz and a 1 kHz line-protocol
# IMU (tools/bench_inputs.sh). Usage: tools/bench_all.sh [SECONDS_PER_RUN] [RUNS] [whole]
# (`whole`: the whole-process figures only, without cargo bench).
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:-60}"; runs="${2:-3}"; only="${3:-}"
cargo build --release --quiet
echo "== $(date -u) on $(nproc) cores; load: $(cut -d' ' -f1-3 /proc/loadavg)"
for r in $(seq "$runs"); do
  [ "$only" = whole ] && break
  echo "== cargo bench, run $r"
  # Without the progress lines, and the library's tests that cargo bench lists as ignored.
  cargo bench -p sans -p sans-peers 2>&1 | grep -vE '^(Found|  +[0-9]+ \(|Benchmarking| +(Running|Compiling|Finished)|test .* ignored$|running [0-9]+ tests|test result:)' | grep -v '^$' || true
done
nmea=tests/data/nmea/irene-2014-06-18.nmea
broad=tests/data/broad/07_undisturbed_fast_rotation_B.csv
# A figure left out would read as a figure measured: no data, no suite.
for f in "$nmea" "$broad"; do
  [ -f "$f" ] || { echo "$f is missing: run tools/fetch-data.sh (or tools/fetch-data.sh --from DIR)" >&2; exit 1; }
done
tmp="$(mktemp -d)"
for r in $(seq "$runs"); do
  echo "== whole process, run $r"
  for f in "$nmea" "$broad"; do
    format=(); [ "$f" = "$broad" ] && format=(--format broad)
    /usr/bin/time -o "$tmp/t" -f "%e %M" ./target/release/sans replay "$f" "${format[@]}" --out "$tmp/out.csv" >/dev/null 2>"$tmp/err" \
      || { echo "sans replay $f failed:"; cat "$tmp/err"; exit 1; }
    read -r wall rss <<<"$(tail -1 "$tmp/t")"
    lines=$(($(wc -l <"$f") - 1))
    awk -v w="$wall" -v m="$rss" -v n="$lines" -v f="$(basename "$f")" 'BEGIN {
      printf "sans replay %s: %.2f s, %.1f MB peak RSS, %d input lines (%.0f lines/s)\n", f, w, m/1024, n, n/(w>0?w:0.01) }'
  done
  tools/bench_run.sh "$secs"
  tools/bench_inputs.sh "$secs" 100 | tail -2
  tools/bench_inputs.sh "$secs" 1000 | tail -2
done
