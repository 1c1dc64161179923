#!/usr/bin/env bash
# Whole-process figures of `sans run` at the default rates, real time, sending to a udpout peer
# on loopback: CPU share of one core and peak resident memory. Usage: tools/bench_run.sh [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:-60}"
cargo build --release --quiet
pf="$(mktemp -d)/params.toml"
tf="$(mktemp)"
/usr/bin/time -o "$tf" -f "%U %S %e %M" ./target/release/sans run --duration "$secs" --param-file "$pf" \
  --link udpout:127.0.0.1:14550 >/dev/null 2>&1
out=$(tail -1 "$tf")
read -r user sys wall rss_kb <<<"$out"
awk -v u="$user" -v s="$sys" -v w="$wall" -v m="$rss_kb" 'BEGIN {
  printf "sans run, %d s real time at the default rates: CPU %.2f %% of one core (user %.2f s, system %.2f s), peak RSS %.1f MB\n", w, 100*(u+s)/w, u, s, m/1024 }'
