"""MAVProxy and MAVSDK, driven non-interactively, list and set the unit's parameters."""

import subprocess
import sys
from pathlib import Path

from conftest import BIN, free_port

VENV_BIN = Path(sys.executable).parent


def start_unit(tmp_path, port):
    return subprocess.Popen(
        [str(BIN), "run", "--link", f"udpout:127.0.0.1:{port}", "--param-file", str(tmp_path / "p.toml"), "--speedup", "5"],
        stderr=subprocess.DEVNULL,
    )


def test_mavproxy_lists_and_sets_parameters(tmp_path):
    port = free_port()
    unit = start_unit(tmp_path, port)
    try:
        # mavlink.md: --cmd runs before the link is up, hence `repeat add`; the exit code is
        # always 1, so the output is what is judged.
        out = subprocess.run(
            [
                str(VENV_BIN / "mavproxy.py"),
                f"--master=udpin:127.0.0.1:{port}",
                "--target-system=1",
                "--target-component=1",
                "--non-interactive",
                "--no-state",
                "--mav20",
                "--cmd=set param_ftp 0; set requireexit 1; repeat add 5 param show SANS_K*; "
                "repeat add 6 param set SANS_K4 0.07; repeat add 8 param show SANS_K4; repeat add 9 exit",
            ],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=tmp_path,
        ).stdout
    finally:
        unit.terminate()
        unit.wait(timeout=10)
    n_params = int(subprocess.run([str(BIN), "params"], capture_output=True, text=True).stdout.count("\n")) - 1
    assert f"Received {n_params} parameters" in out, out[-2000:]
    k4 = [l.split()[1] for l in out.splitlines() if l.startswith("SANS_K4 ")]
    assert len(k4) == 2 and abs(float(k4[0]) - 0.02) < 1e-6 and abs(float(k4[1]) - 0.07) < 1e-6, k4
    assert "SANS_K4 = 0.07" in (tmp_path / "p.toml").read_text()
    assert "fence breach" not in out


def test_mavsdk_lists_and_sets_parameters(tmp_path):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.param import Param, ParamError

    port = free_port()
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    m.add_any_connection(f"udpin://127.0.0.1:{port}")
    unit = start_unit(tmp_path, port)
    try:
        system = m.first_autopilot(15.0)
        assert system is not None, "MAVSDK found no system"
        assert 1 in system.component_ids()
        p = Param(system)
        all_params = p.get_all_params()
        names = {f.name for f in all_params.float_params}
        assert {"SANS_K1", "SANS_K4", "SANS_BIAS_TAU", "SANS_DEV_350"} <= names
        assert len(all_params.int_params) == 0, "every parameter is REAL32"
        p.set_param_float("SANS_K4", 0.05)
        assert abs(p.get_param_float("SANS_K4") - 0.05) < 1e-6
        try:
            p.set_param_float("SANS_NOPE", 1.0)
            raise AssertionError("an unknown parameter was set")
        except ParamError as e:
            # PARAM_ERROR makes MAVSDK fail at once instead of retrying.
            assert "DOES_NOT_EXIST" in str(e)
        try:
            p.set_param_float("SANS_K1", 100.0)
        except ParamError:
            pass
        assert abs(p.get_param_float("SANS_K1") - 0.1) < 1e-6, "an out-of-range value was taken"
    finally:
        unit.terminate()
        unit.wait(timeout=10)
