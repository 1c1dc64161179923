"""A .tlog as MAVProxy writes it, replayed by `sans replay`: an autopilot's IMU, magnetometer
and GPS logged by a real ground station, then navigated on offline."""

import csv
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

from conftest import BIN, free_port, mavutil

VENV_BIN = Path(sys.executable).parent
M = mavutil.mavlink
G0 = 9.80665
HDG, LAT, LON = 60.0, 43.30, 5.35


def test_a_mavproxy_tlog_replays_to_the_logged_heading_and_position(tmp_path):
    port = free_port()
    # MAVProxy is told to stop by a script file that appears once its log has everything (it
    # runs the file every second; a missing one is skipped), not after a fixed time: on a busy
    # machine it starts and reads late. flushlogs: the log's size shows what it has read.
    stop_script = tmp_path / "stop.scr"
    mavproxy = subprocess.Popen(
        [str(VENV_BIN / "mavproxy.py"), f"--master=udpin:127.0.0.1:{port}", "--logfile=ap.tlog",
         "--non-interactive", "--mav20", f"--cmd=set requireexit 1; set flushlogs 1; repeat add 1 script {stop_script}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path,
    )
    ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    tlog = tmp_path / "ap.tlog"
    h = math.radians(HDG)
    mag = (0.2 * math.cos(h), -0.2 * math.sin(h), 0.45)
    sent = {"imu": 0, "gps": 0}

    def autopilot():
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 7.0:
            now_us = int(time.time() * 1e6)
            if k % 50 == 0:
                ap.mav.heartbeat_send(M.MAV_TYPE_SUBMARINE, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
            # Level and at rest: specific force up, no rotation, the field of a 60° heading.
            ap.mav.highres_imu_send(now_us, 0.0, 0.0, -G0, 0.0, 0.0, 0.0, *mag, 0.0, 0.0, 0.0, 20.0, 0x1FF)
            sent["imu"] += 1
            if k % 10 == 0:
                ap.mav.gps_raw_int_send(now_us, 3, round(LAT * 1e7), round(LON * 1e7), 0, 100, 65535, 0, 65535, 10)
                sent["gps"] += 1
            k += 1
            time.sleep(max(0.0, t0 + k * 0.02 - time.monotonic()))

    # MAVProxy listens once it answers: it sends its HEARTBEAT to the address it has heard
    # (and writes its log only without --no-state). Bounded only, not timed.
    deadline = time.monotonic() + 60
    while ap.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2) is None:
        assert time.monotonic() < deadline and mavproxy.poll() is None, "MAVProxy never answered"
        ap.mav.heartbeat_send(M.MAV_TYPE_SUBMARINE, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
    t = threading.Thread(target=autopilot)
    t.start()
    t.join()
    # Everything sent is read once the log stops growing (for 3 s; MAVProxy catching up on a
    # busy machine keeps it growing), then MAVProxy is told to exit.
    size, still_since = -1, time.monotonic()
    deadline = time.monotonic() + 60
    while time.monotonic() - still_since < 3.0 and time.monotonic() < deadline:
        now_size = tlog.stat().st_size if tlog.exists() else 0
        if now_size != size:
            size, still_since = now_size, time.monotonic()
        time.sleep(0.2)
    tmp_script = tmp_path / "stop.tmp"
    tmp_script.write_text("exit\n")
    tmp_script.rename(stop_script)
    mavproxy.wait(timeout=30)
    assert tlog.exists() and tlog.stat().st_size > 10_000, "MAVProxy wrote no log"

    out = tmp_path / "replay.csv"
    r = subprocess.run(
        [str(BIN), "replay", str(tlog), "--set", "SANS_CAL_S=2", "--set", "SANS_DECL_AUTO=0",
         "--set", "SANS_DECL_DEG=0", "--out", str(out)],
        capture_output=True, text=True, timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert "MAVLink telemetry log" in r.stderr, r.stderr
    # "N frames: K with sensor data": nearly every IMU and GPS message sent reached the log.
    with_data = int(r.stderr.split(" with sensor data")[0].rsplit(" ", 1)[1])
    assert with_data >= 0.9 * (sent["imu"] + sent["gps"]), (with_data, sent, r.stderr)
    rows = list(csv.DictReader(out.open()))
    # t_s counts from the first fix: the first row with a logged fix is at 0 (IMU rows before
    # it are at negative times).
    first_fix = next(r for r in rows if r["gps_lat_deg"] != "")
    assert 0.0 <= float(first_fix["t_s"]) < 0.1 and float(rows[0]["t_s"]) <= 0.0, (rows[0]["t_s"], first_fix["t_s"])
    last = rows[-1]
    assert float(last["t_s"]) > 4.0, last["t_s"]
    yaw = float(last["yaw_deg"])
    assert abs((yaw - HDG + 180) % 360 - 180) < 2.0, yaw
    assert abs(float(last["roll_deg"])) < 1.0 and abs(float(last["pitch_deg"])) < 1.0, last
    assert abs(float(last["lat_deg"]) - LAT) < 1e-5 and abs(float(last["lon_deg"]) - LON) < 1e-5, last
    print(f"tlog: {with_data} sensor frames of {sent}, final yaw {yaw:.2f}°")
