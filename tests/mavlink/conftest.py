"""Fixtures for the real-client tests: a `sans run` process on loopback, and pymavlink
connections to it that decode the dialect generated from dialect/sans.xml."""

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"  # pymavlink speaks MAVLink 1 unless told before import

ROOT = Path(__file__).resolve().parents[2]
BIN = ROOT / "target" / "release" / "sans"
DIALECT_DIR = ROOT / "target" / "pymavlink"

subprocess.run([str(ROOT / "tools" / "gen_pymavlink.sh"), str(DIALECT_DIR)], check=True, stdout=subprocess.DEVNULL)
import pymavlink.dialects.v20 as _v20  # noqa: E402

_v20.__path__.insert(0, str(DIALECT_DIR))
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("sans")
sys.modules.setdefault("sans_dialect", mavutil.mavlink)


def pty_pair(tmp_path, name):
    """A socat pty pair: the unit's end and the test's end, at fixed paths (a USB adapter)."""
    unit_end, test_end = tmp_path / f"{name}-unit", tmp_path / f"{name}-test"
    for p in (unit_end, test_end):
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
    cable = subprocess.Popen(
        ["socat", f"pty,raw,echo=0,link={unit_end}", f"pty,raw,echo=0,link={test_end}"],
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 5
    while not (unit_end.exists() and test_end.exists()):
        assert time.monotonic() < deadline, "socat made no ptys"
        time.sleep(0.02)
    return cable, unit_end, test_end


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Unit:
    """A running `sans run` listening on udpin:127.0.0.1:PORT (or on `link`)."""

    def __init__(
        self,
        tmp_path: Path,
        *args: str,
        param_file: Path | None = None,
        port: int | None = None,
        env: dict | None = None,
        link: str | None = None,
    ):
        self.port = port or free_port()
        self.param_file = param_file or (tmp_path / "params.toml")
        link = link or f"udpin:127.0.0.1:{self.port}"
        self.args = ["run", "--link", link, "--param-file", str(self.param_file), *args]
        self.proc = subprocess.Popen(
            [str(BIN), *self.args], stderr=subprocess.PIPE, text=True, env={**os.environ, **(env or {})}
        )

    def connect(self, source_system: int = 255):
        c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}", source_system=source_system, source_component=190)
        deadline = time.time() + 10
        c.texts = []  # STATUSTEXTs seen while connecting
        while time.time() < deadline:
            # udpin answers the peers it has heard: speak first.
            c.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = c.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=0.5)
            if hb is not None and hb.get_type() == "STATUSTEXT":
                c.texts.append(hb.text)
                continue
            if hb is not None:
                c.target_system = hb.get_srcSystem()
                c.target_component = hb.get_srcComponent()
                return c
        raise AssertionError("no HEARTBEAT from the unit within 10 s")

    def stop(self, sig=signal.SIGINT) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            _, err = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        return err


@pytest.fixture
def unit_factory(tmp_path):
    units = []

    def make(*args, **kw):
        u = Unit(tmp_path, *args, **kw)
        units.append(u)
        return u

    yield make
    for u in units:
        u.stop()


def fetch_all_params(c, timeout=10.0, lose=()):
    """Downloads every parameter as QGroundControl does: the list addressed to component 0, then
    by index what is missing, in batches of 10. `lose`: indices whose first PARAM_VALUE is thrown
    away, as a lossy radio would."""
    c.mav.param_request_list_send(c.target_system, 0)
    got = {}
    lost = set(lose)
    count = None
    deadline = time.time() + timeout
    last = time.time()
    while time.time() < deadline:
        m = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if m is not None and m.param_index in lost:
            lost.discard(m.param_index)
            m = None
        if m is not None:
            count = m.param_count
            got[m.param_index] = (m.param_id, m.param_value, m.param_type)
            last = time.time()
        if count is not None and len(got) == count:
            break
        if count is not None and time.time() - last > 1.0:
            for i in [i for i in range(count) if i not in got][:10]:
                c.mav.param_request_read_send(c.target_system, c.target_component, b"", i)
            last = time.time()
    return count, got


def wait_param(c, name: str, timeout=3.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        m = c.recv_match(type=["PARAM_VALUE", "PARAM_ERROR"], blocking=True, timeout=0.2)
        if m is not None and m.param_id == name:
            return m
    return None


# The unit's own clock. A test judges rates and timing by the unit's time stamps, sequence
# numbers and counts, never by when messages reach it: on a busy machine the test itself is
# late to read them, and queued datagrams arrive in a burst (issue 15). The wall clock only
# bounds how long a test waits, generously, so that it cannot hang.


def from_unit(c, m) -> bool:
    return m.get_type() != "BAD_DATA" and (m.get_srcSystem(), m.get_srcComponent()) == (c.target_system, c.target_component)


def collect_unit_time(c, seconds, clock="ATTITUDE", timeout=None):
    """Every frame from the unit, in arrival order, until its `clock` messages' time_boot_ms
    span `seconds` of the unit's own clock (or, at the latest, `timeout` s of the wall clock:
    3 times `seconds` plus 5 s unless given)."""
    frames, first = [], None
    deadline = time.monotonic() + (timeout if timeout is not None else 3 * seconds + 5)
    while time.monotonic() < deadline:
        m = c.recv_match(blocking=True, timeout=0.2)
        if m is None or not from_unit(c, m):
            continue
        frames.append(m)
        if m.get_type() == clock:
            first = m.time_boot_ms if first is None else first
            if m.time_boot_ms - first >= seconds * 1000:
                break
    return frames


def lost_frames(frames) -> int:
    """How many frames are missing between the first and the last of `frames` (all from one
    sender, in arrival order): each frame carries the next sequence number, mod 256."""
    return sum((b.get_seq() - a.get_seq() - 1) % 256 for a, b in zip(frames, frames[1:]))


def rates_unit_clock(frames, clock="ATTITUDE"):
    """Messages per second of the unit's clock, by type: the frames from the first `clock`
    message to the last, over the time_boot_ms between those two. The unit's 10 ms tick makes
    each stream's period a whole number of ticks; a unit starved for longer than a period skips
    a message (it catches up at most one period), so a busy machine shows as a rate a little low."""
    ticks = [i for i, m in enumerate(frames) if m.get_type() == clock]
    assert len(ticks) >= 2, f"fewer than 2 {clock} to time the others by"
    i, j = ticks[0], ticks[-1]
    span_s = (frames[j].time_boot_ms - frames[i].time_boot_ms) / 1000.0
    counts = {}
    for m in frames[i:j]:  # the last clock message closes the span: counted as its start is
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    return {t: n / span_s for t, n in counts.items()}, span_s
