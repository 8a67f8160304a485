"""The live page in a real headless Chromium (Debian's chromium + chromium-driver, selenium) on the
simulated rig: the frame updates, a jog moves the stage, and the angle shown follows."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")

pytestmark = pytest.mark.skipif(
    CHROMIUM is None or DRIVER is None,
    reason=f"no browser: chromium {CHROMIUM or 'not found'}, chromedriver {DRIVER or 'not found'} "
    "(Debian: apt-get install chromium chromium-driver)",
)


@pytest.fixture
def browser(tmp_path: Path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in (
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        f"--user-data-dir={tmp_path / 'profile'}",
        "--window-size=1200,900",
    ):
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service(executable_path=DRIVER), options=opts)
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


def _wait(predicate, timeout: float = 30.0, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def _shown_angle(driver) -> float | None:
    text = driver.find_element("id", "angle").text
    try:
        return float(text)
    except ValueError:
        return None


def test_page_shows_frames_and_a_jog_moves_the_stage(live_server, browser, tmp_path):
    browser.get(f"http://127.0.0.1:{live_server.port}/?token={live_server.token}")
    img = browser.find_element("id", "frame")
    # the frame updates: the image shown is replaced by newer ones
    first = _wait(lambda: int(img.get_attribute("data-seq") or 0), what="a first frame")
    _wait(lambda: int(img.get_attribute("data-seq") or 0) >= first + 2, what="newer frames")
    assert browser.execute_script("return arguments[0].naturalWidth", img) == 320
    assert "detected" in browser.find_element("id", "window").text
    assert browser.find_element("id", "radiance").text != "–"

    # go to 40 deg
    box = browser.find_element("id", "goto")
    box.clear()
    box.send_keys("40")
    browser.find_element("id", "go").click()
    _wait(lambda: (a := _shown_angle(browser)) is not None and abs(a - 40) <= 0.2, what="angle 40 shown")
    assert abs(live_server.live.rig.stage.angle() - 40) <= 0.2

    # step + (5 deg): the stage moves and the page follows
    browser.find_element("id", "step-plus").click()
    _wait(lambda: (a := _shown_angle(browser)) is not None and abs(a - 45) <= 0.2, what="angle 45 shown")
    assert abs(live_server.live.rig.stage.angle() - 45) <= 0.2
    assert browser.find_element("id", "error").text == ""

    # a refused move is shown, and the stage stays
    box.clear()
    box.send_keys("120")
    browser.find_element("id", "go").click()
    _wait(lambda: "outside the stage limits" in browser.find_element("id", "error").text, what="the refusal")
    assert abs(live_server.live.rig.stage.angle() - 45) <= 0.2
    browser.save_screenshot(str(tmp_path / "live.png"))
