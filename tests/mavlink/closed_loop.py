"""The closed loop on a real ArduSub (SITL): the unit navigates from the autopilot's own IMU,
compass and pressure sensor (`format = "mavlink"` inputs on `link:0`) and feeds that navigation
back as ODOMETRY (issue 18, items 2 and 3).

What ArduSub cannot give, a water-speed log and surface GPS, comes from `Feeder`: it reads the
simulator's true state (SIM_STATE: position, velocity, attitude) and adds the errors of the
unit's own simulated sensors (src/sim/sensors.rs, `SensorConfig::sans()`: a paddle wheel with
a 5 % scale error, 0.05 m/s noise, reading 0 below 0.25 m/s, 5 Hz; DGPS at 1 Hz, 1 m white noise
plus 1.5 m Gauss-Markov wander of 60 s, only with the antenna out of the water and 4 s after
surfacing). It sends them as a MAVLink peripheral would (AIRSPEED, GPS_RAW_INT), and writes
them into the session's .tlog beside the autopilot's own messages, as QGroundControl behind a
MAVLink router would log them.

Two units run on the same autopilot: unit A (the complementary filter, the default) feeds the
autopilot; unit B (the Kalman filter, component 201) hears the same sensors and sends no
navigation. The vehicle is driven with RC overrides in MANUAL through two survey dives, then
held in POSHOLD on the unit's navigation alone, then unit A is stopped. With
SANS_CLOSED_LOOP_HOLD_ONLY=1 the schedule is the station keeping alone: POSHOLD at the surface
for SANS_CLOSED_LOOP_HOLD_SURFACE_S, then unit A stopped.

Everything runs at 1x: the unit stamps real inputs with their arrival on its monotonic clock
(src/run.rs, `take_bytes`; README "Stamped on arrival"), so a SITL at --speedup X would feed it
X seconds of IMU per wall second and its integration would be X times short. Truth and the
units' positions are paired by their arrival here on loopback (SIM_STATE has no timestamp),
where the vehicle moves at most 1 m/s; the autopilot's events are put on its own boot clock
through LOCAL_POSITION_NED's time_boot_ms.
"""

import bisect
import csv
import json
import math
import os
import random
import signal
import socket
import struct
import subprocess
import threading
import time
from pathlib import Path

from conftest import BIN, ROOT, mavutil
from sitl import DIALECT_LOCK, EXTERNAL_NAV, Sitl, free_instance, free_udp_port

# The long station keeping (SANS_CLOSED_LOOP_HOLD_ONLY=1): no surface leg and no dives, POSHOLD
# at the surface for HOLD_SURFACE_S, then the feed stopped; test_ardusub.py runs it beside the
# whole schedule, so that the SITL tests still take one run's time.
HOLD_ONLY = os.environ.get("SANS_CLOSED_LOOP_HOLD_ONLY") == "1"

# Where this process picks its ports and SITL instance (test_ardusub.py's start at 21000 and 30;
# the hold-only run beside the whole schedule has its own).
CLOSED_LOOP_UDP_START = 28000 if HOLD_ONLY else 27000
CLOSED_LOOP_INSTANCE_START = 250 if HOLD_ONLY else 200

# ArduSub custom modes and RC channels (ArduSub's defaults: 3 throttle = vertical, 4 yaw,
# 5 forward, 6 lateral; 1500 neutral).
MANUAL, POSHOLD = 19, 16
CH_VERTICAL, CH_YAW, CH_FORWARD = 3, 4, 5

# The SITL's water (measured on it: SCALED_PRESSURE against SIM_STATE's depth over 0-9 m gave
# these two; its sensor model is ArduPilot's, not the sea's).
SITL_RHO = 1000.0

# The schedule, s from the start of the units (the SITL's clock runs with the wall at 1x).
SURFACE_START_S = 20   # fixes, origin, EKF on external nav, then armed
SURFACE_LEG_S = 15     # forward at the surface with fixes: both filters learn the current (none)
DIVE_DEPTH_M = 4.0
# Each dive: legs of (heading change deg (+ right), seconds forward at 1 m/s).
DIVES = [
    [(0, 12), (90, 6), (90, 12)],
    [(-90, 6), (-90, 10), (-90, 6)],
]
SURFACE_S = 12         # at the surface after a dive: the receiver's 4 s, then fixes
# POSHOLD at the surface (fixes), then; the test holds 30 s (the SITL tests' 6-minute budget),
# docs/ardusub-closed-loop.md gives a longer hold measured with this variable set.
HOLD_SURFACE_S = float(os.environ.get("SANS_CLOSED_LOOP_HOLD_SURFACE_S", "30"))
HOLD_DIVE_M = 3.0      # down to this depth in POSHOLD (the pilot's throttle), and
HOLD_SUBMERGED_S = 20  # held there on dead reckoning
AFTER_FEED_S = 20      # after unit A stops: what the autopilot does (its flags drop at 7 s)


def unit_config(path: Path, feeder_port: int, kalman: bool, feeds: bool):
    """configs/ardusub.toml's parameters (the feed) and the closed loop's two inputs."""
    base = (ROOT / "configs" / "ardusub.toml").read_text()
    params = [
        "SANS_FILTER = 1" if kalman else "SANS_FILTER = 0",
        f"SANS_RHO = {SITL_RHO}",
        "SANS_SR_POS = 10",
    ]
    if not feeds:
        # Hears the autopilot, says nothing to it: no ODOMETRY, no origin handshake.
        params += ["SANS_ODOM = 0", "SANS_SR_VPD = 0", "SANS_GPS_IN = 0", "SANS_SURF_FIX = 0"]
    keys = {p.split("=")[0].strip() for p in params}
    lines = [line for line in base.splitlines() if line.split("=")[0].strip() not in keys]
    text = "\n".join(lines) + "\n" + "\n".join(params) + f"""

# ArduSub's IMU0 and compass (RAW_IMU, which ArduPilot fills in mG, mrad/s, mgauss) and its
# depth sensor, on the link the navigation goes back on.
[[input]]
name = "autopilot"
url = "link:0"
format = "mavlink"
use = ["imu", "compass", "depth"]
imu_message = "RAW_IMU"
raw_gyro_rad_s_per_count = 0.001
raw_accel_m_s2_per_count = 0.00980665
raw_mag_gauss_per_count = 0.001
pressure_instance = 0

# The water-speed log and the surface GPS (the test's feeder), as a MAVLink peripheral.
[[input]]
name = "log-gps"
url = "udpin:127.0.0.1:{feeder_port}"
format = "mavlink"
use = ["water_speed", "gps"]
"""
    path.write_text(text)
    return path


class GaussMarkov:
    def __init__(self, sigma, tau_s, rng):
        self.sigma, self.tau_s, self.rng = sigma, tau_s, rng
        self.value = rng.gauss(0, sigma)

    def step(self, dt_s):
        phi = math.exp(-dt_s / self.tau_s)
        self.value = self.value * phi + self.sigma * math.sqrt(1 - phi * phi) * self.rng.gauss(0, 1)
        return self.value


class Tlog:
    """A .tlog as QGroundControl writes it: [8-byte big-endian µs since 1970][frame]."""

    def __init__(self, path: Path):
        self.f = open(path, "wb")
        self.lock = threading.Lock()
        self.frames = 0

    def write(self, buf: bytes):
        """Appends a frame stamped now; returns the stamp, s since 1970."""
        stamp_us = int(time.time() * 1e6)
        with self.lock:
            if not self.f.closed:
                self.f.write(struct.pack(">Q", stamp_us) + buf)
                self.frames += 1
        return stamp_us * 1e-6

    def close(self):
        with self.lock:
            self.f.close()


class Feeder:
    """The water-speed log (AIRSPEED, 5 Hz) and the surface GPS (GPS_RAW_INT, 1 Hz) from the
    SITL's true state, with the unit's simulated sensors' errors, to each unit's feeder port
    and into the .tlog. Seeded: the same errors every run."""

    def __init__(self, sysid, ports, tlog: Tlog, seed=18):
        self.rng = random.Random(seed)
        with DIALECT_LOCK:
            self.mav = mavutil.mavlink.MAVLink(None, srcSystem=sysid, srcComponent=158)  # PERIPHERAL
        self.mav.robust_parsing = True
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ports, self.tlog = ports, tlog
        self.scale = 1.0 + 0.05 * (1 if self.rng.random() < 0.5 else -1)
        self.wander = [GaussMarkov(1.5, 60.0, self.rng) for _ in range(2)]
        self.surfaced_at = None
        self.next_fix = 0.0
        self.state = None  # the latest SIM_STATE
        self.fixes = []    # (monotonic s, lat, lon) sent
        self.first_fix_utc = None  # its stamp in the .tlog: the replay's t = 0
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)

    def send(self, msg):
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        for p in self.ports:
            self.sock.sendto(buf, ("127.0.0.1", p))
        return self.tlog.write(buf)

    def _run(self):
        last = time.monotonic()
        while self.running:
            time.sleep(0.2)
            s = self.state
            now = time.monotonic()
            dt, last = now - last, now
            for w in self.wander:
                w.step(dt)
            if s is None:
                continue
            # Speed through the water: the body-forward part of the horizontal velocity (the
            # SITL has no current).
            fwd = s.vn * math.cos(s.yaw) + s.ve * math.sin(s.yaw)
            speed = fwd * self.scale + self.rng.gauss(0, 0.05)
            speed = 0.0 if fwd < 0.25 else max(0.0, speed)
            self.send(mavutil.mavlink.MAVLink_airspeed_message(0, speed, 32767, float("nan"), 0))
            depth = -s.alt
            if depth >= 0.3:
                self.surfaced_at = None
                continue
            if self.surfaced_at is None:
                self.surfaced_at = now
            if now - self.surfaced_at < 4.0 or now < self.next_fix:
                continue
            self.next_fix = now + 1.0
            lat0 = math.radians(s.lat_int * 1e-7)
            dn = self.wander[0].value + self.rng.gauss(0, 1.0)
            de = self.wander[1].value + self.rng.gauss(0, 1.0)
            lat = s.lat_int * 1e-7 + math.degrees(dn / 6378137.0)
            lon = s.lon_int * 1e-7 + math.degrees(de / (6378137.0 * math.cos(lat0)))
            vn, ve = s.vn + self.rng.gauss(0, 0.1), s.ve + self.rng.gauss(0, 0.1)
            cog = math.degrees(math.atan2(ve, vn)) % 360
            self.fixes.append((now, lat, lon))
            stamp = self.send(mavutil.mavlink.MAVLink_gps_raw_int_message(
                int(time.time() * 1e6), 4, int(lat * 1e7), int(lon * 1e7), 0, 90, 65535,
                int(math.hypot(vn, ve) * 100), int(cog * 100) % 36000, 9))
            if self.first_fix_utc is None:
                self.first_fix_utc = stamp

    def stop(self):
        self.running = False
        self.thread.join(timeout=2)
        self.sock.close()


class Session:
    """Reads the SITL's SERIAL0 (the ground station's link) into `msgs` and the .tlog, hands
    SIM_STATE to the feeder, sends a ground station's heartbeat each second and the pilot's
    RC override at 10 Hz (ArduSub's pilot-input failsafe wants one within 3 s)."""

    KEEP = {"SIM_STATE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "EKF_STATUS_REPORT", "STATUSTEXT",
            "HEARTBEAT", "ODOMETRY", "GPS_GLOBAL_ORIGIN", "SYS_STATUS"}

    def __init__(self, conn, tlog: Tlog, feeder: Feeder, sysid):
        self.conn, self.tlog, self.feeder, self.sysid = conn, tlog, feeder, sysid
        self.msgs = []
        self.rc = [1500] * 8
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        last_hb = last_rc = 0.0
        while self.running:
            now = time.monotonic()
            try:
                if now - last_hb >= 1.0:
                    last_hb = now
                    self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                                 0, 0, 0)
                if now - last_rc >= 0.1:
                    last_rc = now
                    self.conn.mav.rc_channels_override_send(self.sysid, 1, *self.rc)
                m = self.conn.recv_match(blocking=True, timeout=0.05)
            except Exception:  # noqa: BLE001 - the SITL stopped under us at the end
                time.sleep(0.1)
                continue
            if m is None:
                continue
            t = time.monotonic()
            self.tlog.write(m.get_msgbuf())
            kind = m.get_type()
            if kind == "SIM_STATE":
                self.feeder.state = m
            if kind in self.KEEP:
                self.msgs.append((t, m))

    def of(self, kind, comp=None):
        return [(t, m) for t, m in list(self.msgs)
                if m.get_type() == kind and (comp is None or m.get_srcComponent() == comp)]

    def stop(self):
        self.running = False
        self.thread.join(timeout=2)


class ClosedLoop:
    def __init__(self, tmp_path: Path, sysid=13, ap_params=None):
        self.ap_params = ap_params or {}
        self.dir = tmp_path / "closed_loop"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.sysid = sysid
        # This runs in a process of its own beside test_ardusub.py's runs, whose claims of ports
        # and SITL instances it cannot see: its own ranges, so that a port picked in both
        # processes (seen: a unit of each on 21000, one hearing two autopilots) cannot be.
        self.a_port, self.b_port = free_udp_port(CLOSED_LOOP_UDP_START), free_udp_port(CLOSED_LOOP_UDP_START)
        self.fa_port, self.fb_port = free_udp_port(CLOSED_LOOP_UDP_START), free_udp_port(CLOSED_LOOP_UDP_START)
        self.sitl = Sitl(self.dir, f"udpclient:127.0.0.1:{self.a_port}", sysid=sysid,
                         instance=free_instance(CLOSED_LOOP_INSTANCE_START),
                         extra_args=["--serial2", f"udpclient:127.0.0.1:{self.b_port}"])
        self.tlog_path = self.dir / "session.tlog"
        self.units = {}
        self.marks = {}  # name -> monotonic s
        self.dive_ends = []  # monotonic s at each surfacing (depth back under 0.3 m)
        self.error = None

    def configure(self):
        # The ground station's link (SERIAL0, channel 1): what QGroundControl would be streamed,
        # with the IMU and pressure at the rate the unit gets them, for the .tlog's replay.
        gcs = {"MAV1_RAW_SENS": 50, "MAV1_POSITION": 10, "MAV1_EXTRA3": 4, "MAV1_EXT_STAT": 2, "MAV1_EXTRA1": 0,
               "MAV1_EXTRA2": 0, "MAV1_RC_CHAN": 0, "MAV1_RAW_CTRL": 0, "MAV1_ADSB": 0}
        # The units' links (SERIAL1 and 2): the sensors at 50 Hz, nothing else.
        units = {f"MAV{n}_{s}": (50 if s == "RAW_SENS" else 0) for n in (2, 3)
                 for s in ("RAW_SENS", "POSITION", "EXTRA1", "EXTRA2", "EXTRA3", "EXT_STAT", "RC_CHAN", "RAW_CTRL",
                           "ADSB")}
        self.sitl.configure({**gcs, **units, **EXTERNAL_NAV, **self.ap_params})
        # EKF failsafe: disarm (ArduSub: 0 off, 1 warn, 2 disarm), so that what it does shows.
        # Set after the reboot, where it takes effect at once: saved in eeprom.bin with the
        # streams above, this SITL died of a floating point exception while starting after the
        # reboot (three starts of three; with either alone, none).
        self.sitl.set_params({"FS_EKF_ACTION": 2})

    def start_units(self, duration_s):
        for name, port, fport, kalman, feeds, compid in (("A", self.a_port, self.fa_port, False, True, 200),
                                                         ("B", self.b_port, self.fb_port, True, False, 201)):
            cfg = unit_config(self.dir / f"unit{name}.toml", fport, kalman, feeds)
            args = [str(BIN), "run", "--peripheral", "--compid", str(compid), "--config", str(cfg),
                    "--link", f"udpin:127.0.0.1:{port}", "--param-file", str(self.dir / f"params{name}.toml"),
                    "--duration", str(duration_s),
                    "--out", str(self.dir / f"unit{name}.csv"), "--record", str(self.dir / f"unit{name}.rec")]
            self.units[name] = subprocess.Popen(args, stderr=open(self.dir / f"unit{name}.err", "w"))

    def depth(self):
        s = self.feeder.state
        return None if s is None else -s.alt

    def yaw_deg(self):
        s = self.feeder.state
        return None if s is None else math.degrees(s.yaw)

    def set_rc(self, **ch):
        rc = [1500] * 8
        for k, v in ch.items():
            rc[int(k[2:]) - 1] = int(v)
        self.session.rc = rc

    def hold_depth(self, target_m, forward=1500, yaw=1500):
        """MANUAL with the pilot holding depth on the truth (a pilot's eye on the depth gauge)."""
        d = self.depth() or 0.0
        vertical = max(1300, min(1700, 1500 - 150 * (target_m - d)))
        self.set_rc(ch3=vertical, ch5=forward, ch4=yaw)

    def wait(self, seconds, fn=None):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if fn:
                fn()
            time.sleep(0.1)

    def turn(self, deg, target_m):
        """Turns by `deg` (+ right) with the yaw stick, holding depth."""
        start = self.yaw_deg()
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            done = (self.yaw_deg() - start + 540) % 360 - 180
            left = deg - done
            if abs(left) < 3:
                break
            self.hold_depth(target_m, yaw=1500 + (40 if left > 0 else -40))
            time.sleep(0.05)
        self.hold_depth(target_m)

    def command(self, cmd, *p):
        self.sitl.c.mav.command_long_send(self.sysid, 1, cmd, 0, *(list(p) + [0] * (7 - len(p))))

    def set_mode(self, mode):
        self.sitl.c.mav.set_mode_send(self.sysid, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def drive(self):
        """The pilot: a surface leg, the survey dives, POSHOLD, then the feed stopped."""
        self.wait(SURFACE_START_S)
        self.set_mode(MANUAL)
        self.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.wait(2)
        if HOLD_ONLY:
            self.marks["poshold"] = time.monotonic()
            self.set_mode(POSHOLD)
            self.wait(HOLD_SURFACE_S)
            self.marks["poshold_dive"] = time.monotonic()
            self.stop_feed()
            return
        self.wait(SURFACE_LEG_S, lambda: self.set_rc(ch5=1700))
        for i, legs in enumerate(DIVES):
            self.marks[f"dive{i}"] = time.monotonic()
            self.wait(8, lambda: self.hold_depth(DIVE_DEPTH_M))
            for turn, secs in legs:
                if turn:
                    self.turn(turn, DIVE_DEPTH_M)
                self.wait(secs, lambda: self.hold_depth(DIVE_DEPTH_M, forward=1700))
            self.set_rc(ch3=1700)
            deadline = time.monotonic() + 20
            while (self.depth() or 0) > 0.3 and time.monotonic() < deadline:
                time.sleep(0.1)
            self.dive_ends.append(time.monotonic())
            self.set_rc()
            self.wait(SURFACE_S)
        # Station keeping on the unit's navigation alone: at the surface, then submerged.
        self.marks["poshold"] = time.monotonic()
        self.set_mode(POSHOLD)
        self.wait(HOLD_SURFACE_S)
        self.marks["poshold_dive"] = time.monotonic()
        # POSHOLD's throttle is a climb rate; the pilot lets go at the depth.
        deadline = time.monotonic() + 20
        while (self.depth() or 0) < HOLD_DIVE_M and time.monotonic() < deadline:
            self.set_rc(ch3=1300)
            time.sleep(0.1)
        self.set_rc()
        self.marks["poshold_submerged"] = time.monotonic()
        self.wait(HOLD_SUBMERGED_S)
        self.stop_feed()

    def stop_feed(self):
        """Unit A stopped (Ctrl-C: it writes its --out and stops), then what the autopilot does."""
        self.marks["feed_stop"] = time.monotonic()
        self.units["A"].send_signal(signal.SIGINT)
        self.wait(AFTER_FEED_S)
        self.marks["end"] = time.monotonic()

    def duration_s(self):
        """A bound only: the units are stopped with Ctrl-C (A when the feed is to stop)."""
        return 900

    def run(self):
        self.configure()
        self.tlog = Tlog(self.tlog_path)
        self.feeder = Feeder(self.sysid, [self.fa_port, self.fb_port], self.tlog)
        # SIM_STATE (the truth) at 10 Hz on the ground station's link.
        self.sitl.c.mav.command_long_send(self.sysid, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                          108, 100_000, 0, 0, 0, 0, 0)
        self.session = Session(self.sitl.c, self.tlog, self.feeder, self.sysid)
        self.feeder.thread.start()
        self.marks["start"] = time.monotonic()
        self.start_units(self.duration_s())
        try:
            self.drive()
        except Exception as e:  # noqa: BLE001 - reported with the summary, asserted on
            self.error = repr(e)
        return self

    def stop(self):
        for u in self.units.values():
            if u.poll() is None:
                u.send_signal(signal.SIGINT)
                try:
                    u.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    u.kill()
                    u.wait()
        for part in ("session", "feeder"):
            if hasattr(self, part):
                getattr(self, part).stop()
        if hasattr(self, "tlog"):
            self.tlog.close()
        self.sitl.stop()

    # --- what happened, in numbers ---

    def truth_at(self, t):
        """SIM_STATE nearest in arrival to monotonic `t`."""
        states = self._states
        i = min(range(len(states)), key=lambda k: abs(states[k][0] - t))
        return states[i][1]

    def summary(self):
        s = self.session
        self._states = s.of("SIM_STATE")
        home = self._states[0][1]
        lat0 = math.radians(home.lat_int * 1e-7)

        def ne(lat_e7, lon_e7):
            return (math.radians((lat_e7 - home.lat_int) * 1e-7) * 6378137.0,
                    math.radians((lon_e7 - home.lon_int) * 1e-7) * 6378137.0 * math.cos(lat0))

        def unit_err(comp, t):
            """The unit's GLOBAL_POSITION_INT last sent before `t` against the truth then."""
            pos = [(tt, m) for tt, m in s.of("GLOBAL_POSITION_INT", comp) if tt <= t]
            if not pos:
                return None
            tt, m = pos[-1]
            truth = self.truth_at(tt)
            a, b = ne(m.lat, m.lon), ne(truth.lat_int, truth.lon_int)
            return math.hypot(a[0] - b[0], a[1] - b[1])

        # The end of a dive: the last estimate before the first fix after it (what the fix then
        # corrects).
        fixes = [t for t, _, _ in self.feeder.fixes]
        dives = []
        for i, end in enumerate(self.dive_ends):
            first_fix = next((t for t in fixes if t > end), None)
            start = self.marks.get(f"dive{i}")
            track = [ne(m.lat_int, m.lon_int) for t, m in self._states if start and start <= t <= end]
            length = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(track, track[1:]))
            dives.append({
                "length_m": length,
                "duration_s": end - start if start else None,
                "fix_after_s": None if first_fix is None else first_fix - end,
                "err_A_m": None if first_fix is None else unit_err(200, first_fix - 0.05),
                "err_B_m": None if first_fix is None else unit_err(201, first_fix - 0.05),
            })
        # The autopilot's own estimate against the unit's at the same time, through the dives.
        # POSHOLD: how far the true vehicle wandered from where it was when the mode was set.
        hold = {}

        def held(t0, t1):
            p0 = ne(self.truth_at(t0).lat_int, self.truth_at(t0).lon_int)
            track = [(t, ne(m.lat_int, m.lon_int), -m.alt) for t, m in self._states if t0 <= t <= t1]
            wander = [math.hypot(n - p0[0], e - p0[1]) for _, (n, e), _ in track]
            # The largest distance within each successive minute: whether the hold drifts on.
            by_minute = {}
            for (t, _, _), w in zip(track, wander):
                k = int((t - t0) // 60)
                by_minute[k] = max(by_minute.get(k, 0.0), w)
            return {"seconds": t1 - t0, "wander_max_m": max(wander, default=None),
                    "wander_max_by_minute_m": [by_minute[k] for k in sorted(by_minute)],
                    "wander_end_m": wander[-1] if wander else None,
                    "depth_m": [min((d for *_, d in track), default=None), max((d for *_, d in track), default=None)],
                    "modes": sorted({m.custom_mode for t, m in s.of("HEARTBEAT", 1) if t0 + 2 <= t <= t1}),
                    "unit_err_end_m": unit_err(200, t1)}

        if "feed_stop" in self.marks:
            # At the surface (from 5 s after POSHOLD was set: the vehicle stops first), and
            # submerged (from when the pilot let go at depth).
            hold["surface"] = held(self.marks["poshold"] + 5, self.marks["poshold_dive"])
            if "poshold_submerged" in self.marks:
                hold["submerged"] = held(self.marks["poshold_submerged"], self.marks["feed_stop"])
        # After the feed stopped: on the autopilot's clock (the last ODOMETRY's stamp is on it).
        after = {}
        if "feed_stop" in self.marks:
            odo = s.of("ODOMETRY", 200)
            last_odo_ms = odo[-1][1].time_usec * 1e-3 if odo else None
            arrivals = [(t, m.time_boot_ms) for t, m in s.of("LOCAL_POSITION_NED", 1)]

            def ap_ms(t):
                near = min(arrivals, key=lambda a: abs(a[0] - t))
                return near[1] + (t - near[0]) * 1e3

            t_stop = self.marks["feed_stop"]
            texts = [(ap_ms(t), m.text) for t, m in s.of("STATUSTEXT", 1) if t >= t_stop - 1]
            hbs = [(ap_ms(t), m.custom_mode, bool(m.base_mode & 128)) for t, m in s.of("HEARTBEAT", 1)
                   if t >= t_stop - 1]
            ekf = [(ap_ms(t), m.flags) for t, m in s.of("EKF_STATUS_REPORT", 1) if t >= t_stop - 1]
            disarm = next((ms for ms, _, armed in hbs if not armed), None)
            mode_change = next(((ms, mode) for ms, mode, _ in hbs if mode != POSHOLD), None)
            flags_drop = next((ms for ms, f in ekf if not f & 0x8), None)

            def rel(ms):
                return None if ms is None or last_odo_ms is None else (ms - last_odo_ms) * 1e-3

            after = {
                "texts": [(round(rel(ms), 2), x) for ms, x in texts],
                "disarmed_after_s": rel(disarm),
                "mode_change": None if mode_change is None else (rel(mode_change[0]), mode_change[1]),
                "pos_flag_lost_after_s": rel(flags_drop),
                "ekf_flags": [(round(rel(ms), 1), hex(f)) for ms, f in ekf][::4],
            }
        # The autopilot's LOCAL_POSITION_NED against the unit's ODOMETRY (its input), paired
        # on the autopilot's clock, while the feed ran.
        odo = sorted((m.time_usec * 1e-3, m.x, m.y) for _, m in s.of("ODOMETRY", 200))
        diffs = []
        if odo:
            keys = [o[0] for o in odo]
            for _, m in s.of("LOCAL_POSITION_NED", 1):
                i = bisect.bisect_left(keys, m.time_boot_ms)
                if 0 < i < len(odo) and odo[i][0] - odo[i - 1][0] < 200:
                    diffs.append(math.hypot(m.x - odo[i][1], m.y - odo[i][2]))
        diffs.sort()
        ap_texts = [m.text for _, m in s.of("STATUSTEXT", 1)]
        out = {
            "error": self.error,
            "dives": dives,
            "poshold": hold,
            "after_feed": after,
            "ap_vs_unit_m": {"n": len(diffs), "median": diffs[len(diffs) // 2] if diffs else None,
                             "p95": diffs[int(0.95 * len(diffs))] if diffs else None},
            "ap_texts": [t for t in ap_texts if t.startswith(("EKF3", "EKF", "Lost", "Failsafe", "Arm", "Disarm"))],
            "fixes": len(self.feeder.fixes),
            "tlog_frames": self.tlog.frames,
            "marks": {k: round(v - self.marks["start"], 1) for k, v in self.marks.items()},
            "dive_ends": [round(t - self.marks["start"], 1) for t in self.dive_ends],
        }
        (self.dir / "summary.json").write_text(json.dumps(out, indent=1, default=str))
        t0 = self.marks["start"]
        (self.dir / "raw.json").write_text(json.dumps({
            "truth": [(round(t - t0, 3), m.lat_int, m.lon_int, round(-m.alt, 2), round(math.degrees(m.yaw), 1),
                       round(m.vn, 3), round(m.ve, 3)) for t, m in self._states],
            "gpi": {c: [(round(t - t0, 3), m.lat, m.lon, m.hdg) for t, m in s.of("GLOBAL_POSITION_INT", c)]
                    for c in (1, 200, 201)},
            "fixes": [(round(t - t0, 3), lat, lon) for t, lat, lon in self.feeder.fixes],
        }))
        return out


def positions(csv_path: Path, utc_at_t0_s: float):
    """(UTC s, lat, lon) of an --out CSV's rows that have a position."""
    with open(csv_path) as f:
        return [(float(r["t_s"]) + utc_at_t0_s, float(r["lat_deg"]), float(r["lon_deg"]))
                for r in csv.DictReader(f) if r["lat_deg"]]


def distance_m(lat_a, lon_a, lat_b, lon_b):
    dn = math.radians(lat_b - lat_a) * 6378137.0
    de = math.radians(lon_b - lon_a) * 6378137.0 * math.cos(math.radians(lat_a))
    return math.hypot(dn, de)


def spread(diffs):
    diffs = sorted(diffs)
    return {"n": len(diffs), "median_m": diffs[len(diffs) // 2] if diffs else None,
            "p95_m": diffs[int(0.95 * len(diffs))] if diffs else None, "max_m": diffs[-1] if diffs else None}


def replay_tlog(loop: "ClosedLoop", out: Path, *extra):
    """`sans replay` of the session's .tlog with unit A's configuration (its parameters; a
    .tlog's inputs are its own): its rows' (UTC s, lat, lon), on the .tlog stamp of the first
    fix (the replay's t = 0), and the last lines it said."""
    r = subprocess.run([str(BIN), "replay", str(loop.tlog_path), "--config", str(loop.dir / "unitA.toml"),
                        "--out", str(out), *extra], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return positions(out, loop.feeder.first_fix_utc), r.stderr.strip().splitlines()[-2:]


def pair(live, rep, t_from=-math.inf, t_to=math.inf):
    """Distances from each live row (UTC s, lat, lon) in [t_from, t_to) to the replay's row
    at the same instant."""
    keys = [x[0] for x in rep]
    diffs = []
    for t, lat, lon in live:
        i = bisect.bisect_left(keys, t)
        if t_from <= t < t_to and 0 < i < len(rep) and rep[i][0] - t < 0.2:
            diffs.append(distance_m(lat, lon, rep[i][1], rep[i][2]))
    return diffs


def replay_against_live(loop: "ClosedLoop"):
    """The .tlog replayed against unit A's live rows at the same UTC instants (the live run's
    clock is its recording's utc0): as recorded, and with GPS withheld from the first dive on
    (from half a second after the last fix before it went under)."""
    rec = loop.dir / "unitA.rec"
    utc0 = float(next(line.split()[1] for line in rec.read_text().splitlines() if line.startswith("utc0")))
    live = positions(loop.dir / "unitA.csv", utc0)
    rep, said = replay_tlog(loop, loop.dir / "replay.csv")
    out = {"stderr": said, "live_rows": len(live), **spread(pair(live, rep))}
    if loop.dive_ends and "dive0" in loop.marks:
        # Monotonic s here to UTC s: the first fix was stamped as it was sent.
        first_mono = loop.feeder.fixes[0][0]

        def utc(mono):
            return loop.feeder.first_fix_utc + (mono - first_mono)

        # From half a second after the last fix before the first dive went under: the sub sinks
        # some seconds after the pilot starts the dive, and the live unit fused those fixes.
        fixes = [t for t, _, _ in loop.feeder.fixes]
        last_surface = max(t for t in fixes if t < loop.dive_ends[0])
        from_mono = last_surface + 0.5
        from_s = utc(from_mono) - loop.feeder.first_fix_utc
        fix_after = next(t for t in fixes if t > loop.dive_ends[0])
        rep_w, said_w = replay_tlog(loop, loop.dir / "replay-withheld.csv", "--gps-outage", f"{from_s:.3f}:1e6")
        # Until the first fix after the dive the live unit had no GPS either: the same rows.
        same = spread(pair(live, rep_w, utc(from_mono), utc(fix_after)))
        # From then on the replay dead-reckons on ArduSub's recorded sensors and the log: its
        # distance from the truth (SIM_STATE, on its arrival here) at each dive's end and at
        # the survey's end, when POSHOLD is set (after it, under water, the sub is pushed
        # sideways where the log cannot see it).
        keys = [x[0] for x in rep_w]

        def err_at(mono):
            i = bisect.bisect_left(keys, utc(mono))
            if not 0 < i < len(rep_w):
                return None
            truth = loop.truth_at(mono)
            return distance_m(truth.lat_int * 1e-7, truth.lon_int * 1e-7, rep_w[i][1], rep_w[i][2])

        end = loop.marks.get("poshold", loop.dive_ends[-1])
        out["withheld"] = {"stderr": said_w, "from_s": from_s, "same_until_fix": same,
                           "err_dive_ends_m": [err_at(t) for t in loop.dive_ends],
                           "err_survey_end_m": err_at(end), "minutes": (end - loop.marks["dive0"]) / 60}
    return out


if __name__ == "__main__":
    # A process of its own (as test_ardusub.py starts it): its 300 messages a second are parsed
    # under its own interpreter lock, not the other SITL recorders', whose arrival times the
    # clock checks use. Ctrl-C (SIGINT) stops it cleanly.
    import sys
    tmp = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/closed_loop")
    tmp.mkdir(parents=True, exist_ok=True)
    loop = ClosedLoop(tmp, ap_params=json.loads(sys.argv[2]) if len(sys.argv) > 2 else None)
    try:
        loop.run()
        time.sleep(1)
    finally:
        loop.stop()
    try:
        summary = loop.summary()
        summary["replay"] = replay_against_live(loop)
    except Exception as e:  # noqa: BLE001 - the tests assert on "error"
        summary = {"error": f"{loop.error}; summary: {e!r}"}
    (tmp / "result.json").write_text(json.dumps(summary, indent=1, default=str))
    print(json.dumps(summary, indent=1, default=str))
