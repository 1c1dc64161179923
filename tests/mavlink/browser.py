"""A headless Chromium (the Debian packages `chromium` and `chromium-driver`) driven by Selenium,
for the web page's tests, and a helper to wait on what the page shows."""

import shutil
import socket
import time

from selenium import webdriver
from selenium.webdriver.chrome.options import Options
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By

CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def chromium(width=1400, height=1100) -> webdriver.Chrome:
    opts = Options()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", f"--window-size={width},{height}"):
        opts.add_argument(a)
    # The Debian chromedriver, not one Selenium Manager would download.
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)


def open_page(driver, url, timeout_s=15.0):
    """Loads the page and waits until its event stream is live and it shows a state."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            driver.get(url)
            break
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    wait_for(driver, lambda d: text(d, "conn") == "live" and text(d, "t_s") != "–", timeout_s, "the page never went live")


def text(driver, element_id) -> str:
    return driver.find_element(By.ID, element_id).text


def unit_time_s(driver) -> float:
    """The unit's own clock as the page shows it (its measurement time, s)."""
    return float(text(driver, "t_s"))


def wait_for(driver, cond, timeout_s, what):
    """Polls `cond(driver)` until true; the wall-clock timeout only bounds the wait."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            v = cond(driver)
        except Exception:
            v = None
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(what)


def wait_unit_time(driver, t_s, timeout_s=30.0):
    """Until the unit's clock on the page reaches t_s."""
    wait_for(driver, lambda d: unit_time_s(d) >= t_s, timeout_s, f"the unit's time never reached {t_s} s on the page")


def set_param(driver, name, value, token=None):
    """Types a value into the parameter's field and presses its button, as a person would; the
    message shown beside it when the unit has answered."""
    if token is not None:
        tok = driver.find_element(By.ID, "token")
        tok.clear()
        tok.send_keys(token)
    field = driver.find_element(By.ID, f"p-{name}")
    field.clear()
    field.send_keys(str(value))
    driver.execute_script("document.getElementById(arguments[0]).textContent = ''", f"msg-{name}")
    driver.find_element(By.ID, f"set-{name}").click()
    return wait_for(driver, lambda d: (t := text(d, f"msg-{name}")) not in ("", "…") and t, 10, f"no answer to setting {name}")
