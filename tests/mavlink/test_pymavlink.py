"""`sans run` against real pymavlink clients on loopback: parameters, telemetry rates, the custom
messages, commands, persistence and bad input."""

import math
import random
import signal
import socket
import subprocess
import time

import pytest

from conftest import BIN, collect_unit_time, fetch_all_params, lost_frames, mavutil, rates_unit_clock, wait_param

REAL32 = mavutil.mavlink.MAV_PARAM_TYPE_REAL32
# Every parameter of the registry in its order, as `sans params` lists them (a header line, then
# one each).
PARAM_NAMES = [
    line.split()[0]
    for line in subprocess.run([str(BIN), "params"], capture_output=True, text=True, check=True).stdout.splitlines()[1:]
]
N_PARAMS = len(PARAM_NAMES)


def test_every_parameter_downloads_with_real_indices_and_a_fixed_count(unit_factory):
    c = unit_factory("--speedup", "5").connect()
    count, got = fetch_all_params(c)
    assert count == N_PARAMS
    assert sorted(got) == list(range(N_PARAMS))
    names = [v[0] for _, v in sorted(got.items())]
    # The indices are the registry's order, the gains among the first.
    assert names == PARAM_NAMES
    assert names.index("SANS_K4") < 5
    assert len(set(names)) == N_PARAMS
    assert all(v[2] == REAL32 for v in got.values())
    assert abs(got[names.index("SANS_K1")][1] - 0.1) < 1e-6
    # A lossy link: the missing ones come back when asked for by index.
    lose = set(range(0, N_PARAMS, 4))
    count, again = fetch_all_params(c, lose=lose)
    assert count == N_PARAMS and again == got


def test_set_k4_reads_back_and_changes_the_filter(unit_factory):
    # On the bench with 10 ft/s typed in, the current moves with every fix (every 2 s) unless
    # K4 is 0.
    c = unit_factory("--sim", "bench-current", "--speedup", "10").connect()

    def currents(seconds):
        # Over `seconds` of the unit's clock (SANS_CURRENT's time stamps, at 1 Hz).
        frames = collect_unit_time(c, seconds, clock="SANS_CURRENT")
        return [(m.current_n, m.current_e) for m in frames if m.get_type() == "SANS_CURRENT"]

    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_K4", 0.0, REAL32)
    m = wait_param(c, "SANS_K4")
    assert m is not None and m.param_value == 0.0
    currents(0.3)  # what was already on the way
    frozen = currents(3.0)
    assert len(frozen) >= 2 and len(set(frozen)) == 1, f"K4 = 0 and the current still moves: {frozen}"

    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_K4", 0.3, REAL32)
    m = wait_param(c, "SANS_K4")
    assert m is not None and abs(m.param_value - 0.3) < 1e-6
    c.mav.param_request_read_send(c.target_system, c.target_component, b"SANS_K4", -1)
    m = wait_param(c, "SANS_K4")
    assert abs(m.param_value - 0.3) < 1e-6 and m.param_index == PARAM_NAMES.index("SANS_K4")
    moving = currents(3.0)
    assert len(set(moving)) > 1, "K4 = 0.3 and the current does not move"


def test_telemetry_at_the_configured_rates_with_the_custom_messages_decoded(unit_factory):
    c = unit_factory("--speedup", "5").connect()
    # 4 s of the unit's clock, by its ATTITUDE time stamps; rates per second of that clock.
    frames = collect_unit_time(c, 4.0)
    assert lost_frames(frames) == 0, "frames lost on loopback: the counts would be low"
    rate, span_s = rates_unit_clock(frames)
    assert span_s >= 4.0, f"only {span_s:.1f} s of the unit's clock seen"
    samples = {m.get_type(): m for m in frames}
    assert 8.0 <= rate.get("ATTITUDE", 0) <= 12.0, rate
    assert 4.0 <= rate.get("GLOBAL_POSITION_INT", 0) <= 6.0, rate
    assert 4.0 <= rate.get("GLOBAL_POSITION_INT_COV", 0) <= 6.0, rate
    assert 4.0 <= rate.get("LOCAL_POSITION_NED_COV", 0) <= 6.0, rate
    assert 0.5 <= rate.get("SANS_CURRENT", 0) <= 1.5, rate
    assert 0.5 <= rate.get("SANS_FILTER_STATUS", 0) <= 1.5, rate
    assert 0.5 <= rate.get("HEARTBEAT", 0) <= 1.5, rate
    for t in ["ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ESTIMATOR_STATUS", "SYS_STATUS", "GPS_RAW_INT"]:
        assert rate.get(t, 0) > 0, (t, rate)
    cur = samples["SANS_CURRENT"]
    assert all(math.isfinite(v) for v in (cur.current_n, cur.current_e)) and 0 <= cur.quality <= 100
    st = samples["SANS_FILTER_STATUS"]
    assert st.sensors_live & 0b111 == 0b111  # IMU, compass, water speed
    assert st.rejected_imu == 0 and st.estimator == 0
    named = {m.name for m in frames if m.get_type() == "NAMED_VALUE_FLOAT"}
    deadline = time.time() + 10  # a bound on the wait only
    while time.time() < deadline and len(named) < 2:
        m = c.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=0.5)
        if m is not None:
            named.add(m.name)
    assert named == {"CUR_N", "CUR_E"}
    g = samples["GLOBAL_POSITION_INT"]
    assert abs(g.lat / 1e7 - 36.61) < 0.01 and abs(g.lon / 1e7 + 121.89) < 0.01


def test_message_interval_commands_and_autopilot_version(unit_factory):
    c = unit_factory("--speedup", "5").connect()
    L = mavutil.mavlink
    c.mav.command_long_send(c.target_system, c.target_component, L.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 500000, 0, 0, 0, 0, 0)
    ack = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
    assert ack.command == L.MAV_CMD_SET_MESSAGE_INTERVAL and ack.result == L.MAV_RESULT_ACCEPTED
    c.mav.command_long_send(c.target_system, c.target_component, L.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 30, 0, 0, 0, 0, 0, 0)
    iv = c.recv_match(type="MESSAGE_INTERVAL", blocking=True, timeout=3)
    assert iv.message_id == 30 and iv.interval_us == 500000
    # The spacing of ATTITUDE on the unit's own clock: 500 ms, but for the one already
    # scheduled at 10 Hz when the command came (hence the median).
    atts = [m for m in collect_unit_time(c, 4.0) if m.get_type() == "ATTITUDE"]
    gaps_ms = sorted(b.time_boot_ms - a.time_boot_ms for a, b in zip(atts, atts[1:]))
    assert len(atts) >= 6 and 450 <= gaps_ms[len(gaps_ms) // 2] <= 550, f"ATTITUDE {gaps_ms} ms apart at 2 Hz"

    c.mav.command_long_send(c.target_system, c.target_component, L.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    ack = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
    assert ack.command == L.MAV_CMD_REQUEST_MESSAGE and ack.result == L.MAV_RESULT_ACCEPTED
    av = c.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=3)
    assert av.capabilities & L.MAV_PROTOCOL_CAPABILITY_MAVLINK2

    c.mav.command_long_send(c.target_system, c.target_component, L.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
    assert ack.command == L.MAV_CMD_NAV_TAKEOFF and ack.result == L.MAV_RESULT_UNSUPPORTED

    c.mav.timesync_send(0, 123456789)
    ts = c.recv_match(type="TIMESYNC", blocking=True, timeout=3)
    assert ts.ts1 == 123456789 and ts.tc1 > 0

    c.mav.mission_request_list_send(c.target_system, c.target_component, 0)
    mc = c.recv_match(type="MISSION_COUNT", blocking=True, timeout=3)
    assert mc.count == 0


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_parameter_survives_a_restart(unit_factory, tmp_path, stop_signal):
    pf = tmp_path / "kept.toml"
    u = unit_factory("--speedup", "5", param_file=pf)
    c = u.connect()
    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_K1", 0.25, REAL32)
    assert abs(wait_param(c, "SANS_K1").param_value - 0.25) < 1e-6
    err = u.stop(stop_signal)
    assert u.proc.returncode == 0, err
    assert "parameters saved" in err
    assert "SANS_K1 = 0.25" in pf.read_text()
    c2 = unit_factory("--speedup", "5", param_file=pf).connect()
    c2.mav.param_request_read_send(c2.target_system, c2.target_component, b"SANS_K1", -1)
    assert abs(wait_param(c2, "SANS_K1").param_value - 0.25) < 1e-6


def test_a_corrupt_parameter_file_is_moved_aside_and_the_defaults_used(unit_factory, tmp_path):
    pf = tmp_path / "broken.toml"
    pf.write_text("[params]\nSANS_K1 = = =\n")
    u = unit_factory("--speedup", "5", param_file=pf)
    c = u.connect()
    # The warning waits for someone to listen, and comes first.
    text = " ".join(c.texts)
    deadline = time.time() + 3
    while time.time() < deadline and "corrupt" not in text:
        m = c.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)
        text += m.text if m else ""
    assert "corrupt" in text
    c.mav.param_request_read_send(c.target_system, c.target_component, b"SANS_K1", -1)
    assert abs(wait_param(c, "SANS_K1").param_value - 0.1) < 1e-6
    assert any(p.name.startswith("broken.toml.corrupt-") for p in tmp_path.iterdir())


def test_a_full_disk_keeps_the_old_parameter_file_and_the_unit_says_so(unit_factory, tmp_path):
    # The disk full: the unit's temporary file is a symlink to /dev/full (ENOSPC on write).
    pf = tmp_path / "kept.toml"
    old = b"[params]\nSANS_K1 = 0.25\n"
    pf.write_bytes(old)
    (tmp_path / "kept.toml.tmp").symlink_to("/dev/full")
    u = unit_factory("--speedup", "5", param_file=pf)
    c = u.connect()
    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_K1", 0.5, REAL32)
    text = " ".join(c.texts)
    deadline = time.time() + 3
    while time.time() < deadline and "not saved" not in text:
        m = c.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)
        text += m.text if m else ""
    assert "params not saved: old file kept" in text
    assert pf.read_bytes() == old
    # The value is in use even though it could not be kept.
    c.mav.param_request_read_send(c.target_system, c.target_component, b"SANS_K1", -1)
    assert abs(wait_param(c, "SANS_K1").param_value - 0.5) < 1e-6
    # Once more, at the stop, with the disk still full: the log says so, not "saved".
    (tmp_path / "kept.toml.tmp").symlink_to("/dev/full")
    err = u.stop(signal.SIGINT)
    assert "No space left on device" in err and "the old file is intact" in err, err
    assert "parameters NOT saved" in err, err
    assert pf.read_bytes() == old


def test_bad_input_leaves_the_unit_running_answering_and_its_parameters_intact(unit_factory):
    u = unit_factory("--speedup", "5")
    c = u.connect()
    L = mavutil.mavlink
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = random.Random(7)
    good = c.mav.param_request_read_encode(c.target_system, c.target_component, b"SANS_K2", -1).pack(c.mav)
    for _ in range(200):
        s.sendto(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))), ("127.0.0.1", u.port))
    s.sendto(good[:7], ("127.0.0.1", u.port))  # truncated
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    s.sendto(bytes(bad), ("127.0.0.1", u.port))  # corrupted checksum
    s.sendto(good[:5] + good, ("127.0.0.1", u.port))  # a torn frame, then a whole one, in one datagram
    m = wait_param(c, "SANS_K2")
    assert m is not None and abs(m.param_value - 0.1) < 1e-6, "the whole frame after the torn one was lost"

    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_K2", float("nan"), REAL32)
    m = wait_param(c, "SANS_K2")
    assert abs(m.param_value - 0.1) < 1e-6, "NaN was taken"
    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_K2", 1e9, REAL32)
    assert abs(wait_param(c, "SANS_K2").param_value - 0.1) < 1e-6
    # An unknown name of 16 multi-byte characters: refused, and its STATUSTEXT cut cleanly.
    c.mav.param_set_send(c.target_system, c.target_component, "ééééééééXX".encode()[:16], 1.0, REAL32)
    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_NOPE", 1.0, REAL32)
    e = wait_param(c, "SANS_NOPE")
    assert e is not None and e.get_type() == "PARAM_ERROR" and e.error == L.MAV_PARAM_ERROR_DOES_NOT_EXIST
    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_K2", 3.0, mavutil.mavlink.MAV_PARAM_TYPE_INT32)
    assert abs(wait_param(c, "SANS_K2").param_value - 0.1) < 1e-6, "a wrong type was taken"

    count, got = fetch_all_params(c)
    assert count == N_PARAMS and len(got) == N_PARAMS
    assert u.proc.poll() is None
    assert c.recv_match(type="ATTITUDE", blocking=True, timeout=2) is not None


def test_peripheral_mode_latches_the_autopilot_system_id(unit_factory):
    u = unit_factory("--peripheral", "--speedup", "5")
    c = u.connect(source_system=7)
    hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
    assert hb.get_srcComponent() == 200 and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_INVALID
    assert hb.type == mavutil.mavlink.MAV_TYPE_IMU
    # An autopilot (component 1) of system 7 speaks: the unit joins system 7.
    ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{u.port}", source_system=7, source_component=1)
    deadline = time.time() + 5
    sysid = None
    while time.time() < deadline and sysid != 7:
        ap.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_SUBMARINE, mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
        m = ap.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        sysid = m.get_srcSystem() if m else None
    assert sysid == 7


def test_every_peer_of_a_udpin_link_is_answered(unit_factory):
    u = unit_factory("--speedup", "5")
    a = u.connect(source_system=250)
    b = u.connect(source_system=251)
    for c in (a, b):
        assert c.recv_match(type="ATTITUDE", blocking=True, timeout=2) is not None


def command(c, cmd, *params):
    p = list(params) + [0] * (7 - len(params))
    c.mav.command_long_send(c.target_system, c.target_component, cmd, 0, *p)
    return c.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)


def test_storage_reboot_and_calibration_commands(unit_factory, tmp_path):
    L = mavutil.mavlink
    pf = tmp_path / "store.toml"
    u = unit_factory("--speedup", "5", param_file=pf)
    c = u.connect()
    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_K3", 1.5, REAL32)
    assert wait_param(c, "SANS_K3").param_value == 1.5
    assert "SANS_K3 = 1.5" in pf.read_text()
    # Reset: the value set goes, back to the default, and the file follows.
    ack = command(c, L.MAV_CMD_PREFLIGHT_STORAGE, 2)
    assert ack.result == L.MAV_RESULT_ACCEPTED
    c.mav.param_request_read_send(c.target_system, c.target_component, b"SANS_K3", -1)
    assert wait_param(c, "SANS_K3").param_value == 2.0
    assert "SANS_K3" not in pf.read_text()
    # Write, then edit the file by hand, then read it back in.
    assert command(c, L.MAV_CMD_PREFLIGHT_STORAGE, 1).result == L.MAV_RESULT_ACCEPTED
    pf.write_text(pf.read_text() + "SANS_K3 = 3.5\n")
    assert command(c, L.MAV_CMD_PREFLIGHT_STORAGE, 0).result == L.MAV_RESULT_ACCEPTED
    c.mav.param_request_read_send(c.target_system, c.target_component, b"SANS_K3", -1)
    assert wait_param(c, "SANS_K3").param_value == 3.5

    texts = []

    def collect(until, seconds=10.0):
        # Up to the first message after which `until()` holds; the wall clock only bounds the
        # wait (on a busy machine the answer comes late, it still has to come).
        deadline = time.time() + seconds
        while time.time() < deadline and not until():
            m = c.recv_match(type=["STATUSTEXT", "SANS_FILTER_STATUS"], blocking=True, timeout=0.3)
            if m is not None and m.get_type() == "STATUSTEXT":
                texts.append(m.text)
            elif m is not None:
                statuses.append(m)

    statuses = []
    assert command(c, L.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1).result == L.MAV_RESULT_ACCEPTED
    collect(lambda: any("filter restarted" in t for t in texts) and any(s.aligned == 0 for s in statuses))
    assert any("filter restarted" in t for t in texts), texts
    # A restarted filter calibrates again: not aligned for its first 20 s (4 s at 5x).
    assert any(s.aligned == 0 for s in statuses), [s.aligned for s in statuses]
    assert command(c, L.MAV_CMD_PREFLIGHT_CALIBRATION, 1).result == L.MAV_RESULT_ACCEPTED
    collect(lambda: any("gyro calibration" in t for t in texts))
    assert any("gyro calibration" in t for t in texts), texts
    assert command(c, L.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 1).result == L.MAV_RESULT_UNSUPPORTED
    # A rejected set is announced.
    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_K1", 99.0, REAL32)
    collect(lambda: any("SANS_K1" in t and "out of" in t for t in texts))
    assert any("SANS_K1" in t and "out of" in t for t in texts), texts


def test_component_information_and_a_tcp_link(unit_factory):
    from conftest import free_port

    port = free_port()
    u = unit_factory("--speedup", "5", "--link", f"tcpin:127.0.0.1:{port}")
    c = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255)
    assert c.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
    c.target_system, c.target_component = 1, 1
    L = mavutil.mavlink
    ack = command(c, L.MAV_CMD_REQUEST_MESSAGE, 396)
    assert ack.result == L.MAV_RESULT_ACCEPTED
    info = c.recv_match(type="COMPONENT_INFORMATION_BASIC", blocking=True, timeout=3)
    assert info.vendor_name == "SANS"
    assert u.proc.poll() is None


def test_mavlink1_frames_are_understood(unit_factory):
    import pymavlink.dialects.v10.common as v1

    u = unit_factory("--speedup", "5")
    c = u.connect()
    enc = v1.MAVLink(None, srcSystem=254, srcComponent=190)
    frame = enc.param_set_encode(c.target_system, c.target_component, b"SANS_K3", 1.25, REAL32).pack(enc)
    assert frame[0] == 0xFE  # a MAVLink 1 frame
    socket.socket(socket.AF_INET, socket.SOCK_DGRAM).sendto(frame, ("127.0.0.1", u.port))
    # An accepted set is announced on every link, so the MAVLink 2 client sees it too.
    m = wait_param(c, "SANS_K3")
    assert m is not None and abs(m.param_value - 1.25) < 1e-6


def test_a_rate_parameter_changes_its_stream(unit_factory):
    c = unit_factory("--speedup", "5").connect()
    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_SR_POS", 1.0, REAL32)
    assert wait_param(c, "SANS_SR_POS").param_value == 1.0
    c.mav.param_set_send(c.target_system, c.target_component, b"SANS_SR_CUR", 0.0, REAL32)
    assert wait_param(c, "SANS_SR_CUR").param_value == 0.0
    collect_unit_time(c, 0.5)  # what was scheduled before the sets
    # 4 s of the unit's clock: 1 Hz of GLOBAL_POSITION_INT, no current, ATTITUDE as before.
    frames = collect_unit_time(c, 4.0)
    assert lost_frames(frames) == 0, "frames lost on loopback: the counts would be low"
    rate, span_s = rates_unit_clock(frames)
    counts = {t: round(r * span_s) for t, r in rate.items()}
    assert span_s >= 4.0 and 0.75 <= rate.get("GLOBAL_POSITION_INT", 0) <= 1.25, (span_s, counts)
    assert not any(m.get_type() in ("SANS_CURRENT", "NAMED_VALUE_FLOAT") for m in frames), counts
    assert rate.get("ATTITUDE", 0) >= 7.5, counts


R_EARTH_M = 6378137.0


def wait_aligned_with_gps(c, timeout=10.0):
    """Until SANS_FILTER_STATUS says the calibration at rest is over and a fix was just fused."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        m = c.recv_match(type="SANS_FILTER_STATUS", blocking=True, timeout=0.5)
        if m is not None and m.aligned == 1 and m.sensors_live & 16:
            return m
    raise AssertionError("the filter did not align with GPS")


@pytest.mark.parametrize("kind", [0, 1], ids=["complementary", "kalman"])
def test_covariance_messages_carry_the_kalman_uncertainty_or_say_unknown(unit_factory, tmp_path, kind):
    L = mavutil.mavlink
    cfg = tmp_path / "filter.toml"
    cfg.write_text(f"[params]\nSANS_FILTER = {kind}\nSANS_SR_STAT = 5\n")
    # The AUV at the surface with 1 Hz fixes: aligned after 20 s of simulation (2 s here).
    c = unit_factory("--config", str(cfg), "--speedup", "10").connect()
    st = wait_aligned_with_gps(c)
    assert st.estimator == kind
    # 2 s of the unit's clock (20 s of simulation).
    frames = collect_unit_time(c, 2.0)
    last = {m.get_type(): m for m in frames}
    rate, span_s = rates_unit_clock(frames)
    # At SANS_SR_POS, 5 Hz of the unit's clock.
    assert span_s >= 2.0 and 4.0 <= rate.get("GLOBAL_POSITION_INT_COV", 0) <= 6.0, (span_s, rate)
    assert 4.0 <= rate.get("LOCAL_POSITION_NED_COV", 0) <= 6.0, rate
    g, lp, e, cur = (last[t] for t in ["GLOBAL_POSITION_INT_COV", "LOCAL_POSITION_NED_COV", "ESTIMATOR_STATUS", "SANS_CURRENT"])
    ratios = [e.vel_ratio, e.pos_horiz_ratio, e.pos_vert_ratio, e.mag_ratio, e.hagl_ratio, e.tas_ratio]
    print(f"\nSANS_FILTER={kind}: GLOBAL_POSITION_INT_COV diag {[round(g.covariance[i], 4) for i in (0, 7, 14, 21, 28, 35)]} "
          f"LOCAL_POSITION_NED_COV diag {[round(lp.covariance[i], 4) for i in (0, 9, 17, 24, 30, 35)]} "
          f"ESTIMATOR_STATUS accuracy {e.pos_horiz_accuracy:.3f} / {e.pos_vert_accuracy:.3f} m ratios {[round(r, 3) for r in ratios]} "
          f"SANS_CURRENT sigma {cur.current_n_sigma:.4f} {cur.current_e_sigma:.4f} quality {cur.quality}")
    # No NaN in ESTIMATOR_STATUS with either filter once there has been a fix.
    assert all(math.isfinite(v) for v in ratios + [e.pos_horiz_accuracy, e.pos_vert_accuracy]), e
    assert all(r >= 0 for r in ratios), e
    if kind == 1:
        assert g.estimator_type == lp.estimator_type == L.MAV_ESTIMATOR_TYPE_GPS_INS
        # 6x6 row-major of (lat, lon, alt, vx, vy, vz): finite, symmetric, positive variances.
        assert all(math.isfinite(v) for v in g.covariance), g.covariance
        assert all(g.covariance[i] > 0 for i in (0, 7, 14, 21, 28, 35)), g.covariance
        assert g.covariance[1] == g.covariance[6] and g.covariance[2] == g.covariance[12]
        # 9x9 upper triangle: x, y, z, vx, vy, vz variances at 0, 9, 17, 24, 30, 35.
        assert all(math.isfinite(lp.covariance[i]) and lp.covariance[i] > 0 for i in (0, 9, 17, 24, 30, 35)), lp.covariance
        # The same filter's north variance in both (m²), each within a factor 2 of the other
        # (they are up to 2 s of simulation apart, a fix between them).
        assert 0.5 < g.covariance[0] / lp.covariance[0] < 2.0
        # At the surface with fixes: metres, not tens of them; the depth sensor's decimetres.
        assert 0 < e.pos_horiz_accuracy < 10 and 0 < e.pos_vert_accuracy < 1, e
        # GPS, compass and water speed were tested against the filter.
        assert e.pos_horiz_ratio > 0 and e.mag_ratio > 0 and e.tas_ratio > 0 and e.vel_ratio == e.tas_ratio, e
        assert 0 < cur.current_n_sigma < 1 and 0 < cur.current_e_sigma < 1, cur
    else:
        # No covariance: unknown as each message defines it, NaN in the first element.
        assert g.estimator_type == lp.estimator_type == L.MAV_ESTIMATOR_TYPE_NAIVE
        assert math.isnan(g.covariance[0]) and math.isnan(lp.covariance[0])
        assert ratios == [0.0] * 6, e
        # The heuristic: 2 m at a fix, 3 cm more per second without one (a fix a second here).
        assert 2.0 <= e.pos_horiz_accuracy < 2.1 and abs(e.pos_vert_accuracy - 0.1) < 1e-6, e
        assert math.isnan(cur.current_n_sigma) and math.isnan(cur.current_e_sigma)


def carried_residual_m(a, b, speedup):
    """How far GLOBAL_POSITION_INT `b` is from `a` carried forward by their mean velocity over
    the simulated time between them, m."""
    dt_s = (b.time_boot_ms - a.time_boot_ms) * 1e-3 * speedup
    dn = math.radians((b.lat - a.lat) * 1e-7) * R_EARTH_M
    de = math.radians((b.lon - a.lon) * 1e-7) * R_EARTH_M * math.cos(math.radians(a.lat * 1e-7))
    vn, ve = (a.vx + b.vx) / 200.0, (a.vy + b.vy) / 200.0
    return math.hypot(dn - vn * dt_s, de - ve * dt_s)


def seq_gap(frames, i, j):
    """Whether any frame the unit sent between frames[i] and frames[j] is missing: every frame
    from the unit carries the next sequence number (mod 256), so a hole is a lost datagram (a
    starved receiver's socket buffer overflowing), and frames[j] then is not what followed."""
    return any((frames[k + 1].get_seq() - frames[k].get_seq()) % 256 != 1 for k in range(i, j))


def test_switching_the_filter_while_running_keeps_the_position(unit_factory, tmp_path):
    """SANS_FILTER 0 -> 1 at the surface, 1 -> 0 in the dive, by PARAM_SET.

    Judged by the unit's own clock (time_boot_ms; the simulation runs at `speedup` times it) and
    sequence numbers, never by when messages arrive. The two GLOBAL_POSITION_INT around a switch
    say something about it only if they are two ticks of the unit close together (at most 1 s of
    simulation apart, nothing lost between them) with no fix fused between them. A busy machine
    can starve the unit at the switch (seen: 179 ms of its clock, a fix between the two); such a
    pair is not judged, the filter is switched back and the switch made again, up to
    ATTEMPTS times. A switch that steps the position fails at every attempt; a unit that never
    ticks promptly around a switch fails as "no pair to judge"."""
    L = mavutil.mavlink
    speedup = 10
    ATTEMPTS = 5
    cfg = tmp_path / "fast.toml"
    # GLOBAL_POSITION_INT at 50 Hz of the unit's clock: 0.2 s of simulation between two, 0.3 m
    # at 1.5 m/s, so that a step of the position at the switch stands out from the motion.
    cfg.write_text("[params]\nSANS_SR_POS = 50\nSANS_SR_STAT = 50\n")
    c = unit_factory("--config", str(cfg), "--speedup", str(speedup)).connect()

    def sim_s(m):
        return m.time_boot_ms * 1e-3 * speedup

    # At the surface, after the alignment (sim 20 s), 0.2 to 0.5 s of simulation after a fix:
    # a fix steps the position by up to 1.8 m (measured), and the next one, 1 s later, must not
    # fall between the two messages compared. In the first dive (sim 92 s to 229 s), from sim
    # 110 s: nothing steps it.
    phases = [
        (1.0, lambda st: 40.0 <= sim_s(st) < 88.0 and 0.2 <= st.time_since_gps <= 0.5),
        (0.0, lambda st: 110.0 <= sim_s(st) < 220.0 and st.time_since_gps > 10.0),
    ]
    want = {1.0: L.MAV_ESTIMATOR_TYPE_GPS_INS, 0.0: L.MAV_ESTIMATOR_TYPE_NAIVE}
    frames = []  # every frame from the unit, in arrival order
    gpi = []  # indices in frames of the GLOBAL_POSITION_INT
    value = 0.0  # the filter in use
    phase = 0
    pending = None  # (value, index in frames when its PARAM_SET went)
    judged, skipped, straddling = [], [], set()

    def evaluate(value, at):
        """The switch to `value` sent at frames[at], once its pair and their statuses are in:
        None while waiting, else (True, the pair's residual) or (False, why it says nothing)."""
        echo = next((i for i in range(at, len(frames)) if frames[i].get_type() == "PARAM_VALUE"
                     and frames[i].param_id == "SANS_FILTER"), None)
        if echo is None:
            return None
        after = next((i for i in gpi if i > echo), None)
        # The tick's GLOBAL_POSITION_INT_COV and SANS_FILTER_STATUS follow its GLOBAL_POSITION_INT.
        cov = after is not None and next((i for i in range(after, len(frames))
                                          if frames[i].get_type() == "GLOBAL_POSITION_INT_COV"), None)
        st = after is not None and next((i for i in range(after, len(frames))
                                         if frames[i].get_type() == "SANS_FILTER_STATUS"), None)
        if not cov or not st:
            return None
        assert frames[echo].param_value == value and frames[echo].param_type == REAL32
        status = next(frames[i] for i in range(echo, len(frames)) if frames[i].get_type() == "SANS_FILTER_STATUS")
        assert status.estimator == int(value), "SANS_FILTER_STATUS.estimator does not follow"
        # The accepted set is answered before the next tick, so these two straddle the switch.
        before = max(i for i in gpi if i < echo)
        straddling.add(before)
        a, b = frames[before], frames[after]
        dt_ms = b.time_boot_ms - a.time_boot_ms
        if seq_gap(frames, before, st):
            return False, "frames lost between them"
        if not 0 < dt_ms <= 100:
            return False, f"{dt_ms} ms of the unit's clock between them"
        # A fix fused after `a` would make time_since_gps at `b`'s tick (or the status after it)
        # shorter than the simulated time since `a`.
        if frames[st].time_since_gps < sim_s(frames[st]) - sim_s(a):
            return False, "a fix between them"
        kind = lambda i: next(frames[j].estimator_type for j in range(i, len(frames))
                              if frames[j].get_type() == "GLOBAL_POSITION_INT_COV")
        assert (kind(before), kind(after)) == (want[1.0 - value], want[value])
        return True, carried_residual_m(a, b, speedup)

    # A generous bound so that the test cannot hang; the unit's clock says when to switch.
    deadline = time.time() + 60.0
    while time.time() < deadline and not (phase == len(phases) and sim_s(frames[gpi[-1]]) >= 130.0):
        m = c.recv_match(blocking=True, timeout=0.2)
        if m is None or m.get_type() == "BAD_DATA" or (m.get_srcSystem(), m.get_srcComponent()) != (
            c.target_system, c.target_component):
            continue
        frames.append(m)
        t = m.get_type()
        if t == "GLOBAL_POSITION_INT":
            gpi.append(len(frames) - 1)
        if pending is not None:
            verdict = evaluate(*pending)
            if verdict is not None:
                ok, what = verdict
                # Only the phase's own switch is judged; a switch back (after a pair not
                # judged) is only checked to be answered and followed.
                if ok and pending[0] == phases[phase][0]:
                    judged.append((pending[0], what))
                    phase += 1
                elif not ok:
                    skipped.append((pending[0], what))
                pending = None
        elif phase < len(phases) and t == "SANS_FILTER_STATUS" and phases[phase][1](m):
            tries = sum(1 for v, _ in judged + skipped if v == phases[phase][0])
            assert tries < ATTEMPTS, f"no pair around a switch to SANS_FILTER {phases[phase][0]:.0f} to judge: {skipped}"
            # Toward the phase's filter; back to the other one after a switch not judged.
            value = 1.0 - value
            c.mav.param_set_send(c.target_system, c.target_component, b"SANS_FILTER", value, REAL32)
            pending = (value, len(frames))
    assert phase == len(phases), f"switches made in {phase} of {len(phases)} phases; not judged: {skipped}"
    # Every other pair of GLOBAL_POSITION_INT in a row, for scale (the steps at the fixes).
    others = sorted(carried_residual_m(frames[i], frames[j], speedup) for i, j in zip(gpi, gpi[1:])
                    if i not in straddling and not seq_gap(frames, i, j)
                    and 0 < frames[j].time_boot_ms - frames[i].time_boot_ms <= 100)
    residuals = [r for _, r in judged]
    print(f"\nswitches judged (to SANS_FILTER, m beyond the motion): {[(int(v), round(r, 3)) for v, r in judged]}; "
          f"not judged: {skipped}; other pairs: median {others[len(others) // 2]:.3f} m, max {others[-1]:.3f} m of {len(others)}")
    assert len(others) > 300
    assert all(r < 1.0 for r in residuals), judged
