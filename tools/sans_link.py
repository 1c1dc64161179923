"""Shared by tools/sans_params.py and tools/live_current.py: pymavlink with the SANS dialect
(generated from dialect/sans.xml into target/pymavlink when missing), and a connection to a
running unit that speaks first (a unit on udpin only answers peers it has heard)."""

import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # pymavlink speaks MAVLink 1 unless told before import

ROOT = Path(__file__).resolve().parents[1]
DIALECT_DIR = ROOT / "target" / "pymavlink"


def _dialect() -> None:
    """Makes `mavutil` decode the SANS messages (SANS_CURRENT, SANS_FILTER_STATUS)."""
    try:
        import pymavlink  # noqa: F401
    except ImportError:
        # The system's python3 has no pymavlink: say how to run the tool rather than a traceback.
        script = os.path.relpath(sys.argv[0], ROOT) if sys.argv and sys.argv[0] else "tools/TOOL.py"
        sys.exit(f"{script}: no pymavlink in {sys.executable}; run it with the project's Python, "
                 f"from {ROOT}: tools/py {script} ... (tools/py installs tools/requirements.txt "
                 f"into .venv on its first run)")
    if not (DIALECT_DIR / "sans.py").exists():
        DIALECT_DIR.mkdir(parents=True, exist_ok=True)
        subprocess.run(
            [sys.executable, "-m", "pymavlink.tools.mavgen", "--lang=Python3", "--wire-protocol=2.0",
             f"--output={DIALECT_DIR / 'sans.py'}", str(ROOT / "dialect" / "sans.xml")],
            check=True, stdout=subprocess.DEVNULL,
        )
    import pymavlink.dialects.v20 as v20

    if str(DIALECT_DIR) not in v20.__path__:
        v20.__path__.insert(0, str(DIALECT_DIR))


_dialect()
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("sans")
mavlink = mavutil.mavlink


def connect(url: str, timeout_s: float = 10.0, sysid: int | None = None, compid: int | None = None,
            source_system: int = 255):
    """Opens `url` (pymavlink's: udpout:HOST:PORT, udpin:ADDR:PORT, tcp:HOST:PORT, a serial
    device) and waits for the unit's HEARTBEAT, saying hello meanwhile. The target is the unit
    heard (a SANS unit standalone is 1/1, as a peripheral 1/200), or --sysid/--compid."""
    c = mavutil.mavlink_connection(url, source_system=source_system, source_component=190)
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        c.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if hb is None or hb.type == mavlink.MAV_TYPE_GCS:
            continue
        if sysid is not None and hb.get_srcSystem() != sysid:
            continue
        if compid is not None and hb.get_srcComponent() != compid:
            continue
        c.target_system = hb.get_srcSystem()
        c.target_component = hb.get_srcComponent()
        return c
    raise SystemExit(f"sans_link: error: no HEARTBEAT from a unit on {url} within {timeout_s:g} s")
