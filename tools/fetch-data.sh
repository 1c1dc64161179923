#!/usr/bin/env bash
# Puts the data the tests, the benches and `sans compare` read into tests/data/, and checks it.
#
#   tools/fetch-data.sh               download the BROAD trials from their upstream repository
#   tools/fetch-data.sh --from DIR    copy them from DIR/broad/ (a folder laid out as tests/data/)
#
# tests/data/nmea/: the four NMEA logs are committed; they are only checked here (SHA-256).
# tests/data/broad/: the nine BROAD trials (about 9 MB each, CC BY 4.0) are gitignored and got
# here. Either way each CSV must match the SHA-256 pinned below, or the script stops (exit 1)
# and leaves no partial file. A trial already present with the right SHA-256 is left alone, so a
# second run only checks (well under a second).
#
# Download (no --from): each trial's data_mat/<trial>.mat from dlaidig/broad at the pinned commit
# (BROAD_BASE_URL overrides where from, e.g. a mirror or a file:// folder of the .mat files),
# checked against its pinned SHA-256, then converted by tools/broad_mat_to_csv.py, which needs
# numpy and scipy: they are installed into .venv from tools/requirements-fetch.txt if missing.
# Where this script was written, GitHub could not be reached: the download step ran only with
# BROAD_BASE_URL=file://... on the .mat files of the pinned snapshot (got another way), and
# every converted CSV matched the pinned CSV checksums byte for byte.
#
# The checksums (tests/data/broad/README.md has the same table, with the .mat git blob ids):
# MAT_SHA256 is of upstream's data_mat/<trial>.mat at BROAD_COMMIT; CSV_SHA256 is of the CSV
# converted from it (`%.9g`), as the project's shared data folder holds it.
set -euo pipefail

usage() {
  sed -n '2,5p' "$0" | sed 's/^# \{0,1\}//'
}

from=""
while [ $# -gt 0 ]; do
  case "$1" in
    --from)
      [ $# -ge 2 ] || { echo "fetch-data.sh: --from needs a directory" >&2; exit 2; }
      from="$2"; shift 2 ;;
    --from=*) from="${1#--from=}"; shift ;;
    -h | --help) usage; exit 0 ;;
    *) echo "fetch-data.sh: unknown argument '$1'" >&2; usage >&2; exit 2 ;;
  esac
done
if [ -n "$from" ]; then
  # Resolved before the cd below, so that a path relative to the caller's directory works.
  [ -d "$from" ] || { echo "fetch-data.sh: --from '$from' is not a directory" >&2; exit 2; }
  from="$(cd "$from" && pwd)"
fi
cd "$(dirname "$0")/.."

BROAD_COMMIT=7e2f8189bb4a3ac91eae32c69b6bc87f08a6e2ad
BROAD_BASE_URL="${BROAD_BASE_URL:-https://raw.githubusercontent.com/dlaidig/broad/$BROAD_COMMIT/data_mat}"

# file  SHA-256
NMEA_SHA256="
irene-2014-06-18.nmea 9e88025a83227caa14328a42b0ac71036aeb10dbdf2402c42605bfd712b78760
irene-2013-08-01.nmea e38638c85121362409340ffb5bccc80999da3459a54e49f82070c20307619c54
psaros33-2014-06-24.nmea 877a07d627cef3971968af8a4de16f7606c782ee6e8989c75c12933647bafc2b
psaros33-2014-08-21.nmea 993444ebc0b6e6ddbe6c1a2bd96bf59c889b3fc70030ccfcc2ba514ea29e4aff
"
# trial  MAT_SHA256  CSV_SHA256
BROAD_SHA256="
01_undisturbed_slow_rotation_A ad2cec0390a279953084e1de12dfd8d542af55e4ea187e68e8ebb7c316ecb96b ba0137aa8a18632b48015a1c7a1cba7717a2de2a1d254f10bdc77f247a030e99
06_undisturbed_fast_rotation_A 61cb32774b40c33d16a172dbe06503b4a3cb0b2d3e9b8eae0df66c313506a8e2 d8c7a1abd2c87d93a230f674f3648095ca256f240bbe6dd074009d02de7c54ed
07_undisturbed_fast_rotation_B bc1ed36ec3f8d279a3b81078d229549fd4c55ed8338e42c3bd83ab89146096b5 327fc815282aadbbc1190eeba3089939ff2e5a27fc58eaac311278a5470e2637
16_undisturbed_fast_translation_B fc97a89ca41c03b7f86793c20d8ce208fe085f8a1cc6e956cce03ebf3fa57c54 ff29f81896b33e446fa74f3dc1a66d674318ae6cc7a7b7cf5301efc53055e0d6
26_disturbed_phone_vibration_A 545dda7c8b00548cfa476d53fa7e520bfae98f40ad2dac1b5686f5fda5117735 a42f14c33cdde9f1be35322568d25e576aed84f85596a43fdb2b8d80dc323448
28_disturbed_stationary_magnet_A a909fb0b89ff454328cdb1151e6b796082b748a4cb5d6b00986a221649ccff42 bf0b0ae1968538b2d2ed31c20305b5a1879074e582a89adcdfdd72168bf3f7ea
30_disturbed_stationary_magnet_C a2749e93855ca115384c0d998dcdb088a2a6f1d46f743c5f37e5feb9b6ebb753 cc667adc6017254c669a02d589ef52c301936e6d102b1503dedf6aca1111d979
32_disturbed_attached_magnet_1cm 1919d236f89947247ccae26e7ad04a543da47686ea3fab6ad6855b7e0402c4f3 e93abbca89f9cc05d7f5dbb698f903d26dc1f231b7d69b01a76d1736c72c7d68
35_disturbed_attached_magnet_4cm 8832fbbd234a63d45cbbbd8fdd897401a0828028655569a50bbfbdad16f48320 da20eaa4b7643d39705dbc6e3385e5db66fad1ac8379dca1f006b7eb16f8b884
"

sha256() {
  if command -v sha256sum >/dev/null 2>&1; then
    sha256sum "$1" | cut -d' ' -f1
  else
    shasum -a 256 "$1" | cut -d' ' -f1
  fi
}

fail() {
  echo "fetch-data.sh: $*" >&2
  exit 1
}

# The download's scratch folder and any half-written CSV go, however the script ends.
tmp="$(mktemp -d)"
part=""
cleanup() {
  rm -rf "$tmp"
  if [ -n "$part" ]; then rm -f "$part"; fi
}
trap cleanup EXIT

nmea_ok=0
while read -r file want; do
  [ -n "$file" ] || continue
  path="tests/data/nmea/$file"
  [ -f "$path" ] || fail "$path is missing; it is committed: git checkout -- tests/data/nmea"
  [ "$(sha256 "$path")" = "$want" ] ||
    fail "$path differs from its SHA-256 $want (tests/data/nmea/README.md); it is committed: git checkout -- $path"
  nmea_ok=$((nmea_ok + 1))
done <<<"$NMEA_SHA256"

python=""
# The converter's Python, made ready once, only when a trial has to be downloaded.
converter_python() {
  if [ -z "$python" ]; then
    [ -x .venv/bin/python ] || python3 -m venv .venv
    if ! .venv/bin/python -c 'import numpy, scipy' 2>/dev/null; then
      echo "fetch-data.sh: installing tools/requirements-fetch.txt (numpy, scipy) into .venv" >&2
      .venv/bin/pip install --quiet --disable-pip-version-check -r tools/requirements-fetch.txt
    fi
    python=.venv/bin/python
  fi
}

download() { # URL FILE
  if command -v curl >/dev/null 2>&1; then
    curl -fsSL --retry 2 --connect-timeout 20 -o "$2" "$1"
  elif command -v wget >/dev/null 2>&1; then
    wget -q -O "$2" "$1"
  else
    python3 -c 'import shutil, sys, urllib.request
with urllib.request.urlopen(sys.argv[1], timeout=60) as r, open(sys.argv[2], "wb") as f:
    shutil.copyfileobj(r, f)' "$1" "$2"
  fi
}

present=0
got=0
mkdir -p tests/data/broad
while read -r trial mat_want csv_want; do
  [ -n "$trial" ] || continue
  dest="tests/data/broad/$trial.csv"
  if [ -f "$dest" ]; then
    if [ "$(sha256 "$dest")" = "$csv_want" ]; then
      present=$((present + 1))
      continue
    fi
    echo "fetch-data.sh: $dest differs from its pinned SHA-256: getting it again" >&2
  fi
  part="$dest.part"
  if [ -n "$from" ]; then
    src="$from/broad/$trial.csv"
    [ -f "$src" ] || fail "$src is missing (--from DIR takes a folder with broad/$trial.csv in it)"
    cp "$src" "$part"
    chmod 644 "$part" # a read-only source (a shared folder) would make a read-only copy
    [ "$(sha256 "$part")" = "$csv_want" ] ||
      fail "$src differs from the pinned SHA-256 $csv_want (tests/data/broad/README.md); not copied"
  else
    url="$BROAD_BASE_URL/$trial.mat"
    mat="$tmp/$trial.mat"
    download "$url" "$mat" ||
      fail "could not download $url; with the CSVs already in a folder DIR/broad/, run tools/fetch-data.sh --from DIR"
    [ "$(sha256 "$mat")" = "$mat_want" ] ||
      fail "$url differs from the pinned SHA-256 $mat_want (tests/data/broad/README.md)"
    converter_python
    "$python" tools/broad_mat_to_csv.py "$mat" "$part" 2>/dev/null ||
      fail "tools/broad_mat_to_csv.py could not convert $url"
    [ "$(sha256 "$part")" = "$csv_want" ] ||
      fail "$trial.mat converted to a CSV that differs from the pinned SHA-256 $csv_want: the converter (tools/broad_mat_to_csv.py, its numpy or scipy) does not write what the checksums were made from"
    rm -f "$mat"
  fi
  mv "$part" "$dest"
  part=""
  got=$((got + 1))
done <<<"$BROAD_SHA256"

how="downloaded from $BROAD_BASE_URL"
[ -z "$from" ] || how="copied from $from/broad"
echo "fetch-data.sh: $nmea_ok NMEA logs checked; BROAD trials in tests/data/broad: $present already there, $got $how; every SHA-256 matches"
