#!/usr/bin/env bash
# The whole test suite with two busy processes beside it (issue 15): on the 2-core bench machine
# that leaves the unit, the clients and the test itself only a share of the CPU, as when other
# builds run. The tests judge the unit by its own timestamps, sequence numbers and counts, so
# they pass so; a test that fails only here measures the machine, not the unit.
#
#   tools/test-under-load.sh                 # tools/test-all.sh under load
#   tools/test-under-load.sh CMD ARGS...     # any other command under load
#
# The busy loops are bounded (BUSY_S, 2 h by default) and killed when this script exits,
# however it exits, so they never outlive the run.
set -euo pipefail
cd "$(dirname "$0")/.."
busy_s="${BUSY_S:-7200}"
pids=()
stop_busy() {
  for p in "${pids[@]}"; do
    kill "$p" 2>/dev/null || true
  done
  wait 2>/dev/null || true
}
trap stop_busy EXIT
trap 'exit 130' INT TERM
for _ in 1 2; do
  timeout "$busy_s" sh -c 'while :; do :; done' &
  pids+=("$!")
done
echo "test-under-load: busy processes ${pids[*]} for at most ${busy_s} s" >&2
start=$(date +%s)
status=0
if [ "$#" -gt 0 ]; then
  "$@" || status=$?
else
  tools/test-all.sh || status=$?
fi
echo "test-under-load: exit $status after $(($(date +%s) - start)) s" >&2
exit "$status"
