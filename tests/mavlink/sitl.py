"""ArduSub SITL as a program in the tests, the way socat is: a real ArduPilot autopilot, started
in a fresh folder per test with its own `-I N`, on loopback, always stopped.

The binary is not part of the project. SANS_ARDUSUB names it; the default is the copy built on
this machine, ../shared/sitl/ardusub from the repository's root. Without it the tests fail (a
test that skips would hide that the real-autopilot checks did not run) with how to build it:
ArduPilot at commit 90700977c553d2dfd95a305acf1c3e098e4d9477, `./waf configure --board sitl`
then `./waf sub`, which leaves build/sitl/bin/ardusub.

Ports: SERIAL0 is TCP 5760 + 10·N (the test's own ground-station connection; the process waits
for it before it runs), SERIAL1 is sent as UDP to the unit (`--serial1 udpclient:...`), as a
companion computer's MAVLink router sends to an extra endpoint."""

import contextlib
import os
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

from conftest import ROOT, mavutil

# Serialises the switch of pymavlink's global dialect around a SITL connection.
DIALECT_LOCK = threading.Lock()

ARDUSUB = Path(os.environ.get("SANS_ARDUSUB", ROOT.parent / "shared" / "sitl" / "ardusub"))
HOW_TO_BUILD = (
    "ArduSub SITL not found at {path} (set SANS_ARDUSUB to it). Build it from ArduPilot: "
    "git clone --recursive https://github.com/ArduPilot/ardupilot; cd ardupilot; "
    "git checkout 90700977c553d2dfd95a305acf1c3e098e4d9477; git submodule update --init --recursive; "
    "Tools/environment_install/install-prereqs-ubuntu.sh -y; ./waf configure --board sitl; ./waf sub; "
    "then SANS_ARDUSUB=$PWD/build/sitl/bin/ardusub (sub.parm: Tools/autotest/default_params/sub.parm)."
)
# ArduPilot's defaults for a sub, from the same commit: beside the binary, or SANS_ARDUSUB_PARM.
SUB_PARM = Path(os.environ.get("SANS_ARDUSUB_PARM", ARDUSUB.parent / "sub.parm"))

# An external-navigation (DVL-like) setup as ArduSub users make it (shared/sitl/README.md):
# position and velocity from MAVLink, depth from the sub's own pressure sensor, no GPS. Takes
# effect after a reboot.
EXTERNAL_NAV = {
    "VISO_TYPE": 1,
    "EK3_SRC1_POSXY": 6,
    "EK3_SRC1_VELXY": 6,
    "EK3_SRC1_POSZ": 1,
    "EK3_SRC1_YAW": 1,
    "GPS1_TYPE": 0,
}
# What the test's SERIAL0 connection is streamed, Hz (kept in eeprom.bin across the reboot).
# This ArduPilot names them MAVn_* (n = 1 for SERIAL0's MAVLink channel), the SRn_* of before.
# The rest are turned off: four SITLs stream to Python at once on a loaded machine.
STREAMS = {"MAV1_POSITION": 10, "MAV1_EXTRA3": 4, "MAV1_EXT_STAT": 2, "MAV1_EXTRA1": 0,
           "MAV1_EXTRA2": 0, "MAV1_RAW_SENS": 0, "MAV1_RC_CHAN": 0, "MAV1_RAW_CTRL": 0, "MAV1_ADSB": 0}


_claimed = set()
_claim_lock = threading.Lock()


def _port_free(kind, port):
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


def free_instance(start=30):
    """An -I N whose ports are free now and not taken by another SITL of this test run: its
    TCP serial ports 5760..5763 + 10·N, its UDP RC input 5501 + 10·N and IRLock 9005 + 10·N.
    Other people's SITLs on this machine must not collide with ours either."""
    with _claim_lock:
        for n in range(start, 300):
            if n in _claimed:
                continue
            tcp = all(_port_free(socket.SOCK_STREAM, p) for p in range(5760 + 10 * n, 5764 + 10 * n))
            udp = all(_port_free(socket.SOCK_DGRAM, p) for p in (5501 + 10 * n, 9005 + 10 * n))
            if tcp and udp:
                _claimed.add(n)
                return n
    raise AssertionError("no free SITL instance")


_udp_claimed = set()


def free_udp_port(start=21000):
    """A UDP port for the unit's udpin, below Linux's ephemeral range (32768 on): the SITLs'
    own udpclient sockets take ephemeral ports, and one landing on a port picked for a unit
    that has not bound it yet (seen here: "Address already in use") would cut that pair."""
    with _claim_lock:
        for port in range(start, 32000):
            if port not in _udp_claimed and _port_free(socket.SOCK_DGRAM, port):
                _udp_claimed.add(port)
                return port
    raise AssertionError("no free UDP port")


def mono_s():
    return time.monotonic()


class Sitl:
    """One ArduSub SITL process in its own folder, and the test's MAVLink connection to it on
    SERIAL0 (as a ground station, system 255), in ArduPilot's own dialect (EKF_STATUS_REPORT,
    SIMSTATE are not in the unit's)."""

    def __init__(self, tmp_path: Path, serial1: str, instance: int | None = None, speedup: int = 1,
                 home="36.61,-121.89,0,0", sysid: int = 1, extra_args=()):
        assert ARDUSUB.exists(), HOW_TO_BUILD.format(path=ARDUSUB)
        self.instance = free_instance() if instance is None else instance
        self.dir = tmp_path / f"sitl-{self.instance}"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.port = 5760 + 10 * self.instance
        # The same arguments on a reboot (the process re-executes itself): no --wipe, so what
        # was set stays in eeprom.bin.
        args = [str(ARDUSUB), "--model", "vectored", "--speedup", str(speedup), f"-I{self.instance}",
                "--home", home, "--defaults", str(SUB_PARM), "--serial1", serial1, "--sysid", str(sysid), *extra_args]
        self.log = open(self.dir / "ardusub.out", "w")
        # Its own process group, so that stop() ends it and nothing else.
        self.proc = subprocess.Popen(args, cwd=self.dir, stdout=self.log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        self.texts = []  # (monotonic s, text) of every STATUSTEXT the test's link saw
        self.c = None

    def connect(self, timeout=30.0):
        """The test's connection on SERIAL0 (TCP), retried while the process starts."""
        deadline = mono_s() + timeout
        while True:
            assert self.proc.poll() is None, f"ardusub exited: {self.output()}"
            try:
                with DIALECT_LOCK:
                    try:
                        self.c = mavutil.mavlink_connection(f"tcp:127.0.0.1:{self.port}", source_system=255,
                                                            source_component=190, retries=0,
                                                            dialect="ardupilotmega", autoreconnect=True)
                    finally:
                        # mavlink_connection(dialect=...) switches pymavlink's global dialect,
                        # which every later connection of the session is made with: back to
                        # conftest's "sans", or the unit's SANS_* messages stop decoding in the
                        # tests that run after these.
                        mavutil.set_dialect("sans")
                break
            except (OSError, socket.error):
                assert mono_s() < deadline, f"no SITL on TCP {self.port}: {self.output()}"
                time.sleep(0.3)
        hb = self.recv(["HEARTBEAT"], timeout=max(1.0, deadline - mono_s()))
        assert hb is not None, f"no HEARTBEAT from the SITL: {self.output()}"
        self.sysid = hb.get_srcSystem()
        self.c.target_system, self.c.target_component = self.sysid, 1
        return self.c

    def recv(self, types, timeout=1.0):
        """The next message of `types` (STATUSTEXT is always collected on the way)."""
        deadline = mono_s() + timeout
        types = list(types)
        while True:
            left = deadline - mono_s()
            if left <= 0:
                return None
            m = self.c.recv_match(type=types + ["STATUSTEXT"], blocking=True, timeout=min(left, 0.5))
            if m is None:
                continue
            if m.get_type() == "STATUSTEXT":
                self.texts.append((mono_s(), m.text))
                if "STATUSTEXT" not in types:
                    continue
            return m

    def heartbeat(self):
        self.c.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def set_params(self, params: dict, timeout=20.0):
        """Sets each parameter and waits for its PARAM_VALUE (resent until it comes)."""
        for name, value in params.items():
            deadline = mono_s() + timeout
            while True:
                assert mono_s() < deadline, f"{name} not set"
                self.c.mav.param_set_send(self.sysid, 1, name.encode(), float(value),
                                          mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
                m = self.recv(["PARAM_VALUE"], timeout=1.0)
                while m is not None and m.param_id != name:
                    m = self.recv(["PARAM_VALUE"], timeout=0.5)
                if m is not None:
                    assert abs(m.param_value - value) < 1e-3, (name, m.param_value)
                    break

    def get_param(self, name, timeout=5.0):
        deadline = mono_s() + timeout
        while mono_s() < deadline:
            self.c.mav.param_request_read_send(self.sysid, 1, name.encode(), -1)
            m = self.recv(["PARAM_VALUE"], timeout=1.0)
            if m is not None and m.param_id == name:
                return m.param_value
        return None

    def reboot(self, timeout=30.0):
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: the process restarts in place with the same
        arguments; the TCP connection drops and is made again."""
        self.c.mav.command_long_send(self.sysid, 1, mavutil.mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
                                     0, 1, 0, 0, 0, 0, 0, 0)
        time.sleep(1.0)
        with contextlib.suppress(Exception):
            self.c.close()
        time.sleep(1.0)
        self.connect(timeout)

    def configure(self, params: dict):
        """The DVL-style setup, then the reboot that makes it take."""
        self.connect()
        self.set_params({**STREAMS, **params})
        self.reboot()
        for name, value in params.items():
            got = self.get_param(name)
            assert got is not None and abs(got - value) < 1e-3, f"{name} = {got} after the reboot"

    def origin(self, timeout=3.0):
        """The autopilot's EKF origin (MAV_CMD_REQUEST_MESSAGE), or None if it has none."""
        self.c.mav.command_long_send(self.sysid, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                     mavutil.mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0)
        return self.recv(["GPS_GLOBAL_ORIGIN"], timeout=timeout)

    def pause(self, seconds):
        """Stops the process for `seconds` (SIGSTOP, SIGCONT): its simulated clock stalls and,
        as seen here, does not catch up: a jump of the autopilot's clock against the unit's."""
        os.killpg(self.proc.pid, signal.SIGSTOP)
        time.sleep(seconds)
        os.killpg(self.proc.pid, signal.SIGCONT)

    def output(self):
        self.log.flush()
        with contextlib.suppress(OSError):
            return (self.dir / "ardusub.out").read_text()[-2000:]
        return ""

    def stop(self):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGTERM)
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        with contextlib.suppress(Exception):
            self.c.close()
        self.log.close()


class UdpRelay:
    """A UDP hop between the SITL's SERIAL1 (udpclient to `port`) and the unit (udpin on
    `unit_port`) that can be cut: a cable pulled, a router restarted. Both directions pass
    while `up`; cut, datagrams are dropped and counted."""

    def __init__(self, unit_port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # our side towards the unit
        self.out.bind(("127.0.0.1", 0))
        self.unit = ("127.0.0.1", unit_port)
        self.sitl = None
        self.up = True
        self.dropped = 0
        self.running = True
        for f in (self._from_sitl, self._from_unit):
            threading.Thread(target=f, daemon=True).start()

    def _from_sitl(self):
        self.sock.settimeout(0.2)
        while self.running:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (socket.timeout, OSError):
                continue
            self.sitl = addr  # a rebooted SITL may come from a new port
            if self.up:
                self.out.sendto(data, self.unit)
            else:
                self.dropped += 1

    def _from_unit(self):
        self.out.settimeout(0.2)
        while self.running:
            try:
                data, _ = self.out.recvfrom(65536)
            except (socket.timeout, OSError):
                continue
            if self.up and self.sitl is not None:
                self.sock.sendto(data, self.sitl)
            elif not self.up:
                self.dropped += 1

    def stop(self):
        self.running = False
        time.sleep(0.3)
        self.sock.close()
        self.out.close()


class Recorder:
    """Reads a connection in a thread into `msgs`, (monotonic s, message) of the types asked,
    and sends a ground station's heartbeat every second (udpin peers and ArduPilot's routing
    want to hear one). `reconnect`, if given, makes a new connection when this one fails (a
    rebooted SITL)."""

    def __init__(self, conn, types, reconnect=None):
        self.conn, self.types, self.reconnect = conn, set(types), reconnect
        self.msgs = []
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        last_hb = 0.0
        while self.running:
            try:
                if mono_s() - last_hb >= 1.0:
                    last_hb = mono_s()
                    self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                                 0, 0, 0)
                m = self.conn.recv_match(blocking=True, timeout=0.2)
            except Exception:  # noqa: BLE001 - a dropped TCP connection, a reboot
                if self.reconnect is None or not self.running:
                    time.sleep(0.2)
                    continue
                with contextlib.suppress(Exception):
                    self.conn = self.reconnect()
                continue
            if m is not None and m.get_type() in self.types:
                self.msgs.append((mono_s(), m))

    def of(self, kind, comp=None):
        return [(t, m) for t, m in list(self.msgs)
                if m.get_type() == kind and (comp is None or m.get_srcComponent() == comp)]

    def texts(self, comp=None):
        return [(t, m.text) for t, m in self.of("STATUSTEXT", comp)]

    def stop(self):
        self.running = False
        self.thread.join(timeout=2)
