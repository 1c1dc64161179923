#!/usr/bin/env python3
"""A live plot of a running SANS unit's water-current estimate (SANS_CURRENT: north and east,
m/s, with their 1-sigma when the Kalman filter gives one).

    tools/py tools/live_current.py --connect udpin:0.0.0.0:14550   # a matplotlib window
    tools/py tools/live_current.py --connect udpout:127.0.0.1:14551 --csv --duration 10

--csv (or --no-gui, or no matplotlib/display) prints one CSV row per message instead:
t_s,current_n_m_s,current_e_m_s,current_n_sigma_m_s,current_e_sigma_m_s,quality_pct,flags
(t_s: the unit's time_boot_ms in seconds; sigma empty when the estimator gives none).
"""

import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from sans_link import connect  # noqa: E402

HEADER = "t_s,current_n_m_s,current_e_m_s,current_n_sigma_m_s,current_e_sigma_m_s,quality_pct,flags"


def row(m) -> str:
    def num(x):
        return "" if x is None or not math.isfinite(x) else f"{x:.4f}"

    return ",".join([f"{m.time_boot_ms / 1000:.3f}", num(m.current_n), num(m.current_e),
                     num(m.current_n_sigma), num(m.current_e_sigma), str(m.quality), str(m.flags)])


def messages(c, duration_s):
    """SANS_CURRENT messages until `duration_s` has passed (None: forever)."""
    end = None if duration_s is None else time.time() + duration_s
    last_hb = 0.0
    while end is None or time.time() < end:
        if time.time() - last_hb > 1.0:
            # A unit on udpin forgets a peer it no longer hears.
            c.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
            last_hb = time.time()
        m = c.recv_match(type="SANS_CURRENT", blocking=True, timeout=0.2)
        if m is not None:
            yield m


def run_csv(c, duration_s) -> int:
    print(HEADER, flush=True)
    n = 0
    for m in messages(c, duration_s):
        print(row(m), flush=True)
        n += 1
    if n == 0:
        print("live_current: error: no SANS_CURRENT received (is SANS_SR_CUR 0?)", file=sys.stderr)
        return 1
    return 0


def run_gui(c, duration_s, window_s) -> int:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.set_xlabel("unit time, s")
    ax.set_ylabel("current, m/s")
    ax.set_title("SANS water-current estimate")
    ax.grid(True, alpha=0.3)
    (ln_n,) = ax.plot([], [], label="north")
    (ln_e,) = ax.plot([], [], label="east")
    ax.legend(loc="upper left")
    t, n, e, sn, se = [], [], [], [], []
    bands = []
    plt.ion()
    plt.show()
    for m in messages(c, duration_s):
        t.append(m.time_boot_ms / 1000)
        n.append(m.current_n)
        e.append(m.current_e)
        sn.append(m.current_n_sigma)
        se.append(m.current_e_sigma)
        while t and t[-1] - t[0] > window_s:
            for lst in (t, n, e, sn, se):
                lst.pop(0)
        ln_n.set_data(t, n)
        ln_e.set_data(t, e)
        for b in bands:
            b.remove()
        bands = []
        if all(math.isfinite(x) for x in sn + se):
            bands.append(ax.fill_between(t, [a - s for a, s in zip(n, sn)], [a + s for a, s in zip(n, sn)],
                                         color=ln_n.get_color(), alpha=0.15))
            bands.append(ax.fill_between(t, [a - s for a, s in zip(e, se)], [a + s for a, s in zip(e, se)],
                                         color=ln_e.get_color(), alpha=0.15))
        ax.relim()
        ax.autoscale_view()
        ax.set_title(f"SANS water-current estimate: quality {m.quality} %")
        plt.pause(0.001)
        if not plt.fignum_exists(fig.number):
            break
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", default="udpin:0.0.0.0:14550", help="pymavlink URL of the unit (default udpin:0.0.0.0:14550)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the unit's HEARTBEAT")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: until closed or Ctrl-C)")
    p.add_argument("--window", type=float, default=600.0, help="seconds of history on the plot (default 600)")
    p.add_argument("--csv", "--no-gui", dest="csv", action="store_true", help="print CSV rows instead of plotting")
    a = p.parse_args(argv)
    if a.duration is not None and not (math.isfinite(a.duration) and a.duration > 0):
        p.error("--duration must be a positive number of seconds")
    gui = not a.csv
    if gui:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("live_current: matplotlib is not installed: printing CSV", file=sys.stderr)
            gui = False
        if gui and sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            print("live_current: no display: printing CSV", file=sys.stderr)
            gui = False
    c = connect(a.connect, a.timeout)
    try:
        return run_gui(c, a.duration, a.window) if gui else run_csv(c, a.duration)
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
