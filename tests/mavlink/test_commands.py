"""Every command addressed to the unit is answered, whatever its id; frames the dialect cannot
decode are dropped whole, counted, and said (STATUSTEXT, SYS_STATUS errors_comm, the stop line)."""

import re
import time

from conftest import mavutil

ML = mavutil.mavlink

# MAV_CMD_DO_SEND_BANNER (ArduPilot's dialect; MAVProxy sends it at every connect), a
# user-range id, and an id no dialect names.
UNKNOWN_IDS = (42428, 31999, 65000)


def acks_for(c, command, timeout=3.0):
    """The COMMAND_ACKs for `command` that arrive within `timeout` (wall clock: a bound on the
    wait, not a judgement)."""
    got = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if m is not None and m.command == command:
            got.append(m)
            break
    return got


def test_commands_the_dialect_lacks_are_acked_unsupported(unit_factory):
    u = unit_factory("--speedup", "5")
    c = u.connect()
    for target_component in (c.target_component, 0):
        for cmd in UNKNOWN_IDS:
            c.mav.command_long_send(c.target_system, target_component, cmd, 0, 1, 2, 3, 4, 5, 6, 7)
            acks = acks_for(c, cmd)
            assert len(acks) == 1, f"no COMMAND_ACK for COMMAND_LONG {cmd} to component {target_component}"
            assert acks[0].result == ML.MAV_RESULT_UNSUPPORTED
            assert (acks[0].target_system, acks[0].target_component) == (255, 190)
            # frame 200 is no MAV_FRAME either: the command must still be answered.
            c.mav.command_int_send(c.target_system, target_component, 200, cmd, 0, 0, 1, 2, 3, 4, 5, 6, 7.0)
            acks = acks_for(c, cmd)
            assert len(acks) == 1, f"no COMMAND_ACK for COMMAND_INT {cmd} to component {target_component}"
            assert acks[0].result == ML.MAV_RESULT_UNSUPPORTED
    # A known command we do not implement, and one we do, as before.
    c.mav.command_long_send(c.target_system, c.target_component, ML.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, 0, 0)
    assert acks_for(c, ML.MAV_CMD_NAV_WAYPOINT)[0].result == ML.MAV_RESULT_UNSUPPORTED
    c.mav.command_long_send(c.target_system, c.target_component, ML.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    assert acks_for(c, ML.MAV_CMD_REQUEST_MESSAGE)[0].result == ML.MAV_RESULT_ACCEPTED
    # Another system's commands are not ours to answer.
    c.mav.command_long_send(c.target_system + 1, 0, 42428, 0, 0, 0, 0, 0, 0, 0, 0)
    assert acks_for(c, 42428, timeout=1.0) == []


def test_a_frame_with_an_enum_value_the_dialect_lacks_is_counted_and_said(unit_factory):
    u = unit_factory("--speedup", "5")
    c = u.connect()
    # MAV_TYPE 250 and MAV_AUTOPILOT 200 are in no dialect: the frame's checksum is right, its
    # fields cannot be represented.
    for _ in range(3):
        c.mav.heartbeat_send(250, 200, 0, 0, 0)
    texts, errors_comm = [], 0
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and not (texts and errors_comm >= 3):
        m = c.recv_match(type=["STATUSTEXT", "SYS_STATUS"], blocking=True, timeout=0.2)
        if m is None:
            continue
        if m.get_type() == "STATUSTEXT" and m.text.startswith("dropped"):
            texts.append(m.text)
        if m.get_type() == "SYS_STATUS":
            errors_comm = m.errors_comm
    assert texts and texts[0].startswith("dropped HEARTBEAT from 255/190: MavType 250"), texts
    assert errors_comm == 3
    # Frames after it are still used: the unit answers a parameter read.
    c.mav.param_request_read_send(c.target_system, c.target_component, b"SANS_K1", -1)
    assert c.recv_match(type="PARAM_VALUE", blocking=True, timeout=3) is not None
    err = u.stop()
    m = re.search(r"received frames dropped: (\d+) undecodable", err)
    assert m and int(m.group(1)) == 3, err
    assert "newest: HEARTBEAT from 255/190: MavType 250 unknown" in err
