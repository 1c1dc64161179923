"""A serial link through real pseudo-terminals (socat): telemetry and parameters flow, and a device
that goes away and comes back (the USB cable pulled and plugged in again) is reopened."""

import subprocess
import time

from conftest import BIN, mavutil, pty_pair, wait_param

# socat is installed by tools/test-all.sh; without it this fails rather than skips.


def heartbeat_within(conn, seconds):
    return conn.recv_match(type="HEARTBEAT", blocking=True, timeout=seconds)


def test_serial_link_carries_mavlink_and_survives_unplugging(tmp_path):
    cable, unit_end, gcs_end = pty_pair(tmp_path, "tty")
    unit = subprocess.Popen(
        [str(BIN), "run", "--link", f"serial:{unit_end}:57600", "--param-file", str(tmp_path / "p.toml"), "--speedup", "5"],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        gcs = mavutil.mavlink_connection(str(gcs_end), baud=57600, source_system=255)
        assert heartbeat_within(gcs, 5) is not None
        gcs.mav.param_request_read_send(1, 1, b"SANS_K3", -1)
        m = wait_param(gcs, "SANS_K3")
        assert m is not None and m.param_value == 2.0
        assert gcs.recv_match(type="ATTITUDE", blocking=True, timeout=2) is not None
        gcs.close()

        # Pull the cable: both ptys vanish. The unit must keep running and retry.
        cable.terminate()
        cable.wait(timeout=5)
        time.sleep(1.5)
        assert unit.poll() is None, "the unit died with its serial device"

        cable, unit_end, gcs_end = pty_pair(tmp_path, "tty")
        gcs = mavutil.mavlink_connection(str(gcs_end), baud=57600, source_system=255)
        assert heartbeat_within(gcs, 10) is not None, "no HEARTBEAT after the device came back"
        gcs.mav.param_request_read_send(1, 1, b"SANS_K3", -1)
        assert wait_param(gcs, "SANS_K3") is not None
        gcs.close()
    finally:
        unit.terminate()
        unit.wait(timeout=10)
        cable.terminate()
