"""Faults around a running `sans run` (issue 8, item 2): the wall clock jumping back an hour
under a signed link, a UDP peer that disappears, a ground station that goes away and comes
back. The faults inside the filter are in tests/all/faults.rs."""

import time
from pathlib import Path

from conftest import free_port, mavutil, wait_param
from test_signing import KEY, param_set, signed_config

LIBFAKETIME = Path("/usr/lib/x86_64-linux-gnu/faketime/libfaketimeMT.so.1")


def sign_ts(m) -> int:
    """The signing timestamp of a received signed frame (10 us units since 2015)."""
    return int.from_bytes(m.get_msgbuf()[-12:-6], "little")


def attitudes(c, seconds, timeout=None):
    """(arrival, ATTITUDE) over `seconds` of the unit's own clock (their time_boot_ms), or until
    a wall-clock `timeout` (3 times `seconds` plus 5 s unless given; a unit that sends nothing,
    or whose frames are all refused, is waited for that long only). The connection keeps asking
    to be answered."""
    out, hb = [], 0.0
    deadline = time.monotonic() + (timeout if timeout is not None else 3 * seconds + 5)
    while time.monotonic() < deadline:
        if time.monotonic() - hb > 0.5:
            c.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = time.monotonic()
        m = c.recv_match(type="ATTITUDE", blocking=True, timeout=0.2)
        if m is not None:
            out.append((time.monotonic(), m))
            if m.time_boot_ms - out[0][1].time_boot_ms >= seconds * 1000:
                break
    return out


def test_the_wall_clock_jumping_back_an_hour_under_signing(tmp_path, unit_factory):
    """An NTP step or an RTC set back by an hour while the unit runs with a signing key, and a
    restart while the clock is still back: the filter's clock (monotonic) does not notice, and
    every signed frame keeps a newer timestamp than the last, so a pymavlink ground station that
    rejects old timestamps keeps taking them, and signed PARAM_SETs still apply."""
    assert LIBFAKETIME.exists(), "libfaketime missing: tools/test-all.sh installs the faketime package"
    clock = tmp_path / "faketime"
    clock.write_text("+0\n")
    env = {
        "LD_PRELOAD": str(LIBFAKETIME),
        "FAKETIME_TIMESTAMP_FILE": str(clock),
        "FAKETIME_NO_CACHE": "1",
        # Only the wall clock jumps: a monotonic clock never goes back.
        "FAKETIME_DONT_FAKE_MONOTONIC": "1",
    }
    cfg = signed_config(tmp_path)
    u = unit_factory("--config", str(cfg), env=env)
    c = u.connect()
    c.setup_signing(KEY, sign_outgoing=True, link_id=0)
    # Counts over seconds of the unit's own clock: 10 Hz of ATTITUDE.
    before = attitudes(c, 2.0)
    assert len(before) >= 15 and all(m._signed for _, m in before)

    clock.write_text("-3600\n")
    after = attitudes(c, 3.0)
    # pymavlink drops a signed frame whose timestamp is not newer than its stream's last: at
    # the unit's 10 Hz, an hour-old timestamp would have stopped them all (nothing then comes,
    # and the count is 0 when the wait gives up). It counts each frame it drops.
    assert len(after) >= 25, f"{len(after)} ATTITUDE in 3 s of the unit's clock after the clock went back an hour"
    assert c.mav.signing.badsig_count == 0, f"{c.mav.signing.badsig_count} signed frames refused by pymavlink"
    ts = [sign_ts(m) for _, m in before + after]
    assert all(b > a for a, b in zip(ts, ts[1:])), "a signing timestamp went back"
    boot = [m.time_boot_ms for _, m in before + after]
    gaps_ms = [b - a for a, b in zip(boot, boot[1:])]
    # time_boot_ms on a clock that followed the wall clock back would go back by 3 600 000 ms
    # (or forward as much); a busy machine delays a tick by some hundred ms at most.
    assert min(gaps_ms) > 0 and max(gaps_ms) < 2000, f"the unit's own clock stumbled: {min(gaps_ms)}..{max(gaps_ms)} ms"
    param_set(c, 0.25)
    m = wait_param(c, "SANS_K1")
    assert m is not None and abs(m.param_value - 0.25) < 1e-6, "a signed PARAM_SET after the jump was not applied"
    err = u.stop()
    assert u.proc.returncode == 0, err
    saved = [ln for ln in (tmp_path / "params.toml.signing").read_text().splitlines() if ln.startswith("tx ")]
    assert saved and int(saved[0].split()[1]) >= ts[-1], (saved, ts[-1])

    # Restarted with the clock still an hour back: the saved timestamp, not the clock, leads.
    u2 = unit_factory("--config", str(cfg), param_file=u.param_file, port=u.port, env=env)
    again = attitudes(c, 3.0)
    assert len(again) >= 15, f"{len(again)} ATTITUDE accepted from the restarted unit"
    assert c.mav.signing.badsig_count == 0, f"{c.mav.signing.badsig_count} signed frames of the restarted unit refused"
    assert sign_ts(again[0][1]) > ts[-1]
    assert abs(wait_param_read(c, "SANS_K1") - 0.25) < 1e-6
    assert u2.proc.poll() is None


def wait_param_read(c, name):
    c.mav.param_request_read_send(c.target_system, c.target_component, name.encode(), -1)
    m = wait_param(c, name)
    assert m is not None, f"no PARAM_VALUE for {name}"
    return m.param_value


def rate_hz(msgs):
    """Messages per second of the unit's time (time_boot_ms) over `msgs`."""
    span_s = (msgs[-1][1].time_boot_ms - msgs[0][1].time_boot_ms) / 1000.0
    return (len(msgs) - 1) / span_s


def test_a_udpin_peer_that_disappears_leaves_the_others_served(unit_factory):
    """A ground station and an autopilot on the unit's udpin link; the ground station's
    socket closes without a word. The autopilot keeps its telemetry rate and its parameter
    service, and a new ground station is answered at once."""
    u = unit_factory()
    ap = u.connect(source_system=1)
    gcs = u.connect(source_system=255)
    both = attitudes(ap, 2.0)
    assert attitudes(gcs, 0.5), "the ground station got no ATTITUDE"
    gcs.close()
    alone = attitudes(ap, 3.0)
    # Rates by the unit's own time stamps (datagrams queued before the count began would
    # inflate a count by arrival).
    rate_both, rate_alone = rate_hz(both), rate_hz(alone)
    assert rate_both >= 8 and rate_alone >= 0.9 * rate_both, (rate_both, rate_alone)
    gaps_ms = [b.time_boot_ms - a.time_boot_ms for (_, a), (_, b) in zip(alone, alone[1:])]
    assert max(gaps_ms) < 300, f"the autopilot's ATTITUDE stalled {max(gaps_ms)} ms after the ground station left"
    param_set(ap, 0.2)
    m = wait_param(ap, "SANS_K1")
    assert m is not None and abs(m.param_value - 0.2) < 1e-6
    # A new ground station is answered at once: its first datagram is enough (the wait for the
    # answer is only bounded, not timed).
    new = mavutil.mavlink_connection(f"udpout:127.0.0.1:{u.port}", source_system=254, source_component=190)
    new.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert new.recv_match(type="ATTITUDE", blocking=True, timeout=10) is not None, (
        "a new ground station's HEARTBEAT went unanswered")
    assert u.proc.poll() is None


def test_a_ground_station_that_goes_away_and_comes_back_on_udpout(unit_factory):
    """The unit sends to a fixed address (udpout, QGroundControl's 14550 style) where nobody
    listens at first, then a ground station comes, goes (its port closed: the kernel answers
    with ICMP port unreachable) and comes back on the same port: each time it listens the unit
    sends to it within 2 s of the unit's own clock, HEARTBEATs among it, and never stops."""
    port = free_port()
    u = unit_factory(link=f"udpout:127.0.0.1:{port}")
    time.sleep(2.0)  # nobody there
    for visit in range(2):
        assert u.proc.poll() is None, "the unit stopped while nobody listened"
        gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
        t_bind = time.monotonic()
        # How soon the unit sends to the port once it is open, on the unit's own clock: the
        # first ATTITUDE's time_boot_ms against the unit's time at the bind. Datagrams sent
        # before the bind are dropped by the kernel, so that one was sent after it; a unit that
        # backed off after the port refused its datagrams sends it late. The unit's time at the
        # bind: monotonic time less its boot, the boot estimated from the promptest of many
        # ATTITUDE (arrival less time_boot_ms), so a test late to read them does not count.
        first = gcs.recv_match(type="ATTITUDE", blocking=True, timeout=10.0)
        assert first is not None, f"visit {visit}: no ATTITUDE in 10 s"
        boots = [time.monotonic() - first.time_boot_ms / 1000]
        hb = None
        while len(boots) < 20:
            m = gcs.recv_match(type=["ATTITUDE", "HEARTBEAT"], blocking=True, timeout=5.0)
            assert m is not None, f"visit {visit}: telemetry stopped"
            if m.get_type() == "ATTITUDE":
                boots.append(time.monotonic() - m.time_boot_ms / 1000)
            else:
                hb = m
        hb = hb or gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0)
        assert hb is not None, f"visit {visit}: no HEARTBEAT"
        late_s = first.time_boot_ms / 1000 - (t_bind - min(boots))
        assert late_s < 2.0, f"visit {visit}: the first ATTITUDE sent {late_s:.2f} s of the unit's clock after the port opened"
        print(f"udpout visit {visit}: first ATTITUDE sent {late_s:.3f} s of the unit's clock after the port opened")
        gcs.target_system, gcs.target_component = hb.get_srcSystem(), hb.get_srcComponent()
        param_set(gcs, 0.3 + 0.1 * visit)
        m = wait_param(gcs, "SANS_K1")
        assert m is not None and abs(m.param_value - (0.3 + 0.1 * visit)) < 1e-6
        gcs.close()
        # Gone: a few seconds of datagrams to a closed port.
        time.sleep(3.0)
    assert u.proc.poll() is None
    err = u.stop()
    assert u.proc.returncode == 0, err
    assert "frames dropped on full link queues 0" in err, err
