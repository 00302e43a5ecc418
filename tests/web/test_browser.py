"""The live page in headless Chromium while the simulator runs, as an operator would use it.

Debian's ``chromium`` and ``chromium-driver`` are required (CI installs them): without them these
tests fail, saying which packages to install, rather than skip.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    """``trackd run`` on the simulator, the scripted expert driving, the web view on."""
    tmp = tmp_path_factory.mktemp("webview")
    port = _free_port()
    text = (ROOT / "etc" / "trackd-sim.toml").read_text()
    text = re.sub(r'(?m)^runtime_dir = .*$', f'runtime_dir = "{tmp}/run"', text)
    text = re.sub(r'(?m)^state_dir = .*$', f'state_dir = "{tmp}"', text)
    text = re.sub(r'(?m)^socket = .*$', f'socket = "{tmp}/run/ctl.sock"', text)
    text = re.sub(r'(?m)^sinks = .*$', 'sinks = ["msgpack", "web"]', text) + f"\n[log.options.web]\nport = {port}\n"
    config = tmp / "web.toml"
    config.write_text(text)
    trackd = Path(sys.executable).with_name("trackd")
    proc = subprocess.Popen([str(trackd), "run", "--config", str(config)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/"
    token_file = tmp / "run" / "web.token"
    deadline = time.monotonic() + 60
    while True:
        assert proc.poll() is None, proc.stdout.read().decode()
        try:
            if token_file.exists() and b'"ready": true' in urllib.request.urlopen(url + "api/status", timeout=1).read():
                break
        except OSError:  # not listening yet, or busy starting
            pass
        assert time.monotonic() < deadline, "the daemon did not get ready within 60 s"
        time.sleep(0.2)
    yield {"url": url, "token": token_file.read_text().strip(), "socket": str(tmp / "run" / "ctl.sock"), "config": config}
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(20)
    except subprocess.TimeoutExpired:
        proc.kill()


@pytest.fixture(scope="module")
def browser():
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not (os.path.exists(p) or shutil.which(os.path.basename(p)))]
    if missing:
        pytest.fail(f"browser tests need {', '.join(missing)}: apt-get install chromium chromium-driver", pytrace=False)
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    options = Options()
    options.binary_location = CHROMIUM if os.path.exists(CHROMIUM) else shutil.which("chromium")
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1500,1100"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER if os.path.exists(CHROMEDRIVER) else shutil.which("chromedriver")), options=options)
    driver.set_script_timeout(10)
    yield driver
    driver.quit()


def _open(browser, daemon, with_token: bool = True) -> None:
    browser.get("about:blank")  # a fresh page each time, not a fragment change of the last one
    browser.get(daemon["url"] + (f"#token={daemon['token']}" if with_token else ""))
    deadline = time.monotonic() + 10
    while not browser.execute_script("return window.trackdView && window.trackdView.frames > 1"):
        assert time.monotonic() < deadline, "the page got no frames within 10 s"
        time.sleep(0.05)


def _counts(browser) -> tuple[float, int, int, str]:
    v = browser.execute_script("const v = window.trackdView; return [performance.now(), v.plotUpdates, v.poseUpdates, "
                               "document.getElementById('pose-text').textContent]")
    return v[0] / 1000.0, v[1], v[2], v[3]


def test_a_request_without_the_token_is_refused(browser, daemon):
    _open(browser, daemon, with_token=False)
    status = browser.execute_async_script(
        "const done = arguments[0]; fetch('/api/estop', {method: 'POST'}).then(r => done(r.status))")
    assert status == 401
    browser.execute_script("sessionStorage.clear(); document.getElementById('token').value = ''")
    browser.find_element("id", "estop-button").click()
    deadline = time.monotonic() + 5
    while "REFUSED" not in browser.find_element("id", "message").text:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    from trackd.ctl.client import ControlClient

    with ControlClient(daemon["socket"]) as client:
        assert client.request("status")["estop"]["latched"] is False


def test_the_pose_and_the_plots_update_at_5_hz_or_more(browser, daemon):
    _open(browser, daemon)
    t0, plots0, poses0, text0 = _counts(browser)
    time.sleep(2.0)
    t1, plots1, poses1, text1 = _counts(browser)
    assert (plots1 - plots0) / (t1 - t0) >= 5.0 and (poses1 - poses0) / (t1 - t0) >= 5.0, (plots1 - plots0, poses1 - poses0)
    assert text0.startswith("x ") and text1 != text0  # the robot moved on its course
    assert browser.find_element("id", "link").text == "up"


def test_pressing_estop_latches_it_within_200_ms(browser, daemon):
    from trackd.ctl.client import ControlClient

    _open(browser, daemon)
    with ControlClient(daemon["socket"]) as client:
        assert client.request("status")["estop"]["latched"] is False
        browser.find_element("id", "estop-button").click()
        deadline = time.monotonic() + 5
        while not client.request("status")["estop"]["latched"]:
            assert time.monotonic() < deadline, browser.find_element("id", "message").text
            time.sleep(0.005)
    # From the press (the click event's time stamp) to the daemon's answer, which it sends only
    # once the e-stop is latched; the WebDriver's own round trips are not part of a press.
    deadline = time.monotonic() + 5  # the daemon latches first, then answers the page
    while (pressed_to_latched_ms := browser.execute_script("return window.trackdView.lastEstopMs")) is None:
        assert time.monotonic() < deadline, browser.find_element("id", "message").text
        time.sleep(0.01)
    assert pressed_to_latched_ms is not None and pressed_to_latched_ms <= 200, pressed_to_latched_ms
    out = subprocess.run([str(Path(sys.executable).with_name("trackctl")), "--socket", daemon["socket"], "status"],
                         capture_output=True, text=True, timeout=30).stdout
    assert "e-stop    LATCHED: web view e-stop" in out, out
