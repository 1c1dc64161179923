"""`sans run --peripheral` as an autopilot's external navigation, checked by the autopilot
emulator (tools/autopilot_emulator.py) playing ArduSub, ArduPilot Rover and PX4: every message
as the autopilots' own code takes it, the EKF origin handshake, TIMESYNC, the rates.

The three units run at once, the simulation at 10x real time, so that the AUV's first dive
(sim 92 s to 229 s) and its surfacing fall inside 32 s of wall time."""

import json
import subprocess
import sys
from pathlib import Path

from conftest import BIN, ROOT, free_port

EMULATOR = ROOT / "tools" / "autopilot_emulator.py"
DURATION_S = 32
# Positions are compared with the unit's GLOBAL_POSITION_INT sent up to 20 ms earlier: at 10x a
# GPS reset after the dive can fall between the two.
TOLERANCE_M = "4"


def config(tmp_path, name, extra):
    """A repository config with the streams the emulator compares against made fast, and the
    `extra` parameter lines in place of the file's own."""
    extra = "SANS_SR_GPS = 50\nSANS_SR_POS = 50\n" + extra
    keys = {line.split("=")[0].strip() for line in extra.splitlines()}
    lines = (ROOT / "configs" / f"{name}.toml").read_text().splitlines()
    text = "\n".join(line for line in lines if line.split("=")[0].strip() not in keys) + "\n" + extra
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def start(tmp_path, name, cfg, emulator_args, sysid=1):
    port = free_port()
    unit = subprocess.Popen(
        [str(BIN), "run", "--peripheral", "--config", str(cfg), "--link", f"udpin:127.0.0.1:{port}",
         "--param-file", str(tmp_path / f"{name}-params.toml"), "--speedup", "10", "--duration", "600"],
        stderr=subprocess.PIPE, text=True,
    )
    report = tmp_path / f"{name}.json"
    emulator = subprocess.Popen(
        [sys.executable, str(EMULATOR), "--connect", f"udpout:127.0.0.1:{port}", "--duration", str(DURATION_S),
         "--sysid", str(sysid), "--tolerance-m", TOLERANCE_M, "--report", str(report), *emulator_args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    return unit, emulator, report


def finish(unit, emulator, report):
    out, _ = emulator.communicate(timeout=DURATION_S + 30)
    unit.send_signal(2)
    try:
        _, err = unit.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        unit.kill()
        _, err = unit.communicate()
    assert report.exists(), f"the emulator wrote no report:\n{out}"
    return emulator.returncode, json.loads(report.read_text()), out, err


def test_ardusub_ardupilot_rover_and_px4_take_the_unit_as_their_navigation(tmp_path):
    runs = {
        # ArduSub with no EKF origin: the unit must give it its own, once. System 7: the unit
        # must adopt the autopilot's system id before it sends anything.
        "ardusub": start(
            tmp_path, "ardusub",
            config(tmp_path, "ardusub", "SANS_SR_VPD = 5\nSANS_SURF_FIX = 1\n"),
            ["--autopilot", "ardupilot",
             "--expect", "ODOMETRY,VISION_POSITION_DELTA,MAV_CMD_EXTERNAL_POSITION_ESTIMATE"],
            sysid=7,
        ),
        # A rover whose autopilot has an origin: never moved; the raw fixes as GPS_INPUT.
        "rover": start(
            tmp_path, "rover", config(tmp_path, "ardupilot-rover", ""),
            ["--autopilot", "ardupilot", "--origin", "36.605,-121.895", "--expect", "ODOMETRY,GPS_INPUT"],
        ),
        # PX4 with an origin: ODOMETRY at 30 Hz in its frames, the surface fix as
        # GLOBAL_POSITION_SENSOR, its own TIMESYNC offset to the unit at zero. On the Kalman
        # filter, so that EKF2 gets its covariance (and an estimator_type it takes).
        "px4": start(
            tmp_path, "px4", config(tmp_path, "px4", "SANS_FILTER = 1\n"),
            ["--autopilot", "px4", "--origin", "36.605,-121.895", "--expect", "ODOMETRY,GLOBAL_POSITION_SENSOR"],
        ),
    }
    results = {name: finish(*r) for name, r in runs.items()}
    for name, (_, rep, _, _) in results.items():
        print(name, json.dumps({k: v for k, v in rep.items() if k != "failures"}))
    for name, (code, rep, out, err) in results.items():
        assert code == 0 and rep["failures"] == [], f"{name}: {json.dumps(rep, indent=1)}\nunit: {err[-2000:]}"

    sub = results["ardusub"][1]
    assert sub["origin_sets"] == 1
    assert 9.5 <= sub["odometry_rate_hz"] <= 10.5, sub
    # ODOMETRY starts only after the origin handshake and the calibration at rest (30 s of
    # simulation = 3 s here): some 26 s of 10 Hz, 20 s at least on a loaded machine.
    assert sub["counts"]["ODOMETRY"] >= 200, sub
    assert sub["counts"]["VISION_POSITION_DELTA"] >= 100, sub
    assert sub["counts"]["MAV_CMD_EXTERNAL_POSITION_ESTIMATE"] == 1, sub
    assert sub["position_checks"] >= 200 and sub["max_position_diff_m"] < float(TOLERANCE_M), sub
    # The complementary filter: NAIVE, and its heuristic accuracy, 2 m at a fix growing 3 cm/s
    # in the dive (posErr = √(2 h²) from 2.8 m).
    assert sub["estimator_types"] == [1], sub
    assert 2.8 <= sub["pos_err_m"][0] and sub["pos_err_m"][1] < 10, sub

    rover = results["rover"][1]
    assert rover["origin_sets"] == 0
    # 1 Hz fixes at 10x, while at the surface (the rover scenario is the AUV's: no fix in a dive).
    assert rover["counts"]["GPS_INPUT"] >= 100, rover

    px4 = results["px4"][1]
    assert px4["origin_sets"] == 0
    assert 28.5 <= px4["odometry_rate_hz"] <= 31.5, px4
    assert px4["counts"]["GLOBAL_POSITION_SENSOR"] == 1, px4
    assert abs(px4["px4_timesync_offset_ms"]) < 5, px4
    # The Kalman filter to PX4: UNKNOWN (GPS_INS would be dropped), its own covariance.
    assert px4["estimator_types"] == [0], px4
    assert 0 < px4["pos_err_m"][0] and px4["pos_err_m"][1] < 100, px4
