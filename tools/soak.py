"""Soak of `sans run` in accelerated time (issue 8, item 4). Starts the unit on its built-in
simulation (auv-survey: GPS fixes only at the surfacings) with its telemetry sent to this script
over UDP, and every few seconds samples the process's resident memory (/proc/PID/status VmRSS),
its CPU time (/proc/PID/stat utime+stime) and the latest SANS_FILTER_STATUS (the rejected_*
counters and time_since_gps, decoded with pymavlink). Prints one CSV row a sample, then a summary:
memory at start/middle/end, CPU seconds per simulated hour for each wall-clock interval, and the
counters at the end.
Usage: python3 tools/soak.py FILTER SPEEDUP SIM_SECONDS [SAMPLE_S] [PORT]"""

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sans_link import mavutil  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
filt, speedup, sim_s = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
sample_s = float(sys.argv[4]) if len(sys.argv) > 4 else 5.0
port = int(sys.argv[5]) if len(sys.argv) > 5 else 14590
tick = os.sysconf("SC_CLK_TCK")

d = Path(tempfile.mkdtemp(prefix="sans-soak-"))
(d / "soak.toml").write_text(f"[params]\nSANS_FILTER = {filt}\n")
mav = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
log = open(d / "log", "w")
p = subprocess.Popen(
    [str(ROOT / "target/release/sans"), "run", "--config", str(d / "soak.toml"), "--sim", "auv-survey",
     "--speedup", str(speedup), "--duration", str(sim_s), "--param-file", str(d / "params.toml"),
     "--link", f"udpout:127.0.0.1:{port}"], stdout=log, stderr=subprocess.STDOUT)


def sample():
    try:
        st = Path(f"/proc/{p.pid}/stat").read_text()
        f = st[st.rindex(")") + 2:].split()
        cpu = (int(f[11]) + int(f[12])) / tick
        rss = next(int(l.split()[1]) for l in Path(f"/proc/{p.pid}/status").read_text().splitlines()
                   if l.startswith("VmRSS:"))
        return cpu, rss
    except (FileNotFoundError, ProcessLookupError, StopIteration):
        return None


status = None
rows = []
t0 = time.monotonic()
next_t = t0
print("wall_s,sim_s,cpu_s,rss_kB,rejected_imu,rejected_compass,rejected_water_speed,rejected_depth,"
      "rejected_gps,time_since_gps_s", flush=True)
while p.poll() is None:
    while True:
        m = mav.recv_match(type="SANS_FILTER_STATUS", blocking=True, timeout=0.05)
        if m is not None:
            status = m
        if time.monotonic() >= next_t:
            break
    s = sample()
    if s is None:
        break
    wall = time.monotonic() - t0
    st = status
    r = (wall, min(wall * speedup, sim_s), s[0], s[1],
         *((st.rejected_imu, st.rejected_compass, st.rejected_water_speed, st.rejected_depth,
            st.rejected_gps, st.time_since_gps) if st else (-1,) * 5 + (float("nan"),)))
    rows.append(r)
    print(",".join(f"{x:.1f}" if isinstance(x, float) else str(x) for x in r), flush=True)
    next_t += sample_s
p.wait()
log.close()
print("# unit's log:", (d / "log").read_text().strip().replace("\n", " | "))
if len(rows) >= 3:
    a, b, c = rows[0], rows[len(rows) // 2], rows[-1]
    print(f"# filter {filt}, speedup {speedup:g}, {sim_s:g} s simulated, {c[0]:.0f} s wall, {len(rows)} samples")
    print(f"# RSS kB at start/middle/end: {a[3]} / {b[3]} / {c[3]} (max {max(r[3] for r in rows)})")
    # CPU per simulated hour, for each tenth of the run (simulated time = wall time x speedup;
    # the unit's own count is checked against it by its stop line)
    k = max(1, len(rows) // 10)
    per = []
    for i in range(0, len(rows) - k, k):
        r0, r1 = rows[i], rows[i + k]
        if r1[1] > r0[1]:
            per.append((r1[1] / 3600, 3600 * (r1[2] - r0[2]) / (r1[1] - r0[1])))
    print("# CPU s per simulated hour, by tenth of the run (sim h at end: value): "
          + ", ".join(f"{h:.1f}:{v:.2f}" for h, v in per))
    print(f"# total CPU {c[2]:.2f} s for {c[1]:.0f} s simulated; counters at end: rejected imu/compass/"
          f"water/depth/gps = {c[4]}/{c[5]}/{c[6]}/{c[7]}/{c[8]}")
