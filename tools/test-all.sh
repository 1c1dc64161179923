#!/usr/bin/env bash
# Every test of the project, on a fresh machine: the README's test command, and what .ci/run calls.
# Release mode: the scenario tests simulate hours of 100 Hz data.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --release --all-targets
