"""tools/sans_params.py and tools/live_current.py against a real `sans run` on loopback UDP."""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

from conftest import ROOT

PARAMS = ROOT / "tools" / "sans_params.py"
LIVE = ROOT / "tools" / "live_current.py"


def tool(script, unit, *args, timeout=60):
    return subprocess.run([sys.executable, str(script), "--connect", f"udpout:127.0.0.1:{unit.port}", *args],
                          capture_output=True, text=True, timeout=timeout)


def parse_mavproxy(text):
    return {n: float(v) for n, v in (line.split() for line in text.splitlines() if line and not line.startswith("#"))}


def test_params_list_get_set_save_load_round_trip(unit_factory, tmp_path):
    unit = unit_factory("--speedup", "5")
    listed = tool(PARAMS, unit, "list")
    assert listed.returncode == 0, listed.stderr
    values = parse_mavproxy(listed.stdout)
    assert len(values) >= 37 + 10 and values["SANS_K2"] == 0.1
    only_dev = parse_mavproxy(tool(PARAMS, unit, "list", "SANS_DEV_0*").stdout)
    assert len(only_dev) == 10

    got = tool(PARAMS, unit, "get", "SANS_K4", "SANS_NOPE")
    assert got.returncode == 1
    assert parse_mavproxy(got.stdout) == {"SANS_K4": values["SANS_K4"]}
    assert "SANS_NOPE: no such parameter" in got.stderr

    s = tool(PARAMS, unit, "set", "SANS_K2", "0.25", "SANS_DEV_120", "-2.5")
    assert s.returncode == 0, s.stderr
    assert parse_mavproxy(tool(PARAMS, unit, "get", "SANS_K2", "SANS_DEV_120").stdout) == {
        "SANS_K2": 0.25, "SANS_DEV_120": -2.5}
    bad = tool(PARAMS, unit, "set", "SANS_K1", "50")
    assert bad.returncode == 1 and "SANS_K1 = 50.0: refused, the unit keeps 0.1" in bad.stderr

    qgc = tmp_path / "unit.param"
    assert tool(PARAMS, unit, "save", str(qgc)).returncode == 0
    lines = qgc.read_text().splitlines()
    assert lines[0].startswith("# Onboard parameters for Vehicle 1")
    rows = [line.split("\t") for line in lines if not line.startswith("#")]
    assert len(rows) == len(values)
    assert all(len(r) == 5 and r[0] == "1" and r[1] == "1" and r[4] == "9" for r in rows)
    by_name = {r[2]: float(r[3]) for r in rows}
    assert by_name["SANS_K2"] == 0.25 and by_name["SANS_DEV_120"] == -2.5

    mp = tmp_path / "unit-mavproxy.param"
    assert tool(PARAMS, unit, "save", str(mp), "--format", "mavproxy").returncode == 0
    assert parse_mavproxy(mp.read_text()) == by_name

    # Change two, then load the QGC file back: both restored. And a MAVProxy file loads too.
    assert tool(PARAMS, unit, "set", "SANS_K2", "0.5", "SANS_DEV_120", "1").returncode == 0
    loaded = tool(PARAMS, unit, "load", str(qgc))
    assert loaded.returncode == 0, loaded.stderr
    assert f"loaded {len(rows)} of {len(rows)}" in loaded.stderr
    now = parse_mavproxy(tool(PARAMS, unit, "list").stdout)
    assert now["SANS_K2"] == 0.25 and now["SANS_DEV_120"] == -2.5
    small = tmp_path / "small.param"
    small.write_text("# hand-written, MAVProxy style\nSANS_K2 0.3\nSANS_DEV_010,1.5\n")
    assert tool(PARAMS, unit, "load", str(small)).returncode == 0
    assert parse_mavproxy(tool(PARAMS, unit, "get", "SANS_K2", "SANS_DEV_010").stdout) == {
        "SANS_K2": 0.3, "SANS_DEV_010": 1.5}

    broken = tmp_path / "broken.param"
    broken.write_text("SANS_K2 zero\n")
    b = tool(PARAMS, unit, "load", str(broken))
    assert b.returncode == 2 and "line 1: SANS_K2 = 'zero' is not a number" in b.stderr


def test_live_current_headless_prints_the_current_for_a_few_seconds(unit_factory):
    unit = unit_factory("--speedup", "5")
    r = tool(LIVE, unit, "--csv", "--duration", "4")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "t_s,current_n_m_s,current_e_m_s,current_n_sigma_m_s,current_e_sigma_m_s,quality_pct,flags"
    rows = [line.split(",") for line in lines[1:]]
    # SANS_SR_CUR is 1 Hz of the unit's clock: about 4 a second at --speedup 5, less startup.
    assert len(rows) >= 3, r.stdout
    times = [float(x[0]) for x in rows]
    assert times == sorted(times) and times[-1] > times[0]
    for x in rows:
        assert len(x) == 7
        n, e = float(x[1]), float(x[2])
        assert abs(n) < 5 and abs(e) < 5
        assert 0 <= int(x[5]) <= 100


def readme_python_commands():
    """The shell commands of README.md and docs/*.md that run a Python script by its path
    (tools/sans_params.py, tests/data/broad/broad_error.py), as written: each one's words up to
    the script."""
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    text = "\n".join(p.read_text() for p in pages)
    commands = []
    for block in re.findall(r"```sh\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            lexer = shlex.shlex(line, posix=True, punctuation_chars=True)  # drops `# comments`
            words = []
            for token in [*lexer, ";"]:
                if token and set(token) <= set(";&|()<>"):  # the end of a simple command
                    at = next((i for i, w in enumerate(words) if w.endswith(".py") and "/" in w), None)
                    if at is not None:
                        commands.append(words[: at + 1])
                    words = []
                else:
                    words.append(token)
    return commands


def user_env():
    """The environment as a user's shell has it: not the test command's, whose PATH has .venv/bin
    first (its python3 has every requirement)."""
    venv_bin = str(ROOT / ".venv" / "bin")
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if p != venv_bin)
    return env


def test_the_readmes_python_commands_run_as_written_without_the_venv_on_the_path():
    """Copied as shown on a fresh clone, each command that runs a Python tool works (its --help):
    no `ModuleNotFoundError: No module named 'pymavlink'` from the system's python3. tools/py
    makes .venv when it is missing; here the test command has made it already."""
    commands = readme_python_commands()
    # docs/packaging.md runs the Debian package's copies (/usr/share/sans/tools/X, installed from
    # tools/X), with a venv a user makes there: test_deb.py runs those from the unpacked package.
    # Here each must be a tool of the repository.
    packaged = [c for c in commands if c[-1].startswith("/usr/share/sans/tools/")]
    for c in packaged:
        assert (ROOT / "tools" / Path(c[-1]).name).exists(), f"the package has no {c[-1]}"
    commands = [c for c in commands if c not in packaged]
    scripts = {c[-1] for c in commands}
    assert {"tools/sans_params.py", "tests/data/broad/broad_error.py"} <= scripts, scripts
    env = user_env()
    ran = 0
    for words in dict.fromkeys(map(tuple, commands)):  # each form once, in order
        script = (ROOT / words[-1]).resolve()
        assert script.exists(), f"the documentation runs {words[-1]}, which is not in the repository"
        r = subprocess.run([*words, "--help"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, f"{shlex.join(words)} --help: {r.stderr}"
        assert r.stdout.startswith("usage:"), f"{shlex.join(words)} --help: {r.stdout}"
        ran += 1
    assert ran == len(dict.fromkeys(map(tuple, commands)))


def test_a_tool_run_by_the_systems_python_says_how_to_run_it():
    """The old form, `tools/sans_params.py ...` with a python3 that has no pymavlink, names the
    command that works instead of a traceback."""
    env = user_env()
    # -S: no site-packages, so no pymavlink whatever this machine's python3 has installed.
    r = subprocess.run(["python3", "-S", str(PARAMS), "--help"], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 1
    assert "tools/py tools/sans_params.py" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_log_hindsight_gives_the_ceiling_of_the_log_calibration_model_on_every_shared_log():
    """tools/log_hindsight.py fits the unit's log model to each whole log in hindsight: on the four
    shared logs every model beats plain dead reckoning, the unit's full model reaches the ratios
    docs/sailing-logs.md gives (0.206, 0.270, 0.404, 0.427), and a missing file is one line."""
    logs = sorted((ROOT / "tests" / "data" / "nmea").glob("*.nmea"))
    assert len(logs) == 4, logs
    tool = ROOT / "tools" / "log_hindsight.py"
    r = subprocess.run([sys.executable, str(tool), *map(str, logs)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    rows = [line.split("|")[1:-1] for line in r.stdout.splitlines()[2:]]
    assert len(rows) == 12, r.stdout
    full = {}
    for log, model, windows, err, plain, ratio in rows:
        assert int(windows) >= 18 and 0.0 < float(ratio) < 1.0, (log, model, ratio)
        if "unit's model" in model:
            full[log.strip()] = float(ratio)
    expected = {"irene-2013-08-01.nmea": 0.206, "irene-2014-06-18.nmea": 0.270,
                "psaros33-2014-06-24.nmea": 0.404, "psaros33-2014-08-21.nmea": 0.427}
    for log, want in expected.items():
        assert abs(full[log] - want) < 0.002, (log, full[log], want)
    r = subprocess.run([sys.executable, str(tool), "no-such.nmea"], capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and r.stderr.strip().count("\n") == 0 and "no-such.nmea" in r.stderr, r.stderr
