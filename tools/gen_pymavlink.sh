#!/usr/bin/env bash
# Generates the pymavlink module of the SANS dialect from dialect/sans.xml (the same XML that
# build.rs compiles): OUT_DIR/sans.py, with pymavlink's mavgen run by tools/py (the project's
# Python, which has tools/requirements.txt).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
out="${1:-$root/target/pymavlink}"
mkdir -p "$out"
"$root/tools/py" -m pymavlink.tools.mavgen --lang=Python3 --wire-protocol=2.0 --output="$out/sans.py" "$root/dialect/sans.xml" >/dev/null
echo "$out/sans.py"
