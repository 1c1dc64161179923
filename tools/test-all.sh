#!/usr/bin/env bash
# Every test of the project, on a fresh machine: the README's test command, and what .ci/run calls.
# It installs what the tests need (the Python clients, into .venv; the data, into tests/data)
# before running them.
# Release mode: the scenario tests simulate hours of 100 Hz data.
set -euo pipefail
cd "$(dirname "$0")/.."
# socat makes the pseudo-terminal pairs of the serial-link tests; libfaketime (the faketime
# package) moves the unit's wall clock in the clock-jump test.
missing=""
command -v socat >/dev/null 2>&1 || missing="$missing socat"
[ -e /usr/lib/x86_64-linux-gnu/faketime/libfaketimeMT.so.1 ] || missing="$missing faketime"
# Headless Chromium and its driver: the web page's tests (tests/mavlink/test_web.py) run a real
# browser, the Debian one rather than a driver Selenium would download.
command -v chromium >/dev/null 2>&1 || missing="$missing chromium"
command -v chromedriver >/dev/null 2>&1 || missing="$missing chromium-driver"
# The Debian package's test (tests/mavlink/test_deb.py): dpkg-shlibdeps computes its Depends,
# systemd-analyze verifies its unit file (a minimal Debian, as its container images, has neither).
command -v dpkg-shlibdeps >/dev/null 2>&1 || missing="$missing dpkg-dev"
command -v systemd-analyze >/dev/null 2>&1 || missing="$missing systemd"
if [ -n "$missing" ]; then
  sudo=""; [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq && $sudo apt-get install -y -qq $missing >/dev/null
fi
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/pip install --quiet --disable-pip-version-check -r tools/requirements.txt
# The data the tests read, in tests/data/: the NMEA logs are committed, the BROAD trials are
# fetched (checked by SHA-256; quick when they are already there). Where the project's shared
# data folder sits beside the checkout (as in CI), they are copied from it rather than
# downloaded.
if [ -d ../shared/data/broad ]; then
  tools/fetch-data.sh --from ../shared/data
else
  tools/fetch-data.sh
fi
cargo build --release
# cargo-deb builds the Debian package from that binary in tests/mavlink/test_deb.py: this
# version, from the crates registry, into a root of its own under the cargo home (kept across
# checkouts and CI runs, off the PATH, so a cargo-deb of the user's is left alone).
CARGO_DEB_VERSION=3.8.0
cargo_deb_root="${CARGO_HOME:-$HOME/.cargo}/sans-tools"
if ! "$cargo_deb_root/bin/cargo-deb" deb --version 2>/dev/null | grep -qx "cargo-deb $CARGO_DEB_VERSION"; then
  cargo install --quiet --locked cargo-deb --version "$CARGO_DEB_VERSION" --root "$cargo_deb_root"
fi
cargo test --release --all-targets
# The fuzz targets (their own crate, outside the workspace) still build against the library;
# running them needs nightly and cargo-fuzz (docs/testing.md, "Fuzzing").
cargo check --quiet --manifest-path fuzz/Cargo.toml --target-dir target/fuzz-check
# The peers bench (its own crate, so that ahrs's features stay out of the unit's test build)
# still builds; `cargo bench -p sans-peers` runs it (docs/performance.md).
cargo check --quiet -p sans-peers --benches
# The real-client tests: pymavlink, MAVProxy and MAVSDK against `sans run` on loopback, and a
# serial link through socat's pseudo-terminals.
PATH="$PWD/.venv/bin:$PATH" .venv/bin/pytest -q tests/mavlink
