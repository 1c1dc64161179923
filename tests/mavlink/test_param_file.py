"""The parameter file as an owner meets it: it keeps only what was set through MAVLink, so the
config and the scenario keep working after any number of runs; a corrupt file is kept aside,
byte for byte, and named."""

import re
import time

from conftest import BIN, mavutil, wait_param

REAL32 = mavutil.mavlink.MAV_PARAM_TYPE_REAL32


def read_param(c, name):
    c.mav.param_request_read_send(c.target_system, c.target_component, name.encode(), -1)
    m = wait_param(c, name)
    assert m is not None, f"no PARAM_VALUE for {name}"
    return m.param_value


def statustexts(c, want, timeout=5.0):
    """STATUSTEXTs (those seen while connecting first) until one contains each of `want`."""
    texts = list(c.texts)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not all(any(w in t for t in texts) for w in want):
        m = c.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if m is not None:
            texts.append(m.text)
    return texts


def test_a_corrupt_file_is_kept_aside_byte_for_byte_and_named(unit_factory, tmp_path):
    pf = tmp_path / "params.toml"
    garbage = [b"\xff\xfe\x00 not a parameter file \x01\x02\n", b"[params]\nSANS_K1 = = =\n"]
    kept = []
    for run, bad in enumerate(garbage):
        pf.write_bytes(bad)
        u = unit_factory("--speedup", "5", param_file=pf)
        c = u.connect()
        texts = statustexts(c, ["param file corrupt", "kept as params.toml.corrupt-"])
        assert "param file corrupt: defaults used" in texts, texts
        named = [t for t in texts if t.startswith("kept as ")]
        assert len(named) == 1, texts
        aside = tmp_path / named[0].removeprefix("kept as ")
        assert re.fullmatch(r"params\.toml\.corrupt-\d{8}T\d{6}Z(-\d+)?", aside.name), aside.name
        # The unit goes on, and a set value is saved into a new file beside the kept one.
        assert abs(read_param(c, "SANS_K1") - 0.1) < 1e-6
        c.mav.param_set_send(c.target_system, c.target_component, b"SANS_K1", 0.3 + run, REAL32)
        assert abs(wait_param(c, "SANS_K1").param_value - (0.3 + run)) < 1e-6
        err = u.stop()
        assert f"kept as {aside}" in err, err
        assert aside.read_bytes() == bad
        assert f"SANS_K1 = {0.3 + run}" in pf.read_text()
        kept.append(aside)
    # The second corrupt file did not replace the first, even within the same second.
    assert kept[0] != kept[1]
    assert [k.read_bytes() for k in kept] == garbage


def run_briefly(tmp_path, pf, *args):
    """`sans run` for 3 simulated seconds at 10x, on its own, to its end."""
    import subprocess

    p = subprocess.run(
        [str(BIN), "run", "--duration", "3", "--speedup", "10", "--param-file", str(pf), *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 0, p.stderr
    return p.stderr


def test_the_config_takes_effect_after_a_run_and_a_mavlink_set_wins_over_it(unit_factory, tmp_path):
    pf = tmp_path / "params.toml"
    err = run_briefly(tmp_path, pf)
    assert "no parameter set through MAVLink" in err, err
    assert not pf.exists() or "SANS_" not in pf.read_text(), "a run that set nothing saved values"

    # A config changed after that run takes effect.
    cfg = tmp_path / "k2.toml"
    cfg.write_text("[params]\nSANS_K2 = 0.5\nSANS_FILTER = 1\n")
    u = unit_factory("--speedup", "5", "--config", str(cfg), param_file=pf)
    c = u.connect()
    assert abs(read_param(c, "SANS_K2") - 0.5) < 1e-6
    assert read_param(c, "SANS_FILTER") == 1
    fs = c.recv_match(type="SANS_FILTER_STATUS", blocking=True, timeout=5)
    assert fs is not None and fs.estimator == 1, "the Kalman filter is not the one running"
    # A value set through MAVLink is saved, and wins over the config at the next start, said so.
    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_K2", 0.7, REAL32)
    assert abs(wait_param(c, "SANS_K2").param_value - 0.7) < 1e-6
    err = u.stop()
    assert "parameters saved (1 set through MAVLink)" in err, err
    assert pf.read_text().count("SANS_") == 1, pf.read_text()
    u = unit_factory("--speedup", "5", "--config", str(cfg), param_file=pf)
    c = u.connect()
    assert abs(read_param(c, "SANS_K2") - 0.7) < 1e-6
    assert read_param(c, "SANS_FILTER") == 1, "the config's other value was lost"
    err = u.stop()
    assert re.search(r"holds 1 value\(s\) set through MAVLink.*SANS_K2 = 0\.7 \(over 0\.5\)", err), err


def test_a_scenario_keeps_its_own_gains_after_a_default_run(unit_factory, tmp_path):
    pf = tmp_path / "params.toml"
    run_briefly(tmp_path, pf)
    u = unit_factory("--sim", "bench-current", "--speedup", "5", param_file=pf)
    c = u.connect()
    assert abs(read_param(c, "SANS_K4") - 0.1) < 1e-6
    assert abs(read_param(c, "SANS_KP") - 1.0) < 1e-6


def test_a_tuned_file_used_as_the_parameter_file_keeps_its_comments(unit_factory, tmp_path):
    pf = tmp_path / "tuned.toml"
    text = "# sans tune: fitted on a log\n[params]\nSANS_K1 = 0.21 # fitted\nSANS_K2 = 0.12\n"
    pf.write_text(text)
    run_briefly(tmp_path, pf)
    assert pf.read_text() == text, "a run that set nothing rewrote the file"
    u = unit_factory("--speedup", "5", param_file=pf)
    c = u.connect()
    assert abs(read_param(c, "SANS_K1") - 0.21) < 1e-6
    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_K1", 0.25, REAL32)
    assert abs(wait_param(c, "SANS_K1").param_value - 0.25) < 1e-6
    u.stop()
    assert pf.read_text() == text.replace("0.21 # fitted", "0.25 # fitted")
