#!/usr/bin/env bash
# Instructions per IMU step of each filter, counted by valgrind (cachegrind, no cache model):
# the difference between runs of 20 000 and 10 000 steps, divided by 10 000, so the setup and
# the alignment cancel. A count, not a time: it does not change with the machine's load, and
# a change of the step's code shows up in it exactly. docs/performance.md has the figures.
set -euo pipefail
cd "$(dirname "$0")/.."
command -v valgrind >/dev/null || { echo "bench-instructions: valgrind is needed (apt-get install valgrind)" >&2; exit 1; }
cargo build --release --quiet --example step_instructions
bin=target/release/examples/step_instructions
count() {
    valgrind --tool=cachegrind --cache-sim=no --cachegrind-out-file=/dev/null "$bin" "$1" "$2" 2>&1 \
        | sed -n 's/.*I *refs: *//p' | tr -d ,
}
for filter in complementary kalman; do
    a=$(count "$filter" 10000)
    b=$(count "$filter" 20000)
    echo "$filter: $(( (b - a) / 10000 )) instructions per IMU step"
done
