#!/usr/bin/env bash
# The soak of issue 8 (item 4) for both filters: `sans run --sim auv-survey` for SIM_SECONDS
# simulated seconds at SPEEDUP, watched by tools/soak.py. Usage: tools/soak.sh [SPEEDUP] [SIM_SECONDS] [SAMPLE_S]
set -euo pipefail
cd "$(dirname "$0")/.."
speedup="${1:-500}"; secs="${2:-86400}"; sample="${3:-5}"
[ -x target/release/sans ] || cargo build --release --quiet
py=.venv/bin/python; [ -x "$py" ] || py=python3
for f in 0 1; do
  echo "== SANS_FILTER=$f"
  "$py" tools/soak.py "$f" "$speedup" "$secs" "$sample" $((14590 + f))
done
