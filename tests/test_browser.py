"""The pages in a real browser: headless Chromium driven by selenium through chromedriver.

- ``grid.html`` of ``gridkit run`` loads with no console error and shows every trace;
- the designer notebook (notebooks/06_designer.ipynb) served by Voila loads; a slider drag
  regenerates the grid (the 3D figure's data and the measures table change); Relax runs with
  its progress bar; Export writes the file; a guide pushed off the surface shows the error and
  the last grid stays on show;
- ``gridkit app`` serves a designer page.

A screenshot of each step goes to build/browser/ (CI keeps the build folder). Marked
``browser``: without Chromium and chromedriver (Debian: ``apt-get install chromium
chromium-driver``, which ``.ci/run`` does) the module is skipped with one line saying so.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHOTS = ROOT / "build" / "browser"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")

pytestmark = pytest.mark.browser
if not (CHROMIUM and DRIVER):
    pytest.skip("browser tests skipped: no Chromium and chromedriver on PATH (apt-get install "
                "chromium chromium-driver; .ci/run installs them)", allow_module_level=True)

webdriver = pytest.importorskip("selenium.webdriver")
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402

from gridkit.app import voila_server  # noqa: E402

#: Voila's lab template links Font Awesome from a CDN, which a closed network refuses
VOILA_CDN = "cdn.jsdelivr.net/npm/@fortawesome"
FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-unsafe-swiftshader", "--window-size=1600,1000")


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    SHOTS.mkdir(parents=True, exist_ok=True)
    profile = tempfile.mkdtemp(prefix="gridkit-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (*FLAGS, f"--user-data-dir={profile}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(DRIVER), options=options)
    driver.set_script_timeout(30)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def wait_for(condition: Callable[[], Any], seconds: float, what: str) -> Any:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.25)
    raise AssertionError(f"timed out after {seconds:g} s waiting for {what}")


def errors(driver: Any, ignore: tuple[str, ...] = ()) -> list[str]:
    """The console's SEVERE entries since the last call, less those naming ``ignore``."""
    return [e["message"] for e in driver.get_log("browser")
            if e["level"] == "SEVERE" and not any(s in e["message"] for s in ignore)]


# a summary of each plotly figure's traces: name, point count, a weighted sum of x and z
FIGURES_JS = """
return [...document.querySelectorAll('.js-plotly-plot')].map(gd => gd.data.map(t => {
  let s = 0; const x = t.x || [], z = t.z || [];
  for (let i = 0; i < x.length; i++) { const v = +x[i]; if (isFinite(v)) s += v * (1 + i % 7); }
  for (let i = 0; i < z.length; i++) { const v = +z[i]; if (isFinite(v)) s += v * (1 + i % 5); }
  return [t.name, x.length, Math.round(s * 1e6) / 1e6];
}));
"""


def figure_3d(driver: Any) -> list[Any]:
    """The traces of the designer's 3D view (the figure with a 'surface' trace)."""
    figures = driver.execute_script(FIGURES_JS)
    return next(f for f in figures if any(t[0] == "surface" for t in f))


def measures(driver: Any) -> str:
    return driver.execute_script(
        "const t = document.querySelector('.gridkit-measures'); return t ? t.innerText : ''")


def shot(driver: Any, name: str) -> None:
    driver.save_screenshot(str(SHOTS / f"{name}.png"))


# --------------------------------------------------------------------------- grid.html
def test_grid_html_loads_with_no_console_error_and_shows_every_trace(browser, tmp_path):
    case = ROOT / "case_studies" / "round_hole" / "round_hole_quad.toml"
    done = subprocess.run([sys.executable, "-m", "gridkit.cli", "run", str(case), "--out",
                           str(tmp_path), "--quiet"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    grid = json.loads((tmp_path / "grid.json").read_text())
    errors(browser)
    browser.get((tmp_path / "grid.html").as_uri())
    traces = wait_for(lambda: browser.execute_script(
        "const gd = document.querySelector('.js-plotly-plot');"
        "return gd && gd._fullData && gd._fullLayout && gd._fullLayout.scene ? "
        "gd._fullData.map(t => [t.name, t.visible, (t.x || []).length]) : null"),
        60, "the plotly figure of grid.html")
    time.sleep(1.0)  # WebGL draws after the figure object exists
    shot(browser, "grid_html")
    names = [t[0] for t in traces]
    assert names == ["surface", "outer loop", "holes", "members A", "members B", "diagonals",
                     "boundary (outer)", "boundary (holes)", "fixed nodes"]
    drawn = [t for t in traces if t[2] > 0]
    assert all(t[1] is True for t in drawn), traces   # every trace with data is visible
    legend = browser.execute_script(
        "return [...document.querySelectorAll('.legend .traces .legendtext')]"
        ".map(e => e.textContent)")
    assert legend == [t[0] for t in drawn]            # and listed in the legend
    a_members = sum(1 for r in grid["edge_roles"] if r == "a")
    assert dict((t[0], t[2]) for t in traces)["members A"] == 3 * a_members
    canvases = browser.execute_script(
        "return [...document.querySelectorAll('.gl-container canvas')]"
        ".filter(c => c.width > 0 && c.height > 0).length")
    assert canvases >= 1                               # the 3D scene is drawn with WebGL
    assert errors(browser) == []


# --------------------------------------------------------------------------- the designer
@pytest.fixture(scope="module")
def designer_page(browser) -> Iterator[Any]:
    notebook = ROOT / "notebooks" / "06_designer.ipynb"
    with voila_server(notebook, free_port(), start_seconds=120) as (url, _child):
        errors(browser)
        browser.get(url)
        wait_for(lambda: measures(browser) and len(browser.execute_script(FIGURES_JS)) == 2,
                 600, "the designer's measures and its two views")
        time.sleep(2.0)
        yield browser


def slider(driver: Any, label: str) -> Any:
    """The handle of the slider whose label starts with ``label``."""
    return driver.find_element(
        By.XPATH, f"//div[contains(@class, 'widget-slider')][.//label[starts-with(normalize-"
                  f"space(), '{label}')]]//div[contains(@class, 'noUi-handle')]")


def readout(driver: Any, label: str) -> str:
    return driver.find_element(
        By.XPATH, f"//div[contains(@class, 'widget-slider')][.//label[starts-with(normalize-"
                  f"space(), '{label}')]]//div[contains(@class, 'widget-readout')]").text


def progress_width(driver: Any) -> float:
    return driver.execute_script(
        "const b = document.querySelector('.widget-hprogress .progress-bar');"
        "return b ? parseFloat(b.style.width || '0') : -1")


class TestDesignerInTheBrowser:
    def test_loads(self, designer_page):
        shot(designer_page, "designer_1_loaded")
        table = measures(designer_page)
        assert "nodes" in table and "delta" in table
        names = [t[0] for t in figure_3d(designer_page)]
        assert {"surface", "members A", "members B", "boundary (outer)"} <= set(names)
        assert errors(designer_page, ignore=(VOILA_CDN,)) == []

    def test_a_slider_drag_regenerates_the_grid(self, designer_page):
        before_figure, before_table = figure_3d(designer_page), measures(designer_page)
        before_value = readout(designer_page, "rotate 1")
        ActionChains(designer_page).click_and_hold(slider(designer_page, "rotate 1")) \
            .move_by_offset(40, 0).release().perform()
        wait_for(lambda: figure_3d(designer_page) != before_figure, 120,
                 "the 3D view's data to change after the drag")
        wait_for(lambda: measures(designer_page) != before_table, 60,
                 "the measures table to change after the drag")
        assert readout(designer_page, "rotate 1") != before_value
        assert progress_width(designer_page) == 0.0    # a regenerated grid is unrelaxed
        shot(designer_page, "designer_2_dragged")
        assert errors(designer_page, ignore=(VOILA_CDN,)) == []

    def test_relax_runs_with_its_progress_bar(self, designer_page):
        before = figure_3d(designer_page)
        button = designer_page.find_element(
            By.XPATH, "//button[normalize-space()='Relax']")
        button.click()
        wait_for(lambda: progress_width(designer_page) >= 100.0, 300,
                 "the relaxation's progress bar to fill")
        wait_for(lambda: "before relax" in measures(designer_page), 60,
                 "the measures of the relaxed grid beside the unrelaxed ones")
        assert figure_3d(designer_page) != before
        status = designer_page.find_element(By.XPATH, "//*[contains(text(), 'iterations)')]")
        assert status.text
        shot(designer_page, "designer_3_relaxed")
        assert errors(designer_page, ignore=(VOILA_CDN,)) == []

    def test_export_writes_a_file(self, designer_page, tmp_path):
        target = tmp_path / "exported.json"
        field = designer_page.find_element(
            By.XPATH, "//div[contains(@class, 'widget-text')][.//label[normalize-space()="
                      "'export to']]//input")
        field.clear()
        field.send_keys(str(target))
        designer_page.find_element(By.XPATH, "//button[normalize-space()='Export']").click()
        wait_for(target.exists, 60, f"{target} to be written")
        grid = json.loads(target.read_text())
        assert grid["format"] == "gridkit.grid/1"
        nodes = int(measures(designer_page).split("nodes")[1].split()[0])
        assert len(grid["xyz"]) == nodes
        shot(designer_page, "designer_4_exported")

    def test_a_guide_pushed_off_the_surface_shows_the_error_and_keeps_the_grid(
            self, designer_page):
        before_figure, before_table = figure_3d(designer_page), measures(designer_page)
        handle = slider(designer_page, "cross x")
        track = handle.find_element(By.XPATH, "./ancestor::div[contains(@class, 'noUi-target')]")
        end = track.rect["x"] + track.rect["width"]
        to_end = end - (handle.rect["x"] + handle.rect["width"] / 2)
        ActionChains(designer_page).click_and_hold(handle).move_by_offset(int(to_end) + 5, 0) \
            .release().perform()                     # dragged to the slider's maximum
        message = wait_for(lambda: designer_page.execute_script(
            "const e = document.querySelector('.gridkit-error'); return e && e.innerText"),
            120, "the designer's error message")
        assert "off the surface" in message
        time.sleep(1.0)
        assert figure_3d(designer_page) == before_figure
        assert measures(designer_page) == before_table
        shot(designer_page, "designer_5_guide_off")


# --------------------------------------------------------------------------- gridkit app
def test_gridkit_app_serves_the_designer(browser):
    port = free_port()
    app = subprocess.Popen([sys.executable, "-m", "gridkit.cli", "app", "relaxation_example",
                            "--port", str(port), "--no-browser"], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        line = app.stdout.readline()
        assert f"http://127.0.0.1:{port}/" in line, line
        browser.get(f"http://127.0.0.1:{port}/")
        wait_for(lambda: "nodes" in measures(browser), 300, "the app's designer")
        assert "340" in measures(browser)   # relaxation_example at its default rod length
        shot(browser, "gridkit_app")
    finally:
        # leave the page first: a Voila page whose server stops keeps logging its failed
        # reconnections, which the next test would read as its own console errors
        browser.get("about:blank")
        app.terminate()
        app.wait(timeout=30)
    assert app.returncode == 0
    assert "app stopped" in app.stderr.read()


# --------------------------------------------------------------------------- the docs site
SITE = ROOT / "build" / "docs"


@pytest.mark.skipif(not (SITE / "index.html").exists(),
                    reason="no documentation site built (make docs builds build/docs)")
@pytest.mark.parametrize("page", ["00_quickstart", "01_method", "03_british_museum"])
def test_the_built_notebook_pages_draw_their_figures_with_no_kernel(browser, page):
    path = SITE / "notebooks" / f"{page}.html"
    expected = path.read_text(encoding="utf-8").count("Plotly.newPlot(")
    assert expected >= 1
    browser.get("about:blank")  # no earlier page left to log into this one
    errors(browser)
    browser.get(path.as_uri())
    drawn = wait_for(lambda: (browser.execute_script(
        "return [...document.querySelectorAll('.js-plotly-plot')]"
        ".filter(gd => gd._fullData && gd._fullData.length).length") or 0) >= expected
        and expected, 120, f"the {expected} figures of {page}")
    assert drawn == expected
    shot(browser, f"site_{page}")
    assert errors(browser) == []
