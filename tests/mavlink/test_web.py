"""The unit's web page in a real browser (headless Chromium from Debian, driven by Selenium),
against `sans run --sim auv-survey --speedup 10`: what a person would check. Progress is judged
by the unit's own clock as the page shows it; wall-clock timeouts only bound the waits."""

import hashlib
import json
import os
import shutil
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from conftest import BIN, wait_param

pytest.importorskip("selenium")
if not (shutil.which("chromium") and shutil.which("chromedriver")):
    pytest.skip("needs the Debian packages chromium and chromium-driver (tools/test-all.sh installs them)", allow_module_level=True)

from browser import chromium, free_tcp_port, open_page, set_param, text, unit_time_s, wait_for, wait_unit_time  # noqa: E402

SIM = ("--sim", "auv-survey", "--speedup", "10")
KEY = bytes(range(32))


@pytest.fixture
def browser():
    d = chromium()
    yield d
    d.quit()


def web_unit(unit_factory, *args, **kw):
    port = free_tcp_port()
    u = unit_factory(*SIM, "--http", f"127.0.0.1:{port}", *args, **kw)
    u.url = f"http://127.0.0.1:{port}/"
    return u


def read_param(c, name):
    c.mav.param_request_read_send(c.target_system, c.target_component, name.encode(), -1)
    m = wait_param(c, name)
    assert m is not None, f"no PARAM_VALUE for {name}"
    return m.param_value


def shot(driver, tmp_path, name):
    path = tmp_path / f"{name}.png"
    driver.save_screenshot(str(path))
    assert path.stat().st_size > 10_000, "an empty screenshot"
    # For the README's picture: SANS_WEB_SCREENSHOT=docs/web-page.png pytest ... writes it there.
    if os.environ.get("SANS_WEB_SCREENSHOT") and name == "live":
        shutil.copy(path, Path(os.environ["SANS_WEB_SCREENSHOT"]))
    return path


def test_the_track_grows_and_attitude_and_current_update(tmp_path, unit_factory, browser):
    u = web_unit(unit_factory)
    open_page(browser, u.url)
    # auv-survey's own timeline (src/sim/scenarios.rs): at rest to 30 s, the first leg north at
    # the surface to 90 s, the dive to 210 s (nose down, then level at 5 m), the ascent to 235 s,
    # the turn east. The page is watched from 80 s to 250 s of the unit's time, so what must
    # change does so whenever the page was opened: a snapshot at two wall-clock instants could
    # fall on the same heading and pitch.
    keys = ("roll", "pitch", "heading", "current_text", "n_m")
    wait_unit_time(browser, 80, timeout_s=60)
    points0 = int(browser.find_element("id", "track").get_attribute("data-points"))
    seen = {k: set() for k in keys}
    headings = []
    deadline = time.monotonic() + 240  # only bounds the wait: the test judges the unit's time
    while unit_time_s(browser) < 250:
        for k in keys:
            seen[k].add(text(browser, k))
        try:
            headings.append(float(text(browser, "heading").rstrip("°").split()[0]))
        except ValueError:
            pass
        assert time.monotonic() < deadline, "the unit's clock on the page stopped before 250 s"
        time.sleep(0.2)
    track = browser.find_element("id", "track")
    points1 = int(track.get_attribute("data-points"))
    fixes1 = int(track.get_attribute("data-fixes"))
    # Published every 0.2 s of wall clock = 2 s of the unit's at 10x: about 85 points in 170 s.
    assert points1 >= points0 + 40, (points0, points1)
    assert fixes1 > 0
    for k in keys:
        assert len(seen[k]) >= 2, f"{k} did not change from 80 s to 250 s: {seen[k]!r}"
    # North on the dive, then the turn east at the end of the window.
    assert any(h <= 20 or h >= 340 for h in headings), headings[:10]
    assert any(60 <= h <= 120 for h in headings), headings[-10:]
    assert text(browser, "filter") in ("complementary", "kalman")
    assert text(browser, "aligned") == "aligned"
    assert "m/s towards" in text(browser, "current_text")
    # Sensor health: every simulated sensor live, with a rate on the unit's clock.
    imu = wait_for(browser, lambda d: d.find_element("id", "sensor-imu").text.split(), 10, "no IMU line")
    assert imu[1] == "✔" and 90 <= float(imu[2]) <= 110, imu
    shot(browser, tmp_path, "live")


def test_a_parameter_set_in_the_page_reaches_the_filter_and_survives_a_restart(tmp_path, unit_factory, browser):
    u = web_unit(unit_factory)
    c = u.connect()
    open_page(browser, u.url)
    assert text(browser, "filter") == "complementary"
    assert "saved" in set_param(browser, "SANS_FILTER", 1)
    # The filter in use changes (the page shows the filter's own state, not the registry) and
    # the Kalman filter's 1σ appears.
    wait_for(browser, lambda d: text(d, "filter") == "kalman", 10, "the filter never switched")
    wait_for(browser, lambda d: text(d, "pos_sd_m")[0].isdigit(), 10, "no 1σ with the Kalman filter")
    # A ground station sees the value over MAVLink.
    assert read_param(c, "SANS_FILTER") == 1.0
    assert "SANS_FILTER = 1" in u.param_file.read_text()
    shot(browser, tmp_path, "kalman")
    u.stop()
    u2 = web_unit(unit_factory, param_file=u.param_file)
    c2 = u2.connect()
    assert read_param(c2, "SANS_FILTER") == 1.0
    open_page(browser, u2.url)
    wait_for(browser, lambda d: text(d, "filter") == "kalman" and text(d, "v-SANS_FILTER") == "1", 10, "not kalman after the restart")


def test_a_bad_value_shows_the_same_error_as_param_set_and_changes_nothing(tmp_path, unit_factory, browser):
    u = web_unit(unit_factory)
    c = u.connect()
    before = read_param(c, "SANS_K1")
    open_page(browser, u.url)
    msg = set_param(browser, "SANS_K1", 99)
    # The registry's range, named, in the words a PARAM_SET refusal uses (STATUSTEXT).
    assert msg == "SANS_K1 99 out of [0, 10]", msg
    wait_for(browser, lambda d: "err" in d.find_element("id", "msg-SANS_K1").get_attribute("class"), 10,
             "the error is not marked as one")
    seen = []
    deadline = time.time() + 5
    while time.time() < deadline and msg not in seen:
        m = c.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if m is not None:
            seen.append(m.text)
    assert msg in seen, seen
    assert read_param(c, "SANS_K1") == before
    assert not u.param_file.exists() or "SANS_K1" not in u.param_file.read_text()
    # Text that is no number: the registry's own refusal, as for a PARAM_SET's NaN.
    assert set_param(browser, "SANS_K1", "abc") == "SANS_K1: not a finite number"
    assert read_param(c, "SANS_K1") == before
    # A name the registry lacks (the page has no field for it; a script might send one).
    req = urllib.request.Request(u.url + "api/param", data=json.dumps({"name": "SANS_NOPE", "value": 1}).encode(), headers={"Content-Type": "application/json"})
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=10)
    assert e.value.code == 422
    assert json.load(e.value)["error"] == "PARAM_SET: unknown parameter SANS_NOPE"
    shot(browser, tmp_path, "bad-value")


def test_with_signing_a_write_needs_the_token_derived_from_the_key(tmp_path, unit_factory, browser):
    cfg = tmp_path / "signed.toml"
    cfg.write_text(f'[signing]\nkey = "{KEY.hex()}"\n')
    u = web_unit(unit_factory, "--config", str(cfg))
    c = u.connect()
    c.setup_signing(KEY, sign_outgoing=True, link_id=0)
    before = read_param(c, "SANS_K1")
    open_page(browser, u.url)
    assert browser.find_element("id", "tokenrow").is_displayed()
    msg = set_param(browser, "SANS_K1", 0.5)
    assert msg.startswith("refused: MAVLink signing is on"), msg
    assert read_param(c, "SANS_K1") == before
    wrong = set_param(browser, "SANS_K1", 0.5, token="00" * 32)
    assert wrong.startswith("refused"), wrong
    shot(browser, tmp_path, "refused")
    # The documented derivation: SHA-256 of "sans-http-token:" and the key's bytes.
    token = hashlib.sha256(b"sans-http-token:" + KEY).hexdigest()
    printed = subprocess.run([str(BIN), "run", "--config", str(cfg), "--print-http-token"], capture_output=True, text=True, check=True)
    assert printed.stdout.strip() == token
    ok = set_param(browser, "SANS_K1", 0.5, token=token)
    assert ok.startswith("set to 0.5"), ok
    assert abs(read_param(c, "SANS_K1") - 0.5) < 1e-6


def test_the_recording_in_progress_and_the_output_csv_download_from_the_page(tmp_path, unit_factory, browser):
    import contextlib

    from test_inputs import NmeaFeeder, UdpOut, free_port, write_config

    port = free_port()
    rec, out_csv = tmp_path / "run.rec", tmp_path / "out.csv"
    cfg = write_config(tmp_path, [dict(name="gps", url=f"udpin:127.0.0.1:{port}", format="nmea")])
    http = free_tcp_port()
    u = unit_factory("--config", str(cfg), "--record", str(rec), "--out", str(out_csv), "--http", f"127.0.0.1:{http}")
    with contextlib.ExitStack() as stack:
        out = UdpOut(port)
        stack.callback(out.close)
        feeder = NmeaFeeder(out.write).start()
        stack.callback(feeder.stop)
        open_page(browser, f"http://127.0.0.1:{http}/")
        # The input live on the page, with counts, before anything is fetched.
        wait_for(browser, lambda d: "gps" in text(d, "inputs") and int(text(d, "inputs").split("\n")[1].split()[3]) > 20, 20, "the input's counts never showed")
        # Read through wait_for: the page redraws its panels, and an element found just before
        # a redraw is stale when it is read.
        rec_href = wait_for(browser, lambda d: d.find_element("id", "dl-recording").get_attribute("href"), 10,
                            "no recording link")
        csv_href = wait_for(browser, lambda d: d.find_element("id", "dl-out").get_attribute("href"), 10,
                            "no CSV link")
        recording = urllib.request.urlopen(rec_href, timeout=10).read().decode()
        rows = urllib.request.urlopen(csv_href, timeout=10).read().decode()
        # While the unit runs: what it has received so far (flushed while the page is served).
        assert u.proc.poll() is None
        # The recording holds the input's bytes in hex: the sentences sent are in it.
        assert recording.startswith("SANS-RECORD 1\n") and "GGA,".encode().hex() in recording, recording[:300]
        lines = rows.splitlines()
        assert lines[0].startswith("t_s,") and len(lines) > 5, rows[:300]
    shot(browser, tmp_path, "real-inputs")
