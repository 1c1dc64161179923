"""Shared by tools/sans_params.py and tools/live_current.py: pymavlink with the SANS dialect
(generated from dialect/sans.xml when missing), and a connection to a running unit that speaks
first (a unit on udpin only answers peers it has heard).

Two layouts: a checkout (the dialect generated into target/pymavlink, pymavlink from the
project's .venv through tools/py), and the Debian package's /usr/share/sans/{tools,dialect},
which its users cannot write: there the dialect is generated into the user's cache
($XDG_CACHE_HOME or ~/.cache, sans/pymavlink-HASH, HASH of the XML so that an upgrade with a
changed dialect generates it again), and pymavlink comes from a venv of the user's."""

import hashlib
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # pymavlink speaks MAVLink 1 unless told before import

ROOT = Path(__file__).resolve().parents[1]
CHECKOUT = (ROOT / "Cargo.toml").exists()


def _dialect_dir() -> Path:
    if CHECKOUT:
        return ROOT / "target" / "pymavlink"
    digest = hashlib.sha256()
    for xml in sorted((ROOT / "dialect").glob("*.xml")):
        digest.update(xml.name.encode() + b"\0" + xml.read_bytes())
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "sans" / f"pymavlink-{digest.hexdigest()[:12]}"


DIALECT_DIR = _dialect_dir()


def _dialect() -> None:
    """Makes `mavutil` decode the SANS messages (SANS_CURRENT, SANS_FILTER_STATUS)."""
    try:
        import pymavlink  # noqa: F401
    except ImportError:
        # The system's python3 has no pymavlink: say how to run the tool rather than a traceback.
        script = os.path.relpath(sys.argv[0], ROOT) if sys.argv and sys.argv[0] else "tools/TOOL.py"
        if not CHECKOUT:
            req = ROOT / "tools" / "requirements-tools.txt"
            tool = Path(sys.argv[0]).resolve() if sys.argv and sys.argv[0] else ROOT / script
            sys.exit(f"{tool.name}: no pymavlink in {sys.executable}; make a venv with it once:\n"
                     f"  python3 -m venv ~/.local/share/sans/venv\n"
                     f"  ~/.local/share/sans/venv/bin/pip install -r {req}\n"
                     f"then run: ~/.local/share/sans/venv/bin/python {tool} ...")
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
