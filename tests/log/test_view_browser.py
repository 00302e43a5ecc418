"""The run viewer in a real browser (headless Chromium from Debian's packages, driven by selenium):
it renders without a script error, the scrub moves the cursor, the readout and the robot, and a
click on a plot scrubs there."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from trackd.cli import main

from .records_for_tests import a_demo_run
from .test_view import with_idle_stretches, write

CHROMIUM = ("/usr/bin/chromium", "/usr/bin/chromium-browser")
DRIVER = "/usr/bin/chromedriver"


def _browser():
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.options import Options
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        pytest.fail("the browser tests need selenium: pip install selenium (the test extra)", pytrace=False)
    binary = next((p for p in CHROMIUM if Path(p).exists()), None) or shutil.which("chromium")
    if binary is None or not Path(DRIVER).exists():
        pytest.fail("the browser tests need headless Chromium: apt-get install chromium chromium-driver",
                    pytrace=False)
    options = Options()
    options.binary_location = binary
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1280,1300", "--allow-file-access-from-files"):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(DRIVER), options=options)


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    folder = tmp_path_factory.mktemp("view")
    assert main(["sim", "record", "--course", "paper-demo", "--mistakes", "0.3", "--seed", "2", "--keep-failed",
                 "-o", str(folder)]) == 0
    (sim,) = folder.glob("*.tdlog")
    demo = write(folder / "demo.tdlog", with_idle_stretches(a_demo_run(25.0)))
    out = folder / "view.html"
    assert main(["log", "view", str(sim), str(demo), "-o", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def browser(page):
    driver = _browser()
    driver.get(page.resolve().as_uri())
    yield driver
    driver.quit()


def errors(driver):
    return [e for e in driver.get_log("browser") if e["level"] in ("SEVERE", "ERROR")]


def test_it_renders_every_run_without_a_script_error(browser):
    assert browser.execute_script("return document.body.dataset.ready") == "1"
    rows = browser.find_elements("css selector", "tr.run")
    assert [r.find_elements("tag name", "td")[1].text.split()[0] for r in rows] == ["delivered", "no"]  # "no outcome in the log"
    assert len(browser.find_elements("css selector", "#plots canvas")) == 6  # 4 signals, cuts, actions
    assert browser.find_element("id", "path").is_displayed()
    assert errors(browser) == []


def test_the_scrub_moves_the_cursor_the_readout_and_the_robot(browser):
    from selenium.webdriver.common.keys import Keys

    cursor = browser.find_element("id", "cursor")
    before = (cursor.value_of_css_property("left"), browser.find_element("id", "readout").text,
              browser.find_element("id", "path").get_attribute("data-robot"))
    scrub = browser.find_element("id", "scrub")
    scrub.click()  # the middle of the slider: the middle of the run
    for _ in range(5):
        scrub.send_keys(Keys.ARROW_RIGHT)
    state = browser.execute_script("return trackdView.state()")
    after = (cursor.value_of_css_property("left"), browser.find_element("id", "readout").text,
             browser.find_element("id", "path").get_attribute("data-robot"))
    assert state["k"] > 5 and all(a != b for a, b in zip(before, after))
    assert after[1].startswith(f"t {state['t']:.2f} s")
    assert float(cursor.get_attribute("data-t")) == pytest.approx(state["t"])
    assert errors(browser) == []


def test_a_click_on_a_plot_scrubs_to_that_time(browser):
    from selenium.webdriver.common.action_chains import ActionChains

    plot = browser.find_elements("css selector", "#plots canvas")[0]
    width = plot.size["width"]
    ActionChains(browser).move_to_element_with_offset(plot, int(width * 0.3), 0).click().perform()
    t_click = browser.execute_script("return trackdView.state().t")
    ActionChains(browser).move_to_element_with_offset(plot, int(width * 0.4), 0).click().perform()
    assert browser.execute_script("return trackdView.state().t") > t_click
    assert errors(browser) == []


def test_the_cut_help_agrees_with_learn_edit_and_writes_the_command(browser):
    from trackd.learn.dataset import read_run
    from trackd.learn.edit import snap_span

    browser.execute_script("trackdView.select(1)")
    path = browser.execute_script("return trackdView.run().path")
    browser.execute_script("trackdView.scrubTo(2.5)")
    assert "a cut here is allowed" in browser.find_element("id", "readout").text
    browser.find_element("id", "seta").click()
    browser.execute_script("trackdView.scrubTo(10)")
    readout = browser.find_element("id", "readout").text
    (_, moved), _ = snap_span(read_run(path), (0.0, 9.99))  # the tick the page scrubbed to
    assert f"no cut here: not idle; --snap moves it to {moved:.2f} s" in readout
    browser.find_element("id", "setb").click()
    command = browser.find_element("id", "cutcmd").text
    assert command == f"trackd learn edit {path} --cut 2.49:9.99 --snap -o edited.tdlog"
    assert errors(browser) == []
