"""The Debian package (docs/packaging.md): built with cargo-deb from the release binary, listed,
its control fields read, unpacked; the unpacked binary runs the command line of the packaged
systemd unit (with the packaged /etc/default/sans) on the packaged /etc/sans/sans.toml, with
the packaged Python tools setting its parameters, against an emulated autopilot; the unit file
passes `systemd-analyze verify`.

cargo-deb is installed by tools/test-all.sh (pinned, into ~/.cargo/sans-tools); dpkg-dev
(dpkg-shlibdeps, for the Depends field) and systemd (systemd-analyze) by its apt step. Without
systemd-analyze the unit-file test is skipped, and says so; without cargo-deb everything fails,
naming the command that installs it."""

import json
import math
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
import urllib.request
from pathlib import Path

import pytest

from conftest import BIN, ROOT, free_port, mavutil

M = mavutil.mavlink
G0 = 9.80665
LAT0, LON0 = 36.60, -121.89  # off Monterey
HEADING_DEG, DEPTH_M = 60.0, 10.0
CAL_S = 2.0  # set through the packaged tool, kept in the state directory
UNIT_PATH = "usr/lib/systemd/system/sans.service"


def pinned_cargo_deb_version() -> str:
    m = re.search(r"^CARGO_DEB_VERSION=([0-9.]+)$", (ROOT / "tools" / "test-all.sh").read_text(), re.M)
    assert m, "tools/test-all.sh pins no CARGO_DEB_VERSION"
    return m.group(1)


def cargo_version() -> str:
    text = (ROOT / "Cargo.toml").read_text()
    return re.search(r'^version = "([^"]+)"', text, re.M).group(1)


def cargo_deb_env() -> dict:
    """PATH with the cargo-deb that tools/test-all.sh installs, checked to be the pinned one."""
    tools = Path(os.environ.get("CARGO_HOME") or Path.home() / ".cargo") / "sans-tools"
    env = {**os.environ, "PATH": f"{tools / 'bin'}{os.pathsep}{os.environ['PATH']}"}
    found = shutil.which("cargo-deb", path=env["PATH"])
    pin = pinned_cargo_deb_version()
    if found is None:
        pytest.fail(f"cargo-deb is not installed: tools/test-all.sh installs it "
                    f"(cargo install --locked cargo-deb --version {pin} --root {tools})")
    v = subprocess.run(["cargo", "deb", "--version"], env=env, capture_output=True, text=True, cwd=ROOT)
    assert v.returncode == 0 and pin in v.stdout, f"{found}: {v.stdout}{v.stderr} (pinned: {pin})"
    return env


@pytest.fixture(scope="module")
def deb(tmp_path_factory):
    """(the .deb, the tree it unpacks to, cargo-deb's output)."""
    assert BIN.exists(), f"{BIN} missing: cargo build --release first (tools/test-all.sh does)"
    out = tmp_path_factory.mktemp("deb")
    # --no-build: the release binary the test command built; --strip: its line tables stay in
    # target/, not in the package.
    r = subprocess.run(["cargo", "deb", "--no-build", "--strip", "--output", str(out)],
                       cwd=ROOT, env=cargo_deb_env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    debs = list(out.glob("*.deb"))
    assert len(debs) == 1, debs
    root = out / "root"
    subprocess.run(["dpkg-deb", "-x", str(debs[0]), str(root)], check=True)
    return debs[0], root, r.stdout + r.stderr


def test_deb_lists_every_asset_with_its_mode_and_the_control_fields(deb, tmp_path):
    path, _, log = deb
    arch = subprocess.run(["dpkg", "--print-architecture"], capture_output=True, text=True, check=True).stdout.strip()
    assert path.name == f"sans_{cargo_version()}-1_{arch}.deb"
    listing = subprocess.run(["dpkg-deb", "-c", str(path)], capture_output=True, text=True, check=True).stdout
    modes = {}
    for line in listing.splitlines():
        f = line.split()
        modes[f[5].removeprefix(".")] = f[0]
    expect = {
        "/usr/bin/sans": "-rwxr-xr-x",
        "/etc/sans/sans.toml": "-rw-r--r--",
        "/etc/default/sans": "-rw-r--r--",
        "/" + UNIT_PATH: "-rw-r--r--",
        "/usr/share/sans/dialect/sans.xml": "-rw-r--r--",
        "/usr/share/sans/dialect/common.xml": "-rw-r--r--",
        "/usr/share/sans/dialect/standard.xml": "-rw-r--r--",
        "/usr/share/sans/dialect/minimal.xml": "-rw-r--r--",
        "/usr/share/sans/tools/sans_params.py": "-rwxr-xr-x",
        "/usr/share/sans/tools/live_current.py": "-rwxr-xr-x",
        "/usr/share/sans/tools/sans_link.py": "-rw-r--r--",
        "/usr/share/sans/tools/requirements-tools.txt": "-rw-r--r--",
        "/usr/share/doc/sans/copyright": "-rw-r--r--",
        "/usr/share/doc/sans/packaging.md": "-rw-r--r--",
        "/usr/share/doc/sans/README.md": "-rw-r--r--",
    }
    expect.update({f"/usr/share/doc/sans/examples/{p.name}": "-rw-r--r--" for p in (ROOT / "configs").glob("*.toml")})
    for p, mode in expect.items():
        assert p in modes, f"{p} not in the package:\n{listing}"
        assert modes[p] == mode, f"{p}: {modes[p]}, expected {mode}"
    files = {p for p, m in modes.items() if not m.startswith("d")}
    assert files == set(expect), f"unexpected files: {sorted(files - set(expect))}"
    # The packaged files are the repository's (the config is configs/companion.toml).
    _, root, _ = deb
    assert (root / "etc/sans/sans.toml").read_bytes() == (ROOT / "configs/companion.toml").read_bytes()
    assert (root / "usr/share/sans/dialect/sans.xml").read_bytes() == (ROOT / "dialect/sans.xml").read_bytes()
    # Stripped: no line tables in the package (they stay in target/release).
    assert (root / "usr/bin/sans").stat().st_size < BIN.stat().st_size * 0.7

    field = lambda name: subprocess.run(["dpkg-deb", "-f", str(path), name], capture_output=True, text=True,
                                         check=True).stdout.strip()
    assert field("Package") == "sans"
    assert field("Version") == f"{cargo_version()}-1"
    assert field("Architecture") == arch
    assert field("Maintainer") == "SANS developers <sans@example.org>"
    assert field("Section") == "science" and field("Priority") == "optional"
    # Computed by dpkg-shlibdeps: the C library with a minimum version.
    assert re.search(r"\blibc6 \(>= [0-9.]+\)", field("Depends")), field("Depends") + "\n" + log
    assert field("Suggests") == "python3 (>= 3.10), python3-venv"
    synopsis = field("Description").splitlines()[0]
    assert synopsis.startswith("Navigation unit for small AUVs") and len(synopsis) < 80, synopsis
    assert int(field("Installed-Size")) > 1000  # KiB

    ctrl = tmp_path / "DEBIAN"
    subprocess.run(["dpkg-deb", "-e", str(path), str(ctrl)], check=True)
    conffiles = set((ctrl / "conffiles").read_text().split())
    assert conffiles == {"/etc/sans/sans.toml", "/etc/default/sans"}
    # cargo-deb's dh_installsystemd: enabled and started on installation, stopped on removal,
    # restarted after an upgrade.
    postinst, prerm, postrm = ((ctrl / n).read_text() for n in ("postinst", "prerm", "postrm"))
    assert "deb-systemd-helper" in postinst and "enable" in postinst and "sans.service" in postinst
    assert "restart" in postinst or "try-restart" in postinst, postinst
    assert "sans.service" in prerm and "stop" in prerm
    assert "deb-systemd-helper purge sans.service" in postrm
    # and a purge removes the state directory (the saved parameters), after systemd's part.
    assert postrm.index("deb-systemd-helper purge") < postrm.index("rm -rf /var/lib/private/sans /var/lib/sans")


def test_requirements_for_the_installed_tools_pin_the_test_pymavlink():
    pin = lambda p: re.search(r"^pymavlink==(\S+)", (ROOT / "tools" / p).read_text(), re.M).group(1)
    assert pin("requirements-tools.txt") == pin("requirements.txt")


def test_an_installed_tool_without_pymavlink_says_how_to_make_its_venv(deb, tmp_path):
    _, root, _ = deb
    tool = root / "usr/share/sans/tools/sans_params.py"
    # -S: no site-packages, so no pymavlink whatever this machine's python3 has.
    r = subprocess.run(["python3", "-S", str(tool), "--help"], capture_output=True, text=True, timeout=30,
                       cwd=tmp_path)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    req = root / "usr/share/sans/tools/requirements-tools.txt"
    assert f"pip install -r {req}" in r.stderr and f"venv/bin/python {tool} ..." in r.stderr, r.stderr


def service_command(root: Path) -> list[str]:
    """ExecStart of the packaged unit, with SANS_ARGS from the packaged /etc/default/sans, split
    as systemd splits them ($VAR unbraced: at white space)."""
    unit = (root / UNIT_PATH).read_text()
    (exec_start,) = re.findall(r"^ExecStart=(.*)$", unit, re.M)
    assert re.findall(r"^EnvironmentFile=(.*)$", unit, re.M) == ["/etc/default/sans"]
    env = {}
    for line in (root / "etc/default/sans").read_text().splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            k, v = line.split("=", 1)
            env[k] = " ".join(shlex.split(v))
    argv = []
    for word in shlex.split(exec_start):
        argv += env[word[1:]].split() if word.startswith("$") else [word]
    return argv


def start(argv, env, cwd):
    return subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, cwd=cwd)


def stop(proc) -> tuple[int, str]:
    """SIGTERM, as systemctl stop sends it."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return proc.returncode, err


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_unpacked_binary_runs_the_service_command_on_the_packaged_config(deb, tmp_path):
    _, root, _ = deb
    sans = root / "usr/bin/sans"
    v = subprocess.run([str(sans), "--version"], capture_output=True, text=True, timeout=10)
    assert v.returncode == 0 and v.stdout.strip() == f"sans {cargo_version()}", v.stdout + v.stderr

    argv = service_command(root)
    assert argv == ["/usr/bin/sans", "run", "--config", "/etc/sans/sans.toml",
                    "--param-file", "/var/lib/sans/params.toml", "--peripheral", "--link", "udpin:127.0.0.1:14660"]
    # The parameter file is in the unit's state directory, not under a home directory.
    unit = (root / UNIT_PATH).read_text()
    assert re.findall(r"^StateDirectory=(.*)$", unit, re.M) == ["sans"]
    # The same command, the unpacked tree for /, a state directory of the test's, free ports
    # (the packaged web port 8750 may be another unit's here), and a home directory that must
    # stay empty.
    state, home, cwd = tmp_path / "var-lib-sans", tmp_path / "home", tmp_path / "cwd"
    for d in (state, home, cwd):
        d.mkdir()
    port, http_port = free_port(), free_tcp_port()
    rewrite = {"/usr/bin/sans": str(sans), "/etc/sans/sans.toml": str(root / "etc/sans/sans.toml"),
               "/var/lib/sans/params.toml": str(state / "params.toml"),
               "udpin:127.0.0.1:14660": f"udpin:127.0.0.1:{port}"}
    cmd = [rewrite.get(a, a) for a in argv] + ["--http", f"127.0.0.1:{http_port}"]
    env = {k: v for k, v in os.environ.items() if k not in ("XDG_STATE_HOME", "XDG_CACHE_HOME")}
    env["HOME"] = str(home)

    # 1. The packaged tool sets two parameters on the running unit; SIGTERM saves them.
    unit_proc = start(cmd, env, cwd)
    try:
        user_home, cache = tmp_path / "user", tmp_path / "cache"
        user_home.mkdir()
        before = sorted(p.relative_to(root) for p in root.rglob("*"))
        t = subprocess.run(
            [sys.executable, str(root / "usr/share/sans/tools/sans_params.py"), "--connect",
             f"udpout:127.0.0.1:{port}", "set", "SANS_CAL_S", f"{CAL_S:g}", "SANS_DECL_AUTO", "0"],
            capture_output=True, text=True, timeout=120, cwd=tmp_path,
            env={**os.environ, "HOME": str(user_home), "XDG_CACHE_HOME": str(cache)})
        assert t.returncode == 0, t.stdout + t.stderr
        read_back = dict(line.split() for line in t.stdout.splitlines())
        assert {k: float(v) for k, v in read_back.items()} == {"SANS_CAL_S": CAL_S, "SANS_DECL_AUTO": 0}, t.stdout
        # Installed, the tool generated the dialect into the user's cache, not into /usr/share.
        assert list(cache.glob("sans/pymavlink-*/sans.py")), list(cache.rglob("*"))
        assert sorted(p.relative_to(root) for p in root.rglob("*")) == before
    finally:
        rc, err = stop(unit_proc)
    assert rc == 0, err
    assert f"on 1 real input(s) (autopilot mavlink link:0) as system 1 component 200" in err, err
    assert f"parameters in {state / 'params.toml'}" in err and "parameters saved (2 set through MAVLink)" in err, err
    saved = tomllib.loads((state / "params.toml").read_text())["params"]
    assert saved == {"SANS_CAL_S": CAL_S, "SANS_DECL_AUTO": 0}, saved
    assert list(home.iterdir()) == [] and list(cwd.iterdir()) == []

    # 2. Started again (a reboot), it reads them back from the state directory and navigates on
    # an autopilot's sensors: ArduSub, system 7, level and still, heading 60 deg, 10 m deep.
    unit_proc = start(cmd, env, cwd)
    stop_ap = threading.Event()
    ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=7, source_component=1)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
    h = math.radians(HEADING_DEG)
    mag = (0.2 * math.cos(h), -0.2 * math.sin(h), 0.45)  # gauss, a level magnetometer
    press_hpa = (101325.0 + 1025.0 * G0 * DEPTH_M) / 100.0  # SANS_RHO = 1025 in the config

    def autopilot():
        k, t0 = 0, time.monotonic()
        while not stop_ap.is_set():
            now_us = int(time.time() * 1e6)
            if k % 50 == 0:
                ap.mav.heartbeat_send(M.MAV_TYPE_SUBMARINE, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, M.MAV_STATE_ACTIVE)
            ap.mav.highres_imu_send(now_us, 0.0, 0.0, -G0, 0.0, 0.0, 0.0, *mag, 0.0, 0.0, 0.0, 20.0, 0x1FF)
            if k % 5 == 0:
                ap.mav.scaled_pressure2_send(int((time.monotonic() - t0) * 1000), press_hpa, 0.0, 1500)
            if k % 10 == 0:
                ap.mav.gps_raw_int_send(now_us, 3, round(LAT0 * 1e7), round(LON0 * 1e7), 0, 100, 65535, 0, 65535, 10)
            k += 1
            stop_ap.wait(max(0.0, t0 + k * 0.02 - time.monotonic()))  # 50 Hz

    feeder = threading.Thread(target=autopilot, daemon=True)
    try:
        feeder.start()
        t_start = time.monotonic()
        unit_hb, deadline = None, time.monotonic() + 15
        while unit_hb is None and time.monotonic() < deadline:
            gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None and hb.get_srcComponent() == 200 and hb.get_srcSystem() == 7:
                unit_hb = hb
        # --peripheral from /etc/default/sans: the autopilot's system, component 200, an IMU.
        assert unit_hb is not None, "no HEARTBEAT from 7/200: the unit did not join the autopilot"
        assert unit_hb.type == M.MAV_TYPE_IMU and unit_hb.autopilot == M.MAV_AUTOPILOT_INVALID
        status, deadline = [], time.monotonic() + CAL_S + 8
        while time.monotonic() < deadline:
            m = gcs.recv_match(type="SANS_FILTER_STATUS", blocking=True, timeout=0.5)
            if m is not None and m.get_srcSystem() == 7:
                status.append((time.monotonic() - t_start, m.aligned))
                if m.aligned:
                    break
        # Aligned after the 2 s calibration of the saved file, not the config's 20 s.
        assert status and status[-1][1] == 1, f"not aligned within {CAL_S + 8:g} s: {status[-5:]}"
        # 3 s of ATTITUDE (10 Hz) and GLOBAL_POSITION_INT (5 Hz), the registry's rates.
        msgs, deadline = [], time.monotonic() + 3
        while time.monotonic() < deadline:
            m = gcs.recv_match(type=["ATTITUDE", "GLOBAL_POSITION_INT"], blocking=True, timeout=0.3)
            if m is not None and m.get_srcSystem() == 7:
                msgs.append(m)
        atts = [m for m in msgs if m.get_type() == "ATTITUDE"]
        gpis = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
        assert len(atts) >= 10 and len(gpis) >= 5, (len(atts), len(gpis))
        for a in atts:
            yaw = math.degrees(a.yaw) % 360
            assert abs(math.degrees(a.roll)) <= 1 and abs(math.degrees(a.pitch)) <= 1, a
            # SANS_DECL_AUTO = 0 from the saved file: the magnetic heading itself.
            assert abs(yaw - HEADING_DEG) <= 1.5, a
        for g in gpis:
            assert abs(g.relative_alt + DEPTH_M * 1000) <= 100, g  # mm, up
            assert abs(g.lat * 1e-7 - LAT0) <= 1e-5 and abs(g.lon * 1e-7 - LON0) <= 1e-5, g
        # The web page of the same run, on loopback.
        with urllib.request.urlopen(f"http://127.0.0.1:{http_port}/api/state", timeout=5) as r:
            page = json.load(r)
        assert page["simulated"] is False and page["aligned"] is True
        assert abs(page["depth_m"] - DEPTH_M) <= 0.1 and abs(page["yaw_deg"] % 360 - HEADING_DEG) <= 1.5, page
        (inp,) = page["inputs"]
        assert inp["name"] == "autopilot" and inp["used"] > 100 and inp["malformed"] == 0, inp
        a = atts[-1]
        print(f"deb: aligned {status[-1][0]:.1f} s after the autopilot started; roll {math.degrees(a.roll):.2f}"
              f" pitch {math.degrees(a.pitch):.2f} yaw {math.degrees(a.yaw) % 360:.2f} deg;"
              f" relative_alt {gpis[-1].relative_alt} mm; input used {inp['used']}")
    finally:
        stop_ap.set()
        feeder.join(3)
        rc, err = stop(unit_proc)
        ap.close()
        gcs.close()
    assert rc == 0, err
    assert "parameters saved (2 set through MAVLink)" in err, err
    assert list(home.iterdir()) == [] and list(cwd.iterdir()) == []


def test_the_unit_file_passes_systemd_analyze_verify(deb, tmp_path):
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not installed (Debian package systemd; tools/test-all.sh installs it)")
    _, root, _ = deb
    # verify checks that ExecStart's binary exists: a copy of the unit with /usr/bin/sans and
    # /etc/default/sans pointing into the unpacked tree, otherwise the packaged file itself.
    text = (root / UNIT_PATH).read_text()
    copy = tmp_path / "sans.service"
    copy.write_text(text.replace("/usr/bin/sans", str(root / "usr/bin/sans"))
                    .replace("EnvironmentFile=/etc/default/sans", f"EnvironmentFile={root / 'etc/default/sans'}"))
    assert copy.read_text().count(str(root)) == 2
    r = subprocess.run([analyze, "verify", str(copy)], capture_output=True, text=True, timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert "sans.service" not in out and "rror" not in out, out
    # How much of the system the service could reach, as systemd rates it (0 best, 10 worst):
    # the hardening of the unit, offline, on the same copy.
    s = subprocess.run([analyze, "security", "--offline=yes", "--no-pager", str(copy)],
                       capture_output=True, text=True, timeout=60)
    m = re.search(r"Overall exposure level for sans\.service: ([0-9.]+) (\w+)", s.stdout + s.stderr)
    assert m, s.stdout + s.stderr
    print(f"deb: systemd-analyze security exposure {m.group(1)} {m.group(2)}")
    assert float(m.group(1)) <= 2.5, s.stdout
