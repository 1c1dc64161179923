"""MAVLink 2 signing against a real `sans run`: with a [signing] key, only correctly signed
PARAM_SET is applied, the unit's telemetry is signed with the key, and a frame recorded before
a restart cannot be replayed after it. Without a key nothing changes."""

import time

from conftest import mavutil, wait_param

REAL32 = mavutil.mavlink.MAV_PARAM_TYPE_REAL32
KEY = bytes(range(32))
WRONG = bytes(32)


def signed_config(tmp_path, key=KEY):
    cfg = tmp_path / "signed.toml"
    cfg.write_text(f'[signing]\nkey = "{key.hex()}"\n')
    return cfg


def connect_signed(u, key=KEY, link_id=0):
    c = u.connect()
    c.setup_signing(key, sign_outgoing=True, link_id=link_id)
    return c


def read_k1(c):
    c.mav.param_request_read_send(c.target_system, c.target_component, b"SANS_K1", -1)
    m = wait_param(c, "SANS_K1")
    assert m is not None, "no PARAM_VALUE for SANS_K1"
    return m.param_value


def param_set(c, value, name=b"SANS_K1"):
    c.mav.param_set_send(c.target_system, c.target_component, name, value, REAL32)


def texts(c, until, seconds=10.0):
    """The STATUSTEXTs up to the first after which `until(seen)` holds; `seconds` of the wall
    clock only bound the wait (a busy machine delays them, it does not judge the unit)."""
    seen = []
    deadline = time.time() + seconds
    while time.time() < deadline and not until(seen):
        m = c.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if m is not None:
            seen.append(m.text)
    return seen


def test_a_signed_param_set_is_applied_and_echoed(tmp_path, unit_factory):
    u = unit_factory("--config", str(signed_config(tmp_path)))
    c = connect_signed(u)
    param_set(c, 0.25)
    m = wait_param(c, "SANS_K1")
    assert m is not None and abs(m.param_value - 0.25) < 1e-6
    assert m._signed, "the echo is signed"


def test_unsigned_and_wrongly_signed_param_sets_are_refused(tmp_path, unit_factory):
    u = unit_factory("--config", str(signed_config(tmp_path)))
    good = connect_signed(u)
    before = read_k1(good)
    plain = u.connect(source_system=250)
    param_set(plain, 0.25)
    bad = u.connect(source_system=251)
    bad.setup_signing(WRONG, sign_outgoing=True, link_id=0)
    param_set(bad, 0.3)
    seen = texts(good, lambda seen: any("unsigned" in t for t in seen) and any("wrong signature" in t for t in seen))
    assert abs(read_k1(good) - before) < 1e-6, "a refused PARAM_SET changed the value"
    assert any("unsigned" in t for t in seen), seen
    assert any("wrong signature" in t for t in seen), seen
    # An unsigned command is refused as well: no COMMAND_ACK comes back.
    plain.mav.command_long_send(
        plain.target_system, plain.target_component, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0
    )
    assert plain.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0) is None
    err = u.stop()
    assert "frames refused by signing 3" in err, err


def test_telemetry_is_signed_with_the_key(tmp_path, unit_factory):
    u = unit_factory("--config", str(signed_config(tmp_path)))
    c = connect_signed(u)
    # With a key set, pymavlink passes only frames whose signature verifies with it.
    got = [c.recv_match(type="ATTITUDE", blocking=True, timeout=2.0) for _ in range(5)]
    assert all(m is not None and m._signed for m in got), got
    assert all(m._link_id == 0 for m in got), "link id: the unit's first link"
    # The signature's timestamp: 10 us units since 2015-01-01, increasing, near the clock.
    stamps = [int.from_bytes(m.get_msgbuf()[-12:-6], "little") for m in got]
    assert stamps == sorted(set(stamps)), stamps
    now = int((time.time() - 1420070400) * 1e5)
    assert abs(stamps[-1] - now) < 5 * 100_000, (stamps[-1], now)


def test_a_frame_replayed_after_a_restart_is_refused(tmp_path, unit_factory):
    cfg = signed_config(tmp_path)
    u = unit_factory("--config", str(cfg))
    c = connect_signed(u)
    recorded = c.mav.param_set_encode(c.target_system, c.target_component, b"SANS_K1", 0.3, REAL32).pack(c.mav)
    c.write(recorded)
    assert abs(wait_param(c, "SANS_K1").param_value - 0.3) < 1e-6
    param_set(c, 0.25)  # a later signed frame: the saved value is 0.25
    assert abs(wait_param(c, "SANS_K1").param_value - 0.25) < 1e-6
    err = u.stop()
    assert u.proc.returncode == 0, err
    assert (tmp_path / "params.toml.signing").exists()

    u2 = unit_factory("--config", str(cfg), param_file=u.param_file)
    c2 = connect_signed(u2)
    # The old frame, byte for byte, before anything else signed on its stream: only the saved
    # timestamps can tell it is old (it is less than a minute old).
    c2.write(recorded)
    seen = texts(c2, lambda seen: any("replayed" in t for t in seen))
    assert abs(read_k1(c2) - 0.25) < 1e-6, "the replayed PARAM_SET was applied"
    assert any("replayed" in t for t in seen), seen


def test_without_a_key_unsigned_param_set_works_as_before(tmp_path, unit_factory):
    u = unit_factory()
    c = u.connect()
    param_set(c, 0.25)
    m = wait_param(c, "SANS_K1")
    assert m is not None and abs(m.param_value - 0.25) < 1e-6
    assert not m._signed
    assert not (tmp_path / "params.toml.signing").exists()
