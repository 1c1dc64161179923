"""`sans run` on real sensor inputs, end to end: NMEA over a serial pty, UDP and TCP, a device
unplugged and plugged in again, a server that goes away and comes back, garbage on every kind of
input, a recording replayed bit for bit, and an autopilot's MAVLink sensor messages.

The sensors are synthetic and fast: a vehicle at 3 m/s turning 5 deg/s, one NMEA epoch every
0.2 s (RMC, HDG, VHW, then GGA last, so the estimate sits on the fix until the next epoch). With
SANS_KP = 1 and SANS_GPS_LAT = 0 the unit's GLOBAL_POSITION_INT is the last fix it took, and
with SANS_DECL_AUTO = 0, SANS_DECL_DEG = 0 its ATTITUDE yaw is the last HDG heading.

socat is installed by tools/test-all.sh; without it these fail rather than skip."""

import contextlib
import json
import math
import os
import random
import re
import socket
import subprocess
import threading
import time
import tty

import pytest

from conftest import BIN, free_port, mavutil, pty_pair, wait_param

M = mavutil.mavlink
GPS_BIT = M.MAV_SYS_STATUS_SENSOR_GPS
R_EARTH_M = 6378137.0
LAT0, LON0 = 43.30, 5.35  # off Marseille
G0 = 9.80665
TYPES = ["GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS", "SANS_FILTER_STATUS", "STATUSTEXT", "LOCAL_POSITION_NED"]
SILENT_S = 1.0

# What every test runs with: see the module's docstring.
BASE_PARAMS = {
    "SANS_KP": 1.0,
    "SANS_GPS_LAT": 0.0,
    "SANS_DECL_AUTO": 0,
    "SANS_DECL_DEG": 0.0,
    "SANS_SILENT_S": SILENT_S,
    "SANS_CAL_S": 0.0,
    "SANS_SR_POS": 10.0,
    "SANS_SR_STAT": 5.0,
}


# ---------------------------------------------------------------------------------------------
# Sentences


def xor(text: str) -> int:
    cs = 0
    for b in text.encode("ascii"):
        cs ^= b
    return cs


def nmea(body: str) -> bytes:
    """`$body*HH\\r\\n`, HH the XOR of the bytes between `$` and `*`."""
    return f"${body}*{xor(body):02X}\r\n".encode("ascii")


def bad_checksum(sentence: bytes) -> bytes:
    """The same sentence with a checksum that does not match it."""
    body, given = sentence.rstrip(b"\r\n").rsplit(b"*", 1)
    wrong = int(given, 16) ^ 0x55
    return body + b"*%02X\r\n" % wrong


def nmea_angle(value: float, degree_digits: int) -> tuple[str, float]:
    """`ddmm.mmmmmm` (or `dddmm...`) of |value|, and the value that text says, in degrees."""
    a = abs(value)
    d = int(a)
    m = round((a - d) * 60.0, 6)
    if m >= 60.0:
        d, m = d + 1, 0.0
    return f"{d:0{degree_digits}d}{m:09.6f}", math.copysign(d + m / 60.0, value)


def to_geo(n_m: float, e_m: float) -> tuple[float, float]:
    lat = LAT0 + math.degrees(n_m / R_EARTH_M)
    lon = LON0 + math.degrees(e_m / (R_EARTH_M * math.cos(math.radians(LAT0))))
    return lat, lon


def dist_m(lat1, lon1, lat2, lon2) -> float:
    dn = math.radians(lat2 - lat1) * R_EARTH_M
    de = math.radians(lon2 - lon1) * R_EARTH_M * math.cos(math.radians(lat1))
    return math.hypot(dn, de)


def angle_diff_deg(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def random_garbage(rng: random.Random, n: int) -> bytes:
    """n random bytes with no line end in them: exactly one bad line once a line end follows."""
    b = bytes(rng.randrange(256) for _ in range(n)).replace(b"\n", b"").replace(b"\r", b"")
    return b"\x80" + b  # never valid UTF-8 at its start, never blank


class NmeaFeeder:
    """A GPS, a compass and a log wheel on one NMEA stream, one epoch every DT s from a thread.

    `write(bytes)` is called once an epoch (or once a sentence with `per_sentence`); it must not
    raise. The fixes and headings sent are kept with the time they were sent, so that what the
    unit says can be matched to what it was told."""

    DT = 0.2
    SPEED = 3.0  # m/s
    START_CS = 10 * 360000  # 10:00:00.00 UTC, in centiseconds

    def __init__(self, write, heading0=30.0, turn_deg=1.0, gps_every=1, per_sentence=False, eol=b"\r\n", on_fix=None):
        self.write = write
        self.heading0, self.turn_deg = heading0, turn_deg
        self.gps_every = gps_every
        self.per_sentence, self.eol = per_sentence, eol
        self.on_fix = on_fix
        self.gps = True  # send the fix sentences
        self.freeze = False  # repeat the last fix, its time not advancing
        self.jump_next = False  # the next fix 500 m north of the truth
        self.log_stuck = False  # the log wheel reads 0 (fouled), the vehicle going on as before
        self.jumps = 0
        self.fixes = []  # (t, lat, lon) as the sentences say them
        self.headings = []  # (t, heading deg)
        self.truth = []  # (t, lat, lon) every epoch, fix sent or not
        self.lock = threading.Lock()
        self.n = self.e = 0.0
        self.k = 0
        self.last_fix = None
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def start(self):
        self.thread.start()
        return self

    def stop(self):
        self._stop.set()
        self.thread.join(timeout=3)

    def fixes_between(self, t0, t1):
        with self.lock:
            return [(lat, lon) for t, lat, lon in self.fixes if t0 <= t <= t1]

    def headings_between(self, t0, t1):
        with self.lock:
            return [h for t, h in self.headings if t0 <= t <= t1]

    def truth_between(self, t0, t1):
        with self.lock:
            return [(lat, lon) for t, lat, lon in self.truth if t0 <= t <= t1]

    def _epoch(self):
        k = self.k
        h = (self.heading0 + self.turn_deg * k) % 360.0
        lat, lon = to_geo(self.n, self.e)
        sentences, fix = [], None
        if self.gps and k % self.gps_every == 0:
            if self.freeze and self.last_fix is not None:
                utc, lat_s, ns, lon_s, ew, flat, flon = self.last_fix
            else:
                cs = self.START_CS + 20 * k
                ss = cs % 6000
                utc = f"{cs // 360000 % 24:02d}{cs // 6000 % 60:02d}{ss // 100:02d}.{ss % 100:02d}"
                jump = 500.0 / R_EARTH_M * 180.0 / math.pi if self.jump_next else 0.0
                if self.jump_next:
                    self.jump_next = False
                    self.jumps += 1
                lat_s, flat = nmea_angle(lat + jump, 2)
                lon_s, flon = nmea_angle(lon, 3)
                ns, ew = ("N" if flat >= 0 else "S"), ("E" if flon >= 0 else "W")
                self.last_fix = (utc, lat_s, ns, lon_s, ew, flat, flon)
            kn = self.SPEED * 3600.0 / 1852.0
            sentences.append(nmea(f"GPRMC,{utc},A,{lat_s},{ns},{lon_s},{ew},{kn:.2f},{h:.1f},010625,,,A"))
            fix = (flat, flon, f"GPGGA,{utc},{lat_s},{ns},{lon_s},{ew},1,10,0.9,0.0,M,0.0,M,,")
        kn = 0.0 if self.log_stuck else self.SPEED * 3600.0 / 1852.0
        sentences.append(nmea(f"HCHDG,{h:.1f},,,,"))
        sentences.append(nmea(f"IIVHW,{h:.1f},T,{h:.1f},M,{kn:.2f},N,{kn * 1.852:.2f},K"))
        if fix is not None:
            sentences.append(nmea(fix[2]))
        return h, round(h, 1), lat, lon, fix, sentences

    def _run(self):
        next_t = time.monotonic()
        while not self._stop.is_set():
            h, h_sent, lat, lon, fix, sentences = self._epoch()
            sentences = [s.rstrip(b"\r\n") + self.eol for s in sentences]
            t = time.monotonic()
            with self.lock:  # recorded before it is sent: the unit can answer before we note it
                self.headings.append((t, h_sent))
                self.truth.append((t, lat, lon))
                if fix is not None:
                    self.fixes.append((t, fix[0], fix[1]))
            if self.per_sentence:
                for s in sentences:
                    self.write(s)
            else:
                self.write(b"".join(sentences))
            if fix is not None and self.on_fix is not None:
                self.on_fix(lat, lon)
            step = self.SPEED * self.DT
            self.n += step * math.cos(math.radians(h))
            self.e += step * math.sin(math.radians(h))
            self.k += 1
            next_t += self.DT
            self._stop.wait(max(0.0, next_t - time.monotonic()))


# ---------------------------------------------------------------------------------------------
# Transports


def unplug(cable):
    cable.terminate()
    try:
        cable.wait(timeout=5)
    except subprocess.TimeoutExpired:
        cable.kill()
        cable.wait(timeout=5)


class PtyEnd:
    """The sensor's side of a pty: writes never block, and fail quietly while unplugged."""

    def __init__(self, path):
        self.lock = threading.Lock()
        self.fd = None
        self.open(path)

    def open(self, path):
        fd = os.open(str(path), os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(fd)
        with self.lock:
            old, self.fd = self.fd, fd
        if old is not None:
            os.close(old)

    def write(self, data: bytes):
        with self.lock:
            if self.fd is None:
                return
            with contextlib.suppress(OSError):
                os.write(self.fd, data)

    def close(self):
        with self.lock:
            fd, self.fd = self.fd, None
        if fd is not None:
            os.close(fd)


class UdpOut:
    def __init__(self, port):
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def write(self, data: bytes):
        with contextlib.suppress(OSError):
            self.sock.sendto(data, self.addr)

    def close(self):
        self.sock.close()


class TcpServer:
    """What a network NMEA multiplexer is: a TCP server streaming to every client."""

    def __init__(self, port):
        self.port = port
        self.lock = threading.Lock()
        self.clients = []
        self.accepted = 0
        self.listener = None
        self.thread = None

    def open(self):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", self.port))
        s.listen(4)
        s.settimeout(0.2)
        self.listener = s
        self.thread = threading.Thread(target=self._accept, args=(s,), daemon=True)
        self.thread.start()

    def _accept(self, s):
        while True:
            try:
                conn, _ = s.accept()
            except socket.timeout:
                continue
            except OSError:
                return  # closed
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(0.5)
            with self.lock:
                self.clients.append(conn)
                self.accepted += 1

    def write(self, data: bytes):
        with self.lock:
            for c in list(self.clients):
                try:
                    c.sendall(data)
                except OSError:
                    self.clients.remove(c)
                    c.close()

    def close(self):
        if self.listener is not None:
            self.listener.close()
            self.thread.join(timeout=2)
            self.listener = None
        with self.lock:
            for c in self.clients:
                with contextlib.suppress(OSError):
                    c.shutdown(socket.SHUT_RDWR)
                c.close()
            self.clients = []


# ---------------------------------------------------------------------------------------------
# The unit and what it says


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    return json.dumps(v)  # strings and arrays of strings or numbers: the same in TOML


def write_config(tmp_path, inputs, **params):
    lines = ["[params]"]
    lines += [f"{k} = {toml_value(v)}" for k, v in {**BASE_PARAMS, **params}.items()]
    for inp in inputs:
        lines += ["", "[[input]]"] + [f"{k} = {toml_value(v)}" for k, v in inp.items()]
    path = tmp_path / "sans.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def watch(c, seconds, stop=None, types=TYPES):
    """[(arrival, msg)] of `types` for `seconds`, or up to the first for which `stop(msg)`."""
    out = []
    deadline = time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        m = c.recv_match(type=types, blocking=True, timeout=min(0.2, left))
        if m is None:
            continue
        out.append((time.monotonic(), m))
        if stop is not None and stop(m):
            break
    return out


def of(msgs, name):
    return [(t, m) for t, m in msgs if m.get_type() == name]


def texts(msgs):
    return [m.text for _, m in of(msgs, "STATUSTEXT")]


def first_position(c, seconds=5.0):
    msgs = watch(c, seconds, stop=lambda m: m.get_type() == "GLOBAL_POSITION_INT")
    assert of(msgs, "GLOBAL_POSITION_INT"), f"no GLOBAL_POSITION_INT within {seconds} s"
    return msgs


def position_errors_deg(gpis, feeder, window=1.0):
    """For each GLOBAL_POSITION_INT, how far (deg, the larger of lat and lon) it is from the
    nearest fix sent in the `window` s before it arrived (inf with no such fix)."""
    errs = []
    for t, m in gpis:
        cands = feeder.fixes_between(t - window, t)
        errs.append(
            min((max(abs(m.lat * 1e-7 - lat), abs(m.lon * 1e-7 - lon)) for lat, lon in cands), default=math.inf)
        )
    return errs


def yaw_errors_deg(atts, feeder, window=1.0):
    errs = []
    for t, m in atts:
        cands = feeder.headings_between(t - window, t)
        yaw = math.degrees(m.yaw)
        errs.append(min((angle_diff_deg(yaw, h) for h in cands), default=math.inf))
    return errs


def is_fix_sent_since(m, feeder, t0, tol_deg=1e-5):
    """Whether a GLOBAL_POSITION_INT is a fix sent after `t0` (and in the last second)."""
    now = time.monotonic()
    cands = feeder.fixes_between(max(t0, now - 1.0), now)
    return any(max(abs(m.lat * 1e-7 - lat), abs(m.lon * 1e-7 - lon)) <= tol_deg for lat, lon in cands)


def seconds_to_a_new_fix(c, feeder, t0, timeout=10.0):
    """Seconds from `t0` to the first GLOBAL_POSITION_INT that is a fix sent after `t0`, or None
    if none comes within `timeout`."""
    back = []

    def new_fix(m):
        if m.get_type() == "GLOBAL_POSITION_INT" and is_fix_sent_since(m, feeder, t0):
            back.append(time.monotonic() - t0)
        return bool(back)

    watch(c, timeout, stop=new_fix)
    return back[0] if back else None


def assert_follows(gpis, feeder, what, at_least=10, tol_deg=1e-5):
    assert len(gpis) >= at_least, f"{what}: only {len(gpis)} GLOBAL_POSITION_INT"
    errs = position_errors_deg(gpis, feeder)
    worst = max(errs)
    assert worst <= tol_deg, f"{what}: a position {worst:.2e} deg from every fix sent in the second before it"
    return worst


def span_m(gpis):
    (_, a), (_, b) = gpis[0], gpis[-1]
    return dist_m(a.lat * 1e-7, a.lon * 1e-7, b.lat * 1e-7, b.lon * 1e-7)


def input_counts(stderr: str) -> dict:
    """The last `sans: input NAME: B bytes, U used, N unused, M malformed` line of each input."""
    out = {}
    for m in re.finditer(r"sans: input (\S+): (\d+) bytes, (\d+) used, (\d+) unused, (\d+) malformed", stderr):
        out[m.group(1)] = dict(zip(("bytes", "used", "unused", "malformed"), map(int, m.groups()[1:])))
    return out


@pytest.fixture
def stack():
    with contextlib.ExitStack() as s:
        yield s


def nmea_feeder(stack, write, **kw):
    f = NmeaFeeder(write, **kw).start()
    stack.callback(f.stop)
    return f


# ---------------------------------------------------------------------------------------------
# 1, 2: serial


def test_nmea_over_a_serial_pty_positions_heading_and_a_silent_gps(tmp_path, unit_factory, stack):
    cable, unit_end, test_end = pty_pair(tmp_path, "gps")
    stack.callback(unplug, cable)
    cfg = write_config(tmp_path, [dict(name="gps", url=f"serial:{unit_end}:4800", format="nmea")])
    u = unit_factory("--config", str(cfg))
    c = u.connect()
    port = PtyEnd(test_end)
    stack.callback(port.close)
    feeder = nmea_feeder(stack, port.write)
    first_position(c)

    msgs = watch(c, 3.0)
    gpis, atts = of(msgs, "GLOBAL_POSITION_INT"), of(msgs, "ATTITUDE")
    worst = assert_follows(gpis, feeder, "serial NMEA", at_least=20)
    assert span_m(gpis) > 6.0, "the position does not move with the fixes"
    assert len(atts) >= 20
    yaw_err = max(yaw_errors_deg(atts, feeder))
    assert yaw_err <= 0.5, f"ATTITUDE yaw {yaw_err:.2f} deg from every HDG heading of the second before"
    sys = of(msgs, "SYS_STATUS")
    assert len(sys) >= 10
    assert all(m.onboard_control_sensors_present & GPS_BIT for _, m in sys)
    assert all(m.onboard_control_sensors_health & GPS_BIT for _, m in sys), "GPS not healthy with fixes coming"
    fs = of(msgs, "SANS_FILTER_STATUS")
    live = M.SANS_SENSOR_GPS | M.SANS_SENSOR_COMPASS | M.SANS_SENSOR_WATER_SPEED
    assert fs and all(m.sensors_live == live for _, m in fs), [m.sensors_live for _, m in fs]

    # The GPS goes quiet; the compass and the log go on.
    feeder.gps = False
    t_off = time.monotonic()
    seen = set()

    def lost(m):
        if m.get_type() == "STATUSTEXT" and "GPS" in m.text:
            seen.add("text")
        if m.get_type() == "SYS_STATUS" and not m.onboard_control_sensors_health & GPS_BIT:
            seen.add("health")
        return len(seen) == 2

    msgs = watch(c, SILENT_S + 3.0, stop=lost)
    sys = of(msgs, "SYS_STATUS")
    unhealthy = [t for t, m in sys if not m.onboard_control_sensors_health & GPS_BIT]
    assert unhealthy, f"GPS health bit still set {SILENT_S + 3:.0f} s after the fixes stopped"
    assert unhealthy[0] - t_off <= SILENT_S + 3.0
    assert all(m.onboard_control_sensors_health & GPS_BIT for t, m in sys if t < t_off + 0.5 * SILENT_S), (
        "GPS reported lost before SANS_SILENT_S of silence"
    )
    gps_texts = [s for s in texts(msgs) if "GPS" in s]
    assert gps_texts and "lost" in gps_texts[0], texts(msgs)
    # The filter carries on: attitude from the compass, position dead-reckoned.
    msgs += watch(c, 1.0)
    atts = [(t, m) for t, m in of(msgs, "ATTITUDE") if t > t_off + 0.3]
    assert len(atts) >= 10, "ATTITUDE stopped with the GPS"
    assert max(yaw_errors_deg(atts, feeder)) <= 0.5
    assert u.proc.poll() is None, "the unit died when its GPS went quiet"
    _, last = of(msgs, "GLOBAL_POSITION_INT")[-1]
    t_last = of(msgs, "GLOBAL_POSITION_INT")[-1][0]
    dr = min(dist_m(last.lat * 1e-7, last.lon * 1e-7, la, lo) for la, lo in feeder.truth_between(t_last - 1.0, t_last))
    assert dr < 2.0, f"dead reckoning {dr:.1f} m from the true track after {t_last - t_off:.1f} s without GPS"
    print(
        f"serial: position {worst:.1e} deg from a fix, yaw {yaw_err:.2f} deg from a heading; GPS lost "
        f"{unhealthy[0] - t_off:.2f} s after the last fix; dead reckoning {dr:.2f} m off after {t_last - t_off:.1f} s"
    )


def test_serial_gps_unplugged_and_plugged_in_again(tmp_path, unit_factory, stack):
    cable, unit_end, test_end = pty_pair(tmp_path, "gps")
    cables = [cable]
    stack.callback(lambda: [unplug(c) for c in cables])
    cfg = write_config(tmp_path, [dict(name="gps", url=f"serial:{unit_end}:4800", format="nmea")])
    u = unit_factory("--config", str(cfg))
    c = u.connect()
    port = PtyEnd(test_end)
    stack.callback(port.close)
    feeder = nmea_feeder(stack, port.write)
    first_position(c)
    assert_follows(of(watch(c, 1.5), "GLOBAL_POSITION_INT"), feeder, "before unplugging")

    unplug(cable)  # the USB adapter pulled out: both ptys vanish
    port.close()
    msgs = watch(c, SILENT_S + 1.5)
    assert u.proc.poll() is None, "the unit died with its serial device"
    assert of(msgs, "ATTITUDE"), "no telemetry while the device is away"
    sys = of(msgs, "SYS_STATUS")
    assert sys and not sys[-1][1].onboard_control_sensors_health & GPS_BIT, "GPS healthy with its device unplugged"

    cable, unit_end2, test_end2 = pty_pair(tmp_path, "gps")
    cables.append(cable)
    assert unit_end2 == unit_end
    port.open(test_end2)
    t_plug = time.monotonic()

    back_s = seconds_to_a_new_fix(c, feeder, t_plug)
    assert back_s is not None, "fixes not used again within 10 s of plugging the device back in"
    msgs = watch(c, 1.5)
    assert_follows(of(msgs, "GLOBAL_POSITION_INT"), feeder, f"after plugging back in ({back_s:.1f} s)")
    print(f"serial: fixes used again {back_s:.2f} s after plugging back in")
    assert all(m.onboard_control_sensors_health & GPS_BIT for _, m in of(msgs, "SYS_STATUS"))


def test_a_serial_cable_cut_in_the_middle_of_a_sentence(tmp_path, unit_factory, stack):
    """The adapter pulled out halfway through a GGA: the half sentence is dropped as one
    malformed line, and the first sentence after plugging back in is used, not glued to it."""
    cable, unit_end, test_end = pty_pair(tmp_path, "gps")
    cables = [cable]
    stack.callback(lambda: [unplug(c) for c in cables])
    cfg = write_config(tmp_path, [dict(name="gps", url=f"serial:{unit_end}:4800", format="nmea")])
    u = unit_factory("--config", str(cfg))
    u.connect()
    port = PtyEnd(test_end)
    stack.callback(port.close)
    sent = 0

    def headings(n, start_deg):
        nonlocal sent
        for k in range(n):
            port.write(nmea(f"HCHDG,{start_deg + k:.1f},,,,"))
            sent += 1
            time.sleep(0.05)

    headings(10, 10.0)
    port.write(nmea("GPGGA,100000.00,3636.0000,N,12154.0000,W,1,10,0.9,0.0,M,0.0,M,,")[:23])
    time.sleep(0.5)  # the half sentence has reached the unit
    unplug(cable)
    port.close()
    time.sleep(1.0)
    assert u.proc.poll() is None, "the unit died with its serial device"
    cable, _, test_end2 = pty_pair(tmp_path, "gps")
    cables.append(cable)
    port.open(test_end2)
    time.sleep(4.0)  # the unit retries with a backoff of at most 2 s by now
    headings(10, 50.0)
    time.sleep(0.5)
    err = u.stop()
    counts = input_counts(err).get("gps")
    assert counts is not None, err
    assert "open again" in err, err
    # Every whole sentence used, the half one its own malformed line: glued to the first one
    # after the replug, that one would have been lost with it (used 19).
    assert counts["used"] == sent == 20, counts
    assert counts["malformed"] == 1, counts


# ---------------------------------------------------------------------------------------------
# 3: UDP


def nmea_over_udp(tmp_path, unit_factory, stack, **feeder_kw):
    """A unit on one NMEA input `gps` over UDP, fed by an NmeaFeeder(`feeder_kw`), once its first
    position is out: (the unit, its connection, the feeder, the UDP sender)."""
    port = free_port()
    cfg = write_config(tmp_path, [dict(name="gps", url=f"udpin:127.0.0.1:{port}", format="nmea")])
    u = unit_factory("--config", str(cfg))
    c = u.connect()
    out = UdpOut(port)
    stack.callback(out.close)
    feeder = nmea_feeder(stack, out.write, **feeder_kw)
    first_position(c)
    return u, c, feeder, out


def test_nmea_over_udp_positions_follow_and_a_frozen_gps_is_announced(tmp_path, unit_factory, stack):
    _, c, feeder, _ = nmea_over_udp(tmp_path, unit_factory, stack)
    msgs = watch(c, 2.0)
    gpis = of(msgs, "GLOBAL_POSITION_INT")
    assert_follows(gpis, feeder, "UDP NMEA", at_least=12)
    assert span_m(gpis) > 4.0
    assert max(yaw_errors_deg(of(msgs, "ATTITUDE"), feeder)) <= 0.5

    # A receiver that freezes repeats its last fix with the same time: announced, not used.
    feeder.freeze = True
    msgs = watch(c, 3.0, stop=lambda m: m.get_type() == "STATUSTEXT" and "frozen" in m.text)
    assert "gps: GPS frozen, fixes ignored" in texts(msgs), texts(msgs)
    feeder.freeze = False
    t_thaw = time.monotonic()
    msgs = watch(c, 3.0, stop=lambda m: m.get_type() == "STATUSTEXT" and "advancing" in m.text)
    assert "gps: GPS time advancing again" in texts(msgs), texts(msgs)
    gpis = [(t, m) for t, m in of(watch(c, 1.0), "GLOBAL_POSITION_INT") if t > t_thaw + 0.3]
    assert_follows(gpis, feeder, "after the GPS thawed", at_least=5)


def test_a_water_speed_drop_with_no_accelerometers_to_doubt_it_is_believed(tmp_path, unit_factory, stack):
    """A unit on a boat's NMEA instruments only (no IMU): a log that drops from 3 m/s to 0 while
    GPS is lost is believed, not judged stuck. Without accelerometers nothing says the vehicle
    did not stop, and on the sailing logs such judgements were wrong (StuckLog, src/estimator/
    common.rs; a stuck log with an IMU is tested in tests/all/faults.rs). The speed health bit
    stays set, no "stuck" STATUSTEXT comes, and the reported ground speed falls to the log's."""
    speed_bit = M.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
    _, c, feeder, _ = nmea_over_udp(tmp_path, unit_factory, stack)
    healthy = [m for _, m in of(watch(c, 1.0), "SYS_STATUS")]
    assert healthy and all(m.onboard_control_sensors_health & speed_bit for m in healthy)
    feeder.gps = False
    feeder.log_stuck = True
    msgs = watch(c, 4.0)
    assert not any("stuck" in t for t in texts(msgs)), texts(msgs)
    stat = [m for _, m in of(msgs, "SYS_STATUS")]
    assert len(stat) >= 3 and all(m.onboard_control_sensors_health & speed_bit for m in stat)
    # The last second: the ground speed the unit reports is the log's zero (no current learnt).
    gpis = [m for _, m in of(msgs, "GLOBAL_POSITION_INT")]
    last_ms = gpis[-1].time_boot_ms
    speeds = [math.hypot(m.vx, m.vy) / 100.0 for m in gpis if m.time_boot_ms >= last_ms - 1000]
    assert speeds and max(speeds) < 0.5, speeds
    feeder.log_stuck = False
    feeder.gps = True


def test_nmea_datagrams_without_line_ends_survive_an_overlong_datagram(tmp_path, unit_factory, stack):
    """One sentence per datagram and no CR LF (the unit takes a datagram's end as its last line's
    end): a datagram of more than 512 bytes of garbage must cost that datagram only."""
    u, c, feeder, out = nmea_over_udp(tmp_path, unit_factory, stack, per_sentence=True, eol=b"")
    assert_follows(of(watch(c, 1.5), "GLOBAL_POSITION_INT"), feeder, "datagrams without line ends")

    out.write(b"$" + b"X" * 700)  # a runaway line, no line end
    t_bad = time.monotonic()
    msgs = watch(c, 2.5)
    gpis = [(t, m) for t, m in of(msgs, "GLOBAL_POSITION_INT") if t > t_bad + 0.5]
    sys = [m for t, m in of(msgs, "SYS_STATUS") if t > t_bad + SILENT_S + 0.3]
    err = u.stop()
    counts = input_counts(err).get("gps")
    assert counts is not None and counts["malformed"] >= 1, err
    assert all(m.onboard_control_sensors_health & GPS_BIT for m in sys), (
        f"GPS lost after one overlong datagram; input counts at the end: {counts}"
    )
    assert_follows(gpis, feeder, "after one overlong datagram", at_least=8)


# ---------------------------------------------------------------------------------------------
# 4: TCP


def test_nmea_over_tcp_and_the_server_going_away_and_coming_back(tmp_path, unit_factory, stack):
    port = free_port()
    server = TcpServer(port)
    server.open()
    stack.callback(server.close)
    cfg = write_config(tmp_path, [dict(name="gps", url=f"tcpout:127.0.0.1:{port}", format="nmea")])
    u = unit_factory("--config", str(cfg))
    c = u.connect()
    feeder = nmea_feeder(stack, server.write)
    first_position(c)
    gpis = of(watch(c, 2.0), "GLOBAL_POSITION_INT")
    assert_follows(gpis, feeder, "TCP NMEA", at_least=12)
    assert server.accepted == 1

    server.close()  # the multiplexer restarts
    msgs = watch(c, 1.0)
    assert u.proc.poll() is None
    assert of(msgs, "ATTITUDE")
    server.open()
    t_open = time.monotonic()

    back_s = seconds_to_a_new_fix(c, feeder, t_open)
    assert server.accepted == 2, "the unit did not connect again within 10 s"
    assert back_s is not None, "no position from the new connection's fixes within 10 s"
    assert_follows(of(watch(c, 1.5), "GLOBAL_POSITION_INT"), feeder, f"after reconnecting ({back_s:.1f} s)")
    print(f"tcp: fixes used again {back_s:.2f} s after the server came back")


# ---------------------------------------------------------------------------------------------
# 5: garbage on every input


def mag_field_gauss(heading_deg):
    """The field a level magnetometer reads at a magnetic heading: 0.2 G north, 0.45 G down."""
    h = math.radians(heading_deg)
    return 0.2 * math.cos(h), -0.2 * math.sin(h), 0.45


ACC_GYRO_MAG_UPDATED = 0x1FF  # HIGHRES_IMU fields_updated: x/y/z acc, gyro and mag, no pressure


def highres_imu(conn, mag, xgyro=0.0):
    """Level and at rest (gyro `xgyro`), the magnetometer reading `mag`."""
    return conn.mav.highres_imu_encode(
        int(time.time() * 1e6), 0.0, 0.0, -G0, xgyro, 0.0, 0.0, *mag, 0.0, 0.0, 0.0, 20.0, ACC_GYRO_MAG_UPDATED
    )


def gps_raw_int(conn, lat, lon, vel=0, cog=65535):
    """A 3D fix, HDOP 1.0, 10 satellites."""
    return conn.mav.gps_raw_int_encode(
        int(time.time() * 1e6), 3, round(lat * 1e7), round(lon * 1e7), 0, 100, 65535, vel, cog, 10
    )


def test_garbage_on_every_input(tmp_path, unit_factory, stack):
    rng = random.Random(20250601)
    nmea_port, mav_port = free_port(), free_port()
    tcm_cable, tcm_unit, tcm_test = pty_pair(tmp_path, "tcm2")
    stack.callback(unplug, tcm_cable)
    line_cable, line_unit, line_test = pty_pair(tmp_path, "line")
    stack.callback(unplug, line_cable)
    cfg = write_config(
        tmp_path,
        [
            dict(name="nmea", url=f"udpin:127.0.0.1:{nmea_port}", format="nmea"),
            dict(name="tcm2", url=f"serial:{tcm_unit}:9600", format="tcm2"),
            dict(name="line", url=f"serial:{line_unit}:115200", format="line"),
            dict(name="mav", url=f"udpin:127.0.0.1:{mav_port}", format="mavlink", pressure_instance=1),
        ],
        SANS_KP=0.5,
    )
    u = unit_factory("--config", str(cfg))
    c = u.connect()
    HDG = 45.0
    depth_m = 5.0
    press_hpa = (101325.0 + 1025.0 * G0 * depth_m) / 100.0
    nmea_out = UdpOut(nmea_port)
    stack.callback(nmea_out.close)
    mav_raw = UdpOut(mav_port)
    stack.callback(mav_raw.close)
    mav = mavutil.mavlink_connection(f"udpout:127.0.0.1:{mav_port}", source_system=1, source_component=1)
    stack.callback(mav.close)
    mav_lock = threading.Lock()
    tcm = PtyEnd(tcm_test)
    stack.callback(tcm.close)
    line = PtyEnd(line_test)
    stack.callback(line.close)
    mx, my, mz = mag_field_gauss(HDG)

    def gps_raw(lat, lon):
        with mav_lock:
            mav.mav.send(gps_raw_int(mav, lat, lon, vel=300, cog=4500))

    # NMEA: a straight line at 45 deg, fixes at 1 Hz (each copied over MAVLink's GPS_RAW_INT).
    feeder = nmea_feeder(stack, nmea_out.write, heading0=HDG, turn_deg=0.0, gps_every=5, on_fix=gps_raw)
    stop = threading.Event()

    def good_sensors():
        k = 0
        while not stop.is_set():
            if k % 2 == 0:
                body = f"C{HDG:.1f}P0.0R0.0X{mx * 100:.2f}Y{my * 100:.2f}Z{mz * 100:.2f}T20.0"
                tcm.write(f"${body}*{xor(body):02X}\r\n".encode())
            line.write(b"IMU,0.0,0.0,0.0,0.0,0.0,-9.80665\r\n")
            with mav_lock:
                mav.mav.send(highres_imu(mav, (mx, my, mz)))
            if k % 4 == 0:
                line.write(b"SPEED,3.0\r\nDEPTH,5.0\r\nHDG,45.0\r\n")
                with mav_lock:
                    mav.mav.scaled_pressure2_send(int(time.monotonic() * 1000) & 0xFFFFFFFF, press_hpa, 0.0, 2000)
            k += 1
            stop.wait(0.05)

    t = threading.Thread(target=good_sensors, daemon=True)
    t.start()
    stack.callback(t.join, 3)
    stack.callback(stop.set)
    first_position(c)
    watch(c, 1.0)  # settle: every sensor heard

    # The garbage, interleaved with the good data above, once a second.
    ROUNDS = 5
    msgs = []
    good_frame = highres_imu(mav, (mx, my, mz)).pack(mav.mav)
    for r in range(ROUNDS):
        # NMEA: binary noise, a sentence cut short, a bad checksum (3 bad lines); a 720 deg
        # heading; the next fix 500 m off (the last good one 1 s before it).
        nmea_out.write(random_garbage(rng, rng.randrange(60, 400)))
        nmea_out.write(b"$GPGGA,1235")
        nmea_out.write(bad_checksum(nmea("GPGGA,100000.00,4318.000000,N,00521.000000,E,1,10,0.9,0.0,M,0.0,M,,")))
        nmea_out.write(nmea("HCHDG,720.0,,,,"))
        feeder.jump_next = True
        # TCM2: noise, a sentence cut inside its fields, a bad checksum (3 bad lines); C720.
        tcm.write(random_garbage(rng, rng.randrange(60, 400)) + b"\r\n")
        tcm.write(b"$C45.0P0.0R\r\n")
        body = "C45.0P0.0R0.0T20.0"
        tcm.write(f"${body}*{xor(body) ^ 0x55:02X}\r\n".encode())
        body = "C720.0P0.0R0.0T20.0"
        tcm.write(f"${body}*{xor(body):02X}\r\n".encode())
        # Line protocol: noise, an IMU line cut short, a bad checksum (3 bad lines); a negative
        # water speed and a 720 deg heading.
        line.write(random_garbage(rng, rng.randrange(60, 400)) + b"\r\n")
        line.write(b"IMU,0.0,0.0,0.0\r\n")
        line.write(f"DEPTH,5.0*{xor('DEPTH,5.0') ^ 0x55:02X}\r\n".encode())
        line.write(b"SPEED,-1\r\nHDG,720\r\n")
        # MAVLink: noise, half a frame, a corrupted frame; a fix at latitude 100 deg and a gyro
        # at 100 rad/s.
        mav_raw.write(random_garbage(rng, rng.randrange(60, 400)))
        mav_raw.write(good_frame[: len(good_frame) // 2])
        corrupt = bytearray(good_frame)
        corrupt[12] ^= 0xFF
        mav_raw.write(bytes(corrupt))
        with mav_lock:
            mav.mav.send(gps_raw_int(mav, 100.0, LON0))
            mav.mav.send(highres_imu(mav, (mx, my, mz), xgyro=100.0))
        msgs += watch(c, 1.0)
    jumps = feeder.jumps
    msgs += watch(c, 1.0)  # the last round's rejections reach a status message
    stop.set()
    feeder.stop()
    alive = u.proc.poll() is None
    err = u.stop()
    texts_seen = texts(msgs)

    problems = []
    if not alive:
        problems.append(f"the unit died: {err[-2000:]}")
    atts, gpis = of(msgs, "ATTITUDE"), of(msgs, "GLOBAL_POSITION_INT")
    if len(atts) < 5 * ROUNDS or len(gpis) < 3 * ROUNDS:
        problems.append(f"telemetry thinned out: {len(atts)} ATTITUDE, {len(gpis)} GLOBAL_POSITION_INT")
    for _, m in atts:
        if not all(math.isfinite(v) for v in (m.roll, m.pitch, m.yaw)):
            problems.append(f"ATTITUDE not finite: {m}")
            break
    def off(m):  # deg from level at HDG
        return max(abs(math.degrees(m.roll)), abs(math.degrees(m.pitch)), angle_diff_deg(math.degrees(m.yaw), HDG))

    att_worst = max((off(m) for _, m in atts), default=math.inf)
    if att_worst > 3.0:
        problems.append(f"attitude thrown {att_worst:.1f} deg off level at {HDG} deg by the garbage")
    pos_worst = 0.0
    for t, m in gpis:
        track = feeder.truth_between(t - 1.2, t)
        d = min((dist_m(m.lat * 1e-7, m.lon * 1e-7, la, lo) for la, lo in track), default=math.inf)
        pos_worst = max(pos_worst, d)
    if pos_worst > 15.0:
        problems.append(f"position thrown {pos_worst:.0f} m off the track by the garbage")
    fs = of(msgs, "SANS_FILTER_STATUS")
    last = fs[-1][1] if fs else None
    # Lower bounds, each from what was sent: bad lines count against the first sensor their
    # input feeds (nmea: gps, tcm2: compass, line: imu, mav: imu), absurd values against theirs.
    R = ROUNDS
    expect = {
        "rejected_gps": 3 * R + jumps + R,  # nmea bad lines, 500 m jumps, latitude 100
        "rejected_compass": 3 * R + 3 * R,  # tcm2 bad lines, 720 deg from nmea, tcm2 and line
        "rejected_imu": 3 * R + R,  # line bad lines, 100 rad/s gyro
        "rejected_water_speed": R,  # SPEED,-1
    }
    got = {k: getattr(last, k) for k in expect} if last else {}
    for k, lower in expect.items():
        if last is None or got[k] < lower:
            problems.append(f"SANS_FILTER_STATUS {k} = {got.get(k)}, expected >= {lower}")
    if jumps < R - 1:
        problems.append(f"only {jumps} jumped fixes sent")
    counts = input_counts(err)
    for name, lower in (("nmea", 3 * R), ("tcm2", 3 * R), ("line", 3 * R), ("mav", 1)):
        got_m = counts.get(name, {}).get("malformed")
        if got_m is None or got_m < lower:
            problems.append(f"stderr: input {name} malformed = {got_m}, expected >= {lower}")
    print(f"garbage: filter status {got} (lower bounds {expect}); input counts {counts}")
    assert not problems, "\n".join(problems) + f"\nfilter status: {got}\ninput counts: {counts}\ntexts: {texts_seen}"


# ---------------------------------------------------------------------------------------------
# 6: record and replay


def test_a_recording_replays_to_the_same_rows_bit_for_bit(tmp_path, unit_factory, stack):
    port = free_port()
    rec, live_csv, replay_csv = tmp_path / "run.rec", tmp_path / "live.csv", tmp_path / "replay.csv"
    cfg = write_config(tmp_path, [dict(name="gps", url=f"udpin:127.0.0.1:{port}", format="nmea")], SANS_KP=0.5)
    u = unit_factory("--config", str(cfg), "--record", str(rec), "--out", str(live_csv))
    c = u.connect()
    out = UdpOut(port)
    stack.callback(out.close)
    feeder = nmea_feeder(stack, out.write)
    first_position(c)
    watch(c, 1.5)
    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_K4", 0.05, M.MAV_PARAM_TYPE_REAL32)
    m = wait_param(c, "SANS_K4")
    assert m is not None and abs(m.param_value - 0.05) < 1e-6
    watch(c, 3.0)
    feeder.stop()
    err = u.stop()
    assert u.proc.returncode == 0, err
    assert live_csv.exists(), f"no --out written on SIGINT: {err}"
    recording = rec.read_text()
    assert recording.startswith("SANS-RECORD 1\n")
    assert re.search(r"^p \S+ SANS_K4 0\.05$", recording, re.M), "the PARAM_SET is not in the recording"
    r = subprocess.run(
        [str(BIN), "replay", str(rec), "--out", str(replay_csv)], capture_output=True, text=True, timeout=30
    )
    assert r.returncode == 0, r.stderr
    live, replayed = live_csv.read_bytes(), replay_csv.read_bytes()
    rows = live.count(b"\n") - 1
    assert rows > 20, f"only {rows} rows"
    print(f"record/replay: {rows} rows, {recording.count(chr(10))} recording lines")
    if live != replayed:
        a, b = live.decode().splitlines(), replayed.decode().splitlines()
        first = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
        pytest.fail(
            f"replay differs from the live run ({len(a)} vs {len(b)} lines), first at line {first + 1}:\n"
            f"live:   {a[first] if first < len(a) else '<end>'}\nreplay: {b[first] if first < len(b) else '<end>'}"
        )
    # The identity is not for want of anything to differ: the recorded change of K4 shapes the
    # rows after it, and the recording without it replays to other rows.
    no_param = tmp_path / "no-param.rec"
    no_param.write_text("".join(l for l in recording.splitlines(True) if not l.startswith("p ")))
    r = subprocess.run(
        [str(BIN), "replay", str(no_param), "--out", str(tmp_path / "no-param.csv")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "no-param.csv").read_bytes() != live, "the same rows with SANS_K4 0.02 as with 0.05"


# ---------------------------------------------------------------------------------------------
# 7: an autopilot's sensors over MAVLink


@pytest.mark.parametrize("via", ["own port", "the unit's link"])
def test_mavlink_sensor_input_attitude_heading_and_depth(tmp_path, unit_factory, stack, via):
    # An autopilot's sensors on an input port of their own, or on the MAVLink link the unit
    # already has with it (url link:0: the first --link, conftest's udpin).
    port = free_port()
    CAL_S, HDG, DEPTH = 2.0, 60.0, 10.0
    url = f"udpin:127.0.0.1:{port}" if via == "own port" else "link:0"
    cfg = write_config(
        tmp_path,
        [dict(name="ap", url=url, format="mavlink", pressure_instance=1)],
        SANS_CAL_S=CAL_S,
    )
    u = unit_factory("--config", str(cfg))
    c = u.connect()
    if via != "own port":
        port = u.port
    ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    stack.callback(ap.close)
    press_hpa = (101325.0 + 1025.0 * G0 * DEPTH) / 100.0
    mx, my, mz = mag_field_gauss(HDG)
    stop = threading.Event()

    def autopilot():
        k = 0
        t0 = time.monotonic()
        while not stop.is_set():
            ap.mav.send(highres_imu(ap, (mx, my, mz)))
            if k % 5 == 0:
                ap.mav.scaled_pressure2_send(int((time.monotonic() - t0) * 1000), press_hpa, 0.0, 1500)
            if k % 10 == 0:
                ap.mav.send(gps_raw_int(ap, LAT0, LON0))
            k += 1
            stop.wait(max(0.0, t0 + k * 0.02 - time.monotonic()))  # 50 Hz

    t = threading.Thread(target=autopilot, daemon=True)
    t.start()
    stack.callback(t.join, 3)
    stack.callback(stop.set)
    t_start = time.monotonic()

    msgs = watch(c, CAL_S + 3.0, stop=lambda m: m.get_type() == "SANS_FILTER_STATUS" and m.aligned == 1)
    fs = of(msgs, "SANS_FILTER_STATUS")
    assert fs and fs[-1][1].aligned == 1, f"not aligned {CAL_S + 3:.0f} s after the IMU started"
    assert fs[0][1].aligned == 0, "aligned before the calibration at rest could have ended"
    aligned_s = fs[-1][0] - t_start
    assert aligned_s >= CAL_S - 0.3
    msgs = watch(c, 1.5)
    atts = of(msgs, "ATTITUDE")
    assert len(atts) >= 10
    for _, m in atts:
        assert abs(math.degrees(m.roll)) <= 1.0 and abs(math.degrees(m.pitch)) <= 1.0, m
        assert angle_diff_deg(math.degrees(m.yaw), HDG) <= 2.0, m
    gpis = of(msgs, "GLOBAL_POSITION_INT")
    assert len(gpis) >= 10
    for _, m in gpis:
        # Depth is down, GLOBAL_POSITION_INT's altitudes up: -depth in mm, in both.
        assert abs(m.relative_alt - (-DEPTH * 1000)) <= 100, m
        assert abs(m.alt - (-DEPTH * 1000)) <= 100, m
        assert abs(m.lat * 1e-7 - LAT0) <= 1e-5 and abs(m.lon * 1e-7 - LON0) <= 1e-5, m
        assert abs(m.hdg / 100.0 - HDG) <= 2.0, m
    lp = of(msgs, "LOCAL_POSITION_NED")
    assert lp and all(abs(m.z - DEPTH) <= 0.1 for _, m in lp)
    live = M.SANS_SENSOR_IMU | M.SANS_SENSOR_COMPASS | M.SANS_SENSOR_DEPTH | M.SANS_SENSOR_GPS
    fs = of(msgs, "SANS_FILTER_STATUS")
    assert fs and all(m.sensors_live == live for _, m in fs), [m.sensors_live for _, m in fs]
    assert all(m.rejected_imu == 0 and m.rejected_depth == 0 and m.rejected_compass == 0 for _, m in fs)
    bits = (
        M.MAV_SYS_STATUS_SENSOR_3D_GYRO
        | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | M.MAV_SYS_STATUS_SENSOR_3D_MAG
        | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | GPS_BIT
        | M.MAV_SYS_STATUS_AHRS
    )
    sys = of(msgs, "SYS_STATUS")
    assert sys and all(m.onboard_control_sensors_health & bits == bits for _, m in sys)
    _, a = atts[-1]
    print(
        f"mavlink: roll {math.degrees(a.roll):.3f} pitch {math.degrees(a.pitch):.3f} yaw {math.degrees(a.yaw):.3f} deg,"
        f" relative_alt {gpis[-1][1].relative_alt} mm, aligned {aligned_s:.2f} s after the first IMU sample"
    )
