#!/usr/bin/env bash
# Whole-process figures of `sans run` on real-sensor inputs at the paper's rates: an IMU board on
# the line protocol at 100 Hz and an NMEA stream (GGA, RMC, HDG, VHW) at 10 Hz, both over UDP on
# loopback, recording every input, with its telemetry to a udpout peer. CPU share of one core and
# peak resident memory of the unit (not of the feeder). Usage: tools/bench_inputs.sh [SECONDS] [IMU_HZ]
# (IMU_HZ, default 100: e.g. 1000 for a 1 kHz IMU; the NMEA stream stays at 10 Hz).
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:-60}"
imu_hz="${2:-100}"
cargo build --release --quiet
dir="$(mktemp -d)"
cat >"$dir/inputs.toml" <<'EOF'
[[input]]
name = "imu"
url = "udpin:127.0.0.1:14701"
format = "line"
[[input]]
name = "nmea"
url = "udpin:127.0.0.1:14702"
format = "nmea"
EOF
python3 - "$secs" "$imu_hz" <<'PY' &
import math, socket, sys, time
secs = float(sys.argv[1]) + 1.0
hz = int(sys.argv[2])
dt = 1.0 / hz
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
def nmea(body):
    cs = 0
    for b in body[1:].encode():
        cs ^= b
    return f"{body}*{cs:02X}\r\n".encode()
time.sleep(0.5)
t0 = time.monotonic()
k = 0
while time.monotonic() - t0 < secs:
    t = k * dt
    s.sendto(f"IMU,0.001,-0.002,{0.01*math.sin(t):.5f},0.05,0.0,-9.80665\n".encode(), ("127.0.0.1", 14701))
    if k % (hz // 10) == 0:
        hh, mm, ss = int(t // 3600) % 24, int(t // 60) % 60, t % 60
        utc = f"{12+hh:02d}{mm:02d}{ss:05.2f}"
        lat = 3636.0 + 0.0005 * t
        s.sendto(nmea(f"$GPGGA,{utc},{lat:.4f},N,12154.0000,W,2,09,0.9,1.0,M,0.0,M,,")
                 + nmea(f"$GPRMC,{utc},A,{lat:.4f},N,12154.0000,W,1.5,000.0,141226,,,D")
                 + nmea("$HCHDG,000.0,,,13.0,E") + nmea("$IIVHW,,,000,M,02.9,N,,"), ("127.0.0.1", 14702))
    k += 1
    time.sleep(max(0.0, t0 + k * dt - time.monotonic()))
PY
feeder=$!
tf="$dir/time"
/usr/bin/time -o "$tf" -f "%U %S %e %M" ./target/release/sans run --config "$dir/inputs.toml" \
  --duration "$secs" --param-file "$dir/params.toml" --record "$dir/rec.txt" \
  --link udpout:127.0.0.1:14550 2>"$dir/log"
wait "$feeder"
read -r user sys wall rss_kb <<<"$(tail -1 "$tf")"
grep "input " "$dir/log" | tail -2
awk -v u="$user" -v s="$sys" -v w="$wall" -v m="$rss_kb" -v hz="$imu_hz" 'BEGIN {
  printf "sans run, %d s on a %d Hz line-protocol IMU and 10 Hz NMEA over UDP, recording: CPU %.2f %% of one core (user %.2f s, system %.2f s), peak RSS %.1f MB\n", w, hz, 100*(u+s)/w, u, s, m/1024 }'
echo "recording: $(wc -c <"$dir/rec.txt") bytes"
