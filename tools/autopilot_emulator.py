#!/usr/bin/env python3
"""An autopilot emulator: plays ArduPilot/ArduSub or PX4 to a SANS unit and checks every message
the unit sends it the way the autopilot's own code would take it. No autopilot simulator can be
installed where SANS is built; this is the stand-in, and every check names the behaviour of the
real code it mirrors (ArduPilot: libraries/GCS_MAVLink/GCS_Common.cpp, libraries/AP_VisualOdom,
libraries/AP_NavEKF3, libraries/AP_GPS/AP_GPS_MAV.cpp; PX4: src/modules/mavlink/mavlink_receiver.cpp,
src/modules/ekf2; see ../shared/reference/mavlink.md, "Autopilots").

    autopilot_emulator.py --autopilot ardupilot|px4 --connect udpout:127.0.0.1:14600 --duration 20
        [--origin LAT,LON | (no origin: the unit must set it)] [--expect ODOMETRY,GPS_INPUT,...]
        [--report report.json]

It exits 0 when every check held and every expected message came; otherwise 1, listing what
failed. It runs for --duration seconds.
"""

import argparse
import contextlib
import json
import math
import os
import socket
import sys
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"
ROOT = Path(__file__).resolve().parents[1]
DIALECT_DIR = ROOT / "target" / "pymavlink"

import pymavlink.dialects.v20 as _v20  # noqa: E402

_v20.__path__.insert(0, str(DIALECT_DIR))
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("sans")
M = mavutil.mavlink
R_EARTH_M = 6378137.0

# An autopilot's clock that is not the unit's: 1234.5 s since its boot when we start.
CLOCK_OFFSET_NS = 1_234_500_000_000 - time.monotonic_ns()


def ap_now_ns():
    return time.monotonic_ns() + CLOCK_OFFSET_NS


class Checker:
    def __init__(self, autopilot, origin, expect, tolerance_m):
        self.tolerance_m = tolerance_m
        self.gps_inputs = []
        self.autopilot = autopilot
        self.origin = origin  # (lat, lon) or None
        self.origin_given = origin is not None
        self.expect = set(expect)
        self.failures = []
        self.counts = {}
        self.last_reset = None
        self.last_time_usec = {}
        self.lags_ms = {}  # per message: time_usec's lag behind our clock at arrival, after sync
        self.odometry_usec = []  # ODOMETRY time_usec: the unit's own spacing of its stream
        self.unit = None  # (sysid, compid) of the unit
        self.synced_at = None  # when the unit was sent our TIMESYNC answer (monotonic s)
        self.origin_sets = 0
        self.last_global = None  # the unit's GLOBAL_POSITION_INT (fused)
        # ODOMETRY's reset_counter when that GLOBAL_POSITION_INT came: a position sent after a
        # reset (a fix after a dive moves it metres at once) is not compared with one before.
        self.reset_at_global = None
        self.raw_fixes = []  # the unit's GPS_RAW_INT (raw) lat/lon, 1e7
        self.position_checks = 0
        self.max_position_diff_m = 0.0
        self.estimator_types = set()  # ODOMETRY's estimator_type values seen
        self.pos_errs_m = []  # ODOMETRY's posErr as ArduPilot computes it, when known

    def fail(self, mirrors, what):
        text = f"{what} [{self.autopilot}: {mirrors}]"
        if text not in self.failures:
            self.failures.append(text)

    def count(self, name):
        self.counts[name] = self.counts.get(name, 0) + 1

    def check_time(self, name, time_usec):
        # Both autopilots take time_usec as the time of validity (ArduPilot:
        # correct_offboard_timestamp_usec_to_ms; PX4: timesync sync_stamp): it must not go back,
        # and once our TIMESYNC answer is in, it must be on our clock.
        prev = self.last_time_usec.get(name)
        if prev is not None and time_usec < prev:
            self.fail("a timestamp going back is a jump of the offboard clock", f"{name}.time_usec went back {prev} -> {time_usec}")
        self.last_time_usec[name] = time_usec
        # A message sent before our answer reached the unit may still be on the way: 0.2 s grace.
        if self.synced_at is not None and time.monotonic() - self.synced_at > 0.2:
            lag_ms = (ap_now_ns() / 1000 - time_usec) / 1000
            # Never from our future. How late a message arrives is up to the machine (a busy one
            # delays the unit and us by hundreds of ms), so the lag is judged at its least, at
            # the end (`lags_on_our_clock`): a stamp on another clock is off at every message.
            if lag_ms < -20:
                self.fail("time_usec on the autopilot's clock after TIMESYNC", f"{name}.time_usec is {-lag_ms:.0f} ms ahead of our clock")
            self.lags_ms.setdefault(name, []).append(lag_ms)

    def lags_on_our_clock(self):
        for name, lags in self.lags_ms.items():
            if min(lags) > 250:
                self.fail("time_usec on the autopilot's clock after TIMESYNC", f"{name}.time_usec at least {min(lags):.0f} ms behind our clock")

    def ned_to_latlon(self, x, y):
        # WGS-84 radii of curvature at the origin: good to centimetres over a few kilometres.
        lat0, lon0 = self.origin
        e2 = 6.69437999014e-3
        s = math.sin(math.radians(lat0))
        m = R_EARTH_M * (1 - e2) / (1 - e2 * s * s) ** 1.5
        n = R_EARTH_M / math.sqrt(1 - e2 * s * s)
        return lat0 + math.degrees(x / m), lon0 + math.degrees(y / (n * math.cos(math.radians(lat0))))

    def odometry(self, m):
        self.count("ODOMETRY")
        if self.autopilot == "ardupilot":
            if m.frame_id != M.MAV_FRAME_LOCAL_FRD or m.child_frame_id != M.MAV_FRAME_BODY_FRD:
                self.fail("GCS_MAVLINK::handle_odometry returns silently unless LOCAL_FRD/BODY_FRD", f"frames {m.frame_id}/{m.child_frame_id}")
        else:
            if m.frame_id not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_FRD):
                self.fail("mavlink_receiver handle_message_odometry: frame not supported", f"frame_id {m.frame_id}")
            if m.child_frame_id != M.MAV_FRAME_BODY_FRD:
                self.fail("mavlink_receiver: 'Body frame not supported', velocity dropped", f"child_frame_id {m.child_frame_id}")
        if self.origin is None:
            self.fail("AP_VisualOdom/EKF: positions are relative to an EKF origin", "ODOMETRY before the autopilot has an origin")
        vals = [m.x, m.y, m.z, m.vx, m.vy, m.vz, m.rollspeed, m.pitchspeed, m.yawspeed, *m.q]
        if not all(math.isfinite(v) for v in vals):
            self.fail("EKF rejects non-finite pose and velocity", f"non-finite ODOMETRY {vals}")
        qn = math.sqrt(sum(v * v for v in m.q))
        if abs(qn - 1) > 1e-3:
            self.fail("the quaternion turns the body velocity to earth axes", f"|q| = {qn}")
        c = m.pose_covariance
        if not math.isnan(c[0]):
            if not all(math.isfinite(v) for v in c):
                self.fail("ODOMETRY: NaN only in the first element, meaning unknown", f"pose_covariance {c}")
            diag = [c[i] for i in (0, 6, 11, 15, 18, 20)]
            if min(diag) < 0:
                self.fail("posErr = sqrt(c0+c6+c11), angErr = sqrt(c15+c18+c20)", f"negative variance {diag}")
            pos_err = math.sqrt(c[0] + c[6] + c[11])
            if not (0 < pos_err < 1000):
                self.fail("AP_VisualOdom posErr", f"posErr {pos_err}")
            self.pos_errs_m.append(pos_err)
        v = m.velocity_covariance
        if self.autopilot == "px4" and not math.isnan(v[0]):
            # EKF2_EV_NOISE_MD = 0 takes the velocity variance from the message's diagonal.
            vdiag = [v[i] for i in (0, 6, 11)]
            if not all(math.isfinite(x) for x in v) or min(vdiag) <= 0:
                self.fail("EKF2 external vision: velocity variance from velocity_covariance", f"velocity_covariance {v}")
        if not (-1 <= m.quality <= 100):
            self.fail("quality -1 failed, 0 unknown, 1..100", f"quality {m.quality}")
        if self.autopilot == "px4" and m.quality == 0:
            self.fail("EKF2_EV_QMIN compares quality; 0 is 'unknown'", "quality 0")
        if self.last_reset is not None:
            step = (m.reset_counter - self.last_reset) % 256
            if step > 8:
                self.fail("reset_counter only counts up (the EKF resets on each change)", f"reset_counter {self.last_reset} -> {m.reset_counter}")
        self.last_reset = m.reset_counter
        self.estimator_types.add(m.estimator_type)
        if self.autopilot == "px4":
            # handle_message_odometry (v1.14 on) publishes to EKF2's visual odometry only for
            # these; MOCAP goes to a topic EKF2 does not read; GPS, GPS_INS, LIDAR and
            # AUTOPILOT are dropped as unsupported.
            ev = (M.MAV_ESTIMATOR_TYPE_UNKNOWN, M.MAV_ESTIMATOR_TYPE_NAIVE, M.MAV_ESTIMATOR_TYPE_VISION, M.MAV_ESTIMATOR_TYPE_VIO)
            if m.estimator_type not in ev:
                self.fail("mavlink_receiver: ODOMETRY estimator_type unsupported, dropped", f"{m.estimator_type}")
        elif m.estimator_type > M.MAV_ESTIMATOR_TYPE_AUTOPILOT:
            # GCS_MAVLINK::handle_odometry does not read it; it must still be a MAV_ESTIMATOR_TYPE.
            self.fail("estimator_type is a MAV_ESTIMATOR_TYPE", f"{m.estimator_type}")
        self.check_time("ODOMETRY", m.time_usec)
        self.odometry_usec.append(m.time_usec)
        # The position is the unit's own, relative to our origin.
        if self.origin is not None and self.last_global is not None and m.reset_counter == self.reset_at_global:
            lat, lon = self.ned_to_latlon(m.x, m.y)
            glat, glon = self.last_global.lat * 1e-7, self.last_global.lon * 1e-7
            d = math.hypot((lat - glat) * math.radians(1) * R_EARTH_M, (lon - glon) * math.radians(1) * R_EARTH_M * math.cos(math.radians(lat)))
            self.position_checks += 1
            self.max_position_diff_m = max(self.max_position_diff_m, d)
            if d > self.tolerance_m:
                self.fail("the local position is relative to the autopilot's origin", f"ODOMETRY {d:.1f} m from the unit's GLOBAL_POSITION_INT")

    def gps_input(self, m):
        self.count("GPS_INPUT")
        if self.autopilot == "px4":
            self.fail("PX4 ignores GPS_INPUT", "GPS_INPUT sent to PX4")
        if m.fix_type < 3:
            self.fail("AP_GPS_MAV: jitter correction only with fix_type >= 3", f"fix_type {m.fix_type}")
        if m.time_week == 0:
            self.fail("AP_GPS_MAV: jitter correction only with time_week > 0", "time_week 0")
        if not (m.yaw == 0 or 1 <= m.yaw <= 36000):
            self.fail("GPS_INPUT yaw: 0 none, 36000 north", f"yaw {m.yaw}")
        if not (-90e7 <= m.lat <= 90e7 and -180e7 <= m.lon <= 180e7):
            self.fail("AP_GPS_MAV lat/lon degE7", f"{m.lat} {m.lon}")
        self.gps_inputs.append((m.lat, m.lon, m.time_usec))
        self.check_time("GPS_INPUT", m.time_usec)

    def gps_inputs_are_raw(self):
        # Raw fixes only: each must be one the GPS gave (the unit's GPS_RAW_INT mirrors them),
        # never the fused solution. GPS_RAW_INT shows the last fix at each of the unit's ticks;
        # a unit starved on a busy machine takes several fixes in one tick (they then share its
        # time_usec), and only the last of those can be mirrored: the others are not judged.
        # A unit sending its solution does so at every fix, the last of a tick too.
        raw = set(self.raw_fixes)
        for k, (lat, lon, t) in enumerate(self.gps_inputs):
            if k + 1 < len(self.gps_inputs) and self.gps_inputs[k + 1][2] == t:
                continue
            if (lat, lon) not in raw:
                self.fail("PR #33041: a fused INS solution as GPS_INPUT counts the IMU twice", f"GPS_INPUT {lat},{lon} is no raw fix")

    def vision_delta(self, m):
        self.count("VISION_POSITION_DELTA")
        if self.autopilot == "px4":
            self.fail("PX4 has no VISION_POSITION_DELTA", "sent to PX4")
        if not (0 < m.time_delta_usec < 1_000_000):
            self.fail("AP_VisualOdom: the delta is a velocity over time_delta_usec", f"time_delta_usec {m.time_delta_usec}")
        if not (0 <= m.confidence <= 100):
            self.fail("confidence 0..100 scales the velocity error", f"confidence {m.confidence}")
        vals = [*m.angle_delta, *m.position_delta]
        if not all(math.isfinite(v) for v in vals):
            self.fail("non-finite deltas", f"{vals}")
        speed = math.sqrt(sum(v * v for v in m.position_delta)) / max(m.time_delta_usec * 1e-6, 1e-6)
        if speed > 10:
            self.fail("a position delta is a DVL's movement, never a GPS reset", f"{speed:.1f} m/s in a delta")
        self.check_time("VISION_POSITION_DELTA", m.time_usec)

    def surface_fix_command(self, m):
        self.count("MAV_CMD_EXTERNAL_POSITION_ESTIMATE")
        if self.autopilot == "px4":
            self.fail("PX4 takes GLOBAL_POSITION_SENSOR for absolute fixes", "EXTERNAL_POSITION_ESTIMATE to PX4")
        if m.frame not in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            self.fail("GCS_MAVLINK::handle_command_int_external_position_estimate: global frame", f"frame {m.frame}")
        if not (-90e7 <= m.x <= 90e7 and -180e7 <= m.y <= 180e7):
            self.fail("lat/lon degE7 in x/y", f"{m.x} {m.y}")
        if not (0 <= m.param1 < 250.0):
            self.fail("transmission_time wraps at no more than 250 s", f"param1 {m.param1}")

    def global_position_sensor(self, m):
        self.count("GLOBAL_POSITION_SENSOR")
        if self.autopilot != "px4":
            self.fail("ArduPilot takes MAV_CMD_EXTERNAL_POSITION_ESTIMATE", "GLOBAL_POSITION_SENSOR to ArduPilot")
        if not (-90e7 <= m.lat <= 90e7 and -180e7 <= m.lon <= 180e7):
            self.fail("lat/lon degE7", f"{m.lat} {m.lon}")
        if not (math.isnan(m.eph) or m.eph > 0):
            self.fail("eph is a standard deviation", f"eph {m.eph}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--autopilot", choices=["ardupilot", "px4"], required=True)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--duration", type=float, default=20)
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--origin", help="LAT,LON: the autopilot has this EKF origin; without it, it has none")
    ap.add_argument("--expect", default="ODOMETRY", help="comma-separated messages that must come")
    ap.add_argument("--min-rate", type=float, default=None, help="ODOMETRY rate the autopilot needs, Hz")
    ap.add_argument("--tolerance-m", type=float, default=1.0, help="ODOMETRY against the unit's GLOBAL_POSITION_INT")
    ap.add_argument("--report")
    a = ap.parse_args()
    origin = tuple(float(v) for v in a.origin.split(",")) if a.origin else None
    expect = [e for e in a.expect.split(",") if e]
    ck = Checker(a.autopilot, origin, expect, a.tolerance_m)
    min_rate = a.min_rate if a.min_rate is not None else (4.0 if a.autopilot == "ardupilot" else 25.0)

    conn = mavutil.mavlink_connection(a.connect, source_system=a.sysid, source_component=1)
    # A deep receive queue: on a busy machine we read late, and a datagram dropped on a full
    # queue may be the one surface fix the unit sends. SO_RCVBUFFORCE needs root; SO_RCVBUF is
    # capped at net.core.rmem_max. Frames lost all the same are counted (sequence numbers).
    for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
        with contextlib.suppress(OSError, TypeError):
            conn.port.setsockopt(socket.SOL_SOCKET, opt, 8 << 20)
            break
    kind = M.MAV_AUTOPILOT_ARDUPILOTMEGA if a.autopilot == "ardupilot" else M.MAV_AUTOPILOT_PX4
    start = time.monotonic()
    next_hb = 0.0
    next_ts = 0.0
    px4_offsets = []
    while time.monotonic() - start < a.duration:
        now = time.monotonic()
        if now >= next_hb:
            conn.mav.heartbeat_send(M.MAV_TYPE_SUBMARINE, kind, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, M.MAV_STATE_ACTIVE)
            next_hb = now + 1.0
        if a.autopilot == "px4" and now >= next_ts:
            # PX4's Timesync sends requests on every link and converts offboard stamps with them.
            conn.mav.timesync_send(0, ap_now_ns(), 0, 0)
            next_ts = now + 1.0
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is None:
            continue
        t = m.get_type()
        if t == "BAD_DATA":
            continue
        src = (m.get_srcSystem(), m.get_srcComponent())
        if src == (a.sysid, 1):
            continue
        if t == "HEARTBEAT":
            if m.autopilot != M.MAV_AUTOPILOT_INVALID:
                ck.fail("a peripheral's heartbeat says MAV_AUTOPILOT_INVALID", f"autopilot {m.autopilot}")
            if src[0] == a.sysid and src[1] != 1:
                ck.unit = src
            continue
        if src[0] != a.sysid:
            # Until it adopts our system id the unit is another vehicle; nothing it sends counts.
            if t in ("ODOMETRY", "GPS_INPUT", "VISION_POSITION_DELTA"):
                ck.fail("messages of another system are not the vehicle's", f"{t} from system {src[0]}")
            continue
        if t == "TIMESYNC":
            if m.tc1 == 0:
                # GCS_MAVLINK::handle_timesync answers with its clock, to the sender.
                conn.mav.timesync_send(ap_now_ns(), m.ts1, src[0], src[1])
                if ck.synced_at is None:
                    ck.synced_at = time.monotonic()
            else:
                rtt = ap_now_ns() - m.ts1
                px4_offsets.append((m.tc1 - (m.ts1 + ap_now_ns()) / 2) / 1e6)
                if rtt > 1e9:
                    ck.fail("Timesync: a reply older than a second is dropped", f"rtt {rtt/1e6:.0f} ms")
        elif t == "COMMAND_LONG":
            if m.command == M.MAV_CMD_REQUEST_MESSAGE and int(m.param1) == 49:
                if ck.origin is not None:
                    conn.mav.command_ack_send(m.command, M.MAV_RESULT_ACCEPTED, 0, 0, src[0], src[1])
                    la, lo = ck.origin
                    conn.mav.gps_global_origin_send(int(la * 1e7), int(lo * 1e7), 0, int(time.time() * 1e6))
                else:
                    # try_send_message(MSG_ORIGIN) fails without an origin: MAV_RESULT_FAILED.
                    conn.mav.command_ack_send(m.command, M.MAV_RESULT_FAILED, 0, 0, src[0], src[1])
            else:
                conn.mav.command_ack_send(m.command, M.MAV_RESULT_UNSUPPORTED, 0, 0, src[0], src[1])
        elif t == "SET_GPS_GLOBAL_ORIGIN":
            ck.count("SET_GPS_GLOBAL_ORIGIN")
            if m.target_system != a.sysid:
                ck.fail("handle_set_gps_global_origin checks target_system", f"target {m.target_system}")
            if ck.origin is not None:
                ck.fail("the EKF origin is set once and never moved", "SET_GPS_GLOBAL_ORIGIN when an origin exists")
            else:
                ck.origin = (m.latitude * 1e-7, m.longitude * 1e-7)
                ck.origin_sets += 1
                # AP_AHRS sends GPS_GLOBAL_ORIGIN when it is set.
                conn.mav.gps_global_origin_send(m.latitude, m.longitude, m.altitude, int(time.time() * 1e6))
        elif t == "ODOMETRY":
            ck.odometry(m)
        elif t == "GPS_INPUT":
            ck.gps_input(m)
        elif t == "VISION_POSITION_DELTA":
            ck.vision_delta(m)
        elif t == "COMMAND_INT" and m.command == M.MAV_CMD_EXTERNAL_POSITION_ESTIMATE:
            ck.surface_fix_command(m)
            conn.mav.command_ack_send(m.command, M.MAV_RESULT_ACCEPTED, 0, 0, src[0], src[1])
        elif t == "GLOBAL_POSITION_SENSOR":
            ck.global_position_sensor(m)
        elif t == "GLOBAL_POSITION_INT":
            ck.last_global = m
            ck.reset_at_global = ck.last_reset
        elif t == "GPS_RAW_INT":
            ck.raw_fixes.append((m.lat, m.lon))

    ck.gps_inputs_are_raw()
    if ck.unit is None:
        ck.fail("a peripheral joins the autopilot's system", f"no heartbeat from a component of system {a.sysid}")
    for name in expect:
        if ck.counts.get(name, 0) == 0:
            ck.fail("expected", f"no {name} came")
    ck.lags_on_our_clock()
    # The ODOMETRY rate on the unit's own clock (time_usec; one time base throughout, ODOMETRY
    # waits for TIMESYNC): the mean spacing of the middle 80 % of the intervals. The unit's 10 ms
    # tick makes a 30 Hz stream 30 and 40 ms intervals; a busy machine stretches a few intervals
    # where the unit was starved (it then skips a message, not bursts), which the trim leaves out,
    # and a stream at the wrong rate is wrong in most intervals, which it does not.
    usec = ck.odometry_usec
    rate = 0.0
    if len(usec) > 10:
        gaps = sorted(b - a for a, b in zip(usec, usec[1:]))
        cut = len(gaps) // 10
        middle = gaps[cut:len(gaps) - cut]
        rate = 1e6 * len(middle) / sum(middle) if sum(middle) > 0 else math.inf
        if rate < min_rate:
            ck.fail("ODOMETRY rate (ArduPilot: 4 Hz or more; PX4 EKF2: 30-50 Hz)", f"{rate:.1f} Hz")
    if not ck.origin_given and ck.counts.get("ODOMETRY") and ck.origin_sets != 1:
        ck.fail("set the origin only when there is none, once", f"{ck.origin_sets} SET_GPS_GLOBAL_ORIGIN")
    if a.autopilot == "px4" and px4_offsets and abs(px4_offsets[-1]) > 50:
        ck.fail("PX4 converts time_usec with its own TIMESYNC offset", f"offset {px4_offsets[-1]:.1f} ms after sync")
    report = {
        "autopilot": a.autopilot,
        "counts": ck.counts,
        "odometry_rate_hz": round(rate, 2),
        "reset_counter": ck.last_reset,
        "origin_sets": ck.origin_sets,
        "position_checks": ck.position_checks,
        "max_position_diff_m": round(ck.max_position_diff_m, 3),
        "estimator_types": sorted(ck.estimator_types),
        "pos_err_m": [round(min(ck.pos_errs_m), 3), round(max(ck.pos_errs_m), 3)] if ck.pos_errs_m else None,
        "px4_timesync_offset_ms": round(px4_offsets[-1], 3) if px4_offsets else None,
        "frames_lost": conn.mav_loss,
        "failures": ck.failures,
    }
    text = json.dumps(report, indent=2)
    print(text)
    if a.report:
        Path(a.report).write_text(text)
    return 1 if ck.failures else 0


if __name__ == "__main__":
    sys.exit(main())
