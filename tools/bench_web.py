#!/usr/bin/env python3
"""Benchmark (not a test): `sans run`'s CPU and its telemetry timing with 0, 1 and 5 headless
Chromium pages open on its web page, and with 5 bare event-stream readers (the server's
share without the browsers' own CPU competing for the 2 cores). Usage (from the repository, after `cargo build --release`):

    tools/py tools/bench_web.py [SECONDS] [SPEEDUP]

For each number of browsers it starts a fresh `sans run --sim auv-survey` with a udpin link, a
pymavlink client that receives its telemetry, opens that many pages (each a Chromium process),
waits until they are live, then measures over SECONDS: the unit's CPU (utime + stime from
/proc/PID/stat, as a share of one core; the browsers' own CPU is not counted), and the gaps
between consecutive ATTITUDE messages as the client receives them (wall clock, ms: the default
SANS_RATE_ATT is 10 Hz, so 100 ms is on time) and as the unit stamps them (time_boot_ms), and
the core loop's ticks per second (from the page's own count; 100 when none is skipped)."""

import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "mavlink"))
from conftest import BIN, Unit, mavutil  # noqa: E402  (builds the pymavlink dialect)
from browser import chromium, free_tcp_port, open_page  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid):
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / CLK_TCK


def core_ticks(port):
    """(core ticks, unit wall s) from the page's JSON."""
    import json
    import urllib.request
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/state", timeout=10) as r:
        s = json.load(r)
    return s["ticks"], s["wall_s"]


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def sse_reader(url, stop):
    """A page's event stream without a browser: the server's cost alone."""
    import urllib.request
    with urllib.request.urlopen(url, timeout=10) as r:
        while not stop.is_set():
            if not r.readline():
                break


def measure(n_browsers, secs, speedup, n_sse=0):
    import threading
    stop = threading.Event()
    with tempfile.TemporaryDirectory() as d:
        port = free_tcp_port()
        u = Unit(Path(d), "--sim", "auv-survey", "--speedup", str(speedup), "--http", f"127.0.0.1:{port}")
        try:
            c = u.connect()
            browsers = [chromium(1400, 1100) for _ in range(n_browsers)]
            for b in browsers:
                open_page(b, f"http://127.0.0.1:{port}/")
            for _ in range(n_sse):
                threading.Thread(target=sse_reader, args=(f"http://127.0.0.1:{port}/api/events", stop), daemon=True).start()
            time.sleep(2)  # past the pages' first loads
            # udpin forgets a peer silent for 30 s: opening five browsers on a loaded machine
            # can take that long, so speak again (and every second while measuring).
            heartbeat = lambda: c.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # noqa: E731
            heartbeat()
            time.sleep(0.5)
            while c.recv_match(blocking=False) is not None:
                pass
            arrivals, stamps = [], []
            state0 = core_ticks(port)
            c0, t0 = cpu_s(u.proc.pid), time.monotonic()
            last_hb = t0
            while time.monotonic() - t0 < secs:
                if time.monotonic() - last_hb >= 1:
                    heartbeat()
                    last_hb = time.monotonic()
                m = c.recv_match(type="ATTITUDE", blocking=True, timeout=0.5)
                if m is not None:
                    arrivals.append(time.monotonic())
                    stamps.append(m.time_boot_ms)
            cpu = 100 * (cpu_s(u.proc.pid) - c0) / (time.monotonic() - t0)
            state1 = core_ticks(port)
            stop.set()
            for b in browsers:
                b.quit()
        finally:
            u.stop(signal.SIGINT)
    gaps = [1000 * (b - a) for a, b in zip(arrivals, arrivals[1:])]
    sgaps = [b - a for a, b in zip(stamps, stamps[1:])]
    return {
        "browsers": f"{n_browsers}" if not n_sse else f"{n_sse} SSE",
        "cpu_pct": cpu,
        "attitude_msgs": len(arrivals),
        "gap_ms_p50": statistics.median(gaps),
        "gap_ms_p99": pct(gaps, 0.99),
        "gap_ms_max": max(gaps),
        "stamp_gap_ms_p50": statistics.median(sgaps),
        "stamp_gap_ms_max": max(sgaps),
        # The core loop's own ticks per second of its clock (100 when no tick is skipped).
        "ticks_per_s": (state1[0] - state0[0]) / (state1[1] - state0[1]),
    }


def main():
    secs = float(sys.argv[1]) if len(sys.argv) > 1 else 20
    speedup = float(sys.argv[2]) if len(sys.argv) > 2 else 1
    assert BIN.exists(), "cargo build --release first"
    print(f"# sans run --sim auv-survey --speedup {speedup:g}, {secs:g} s per row, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print("browsers  CPU %  ATTITUDE  arrival gap ms p50/p99/max  stamped gap ms p50/max  core ticks/s")
    for n, sse in ((0, 0), (1, 0), (5, 0), (0, 5)):
        r = measure(n, secs, speedup, sse)
        print(f"{r['browsers']:>8}  {r['cpu_pct']:5.2f}  {r['attitude_msgs']:8d}  "
              f"{r['gap_ms_p50']:6.1f} / {r['gap_ms_p99']:6.1f} / {r['gap_ms_max']:6.1f}      "
              f"{r['stamp_gap_ms_p50']:4.0f} / {r['stamp_gap_ms_max']:4.0f}     {r['ticks_per_s']:6.1f}", flush=True)


if __name__ == "__main__":
    main()
