"""The unit as the external navigation of a real ArduSub (SITL, tests/mavlink/sitl.py): its EKF3
takes the unit's ODOMETRY or VISION_POSITION_DELTA, set up as a BlueROV2 owner sets it up for a
DVL, through the AUV's first dive and surfacing.

Both run at 1x real time. The unit stamps ODOMETRY on its own wall clock moved onto the
autopilot's by TIMESYNC, whatever its --speedup (its simulation runs faster, its MAVLink clock
does not); a SITL at --speedup X runs its clock X times faster than that, so the stamps would
drift from the autopilot's by (X - 1) seconds a second and the test would check the autopilot's
timestamp correction rather than the unit. The cost is the scenario's own schedule: its first
dive is sim 90 s to 210 s, the ascent to 235 s, the first fix after it about 229 s, so a run is
250 s. The variants run at once (one SITL and one unit each, some 10 % of a core a pair), and the
test's thresholds are on the autopilot's and the unit's own timestamps, never on the wall."""

import json
import math
import os
import statistics
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from conftest import BIN, ROOT, mavutil
from closed_loop import POSHOLD
from sitl import DIALECT_LOCK, EXTERNAL_NAV, Recorder, Sitl, UdpRelay, free_udp_port

# The long POSHOLD at the surface (a third process of closed_loop.py), s: three minutes, which
# its schedule fits beside the other runs within the SITL tests' budget.
HOLD_LONG_S = 180
RUN_S = 245  # simulated = wall seconds of the unit: the first dive and its surfacing fix
AP_TYPES = ["LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "EKF_STATUS_REPORT", "STATUSTEXT", "HEARTBEAT",
            "GPS_GLOBAL_ORIGIN"]
UNIT_TYPES = ["ODOMETRY", "VISION_POSITION_DELTA", "SET_GPS_GLOBAL_ORIGIN", "GLOBAL_POSITION_INT", "STATUSTEXT",
              "HEARTBEAT", "COMMAND_LONG", "TIMESYNC"]
# EKF_STATUS_REPORT flags (EKF_STATUS_FLAGS).
ATTITUDE, VEL_HORIZ, POS_REL, POS_ABS, CONST_POS = 0x1, 0x2, 0x8, 0x10, 0x80


def config(tmp_path, name, extra):
    """configs/ardusub.toml with the `extra` parameter lines in place of the file's own."""
    keys = {line.split("=")[0].strip() for line in extra.splitlines()}
    lines = (ROOT / "configs" / "ardusub.toml").read_text().splitlines()
    text = "\n".join(line for line in lines if line.split("=")[0].strip() not in keys) + "\n" + extra
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


class Pair:
    """An ArduSub SITL configured for external navigation and a `sans run --peripheral` fed
    from its SERIAL1 over UDP (as a MAVLink router's extra endpoint), plus the test's own link
    to each: SERIAL0 of the SITL (TCP), a second udpin of the unit."""

    def __init__(self, tmp_path, name, sysid, ap_params, unit_params=""):
        self.name = name
        self.dir = tmp_path / name
        self.dir.mkdir()
        self.unit_port, self.gcs_port = free_udp_port(), free_udp_port()
        self.sitl = Sitl(self.dir, f"udpclient:127.0.0.1:{self.unit_port}", sysid=sysid)
        self.ap_params = {**EXTERNAL_NAV, **ap_params}
        self.cfg = config(self.dir, "unit", unit_params)
        self.unit = None
        self.relative = ap_params.get("EK3_SRC1_POSXY") == 0  # relative aiding: no absolute position

    def start(self, duration_s=RUN_S):
        self.sitl.configure(self.ap_params)
        self.ap = Recorder(self.sitl.c, AP_TYPES, reconnect=self.sitl.connect)
        self.unit = subprocess.Popen(
            [str(BIN), "run", "--sim", "auv-survey", "--peripheral", "--config", str(self.cfg),
             "--link", f"udpin:127.0.0.1:{self.unit_port}", "--link", f"udpin:127.0.0.1:{self.gcs_port}",
             "--param-file", str(self.dir / "params.toml"), "--duration", str(duration_s)],
            stderr=open(self.dir / "unit.err", "w"),
        )
        with DIALECT_LOCK:  # made with conftest's "sans" dialect, never a SITL's
            conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.gcs_port}", source_system=254,
                                              source_component=190)
        self.me = Recorder(conn, UNIT_TYPES)
        return self

    def wait(self, duration_s=RUN_S):
        # A bound only: the unit stops itself at --duration of its simulated (= wall) time.
        self.unit.wait(timeout=duration_s + 120)

    def stop(self):
        for r in ("ap", "me"):
            if hasattr(self, r):
                getattr(self, r).stop()
        if self.unit is not None and self.unit.poll() is None:
            self.unit.kill()
            self.unit.wait()
        self.sitl.stop()


def interp(track, t):
    """The (x, y) of `track` [(t, x, y)], sorted by t, at t; None outside it."""
    lo, hi = 0, len(track) - 1
    if not track or t < track[0][0] or t > track[-1][0]:
        return None
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if track[mid][0] <= t:
            lo = mid
        else:
            hi = mid
    (t0, x0, y0), (t1, x1, y1) = track[lo], track[hi]
    f = 0.0 if t1 == t0 else (t - t0) / (t1 - t0)
    return x0 + f * (x1 - x0), y0 + f * (y1 - y0)


def ned_of(lat_e7, lon_e7, origin):
    """North, east of a position from the autopilot's origin (flat earth: tens of metres)."""
    lat0, lon0 = origin.latitude * 1e-7, origin.longitude * 1e-7
    r = 6378137.0
    n = math.radians(lat_e7 * 1e-7 - lat0) * r
    e = math.radians(lon_e7 * 1e-7 - lon0) * r * math.cos(math.radians(lat0))
    return n, e


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


def summarise(p: Pair):
    """What the autopilot and the unit showed, in numbers, on their own clocks (ms of the
    autopilot's boot: ODOMETRY's time_usec is on it after TIMESYNC)."""
    ap_texts = [t for _, t in p.ap.texts(comp=1)]
    unit_texts = [t for _, t in p.me.texts(comp=200)]
    odo = [m for _, m in p.me.of("ODOMETRY", comp=200)]
    track = sorted((m.time_usec * 1e-3, m.x, m.y) for m in odo)
    resets = []  # (autopilot ms, jump m) where the unit stepped reset_counter
    for a, b in zip(odo, odo[1:]):
        if b.reset_counter != a.reset_counter:
            resets.append((b.time_usec * 1e-3, math.hypot(b.x - a.x, b.y - a.y), b.reset_counter))
    depth = [(m.time_usec * 1e-3, m.z) for m in odo]
    # The autopilot's own position (component 1 only: it also routes the unit's messages).
    lpn = [m for _, m in p.ap.of("LOCAL_POSITION_NED", comp=1)]
    settle_ms = 3000  # after a reset the EKF's output predictor takes a moment to follow

    def near_reset(t):
        return any(0 <= t - r < settle_ms for r, _, _ in resets)

    diffs, diffs_reset = [], []
    for m in lpn:
        q = interp(track, m.time_boot_ms)
        if q is None:
            continue
        d = math.hypot(m.x - q[0], m.y - q[1])
        (diffs_reset if near_reset(m.time_boot_ms) else diffs).append(d)
    origin_msgs = [m for _, m in p.me.of("SET_GPS_GLOBAL_ORIGIN", comp=200)]
    gpi_diffs = []
    ap_origins = [m for _, m in p.ap.of("GPS_GLOBAL_ORIGIN", comp=1)]
    ap_origin = ap_origins[-1] if ap_origins else None
    if ap_origin is not None:
        for _, m in p.ap.of("GLOBAL_POSITION_INT", comp=1):
            q = interp(track, m.time_boot_ms)
            if q is not None and not near_reset(m.time_boot_ms):
                n, e = ned_of(m.lat, m.lon, ap_origin)
                gpi_diffs.append(math.hypot(n - q[0], e - q[1]))
    # The feed's window on the autopilot's clock: from its first message to its last.
    feed_ms = [m.time_usec * 1e-3 for m in odo] or [
        m.time_usec * 1e-3 for _, m in p.me.of("VISION_POSITION_DELTA", comp=200)]
    arrivals = [(t, m.time_boot_ms) for t, m in p.ap.of("LOCAL_POSITION_NED", comp=1)]

    def ap_ms(t):
        near = min(arrivals, key=lambda a: abs(a[0] - t), default=None)
        return None if near is None else near[1] + (t - near[0]) * 1e3

    last_feed_ms = max(feed_ms, default=None)
    ekf = [m for t, m in p.ap.of("EKF_STATUS_REPORT", comp=1)
           if last_feed_ms is not None and ap_ms(t) <= last_feed_ms]
    ekf_after_end = [(ap_ms(t), m.flags) for t, m in p.ap.of("EKF_STATUS_REPORT", comp=1)
                     if last_feed_ms is not None and ap_ms(t) > last_feed_ms]
    want = ATTITUDE | VEL_HORIZ | POS_REL | (0 if p.relative else POS_ABS)
    first_good = next((i for i, m in enumerate(ekf) if m.flags & want == want and not m.flags & CONST_POS), None)
    after = ekf[first_good:] if first_good is not None else []
    # The clock: ODOMETRY's stamp against the autopilot's LOCAL_POSITION_NED stamps, each less
    # its arrival here on loopback: the two clocks' difference, ms.
    clock = []
    for t, m in p.me.of("ODOMETRY", comp=200)[::10]:
        near = min(arrivals, key=lambda a: abs(a[0] - t), default=None)
        if near is not None and abs(near[0] - t) < 0.2:
            clock.append((m.time_usec * 1e-3 - t * 1e3) - (near[1] - near[0] * 1e3))
    ap_rate = ((arrivals[-1][1] - arrivals[0][1]) * 1e-3 / (arrivals[-1][0] - arrivals[0][0])
               if len(arrivals) > 1 else None)
    texts_at = [(ap_ms(t), x) for t, x in p.ap.texts(comp=1)]
    unit_texts_at = [(ap_ms(t), x) for t, x in p.me.texts(comp=200)]
    deltas = p.me.of("VISION_POSITION_DELTA", comp=200)
    first_delta_ms = deltas[0][1].time_usec * 1e-3 if deltas else None
    relative = next((ms for ms, x in texts_at if x == "EKF3 IMU0 started relative aiding"), None)
    stopped = next((ms for ms, x in texts_at if x == "EKF3 IMU0 stopped aiding" and ms > (last_feed_ms or 0)), None)
    flags_dropped = next((ms for ms, f in ekf_after_end if f & POS_REL == 0), None)
    joined = next((t for t, x in p.me.texts(comp=200) if x.startswith("joined system")), None)
    heartbeats = [m for t, m in p.me.of("HEARTBEAT", comp=200) if joined is not None and t > joined + 0.5]
    (p.dir / "raw.json").write_text(json.dumps({
        "odometry": [(m.time_usec * 1e-3, m.x, m.y, m.z, m.reset_counter) for m in odo],
        "lpn": [(m.time_boot_ms, m.x, m.y, m.z) for m in lpn],
        "ekf": [(ap_ms(t), m.flags, m.pos_horiz_variance, m.velocity_variance)
                for t, m in p.ap.of("EKF_STATUS_REPORT", comp=1)],
        "ap_texts": texts_at, "unit_texts": unit_texts_at,
    }))
    return {
        "name": p.name,
        "unit_sysid_after_join": sorted({m.get_srcSystem() for m in heartbeats}),
        "odometry_sysids": sorted({m.get_srcSystem() for m in odo}),
        "ap_clock_rate": ap_rate,
        "ap_origins": sorted({(m.latitude, m.longitude) for m in ap_origins}),  # tuples
        "feed_stop_flags_drop_s": None if flags_dropped is None else (flags_dropped - last_feed_ms) * 1e-3,
        "feed_stop_stopped_aiding_s": None if stopped is None else (stopped - last_feed_ms) * 1e-3,
        "ap_sysid": p.sitl.sysid,
        "origin_sets": len(origin_msgs),
        "ap_origin": None if ap_origin is None else [ap_origin.latitude, ap_origin.longitude],
        "unit_origin": None if not origin_msgs else (origin_msgs[0].latitude, origin_msgs[0].longitude),
        "origin_requests": sum(1 for _, m in p.me.of("COMMAND_LONG", comp=200) if m.command == 512),
        "timesync_texts": [t for t in unit_texts if t.startswith("timesync")],
        "clock_diff_ms_median": statistics.median(clock) if clock else None,
        "odometry": len(odo),
        "odometry_hz": (len(odo) - 1) / ((track[-1][0] - track[0][0]) * 1e-3) if len(track) > 1 else 0,
        "deltas": len(deltas),
        "first_delta_ms": first_delta_ms,
        "relative_aiding_ms": relative,
        "max_depth_m": max((z for _, z in depth), default=0),
        "surfaced_after_dive": any(z < 0.5 for t, z in depth if t > max(
            (t2 for t2, z2 in depth if z2 > 4), default=math.inf)),
        "resets": resets,
        "lpn_after_reset_m": [
            (round(dt * 1e-3), None if interp(track, r + dt) is None else round(min(
                (math.hypot(m.x - interp(track, m.time_boot_ms)[0], m.y - interp(track, m.time_boot_ms)[1])
                 for m in lpn if abs(m.time_boot_ms - (r + dt)) < 60 and interp(track, m.time_boot_ms)), default=-1), 2))
            for r, _, _ in resets for dt in (1000, 2000, 5000, 10000)],
        "lpn_diff_m": {"n": len(diffs), "median": pct(diffs, 0.5), "p95": pct(diffs, 0.95), "max": max(diffs, default=None)},
        "lpn_diff_at_reset_m": {"n": len(diffs_reset), "max": max(diffs_reset, default=None),
                                "last": diffs_reset[-1] if diffs_reset else None},
        "gpi_diff_m": {"n": len(gpi_diffs), "median": pct(gpi_diffs, 0.5), "p95": pct(gpi_diffs, 0.95)},
        "ekf_flags_first": f"{after[0].flags:#06x}" if after else None,
        "ekf_reports_after": len(after),
        "ekf_reports_lost": sum(1 for m in after if m.flags & want != want or m.flags & CONST_POS),
        "ekf_pos_ratio_max": max((m.pos_horiz_variance for m in after), default=None),
        "ekf_vel_ratio_max": max((m.velocity_variance for m in after), default=None),
        "ap_texts": [t for t in ap_texts if t.startswith(("EKF3", "AHRS", "VisOdom", "VisualOdom"))],
        "unit_texts": unit_texts,
    }



def drive_faults(p: Pair, log: dict):
    """Boat failures on a running pair, each once the feed is steady again: the link cut for
    10 s (longer than the unit's 3 s autopilot timeout and EKF3's 7 s of aiding), a reboot of
    the autopilot under the unit, the autopilot's process stopped for 1.5 s (its simulated
    clock stalls and does not catch up: a jump of 1.5 s against the unit's). Times are the
    test's monotonic seconds, only to cut the record into windows."""

    def wait_for(pred, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return True
            time.sleep(0.2)
        return False

    def using_ext_nav_after(t0):
        return any(t > t0 and x == "EKF3 IMU0 is using external nav data" for t, x in p.ap.texts(comp=1))

    def odometry_after(t0):
        return any(t > t0 for t, _ in p.me.of("ODOMETRY", comp=200))

    if not wait_for(lambda: using_ext_nav_after(0), 90):
        return
    time.sleep(15)
    log["cut"] = time.monotonic()
    p.relay.up = False
    time.sleep(10)
    p.relay.up = True
    log["restored"] = time.monotonic()
    wait_for(lambda: odometry_after(log["restored"]), 30)
    time.sleep(20)
    log["reboot"] = time.monotonic()
    p.ap.conn.mav.command_long_send(p.sitl.sysid, 1, mavutil.mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
                                    0, 1, 0, 0, 0, 0, 0, 0)
    wait_for(lambda: using_ext_nav_after(log["reboot"] + 1), 60)
    log["reboot_nav"] = time.monotonic()
    time.sleep(20)
    log["pause"] = time.monotonic()
    # Shorter than the 3 s heartbeat timeout with its 1 s period: found by TIMESYNC alone.
    p.sitl.pause(1.5)
    log["resumed"] = time.monotonic()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Every SITL run of this file at once (each test below reads its own): one 245 s wall
    period for all of them."""
    tmp_path = tmp_path_factory.mktemp("ardusub")
    specs = [
        # The BlueROV2 setup: ODOMETRY, the sub's compass for yaw, the unit's default
        # (complementary) filter. System 7: the unit must adopt it.
        ("odom_compass", 7, {"VISO_TYPE": 1, "EK3_SRC1_YAW": 1}),
        # The Kalman filter: its first fix after the dive moves it 4.4 m at once, more than the
        # 3 m that step ODOMETRY's reset_counter.
        ("odom_kalman", 11, {"VISO_TYPE": 1, "EK3_SRC1_YAW": 1}, "SANS_FILTER = 1\n"),
        # Heading from the unit too.
        ("odom_extyaw", 8, {"VISO_TYPE": 1, "EK3_SRC1_YAW": 6}),
        # What the README used to say: VISO_TYPE 3, ModalAI's VOXL through the T265 backend,
        # with the same reset at the surfacing as odom_kalman.
        ("odom_viso3", 9, {"VISO_TYPE": 3, "EK3_SRC1_YAW": 1}, "SANS_FILTER = 1\n"),
        # The unit as a DVL: VISION_POSITION_DELTA, no position source (relative aiding).
        ("delta", 10, {"VISO_TYPE": 1, "EK3_SRC1_POSXY": 0, "EK3_SRC1_VELXY": 6, "EK3_SRC1_YAW": 1},
         "SANS_ODOM = 0\nSANS_SR_VPD = 5\n"),
        # The failures, through a relay that can cut the link.
        ("faults", 12, {"VISO_TYPE": 1, "EK3_SRC1_YAW": 1}),
    ]
    pairs = [Pair(tmp_path, *s) for s in specs]
    faults = pairs[-1]
    faults.relay = UdpRelay(faults.unit_port)
    # The SITL sends to the relay, the relay to the unit's own port.
    faults.sitl.stop()
    faults.sitl = Sitl(faults.dir, f"udpclient:127.0.0.1:{faults.relay.port}", sysid=12)
    fault_log = {}
    # The closed loop (closed_loop.py) in the same period, in a process of its own: its own
    # SITL and two units. The EKF takes the unit's position and its own IMU's velocity
    # (EK3_SRC1_VELXY = 0): in POSHOLD at the surface it wandered 6.6 m with it, 11.6 m with
    # the unit's velocity (6).
    loop_dir = tmp_path / "loop"
    loop = subprocess.Popen([sys.executable, str(ROOT / "tests" / "mavlink" / "closed_loop.py"), str(loop_dir),
                             json.dumps({"EK3_SRC1_VELXY": 0})],
                            stdout=subprocess.DEVNULL, stderr=open(tmp_path / "loop.err", "w"))
    # The long station keeping, in a third process: POSHOLD at the surface for HOLD_LONG_S,
    # its own SITL and units, in the same period too.
    hold_dir = tmp_path / "hold"
    hold = subprocess.Popen([sys.executable, str(ROOT / "tests" / "mavlink" / "closed_loop.py"), str(hold_dir),
                             json.dumps({"EK3_SRC1_VELXY": 0})],
                            env={**os.environ, "SANS_CLOSED_LOOP_HOLD_ONLY": "1",
                                 "SANS_CLOSED_LOOP_HOLD_SURFACE_S": str(HOLD_LONG_S)},
                            stdout=subprocess.DEVNULL, stderr=open(tmp_path / "hold.err", "w"))
    try:
        # Configured at once: each is a parameter round and a reboot.
        with ThreadPoolExecutor(len(pairs)) as ex:
            list(ex.map(lambda p: p.start(), pairs))
        driver = threading.Thread(target=drive_faults, args=(faults, fault_log), daemon=True)
        driver.start()
        for p in pairs:
            p.wait()
        driver.join(timeout=5)

        def result_of(proc, folder, err):
            try:
                proc.wait(timeout=420)  # its schedule is some 260 s; a bound only
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGINT)
                proc.wait(timeout=30)
            result = folder / "result.json"
            return (json.loads(result.read_text()) if result.exists()
                    else {"error": (tmp_path / err).read_text()[-2000:]})

        out_loop = result_of(loop, loop_dir, "loop.err")
        out_hold = result_of(hold, hold_dir, "hold.err")
        for p in pairs:
            # The autopilot's origin now, read by the recorder.
            p.ap.conn.mav.command_long_send(p.sitl.sysid, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                            mavutil.mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0)
        time.sleep(2)
        out = {p.name: summarise(p) for p in pairs}
        out["faults"]["log"] = fault_summary(faults, fault_log)
        out["closed_loop"] = out_loop
        out["hold"] = out_hold
        (tmp_path / "summary.json").write_text(json.dumps(out, indent=1, default=str))
        print(json.dumps({k: {kk: vv for kk, vv in v.items() if kk not in ("ap_texts", "unit_texts")}
                          for k, v in out.items()}, indent=1, default=str))
        yield out
    finally:
        for p in pairs:
            p.stop()
        faults.relay.stop()
        for proc in (loop, hold):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)  # it stops its SITL and units on the way out
                proc.wait(timeout=30)


def fault_summary(p, log):
    """Around each failure: what the unit said and sent, what the autopilot said, and how
    far apart their positions and clocks were. Paired by arrival here (loopback), not by the
    autopilot's clock, which restarts at the reboot."""
    def between(items, a, b):
        return [x for t, x in items if a <= t < b]

    if "pause" not in log:
        return {"log": log}
    end = time.monotonic()
    odo = p.me.of("ODOMETRY", comp=200)
    lpn = p.ap.of("LOCAL_POSITION_NED", comp=1)
    sets = p.me.of("SET_GPS_GLOBAL_ORIGIN", comp=200)

    def pos_diffs(a, b):
        out, i = [], 0
        for t, m in lpn:
            while i + 1 < len(odo) and odo[i + 1][0] <= t:
                i += 1
            if a <= t < b and odo and odo[i][0] <= t and t - odo[i][0] < 0.2:
                o = odo[i][1]
                out.append(math.hypot(m.x - o.x, m.y - o.y))
        return out

    def clock_diffs(a, b):
        out = []
        for t, m in odo:
            if a <= t < b:
                near = min(lpn, key=lambda x: abs(x[0] - t))
                if abs(near[0] - t) < 0.2:
                    out.append((m.time_usec * 1e-3 - t * 1e3) - (near[1].time_boot_ms - near[0] * 1e3))
        return out

    windows = {"link": (log["cut"], log["reboot"], log["restored"] + 15),
               "reboot": (log["reboot"], log["pause"], log["reboot_nav"] + 10),
               "pause": (log["pause"], end, log["resumed"] + 12)}
    out = {"log": {k: round(v - log["cut"], 1) for k, v in log.items()}}
    for name, (a, b, settled) in windows.items():
        rcs = between([(t, m.reset_counter) for t, m in odo], a, b)
        gap = max((t2 - t1 for (t1, _), (t2, _) in zip(odo, odo[1:]) if a <= t1 < b), default=None)
        d, c = pos_diffs(settled, b), clock_diffs(settled, b)
        out[name] = {
            "unit_texts": between(p.me.texts(comp=200), a, b),
            "ap_texts": [x for x in between(p.ap.texts(comp=1), a, b) if x.startswith("EKF3 IMU0")],
            "origin_sets": [(m.latitude, m.longitude) for m in between(sets, a, b)],
            "reset_counters": sorted(set(rcs)),
            "odometry_gap_s": gap,
            "settled_pos_diff_m": {"n": len(d), "median": pct(d, 0.5), "p95": pct(d, 0.95)},
            "settled_clock_diff_ms": statistics.median(c) if c else None,
        }
    return out


ODOMETRY_RUNS = ("odom_compass", "odom_kalman", "odom_extyaw", "odom_viso3")


def test_the_unit_joins_the_autopilot_gives_it_an_origin_once_and_syncs_to_its_clock(runs):
    for name in ODOMETRY_RUNS + ("delta",):
        r = runs[name]
        # Its heartbeat and every ODOMETRY on the autopilot's system once it joined.
        assert r["unit_sysid_after_join"] == [r["ap_sysid"]] and r["odometry_sysids"] in ([], [r["ap_sysid"]]), r
        # The SITL has no GPS and so no origin: three requests unanswered, then ours, once;
        # the autopilot's own GPS_GLOBAL_ORIGIN is it, and never another.
        assert r["origin_requests"] >= 3 and r["origin_sets"] == 1, r
        assert r["ap_origins"] == [r["unit_origin"]], r
        assert "EKF3 IMU0 origin set" in r["ap_texts"], r
        assert len(r["timesync_texts"]) == 1, r
        if name != "delta":
            # ODOMETRY's time_usec on the autopilot's clock: the two stamps of what arrives
            # here together differ by the link's and the streams' own latency. Measured
            # 5-20 ms (1.4 s, growing, before the unit synced every 10 s: the SITL runs
            # 0.5-1 % slow on this machine).
            assert abs(r["clock_diff_ms_median"]) < 60, r
            assert 9.5 <= r["odometry_hz"] <= 10.5, r


def test_ekf3_navigates_on_the_units_odometry_through_a_dive_and_a_surfacing(runs):
    for name in ("odom_compass", "odom_kalman", "odom_extyaw"):
        r = runs[name]
        assert "EKF3 IMU0 is using external nav data" in r["ap_texts"], r
        assert "EKF3 IMU1 is using external nav data" in r["ap_texts"], r
        # Attitude, horizontal and vertical velocity, relative and absolute horizontal
        # position, not in constant-position mode; kept while the unit fed it, and never a
        # rejected position (EKF_STATUS_REPORT's test ratios, 1 = the gate).
        assert r["ekf_flags_first"] == "0x033f" and r["ekf_reports_lost"] == 0, r
        assert r["ekf_reports_after"] > 600, r  # some 220 s of 4 Hz reports
        assert r["ekf_pos_ratio_max"] < 1 and r["ekf_vel_ratio_max"] < 1, r
        # The unit dived to 5 m and came back up.
        assert r["max_depth_m"] > 4.5 and r["surfaced_after_dive"], r
        # The autopilot's LOCAL_POSITION_NED against the unit's ODOMETRY at the same
        # instant of the autopilot's clock, and its GLOBAL_POSITION_INT through the origin.
        # EKF3 fuses the unit's position at the posErr it sends (2 m after a fix, 3 cm/s more
        # without: 8.8 m at the dive's end) with its own IMU, which feels no motion (the SITL
        # vehicle is not driven): it smooths the unit's track. Measured: median 0.6-1.0 m,
        # 95 % within 2.0-3.1 m, the worst 4.7-5.4 m while the complementary filter's surfacing
        # correction comes in steps (below).
        for key in ("lpn_diff_m", "gpi_diff_m"):
            assert r[key]["n"] > 1500 and r[key]["median"] < 1.5 and r[key]["p95"] < 4.0, (key, r)
        assert r["lpn_diff_m"]["max"] < 7.5, r
    # The Kalman filter's first fix after the dive moves it 4.4 m at once: one
    # reset_counter step, taken by EKF3 at once (no innovation gate: within 1.6 m a second
    # later, 0.9 m at 2 s).
    k = runs["odom_kalman"]
    assert len(k["resets"]) == 1 and 215_000 < k["resets"][0][0] < 240_000 and k["resets"][0][1] > 3, k
    after = dict(k["lpn_after_reset_m"])
    assert after[2] < 2.0 and after[5] < 2.0 and after[10] < 2.0, k
    # The complementary filter's surfacing correction (5 m over 3 s of fixes, each step under
    # the 3 m of a reset) is fused as measurements: within 1.5 m again in about 10 s.
    assert runs["odom_compass"]["resets"] == [], runs["odom_compass"]
    # External yaw: aligned from the unit's quaternion, not the compass.
    y = runs["odom_extyaw"]
    assert "EKF3 IMU0 yaw aligned" in y["ap_texts"], y
    assert not any("MAG0 initial yaw" in t for t in y["ap_texts"]), y


def test_viso_type_3_moves_the_units_frame_and_throws_the_surfacing_fix_away(runs):
    """VISO_TYPE 3 (ModalAI VOXL, the T265 backend) against 1 (MAVLink) on the same unit
    input, the Kalman filter, whose surfacing fix steps reset_counter."""
    v3, v1 = runs["odom_viso3"], runs["odom_kalman"]
    # Both are accepted, and the reset is seen ...
    assert v3["ekf_flags_first"] == "0x033f" and len(v3["resets"]) == 1, v3
    # ... but the T265 backend turns the unit's frame onto the EKF's yaw ("yaw shifted") and,
    # at each reset, shifts it onto the EKF's current position ("VisOdom: reset"): the
    # correction is discarded and the position drifts from the unit's (measured: 6.4 m
    # median, 11-12 m after the surfacing, against 0.9 m for VISO_TYPE 1).
    assert any(t.startswith("VisOdom: yaw shifted") for t in v3["ap_texts"]), v3
    assert "VisOdom: reset" in v3["ap_texts"], v3
    after3, after1 = dict(v3["lpn_after_reset_m"]), dict(v1["lpn_after_reset_m"])
    assert after3[5] > 4 and after3[10] > 4 and after1[10] < 2, (after3, after1)
    assert v3["lpn_diff_m"]["median"] > 3 * v1["lpn_diff_m"]["median"], (v3, v1)


def test_vision_position_delta_gives_relative_aiding(runs):
    d = runs["delta"]
    assert d["deltas"] > 900, d  # 5 Hz for about 220 s
    assert "EKF3 IMU0 fusing odometry" in d["ap_texts"], d
    # "Relative aiding" needs EKF3 to have learnt its gyro biases first: it came some 17 s
    # after the first delta (38 s after the EKF started), measured on the autopilot's clock.
    assert d["relative_aiding_ms"] is not None, d
    wait_s = (d["relative_aiding_ms"] - d["first_delta_ms"]) * 1e-3
    print(f"relative aiding {wait_s:.1f} s after the first VISION_POSITION_DELTA")
    assert 0 < wait_s < 45, d
    # Relative position and velocity only (no absolute position: 0x012f), then held.
    assert d["ekf_flags_first"] == "0x012f" and d["ekf_reports_lost"] == 0, d


def test_a_dropped_link_and_a_rebooted_autopilot_and_its_clock_jumping(runs):
    f = runs["faults"]["log"]
    first = runs["faults"]["unit_origin"]  # the one it set at the start
    link, reboot, pause = f["link"], f["reboot"], f["pause"]
    # The link cut for 10 s: the unit lost the autopilot, found it again, read its origin
    # (the same: not set again), stepped reset_counter once, and EKF3 follows it again.
    assert "autopilot lost" in link["unit_texts"] and "autopilot back: reading its origin again" in link["unit_texts"], f
    assert link["origin_sets"] == [] and link["reset_counters"] == [0, 1], f
    assert link["odometry_gap_s"] > 8, f
    assert link["settled_pos_diff_m"]["n"] > 50 and link["settled_pos_diff_m"]["median"] < 1.5, f
    # Rebooted under the unit (its heartbeat gap under the 3 s timeout: found by its boot
    # clock going back in TIMESYNC): the new boot has no origin and gets back the one it had;
    # EKF3 starts on the unit's navigation again, on the new clock.
    assert reboot["odometry_gap_s"] < 10, f
    assert any(t in reboot["unit_texts"] for t in ("autopilot rebooted: reading its origin again",
                                                   "autopilot back: reading its origin again")), f
    assert reboot["origin_sets"] == [first], f
    assert "EKF3 IMU0 origin set" in reboot["ap_texts"] and "EKF3 IMU0 is using external nav data" in reboot["ap_texts"], f
    assert len(reboot["reset_counters"]) == 2, f
    # A new EKF, from 10 s after it took the unit's navigation again: measured 1.2-1.5 m
    # (it weights its fresh IMU more at first).
    # The clock difference pairs the unit's stamps with the autopilot's by their arrival in this
    # process, so the test's own scheduling is in it: 90 ms once at load 10 from builds beside
    # it. A clock not followed after a reboot or a jump is off by seconds (the jump is 1.5 s).
    assert reboot["settled_pos_diff_m"]["median"] < 2.5 and abs(reboot["settled_clock_diff_ms"]) < 250, f
    assert runs["faults"]["ap_origins"] == [first], f
    # Its clock stalled 1.5 s (heartbeats within the timeout): the unit's TIMESYNC every 10 s
    # finds the jump and follows it; a clock that went on is no reboot: nothing else changes.
    assert "autopilot clock jumped -1.5 s" in pause["unit_texts"] or any(
        t.startswith("autopilot clock jumped -1.") for t in pause["unit_texts"]), f
    assert pause["origin_sets"] == [] and len(pause["reset_counters"]) == 1, f
    assert abs(pause["settled_clock_diff_ms"]) < 250, f


def test_closed_loop_the_unit_navigates_from_ardusubs_own_sensors_through_two_dives(runs):
    """Both filters on ArduSub's IMU, compass and pressure, a water-speed log and surface GPS
    (closed_loop.py), the vehicle driven through two survey dives; unit A's navigation is the
    autopilot's."""
    c = runs["closed_loop"]
    assert c["error"] is None, c
    assert len(c["dives"]) == 2, c
    for d in c["dives"]:
        # The error the first fix after the dive corrects, against SIM_STATE's truth, for
        # the complementary (A) and the Kalman (B) filter. Measured (four runs, 25-64 m
        # dives of 54-86 s): A 3.1-14.0 m, B 1.2-22.5 m (at most 15.1 m once the surface leg
        # was there; 4.5 and 10.1 m, 3.1 and 3.9 m on this schedule): 20 m is a third of a dive, 2x the unit's own auv-survey figure after
        # 3.2 min of dead reckoning (9.0 m, README), as these filters have only 40 s at the
        # surface to learn the current (there is none) beside the log's 5 % scale error.
        assert d["length_m"] > 20 and d["fix_after_s"] < 12, d
        assert d["err_A_m"] < 20 and d["err_B_m"] < 20, d
    # The autopilot navigates on the unit's: its LOCAL_POSITION_NED within 0.43 m (median) of
    # the unit's ODOMETRY at the same instant of its clock, 1.7 m (95 %) (measured).
    assert "EKF3 IMU0 is using external nav data" in c["ap_texts"], c
    assert c["ap_vs_unit_m"]["n"] > 1000 and c["ap_vs_unit_m"]["median"] < 1.5 and c["ap_vs_unit_m"]["p95"] < 4, c


def test_closed_loop_poshold_holds_at_the_surface_and_runs_away_submerged(runs):
    """POSHOLD with the unit as the only position source (GPS1_TYPE = 0)."""
    h = runs["closed_loop"]["poshold"]
    s, u = h["surface"], h["submerged"]
    assert s["modes"] == [POSHOLD] and u["modes"] == [POSHOLD], h
    # At the surface the fixes come through the unit every second: the true vehicle stayed
    # within 6.6 m of where it was (11.6 m with EK3_SRC1_VELXY = 6), chasing each fix's
    # correction, over 40 s (measured).
    assert s["seconds"] > 20 and s["wander_max_m"] < 15, s
    # Submerged, the log measures only forward speed through the water: motion sideways or
    # astern is invisible to the unit, so the position controller's push goes unanswered and
    # the sub sails off at full speed (measured: 1.9 m/s, 107-112 m in 60 s) while the unit
    # and the autopilot think it holds. This is what a BlueROV2 owner must know: no POSHOLD
    # under water on this navigation without a sensor of sideways motion (a DVL).
    # How fast it goes varies from run to run (in 20 s: 32 m in one run, 10.4 m with the unit
    # 7.8 m off in another): what holds is that it leaves, far beyond the surface's hold.
    assert u["seconds"] > 15 and u["wander_end_m"] > 5 and u["unit_err_end_m"] > 5, u
    assert 2.5 < u["depth_m"][0] and u["depth_m"][1] < 4.5, u


def test_closed_loop_poshold_holds_station_at_the_surface_for_three_minutes(runs):
    """The real use: the unit the autopilot's only position source, POSHOLD for HOLD_LONG_S."""
    h = runs["hold"]
    assert h.get("error") is None, h
    s = h["poshold"]["surface"]
    assert s["modes"] == [POSHOLD], s
    assert s["seconds"] > HOLD_LONG_S - 10, s
    # Measured: the largest distance from where the hold began in each minute 9.6, 10.3,
    # 11.7 m (this run, 175 s; 5.6, 7.3, 7.9, 8.8 m over 235 s after the dives,
    # docs/ardusub-closed-loop.md); the bound is the 55 s hold's, 15 m, in every minute: a hold
    # that drifts on fails it however well it started.
    minutes = s["wander_max_by_minute_m"]
    assert len(minutes) >= 3 and max(minutes) < 15, s
    # The unit still knows where the vehicle is (the fixes come through it every second).
    assert s["unit_err_end_m"] is not None and s["unit_err_end_m"] < 10, s


def test_closed_loop_when_the_feed_stops_ekf3_drops_position_and_nothing_else_happens(runs):
    """Unit A stopped in POSHOLD; times on the autopilot's clock from the last ODOMETRY."""
    a = runs["closed_loop"]["after_feed"]
    # Horizontal position flags gone at 7.0-7.4 s, "stopped aiding" at 15.0-15.2 s (measured);
    # then constant-position mode (0xa7). ArduSub's EKF failsafe, set to disarm
    # (FS_EKF_ACTION = 2), does not fire: it looks at the velocity and compass variances,
    # which stay under FS_EKF_THRESH; the sub stays armed in POSHOLD.
    assert a["pos_flag_lost_after_s"] is not None and 5 < a["pos_flag_lost_after_s"] < 10, a
    stopped = [t for t, x in a["texts"] if x == "EKF3 IMU0 stopped aiding"]
    assert stopped and 12 < stopped[0] < 18, a
    assert a["disarmed_after_s"] is None and a["mode_change"] is None, a


def test_closed_loop_tlog_replays_to_the_live_position(runs):
    """The session's .tlog (the ground station's link and the feeder's messages, as
    QGroundControl behind a router logs them) through `sans replay`: GPS only where the live
    unit had it (the feeder's fixes; the units' own repeats of their last fix are skipped)."""
    r = runs["closed_loop"]["replay"]
    # Measured: median 0.09 m, 95 % 0.39 m, worst 4.5 m (at a fix, where a few ms of
    # different arrival put the step at a different row) from the live unit A.
    assert r["n"] > 0.9 * r["live_rows"] and r["n"] > 1500, r
    assert r["median_m"] < 0.3 and r["p95_m"] < 1.0 and r["max_m"] < 6.0, r


def test_closed_loop_tlog_replays_with_gps_withheld_from_the_first_dive(runs):
    """`sans replay session.tlog --gps-outage S:1e6`, S half a second after the last fix before
    the first dive went under: the live run until the first surfacing fix (it had no GPS under
    water either), then dead reckoning on ArduSub's recorded IMU, compass and pressure and the
    log, scored against SIM_STATE."""
    w = runs["closed_loop"]["replay"]["withheld"]
    said = w["stderr"][-1]
    withheld = int(said.split("withheld ")[1].split(" ")[0])
    # Only the feeder's fixes after S are withheld (40 of 73 measured), no autopilot no-fix
    # message among them (it sends GPS_RAW_INT with no fix at 0°, 0°).
    assert 20 < withheld < 60 and "max" in said and float(said.split("max ")[1].split(" ")[0]) < 50, w
    # Measured: median 0.003 m, worst 0.12 m over 627 rows.
    same = w["same_until_fix"]
    assert same["n"] > 300 and same["median_m"] < 0.3 and same["max_m"] < 1.5, w
    # Measured in three runs: 6.8 and 10.5 m at the dives' ends, 11.3 m at the survey's end
    # (when POSHOLD is set, 2.2 min after the first dive began); 4.8, 6.6, 7.1 m; 9.5, 14.9,
    # 16.2 m. The fixes at the surface between the dives are withheld: the bounds are above
    # the live run's 20 m at a dive's end.
    assert len(w["err_dive_ends_m"]) == 2 and all(e is not None and e < 25 for e in w["err_dive_ends_m"]), w
    assert w["err_survey_end_m"] is not None and w["err_survey_end_m"] < 30 and w["minutes"] > 2, w
