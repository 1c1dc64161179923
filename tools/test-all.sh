#!/usr/bin/env bash
# Every test of the project, on a fresh machine: the README's test command, and what .ci/run calls.
# It installs what the tests need (the Python clients, into .venv) before running them.
# Release mode: the scenario tests simulate hours of 100 Hz data.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/pip install --quiet --disable-pip-version-check -r tools/requirements.txt
cargo build --release
cargo test --release --all-targets
# The real-client tests: pymavlink against `sans run` on loopback.
PATH="$PWD/.venv/bin:$PATH" .venv/bin/pytest -q tests/mavlink
