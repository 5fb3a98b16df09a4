"""The report in a real browser: Debian's headless Chromium driven by Selenium.

Nothing is downloaded: the browser and its driver must be the system's (``apt-get install chromium
chromium-driver``). Without them these tests skip with that advice, unless
``LEADERFOLLOWER_REQUIRE_BROWSER=1`` (set by ``.ci/run``), where they fail. Every page's screenshot
is saved under the test's temporary folder.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest
from conftest import wait_until
from test_cli import scenario_text
from test_plots import make_result

from leaderfollower import cli
from leaderfollower.views.interactive import write_page, write_plotly_js
from leaderfollower.views.report import write_index

REQUIRE = os.environ.get("LEADERFOLLOWER_REQUIRE_BROWSER") == "1"
ADVICE = "no Chromium found: install it with `apt-get install chromium chromium-driver` to run the browser tests"


def _find(*names: str) -> str | None:
    for name in names:
        found = shutil.which(name)
        if found:
            return found
    return None


@pytest.fixture(scope="module")
def browser():
    chromium = _find("chromium", "chromium-browser")
    driver_path = _find("chromedriver")
    try:
        from selenium import webdriver  # noqa: PLC0415
        from selenium.webdriver.chrome.service import Service  # noqa: PLC0415
    except ImportError:
        chromium = None
    if not chromium or not driver_path:
        if REQUIRE:
            pytest.fail(ADVICE + " (LEADERFOLLOWER_REQUIRE_BROWSER=1)")
        pytest.skip(ADVICE)
    os.environ["SE_OFFLINE"] = "true"  # Selenium Manager must never download a browser or a driver
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    profile = tempfile.mkdtemp(prefix="lf-chromium-")
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                     "--disable-background-networking", "--disable-component-update", "--disable-sync",
                     "--disable-dev-shm-usage", f"--user-data-dir={profile}", "--window-size=1280,1800"):  # fmt: skip
        options.add_argument(argument)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=options)
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    """An index and three scenario pages (kinematic, dynamic with 12 robots, adaptive), one Plotly.js,
    and the page that ``leaderfollower run`` writes for a real 5 s simulation."""
    out = tmp_path_factory.mktemp("report")
    scenario = out / "scenario.toml"
    scenario.write_text(scenario_text("paper-pe-adaptive", 5.0), encoding="utf-8")
    assert cli.main(["run", str(scenario), "--out", str(out / "simulated"), "--no-animation"]) == 0
    js = write_plotly_js(out)
    results = {
        "kinematic-run": make_result("kinematic", samples=81),
        "many robots": make_result("dynamic", n=12, samples=81),
        "adaptive-run": make_result("adaptive", samples=2001),  # more samples than a page keeps
    }
    for key, result in results.items():
        write_page(result, out / key / "report.html", plotly_src=os.path.relpath(js, out / key), back="../index.html")
    write_index(out, [], {key: result.summary() for key, result in results.items()})
    return out


def load(driver, path: Path) -> None:
    driver.get(path.resolve().as_uri())
    wait_until(
        lambda: driver.execute_script(
            "return document.readyState === 'complete' && (!document.getElementById('lf-data')"
            "  || document.body.getAttribute('data-ready') === 'true')"  # a player page: drawn
        ),
        f"{path.name} is not ready",
    )


def severe(driver) -> list:
    return [entry for entry in driver.get_log("browser") if entry.get("level") in ("SEVERE", "ERROR")]


def canvas_image(driver) -> str:
    return driver.execute_script("return document.getElementById('lf-canvas').toDataURL('image/png')")


def cursors(driver) -> list[tuple[float, str]]:
    """Per plot: the cursor's time in Plotly's layout and the drawn SVG path of that shape."""
    return driver.execute_script(
        "return Array.from(document.querySelectorAll('.lf-plot')).map(function (div) {"
        "  var path = div.querySelector('.shapelayer path');"
        "  return [div.layout.shapes[0].x0, path ? path.getAttribute('d') : null]; });"
    )


def move_slider(driver, index: int) -> None:
    driver.execute_script(
        "var s = document.getElementById('lf-slider'); s.value = String(arguments[0]);"
        "s.dispatchEvent(new Event('input', {bubbles: true}));",
        index,
    )
    # the page redraws on the input event; wait for its cursors to reach the slider's time
    wait_until(
        lambda: driver.execute_script(
            "var t = JSON.parse(document.getElementById('lf-data').textContent).t[arguments[0]];"
            "return Array.from(document.querySelectorAll('.lf-plot')).every(function (div) {"
            "  return Math.abs(div.layout.shapes[0].x0 - t) <= 1e-9 * (1 + t); });",
            index,
        ),
        "the cursors did not move to the slider's time",
        timeout=10.0,
    )


@pytest.mark.parametrize("key", ["kinematic-run", "many robots", "adaptive-run", "simulated"])
def test_a_scenario_page_renders_plays_and_moves_its_cursors(browser, report, key, tmp_path):
    page = report / key / "report.html"
    load(browser, page)
    assert browser.execute_script("return document.body.getAttribute('data-ready')") == "true"
    assert severe(browser) == []

    robots = browser.execute_script("return JSON.parse(document.getElementById('lf-data').textContent).names.length")
    plots = browser.execute_script(
        "return Array.from(document.querySelectorAll('.lf-plot')).map(function (div) {"
        "  return [div.id, div.querySelectorAll('.main-svg').length,"
        "          div.querySelectorAll('.scatterlayer .trace').length,"
        "          div.getBoundingClientRect().height]; });"
    )
    expected = {"kinematic-run": 4, "many robots": 6, "adaptive-run": 7, "simulated": 7}[
        key
    ]  # no empty plot for kinematic
    assert len(plots) == expected
    for plot_id, svgs, traces, height in plots:
        assert svgs >= 1 and height > 100, plot_id
        assert traces == robots, plot_id

    slider_max = int(browser.execute_script("return document.getElementById('lf-slider').max"))
    assert slider_max > 10
    before_image, before_cursors = canvas_image(browser), cursors(browser)
    browser.save_screenshot(str(tmp_path / f"{key}-start.png"))
    move_slider(browser, slider_max // 2)
    after_image, after_cursors = canvas_image(browser), cursors(browser)
    assert after_image != before_image  # the formation was redrawn at the new time
    t_mid = browser.execute_script("var D = JSON.parse(document.getElementById('lf-data').textContent);"
                                   "return D.t[arguments[0]];", slider_max // 2)  # fmt: skip
    for (x_before, d_before), (x_after, d_after) in zip(before_cursors, after_cursors, strict=True):
        assert x_before == pytest.approx(0.0) and x_after == pytest.approx(t_mid)
        assert d_before != d_after  # the drawn cursor line moved
    assert "t = " in browser.find_element("id", "lf-time").text
    assert severe(browser) == []
    browser.save_screenshot(str(tmp_path / f"{key}-middle.png"))
    assert (tmp_path / f"{key}-middle.png").stat().st_size > 10_000


def test_play_advances_the_player(browser, report):
    load(browser, report / "adaptive-run" / "report.html")
    browser.execute_script("document.getElementById('lf-speed').value = '20';")
    browser.find_element("id", "lf-play").click()
    slider = "return Number(document.getElementById('lf-slider').value)"
    wait_until(lambda: browser.execute_script(slider) > 0, "the player did not advance", timeout=10.0)
    browser.find_element("id", "lf-play").click()
    assert severe(browser) == []


def test_the_index_links_every_page_and_loads_cleanly(browser, report, tmp_path):
    load(browser, report / "index.html")
    assert severe(browser) == []
    links = browser.execute_script(
        "return Array.from(document.querySelectorAll('a')).map(function (a) { return a.getAttribute('href'); });"
    )
    for key in ("kinematic-run", "many%20robots", "adaptive-run"):
        assert f"{key}/report.html" in links
    assert {"#run-1", "#run-2", "#run-3"} <= set(links)  # the table of contents
    browser.save_screenshot(str(tmp_path / "index.png"))
